//! Contact law parameters (paper §2) and their validation.

use serde::{Deserialize, Serialize};

use crate::error::{SimError, SimResult, require_non_negative, require_positive};

/// How the normal dashpot coefficient `alpha_N` is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DampingModel {
    /// The paper's choice: one global `alpha_N = zeta * sqrt(2 K_N m)` with `m` the mass of a
    /// disk of the mean diameter (`ContactLaw::typical_mass`).
    #[default]
    Global,
    /// Per pair: `alpha_N = 2 zeta sqrt(K_N m_ij)` with the reduced mass
    /// `m_ij = m_i m_j / (m_i + m_j)` (equal to the global one for two typical disks).
    PerPairReducedMass,
}

/// The contact law: linear normal spring + normal dashpot (unilateral), tangential spring with
/// incremental history and a Coulomb bound on the total (clipped) normal force.
///
/// Units: stiffnesses in force/length per length (2D forces are per unit thickness), masses
/// per unit thickness.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactLaw {
    /// Normal stiffness `K_N`, force/length^2 (2D).
    pub kn: f64,
    /// Tangential stiffness `K_T`, force/length^2 (2D).
    pub kt: f64,
    /// Coulomb friction coefficient `mu` (may change during a run, e.g. lubricated preparation).
    pub mu: f64,
    /// Damping ratio `zeta = alpha_N / sqrt(2 K_N m)`.
    pub zeta: f64,
    /// Mass of a disk of the mean diameter, the `m` of `zeta` (mass per unit thickness).
    pub typical_mass: f64,
    /// Global or per-pair dashpot.
    pub damping: DampingModel,
}

impl ContactLaw {
    /// The paper's law for stiffness level `kappa = K_N / P` at pressure `pressure`:
    /// `K_T = K_N`, `mu = 0.3`, `zeta = 0.9`.
    pub fn paper(kappa: f64, pressure: f64, typical_mass: f64) -> SimResult<Self> {
        require_positive("kappa", kappa)?;
        require_positive("pressure", pressure)?;
        let law = ContactLaw {
            kn: kappa * pressure,
            kt: kappa * pressure,
            mu: 0.3,
            zeta: 0.9,
            typical_mass,
            damping: DampingModel::Global,
        };
        law.validate()?;
        Ok(law)
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> SimResult<()> {
        require_positive("kn", self.kn)?;
        require_positive("kt", self.kt)?;
        require_non_negative("mu", self.mu)?;
        require_non_negative("zeta", self.zeta)?;
        require_positive("typical_mass", self.typical_mass)?;
        Ok(())
    }

    /// Sets the friction coefficient (validated), e.g. to end a lubricated preparation.
    pub fn set_friction(&mut self, mu: f64) -> SimResult<()> {
        self.mu = require_non_negative("mu", mu)?;
        Ok(())
    }

    /// The global dashpot coefficient `alpha_N = zeta sqrt(2 K_N m)`, force*time/length.
    pub fn alpha_global(&self) -> f64 {
        self.zeta * (2.0 * self.kn * self.typical_mass).sqrt()
    }

    /// The dashpot coefficient for a pair of masses `mi`, `mj`.
    #[inline]
    pub fn alpha(&self, mi: f64, mj: f64) -> f64 {
        match self.damping {
            DampingModel::Global => self.alpha_global(),
            DampingModel::PerPairReducedMass => {
                2.0 * self.zeta * (self.kn * mi * mj / (mi + mj)).sqrt()
            }
        }
    }

    /// `K_T / K_N`.
    pub fn stiffness_ratio(&self) -> f64 {
        self.kt / self.kn
    }
}

/// How the time step is chosen: `dt = c * sqrt(m_min / K_N)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimeStep {
    /// The time-step factor `c` (dimensionless).
    pub c: f64,
    /// Allow `c` above the estimated stability limit (studies that cross it).
    pub allow_unstable: bool,
}

impl Default for TimeStep {
    fn default() -> Self {
        TimeStep {
            c: 0.15,
            allow_unstable: false,
        }
    }
}

impl TimeStep {
    /// The time step for the given law and smallest mass, refusing `c` above `c_limit` unless
    /// `allow_unstable` is set.
    pub fn dt(&self, law: &ContactLaw, m_min: f64, c_limit: f64) -> SimResult<f64> {
        require_positive("c", self.c)?;
        if self.c > c_limit && !self.allow_unstable {
            return Err(SimError::invalid(
                "c",
                self.c,
                format!(
                    "0 < c <= {c_limit:.4} (estimated stability limit of the stiffest two-disk mode); set allow_unstable to cross it"
                ),
            ));
        }
        Ok(self.c * (m_min / law.kn).sqrt())
    }
}
