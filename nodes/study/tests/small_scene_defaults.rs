//! The default numerical settings of the small scene (launch_scripts/small_campaign.toml,
//! chosen from the charts of launch_scripts/study_small.toml) keep the probe strains within the
//! stated bound, 1% of |deps| (aggregate relative error), of a tight reference on the scene's
//! second investigation point: all the chosen settings together, not one knob at a time.
//! The reference is the study's (c = 0.05, ramp 0.0625 P/t0, tolerances 1e-5, the servo
//! consulted every step). The paper scene's check is the ignored test below.

use std::path::{Path, PathBuf};

use dem_study::{RunOptions, StudyFile, run_study};

fn launch_scripts() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_scripts")
}

/// Runs the scene's own settings (one setting: its own `c`) against the reference; returns the
/// error.
fn defaults_error(campaign: &str, point: usize) -> f64 {
    let dir = tempfile::tempdir().expect("temp dir");
    let campaign_path = launch_scripts().join(campaign);
    let resolved = dem_orchestrator::campaign::CampaignFile::load(&campaign_path)
        .and_then(|f| f.resolve())
        .expect("the scene resolves");
    let c = resolved.preparation.time_step.c;
    // the reference's ramp is 0.0625 P/t0 whatever the scene's ramp rate
    let ramp_factor = 0.0625 / resolved.ramp_rate;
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
    let e = defaults_error("small_campaign.toml", 1);
    assert!(
        e <= 0.01,
        "deps error of the small scene's defaults {e:e} > 1%"
    );
}

#[test]
#[ignore = "the paper scene: 5600 disks, about 5 minutes on 2 cores (measured 0.52%)"]
fn paper_scene_defaults_meet_the_bound() {
    let e = defaults_error("paper_campaign.toml", 3);
    assert!(
        e <= 0.01,
        "deps error of the paper scene's defaults {e:e} > 1%"
    );
}
