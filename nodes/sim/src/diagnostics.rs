//! Diagnostics of a state: coordination (with and without rattlers), solid fraction, energies,
//! unbalanced forces and torques, and the equilibrium criteria of DESIGN §5.

use serde::{Deserialize, Serialize};

use crate::engine::SimState;
use crate::particles::Particles;

/// Number of force-carrying contacts (`F_N > 0`) of every disk.
pub fn contact_counts(state: &SimState) -> Vec<u32> {
    let mut counts = vec![0u32; state.particles.len()];
    for (p, f) in state.neighbors.pairs.iter().zip(&state.neighbors.fnorm) {
        if *f > 0.0 {
            counts[p.i as usize] += 1;
            counts[p.j as usize] += 1;
        }
    }
    counts
}

/// Rattlers: disks with fewer than `min_contacts` force-carrying contacts with non-rattlers,
/// removed recursively (DESIGN uses 2). `true` marks a rattler.
pub fn rattlers(state: &SimState, min_contacts: u32) -> Vec<bool> {
    let n = state.particles.len();
    let mut rattler = vec![false; n];
    let contacts: Vec<(usize, usize)> = state
        .neighbors
        .pairs
        .iter()
        .zip(&state.neighbors.fnorm)
        .filter(|(_, f)| **f > 0.0)
        .map(|(p, _)| (p.i as usize, p.j as usize))
        .collect();
    loop {
        let mut counts = vec![0u32; n];
        for &(i, j) in &contacts {
            if !rattler[i] && !rattler[j] {
                counts[i] += 1;
                counts[j] += 1;
            }
        }
        let mut changed = false;
        for p in 0..n {
            if !rattler[p] && counts[p] < min_contacts {
                rattler[p] = true;
                changed = true;
            }
        }
        if !changed {
            return rattler;
        }
    }
}

/// Coordination of a packing.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coordination {
    /// Force-carrying contacts.
    pub contacts: usize,
    /// `z = 2 N_c / N` over all disks.
    pub z: f64,
    /// `z* = 2 N_c* / N*` over non-rattlers and their contacts.
    pub z_star: f64,
    /// Fraction of disks that are rattlers.
    pub rattler_fraction: f64,
}

/// Coordination numbers with and without rattlers.
pub fn coordination(state: &SimState) -> Coordination {
    let n = state.particles.len();
    let rattler = rattlers(state, 2);
    let mut contacts = 0usize;
    let mut backbone = 0usize;
    for (p, f) in state.neighbors.pairs.iter().zip(&state.neighbors.fnorm) {
        if *f > 0.0 {
            contacts += 1;
            if !rattler[p.i as usize] && !rattler[p.j as usize] {
                backbone += 1;
            }
        }
    }
    let n_star = rattler.iter().filter(|r| !**r).count();
    Coordination {
        contacts,
        z: 2.0 * contacts as f64 / n.max(1) as f64,
        z_star: if n_star > 0 {
            2.0 * backbone as f64 / n_star as f64
        } else {
            0.0
        },
        rattler_fraction: (n - n_star) as f64 / n.max(1) as f64,
    }
}

/// Solid fraction: disk area over cell area.
pub fn solid_fraction(state: &SimState) -> f64 {
    state.particles.solid_area() / state.cell.area()
}

/// Fluctuating kinetic energy (translation + rotation) of the disks selected by `mask`
/// (`mask[p] == true` excludes `p`), energy per thickness.
pub fn kinetic_energy(p: &Particles, exclude: Option<&[bool]>) -> f64 {
    let mut e = 0.0;
    for k in 0..p.len() {
        if exclude.is_some_and(|x| x[k]) {
            continue;
        }
        e += 0.5 * p.mass[k] * p.v[k].norm_squared() + 0.5 * p.inertia[k] * p.omega[k] * p.omega[k];
    }
    e
}

/// Elastic energy stored in the contacts: `sum K_N h^2/2 + F_T^2/(2 K_T)`.
pub fn elastic_energy(state: &SimState) -> f64 {
    let h = state.cell.h;
    let p = &state.particles;
    let nl = &state.neighbors;
    let mut e = 0.0;
    for (k, pr) in nl.pairs.iter().enumerate() {
        if nl.fnorm[k] == 0.0 && nl.ftan[k] == 0.0 {
            continue;
        }
        let l = h * (p.s[pr.j as usize] - p.s[pr.i as usize] + pr.shift());
        let overlap = (p.radius[pr.i as usize] + p.radius[pr.j as usize] - l.norm()).max(0.0);
        e +=
            0.5 * state.law.kn * overlap * overlap + nl.ftan[k] * nl.ftan[k] / (2.0 * state.law.kt);
    }
    e
}

/// Equilibrium tolerances (DESIGN §5), each relative to the scale named.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EquilibriumCriteria {
    /// Net force on every non-rattler, in units of `P d`.
    pub force: f64,
    /// Net torque on every non-rattler, in units of `P d^2`.
    pub torque: f64,
    /// Error of every stress-controlled component, in units of `P`.
    pub stress: f64,
    /// Kinetic energy of the non-rattlers over the elastic energy of the contacts.
    pub kinetic: f64,
}

impl Default for EquilibriumCriteria {
    fn default() -> Self {
        EquilibriumCriteria {
            force: 1e-4,
            torque: 1e-4,
            stress: 1e-4,
            kinetic: 1e-4,
        }
    }
}

impl EquilibriumCriteria {
    /// "Finely equilibrated": every tolerance ten times tighter.
    pub fn fine(&self) -> Self {
        EquilibriumCriteria {
            force: self.force / 10.0,
            torque: self.torque / 10.0,
            stress: self.stress / 10.0,
            kinetic: self.kinetic / 10.0,
        }
    }

    /// Checks every tolerance is finite and not below what double precision can resolve:
    /// `force`, `torque`, `stress` >= [`MIN_FORCE_TOLERANCE`] (`1e-12`), `kinetic` >=
    /// [`MIN_KINETIC_TOLERANCE`] (`1e-24`). The error names the field and the allowed range.
    pub fn validate(&self) -> crate::error::SimResult<()> {
        for (field, value, floor, why) in [
            (
                "equilibrium.force",
                self.force,
                MIN_FORCE_TOLERANCE,
                "P d: a contact force K_N h is known to kappa eps P d",
            ),
            (
                "equilibrium.torque",
                self.torque,
                MIN_FORCE_TOLERANCE,
                "P d^2: torques are radii times contact forces",
            ),
            (
                "equilibrium.stress",
                self.stress,
                MIN_FORCE_TOLERANCE,
                "P: the stress sums contact forces times branch vectors",
            ),
            (
                "equilibrium.kinetic",
                self.kinetic,
                MIN_KINETIC_TOLERANCE,
                "of the elastic energy: the square of the force floor",
            ),
        ] {
            if !(value.is_finite() && value >= floor) {
                return Err(crate::error::SimError::invalid(
                    field,
                    value,
                    format!(
                        "finite and >= {floor:e} ({why}; tighter is below double-precision round-off and never met)"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Smallest force, torque and stress tolerance of [`EquilibriumCriteria`] (units `P d`,
/// `P d^2`, `P`): `1e-12`.
///
/// Why this floor. Every one of the three measures is a sum of contact forces scaled by the
/// force scale `P d` of one contact (the stress error and the torque are such sums times
/// branch vectors or radii, scaled by `P` and `P d^2`). A contact force is `K_N h`, with the
/// overlap `h = R_i + R_j - |l|` a difference of lengths of order `d` known to a relative
/// `eps = 2.2e-16` at best, so each force carries an absolute error of at least
/// `K_N eps d = kappa eps P d`: `2e-13 P d` at the paper's softest level `kappa = 1e3`,
/// `2e-12` at `kappa = 1e4`, growing with the cell size (branch vectors come from reduced
/// coordinates times the cell matrix). Independently of `kappa`, summing the few contact
/// forces of order `P d` of a disk leaves `~z eps ~ 1e-15`. `1e-12` is the order of the
/// contact-force round-off at `kappa = 1e3 .. 1e4`; a tolerance below it cannot be told from
/// round-off for any specimen of the study. Real packings stall higher (measured in
/// `tests/stability_failures.rs` on a 128-disk A4 packing, `kappa = 1e4`, held for 60 000
/// steps, medians of the second half: the largest net force stalls at `1e-10 P d`, the torque
/// at `8e-12 P d^2`, the stress error fluctuates around `3e-12 P`).
pub const MIN_FORCE_TOLERANCE: f64 = 1e-12;

/// Smallest kinetic tolerance of [`EquilibriumCriteria`] (kinetic over elastic energy,
/// dimensionless): `1e-24`, the square of [`MIN_FORCE_TOLERANCE`]. The kinetic energy is
/// quadratic in the velocity fluctuations, which round-off forces `dF` drive in springs of
/// stiffness `K_N`: their energy `~dF^2 / K_N` per contact against the elastic energy
/// `~F^2 / K_N`, so the ratio cannot be resolved below `(dF/F)^2 = (1e-12)^2`. Measured: the
/// rotational kinetic energy of a held 128-disk A4 packing stalls at `5e-24` of the elastic
/// energy. The measure itself ([`EquilibriumReport::kinetic`]) stalls much higher, at
/// `1e-10 .. 1e-8`: it includes the translation of the packing's centre of mass, which no
/// dashpot damps ([`drift_kinetic_energy`]); kinetic tolerances below that drift are never
/// met either.
pub const MIN_KINETIC_TOLERANCE: f64 = 1e-24;

/// Kinetic energy of the mean (centre-of-mass) motion of the disks not excluded by `exclude`,
/// `M |v_mean|^2 / 2` with `M` their total mass (energy per thickness). It is part of
/// [`kinetic_energy`] and of the equilibrium measure, and nothing damps it (contact forces are
/// internal), so it sets the floor of the kinetic measure of a held packing.
pub fn drift_kinetic_energy(p: &Particles, exclude: Option<&[bool]>) -> f64 {
    let mut momentum = crate::cell::Vec2::zeros();
    let mut mass = 0.0;
    for k in 0..p.len() {
        if exclude.is_some_and(|x| x[k]) {
            continue;
        }
        momentum += p.v[k] * p.mass[k];
        mass += p.mass[k];
    }
    if mass > 0.0 {
        0.5 * momentum.norm_squared() / mass
    } else {
        0.0
    }
}

/// Measured equilibrium quantities, in the units of [`EquilibriumCriteria`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EquilibriumReport {
    /// Largest net force on a non-rattler / (P d).
    pub force: f64,
    /// Largest net torque on a non-rattler / (P d^2).
    pub torque: f64,
    /// Largest stress error of a controlled component / P.
    pub stress: f64,
    /// Kinetic energy of non-rattlers / elastic energy (fluctuating velocities, including the
    /// drift of their centre of mass: see [`drift_kinetic_energy`]).
    pub kinetic: f64,
}

impl EquilibriumReport {
    /// Measures `state`; `stress_error` is the largest error of the controlled components
    /// (force/length), `pressure` the scale `P`, `diameter` the scale `d`.
    pub fn measure(state: &SimState, stress_error: f64, pressure: f64, diameter: f64) -> Self {
        let rattler = rattlers(state, 2);
        let p = &state.particles;
        let mut fmax = 0.0f64;
        let mut tmax = 0.0f64;
        for ((f, t), _) in p
            .force
            .iter()
            .zip(&p.torque)
            .zip(&rattler)
            .filter(|(_, r)| !**r)
        {
            {
                fmax = fmax.max(f.norm());
                tmax = tmax.max(t.abs());
            }
        }
        let ke = kinetic_energy(p, Some(&rattler));
        let el = elastic_energy(state);
        EquilibriumReport {
            force: fmax / (pressure * diameter),
            torque: tmax / (pressure * diameter * diameter),
            stress: stress_error / pressure,
            kinetic: if el > 0.0 { ke / el } else { f64::INFINITY },
        }
    }

    /// Whether every tolerance is met.
    pub fn meets(&self, c: &EquilibriumCriteria) -> bool {
        self.force <= c.force
            && self.torque <= c.torque
            && self.stress <= c.stress
            && self.kinetic <= c.kinetic
    }
}
