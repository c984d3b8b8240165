//! A study run: the investigation point (cached), the tight reference (cached), then every
//! sweep, one setting at a time, each setting's result written to disk as soon as it is
//! known (a study that is stopped resumes where it was and loses nothing already computed).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use dem_orchestrator::campaign::{CampaignFile, ProbeKey, Resolved};
use dem_sim::checkpoint::{self, digest};
use serde::{Deserialize, Serialize};

use crate::measure::{self, Derived, Errors};
use crate::runner::{self, FailureKind, ProbeRun};
use crate::settings::Settings;
use crate::spec::{Knob, KnobValue, StudyFile};
use crate::specimen::{self, InvestigationPoint};

/// What happens during a study, for progress displays.
#[derive(Debug, Clone)]
pub enum Event {
    /// A stage of the specimen or of the reference started.
    Stage(String),
    /// A setting started: knob, value, number of probes.
    Setting(Knob, String, usize),
    /// A probe of the current setting finished: its id, steps, whether it converged, wall s.
    ProbeDone(String, u64, bool, f64),
    /// A setting finished (or was read from a previous run).
    SettingDone(Box<SettingResult>),
}

impl Event {
    fn probe_done(r: &ProbeRun) -> Event {
        Event::ProbeDone(r.key.id(), r.steps, r.converged, r.wall_seconds)
    }
}

/// The result of one setting of one knob.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingResult {
    /// The knob.
    pub knob: Knob,
    /// Its value.
    pub value: KnobValue,
    /// Every knob at this setting.
    pub settings: Settings,
    /// Sum of the probes' wall times (each on one engine thread), s: the cost.
    pub wall_seconds: f64,
    /// Sum of the probes' steps.
    pub steps: u64,
    /// Probes run.
    pub probes: usize,
    /// Probes that converged.
    pub converged: usize,
    /// The first failure of the setting (kind, message), if any probe failed.
    pub failure: Option<(FailureKind, String)>,
    /// Errors against the reference.
    pub errors: Errors,
    /// pi, xi, E_P of the setting's probes (or why not).
    pub derived: Result<Derived, String>,
    /// `|deps|` of the control probe, strain (the noise of a probe's duration).
    pub control_noise: Option<f64>,
    /// Amplitude knob: mean `|S dsigma|` of the probes, strain.
    pub elastic_strain: Option<f64>,
    /// Amplitude knob: the elastic strain is under 3 times the control noise, or the
    /// amplitude (in P) under 3 times the stress tolerance.
    pub below_noise_floor: bool,
    /// The probes.
    pub runs: Vec<ProbeRun>,
}

impl SettingResult {
    /// The error charted and bounded: the aggregate relative error of `deps` (for the
    /// amplitude knob, the departure from `S dsigma`).
    pub fn error(&self) -> Option<f64> {
        self.errors.deps
    }

    /// Servo commands of the probe set (one per control period of each probe).
    pub fn commands(&self) -> u64 {
        let period = self.settings.servo.control_period.max(1);
        self.runs.iter().map(|r| r.steps.div_ceil(period)).sum()
    }

    /// The modelled cost of the probe set in a campaign, in steps: its steps plus
    /// `command_steps` per servo command (the lock-step exchange with the servo process,
    /// expressed in steps of the specimen: [`crate::spec::CostModel::command_steps`]).
    pub fn model_cost(&self, command_steps: f64) -> f64 {
        self.steps as f64 + command_steps * self.commands() as f64
    }

    /// Whether the setting produced a usable result (no failure, every probe converged).
    pub fn usable(&self) -> bool {
        self.failure.is_none() && self.converged == self.probes && self.error().is_some()
    }
}

/// The finite-size result of one number of disks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SizeResult {
    /// Number of disks.
    pub particles: usize,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// pi, xi, E_P per seed (or why not).
    pub derived: Vec<Result<Derived, String>>,
    /// Mean and standard deviation over the seeds of pi (deg), xi (deg), E_P/P.
    pub mean_std: Option<[[f64; 2]; 3]>,
    /// Mean wall time of a seed's probe set, s.
    pub wall_seconds: f64,
}

/// One sweep's results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    /// The knob.
    pub knob: Knob,
    /// What the other knobs were set to.
    pub from: crate::spec::SweepBase,
    /// Every setting, in the order of the study file.
    pub settings: Vec<SettingResult>,
    /// Indices of the settings on the Pareto front (modelled cost against error).
    pub pareto: Vec<usize>,
    /// The cheapest setting whose error is within the bound.
    pub cheapest_within_bound: Option<usize>,
    /// Time-step knob: the fitted order `p` of `error ~ c^p` over the usable settings.
    pub order: Option<f64>,
    /// Finite-size results (knob `specimen.particles`).
    pub sizes: Vec<SizeResult>,
    /// Cost of a servo command in steps, in the cost model of the defaults.
    pub command_steps: f64,
}

/// Everything a study measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyResult {
    /// Study name.
    pub name: String,
    /// The campaign (resolved).
    pub campaign: String,
    /// Disks of the specimen.
    pub particles: usize,
    /// The investigation point's stress ratio.
    pub ratio: f64,
    /// The error bound of the defaults.
    pub bound: f64,
    /// The baseline settings (the campaign's).
    pub baseline: Settings,
    /// The reference settings.
    pub reference_settings: Settings,
    /// Wall time of the reference probe set, s.
    pub reference_wall_seconds: f64,
    /// pi, xi, E_P of the reference.
    pub reference_derived: Result<Derived, String>,
    /// The stiffness's floppy modes at the point (0 for a rigid network).
    pub floppy_modes: usize,
    /// Estimated stability limit of `c` (two-disk modes).
    pub c_limit_estimate: f64,
    /// The critical `c` measured on the point by bisection (largest stable, smallest unstable
    /// factor; `dem_sim::stability_probe`), when a sweep varies the time step; or why not.
    pub critical_c: Option<Result<[f64; 2], String>>,
    /// The sweeps.
    pub sweeps: Vec<SweepResult>,
}

/// Options of a run.
pub struct RunOptions<'a> {
    /// Probes run at a time.
    pub workers: usize,
    /// Progress callback.
    pub on_event: &'a (dyn Fn(Event) + Sync),
}

/// The files of a study under its output directory.
pub struct Layout {
    /// The output directory.
    pub root: PathBuf,
}

impl Layout {
    /// Cache of points and references.
    pub fn cache(&self) -> PathBuf {
        self.root.join("cache")
    }
    /// One file per finished setting.
    pub fn settings(&self) -> PathBuf {
        self.root.join("settings")
    }
}

/// Kind name of cached probe runs.
const RUNS_KIND: &str = "study_runs";

/// The resolved campaign of a study file.
pub fn resolve_campaign(file: &StudyFile) -> Result<Resolved> {
    let campaign = CampaignFile::load(&file.campaign)?
        .resolve()
        .with_context(|| format!("campaign {}", file.campaign.display()))?;
    if file.point >= campaign.stress_ratios.len() {
        return Err(crate::spec::bad(
            "point",
            file.point,
            format!(
                "0..{} (the campaign's investigation.stress_ratios)",
                campaign.stress_ratios.len()
            ),
        ));
    }
    Ok(runner::with_directions(&campaign, file.probes.directions))
}

/// Runs (or resumes) the study.
pub fn run_study(file: &StudyFile, opts: &RunOptions) -> Result<StudyResult> {
    let campaign = resolve_campaign(file)?;
    let layout = Layout {
        root: file.output.clone(),
    };
    for d in [layout.root.clone(), layout.cache(), layout.settings()] {
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    }
    let ratio = campaign.stress_ratios[file.point];
    let say = |s: &str| (opts.on_event)(Event::Stage(s.to_string()));
    let point = specimen::investigation_point(&campaign, ratio, &layout.cache(), |s| say(s))?;
    let stiffness = specimen::point_stiffness(&point)?;
    let pressure = campaign.preparation.scale.pressure;
    let keys = runner::probe_set(file.point, &file.probes);
    let baseline = Settings::baseline(&campaign);
    let reference_settings = Settings::reference(&campaign, &file.reference);
    say("reference");
    let reference = cached_runs(
        &layout.cache().join(format!(
            "reference_{}.json",
            &digest(&(
                &reference_settings,
                &keys,
                specimen::point_key(&campaign, ratio)
            ))[..16]
        )),
        || {
            runner::run_probes(
                &campaign,
                &point,
                &keys,
                &reference_settings,
                &baseline,
                runner::RunControl {
                    workers: opts.workers,
                    stop_on_failure: false,
                },
                &|r| (opts.on_event)(Event::probe_done(r)),
            )
        },
    )?;
    if let Some(bad) = reference
        .iter()
        .find(|r| !r.converged || r.failure.is_some())
    {
        return Err(anyhow!(
            "the reference probe {} did not converge ({}): loosen the reference \
             (reference.tolerance_factor) or raise probes.max_steps of the campaign",
            bad.key.id(),
            bad.failure
                .as_ref()
                .map_or("out of budget".to_string(), |f| f.1.clone())
        ));
    }
    let reference_derived = measure::derive(&reference, &stiffness, pressure);
    let plastic_floor = 3.0 * measure::control_noise(&reference).unwrap_or(0.0);
    let ctx = Context_ {
        campaign: &campaign,
        point: &point,
        keys: &keys,
        baseline: &baseline,
        reference: &reference,
        reference_derived: reference_derived.as_ref().ok(),
        stiffness: &stiffness,
        plastic_floor,
        layout: &layout,
        opts,
        pressure,
        stop_on_failure: file.stop_on_failure,
    };
    let mut sweeps = Vec::new();
    for (i, sweep) in file.sweep.iter().enumerate() {
        if sweep.knob == Knob::Particles {
            sweeps.push(run_sizes(&ctx, file, i)?);
            continue;
        }
        let mut settings = Vec::new();
        for (k, value) in sweep.values.iter().enumerate() {
            let field = format!("sweep[{i}].values[{k}]");
            let from = match sweep.from {
                crate::spec::SweepBase::Baseline => &baseline,
                crate::spec::SweepBase::Reference => &reference_settings,
            };
            let s = from.with(sweep.knob, value, &field)?;
            settings.push(run_setting(&ctx, sweep.knob, value, s)?);
        }
        let command_steps = file.cost.command_steps(campaign.preparation.gas.particles);
        let mut summary = summarise(sweep.knob, settings, file.bound, command_steps);
        summary.from = sweep.from;
        sweeps.push(summary);
    }
    let law = point.lab.sim.law;
    let critical_c = file
        .sweep
        .iter()
        .any(|s| s.knob == Knob::TimeStep)
        .then(|| {
            say("critical time step");
            let mut spec = dem_sim::stability_probe::CriticalStepSpec {
                servo: campaign.preparation.servo.clone(),
                max_inertia: campaign.biaxial.servo_max_inertia,
                ..Default::default()
            };
            spec.servo.control_period = campaign.preparation.servo.control_period;
            dem_sim::stability_probe::measure_critical_c(&point.lab, &spec)
                .map(|c| [c.c_critical, c.c_unstable])
                .map_err(|e| e.to_string())
        });
    Ok(StudyResult {
        name: file.name.clone(),
        campaign: campaign.name.clone(),
        particles: campaign.preparation.gas.particles,
        ratio,
        bound: file.bound,
        baseline,
        reference_settings,
        reference_wall_seconds: reference.iter().map(|r| r.wall_seconds).sum(),
        reference_derived,
        floppy_modes: stiffness.floppy_modes.len(),
        c_limit_estimate: dem_sim::stability::estimate(&law, point.lab.sim.particles.min_mass())
            .c_limit,
        critical_c,
        sweeps,
    })
}

/// What every setting of a study shares.
struct Context_<'a> {
    campaign: &'a Resolved,
    point: &'a InvestigationPoint,
    keys: &'a [ProbeKey],
    baseline: &'a Settings,
    reference: &'a [ProbeRun],
    reference_derived: Option<&'a Derived>,
    stiffness: &'a dem_analysis::Stiffness,
    plastic_floor: f64,
    layout: &'a Layout,
    opts: &'a RunOptions<'a>,
    pressure: f64,
    stop_on_failure: bool,
}

fn cached_runs(path: &Path, run: impl FnOnce() -> Result<Vec<ProbeRun>>) -> Result<Vec<ProbeRun>> {
    if path.exists() {
        return checkpoint::load(path, RUNS_KIND)
            .with_context(|| format!("reading the cached probe runs {}", path.display()));
    }
    let runs = run()?;
    checkpoint::save(path, &runs, RUNS_KIND)
        .with_context(|| format!("caching the probe runs in {}", path.display()))?;
    Ok(runs)
}

fn run_setting(
    ctx: &Context_,
    knob: Knob,
    value: &KnobValue,
    settings: Settings,
) -> Result<SettingResult> {
    let key = digest(&(
        knob,
        value,
        &settings,
        ctx.keys,
        specimen::point_key(ctx.campaign, ctx.point.ratio),
    ));
    let path = ctx
        .layout
        .settings()
        .join(format!("{}_{}.json", knob.file_stem(), &key[..16]));
    (ctx.opts.on_event)(Event::Setting(knob, value.to_string(), ctx.keys.len()));
    // the probe runs are cached; every measure is recomputed from them
    let runs = cached_runs(&path, || {
        runner::run_probes(
            ctx.campaign,
            ctx.point,
            ctx.keys,
            &settings,
            ctx.baseline,
            runner::RunControl {
                workers: ctx.opts.workers,
                stop_on_failure: ctx.stop_on_failure,
            },
            &|r| (ctx.opts.on_event)(Event::probe_done(r)),
        )
    })?;
    let failure = runs
        .iter()
        .filter_map(|r| r.failure.clone())
        .find(|f| f.0 != FailureKind::Skipped)
        .or_else(|| {
            runs.iter()
                .find(|r| r.failure.is_none() && !r.converged)
                .map(|r| (FailureKind::NotConverged, runner::not_converged_detail(r)))
        });
    let converged = runs.iter().filter(|r| r.converged).count();
    let derived = if knob == Knob::Amplitude {
        Err("not derived for the amplitude knob (all probes at one amplitude)".to_string())
    } else {
        measure::derive(&runs, ctx.stiffness, ctx.pressure)
    };
    let control_noise = measure::control_noise(&runs);
    let (errors, elastic_strain, below) = if knob == Knob::Amplitude {
        let (dep, mean) = measure::elastic_departure(&runs, ctx.stiffness);
        let e = Errors {
            deps: dep.map(|d| d.0),
            deps_max: dep.map(|d| d.1),
            ..Errors::default()
        };
        // below the floor: the elastic strain under three times the control probe's noise, or
        // the stress increment under three times the stress tolerance (the hold is satisfied
        // before the cell has responded)
        let amplitude = settings.amplitude.unwrap_or(0.0);
        let below = control_noise.is_some_and(|n| mean < 3.0 * n)
            || amplitude < 3.0 * settings.criteria.stress;
        (e, Some(mean), below)
    } else {
        (
            measure::errors(
                &runs,
                ctx.reference,
                ctx.stiffness,
                ctx.plastic_floor,
                derived.as_ref().ok(),
                ctx.reference_derived,
            ),
            None,
            false,
        )
    };
    let result = SettingResult {
        knob,
        value: value.clone(),
        settings,
        wall_seconds: runs.iter().map(|r| r.wall_seconds).sum(),
        steps: runs.iter().map(|r| r.steps).sum(),
        probes: runs.len(),
        converged,
        failure,
        errors,
        derived,
        control_noise,
        elastic_strain,
        below_noise_floor: below,
        runs,
    };
    (ctx.opts.on_event)(Event::SettingDone(Box::new(result.clone())));
    Ok(result)
}

fn run_sizes(ctx: &Context_, file: &StudyFile, index: usize) -> Result<SweepResult> {
    let sweep = &file.sweep[index];
    let seeds = if sweep.seeds.is_empty() {
        vec![ctx.campaign.preparation.gas.seed]
    } else {
        sweep.seeds.clone()
    };
    let mut sizes = Vec::new();
    for (k, v) in sweep.values.iter().enumerate() {
        let n = v.number(&format!("sweep[{index}].values[{k}]"))? as usize;
        let mut derived = Vec::new();
        let mut wall = 0.0;
        for &seed in &seeds {
            let mut c = ctx.campaign.clone();
            c.preparation.gas.particles = n;
            c.preparation.gas.seed = seed;
            (ctx.opts.on_event)(Event::Stage(format!("specimen of {n} disks, seed {seed}")));
            let point =
                specimen::investigation_point(&c, ctx.point.ratio, &ctx.layout.cache(), |_| {})?;
            let stiffness = specimen::point_stiffness(&point)?;
            let path = ctx.layout.settings().join(format!(
                "particles_{}.json",
                &digest(&(
                    n,
                    seed,
                    ctx.keys,
                    ctx.baseline,
                    specimen::point_key(&c, ctx.point.ratio)
                ))[..16]
            ));
            (ctx.opts.on_event)(Event::Setting(
                Knob::Particles,
                format!("{n} (seed {seed})"),
                ctx.keys.len(),
            ));
            let runs = cached_runs(&path, || {
                runner::run_probes(
                    &c,
                    &point,
                    ctx.keys,
                    ctx.baseline,
                    ctx.baseline,
                    runner::RunControl {
                        workers: ctx.opts.workers,
                        stop_on_failure: false,
                    },
                    &|r| (ctx.opts.on_event)(Event::probe_done(r)),
                )
            })?;
            wall += runs.iter().map(|r| r.wall_seconds).sum::<f64>();
            derived.push(measure::derive(&runs, &stiffness, ctx.pressure));
        }
        let ok: Vec<&Derived> = derived.iter().filter_map(|d| d.as_ref().ok()).collect();
        let mean_std = (!ok.is_empty()).then(|| {
            let stat = |f: &dyn Fn(&Derived) -> f64| {
                let m = ok.iter().map(|d| f(d)).sum::<f64>() / ok.len() as f64;
                let var = ok.iter().map(|d| (f(d) - m).powi(2)).sum::<f64>()
                    / (ok.len().max(2) - 1) as f64;
                [m, var.sqrt()]
            };
            [
                stat(&|d| d.pi_deg),
                stat(&|d| d.xi_deg),
                stat(&|d| d.e_p_over_p),
            ]
        });
        sizes.push(SizeResult {
            particles: n,
            seeds: seeds.clone(),
            derived,
            mean_std,
            wall_seconds: wall / seeds.len() as f64,
        });
    }
    Ok(SweepResult {
        knob: Knob::Particles,
        from: crate::spec::SweepBase::Baseline,
        settings: Vec::new(),
        pareto: Vec::new(),
        cheapest_within_bound: None,
        order: None,
        sizes,
        command_steps: 0.0,
    })
}

/// Pareto front, cheapest setting within the bound and (time step) the order of convergence.
pub fn summarise(
    knob: Knob,
    settings: Vec<SettingResult>,
    bound: f64,
    command_steps: f64,
) -> SweepResult {
    let usable: Vec<usize> = (0..settings.len())
        .filter(|&i| settings[i].usable() && !settings[i].below_noise_floor)
        .collect();
    // the default: the cheapest usable setting within the bound that is not next to a failed
    // setting in the sweep's order (a margin against the cliff where the method stops
    // working). Cheapest by the modelled cost of a campaign (`SettingResult::model_cost`):
    // deterministic, unlike wall time on a shared machine. `material.zeta` is a property of
    // the material, not a numerical knob, and `probes.amplitude` a property of the
    // experiment: both are charted, never chosen.
    let cost = |i: usize| settings[i].model_cost(command_steps);
    let pareto = pareto_front(
        &usable
            .iter()
            .map(|&i| (cost(i), settings[i].error().unwrap_or(f64::INFINITY)))
            .collect::<Vec<_>>(),
    )
    .into_iter()
    .map(|k| usable[k])
    .collect();
    let failed = |i: usize| !settings[i].usable();
    let cheapest_within_bound = usable
        .iter()
        .copied()
        .filter(|_| knob != Knob::Zeta && knob != Knob::Amplitude)
        .filter(|&i| settings[i].error().is_some_and(|e| e <= bound))
        .filter(|&i| !((i > 0 && failed(i - 1)) || (i + 1 < settings.len() && failed(i + 1))))
        .min_by(|&a, &b| {
            cost(a).total_cmp(&cost(b)).then(
                settings[a]
                    .error()
                    .unwrap_or(0.0)
                    .total_cmp(&settings[b].error().unwrap_or(0.0)),
            )
        });
    let order = (knob == Knob::TimeStep)
        .then(|| {
            let pts: Vec<(f64, f64)> = usable
                .iter()
                .filter_map(|&i| {
                    let e = settings[i].error()?;
                    (e > 0.0).then(|| (settings[i].settings.c.ln(), e.ln()))
                })
                .collect();
            fit_slope(&pts)
        })
        .flatten();
    SweepResult {
        knob,
        from: crate::spec::SweepBase::Baseline,
        settings,
        pareto,
        cheapest_within_bound,
        order,
        sizes: Vec::new(),
        command_steps,
    }
}

/// Indices of the points `(cost, error)` that no other point beats in both (ties kept),
/// sorted by cost.
pub fn pareto_front(points: &[(f64, f64)]) -> Vec<usize> {
    let mut front: Vec<usize> = (0..points.len())
        .filter(|&i| {
            !points.iter().enumerate().any(|(j, q)| {
                j != i
                    && q.0 <= points[i].0
                    && q.1 <= points[i].1
                    && (q.0 < points[i].0 || q.1 < points[i].1)
            })
        })
        .collect();
    front.sort_by(|&a, &b| points[a].0.total_cmp(&points[b].0));
    front
}

/// Least-squares slope of `y` on `x` (`None` for fewer than two distinct `x`).
pub fn fit_slope(pts: &[(f64, f64)]) -> Option<f64> {
    if pts.len() < 2 {
        return None;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pareto_keeps_the_undominated() {
        let pts = [(1.0, 0.5), (2.0, 0.1), (3.0, 0.2), (0.5, 0.9), (2.0, 0.1)];
        assert_eq!(pareto_front(&pts), vec![3, 0, 1, 4]);
    }

    #[test]
    fn slope_of_a_power_law() {
        let pts: Vec<(f64, f64)> = [0.1f64, 0.2, 0.4]
            .iter()
            .map(|c| (c.ln(), (3.0 * c * c).ln()))
            .collect();
        assert!((fit_slope(&pts).unwrap() - 2.0).abs() < 1e-12);
    }
}
