//! Stress-servo laws for a deformable 2D periodic cell.
//!
//! A servo law turns the measured macroscopic stress of the cell into the strain rate the cell
//! should follow during the next control period. Each of the three in-plane components
//! (11 = lateral x, 22 = axial y, 12 = shear) is controlled on its own, either by **strain rate**
//! (the target is the rate itself) or by **stress** (the law chases a stress target). This mixed
//! control is what a biaxial test needs (`sigma11 = P` held, `eps22` at constant rate,
//! `sigma12 = 0`).
//!
//! Conventions (shared with the engine): **compression positive** for stress and strain, so a
//! positive strain rate `eps_dot_11` shortens the cell along x; the velocity gradient that the
//! engine applies is `L = -eps_dot` (symmetric, no spin). Shear is the tensor component
//! `eps12` (not the engineering shear `2 eps12`). Time is in the caller's unit (the engine uses
//! `sqrt(m/P)`), stress in force per length.
//!
//! Laws are plain data (serde) so a checkpoint can hold their internal state and a run restarts
//! bit-identically; [`ServoLaw::by_name`] is the registry the servo node exposes.

use serde::{Deserialize, Serialize};

mod laws;
pub use laws::{ParrinelloRahman, ProportionalIntegral};

/// Index of the 11 (lateral, x) component in component arrays.
pub const C11: usize = 0;
/// Index of the 22 (axial, y) component in component arrays.
pub const C22: usize = 1;
/// Index of the 12 (shear, tensor component) component in component arrays.
pub const C12: usize = 2;
/// Component names, in the order of component arrays.
pub const COMPONENT_NAMES: [&str; 3] = ["11", "22", "12"];

/// Errors of the servo library: bad law names or parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ServoError {
    /// A parameter outside its allowed range.
    #[error("servo parameter `{field}` = {value} is invalid: allowed {allowed}")]
    InvalidParameter {
        /// The parameter's name as written in a config.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// The allowed range, in words.
        allowed: &'static str,
    },
    /// A law name that the registry does not know.
    #[error("unknown servo law `{0}`: known laws are {known}", known = ServoLaw::NAMES.join(", "))]
    UnknownLaw(String),
}

/// How one stress/strain component is driven.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode", content = "target")]
pub enum ComponentMode {
    /// Prescribed strain rate, 1/time, compression positive.
    StrainRate(f64),
    /// Prescribed stress, force/length, compression positive.
    Stress(f64),
}

impl Default for ComponentMode {
    fn default() -> Self {
        ComponentMode::StrainRate(0.0)
    }
}

/// Control targets for the three components `[11, 22, 12]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Targets {
    /// Mode and target of each component, indexed by [`C11`], [`C22`], [`C12`].
    pub modes: [ComponentMode; 3],
}

impl Targets {
    /// Every component stress-controlled at the given targets (compression positive).
    pub fn stress(s11: f64, s22: f64, s12: f64) -> Self {
        Targets {
            modes: [
                ComponentMode::Stress(s11),
                ComponentMode::Stress(s22),
                ComponentMode::Stress(s12),
            ],
        }
    }

    /// Biaxial compression: `sigma11 = lateral` held, `eps22` at `axial_rate` (1/time,
    /// compression positive), `sigma12 = 0`.
    pub fn biaxial(lateral: f64, axial_rate: f64) -> Self {
        Targets {
            modes: [
                ComponentMode::Stress(lateral),
                ComponentMode::StrainRate(axial_rate),
                ComponentMode::Stress(0.0),
            ],
        }
    }

    /// Largest stress error `|target - measured|` over the stress-controlled components.
    pub fn max_stress_error(&self, stress: &[f64; 3]) -> f64 {
        self.modes
            .iter()
            .zip(stress)
            .filter_map(|(m, s)| match m {
                ComponentMode::Stress(t) => Some((t - s).abs()),
                ComponentMode::StrainRate(_) => None,
            })
            .fold(0.0, f64::max)
    }
}

/// What the servo sees of the cell at a control boundary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Observation {
    /// Engine step number at which the observation was taken.
    pub step: u64,
    /// Simulated time, in the engine's time unit.
    pub time: f64,
    /// Measured stress `[s11, s22, s12]`, force/length, compression positive.
    pub stress: [f64; 3],
    /// Duration of the coming control period (time unit).
    pub period: f64,
}

/// The strain-rate tensor `[e11, e22, e12]` (1/time, compression positive) as the engine's
/// velocity gradient `L = -eps_dot`, row-major `[[L11, L12], [L21, L22]]`, symmetric.
pub fn velocity_gradient(eps_dot: [f64; 3]) -> [[f64; 2]; 2] {
    [
        [-eps_dot[C11], -eps_dot[C12]],
        [-eps_dot[C12], -eps_dot[C22]],
    ]
}

/// A servo law with its internal state. Enum dispatch keeps laws serialisable for checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "law")]
pub enum ServoLaw {
    /// Proportional-integral law on the strain rate.
    ProportionalIntegral(ProportionalIntegral),
    /// Parrinello-Rahman-style cell with a mass and a damping.
    ParrinelloRahman(ParrinelloRahman),
}

impl ServoLaw {
    /// Names known to [`ServoLaw::by_name`].
    pub const NAMES: [&'static str; 2] = ["pi", "parrinello_rahman"];

    /// Registry: a fresh law of the given name with its default gains scaled for a packing of
    /// elastic modulus `modulus` (force/length) and a relaxation time `relax_time` (time unit).
    pub fn by_name(name: &str, modulus: f64, relax_time: f64) -> Result<Self, ServoError> {
        match name {
            "pi" | "proportional_integral" => Ok(ServoLaw::ProportionalIntegral(
                ProportionalIntegral::tuned(modulus, relax_time)?,
            )),
            "parrinello_rahman" | "pr" => Ok(ServoLaw::ParrinelloRahman(ParrinelloRahman::tuned(
                modulus, relax_time,
            )?)),
            other => Err(ServoError::UnknownLaw(other.to_string())),
        }
    }

    /// The registry name of this law.
    pub fn name(&self) -> &'static str {
        match self {
            ServoLaw::ProportionalIntegral(_) => "pi",
            ServoLaw::ParrinelloRahman(_) => "parrinello_rahman",
        }
    }

    /// Strain rate `[e11, e22, e12]` (1/time, compression positive) for the coming period.
    pub fn command(&mut self, targets: &Targets, obs: &Observation) -> [f64; 3] {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.command(targets, obs),
            ServoLaw::ParrinelloRahman(l) => l.command(targets, obs),
        }
    }

    /// The internal state as three numbers per component: the integral of the stress error
    /// (PI, stress*time) or the cell strain rate (Parrinello-Rahman, 1/time). With
    /// [`ServoLaw::set_state`] it lets a replacement process of the same law take over.
    pub fn state(&self) -> [f64; 3] {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.integral(),
            ServoLaw::ParrinelloRahman(l) => l.rate(),
        }
    }

    /// Restores an internal state saved by [`ServoLaw::state`] of a law of the same kind.
    pub fn set_state(&mut self, state: [f64; 3]) {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.set_integral(state),
            ServoLaw::ParrinelloRahman(l) => l.set_rate(state),
        }
    }

    /// The rate cap of the stress-controlled components, 1/time (may be infinite).
    pub fn max_rate(&self) -> f64 {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.max_rate,
            ServoLaw::ParrinelloRahman(l) => l.max_rate,
        }
    }

    /// The rate cap of the stress-controlled components, 1/time.
    pub fn set_max_rate(&mut self, max_rate: f64) {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.max_rate = max_rate,
            ServoLaw::ParrinelloRahman(l) => l.max_rate = max_rate,
        }
    }

    /// Scales the integral term of a PI law by `factor` in [0, 1] (1: the plain law). A law
    /// without an integral term (Parrinello-Rahman) accepts only 1.
    pub fn set_integral_factor(&mut self, factor: f64) -> Result<(), ServoError> {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.set_integral_factor(factor),
            ServoLaw::ParrinelloRahman(_) if factor == 1.0 => Ok(()),
            ServoLaw::ParrinelloRahman(_) => Err(ServoError::InvalidParameter {
                field: "integral_factor",
                value: factor,
                allowed: "1 for the parrinello_rahman law (it has no integral term)",
            }),
        }
    }

    /// Forget the internal state (integral, cell rate): the law starts fresh.
    pub fn reset(&mut self) {
        match self {
            ServoLaw::ProportionalIntegral(l) => l.reset(),
            ServoLaw::ParrinelloRahman(l) => l.reset(),
        }
    }

    /// Take over the internal state of `old` when both laws are of one kind (gains stay this
    /// law's own); otherwise start fresh. Returns whether state was handed over.
    pub fn take_over_from(&mut self, old: &ServoLaw) -> bool {
        match (self, old) {
            (ServoLaw::ProportionalIntegral(new), ServoLaw::ProportionalIntegral(old)) => {
                new.take_state(old);
                true
            }
            (ServoLaw::ParrinelloRahman(new), ServoLaw::ParrinelloRahman(old)) => {
                new.take_state(old);
                true
            }
            (new, _) => {
                new.reset();
                false
            }
        }
    }
}

pub(crate) fn check_positive(field: &'static str, value: f64) -> Result<f64, ServoError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ServoError::InvalidParameter {
            field,
            value,
            allowed: "finite and > 0",
        })
    }
}

pub(crate) fn check_non_negative(field: &'static str, value: f64) -> Result<f64, ServoError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(ServoError::InvalidParameter {
            field,
            value,
            allowed: "finite and >= 0",
        })
    }
}

#[cfg(test)]
mod tests;
