//! The simulator and the servo as separate processes in lock step over iceoryx2. The servo is
//! killed mid-run and restarted, and the law is swapped at a named step; the whole trajectory
//! must equal, bit for bit, an in-process run that performs the same swap at the same step.

use std::time::Duration;

use dem_servo::{ServoLaw, Targets};
use dem_sim::checkpoint;
use dem_sim::programme::{LAB_CHECKPOINT, Lab};
use dem_tests::{Child, node_binary};

const MODULUS: f64 = 5000.0;
const RELAX: f64 = 0.2;
const MAX_RATE: f64 = 0.005;

fn fixture() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../nodes/sim/tests/fixtures/a4_400.lab.json")
}

fn law(name: &str) -> ServoLaw {
    let mut l = ServoLaw::by_name(name, MODULUS, RELAX).unwrap();
    l.set_max_rate(MAX_RATE);
    l
}

fn hex3(v: [f64; 3]) -> String {
    v.iter()
        .map(|x| format!("{:016x}", x.to_bits()))
        .collect::<Vec<_>>()
        .join(",")
}

/// In-process reference run from the fixture with `targets` and law `pi` (taking over the
/// checkpoint's law state, as a servo that attaches does). Before each boundary is answered,
/// `at_boundary(step, lab, law)` may change the targets or replace the law. Returns the
/// trajectory lines and the final lab.
fn reference_run(
    periods: u64,
    targets: Targets,
    mut at_boundary: impl FnMut(u64, &mut Lab, &mut ServoLaw),
) -> (Vec<String>, Lab) {
    let mut lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    lab.targets = targets;
    let mut current = law("pi");
    current.take_over_from(&lab.servo);
    let mut lines = Vec::new();
    for _ in 0..periods {
        let step = lab.sim.step;
        at_boundary(step, &mut lab, &mut current);
        let mut rate = [0.0; 3];
        let stress = lab
            .control_step_with(|t, obs| {
                rate = current.command(t, obs);
                Ok(rate)
            })
            .unwrap();
        lines.push(format!("{step},{},{}", hex3(stress), hex3(rate)));
    }
    (lines, lab)
}

/// The stress of the trajectory line of `step`.
fn stress_at(lines: &[String], step: u64) -> [f64; 3] {
    let line = lines
        .iter()
        .find(|l| l.starts_with(&format!("{step},")))
        .expect("a line for the step");
    let f: Vec<f64> = line
        .split(',')
        .skip(1)
        .take(3)
        .map(|h| f64::from_bits(u64::from_str_radix(h, 16).unwrap()))
        .collect();
    [f[0], f[1], f[2]]
}

/// In-process reference: law `pi`, replaced by a fresh `parrinello_rahman` at `swap_step`.
fn reference(periods: u64, swap_step: u64, targets: Targets) -> (Vec<String>, String, [f64; 3]) {
    // returns the trajectory lines, the final digest and the stress just before the swap
    let (lines, lab) = reference_run(periods, targets, |step, _, current| {
        if step == swap_step {
            let mut next = law("parrinello_rahman");
            next.take_over_from(current);
            *current = next;
        }
    });
    // the stress measured at the start of the last period before the swap
    let before = lines
        .iter()
        .position(|l| l.starts_with(&format!("{swap_step},")))
        .and_then(|k| k.checked_sub(1))
        .map(|k| lines[k].split(',').next().unwrap().parse::<u64>().unwrap());
    let last_stress = before.map_or([0.0; 3], |step| stress_at(&lines, step));
    (lines, checkpoint::digest(&lab.sim), last_stress)
}

fn servo(run: &str, name: &str, law: &str, extra: &[&str]) -> Child {
    let (m, r, x) = (MODULUS.to_string(), RELAX.to_string(), MAX_RATE.to_string());
    let mut args = vec![
        "--run",
        run,
        "--node-name",
        name,
        "--law",
        law,
        "--modulus",
        &m,
        "--relax-time",
        &r,
        "--max-rate",
        &x,
    ];
    args.extend_from_slice(extra);
    Child::spawn(&node_binary("dem-servo"), &args)
}

/// `dem-sim` running one stage of `periods` from the fixture in run `run`: lateral stress 1,
/// axial strain rate `rate`, its trajectory written to `traj`; `extra` flags appended.
fn sim_stage(run: &str, rate: f64, periods: u64, traj: &std::path::Path, extra: &[&str]) -> Child {
    let targets_arg = format!("stress:1,rate:{rate},stress:0");
    let periods = periods.to_string();
    let fixture = fixture();
    let mut args = vec![
        "--run",
        run,
        "--checkpoint",
        fixture.to_str().unwrap(),
        "--targets",
        &targets_arg,
        "--periods",
        &periods,
        "--trajectory",
        traj.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    Child::spawn(&node_binary("dem-sim"), &args)
}

#[test]
fn servo_kill_restart_and_swap_keep_the_trajectory_bit_identical() {
    let run = format!("lockstep_{}", std::process::id());
    let lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    let period = lab.control_period;
    let start = lab.sim.step;
    let periods = 6000u64;
    let swap_step = start + 5000 * period;
    let t0 = lab.scale.time_unit();
    let targets = Targets::biaxial(1.0, 1e-3 / t0);
    let dir = std::env::temp_dir().join(&run);
    std::fs::create_dir_all(&dir).unwrap();
    let traj = dir.join("trajectory.csv");
    let until = format!("{swap_step}");

    let mut first = servo(&run, "servo_a", "pi", &["--until-step", &until]);
    std::thread::sleep(Duration::from_millis(200));
    let sim = sim_stage(&run, 1e-3 / t0, periods, &traj, &["--max-pause-s", "60"]);
    std::thread::sleep(Duration::from_millis(60));
    first.kill(); // SIGKILL mid-run: no clean-up, its command may or may not have gone out
    std::thread::sleep(Duration::from_millis(400)); // the simulator pauses
    let mut restarted = servo(&run, "servo_a2", "pi", &["--until-step", &until]);
    let mut second = servo(
        &run,
        "servo_b",
        "parrinello_rahman",
        &["--from-step", &until],
    );
    let (ok, out) = sim.finish(Duration::from_secs(120));
    second.terminate(Duration::from_secs(5));
    restarted.terminate(Duration::from_secs(5));
    assert!(ok, "dem-sim failed: {out}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    let events = summary["events"].as_array().unwrap();
    eprintln!("events: {events:?}");
    let lost_at = events
        .iter()
        .filter_map(|e| e.as_str())
        .find(|e| e.starts_with("ServoLost"))
        .expect("the kill must pause the simulator");
    let lost_step: u64 = lost_at
        .split(|c: char| !c.is_ascii_digit())
        .find(|s| !s.is_empty())
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        lost_step < swap_step,
        "the kill must happen before the swap ({lost_at})"
    );
    assert!(
        events.iter().any(|e| {
            e.as_str().is_some_and(|e| {
                e.contains("LawChanged") && e.contains(&format!("step: {swap_step}"))
            })
        }),
        "the swap must be recorded at step {swap_step}: {events:?}"
    );
    let (expected, digest, last_stress) = reference(periods, swap_step, targets);
    let got: Vec<String> = std::fs::read_to_string(&traj)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(got.len(), expected.len(), "every boundary exactly once");
    for (k, (g, e)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(g, e, "boundary {k} differs");
    }
    assert_eq!(
        summary["digest"].as_str().unwrap(),
        digest,
        "final state differs"
    );
    // the PI law holds the lateral stress at its target while the axial strain ramps
    assert!(
        (last_stress[0] - 1.0).abs() < 0.1,
        "sigma11 = {} before the swap",
        last_stress[0]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Composition mode: `dem-sim --compose-servo` runs the law in its own process, with no
/// `dem-servo` anywhere; its trajectory equals the in-process reference bit for bit (the law
/// takes over the checkpoint's state, as an attaching servo process does).
#[test]
fn composed_servo_gives_the_in_process_trajectory() {
    let run = format!("composed_{}", std::process::id());
    let lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    let periods = 800u64;
    let t0 = lab.scale.time_unit();
    let targets = Targets::biaxial(1.0, 1e-3 / t0);
    let dir = std::env::temp_dir().join(&run);
    std::fs::create_dir_all(&dir).unwrap();
    let traj = dir.join("trajectory.csv");
    let (m, r, x) = (MODULUS.to_string(), RELAX.to_string(), MAX_RATE.to_string());
    let composed = [
        "--compose-servo",
        "--servo-law",
        "pi",
        "--servo-modulus",
        &m,
        "--servo-relax-time",
        &r,
        "--servo-max-rate",
        &x,
    ];
    let sim = sim_stage(&run, 1e-3 / t0, periods, &traj, &composed);
    let (ok, out) = sim.finish(Duration::from_secs(120));
    assert!(ok, "dem-sim failed: {out}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(summary["composed_servo"], true, "{summary}");
    assert_eq!(summary["periods"], periods, "{summary}");
    let (expected, digest, _) = reference(periods, u64::MAX, targets);
    let got: Vec<String> = std::fs::read_to_string(&traj)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(got, expected, "composed trajectory vs in-process");
    assert_eq!(summary["digest"].as_str().unwrap(), digest);

    // the composed settings are checked like a servo's: the field is named
    let bad = std::process::Command::new(node_binary("dem-sim"))
        .args([
            "--run",
            &run,
            "--checkpoint",
            fixture().to_str().unwrap(),
            "--periods",
            "1",
            "--compose-servo",
            "--servo-modulus",
            &m,
            "--servo-relax-time",
            &r,
            "--servo-max-rate=-1",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success(), "a negative rate cap must be refused");
    assert!(err.contains("max_rate"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Gains changed while running: a `pi` servo is replaced at a named step by another `pi` servo
/// with other gains (what `dem servo swap --law pi --modulus ...` does). The new servo takes
/// over the integral, the change is logged as a law change at that step, and the trajectory
/// equals an in-process run that retunes the law at the same step.
#[test]
fn a_gain_change_at_a_named_step_is_logged_and_reproducible() {
    let run = format!("retune_{}", std::process::id());
    let lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    let period = lab.control_period;
    let periods = 1200u64;
    let swap_step = lab.sim.step + 700 * period;
    let t0 = lab.scale.time_unit();
    let targets = Targets::biaxial(1.0, 1e-3 / t0);
    let dir = std::env::temp_dir().join(&run);
    std::fs::create_dir_all(&dir).unwrap();
    let traj = dir.join("trajectory.csv");
    let until = format!("{swap_step}");
    let stiffer = 2.0 * MODULUS;
    let mut first = servo(&run, "servo_a", "pi", &["--until-step", &until]);
    let (m2, r, x) = (stiffer.to_string(), RELAX.to_string(), MAX_RATE.to_string());
    let mut second = Child::spawn(
        &node_binary("dem-servo"),
        &[
            "--run",
            &run,
            "--node-name",
            "servo_b",
            "--law",
            "pi",
            "--modulus",
            &m2,
            "--relax-time",
            &r,
            "--max-rate",
            &x,
            "--from-step",
            &until,
        ],
    );
    let sim = sim_stage(&run, 1e-3 / t0, periods, &traj, &["--max-pause-s", "60"]);
    let (ok, out) = sim.finish(Duration::from_secs(120));
    first.terminate(Duration::from_secs(5));
    second.terminate(Duration::from_secs(5));
    assert!(ok, "dem-sim failed: {out}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    let events: Vec<&str> = summary["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|e| e.as_str())
        .collect();
    let changes: Vec<&&str> = events
        .iter()
        .filter(|e| e.starts_with("LawChanged"))
        .collect();
    assert_eq!(changes.len(), 1, "{events:?}");
    assert!(
        changes[0].contains(&format!("step: {swap_step}"))
            && changes[0].contains("from: \"pi\", to: \"pi\""),
        "{events:?}"
    );
    // in process: the same law retuned at the swap step, keeping its integral
    let (expected, ref_lab) = reference_run(periods, targets, |step, _, current| {
        if step == swap_step {
            let mut next = ServoLaw::by_name("pi", stiffer, RELAX).unwrap();
            next.set_max_rate(MAX_RATE);
            assert!(next.take_over_from(current), "pi takes over pi");
            *current = next;
        }
    });
    let got: Vec<String> = std::fs::read_to_string(&traj)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(got, expected, "trajectory with the gain change");
    assert_eq!(
        summary["digest"].as_str().unwrap(),
        checkpoint::digest(&ref_lab.sim)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Targets changed while running: `SetpointCommand`s on `/dem/<run>/setpoint` change the
/// lateral stress target at a named boundary. The step is recorded, a late and an invalid
/// command are refused with the reason, and the trajectory equals an in-process run that
/// changes the targets at the same step.
#[test]
fn a_setpoint_change_at_a_named_step_is_applied_and_reproducible() {
    use dem_msgs::{Header, ServoMode, SetpointCommand};
    use iceoryx2::service::port_factory::PortFactory as _;
    let run = format!("setpoint_{}", std::process::id());
    let lab: Lab = checkpoint::load(&fixture(), LAB_CHECKPOINT).unwrap();
    let (start, period) = (lab.sim.step, lab.control_period);
    let periods = 6000u64;
    let change_step = start + 4000 * period;
    let t0 = lab.scale.time_unit();
    let axial = 1e-3 / t0;
    let targets = Targets::biaxial(1.0, axial);
    let changed = Targets::biaxial(1.1, axial);
    let dir = std::env::temp_dir().join(&run);
    std::fs::create_dir_all(&dir).unwrap();
    let traj = dir.join("trajectory.csv");
    let node = dem_bus::ports::node(&format!("tool_{run}")).unwrap();
    let service =
        dem_bus::ports::pubsub::<SetpointCommand>(&node, &run, dem_msgs::topics::SETPOINT).unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    let (m, r, x) = (MODULUS.to_string(), RELAX.to_string(), MAX_RATE.to_string());
    let composed = [
        "--compose-servo",
        "--servo-modulus",
        &m,
        "--servo-relax-time",
        &r,
        "--servo-max-rate",
        &x,
    ];
    let sim = sim_stage(&run, axial, periods, &traj, &composed);
    let t = std::time::Instant::now();
    while service.dynamic_config().number_of_subscribers() == 0 {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "dem-sim never subscribed"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let modes = [ServoMode::Stress, ServoMode::StrainRate, ServoMode::Stress];
    let header = Header::now(0, 0.0);
    let good = SetpointCommand::new(header, modes, [1.1, axial, 0.0], change_step, 1);
    let late = SetpointCommand::new(header, modes, [2.0, axial, 0.0], 1, 2);
    let mut invalid = SetpointCommand::new(header, modes, [1.0, axial, 0.0], 0, 3);
    invalid.modes[0] = 9;
    for c in [good, late, invalid] {
        publisher.send_copy(c).unwrap();
    }
    let (ok, out) = sim.finish(Duration::from_secs(120));
    assert!(ok, "dem-sim failed: {out}");
    let summary: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    let log: Vec<&str> = summary["setpoints"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|a| a.as_str())
        .collect();
    assert_eq!(log.len(), 3, "{log:?}");
    assert!(
        log.iter()
            .any(|a| a.starts_with("Applied { sequence: 1, step: ")
                && a.contains(&format!("step: {change_step},"))),
        "{log:?}"
    );
    assert!(
        log.iter()
            .any(|a| a.contains("sequence: 2") && a.contains("too late")),
        "{log:?}"
    );
    assert!(
        log.iter()
            .any(|a| a.contains("sequence: 3") && a.contains("modes[0]")),
        "{log:?}"
    );
    // in process: the targets change at the same boundary
    let (expected, _) = reference_run(periods, targets, |step, lab, _| {
        if step == change_step {
            lab.targets = changed;
        }
    });
    let got: Vec<String> = std::fs::read_to_string(&traj)
        .unwrap()
        .lines()
        .skip(1)
        .map(String::from)
        .collect();
    assert_eq!(got, expected, "trajectory with the set-point change");
    // the lateral stress follows the new target
    let last_step: u64 = got
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let s11 = stress_at(&got, last_step)[0];
    assert!((s11 - 1.1).abs() < 0.05, "sigma11 = {s11} after the change");
    let _ = std::fs::remove_dir_all(&dir);
}
