//! The one error type of the crate.

use thiserror::Error;

/// Everything that can go wrong in `dem-analysis`.
///
/// Input errors name the offending field with its record index (`contacts[17].j`), the value
/// found and what is allowed; numerical failures say what was found instead of returning
/// garbage (never a NaN stiffness).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    /// A field of the input is out of range, e.g.
    /// `contacts[17].j = 900: no such particle (400 particles, allowed 0..=399)`.
    #[error("{field} = {value}: {problem}")]
    InvalidInput {
        /// Path of the field, with record indices (`particles[3].radius`).
        field: String,
        /// The value found, as text.
        value: String,
        /// What is wrong and what is allowed.
        problem: String,
    },
    /// No particle is left after the recursive removal of rattlers: there is no rigid
    /// force-carrying network to condense.
    #[error(
        "no force-carrying network: all {particles} particles are rattlers (fewer than {min_contacts} force-carrying contacts, removed recursively); {contacts} contacts carry force"
    )]
    NoNetwork {
        /// Number of particles in the snapshot.
        particles: usize,
        /// Number of contacts with `normal_force > 0`.
        contacts: usize,
        /// The rattler threshold used.
        min_contacts: usize,
    },
    /// The network has floppy (zero-energy) modes and the options ask for an error
    /// (`StiffnessOptions::floppy = FloppyPolicy::Error`). The message names the cause (disks
    /// that can move without deforming a contact: the network is hypostatic there, so the
    /// particle block `K_uu` is singular) and the knobs: `stiffness.floppy` (`condense` gives
    /// the exact C over the rigid rest) and `stiffness.min_contacts` (a higher threshold
    /// removes under-connected disks as rattlers).
    #[error(
        "{count} floppy mode(s) of the non-rattler network, involving particles {particles:?}: those disks can move without deforming any contact (too few force-carrying contacts there: the network is hypostatic, so the particle stiffness K_uu is singular); set `stiffness.floppy = \"condense\"` to condense C over the rigid rest (exact: the modes carry no energy under any strain), or raise `stiffness.min_contacts` to remove under-connected disks as rattlers"
    )]
    FloppyModes {
        /// Number of independent zero-energy modes.
        count: usize,
        /// Particles (snapshot indices, sorted) that move in at least one mode.
        particles: Vec<u32>,
    },
    /// The stiffness matrix of the particle DOFs is not positive semi-definite (possible only
    /// with the geometric pre-stress term: the compressive forces buckle the network).
    #[error(
        "the particle stiffness matrix is indefinite ({detail}): the network is unstable under its pre-stress"
    )]
    Indefinite {
        /// What was found (a negative generalised eigenvalue, a failed factorisation).
        detail: String,
    },
    /// The condensed 3x3 stiffness is singular or not positive definite, so there is no
    /// compliance (the network does not resist some macroscopic strain).
    #[error(
        "the condensed stiffness C = {c:?} is not positive definite (smallest eigenvalue of its energy form {min_eigenvalue:e}): no compliance"
    )]
    SingularStiffness {
        /// The condensed stiffness, force/length.
        c: [[f64; 3]; 3],
        /// Smallest eigenvalue of the symmetric energy form, force/length.
        min_eigenvalue: f64,
    },
    /// The sparse factorisation failed for a non-numerical reason.
    #[error("sparse factorisation: {0}")]
    Factorisation(String),
    /// The probe analysis cannot proceed (no probe left, no control probe, ...).
    #[error("probe analysis: {0}")]
    Probes(String),
}

impl AnalysisError {
    /// An [`AnalysisError::InvalidInput`].
    pub fn invalid(
        field: impl Into<String>,
        value: impl ToString,
        problem: impl Into<String>,
    ) -> Self {
        AnalysisError::InvalidInput {
            field: field.into(),
            value: value.to_string(),
            problem: problem.into(),
        }
    }
}
