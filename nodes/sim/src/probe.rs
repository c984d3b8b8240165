//! Stress probes and the fine equilibration of an investigation point (DESIGN §3.3-3.4), run on
//! a [`Lab`] with any [`Controller`] (the lab's own servo law, or a servo process in lock step).
//!
//! A probe ramps the stress targets from those of the equilibrated state by `dsigma` at a
//! quasi-static rate, holds them until the equilibrium criteria hold, and records the strain
//! increment `deps` of the cell (full tensor, compression positive). A probe that does not
//! converge within its step budget says so: it is never reported as converged.
//!
//! Units: stresses in force/length (the scene's `P` is `lab.scale.pressure`), times in the
//! scene's `t0 = sqrt(m/P)`, strains dimensionless; compression positive; components are
//! tensor components `[11, 22, 12]` (`eps12` is not the engineering shear).

use dem_servo::{ComponentMode, Targets};
use serde::{Deserialize, Serialize};

use crate::cell::Mat2;
use crate::diagnostics::{EquilibriumCriteria, EquilibriumReport};
use crate::error::{SimError, SimResult};
use crate::probe_trace::{ProbeExcursion, ProbeTracer};
use crate::programme::{Controller, Lab};

/// The small strain taking cell `h0` to cell `h1`: with `F = h1 h0^-1`,
/// `[-(F11 - 1), -(F22 - 1), -(F12 + F21)/2]` (compression positive, tensor components).
pub fn strain_between(h0: &Mat2, h1: &Mat2) -> [f64; 3] {
    let f = h1 * h0.try_inverse().unwrap_or_else(Mat2::identity);
    [
        -(f[(0, 0)] - 1.0),
        -(f[(1, 1)] - 1.0),
        -0.5 * (f[(0, 1)] + f[(1, 0)]),
    ]
}

/// One stress probe.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeSpec {
    /// Stress increment `[ds11, ds22, ds12]`, force/length, compression positive.
    pub dsigma: [f64; 3],
    /// Duration of the linear ramp of the targets, in `t0` (0: a step change). The
    /// zero-amplitude control probe uses the same ramp time and hold as the others.
    pub ramp_time: f64,
    /// Equilibrium criteria of the hold.
    pub criteria: EquilibriumCriteria,
    /// Step budget (ramp and hold together); a probe past it is reported as not converged.
    pub max_steps: u64,
    /// Steps between equilibrium checks during the hold (rounded up to a control period).
    pub check_every: u64,
    /// The probe lasts at least this many steps, equilibrated or not (the zero-amplitude
    /// control probe, which starts in equilibrium, is held as long as a typical probe so that
    /// it measures the creep and noise of a probe's duration). 0: no minimum.
    #[serde(default)]
    pub min_steps: u64,
    /// Factor on the integral term of the servo law during the probe (ramp and hold), in
    /// [0, 1]; restored to 1 at its end. 1: the plain law (the default). 0: a proportional
    /// servo, whose approach to the final target is first order and does not overshoot it
    /// (docs/speed_accuracy.md). Not serialised at 1: specs and records without it are
    /// byte-identical to those written before it existed.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub integral_factor: f64,
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl ProbeSpec {
    /// Checks the fields: `dsigma` finite, `ramp_time` finite and >= 0, criteria > 0,
    /// `max_steps` >= 1, `check_every` >= 1.
    pub fn validate(&self) -> SimResult<()> {
        for (k, v) in self.dsigma.iter().enumerate() {
            if !v.is_finite() {
                return Err(SimError::invalid(
                    format!("dsigma[{k}]"),
                    v,
                    "finite (force/length)",
                ));
            }
        }
        if !(self.ramp_time.is_finite() && self.ramp_time >= 0.0) {
            return Err(SimError::invalid(
                "ramp_time",
                self.ramp_time,
                "finite and >= 0 (t0)",
            ));
        }
        self.criteria.validate()?;
        if self.max_steps == 0 {
            return Err(SimError::invalid("max_steps", 0, ">= 1"));
        }
        if self.check_every == 0 {
            return Err(SimError::invalid("check_every", 0, ">= 1"));
        }
        if !(0.0..=1.0).contains(&self.integral_factor) {
            return Err(SimError::invalid(
                "probes.integral_factor",
                self.integral_factor,
                "in [0, 1]",
            ));
        }
        Ok(())
    }
}

/// The equilibrium measures at one check of a hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConvergencePoint {
    /// Steps since the start of the probe (or hold).
    pub steps: u64,
    /// The measures (units of [`EquilibriumCriteria`]).
    pub report: EquilibriumReport,
}

/// What a probe measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeOutcome {
    /// Strain increment `[de11, de22, de12]` from the start to the end of the probe.
    pub deps: [f64; 3],
    /// Stress targets at the start `[s11, s22, s12]`, force/length.
    pub targets_start: [f64; 3],
    /// Measured stress at the start, force/length.
    pub stress_start: [f64; 3],
    /// Measured stress at the end, force/length.
    pub stress_end: [f64; 3],
    /// Step of the checkpoint the probe started from.
    pub start_step: u64,
    /// Steps taken (ramp and hold).
    pub steps: u64,
    /// Steps of the ramp.
    pub ramp_steps: u64,
    /// Whether the criteria were met within the budget.
    pub converged: bool,
    /// The last measures.
    pub equilibrium: EquilibriumReport,
    /// Every check of the hold.
    pub history: Vec<ConvergencePoint>,
    /// Overshoot, lag, peak strain rate and kinetic energy on the way (read at control
    /// boundaries; serde default: records written before it existed load with zeros).
    #[serde(default)]
    pub excursion: ProbeExcursion,
}

/// What the fine equilibration of an investigation point measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoldOutcome {
    /// Creep strain `[de11, de22, de12]` during the hold.
    pub creep: [f64; 3],
    /// The stress held, force/length.
    pub targets: [f64; 3],
    /// Steps taken.
    pub steps: u64,
    /// Whether the criteria were met within the budget.
    pub converged: bool,
    /// The last measures.
    pub equilibrium: EquilibriumReport,
    /// Every check.
    pub history: Vec<ConvergencePoint>,
}

/// The stress target of each component of `targets`; every component must be stress-controlled.
fn stress_targets(targets: &Targets) -> SimResult<[f64; 3]> {
    let mut out = [0.0; 3];
    for (k, mode) in targets.modes.iter().enumerate() {
        out[k] = match mode {
            ComponentMode::Stress(s) => *s,
            ComponentMode::StrainRate(r) => {
                return Err(SimError::invalid(
                    format!("targets[{k}]"),
                    r,
                    "a stress-controlled component (probes start from a state held at constant \
                     stress: fork an investigation point first)",
                ));
            }
        };
    }
    Ok(out)
}

impl Lab {
    /// Holds until the equilibrium criteria hold or `max_steps` are spent, checking every
    /// `check_every` steps (rounded up to a control period) and recording each check.
    /// `budget` is `(start, max_steps, check_every)`: the step the stage started at, its step
    /// budget and the check interval. `tracer`, if given, reads every control boundary.
    fn hold_with(
        &mut self,
        ctl: &mut dyn Controller,
        criteria: &EquilibriumCriteria,
        budget: (u64, u64, u64),
        history: &mut Vec<ConvergencePoint>,
        mut tracer: Option<&mut ProbeTracer>,
    ) -> SimResult<(bool, EquilibriumReport)> {
        let (start, max_steps, check_every) = budget;
        let check_every = check_every.max(self.control_period);
        loop {
            let report = self.equilibrium()?;
            history.push(ConvergencePoint {
                steps: self.sim.step - start,
                report,
            });
            if report.meets(criteria) {
                return Ok((true, report));
            }
            if self.sim.step - start >= max_steps {
                return Ok((false, report));
            }
            let until = self.sim.step + check_every;
            while self.sim.step < until {
                self.period(ctl)?;
                if let Some(t) = tracer.as_deref_mut() {
                    t.observe(self, self.control_period)?;
                }
            }
        }
    }

    /// The fork of an investigation point: holds the present stress (`sigma12 = 0`) until
    /// `criteria` hold (DESIGN §5 "finely equilibrated") and records the creep strain. Not
    /// converging within `max_steps` is reported in the outcome, not as an error.
    pub fn hold_investigation_point(
        &mut self,
        ctl: &mut dyn Controller,
        criteria: &EquilibriumCriteria,
        max_steps: u64,
        check_every: u64,
    ) -> SimResult<HoldOutcome> {
        criteria.validate()?;
        self.hold_current_stress()?;
        let targets = stress_targets(&self.targets)?;
        let h0 = self.sim.cell.h;
        let start = self.sim.step;
        let mut history = Vec::new();
        let (converged, equilibrium) = self.hold_with(
            ctl,
            criteria,
            (start, max_steps, check_every),
            &mut history,
            None,
        )?;
        Ok(HoldOutcome {
            creep: strain_between(&h0, &self.sim.cell.h),
            targets,
            steps: self.sim.step - start,
            converged,
            equilibrium,
            history,
        })
    }

    /// Runs one stress probe from the present (held) state: ramps the targets linearly by
    /// `dsigma` over `ramp_time`, then holds them until equilibrated or out of budget.
    ///
    /// With `spec.integral_factor` < 1 the controller's integral term is scaled by it for the
    /// probe and restored to 1 at its end (also when the probe ends in an error).
    pub fn probe_with(
        &mut self,
        ctl: &mut dyn Controller,
        spec: &ProbeSpec,
    ) -> SimResult<ProbeOutcome> {
        spec.validate()?;
        if spec.integral_factor == 1.0 {
            return self.probe_plain(ctl, spec);
        }
        ctl.set_integral_factor(spec.integral_factor)?;
        let out = self.probe_plain(ctl, spec);
        ctl.set_integral_factor(1.0)?;
        out
    }

    /// [`Lab::probe_with`] with the controller as it is.
    fn probe_plain(
        &mut self,
        ctl: &mut dyn Controller,
        spec: &ProbeSpec,
    ) -> SimResult<ProbeOutcome> {
        let base = stress_targets(&self.targets)?;
        let stress_start = self.stress()?;
        let h0 = self.sim.cell.h;
        let start = self.sim.step;
        let ramp = spec.ramp_time * self.scale.time_unit();
        let dt = self.sim.dt;
        let set = |lab: &mut Lab, f: f64| {
            lab.targets = Targets::stress(
                base[0] + f * spec.dsigma[0],
                base[1] + f * spec.dsigma[1],
                base[2] + f * spec.dsigma[2],
            );
        };
        let end = [
            base[0] + spec.dsigma[0],
            base[1] + spec.dsigma[1],
            base[2] + spec.dsigma[2],
        ];
        let mut tracer = ProbeTracer::new(self, end, spec.dsigma);
        // the ramp: the targets follow the line at each control boundary
        loop {
            let t = (self.sim.step - start) as f64 * dt;
            if t >= ramp || self.sim.step - start >= spec.max_steps {
                break;
            }
            set(self, t / ramp);
            self.period(ctl)?;
            tracer.observe(self, self.control_period)?;
        }
        set(self, 1.0);
        tracer.ramp_ended(self)?;
        let ramp_steps = self.sim.step - start;
        let mut history = Vec::new();
        let min_steps = spec.min_steps.min(spec.max_steps);
        while self.sim.step - start < min_steps {
            self.period(ctl)?;
            tracer.observe(self, self.control_period)?;
        }
        let (converged, equilibrium) = self.hold_with(
            ctl,
            &spec.criteria,
            (start, spec.max_steps, spec.check_every),
            &mut history,
            Some(&mut tracer),
        )?;
        Ok(ProbeOutcome {
            deps: strain_between(&h0, &self.sim.cell.h),
            targets_start: base,
            stress_start,
            stress_end: self.stress()?,
            start_step: start,
            steps: self.sim.step - start,
            ramp_steps,
            converged,
            equilibrium,
            history,
            excursion: tracer.finish(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strain_between_is_compression_positive() {
        let h0 = Mat2::new(10.0, 0.0, 0.0, 10.0);
        let h1 = Mat2::new(9.9, 0.0, 0.0, 10.2);
        let e = strain_between(&h0, &h1);
        assert!((e[0] - 0.01).abs() < 1e-12);
        assert!((e[1] + 0.02).abs() < 1e-12);
        assert_eq!(e[2], 0.0);
    }
}
