//! The rigidity charts (`dem-rigidity`) on the 64-disk B4 network fixture of `dem-analysis`:
//! deterministic outputs, the boundary and the failures drawn, the committed figures of
//! `docs/figures/study/` what the command writes, and bad input refused with the field named.

use std::path::{Path, PathBuf};
use std::process::Command;

use dem_analysis::StiffnessOptions;
use dem_analysis::input::read_network;
use dem_analysis::rigidity::{RigidityKnob, RigiditySweep};
use dem_study::rigidity;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn fixture() -> PathBuf {
    repo().join("nodes/analysis/tests/fixtures/b4_64_network.json")
}

fn default_run(knob: RigidityKnob) -> rigidity::RigidityRun {
    let net = read_network(&fixture()).expect("the B4 fixture");
    let sweep = RigiditySweep {
        knob,
        values: rigidity::default_values(knob),
        kt_ratio: None,
        removed_fraction: 0.0,
        options: StiffnessOptions::default(),
    };
    rigidity::run("B4, 64 disks", &net, &sweep).expect("sweep")
}

#[test]
fn charts_are_deterministic_and_show_the_boundary() {
    for (knob, needles) in [
        (
            RigidityKnob::KtRatio,
            &[
                "stops below K_T/K_N = 6.9e-8",
                "77 floppy, no C",
                "19 floppy",
                "floppy tolerance 1e-9",
            ][..],
        ),
        (
            RigidityKnob::RemovedFraction,
            &[
                "floppy from 16% removed (z* 2.981; rigid at 3.037)",
                "z* = 3 (frictional isostatic), interpolated",
                "2 floppy",
            ][..],
        ),
    ] {
        let run = default_run(knob);
        let a = tempfile::tempdir().expect("temp dir");
        let b = tempfile::tempdir().expect("temp dir");
        let fa = rigidity::write_outputs(&run, a.path()).expect("outputs");
        let fb = rigidity::write_outputs(&default_run(knob), b.path()).expect("outputs");
        assert_eq!(fa.len(), 4);
        for (x, y) in fa.iter().zip(&fb) {
            let (bx, by) = (
                std::fs::read(x).expect("read"),
                std::fs::read(y).expect("read"),
            );
            assert!(!bx.is_empty());
            assert!(bx == by, "{} differs between two runs", x.display());
        }
        let stem = knob.file_stem();
        let svg = std::fs::read_to_string(a.path().join(format!("{stem}.svg"))).expect("svg");
        for n in needles {
            assert!(svg.contains(n), "`{n}` missing from {stem}.svg");
        }
        let png = std::fs::read(a.path().join(format!("{stem}.png"))).expect("png");
        assert_eq!(&png[1..4], b"PNG");
        // the committed figure and data are what the command writes
        for ext in ["svg", "csv"] {
            let committed = repo().join(format!("docs/figures/study/{stem}.{ext}"));
            let fresh = a.path().join(format!("{stem}.{ext}"));
            assert!(
                std::fs::read(&committed).expect("committed figure")
                    == std::fs::read(&fresh).expect("fresh"),
                "{} is stale: rerun dem-rigidity (docs/speed_accuracy.md)",
                committed.display()
            );
        }
    }
}

#[test]
fn csv_has_a_row_per_setting_with_the_counts() {
    let run = default_run(RigidityKnob::KtRatio);
    let csv = rigidity::csv(&run);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + run.sweep.values.len());
    assert!(lines[0].starts_with(
        "value,kt_ratio,removed_contacts,active_particles,active_contacts,z_star,dofs,constraints"
    ));
    assert!(
        lines[1].starts_with("1,1e0,0,58,95,3.275862,172,190,-18,0,0,"),
        "{}",
        lines[1]
    );
    let last = lines.last().expect("K_T = 0");
    assert!(
        last.starts_with("0,0e0,0,58,95,3.275862,172,95,77,77,"),
        "{last}"
    );
    assert!(last.contains(",FloppyModes,"), "{last}");
}

fn cli(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dem-rigidity"))
        .args(args)
        .output()
        .expect("dem-rigidity runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn command_refuses_bad_input_naming_the_field() {
    let net = fixture();
    let net = net.to_str().expect("utf-8 path");
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().to_str().expect("utf-8 path");
    let (ok, err) = cli(&["--network", net, "--out", out, "--values", "1,-1"]);
    assert!(!ok);
    assert!(
        err.contains("stiffness.kt_ratio.values[1] = -1: allowed 0..=1e3 (K_T / K_N)"),
        "{err}"
    );
    let (ok, err) = cli(&["--network", net, "--out", out, "--knob", "kt"]);
    assert!(!ok);
    assert!(
        err.contains("knob = kt: allowed `stiffness.kt_ratio` or `stiffness.removed_fraction`"),
        "{err}"
    );
    let (ok, err) = cli(&[
        "--network",
        net,
        "--out",
        out,
        "--knob",
        "stiffness.removed_fraction",
        "--kt-ratio",
        "-2",
    ]);
    assert!(!ok);
    assert!(
        err.contains("stiffness.kt_ratio = -2: allowed 0..=1e3"),
        "{err}"
    );
    let (ok, err) = cli(&["--network", "/nonexistent/net.json", "--out", out]);
    assert!(!ok);
    assert!(err.contains("/nonexistent/net.json"), "{err}");
    // a good run writes the four files
    let (ok, err) = cli(&["--network", net, "--out", out, "--values", "1,0"]);
    assert!(ok, "{err}");
    for ext in ["json", "csv", "svg", "png"] {
        assert!(
            dir.path()
                .join(format!("stiffness_kt_ratio.{ext}"))
                .is_file()
        );
    }
}
