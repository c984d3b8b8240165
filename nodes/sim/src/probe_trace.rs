//! What a stress probe did on its way to the new target: the largest excursion of the measured
//! stress beyond the final target along the probe direction (the servo's overshoot), the
//! shortfall at the end of the ramp (its lag), the largest strain rate of the cell against the
//! servo's rate cap, and the largest kinetic energy.
//!
//! Everything is read at control boundaries from quantities the next servo command uses anyway
//! (the stress is cached for it), plus one O(N) pass over the velocities: no extra work per
//! step, and nothing of the trajectory changes.
//!
//! Sign conventions: stresses and strains compression positive, tensor components
//! `[11, 22, 12]`; the probe direction is `n = dsigma / |dsigma|` (Euclidean norm of the three
//! components), and excursions are measured as `(sigma - sigma_target_end) . n / |dsigma|`.

use serde::{Deserialize, Serialize};

use crate::cell::Mat2;
use crate::diagnostics::kinetic_energy;
use crate::error::SimResult;
use crate::probe::strain_between;
use crate::programme::Lab;

/// The excursion measures of one probe (all zero for a zero-amplitude probe's stress terms).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProbeExcursion {
    /// Largest `(sigma - sigma_target_end) . n / |dsigma|` over the control boundaries of the
    /// probe, ramp and hold (dimensionless; 0 if the stress never passed the final target).
    pub overshoot: f64,
    /// Steps from the start of the probe to that largest excursion.
    pub overshoot_step: u64,
    /// `(sigma_target_end - sigma) . n / |dsigma|` at the end of the ramp: how far the measured
    /// stress lags behind the target when the target stops moving (negative: ahead of it).
    pub lag_at_ramp_end: f64,
    /// Largest strain rate of the cell over a control period (largest component,
    /// `|d eps_k| / period`), as an inertia number `eps_dot t0`.
    pub peak_strain_rate: f64,
    /// The servo's rate cap as an inertia number (`max_rate t0`; infinite: no cap).
    pub rate_cap: f64,
    /// Control periods during which some component of the cell's strain rate was at the cap
    /// (within 1e-9 relative).
    pub periods_at_cap: u64,
    /// Largest kinetic energy of the disks (translation and rotation, rattlers included) at a
    /// control boundary, in units of `P d^2` (energy per thickness).
    pub peak_kinetic: f64,
}

/// The running measure of a probe's excursions, fed at each control boundary.
#[derive(Debug, Clone)]
pub(crate) struct ProbeTracer {
    target_end: [f64; 3],
    dsigma: [f64; 3],
    norm2: f64,
    start: u64,
    h_prev: Mat2,
    t0: f64,
    energy_unit: f64,
    out: ProbeExcursion,
}

impl ProbeTracer {
    /// A tracer for a probe from `lab`'s present state to `target_end = base + dsigma`.
    pub(crate) fn new(lab: &Lab, target_end: [f64; 3], dsigma: [f64; 3]) -> Self {
        let t0 = lab.scale.time_unit();
        let d = lab.scale.diameter;
        let cap = lab.servo.max_rate();
        ProbeTracer {
            target_end,
            dsigma,
            norm2: dsigma.iter().map(|x| x * x).sum(),
            start: lab.sim.step,
            h_prev: lab.sim.cell.h,
            t0,
            energy_unit: lab.scale.pressure * d * d,
            out: ProbeExcursion {
                rate_cap: cap * t0,
                peak_kinetic: kinetic_energy(&lab.sim.particles, None)
                    / (lab.scale.pressure * d * d),
                ..ProbeExcursion::default()
            },
        }
    }

    /// `(sigma - target_end) . dsigma / |dsigma|^2` (0 for a zero-amplitude probe).
    fn excursion(&self, stress: &[f64; 3]) -> f64 {
        if self.norm2 > 0.0 {
            (0..3)
                .map(|k| (stress[k] - self.target_end[k]) * self.dsigma[k])
                .sum::<f64>()
                / self.norm2
        } else {
            0.0
        }
    }

    /// Reads the control boundary `lab` has just reached after one period of `period` steps.
    pub(crate) fn observe(&mut self, lab: &mut Lab, period: u64) -> SimResult<()> {
        let stress = lab.stress()?;
        let x = self.excursion(&stress);
        if x > self.out.overshoot {
            self.out.overshoot = x;
            self.out.overshoot_step = lab.sim.step - self.start;
        }
        let h = lab.sim.cell.h;
        let de = strain_between(&self.h_prev, &h);
        self.h_prev = h;
        let time = period as f64 * lab.sim.dt;
        if time > 0.0 {
            let rate = de.iter().fold(0.0_f64, |m, x| m.max(x.abs())) / time * self.t0;
            self.out.peak_strain_rate = self.out.peak_strain_rate.max(rate);
            if self.out.rate_cap.is_finite() && rate >= self.out.rate_cap * (1.0 - 1e-9) {
                self.out.periods_at_cap += 1;
            }
        }
        let ke = kinetic_energy(&lab.sim.particles, None) / self.energy_unit;
        self.out.peak_kinetic = self.out.peak_kinetic.max(ke);
        Ok(())
    }

    /// Records the lag at the end of the ramp from the stress of the present boundary.
    pub(crate) fn ramp_ended(&mut self, lab: &mut Lab) -> SimResult<()> {
        let stress = lab.stress()?;
        self.out.lag_at_ramp_end = -self.excursion(&stress);
        Ok(())
    }

    /// The measures.
    pub(crate) fn finish(self) -> ProbeExcursion {
        self.out
    }
}
