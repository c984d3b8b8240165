//! Particle arrays (structure of arrays): disks with translations and rotations.

use serde::{Deserialize, Serialize};

use crate::cell::Vec2;
use crate::error::{SimError, SimResult};

/// Polydisperse disks. Velocities are the **fluctuating** part `v' = v - L r` (the affine
/// part is carried by the cell). Units: length, mass per unit thickness, time as the engine's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Particles {
    /// Radius (length).
    pub radius: Vec<f64>,
    /// Mass (per unit thickness).
    pub mass: Vec<f64>,
    /// Moment of inertia about the centre, `m R^2 / 2` for a disk.
    pub inertia: Vec<f64>,
    /// Reduced position in the cell; wrapped into `[0, 1)` at each neighbour-list build and
    /// free to drift slightly outside between builds.
    pub s: Vec<Vec2>,
    /// Fluctuating velocity `v'` (length/time).
    pub v: Vec<Vec2>,
    /// Angular velocity (rad/time, counter-clockwise positive).
    pub omega: Vec<f64>,
    /// Net contact force at the current configuration (force per unit thickness).
    pub force: Vec<Vec2>,
    /// Net contact torque at the current configuration.
    pub torque: Vec<f64>,
}

impl Particles {
    /// The most disks a packing may have: the pair list indexes disks with 32-bit integers.
    pub const MAX_DISKS: usize = u32::MAX as usize;

    /// Disks at rest at reduced positions `s` with radii `radius`, of areal density `density`
    /// (`m = density * pi R^2`, `I = m R^2 / 2`).
    pub fn new(s: Vec<Vec2>, radius: Vec<f64>, density: f64) -> SimResult<Self> {
        let mass = radius
            .iter()
            .map(|r| density * std::f64::consts::PI * r * r)
            .collect();
        Self::with_masses(s, radius, mass)
    }

    /// Disks at rest with explicit masses.
    pub fn with_masses(s: Vec<Vec2>, radius: Vec<f64>, mass: Vec<f64>) -> SimResult<Self> {
        let n = s.len();
        if n > Self::MAX_DISKS {
            return Err(SimError::InvalidPacking(format!(
                "{n} disks (allowed: at most {}, the pair list's 32-bit disk indices)",
                Self::MAX_DISKS
            )));
        }
        if radius.len() != n || mass.len() != n {
            return Err(SimError::InvalidPacking(format!(
                "{n} positions but {} radii and {} masses",
                radius.len(),
                mass.len()
            )));
        }
        for (i, ((s, r), m)) in s.iter().zip(&radius).zip(&mass).enumerate() {
            if !(s.x.is_finite() && s.y.is_finite()) {
                return Err(SimError::InvalidPacking(format!(
                    "disk {i}: position is not finite ({}, {})",
                    s.x, s.y
                )));
            }
            if !(r.is_finite() && *r > 0.0) {
                return Err(SimError::InvalidPacking(format!(
                    "disk {i}: radius {r} (allowed: finite and > 0)"
                )));
            }
            if !(m.is_finite() && *m > 0.0) {
                return Err(SimError::InvalidPacking(format!(
                    "disk {i}: mass {m} (allowed: finite and > 0)"
                )));
            }
        }
        let inertia = mass
            .iter()
            .zip(&radius)
            .map(|(m, r)| 0.5 * m * r * r)
            .collect();
        Ok(Particles {
            radius,
            mass,
            inertia,
            v: vec![Vec2::zeros(); n],
            omega: vec![0.0; n],
            force: vec![Vec2::zeros(); n],
            torque: vec![0.0; n],
            s,
        })
    }

    /// Number of disks.
    pub fn len(&self) -> usize {
        self.s.len()
    }

    /// Whether there are no disks.
    pub fn is_empty(&self) -> bool {
        self.s.is_empty()
    }

    /// Largest radius (length).
    pub fn max_radius(&self) -> f64 {
        self.radius.iter().cloned().fold(0.0, f64::max)
    }

    /// Smallest mass.
    pub fn min_mass(&self) -> f64 {
        self.mass.iter().cloned().fold(f64::INFINITY, f64::min)
    }

    /// Mean diameter (length).
    pub fn mean_diameter(&self) -> f64 {
        2.0 * self.radius.iter().sum::<f64>() / self.len().max(1) as f64
    }

    /// The disks renumbered: disk `k` of the result is disk `order[k]` of `self` (every array
    /// follows). `order` must hold every number below [`Particles::len`] once.
    pub fn renumbered(&self, order: &[usize]) -> SimResult<Particles> {
        let n = self.len();
        if order.len() != n {
            return Err(SimError::InvalidPacking(format!(
                "a renumbering of {} disks for a packing of {n}",
                order.len()
            )));
        }
        let mut seen = vec![false; n];
        for &k in order {
            match seen.get_mut(k) {
                Some(s) if !*s => *s = true,
                _ => {
                    return Err(SimError::InvalidPacking(format!(
                        "a renumbering that names disk {k} twice or beyond the {n} disks"
                    )));
                }
            }
        }
        fn pick<T: Copy>(values: &[T], order: &[usize]) -> Vec<T> {
            order.iter().map(|&k| values[k]).collect()
        }
        Ok(Particles {
            radius: pick(&self.radius, order),
            mass: pick(&self.mass, order),
            inertia: pick(&self.inertia, order),
            s: pick(&self.s, order),
            v: pick(&self.v, order),
            omega: pick(&self.omega, order),
            force: pick(&self.force, order),
            torque: pick(&self.torque, order),
        })
    }

    /// Total disk area (length^2).
    pub fn solid_area(&self) -> f64 {
        self.radius
            .iter()
            .map(|r| std::f64::consts::PI * r * r)
            .sum()
    }
}
