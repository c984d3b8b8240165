//! The servo laws themselves. Each law keeps its gains (public, changeable while running) and
//! its internal state (private, handed over on a swap between laws of one kind).

use serde::{Deserialize, Serialize};

use crate::{ComponentMode, Observation, ServoError, Targets, check_non_negative, check_positive};

/// Proportional-integral law on the strain rate of each stress-controlled component:
/// `eps_dot = kp * e + ki * integral(e dt)`, `e = target - measured` (compression positive),
/// clamped to `|eps_dot| <= max_rate` with conditional integration (no wind-up while clamped).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProportionalIntegral {
    /// Proportional gain, 1/(stress * time).
    pub kp: f64,
    /// Integral gain, 1/(stress * time^2).
    pub ki: f64,
    /// Cap on the commanded strain rate of a stress-controlled component, 1/time.
    pub max_rate: f64,
    /// Factor on the integral term, in [0, 1] (1: the plain PI law; 0: a proportional law,
    /// whose approach to a fixed target is first order and does not overshoot). The integral
    /// of the error is accumulated either way. Not serialised at 1, so checkpoints written
    /// before it existed, and those of the plain law, are byte-identical.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub integral_factor: f64,
    integral: [f64; 3],
}

fn one() -> f64 {
    1.0
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

impl ProportionalIntegral {
    /// A law with explicit gains; `max_rate` may be `f64::INFINITY`.
    pub fn new(kp: f64, ki: f64, max_rate: f64) -> Result<Self, ServoError> {
        check_non_negative("kp", kp)?;
        check_non_negative("ki", ki)?;
        if max_rate.is_nan() || max_rate <= 0.0 {
            return Err(ServoError::InvalidParameter {
                field: "max_rate",
                value: max_rate,
                allowed: "> 0 (may be infinite)",
            });
        }
        Ok(Self {
            kp,
            ki,
            max_rate,
            integral_factor: 1.0,
            integral: [0.0; 3],
        })
    }

    /// Gains for a plant `d sigma/dt = modulus * eps_dot` that make the closed loop critically
    /// damped with a double pole at `-1/relax_time`: `kp = 2/(M tau)`, `ki = 1/(M tau^2)`.
    pub fn tuned(modulus: f64, relax_time: f64) -> Result<Self, ServoError> {
        let m = check_positive("modulus", modulus)?;
        let tau = check_positive("relax_time", relax_time)?;
        Self::new(2.0 / (m * tau), 1.0 / (m * tau * tau), f64::INFINITY)
    }

    pub(crate) fn command(&mut self, targets: &Targets, obs: &Observation) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (k, mode) in targets.modes.iter().enumerate() {
            match *mode {
                ComponentMode::StrainRate(rate) => {
                    self.integral[k] = 0.0;
                    out[k] = rate;
                }
                ComponentMode::Stress(target) => {
                    let e = target - obs.stress[k];
                    let integral = self.integral[k] + e * obs.period;
                    // (1 * ki) * integral == ki * integral exactly: the plain law is unchanged
                    let u = self.kp * e + self.integral_factor * self.ki * integral;
                    if u.abs() > self.max_rate {
                        out[k] = self.max_rate.copysign(u);
                    } else {
                        self.integral[k] = integral;
                        out[k] = u;
                    }
                }
            }
        }
        out
    }

    pub(crate) fn reset(&mut self) {
        self.integral = [0.0; 3];
    }

    pub(crate) fn take_state(&mut self, old: &Self) {
        self.integral = old.integral;
    }

    /// Sets [`ProportionalIntegral::integral_factor`] (checked: finite, in [0, 1]).
    pub fn set_integral_factor(&mut self, factor: f64) -> Result<(), ServoError> {
        if !(0.0..=1.0).contains(&factor) {
            return Err(ServoError::InvalidParameter {
                field: "integral_factor",
                value: factor,
                allowed: "in [0, 1]",
            });
        }
        self.integral_factor = factor;
        Ok(())
    }

    /// Integral of the stress error of each component, stress * time.
    pub fn integral(&self) -> [f64; 3] {
        self.integral
    }

    /// Sets the integral of the stress error (a handed-over state).
    pub fn set_integral(&mut self, integral: [f64; 3]) {
        self.integral = integral;
    }
}

/// Parrinello-Rahman-style cell: the strain rate of each stress-controlled component is the
/// velocity of a cell "piston" of mass `mass` driven by the stress error and damped by
/// `damping`: `mass * d(eps_dot)/dt = e - damping * eps_dot` (integrated semi-implicitly),
/// clamped to `|eps_dot| <= max_rate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParrinelloRahman {
    /// Cell mass, stress * time^2.
    pub mass: f64,
    /// Cell damping, stress * time.
    pub damping: f64,
    /// Cap on the commanded strain rate of a stress-controlled component, 1/time.
    pub max_rate: f64,
    rate: [f64; 3],
}

impl ParrinelloRahman {
    /// A cell with explicit mass and damping; `max_rate` may be `f64::INFINITY`.
    pub fn new(mass: f64, damping: f64, max_rate: f64) -> Result<Self, ServoError> {
        check_positive("mass", mass)?;
        check_non_negative("damping", damping)?;
        if max_rate.is_nan() || max_rate <= 0.0 {
            return Err(ServoError::InvalidParameter {
                field: "max_rate",
                value: max_rate,
                allowed: "> 0 (may be infinite)",
            });
        }
        Ok(Self {
            mass,
            damping,
            max_rate,
            rate: [0.0; 3],
        })
    }

    /// Mass and damping that make a plant `d sigma/dt = modulus * eps_dot` a critically damped
    /// oscillator with a double pole at `-1/relax_time`: `mass = M tau^2`, `damping = 2 M tau`.
    pub fn tuned(modulus: f64, relax_time: f64) -> Result<Self, ServoError> {
        let m = check_positive("modulus", modulus)?;
        let tau = check_positive("relax_time", relax_time)?;
        Self::new(m * tau * tau, 2.0 * m * tau, f64::INFINITY)
    }

    pub(crate) fn command(&mut self, targets: &Targets, obs: &Observation) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (k, mode) in targets.modes.iter().enumerate() {
            match *mode {
                ComponentMode::StrainRate(rate) => {
                    self.rate[k] = rate;
                    out[k] = rate;
                }
                ComponentMode::Stress(target) => {
                    let e = target - obs.stress[k];
                    let h = obs.period / self.mass;
                    let r = (self.rate[k] + h * e) / (1.0 + h * self.damping);
                    self.rate[k] = r.clamp(-self.max_rate, self.max_rate);
                    out[k] = self.rate[k];
                }
            }
        }
        out
    }

    pub(crate) fn reset(&mut self) {
        self.rate = [0.0; 3];
    }

    pub(crate) fn take_state(&mut self, old: &Self) {
        self.rate = old.rate;
    }

    /// Current cell strain rate of each component, 1/time.
    pub fn rate(&self) -> [f64; 3] {
        self.rate
    }

    /// Sets the cell strain rate (a handed-over state).
    pub fn set_rate(&mut self, rate: [f64; 3]) {
        self.rate = rate;
    }
}
