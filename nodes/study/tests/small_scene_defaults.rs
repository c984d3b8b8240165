//! The default numerical settings of the small scene (launch_scripts/small_campaign.toml,
//! chosen from the charts of launch_scripts/study_small.toml) keep the probe strains within the
//! stated bound, 1% of |deps| (aggregate relative error), of a tight reference on the scene's
//! second investigation point: all the chosen settings together, not one knob at a time.
//! The reference is the study's (c = 0.05, tolerances 10x tighter than the scene's, the servo
//! consulted every step) with a slow probe ramp: for the small scene the slowest ramp of the
//! rate studies, 0.0039 P/t0, which with the scenes' proportional probe servo is the
//! quasi-static limit at 1000 disks. The paper scene's check is the ignored test below; its
//! reference ramp is 0.0156 P/t0, because at 5600 disks every setting, however slow its ramp,
//! differs from a 0.0039 reference by about 1% (docs/speed_accuracy.md, study_paper.toml).

use std::path::{Path, PathBuf};

use dem_study::{RunOptions, StudyFile, run_study};

fn launch_scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_scripts")
}

/// Runs the scene's own settings (one setting: its own `c`) against the reference with a probe
/// ramp of `reference_ramp` (P/t0); returns the error.
fn defaults_error(campaign: &str, point: usize, reference_ramp: f64) -> f64 {
    let dir = tempfile::tempdir().expect("temp dir");
    let campaign_path = launch_scripts().join(campaign);
    let resolved = dem_orchestrator::campaign::CampaignFile::load(&campaign_path)
        .and_then(|f| f.resolve())
        .expect("the scene resolves");
    let c = resolved.preparation.time_step.c;
    let ramp_factor = reference_ramp / resolved.ramp_rate;
    assert!(
        resolved.probes.integral_factor == 0.0,
        "the scenes' probe servo is proportional (probes.integral_factor = 0)"
    );
    let text = format!(
        r#"
name = "defaults"
output = "{out}"
campaign = "{campaign}"
point = {point}
bound = 0.01
[probes]
directions = 8
levels = [2, 6]
[reference]
c = 0.05
ramp_rate_factor = {ramp_factor}
tolerance_factor = 0.1
control_period = 1
[[sweep]]
knob = "time_step.c"
values = [{c}]
"#,
        out = dir.path().join("out").display(),
        campaign = campaign_path.display(),
    );
    let study_path = dir.path().join("study.toml");
    std::fs::write(&study_path, text).expect("writing the study file");
    let file = StudyFile::load(&study_path).expect("study file");
    let result = run_study(
        &file,
        &RunOptions {
            workers: 2,
            on_event: &|_| {},
        },
    )
    .expect("study");
    let s = &result.sweeps[0].settings[0];
    assert!(s.usable(), "the defaults failed: {:?}", s.failure);
    let e = s.error().expect("an error");
    eprintln!(
        "{campaign}: deps error of the defaults {e:.3e} (deps_P {:?}, pi {:?} deg, xi {:?} deg, E_P {:?})",
        s.errors.deps_p, s.errors.pi_deg, s.errors.xi_deg, s.errors.e_p
    );
    e
}

#[test]
fn small_scene_defaults_meet_the_bound() {
    let e = defaults_error("small_campaign.toml", 1, 0.00390625);
    assert!(
        e <= 0.01,
        "deps error of the small scene's defaults {e:e} > 1%"
    );
}

#[test]
#[ignore = "the paper scene: 5600 disks, about 3 minutes on 2 cores (measured 0.54%)"]
fn paper_scene_defaults_meet_the_bound() {
    let e = defaults_error("paper_campaign.toml", 3, 0.015625);
    assert!(
        e <= 0.01,
        "deps error of the paper scene's defaults {e:e} > 1%"
    );
}
