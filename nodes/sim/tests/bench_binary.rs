//! The `dem-bench` binary on a small packing written here: the independent engines' mode with
//! the compute loops timed in the same run, the tiled copy timed against the packing itself,
//! and the refusals of flags that lack what they need.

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

/// The lattice file in a temporary directory of its own, removed when dropped.
struct Lattice {
    dir: PathBuf,
    data: String,
}

impl Lattice {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("dem-bench-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary directory");
        let data = write_lattice(&dir)
            .to_str()
            .expect("a UTF-8 path")
            .to_string();
        Lattice { dir, data }
    }
}

impl Drop for Lattice {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

/// Runs dem-bench on `lattice` with `args`, expecting success.
fn bench_ok(lattice: &Lattice, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--data", lattice.data.as_str()];
    all.extend_from_slice(args);
    let out = bench(&all);
    assert!(
        out.status.success(),
        "dem-bench failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    last_json(&out)
}

/// Runs dem-bench on `lattice` with `args`, expecting a refusal; returns its stderr.
fn bench_refused(lattice: &Lattice, args: &[&str]) -> String {
    let mut all = vec!["--data", lattice.data.as_str()];
    all.extend_from_slice(args);
    let out = bench(&all);
    assert!(!out.status.success(), "dem-bench accepted {args:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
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
    let lattice = Lattice::new("independent");
    let v = bench_ok(
        &lattice,
        &[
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
        ],
    );
    let (combined, lockstep) = (
        number(&v, "combined_speedup"),
        number(&v, "lockstep_speedup"),
    );
    // lock step waits for the slower engine in every block: never above the combined figure
    assert!(lockstep > 0.0 && lockstep <= combined + 1e-12, "{v}");
    for name in ["sqrt", "fma"] {
        let loop_speedup = number(&v, &format!("{name}_speedup"));
        assert!(loop_speedup.is_finite() && loop_speedup > 0.0, "{v}");
        for (figure, value) in [("combined", combined), ("lockstep", lockstep)] {
            let share = number(&v, &format!("{figure}_share_of_{name}"));
            assert!(
                (share - value / loop_speedup).abs() < 1e-9 * share,
                "{figure}: {v}"
            );
        }
    }
}

#[test]
fn calibrate_in_run_without_blocks_names_the_flags_it_needs() {
    let lattice = Lattice::new("refusal");
    let err = bench_refused(&lattice, &["--steps", "10", "--calibrate-in-run"]);
    for flag in [
        "--calibrate-in-run",
        "--paired-blocks",
        "--independent-blocks",
    ] {
        assert!(err.contains(flag), "{err}");
    }
}

#[test]
fn a_tiled_copy_is_timed_against_the_packing_over_the_same_particle_steps() {
    let lattice = Lattice::new("tiled");
    let v = bench_ok(
        &lattice,
        &[
            "--steps",
            "40",
            "--warmup",
            "5",
            "--run-steps",
            "5",
            "--paired-blocks",
            "10",
            "--against-replicate",
            "3",
        ],
    );
    assert_eq!(v["particles"], 100, "{v}");
    assert_eq!(v["tiled_particles"], 900, "{v}");
    let (small, tiled) = (
        number(&v, "ns_per_particle_step"),
        number(&v, "tiled_ns_per_particle_step"),
    );
    assert!(small > 0.0 && tiled > 0.0, "{v}");
    let ratio = number(&v, "cost_ratio");
    assert!((ratio - tiled / small).abs() < 1e-9 * ratio, "{v}");
    assert!(number(&v, "median_round_ratio") > 0.0, "{v}");

    let err = bench_refused(
        &lattice,
        &[
            "--steps",
            "10",
            "--paired-blocks",
            "5",
            "--against-replicate",
            "1",
        ],
    );
    assert!(
        err.contains("--against-replicate") && err.contains("between 2 and 16"),
        "{err}"
    );
}
