//! Detection of servo gains that make the cell oscillate (DESIGN §7, "servo gains that
//! oscillate"): a stress-controlled component whose error `e = target - measured` (force/length,
//! compression positive) changes sign at every control boundary without decaying is reported
//! as [`SimError::ServoOscillation`], naming the knob to change, instead of running until a
//! step budget is spent.
//!
//! # The criterion
//!
//! At every control boundary [`crate::programme::Lab::control_step_with`] hands the detector
//! the error `e_k` of each stress-controlled component. A boundary *counts* when
//!
//! 1. the error changed sign since the previous boundary (`e_k e_{k-1} < 0`);
//! 2. its magnitude is above the amplitude floor, `|e_k| > min_amplitude P` (default
//!    `1e-3 P`, ten times the default equilibrium stress tolerance of DESIGN §5);
//! 3. it is not decaying: `|e_k| >= envelope_ratio |e_{k-2}|` (default 0.9), comparing with
//!    the boundary of the same phase of a period-2 cycle (an asymmetric cycle, e.g.
//!    `+0.7 P, -1.6 P, +0.7 P, ...`, still counts).
//!
//! The oscillation is reported when `boundaries` (K, default 8) consecutive boundaries count.
//! This is the signature of a loop gain that is too high for the discrete control: the error
//! has a pole at or beyond `z = -1` (a period-2 cycle), growing while the commanded rate is
//! below the servo's rate cap, and held at a constant amplitude by the cap afterwards. The
//! criterion asks for a *non-decaying* envelope rather than a strictly growing one because the
//! growth is short: measured on the committed 400-disk A4 specimen with the PI law at
//! `relax_periods = 1` the error grows about tenfold per period from `1e-5 P` and saturates
//! after six periods into a `+0.7 P / -1.7 P` cycle of constant amplitude, which a "growing at
//! each boundary" test would flag only during those few periods, before it exceeds the floor.
//!
//! # Servo or time step?
//!
//! A time step above the packing's stability limit makes disks chatter, and the chatter makes
//! the servo's error alternate as well. So before blaming the servo, the detector runs a copy
//! of the state for `2 K` control periods with the cell held still (no servo) and compares
//! the stress swings from one boundary to the next over the second half with those of the
//! window. A servo-driven oscillation dies out (ratio 0.00 in every case measured); a packing
//! that goes on swinging by itself (ratio 0.60 for `c` at 0.85 of the two-disk estimate) is
//! reported as [`SimError::BlowUp`] naming `time_step.c` instead ([`FROZEN_SWING_RATIO`]).
//!
//! # Why a healthy servo does not trigger it
//!
//! - A law tuned as designed (`relax_periods >= 2`, `modulus_over_kn` near the packing's
//!   modulus) has its closed-loop poles on the positive real axis (`z = exp(-1/relax_periods)`
//!   for the critically damped PI and Parrinello-Rahman tunings): its error decays or drifts
//!   without changing sign from one boundary to the next.
//! - The measured stress fluctuates, but the fluctuations seen at boundaries a control period
//!   apart are strongly correlated (the packing relaxes over many periods). Measured on the same
//!   specimen loaded biaxially to 3 % axial strain with the default servo (28 812 boundaries,
//!   the lateral error above `1e-3 P` at more than half of them), the longest run of sign
//!   changes at consecutive boundaries was 5 with no amplitude floor and 1 above `1e-3 P`;
//!   holding the stress, 4 and 0. K = 8 leaves a wide margin.
//! - Even for independent, symmetric noise above the floor, the chance that 8 consecutive
//!   boundaries alternate in sign is `2^-8`, and the non-decay test removes a further large
//!   fraction; the floor itself removes the noise of an equilibrated hold (~`1e-5 P`).
//!
//! The detector only reads the observation and the command (the frozen-cell run works on a
//! copy): trajectories are bit-identical with it on or off. Its settings ([`OscillationWatch`]) are a serde-default field of the lab
//! (checkpoints written before it existed load with the defaults); its running state is not
//! serialised, so after a restart from a checkpoint a window starts afresh (a detection can come
//! up to K boundaries later than in an uninterrupted run; the trajectory is the same).

use dem_servo::{COMPONENT_NAMES, ComponentMode, Observation, ServoLaw, Targets};
use serde::{Deserialize, Serialize};

use crate::engine::{Engine, SimState};
use crate::error::{SimError, SimResult};
use crate::stress::stress_components;

/// Settings of the servo-oscillation detector. See the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OscillationWatch {
    /// Whether the detector runs (default `true`). A study that wants to watch an oscillating
    /// servo turns it off.
    pub enabled: bool,
    /// K: consecutive counting control boundaries that make an oscillation (default 8, >= 2).
    pub boundaries: u32,
    /// Smallest stress error counted, `|e| > min_amplitude P`, dimensionless (units of `P`;
    /// default `1e-3`). Finite and > 0.
    pub min_amplitude: f64,
    /// Smallest ratio `|e_k| / |e_{k-2}|` counted as non-decaying, dimensionless (default
    /// 0.9). Finite and > 0; 1 asks for a growing envelope.
    pub envelope_ratio: f64,
}

impl Default for OscillationWatch {
    fn default() -> Self {
        OscillationWatch {
            enabled: true,
            boundaries: 8,
            min_amplitude: 1e-3,
            envelope_ratio: 0.9,
        }
    }
}

impl OscillationWatch {
    /// Checks the fields (names as in a scene: `oscillation.<field>`).
    pub fn validate(&self) -> SimResult<()> {
        if self.boundaries < 2 {
            return Err(SimError::invalid(
                "oscillation.boundaries",
                self.boundaries,
                ">= 2 control boundaries (default 8)",
            ));
        }
        for (field, v) in [
            ("oscillation.min_amplitude", self.min_amplitude),
            ("oscillation.envelope_ratio", self.envelope_ratio),
        ] {
            crate::error::require_positive(field, v)?;
        }
        Ok(())
    }
}

/// One component's recent history.
#[derive(Debug, Clone, Copy, Default)]
struct Track {
    /// Error at the previous boundary and the one before, force/length.
    e1: Option<f64>,
    e2: Option<f64>,
    /// Consecutive counting boundaries.
    run: u32,
    /// Stress at the previous boundary and the strain increment commanded from it (for the
    /// apparent modulus).
    last_stress: Option<f64>,
    last_deps: f64,
    /// Sums over the run of `|d sigma|` and of the component's `|d eps|`.
    sum_dsigma: f64,
    sum_deps: f64,
}

/// Running state of the detector (not serialised).
#[derive(Debug, Clone, Default)]
pub(crate) struct OscillationState {
    tracks: [Track; 3],
    /// Step of the last boundary seen (a gap resets the history).
    last_step: Option<u64>,
}

/// What the detector found at a boundary.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Oscillation {
    component: usize,
    amplitude: f64,
    /// `sum |d sigma| / sum |d eps|` over the window, force/length (`None` if no strain was
    /// commanded).
    apparent_modulus: Option<f64>,
    /// Mean `|d sigma|` from one boundary to the next over the window, force/length.
    swing: f64,
}

impl OscillationState {
    /// Forgets the history.
    pub(crate) fn reset(&mut self) {
        *self = OscillationState::default();
    }

    /// Takes the observation of a boundary; `period_steps` is the lab's control period.
    pub(crate) fn observe(
        &mut self,
        watch: &OscillationWatch,
        targets: &Targets,
        obs: &Observation,
        period_steps: u64,
        pressure: f64,
    ) -> SimResult<Option<Oscillation>> {
        if !watch.enabled {
            self.reset();
            return Ok(None);
        }
        watch.validate()?;
        if self.last_step.is_some_and(|s| s + period_steps != obs.step) {
            self.reset();
        }
        self.last_step = Some(obs.step);
        let mut found: Option<Oscillation> = None;
        for (k, track) in self.tracks.iter_mut().enumerate() {
            let target = match targets.modes[k] {
                ComponentMode::Stress(t) => t,
                ComponentMode::StrainRate(_) => {
                    *track = Track::default();
                    continue;
                }
            };
            let stress = obs.stress[k];
            let e = target - stress;
            if !e.is_finite() {
                *track = Track::default();
                continue;
            }
            let counts = track.e1.is_some_and(|p| e * p < 0.0)
                && e.abs() > watch.min_amplitude * pressure
                && track
                    .e2
                    .is_some_and(|q| e.abs() >= watch.envelope_ratio * q.abs());
            if counts {
                track.run += 1;
                if let Some(s) = track.last_stress {
                    track.sum_dsigma += (stress - s).abs();
                    track.sum_deps += track.last_deps.abs();
                }
            } else {
                track.run = 0;
                track.sum_dsigma = 0.0;
                track.sum_deps = 0.0;
            }
            track.e2 = track.e1;
            track.e1 = Some(e);
            track.last_stress = Some(stress);
            if track.run >= watch.boundaries && found.is_none() {
                found = Some(Oscillation {
                    component: k,
                    amplitude: e.abs(),
                    apparent_modulus: (track.sum_deps > 0.0)
                        .then(|| track.sum_dsigma / track.sum_deps),
                    swing: track.sum_dsigma / f64::from(track.run),
                });
            }
        }
        Ok(found)
    }

    /// Records the strain rate commanded for the coming period (`rate[k] * period` is the
    /// strain increment of component `k`, compression positive).
    pub(crate) fn commanded(&mut self, rate: [f64; 3], period: f64) {
        for (track, r) in self.tracks.iter_mut().zip(rate) {
            let d = r * period;
            track.last_deps = if d.is_finite() { d } else { 0.0 };
        }
    }
}

/// Above this ratio of the stress swings with the cell held still to those under the servo,
/// an oscillation is the packing's own (a time step above its stability limit), not the
/// servo's. Measured on A4 packings of 128 and 400 disks: 0.00 for every servo-driven case
/// (PI and Parrinello-Rahman, relaxation times of 0.1 to 2 control periods, moduli 10 to 50
/// times too small), 0.60 for the chatter of a time step at 0.85 of the two-disk estimate.
pub const FROZEN_SWING_RATIO: f64 = 0.1;

/// Whether the packing oscillates by itself: a copy of `state` is run for `periods` control
/// periods of `period_steps` steps with the cell held still (`L = 0`, no servo), and the mean
/// `|d sigma|` of `component` from one boundary to the next over the second half of them is
/// returned (force/length), or the error that stopped the copy. `state` is not touched.
///
/// A servo-driven oscillation dies out once the cell stops (the dashpots damp the packing
/// within a few tens of steps); the chatter of a time step above the packing's stability
/// limit goes on at the same scale.
pub(crate) fn frozen_cell_swing(
    state: &SimState,
    engine: &Engine,
    periods: u32,
    period_steps: u64,
    component: usize,
) -> SimResult<f64> {
    let mut sim = state.clone();
    let mut engine = engine.clone();
    let still = crate::engine::no_deformation();
    let mut last: Option<f64> = None;
    let (mut sum, mut n) = (0.0f64, 0u32);
    for k in 0..periods {
        engine.run(&mut sim, &still, period_steps)?;
        let s = stress_components(&sim)[component];
        if let Some(prev) = last
            && 2 * k >= periods
        {
            sum += (s - prev).abs();
            n += 1;
        }
        last = Some(s);
    }
    Ok(if n > 0 { sum / f64::from(n) } else { 0.0 })
}

/// The relaxation time (time unit) and modulus (force/length) that a tuned law with these
/// gains was built with (`ServoLaw::by_name`): PI `kp = 2/(M tau)`, `ki = 1/(M tau^2)`;
/// Parrinello-Rahman `mass = M tau^2`, `damping = 2 M tau`. `None` for gains that no tuning
/// gives (a zero integral gain or damping).
pub fn tuning_of(law: &ServoLaw) -> Option<(f64, f64)> {
    let (tau, modulus) = match law {
        ServoLaw::ProportionalIntegral(l) => {
            let tau = l.kp / (2.0 * l.ki);
            (tau, 2.0 / (l.kp * tau))
        }
        ServoLaw::ParrinelloRahman(l) => {
            let tau = 2.0 * l.mass / l.damping;
            (tau, l.damping / (2.0 * tau))
        }
    };
    (tau.is_finite() && tau > 0.0 && modulus.is_finite() && modulus > 0.0).then_some((tau, modulus))
}

/// The error of a detected oscillation: the knob to change and why, from the gains of `law`
/// (the lab's own servo law; a servo in another process is built from the same settings),
/// the control period `period` (time unit) and the normal stiffness `kn` (force/length^2).
#[allow(clippy::too_many_arguments)]
pub(crate) fn error(
    found: &Oscillation,
    watch: &OscillationWatch,
    law: &ServoLaw,
    state: &SimState,
    engine: &Engine,
    period: f64,
    period_steps: u64,
    pressure: f64,
) -> SimError {
    let (step, kn) = (state.step, state.law.kn);
    // the same run with the cell held still: a packing that goes on swinging by itself is
    // not the servo's doing but the time step's
    let frozen = frozen_cell_swing(
        state,
        engine,
        2 * watch.boundaries,
        period_steps,
        found.component,
    );
    let frozen_ratio = match &frozen {
        Ok(f) if found.swing > 0.0 => f / found.swing,
        Ok(_) => 0.0,
        Err(_) => f64::INFINITY,
    };
    if frozen_ratio >= FROZEN_SWING_RATIO {
        return SimError::BlowUp {
            step,
            quantity: "stress swing with the cell held still / stress swing under the servo",
            subject: format!(
                "stress component {} (its servo error changed sign at {} consecutive control boundaries, amplitude {:.3e} P{})",
                COMPONENT_NAMES[found.component],
                watch.boundaries,
                found.amplitude / pressure,
                match &frozen {
                    Err(e) => format!("; held still, the packing stopped with: {e}"),
                    Ok(_) => String::new(),
                }
            ),
            value: frozen_ratio,
            limit: FROZEN_SWING_RATIO,
            cause: "the packing oscillates by itself, not through the cell: a time step above the packing's stability limit (lower `time_step.c`; stability_probe::measure_critical_c measures it)",
        };
    }
    let tuning = tuning_of(law);
    let relax_periods = tuning.map(|(tau, _)| tau / period);
    let modulus = tuning.map(|(_, m)| m);
    let apparent = found.apparent_modulus;
    let knob = if relax_periods.is_some_and(|r| r < 2.0) {
        "servo.relax_periods"
    } else if let (Some(m), Some(a)) = (modulus, apparent)
        && a > 2.0 * m
    {
        "servo.modulus_over_kn"
    } else {
        "servo.law"
    };
    let gains = match (relax_periods, modulus) {
        (Some(r), Some(m)) => format!(
            "the law `{}` has a relaxation time of {r:.3} control periods and a modulus of {:.3} K_N",
            law.name(),
            m / kn
        ),
        _ => format!(
            "the law `{}` has gains that no tuning of relax_periods and modulus_over_kn gives",
            law.name()
        ),
    };
    let packing = match apparent {
        Some(a) => format!(
            "the packing's apparent modulus over the cycle is {:.3} K_N (with the cell held still its stress swings fall to {:.2} of the servo's: the cell drives them)",
            a / kn,
            frozen_ratio
        ),
        None => "no strain was commanded over the cycle".to_string(),
    };
    let advice = match knob {
        "servo.relax_periods" => {
            "raise servo.relax_periods to >= 2 control periods (default 20)".to_string()
        }
        "servo.modulus_over_kn" => format!(
            "raise servo.modulus_over_kn towards {:.3} (the apparent modulus), or raise servo.relax_periods",
            apparent.unwrap_or(0.0) / kn
        ),
        _ => "the gains look tuned: try another servo.law (parrinello_rahman) or a longer servo.relax_periods".to_string(),
    };
    SimError::ServoOscillation {
        step,
        component: COMPONENT_NAMES[found.component],
        boundaries: watch.boundaries,
        amplitude_over_p: found.amplitude / pressure,
        knob: knob.to_string(),
        detail: format!(
            "{gains}; {packing}; {advice} (the detector is `Lab::oscillation`, off with enabled = false)"
        ),
    }
}
