//! Runs the probe set of a study at one setting: every probe from a copy of the lab at the
//! investigation point, several probes at a time, each on one engine thread (the engine is
//! bit-identical for any thread count, so the results do not depend on `workers`).

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Result, anyhow};
use dem_orchestrator::campaign::{ProbeKey, Resolved};
use dem_sim::error::SimError;
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::InProcess;
use serde::{Deserialize, Serialize};

use crate::settings::Settings;
use crate::specimen::InvestigationPoint;

/// How a probe run ended when it did not produce a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The integration diverged (time step beyond the stability limit).
    BlowUp,
    /// The servo made the cell oscillate.
    ServoOscillation,
    /// The settings were refused (a parameter out of range).
    InvalidSetting,
    /// A probe did not reach equilibrium within its budget.
    NotConverged,
    /// Not run: an earlier probe of the setting failed (`stop_on_failure`).
    Skipped,
    /// Anything else.
    Other,
}

/// One probe at one setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeRun {
    /// The probe.
    pub key: ProbeKey,
    /// The spec it ran with.
    pub spec: ProbeSpec,
    /// Strain increment `[de11, de22, de12]`, compression positive (`None` if it failed).
    pub deps: Option<[f64; 3]>,
    /// Whether it reached equilibrium within its budget.
    pub converged: bool,
    /// Steps taken.
    pub steps: u64,
    /// Wall time, s.
    pub wall_seconds: f64,
    /// The equilibrium measures at the end (`None` if it failed).
    pub equilibrium: Option<dem_sim::diagnostics::EquilibriumReport>,
    /// Why it failed, if it did.
    pub failure: Option<(FailureKind, String)>,
    /// The probe's overshoot, lag, peak strain rate and kinetic energy (`None` if it failed;
    /// serde default: settings cached before it existed load with `None`).
    #[serde(default)]
    pub excursion: Option<dem_sim::probe_trace::ProbeExcursion>,
}

/// Classifies an engine error.
pub fn failure_kind(e: &SimError) -> FailureKind {
    match e {
        SimError::BlowUp { .. } => FailureKind::BlowUp,
        SimError::InvalidParameter { .. } => FailureKind::InvalidSetting,
        SimError::ServoOscillation { .. } => FailureKind::ServoOscillation,
        _ => FailureKind::Other,
    }
}

/// The probes of the set: the control probe (if asked) and `levels x directions` of the
/// campaign's rose definitions.
pub fn probe_set(point: usize, set: &crate::spec::StudyProbes) -> Vec<ProbeKey> {
    let mut keys = Vec::new();
    if set.control {
        keys.push(ProbeKey {
            point,
            direction: 0,
            level: 0,
            large: false,
        });
    }
    for &level in &set.levels {
        for direction in 0..set.directions {
            keys.push(ProbeKey {
                point,
                direction,
                level,
                large: false,
            });
        }
    }
    keys
}

/// A campaign whose rose has `directions` directions (the study's sub-rose).
pub fn with_directions(campaign: &Resolved, directions: u32) -> Resolved {
    let mut c = campaign.clone();
    c.probes.directions = directions;
    c
}

/// How a probe set is run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunControl {
    /// Probes at a time (each on one engine thread).
    pub workers: usize,
    /// Skip the remaining probes once one fails or does not converge.
    pub stop_on_failure: bool,
}

/// Runs `keys` at `settings` from `point`.
pub fn run_probes(
    campaign: &Resolved,
    point: &InvestigationPoint,
    keys: &[ProbeKey],
    settings: &Settings,
    baseline: &Settings,
    control: RunControl,
    on_done: &(dyn Fn(&ProbeRun) + Sync),
) -> Result<Vec<ProbeRun>> {
    let RunControl {
        workers,
        stop_on_failure,
    } = control;
    let failed = std::sync::atomic::AtomicBool::new(false);
    let max_inertia = campaign.biaxial.servo_max_inertia;
    let mut template = point.lab.clone();
    let steps_scale = match settings.apply(&mut template, baseline.c, max_inertia) {
        Ok(s) => s,
        Err(e) => {
            let text = format!("{e:#}");
            return Ok(keys
                .iter()
                .map(|k| ProbeRun {
                    key: *k,
                    spec: campaign.probe_spec(k),
                    deps: None,
                    converged: false,
                    steps: 0,
                    wall_seconds: 0.0,
                    equilibrium: None,
                    failure: Some((FailureKind::InvalidSetting, text.clone())),
                    excursion: None,
                })
                .collect());
        }
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<ProbeRun>>> = Mutex::new(vec![None; keys.len()]);
    let workers = workers.clamp(1, keys.len().max(1));
    let pool_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
                    Ok(p) => p,
                    Err(e) => {
                        if let Ok(mut slot) = pool_error.lock() {
                            *slot = Some(anyhow!("creating an engine thread pool: {e}"));
                        }
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(key) = keys.get(i) else { break };
                    let spec = settings.probe_spec(campaign, key, baseline.ramp_rate, steps_scale);
                    let run = if stop_on_failure && failed.load(Ordering::SeqCst) {
                        ProbeRun {
                            key: *key,
                            spec,
                            deps: None,
                            converged: false,
                            steps: 0,
                            wall_seconds: 0.0,
                            equilibrium: None,
                            failure: Some((
                                FailureKind::Skipped,
                                "skipped: an earlier probe of this setting failed".into(),
                            )),
                            excursion: None,
                        }
                    } else {
                        let run = pool.install(|| run_one(&template, key, spec));
                        on_done(&run);
                        run
                    };
                    if !run.converged {
                        failed.store(true, Ordering::SeqCst);
                    }
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(run);
                    }
                }
            });
        }
    });
    if let Some(e) = pool_error.into_inner().ok().flatten() {
        return Err(e);
    }
    let results = results
        .into_inner()
        .map_err(|_| anyhow!("a probe thread panicked"))?;
    results
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.ok_or_else(|| anyhow!("probe {i} of the set was not run")))
        .collect()
}

/// Why a probe that ended out of budget did not converge: the measures against the criteria,
/// and what the pattern points to.
pub fn not_converged_detail(run: &ProbeRun) -> String {
    let Some(e) = run.equilibrium else {
        return format!("probe {} did not converge", run.key.id());
    };
    let c = &run.spec.criteria;
    let mut text = format!(
        "probe {} did not converge within {} steps: force {:.3e} (tol {:.1e}), torque {:.3e} \
         (tol {:.1e}), stress {:.3e} (tol {:.1e}), kinetic {:.3e} (tol {:.1e})",
        run.key.id(),
        run.steps,
        e.force,
        c.force,
        e.torque,
        c.torque,
        e.stress,
        c.stress,
        e.kinetic,
        c.kinetic
    );
    if (e.force > 10.0 * c.force || e.torque > 10.0 * c.torque) && e.kinetic <= c.kinetic {
        text.push_str(
            "; unbalanced forces far above tolerance while the kinetic energy at full steps is \
             below it: the signature of a bounded period-2 numerical oscillation, i.e. a time \
             step beyond the stability limit of the packing (lower `time_step.c`)",
        );
    } else if e.stress > c.stress && e.force <= c.force {
        text.push_str(
            "; the stress error remains: the servo is too slow (lower `servo.relax_periods`)",
        );
    } else {
        text.push_str("; raise `probes.max_steps` or loosen the tolerances (`equilibrium.*`)");
    }
    text
}

fn run_one(template: &dem_sim::programme::Lab, key: &ProbeKey, spec: ProbeSpec) -> ProbeRun {
    let mut lab = template.clone();
    let mut ctl = InProcess(lab.servo.clone());
    let started = Instant::now();
    let start_step = lab.sim.step;
    let out = lab.probe_with(&mut ctl, &spec);
    let wall_seconds = started.elapsed().as_secs_f64();
    match out {
        Ok(o) => ProbeRun {
            key: *key,
            spec,
            deps: Some(o.deps),
            converged: o.converged,
            steps: o.steps,
            wall_seconds,
            equilibrium: Some(o.equilibrium),
            failure: None,
            excursion: Some(o.excursion),
        },
        Err(e) => ProbeRun {
            key: *key,
            spec,
            deps: None,
            converged: false,
            steps: lab.sim.step - start_step,
            wall_seconds,
            equilibrium: None,
            failure: Some((failure_kind(&e), e.to_string())),
            excursion: None,
        },
    }
}
