//! The measured stability limit of the time step (DESIGN §2 "estimate `2/omega_max` and
//! measure it", §7 "time step beyond the stability limit").
//!
//! [`measure_critical_c`] takes an equilibrated packing and, for a candidate time-step factor
//! `c`, sets `dt = c sqrt(m_min / K_N)` (`m_min` the smallest disk mass), rebuilds the servo
//! law for that `dt` (its gains depend on `dt` through the relaxation time
//! `relax_periods * control_period * dt`, see [`ServoSpec::build`]), holds the present stress
//! for a fixed number of steps ([`hold_at`]) and classifies the run. A bisection between a
//! stable and an unstable `c` narrows the limit to a tolerance.
//!
//! # What "unstable" means in a packing
//!
//! The engine's blow-up detector ([`SimError::BlowUp`]: NaN, an overlap beyond 10 % of a
//! diameter, a kinetic-energy jump) is not enough. Measured on a 128-disk A4 packing, every `c`
//! from about 0.65 of the two-disk estimate upwards makes some disks chatter: a period-2
//! oscillation of a small disk in its damped contacts, which the unilateral law (no attraction)
//! and Coulomb friction keep bounded. The overlaps stay at `4e-4` of a diameter, so the engine
//! sees nothing until `c` is 1.4 times the estimate, but the largest net force on a disk jumps
//! from `1e-10 P d` to `~8 P d` and the packing never equilibrates. So a trial is also
//! **unstable** when, at a check every `check_every` steps, the largest net force on a
//! non-rattler exceeds `max_force` (default `0.1 P d`); that is reported as a `BlowUp` of that
//! quantity naming the knob `time_step.c`. The separation is sharp: stable runs decay to the
//! round-off floor (`~1e-10 P d`), chattering ones sit at the contact-force scale.
//!
//! Beyond the linear limit the explicit integrator amplifies the stiffest mode by
//! `|lambda| > 1` per step, with `|lambda| - 1 ~ 2.8 sqrt(delta)` for `omega dt = 2 (1 + delta)`
//! in the undamped case, so a budget of a few thousand steps classifies sharply; a `c` just
//! above the limit whose growth does not reach the threshold within `steps` counts as stable,
//! which biases the measured limit upwards by at most the bisection tolerance in practice.

use serde::{Deserialize, Serialize};

use crate::diagnostics::rattlers;
use crate::error::{SimError, SimResult, require_positive};
use crate::params::TimeStep;
use crate::programme::{Lab, ServoSpec};
use crate::stability::{StabilityEstimate, estimate};

/// Settings of [`measure_critical_c`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CriticalStepSpec {
    /// The servo law rebuilt for every trial `dt` (its `control_period` becomes the lab's).
    pub servo: ServoSpec,
    /// Rate cap of the servo during a trial, as an inertia number `eps_dot sqrt(m/P)`.
    pub max_inertia: f64,
    /// Steps of each trial (>= 1).
    pub steps: u64,
    /// Steps between checks of the net forces (>= 1, rounded up to a control period).
    pub check_every: u64,
    /// A trial is unstable when the largest net force on a non-rattler exceeds this, in units
    /// of `P d` (> 0; default 0.1, a tenth of a typical contact force). The template must be
    /// equilibrated below it.
    pub max_force: f64,
    /// Initial bracket `[stable, unstable]` in units of the two-disk estimate `c_limit`
    /// (dimensionless, `0 < low < high`). A bracket end that turns out on the wrong side is
    /// moved outwards (halved or doubled, at most 6 times).
    pub bracket_over_estimate: [f64; 2],
    /// Bisection stops when the bracket is narrower than this, in units of `c` (> 0).
    pub tolerance: f64,
}

impl Default for CriticalStepSpec {
    fn default() -> Self {
        CriticalStepSpec {
            servo: ServoSpec::default(),
            max_inertia: 1e-3,
            steps: 5000,
            check_every: 100,
            max_force: 0.1,
            bracket_over_estimate: [0.5, 1.5],
            tolerance: 0.005,
        }
    }
}

impl CriticalStepSpec {
    /// Checks every field (names as in a study file: `critical_step.<field>`).
    pub fn validate(&self) -> SimResult<()> {
        require_positive("critical_step.max_inertia", self.max_inertia)?;
        require_positive("critical_step.max_force", self.max_force)?;
        require_positive("critical_step.tolerance", self.tolerance)?;
        if self.steps == 0 {
            return Err(SimError::invalid("critical_step.steps", 0, ">= 1 step"));
        }
        if self.check_every == 0 {
            return Err(SimError::invalid(
                "critical_step.check_every",
                0,
                ">= 1 step",
            ));
        }
        let [lo, hi] = self.bracket_over_estimate;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
            return Err(SimError::invalid(
                "critical_step.bracket_over_estimate",
                format!("[{lo}, {hi}]"),
                "finite, 0 < low < high (units of the two-disk estimate)",
            ));
        }
        Ok(())
    }
}

/// One trial run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StabilityTrial {
    /// Time-step factor `c` (dimensionless): `dt = c sqrt(m_min / K_N)`.
    pub c: f64,
    /// Whether the trial ran its steps without a blow-up.
    pub stable: bool,
    /// Steps into the trial at which the blow-up was detected (`None` when stable).
    pub blow_up_step: Option<u64>,
    /// The error of the blow-up (`None` when stable).
    pub error: Option<String>,
}

/// What [`measure_critical_c`] found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CriticalStep {
    /// The measured critical factor: the largest `c` found stable (dimensionless).
    pub c_critical: f64,
    /// The smallest `c` found unstable; the limit lies in `(c_critical, c_unstable]`.
    pub c_unstable: f64,
    /// The two-disk estimate of [`crate::stability::estimate`] for the template's law and
    /// smallest mass.
    pub estimate: StabilityEstimate,
    /// `c_critical / estimate.c_limit`.
    pub ratio: f64,
    /// Every trial, in the order run.
    pub trials: Vec<StabilityTrial>,
}

/// The largest net force on a non-rattler of `lab`, force/length (2D), and its disk.
fn worst_net_force(lab: &Lab) -> (f64, usize) {
    let rattler = rattlers(&lab.sim, 2);
    let p = &lab.sim.particles;
    let mut worst = (0.0f64, 0usize);
    for (k, f) in p.force.iter().enumerate() {
        let f = f.norm();
        if !rattler[k] && (f > worst.0 || f.is_nan()) {
            worst = (f, k);
            if f.is_nan() {
                break;
            }
        }
    }
    worst
}

/// Holds the stress of `template` (not modified) for `spec.steps` steps at the time-step
/// factor `c` (dimensionless, `dt = c sqrt(m_min / K_N)`), with the servo rebuilt for that
/// `dt` and the oscillation detector off (the servo is not under test). Returns the lab at
/// the end, or [`SimError::BlowUp`]: the engine's (overlap, NaN, kinetic jump) or, when the
/// largest net force on a non-rattler exceeds `spec.max_force P d` at a check, one of that
/// quantity. Every blow-up message names the knob `time_step.c`.
pub fn hold_at(template: &Lab, spec: &CriticalStepSpec, c: f64) -> SimResult<Lab> {
    spec.validate()?;
    let mut lab = template.clone();
    let m_min = lab.sim.particles.min_mass();
    let est = estimate(&lab.sim.law, m_min);
    let dt = TimeStep {
        c,
        allow_unstable: true,
    }
    .dt(&lab.sim.law, m_min, est.c_limit)?;
    lab.sim.dt = dt;
    lab.servo = spec
        .servo
        .build(&lab.sim.law, &lab.scale, dt, spec.max_inertia)?;
    lab.control_period = spec.servo.control_period.max(1);
    lab.oscillation.enabled = false;
    lab.hold_current_stress()?;
    let scale = lab.scale.pressure * lab.scale.diameter;
    let limit = spec.max_force * scale;
    let start = lab.sim.step;
    let check_every = spec.check_every.max(lab.control_period);
    let mut next_check = start + check_every;
    while lab.sim.step - start < spec.steps {
        lab.control_step()?;
        if lab.sim.step >= next_check || lab.sim.step - start >= spec.steps {
            next_check = lab.sim.step + check_every;
            let (f, disk) = worst_net_force(&lab);
            if f > limit || f.is_nan() {
                return Err(SimError::BlowUp {
                    step: lab.sim.step,
                    quantity: "net force / (P d)",
                    subject: format!("disk {disk} (a non-rattler)"),
                    value: f / scale,
                    limit: spec.max_force,
                    cause: "time step above the stability limit of the packing (lower `time_step.c`): disks chatter in their damped contacts, a period-2 oscillation that the unilateral contact law keeps bounded, so no overlap grows but the packing never equilibrates",
                });
            }
        }
    }
    Ok(lab)
}

/// Runs one trial at `c` from `template` (not modified): [`hold_at`], a blow-up classified
/// as unstable; any other error is returned.
pub fn trial(template: &Lab, spec: &CriticalStepSpec, c: f64) -> SimResult<StabilityTrial> {
    let start = template.sim.step;
    match hold_at(template, spec, c) {
        Ok(_) => Ok(StabilityTrial {
            c,
            stable: true,
            blow_up_step: None,
            error: None,
        }),
        Err(e @ SimError::BlowUp { .. }) => {
            let step = match &e {
                SimError::BlowUp { step, .. } => step.saturating_sub(start),
                _ => 0,
            };
            Ok(StabilityTrial {
                c,
                stable: false,
                blow_up_step: Some(step),
                error: Some(e.to_string()),
            })
        }
        Err(e) => Err(e),
    }
}

/// Measures the critical time-step factor of the packing in `template` (an equilibrated
/// lab; its stress is held during every trial) by bisection, and sets it beside the two-disk
/// estimate. Errors other than a blow-up (bad settings) are returned as such; a bracket that
/// cannot be established (stable far above or unstable far below the estimate) is
/// [`SimError::NotConverged`].
pub fn measure_critical_c(template: &Lab, spec: &CriticalStepSpec) -> SimResult<CriticalStep> {
    spec.validate()?;
    let mut probe = template.clone();
    probe.stress()?; // makes the forces current
    let (f, disk) = worst_net_force(&probe);
    let scale = template.scale.pressure * template.scale.diameter;
    if f >= spec.max_force * scale || f.is_nan() {
        return Err(SimError::InvalidPacking(format!(
            "the template is not equilibrated: disk {disk} has a net force of {:.3e} P d, not below critical_step.max_force = {} P d",
            f / scale,
            spec.max_force
        )));
    }
    let est = estimate(&template.sim.law, template.sim.particles.min_mass());
    let mut trials = Vec::new();
    let run = |c: f64, trials: &mut Vec<StabilityTrial>| -> SimResult<bool> {
        let t = trial(template, spec, c)?;
        let stable = t.stable;
        trials.push(t);
        Ok(stable)
    };
    let [lo_rel, hi_rel] = spec.bracket_over_estimate;
    let mut lo = lo_rel * est.c_limit;
    let mut hi = hi_rel * est.c_limit;
    let bracket_error = |what: &str, trials: &Vec<StabilityTrial>| SimError::NotConverged {
        stage: "critical time step".into(),
        steps: spec.steps * trials.len() as u64,
        detail: format!(
            "{what} (trials: {}); move critical_step.bracket_over_estimate",
            trials
                .iter()
                .map(|t| format!(
                    "c = {:.4} {}",
                    t.c,
                    if t.stable { "stable" } else { "unstable" }
                ))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut moves = 0;
    if run(hi, &mut trials)? {
        lo = hi;
        loop {
            moves += 1;
            if moves > 6 {
                return Err(bracket_error("no blow-up found", &trials));
            }
            hi *= 2.0;
            if !run(hi, &mut trials)? {
                break;
            }
            lo = hi;
        }
    } else {
        loop {
            if run(lo, &mut trials)? {
                break;
            }
            moves += 1;
            if moves > 6 {
                return Err(bracket_error("no stable time step found", &trials));
            }
            hi = lo;
            lo *= 0.5;
        }
    }
    while hi - lo > spec.tolerance {
        let mid = 0.5 * (lo + hi);
        if run(mid, &mut trials)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(CriticalStep {
        c_critical: lo,
        c_unstable: hi,
        estimate: est,
        ratio: lo / est.c_limit,
        trials,
    })
}
