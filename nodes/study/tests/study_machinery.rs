//! The study machinery on a tiny specimen (120 disks of A4 at sigma22/sigma11 = 1.4): a
//! time-step sweep with the other knobs at the reference gives a cost that falls and an error
//! that grows with `c`, at a fitted order in [1.5, 2.5] (velocity Verlet is second order: measured 1.82); and each method pushed past its
//! limit fails cleanly, naming the cause and the knob: a time step beyond the stability limit
//! (blow-up), servo gains that oscillate, tolerances below round-off (refused), probes below
//! the noise floor.

use std::path::Path;

use dem_study::runner::FailureKind;
use dem_study::study::{SettingResult, SweepResult};
use dem_study::{Knob, RunOptions, StudyFile, run_study};

const CAMPAIGN: &str = r#"
name = "tiny"
family = "A4"
output = "runs"
[specimen]
particles = 120
seed = 3
[investigation]
stress_ratios = [1.4]
[probes]
directions = 4
levels = [2]
"#;

const STUDY: &str = r#"
name = "tiny_study"
output = "out"
campaign = "campaign.toml"
[probes]
directions = 4
levels = [4]
control = true

[[sweep]]
knob = "time_step.c"
from = "reference"
values = [0.075, 0.1, 0.15, 0.2]

[[sweep]]
knob = "time_step.c"
values = [1.5]

[[sweep]]
knob = "servo.relax_periods"
values = [0.3, 20.0]

[[sweep]]
knob = "equilibrium.all"
values = [1e-15]

[[sweep]]
knob = "probes.amplitude"
values = [1e-9, 1e-3]
"#;

fn sweep(r: &dem_study::StudyResult, k: usize) -> &SweepResult {
    &r.sweeps[k]
}

fn failure(s: &SettingResult) -> (FailureKind, String) {
    s.failure
        .clone()
        .unwrap_or_else(|| panic!("setting {} should have failed: {s:?}", s.value))
}

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::write(dir.join(name), text).expect("writing a fixture");
}

#[test]
fn sweeps_converge_and_methods_fail_where_they_should() {
    let dir = tempfile::tempdir().expect("temp dir");
    write(dir.path(), "campaign.toml", CAMPAIGN);
    write(dir.path(), "study.toml", STUDY);
    let file = StudyFile::load(&dir.path().join("study.toml")).expect("study file");
    let opts = RunOptions {
        workers: 2,
        on_event: &|_| {},
    };
    let result = run_study(&file, &opts).expect("study");

    // 1. the time step alone: cost falls, error grows, at a steady order
    let c = sweep(&result, 0);
    assert_eq!(c.knob, Knob::TimeStep);
    for s in &c.settings {
        assert!(
            s.usable(),
            "c = {} should be usable: {:?}",
            s.value,
            s.failure
        );
    }
    for w in c.settings.windows(2) {
        assert!(
            w[1].steps < w[0].steps,
            "steps must fall with c: {} -> {}",
            w[0].steps,
            w[1].steps
        );
        let (e0, e1) = (w[0].error().unwrap(), w[1].error().unwrap());
        assert!(
            e1 > e0,
            "error must grow with c: {e0:e} at {} -> {e1:e} at {}",
            w[0].value,
            w[1].value
        );
    }
    let order = c.order.expect("an order for the time-step sweep");
    eprintln!(
        "time-step sweep: errors {:?}, order {order:.2}",
        c.settings.iter().map(|s| s.error()).collect::<Vec<_>>()
    );
    assert!(
        (1.5..=2.5).contains(&order),
        "order of convergence in c: {order}"
    );

    // 2. beyond the stability limit: a blow-up naming the time-step knob
    let (kind, msg) = failure(&sweep(&result, 1).settings[0]);
    assert_eq!(kind, FailureKind::BlowUp, "{msg}");
    assert!(msg.contains("time_step.c"), "{msg}");

    // 3. servo gains that oscillate: detected and named; the sane gain works
    let relax = &sweep(&result, 2).settings;
    let (kind, msg) = failure(&relax[0]);
    assert_eq!(kind, FailureKind::ServoOscillation, "{msg}");
    assert!(msg.contains("servo."), "{msg}");
    assert!(relax[1].usable(), "{:?}", relax[1].failure);

    // 4. tolerances below round-off: refused, naming the field and the range
    let (kind, msg) = failure(&sweep(&result, 3).settings[0]);
    assert_eq!(kind, FailureKind::InvalidSetting, "{msg}");
    assert!(msg.contains("equilibrium."), "{msg}");

    // 5. probes below the noise floor are flagged; a probe above it is close to S dsigma
    let amp = &sweep(&result, 4).settings;
    assert!(
        amp[0].below_noise_floor,
        "a 1e-9 P probe must be below the noise floor"
    );
    assert!(!amp[1].below_noise_floor);
    let departure = amp[1].error().expect("departure from S dsigma");
    assert!(
        departure < 0.1,
        "a 1e-3 P probe is elastic within 10%: {departure}"
    );
    assert!(amp[0].error().unwrap_or(f64::INFINITY) > departure);

    // outputs: charts, CSV, summary
    let files = dem_study::outputs::write_outputs(&result, &file.output).expect("outputs");
    for f in &files {
        assert!(
            f.metadata().map(|m| m.len() > 0).unwrap_or(false),
            "{}",
            f.display()
        );
    }
    assert!(file.output.join("time_step_c.png").exists());

    // a second run reads every setting back instead of running it again
    let again = run_study(&file, &opts).expect("study, resumed");
    assert_eq!(
        again, result,
        "a resumed study must reproduce the first bit for bit"
    );
}
