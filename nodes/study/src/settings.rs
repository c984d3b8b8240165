//! The value of every knob for one run of the probe set, and how a setting is applied to the
//! lab at the investigation point and to the probes.
//!
//! Step budgets and check intervals are kept constant in *time* (in `t0`) when the time step
//! changes, so that a smaller `c` is not starved of steps and a larger one is not given more
//! time than the baseline.

use anyhow::{Context, Result};
use dem_orchestrator::campaign::{ProbeKey, Resolved};
use dem_sim::diagnostics::EquilibriumCriteria;
use dem_sim::probe::ProbeSpec;
use dem_sim::programme::{Lab, ServoSpec};
use serde::{Deserialize, Serialize};

use crate::spec::{Knob, KnobValue, Reference, bad};

/// Every knob of a probe run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    /// Time-step factor `c`.
    pub c: f64,
    /// Probe ramp rate, P per t0.
    pub ramp_rate: f64,
    /// Equilibrium tolerances of the probes' hold.
    pub criteria: EquilibriumCriteria,
    /// Servo law, gains and control period. `servo.relax_periods` is counted in periods of
    /// the *baseline* (its control period at its `c`): the servo's time constant stays fixed
    /// in time when `c` or the control period change, so those knobs change only how finely
    /// time is resolved and how often the servo is consulted.
    pub servo: ServoSpec,
    /// The baseline's control period, steps (the unit of `servo.relax_periods`).
    pub baseline_period: u64,
    /// Damping ratio `zeta`.
    pub zeta: f64,
    /// Norm of the stress increment in units of P; `None`: the levels of the probe set.
    pub amplitude: Option<f64>,
    /// Factor on the servo's integral term during the probes (`probes.integral_factor`).
    /// Left out of the serialised form (the cache key) at 1, so settings cached before it
    /// existed are found again.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub integral_factor: f64,
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl Settings {
    /// The campaign's own settings (the baseline every sweep varies one knob of).
    pub fn baseline(campaign: &Resolved) -> Settings {
        let prep = &campaign.preparation;
        Settings {
            c: prep.time_step.c,
            ramp_rate: campaign.ramp_rate,
            criteria: prep.equilibrium,
            servo: prep.servo.clone(),
            baseline_period: prep.servo.control_period,
            zeta: prep.zeta,
            amplitude: None,
            integral_factor: campaign.probes.integral_factor,
        }
    }

    /// The tight reference: the baseline with the reference's `c`, ramp rate, tolerances and
    /// control period.
    pub fn reference(campaign: &Resolved, r: &Reference) -> Settings {
        let mut s = Settings::baseline(campaign);
        s.c = r.c;
        s.ramp_rate *= r.ramp_rate_factor;
        s.criteria = scaled(&s.criteria, r.tolerance_factor);
        s.servo.control_period = r.control_period;
        s
    }

    /// These settings with `knob` set to `value` (checked against the knob's range).
    pub fn with(&self, knob: Knob, value: &KnobValue, field: &str) -> Result<Settings> {
        crate::spec::check_value(knob, value, field)?;
        let mut s = self.clone();
        let num = || value.number(field);
        match knob {
            Knob::TimeStep => s.c = num()?,
            Knob::RampRate => s.ramp_rate = num()?,
            Knob::ToleranceAll => {
                let v = num()?;
                s.criteria = EquilibriumCriteria {
                    force: v,
                    torque: v,
                    stress: v,
                    kinetic: v,
                };
            }
            Knob::ToleranceForce => s.criteria.force = num()?,
            Knob::ToleranceTorque => s.criteria.torque = num()?,
            Knob::ToleranceStress => s.criteria.stress = num()?,
            Knob::ToleranceKinetic => s.criteria.kinetic = num()?,
            Knob::ServoLaw => {
                if let KnobValue::Text(name) = value {
                    s.servo.law = name.clone();
                }
            }
            Knob::RelaxPeriods => s.servo.relax_periods = num()?,
            Knob::ServoModulus => s.servo.modulus_over_kn = num()?,
            Knob::ControlPeriod => s.servo.control_period = num()? as u64,
            Knob::Zeta => s.zeta = num()?,
            Knob::Amplitude => s.amplitude = Some(num()?),
            Knob::IntegralFactor => s.integral_factor = num()?,
            Knob::Particles => {
                return Err(bad(
                    field,
                    value,
                    "specimen.particles is swept over specimens, not applied to a lab",
                ));
            }
        }
        Ok(s)
    }

    /// Applies the settings to a lab held at the investigation point: time step, damping,
    /// control period and servo (new gains for the new time step; the law's state is handed
    /// over when the law is of the same kind). `max_inertia` is the servo's rate cap
    /// (inertia number). Returns the ratio `dt_baseline / dt` used to scale step budgets.
    pub fn apply(&self, lab: &mut Lab, baseline_c: f64, max_inertia: f64) -> Result<f64> {
        let m_min = lab.sim.particles.min_mass();
        let kn = lab.sim.law.kn;
        let dt = self.c * (m_min / kn).sqrt();
        if !(dt.is_finite() && dt > 0.0) {
            return Err(bad("time_step.c", self.c, "> 0 giving a finite time step"));
        }
        lab.sim.dt = dt;
        lab.sim.law.zeta = self.zeta;
        lab.sim
            .law
            .validate()
            .context("applying material.zeta to the lab")?;
        lab.control_period = self.servo.control_period.max(1);
        let law = lab.sim.law;
        let mut spec = self.servo.clone();
        spec.relax_periods = self.servo.relax_periods * (self.baseline_period as f64 * baseline_c)
            / (lab.control_period as f64 * self.c);
        let mut servo = spec
            .build(&law, &lab.scale, dt, max_inertia)
            .context("building the servo of the setting")?;
        servo.take_over_from(&lab.servo);
        lab.servo = servo;
        Ok(baseline_c / self.c)
    }

    /// The spec of one probe of the set at these settings. Budgets (`max_steps`,
    /// `check_every`, `min_steps` of the control probe) are the campaign's, scaled by
    /// `steps_scale = dt_baseline / dt` and by the ramp slowdown.
    pub fn probe_spec(
        &self,
        campaign: &Resolved,
        key: &ProbeKey,
        baseline_ramp_rate: f64,
        steps_scale: f64,
    ) -> ProbeSpec {
        let base = campaign.probe_spec(key);
        let p = campaign.preparation.scale.pressure;
        let mut dsigma = base.dsigma;
        if let Some(a) = self.amplitude
            && key.level > 0
        {
            let norm = dsigma[0].hypot(dsigma[1]);
            for d in &mut dsigma {
                *d *= a * p / norm;
            }
        }
        let norm = if key.level == 0 {
            match self.amplitude {
                Some(a) => a * p,
                None => 2.0 * std::f64::consts::SQRT_2 * p * 1e-3,
            }
        } else {
            dsigma[0].hypot(dsigma[1])
        };
        let ramp_time = norm / (self.ramp_rate * p);
        let slow = (baseline_ramp_rate / self.ramp_rate).max(1.0);
        let scale = |n: u64, by: f64| ((n as f64) * by).ceil().max(1.0) as u64;
        ProbeSpec {
            dsigma,
            ramp_time,
            criteria: self.criteria,
            max_steps: scale(base.max_steps, steps_scale * slow),
            check_every: scale(base.check_every, steps_scale),
            min_steps: scale(base.min_steps, steps_scale)
                .min(scale(base.max_steps, steps_scale * slow)),
            integral_factor: self.integral_factor,
        }
    }
}

/// Criteria with every tolerance multiplied by `factor`.
pub fn scaled(c: &EquilibriumCriteria, factor: f64) -> EquilibriumCriteria {
    EquilibriumCriteria {
        force: c.force * factor,
        torque: c.torque * factor,
        stress: c.stress * factor,
        kinetic: c.kinetic * factor,
    }
}
