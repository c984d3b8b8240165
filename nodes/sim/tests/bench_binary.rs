//! The `dem-bench` binary on a small packing written here: the independent engines' mode with
//! the compute loops timed in the same run, and the refusal of `--calibrate-in-run` without
//! blocks to time them between.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A 10 x 10 square lattice of disks of diameters 1.0 and 0.96 (alternating), 1.0 apart, in a
/// periodic square box: every neighbour pair touches or nearly does.
fn write_lattice(dir: &Path) -> PathBuf {
    let n = 10;
    let mut atoms = String::new();
    for k in 0..n * n {
        let (x, y) = ((k % n) as f64 + 0.5, (k / n) as f64 + 0.5);
        let d = if (k % n + k / n) % 2 == 0 { 1.0 } else { 0.96 };
        atoms.push_str(&format!("{} 1 {d} 1.0 {x} {y} 0 0 0 0\n", k + 1));
    }
    let text = format!(
        "LAMMPS data file written by the dem-bench test\n\n{} atoms\n1 atom types\n\n0 {n} xlo xhi\n0 {n} ylo yhi\n-0.5 0.5 zlo zhi\n\nAtoms # sphere\n\n{atoms}",
        n * n
    );
    let path = dir.join("lattice.data");
    std::fs::write(&path, text).expect("writing the lattice file");
    path
}

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dem-bench"))
        .args(args)
        .output()
        .expect("running dem-bench")
}

fn last_json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().expect("a JSON line on stdout");
    serde_json::from_str(line).expect("the last line is JSON")
}

fn number(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing from {v}"))
}

#[test]
fn independent_engines_report_their_share_of_the_loops_of_the_same_run() {
    let dir = std::env::temp_dir().join(format!("dem-bench-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let data = write_lattice(&dir);
    let data = data.to_str().expect("a UTF-8 path");
    let out = bench(&[
        "--data",
        data,
        "--threads",
        "2",
        "--steps",
        "60",
        "--warmup",
        "10",
        "--run-steps",
        "5",
        "--independent-blocks",
        "10",
        "--calibrate-in-run",
    ]);
    assert!(
        out.status.success(),
        "dem-bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = last_json(&out);
    let (combined, lockstep) = (
        number(&v, "combined_speedup"),
        number(&v, "lockstep_speedup"),
    );
    // lock step waits for the slower engine in every block: never above the combined figure
    assert!(lockstep > 0.0 && lockstep <= combined + 1e-12, "{v}");
    for name in ["sqrt", "fma"] {
        let loop_speedup = number(&v, &format!("{name}_speedup"));
        assert!(loop_speedup.is_finite() && loop_speedup > 0.0, "{v}");
        let share = number(&v, &format!("combined_share_of_{name}"));
        assert!(
            (share - combined / loop_speedup).abs() < 1e-9 * share,
            "{v}"
        );
        let share = number(&v, &format!("lockstep_share_of_{name}"));
        assert!(
            (share - lockstep / loop_speedup).abs() < 1e-9 * share,
            "{v}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrate_in_run_without_blocks_names_the_flags_it_needs() {
    let dir = std::env::temp_dir().join(format!("dem-bench-refusal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let data = write_lattice(&dir);
    let out = bench(&[
        "--data",
        data.to_str().expect("a UTF-8 path"),
        "--steps",
        "10",
        "--calibrate-in-run",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    for flag in [
        "--calibrate-in-run",
        "--paired-blocks",
        "--independent-blocks",
    ] {
        assert!(err.contains(flag), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
