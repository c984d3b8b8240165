//! The input of the stiffness analysis: a snapshot of an equilibrated contact network.
//!
//! Units as in the rest of the laboratory: lengths in the mean diameter d, forces per unit
//! length of disk, contact stiffnesses in force/length per length (force/length^2 in 2D).

use dem_msgs::{ContactRecord, ParticleRecord};
use serde::{Deserialize, Serialize};

use crate::error::AnalysisError;

/// A disk of the snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Particle {
    /// Position x of the centre, length (d). Finite.
    pub x: f64,
    /// Position y of the centre, length (d). Finite.
    pub y: f64,
    /// Radius, length (d), > 0. Used as the lever arm of the rotation at every contact.
    pub radius: f64,
}

/// A contact of the snapshot between disk `i` and the periodic image of disk `j`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Contact {
    /// Index of the first disk in [`NetworkSnapshot::particles`].
    pub i: u32,
    /// Index of the second disk in [`NetworkSnapshot::particles`].
    pub j: u32,
    /// Periodic image shift of `j`, in cell vectors: the contact is with
    /// `j + shift[0] a1 + shift[1] a2`. Informative only: the analysis uses `branch`.
    pub shift: [i32; 2],
    /// Branch vector `l` from the centre of `i` to the centre of the image of `j`, length (d).
    /// Finite, non-zero. The contact normal is `n = l / |l|`, the tangent `t = (-n_y, n_x)`.
    pub branch: [f64; 2],
    /// Normal force, repulsive, force per unit length, >= 0. Only contacts with
    /// `normal_force > 0` carry force and enter the stiffness matrix.
    pub normal_force: f64,
    /// Tangential force on `j` along `t = (-n_y, n_x)`, force per unit length. Finite; not
    /// used by the stiffness matrix (it is the elastic matrix, sliding contacts included).
    pub tangential_force: f64,
    /// Whether the contact slides (`|F_T| = mu F_N`). Reported only: sliding contacts
    /// contribute `K_T` like the others (elastic matrix, not a tangent matrix).
    pub sliding: bool,
}

/// An equilibrated contact network in a bi-periodic cell: the input of
/// [`crate::stiffness::stiffness`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkSnapshot {
    /// Engine step at which the snapshot was taken.
    pub step: u64,
    /// Cell matrix H, row-major `[H11, H12, H21, H22]`; its columns are the cell vectors,
    /// length (d). The cell area is `det H`, which must be > 0.
    pub cell_matrix: [f64; 4],
    /// Normal contact stiffness `K_N`, force/length per length of overlap, > 0.
    pub kn: f64,
    /// Tangential contact stiffness `K_T`, force/length per length of tangential
    /// displacement, >= 0. `K_T = 0` is a frictionless contact law: no contact resists a
    /// rotation, so every non-rattler's rotation is a floppy mode.
    pub kt: f64,
    /// Coulomb friction coefficient, dimensionless, >= 0 (reported only).
    pub mu: f64,
    /// The disks.
    pub particles: Vec<Particle>,
    /// The contacts (force-carrying or not).
    pub contacts: Vec<Contact>,
}

impl NetworkSnapshot {
    /// A snapshot from the message records of a `publish_snapshot` (positions, radii and the
    /// contact network). Does not validate: call [`NetworkSnapshot::validate`].
    pub fn from_records(
        step: u64,
        cell_matrix: [f64; 4],
        kn: f64,
        kt: f64,
        mu: f64,
        particles: &[ParticleRecord],
        contacts: &[ContactRecord],
    ) -> Self {
        NetworkSnapshot {
            step,
            cell_matrix,
            kn,
            kt,
            mu,
            particles: particles
                .iter()
                .map(|p| Particle {
                    x: p.x,
                    y: p.y,
                    radius: p.radius,
                })
                .collect(),
            contacts: contacts
                .iter()
                .map(|c| Contact {
                    i: c.i,
                    j: c.j,
                    shift: c.shift,
                    branch: c.branch,
                    normal_force: c.normal_force,
                    tangential_force: c.tangential_force,
                    sliding: c.is_sliding(),
                })
                .collect(),
        }
    }

    /// Cell area `det H`, length^2 (d^2). Positive for a valid snapshot.
    pub fn area(&self) -> f64 {
        let [h11, h12, h21, h22] = self.cell_matrix;
        h11 * h22 - h12 * h21
    }

    /// Checks the snapshot: every float finite, `det H > 0`, `kn > 0`, `kt >= 0`, `mu >= 0`,
    /// radii > 0, contacts naming existing particles, non-zero branches, `normal_force >= 0`,
    /// and no contact of a disk with itself without an image shift. The error names the
    /// record, e.g. `contacts[17].j = 900: no such particle (400 particles, allowed 0..=399)`.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        for (k, &h) in self.cell_matrix.iter().enumerate() {
            finite(&format!("cell_matrix[{k}]"), h)?;
        }
        let area = self.area();
        if area.is_nan() || area <= 0.0 {
            return Err(AnalysisError::invalid(
                "cell_matrix",
                format!("{:?} (det H = {area})", self.cell_matrix),
                "det H must be > 0",
            ));
        }
        positive("kn", self.kn)?;
        finite("kt", self.kt)?;
        if self.kt < 0.0 {
            return Err(AnalysisError::invalid("kt", self.kt, "must be >= 0"));
        }
        finite("mu", self.mu)?;
        if self.mu < 0.0 {
            return Err(AnalysisError::invalid("mu", self.mu, "must be >= 0"));
        }
        for (k, p) in self.particles.iter().enumerate() {
            finite(&format!("particles[{k}].x"), p.x)?;
            finite(&format!("particles[{k}].y"), p.y)?;
            positive(&format!("particles[{k}].radius"), p.radius)?;
        }
        let n = self.particles.len();
        let range = if n == 0 {
            "no particles".to_string()
        } else {
            format!("{n} particles, allowed 0..={}", n - 1)
        };
        for (k, c) in self.contacts.iter().enumerate() {
            if c.i as usize >= n {
                return Err(AnalysisError::invalid(
                    format!("contacts[{k}].i"),
                    c.i,
                    format!("no such particle ({range})"),
                ));
            }
            if c.j as usize >= n {
                return Err(AnalysisError::invalid(
                    format!("contacts[{k}].j"),
                    c.j,
                    format!("no such particle ({range})"),
                ));
            }
            if c.i == c.j && c.shift == [0, 0] {
                return Err(AnalysisError::invalid(
                    format!("contacts[{k}].j"),
                    c.j,
                    "a disk touches only another image of itself (j == i needs a non-zero shift)",
                ));
            }
            finite(&format!("contacts[{k}].branch[0]"), c.branch[0])?;
            finite(&format!("contacts[{k}].branch[1]"), c.branch[1])?;
            if c.branch == [0.0, 0.0] {
                return Err(AnalysisError::invalid(
                    format!("contacts[{k}].branch"),
                    "[0.0, 0.0]",
                    "must be a non-zero vector (centre of i to centre of the image of j)",
                ));
            }
            finite(&format!("contacts[{k}].normal_force"), c.normal_force)?;
            if c.normal_force < 0.0 {
                return Err(AnalysisError::invalid(
                    format!("contacts[{k}].normal_force"),
                    c.normal_force,
                    "must be >= 0 (repulsive)",
                ));
            }
            finite(
                &format!("contacts[{k}].tangential_force"),
                c.tangential_force,
            )?;
        }
        Ok(())
    }
}

fn finite(field: &str, v: f64) -> Result<(), AnalysisError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(AnalysisError::invalid(field, v, "must be finite"))
    }
}

fn positive(field: &str, v: f64) -> Result<(), AnalysisError> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(AnalysisError::invalid(field, v, "must be > 0"))
    }
}
