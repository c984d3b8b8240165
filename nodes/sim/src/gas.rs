//! Seeded random gas: non-overlapping polydisperse disks in a square periodic cell.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::cell::{Cell, Vec2};
use crate::error::{SimError, SimResult, require_positive};
use crate::particles::Particles;

/// A random gas specimen. Lengths in units of the mean diameter `d`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GasSpec {
    /// Number of disks.
    pub particles: usize,
    /// Smallest diameter (length); diameters are uniform in `[d_min, d_max]`.
    pub d_min: f64,
    /// Largest diameter (length).
    pub d_max: f64,
    /// Solid fraction of the gas (disk area / cell area).
    pub solid_fraction: f64,
    /// Areal mass density `rho` (`m = rho pi R^2`).
    pub density: f64,
    /// Seed of the random generator (ChaCha8).
    pub seed: u64,
}

impl Default for GasSpec {
    fn default() -> Self {
        GasSpec {
            particles: 1000,
            d_min: 0.7,
            d_max: 1.3,
            solid_fraction: 0.45,
            density: 1.0,
            seed: 1,
        }
    }
}

impl GasSpec {
    /// Checks the ranges.
    pub fn validate(&self) -> SimResult<()> {
        if self.particles < 2 {
            return Err(SimError::invalid("particles", self.particles, ">= 2"));
        }
        require_positive("d_min", self.d_min)?;
        if !(self.d_max >= self.d_min && self.d_max.is_finite()) {
            return Err(SimError::invalid(
                "d_max",
                self.d_max,
                format!(">= d_min = {}", self.d_min),
            ));
        }
        if !(self.solid_fraction > 0.0 && self.solid_fraction <= 0.55) {
            return Err(SimError::invalid(
                "solid_fraction",
                self.solid_fraction,
                "(0, 0.55] (random sequential placement cannot fill more)",
            ));
        }
        require_positive("density", self.density)?;
        Ok(())
    }

    /// Draws the gas: returns the disks at rest and the square cell.
    pub fn generate(&self) -> SimResult<(Particles, Cell)> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut radius: Vec<f64> = (0..self.particles)
            .map(|_| 0.5 * (self.d_min + (self.d_max - self.d_min) * rng.random::<f64>()))
            .collect();
        // place large disks first: far fewer rejections
        radius.sort_by(|a, b| b.total_cmp(a));
        let area: f64 = radius.iter().map(|r| std::f64::consts::PI * r * r).sum();
        let side = (area / self.solid_fraction).sqrt();
        let cell_size = self.d_max;
        let nb = ((side / cell_size).floor() as usize).max(1);
        let mut grid: Vec<Vec<usize>> = vec![Vec::new(); nb * nb];
        let mut pos: Vec<Vec2> = Vec::with_capacity(self.particles);
        let max_tries = 100_000;
        for (p, &r) in radius.iter().enumerate() {
            let mut placed = false;
            for _ in 0..max_tries {
                let c = Vec2::new(rng.random::<f64>() * side, rng.random::<f64>() * side);
                let (bx, by) = (
                    ((c.x / side * nb as f64) as usize).min(nb - 1),
                    ((c.y / side * nb as f64) as usize).min(nb - 1),
                );
                let mut free = true;
                'scan: for dy in -1i64..=1 {
                    for dx in -1i64..=1 {
                        let gx = (bx as i64 + dx).rem_euclid(nb as i64) as usize;
                        let gy = (by as i64 + dy).rem_euclid(nb as i64) as usize;
                        for &q in &grid[gy * nb + gx] {
                            let mut d = pos[q] - c;
                            d.x -= side * (d.x / side).round();
                            d.y -= side * (d.y / side).round();
                            let reach = r + radius[q];
                            if d.norm_squared() < reach * reach {
                                free = false;
                                break 'scan;
                            }
                        }
                    }
                }
                if free {
                    grid[by * nb + bx].push(p);
                    pos.push(c);
                    placed = true;
                    break;
                }
            }
            if !placed {
                return Err(SimError::InvalidPacking(format!(
                    "could not place disk {p} of {} after {max_tries} tries: lower solid_fraction ({})",
                    self.particles, self.solid_fraction
                )));
            }
        }
        let s = pos.iter().map(|c| c / side).collect();
        let particles = Particles::new(s, radius, self.density)?;
        Ok((particles, Cell::rectangle(side, side)))
    }
}
