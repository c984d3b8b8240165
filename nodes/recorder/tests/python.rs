//! Independent readers in Python: `mcap_ros2` decodes every CellState field of our files
//! exactly; `rosbags` opens a bag folder (metadata.yaml + MCAP). Each test is skipped, saying
//! so, when its module is missing (`pip install mcap mcap-ros2-support rosbags`).

mod common;

use std::path::Path;
use std::process::Command;

use common::*;
use dem_msgs::*;
use dem_recorder::*;
use serde_json::Value;

fn python_has(module: &str) -> bool {
    Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

fn run_script(script: &str, arg: &Path) -> Vec<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/py")
        .join(script);
    let out = Command::new("python3")
        .arg(&script)
        .arg(arg)
        .output()
        .expect("running python3");
    assert!(
        out.status.success(),
        "{} failed:\n{}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

fn f64_of(v: &Value, what: &str) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("{what}: {v} is not a number"))
}

fn u64_of(v: &Value, what: &str) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("{what}: {v} is not an unsigned integer"))
}

fn same_f64(got: &Value, want: f64, what: &str) {
    let g = f64_of(got, what);
    assert_eq!(
        g.to_bits(),
        want.to_bits(),
        "{what}: python {g:e}, rust {want:e}"
    );
}

fn same_array(got: &Value, want: &[f64], what: &str) {
    let arr = got
        .as_array()
        .unwrap_or_else(|| panic!("{what}: {got} is not an array"));
    assert_eq!(arr.len(), want.len(), "{what}");
    for (k, (g, w)) in arr.iter().zip(want).enumerate() {
        same_f64(g, *w, &format!("{what}[{k}]"));
    }
}

#[test]
fn mcap_ros2_reads_every_cell_state_field_exactly() {
    if !python_has("mcap_ros2") {
        eprintln!(
            "SKIPPED mcap_ros2_reads_every_cell_state_field_exactly: python3 cannot import \
             mcap_ros2 (pip install mcap mcap-ros2-support)"
        );
        return;
    }
    let dir = scratch("py");
    let path = dir.join("cells.mcap");
    let topic = "/dem/py_run/cell_state";
    let mut cells: Vec<CellState> = (0..30).map(cell_state).collect();
    // awkward values: negative zero, subnormals, extremes, integers at their limits
    cells[1].stress = [-0.0, f64::MIN_POSITIVE, -1.7976931348623157e308];
    cells[2].kinetic_energy = 0.0;
    cells[2].elastic_energy = 1e300;
    cells[2].particles = u32::MAX;
    cells[3].header.step = u64::MAX;
    cells[3].header.time = -1e-300;
    cells[4].velocity_gradient = [0.1, 0.2, 0.30000000000000004, -1.0 / 3.0];
    let options = WriterOptions {
        chunk_size: 2048,
        ..WriterOptions::default()
    };
    let mut w = McapWriter::create(&path, &options).expect("create");
    for (k, c) in cells.iter().enumerate() {
        w.write_stamped(topic, c, 0).expect("write");
        w.write_stamped("/dem/py_run/events", &event(k as u64), 0)
            .expect("write");
    }
    w.finish().expect("finish");
    let lines = run_script("read_cell_state.py", &path);
    assert_eq!(lines.len(), cells.len(), "one line per CellState");
    for (k, (v, c)) in lines.iter().zip(&cells).enumerate() {
        let what = |f: &str| format!("message {k}: {f}");
        assert_eq!(v["topic"], topic);
        assert_eq!(v["encoding"], "cdr");
        assert_eq!(v["schema_encoding"], "ros2msg");
        assert_eq!(u64_of(&v["log_time"], "log_time"), c.header.stamp_ns);
        assert_eq!(
            u64_of(&v["publish_time"], "publish_time"),
            c.header.stamp_ns
        );
        assert_eq!(u64_of(&v["sequence"], "sequence"), k as u64);
        let h = &v["header"];
        assert_eq!(u64_of(&h["stamp_ns"], "stamp_ns"), c.header.stamp_ns);
        assert_eq!(u64_of(&h["step"], "step"), c.header.step);
        same_f64(&h["time"], c.header.time, &what("header.time"));
        same_array(&v["cell_matrix"], &c.cell_matrix, &what("cell_matrix"));
        same_array(&v["stress"], &c.stress, &what("stress"));
        same_array(&v["strain"], &c.strain, &what("strain"));
        same_array(&v["log_strain"], &c.log_strain, &what("log_strain"));
        same_array(
            &v["velocity_gradient"],
            &c.velocity_gradient,
            &what("velocity_gradient"),
        );
        for (name, want) in [
            ("max_unbalanced_force", c.max_unbalanced_force),
            ("max_unbalanced_torque", c.max_unbalanced_torque),
            ("kinetic_energy", c.kinetic_energy),
            ("elastic_energy", c.elastic_energy),
            ("coordination", c.coordination),
            ("coordination_non_rattlers", c.coordination_non_rattlers),
            ("solid_fraction", c.solid_fraction),
        ] {
            same_f64(&v[name], want, &what(name));
        }
        assert_eq!(u64_of(&v["particles"], "particles"), u64::from(c.particles));
        assert_eq!(u64_of(&v["contacts"], "contacts"), u64::from(c.contacts));
    }
}

#[test]
fn rosbags_opens_the_bag_folder() {
    if !python_has("rosbags") {
        eprintln!(
            "SKIPPED rosbags_opens_the_bag_folder: python3 cannot import rosbags \
             (pip install rosbags)"
        );
        return;
    }
    let dir = scratch("bag").join("my_bag");
    std::fs::create_dir_all(&dir).expect("bag folder");
    let path = dir.join("my_bag_0.mcap");
    let mut w = McapWriter::create(&path, &WriterOptions::default()).expect("create");
    for k in 0..12 {
        w.write_stamped("/dem/bag_run/cell_state", &cell_state(k), 0)
            .expect("write");
        if k % 3 == 0 {
            w.write_stamped("/dem/bag_run/servo_command", &servo_command(k), 0)
                .expect("write");
        }
    }
    w.finish().expect("finish");
    write_bag_metadata(&dir).expect("metadata.yaml");
    let out = run_script("read_bag.py", &dir);
    let v = &out[0];
    assert_eq!(v["count"], 16);
    assert_eq!(u64_of(&v["start"], "start"), T0);
    let cs = &v["topics"]["/dem/bag_run/cell_state"];
    assert_eq!(cs["type"], "dem_msgs/msg/CellState");
    assert_eq!(cs["count"], 12);
    assert_eq!(cs["qos"][0]["history"], "KEEP_LAST");
    assert_eq!(cs["qos"][0]["depth"], 10);
    assert_eq!(cs["qos"][0]["reliability"], "RELIABLE");
    assert_eq!(cs["qos"][0]["durability"], "VOLATILE");
    assert_eq!(v["topics"]["/dem/bag_run/servo_command"]["count"], 4);
    let first = &v["first_cell_state"];
    let c = cell_state(0);
    assert_eq!(u64_of(&first["stamp_ns"], "stamp_ns"), c.header.stamp_ns);
    same_array(&first["stress"], &c.stress, "stress");
    assert_eq!(
        u64_of(&first["contacts"], "contacts"),
        u64::from(c.contacts)
    );
}
