//! Errors of the engine. Every variant names the field, line, step or quantity at fault.

use std::path::PathBuf;

/// Everything that can go wrong in the engine, on input or during a run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A parameter outside its allowed range.
    #[error("parameter `{field}` = {value} is invalid: allowed {allowed}")]
    InvalidParameter {
        /// The parameter's name as written in a scene file or on the command line.
        field: String,
        /// The rejected value, as text.
        value: String,
        /// The allowed range, in words.
        allowed: String,
    },
    /// The packing handed to the engine is not usable (NaN, large overlaps, too small a cell).
    #[error("invalid packing: {0}")]
    InvalidPacking(String),
    /// The integration diverged.
    #[error(
        "blow-up at step {step}: {quantity} of {subject} is {value:e} (limit {limit:e}); likely cause: {cause}"
    )]
    BlowUp {
        /// Step number at which the blow-up was detected.
        step: u64,
        /// The quantity that failed (e.g. "overlap / smaller diameter").
        quantity: &'static str,
        /// The particle or contact concerned.
        subject: String,
        /// Its value.
        value: f64,
        /// The limit it crossed.
        limit: f64,
        /// What most likely caused it.
        cause: &'static str,
    },
    /// The servo makes the cell oscillate: the stress error of a stress-controlled component
    /// changed sign at every control boundary of a window without decaying, and the packing
    /// stops swinging when the cell is held still (detected by [`crate::oscillation`]). The
    /// state is the one of the control boundary of detection.
    #[error(
        "servo oscillation at step {step}: the stress error of component {component} changed sign at {boundaries} consecutive control boundaries without decaying (amplitude {amplitude_over_p:.3e} P); change `{knob}`: {detail}"
    )]
    ServoOscillation {
        /// Step of the control boundary at which the oscillation was detected.
        step: u64,
        /// The component (`11`, `22` or `12`).
        component: &'static str,
        /// Number of consecutive boundaries of the window (the detector's `boundaries`).
        boundaries: u32,
        /// Magnitude of the last stress error `|target - measured|`, in units of `P`.
        amplitude_over_p: f64,
        /// The knob to change first: `servo.relax_periods`, `servo.modulus_over_kn` or
        /// `servo.law`.
        knob: String,
        /// The gains of the law, the packing's apparent modulus and what to set.
        detail: String,
    },
    /// A malformed LAMMPS data file.
    #[error("{path}:{line}: {message}")]
    Lammps {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A checkpoint that cannot be read or does not verify.
    #[error("checkpoint {path}: {message}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A loading stage that did not reach its goal within its budget.
    #[error("{stage} did not converge within {steps} steps: {detail}")]
    NotConverged {
        /// The stage.
        stage: String,
        /// Steps spent.
        steps: u64,
        /// The unmet criterion and its value.
        detail: String,
    },
    /// The stage was stopped from outside (a signal, a lost transport) at a control boundary;
    /// the state is consistent there.
    #[error("stopped at step {step}: {reason}")]
    Interrupted {
        /// Step of the boundary.
        step: u64,
        /// Why.
        reason: String,
    },
    /// File input/output.
    #[error("{context}: {source}")]
    Io {
        /// What was being done.
        context: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

impl SimError {
    /// Shorthand for [`SimError::InvalidParameter`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        allowed: impl Into<String>,
    ) -> Self {
        SimError::InvalidParameter {
            field: field.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// Result alias of the engine.
pub type SimResult<T> = Result<T, SimError>;

/// `value` must be finite and > 0.
pub fn require_positive(field: &str, value: f64) -> SimResult<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(SimError::invalid(field, value, "finite and > 0"))
    }
}

/// `value` must be finite and >= 0.
pub fn require_non_negative(field: &str, value: f64) -> SimResult<f64> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(SimError::invalid(field, value, "finite and >= 0"))
    }
}
