//! Stability limit of the explicit integrator, estimated from the stiffest two-disk modes.
//!
//! With `dt = c sqrt(m_min / K_N)`, two of the smallest disks in contact have
//!
//! * a **tangential-rotational** mode (undamped: the law has no tangential dashpot) with
//!   `omega_t^2 = K_T (1/m_i + 1/m_j + R_i^2/I_i + R_j^2/I_j) = 6 K_T / m_min` for disks
//!   (`I = m R^2/2`), three times the normal one: stable for `omega_t dt < 2`, i.e.
//!   `c < 2 / sqrt(6 K_T/K_N)` (0.816 for `K_T = K_N`);
//! * a **damped normal** mode `omega_n^2 = 2 K_N / m_min` with damping ratio
//!   `zeta_e = alpha_N / sqrt(2 K_N m_min)`: stable for
//!   `omega_n dt < 2 (sqrt(1 + zeta_e^2) - zeta_e)` (central-difference limit with damping).
//!
//! The estimate is the smaller of the two. In a packing a disk has several contacts and the
//! true limit is lower: [`crate::stability_probe::measure_critical_c`] measures it. Measured
//! on 128-disk packings with the paper's law (`zeta = 0.9`, global dashpot): the largest
//! stable `c` is 0.27-0.30 for A3/A4/A5 (0.55-0.62 of this estimate) and 0.31-0.36 for B4
//! (0.63-0.73), so `c` between the measured limit and the estimate is accepted by
//! [`crate::params::TimeStep::dt`] but makes disks chatter in their damped contacts (the
//! default `c = 0.15` has a margin of about 2).

use serde::{Deserialize, Serialize};

use crate::params::ContactLaw;

/// Estimated critical time-step factors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StabilityEstimate {
    /// Limit of `c` from the tangential-rotational mode.
    pub c_tangential: f64,
    /// Limit of `c` from the damped normal mode.
    pub c_normal: f64,
    /// The binding limit: the smaller of the two.
    pub c_limit: f64,
}

/// Two-disk estimate for the smallest disks (mass `m_min`).
pub fn estimate(law: &ContactLaw, m_min: f64) -> StabilityEstimate {
    let c_tangential = 2.0 / (6.0 * law.kt / law.kn).sqrt();
    let alpha = law.alpha(m_min, m_min);
    let zeta_e = alpha / (2.0 * law.kn * m_min).sqrt();
    let c_normal = std::f64::consts::SQRT_2 * ((1.0 + zeta_e * zeta_e).sqrt() - zeta_e);
    StabilityEstimate {
        c_tangential,
        c_normal,
        c_limit: c_tangential.min(c_normal),
    }
}
