//! Neighbour search: a Verlet list with a skin, built from cell lists in reduced coordinates,
//! valid for any sheared or stretched cell.
//!
//! A pair `(i, j, n)` with `i < j` and integer image shift `n` has branch vector
//! `l_ij = H (s_j + n - s_i)`. The list holds every pair closer than `R_i + R_j + skin` at the
//! build. It stays valid while no excluded pair can have come into contact, which
//! [`NeighborList::needs_rebuild`] checks rigorously, including the cell's own deformation:
//! with `delta` the largest particle displacement since the build (measured with the current
//! `H`) and `G = H H_build^-1 - I`, a rebuild is due once
//! `2 delta + |G|_2 (2 R_max + skin) >= skin`.
//!
//! The list also carries the contact state that lives on pairs: the elastic tangential
//! displacement (history) and the normal and tangential forces of the last evaluation.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cell::{Cell, Mat2, Vec2, spectral_norm};
use crate::error::{SimError, SimResult};
use crate::particles::Particles;

/// A candidate pair: particles `i < j` and the image shift of `j`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Pair {
    /// First particle (the smaller index).
    pub i: u32,
    /// Second particle.
    pub j: u32,
    /// Image shift of `j` along `a1`.
    pub n1: i16,
    /// Image shift of `j` along `a2`.
    pub n2: i16,
}

impl Pair {
    /// The image shift as a vector of reduced coordinates.
    #[inline]
    pub fn shift(&self) -> Vec2 {
        Vec2::new(self.n1 as f64, self.n2 as f64)
    }
}

/// The Verlet list and the per-pair contact state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct NeighborList {
    /// Skin distance (length).
    pub skin: f64,
    /// Candidate pairs, sorted by `(i, j, n1, n2)`.
    pub pairs: Vec<Pair>,
    /// Elastic tangential displacement of each pair (length), along the current tangent.
    pub ut: Vec<f64>,
    /// Normal force of each pair at the last evaluation (>= 0, force per thickness).
    pub fnorm: Vec<f64>,
    /// Tangential force on `j` along `t = (-n_y, n_x)` at the last evaluation.
    pub ftan: Vec<f64>,
    /// Reduced positions at the build.
    pub s_build: Vec<Vec2>,
    /// Cell matrix at the build.
    pub h_build: Mat2,
    /// Number of builds so far.
    pub builds: u64,
}

impl NeighborList {
    /// An empty list with the given skin; the first [`NeighborList::needs_rebuild`] is true.
    pub fn new(skin: f64) -> Self {
        NeighborList {
            skin,
            ..Default::default()
        }
    }

    /// Whether a pair outside the list may have come into contact since the build.
    /// `max_disp2` is the squared largest displacement since the build (length^2).
    pub fn needs_rebuild(&self, cell: &Cell, max_disp2: f64, r_max: f64) -> bool {
        if self.builds == 0 || self.s_build.is_empty() {
            return true;
        }
        let g = match self.h_build.try_inverse() {
            Some(inv) => cell.h * inv - Mat2::identity(),
            None => return true,
        };
        2.0 * max_disp2.sqrt() + spectral_norm(&g) * (2.0 * r_max + self.skin) >= self.skin
    }

    /// Number of pairs in contact (`F_N > 0`) at the last evaluation.
    pub fn contacts(&self) -> usize {
        self.fnorm.iter().filter(|f| **f > 0.0).count()
    }

    /// Wraps positions into `[0, 1)`, rebuilds the list and carries over the tangential
    /// history of pairs that persist (their image shift follows the wrap).
    pub fn rebuild(&mut self, particles: &mut Particles, cell: &Cell) -> SimResult<()> {
        let n = particles.len();
        let wraps: Vec<[i32; 2]> = particles
            .s
            .par_iter_mut()
            .map(|s| {
                let w = [s.x.floor(), s.y.floor()];
                s.x -= w[0];
                s.y -= w[1];
                // floor of a value in [1 - ulp, 1) wrapped to exactly 1.0 by round-off
                if s.x >= 1.0 {
                    s.x -= 1.0;
                }
                if s.y >= 1.0 {
                    s.y -= 1.0;
                }
                [w[0] as i32, w[1] as i32]
            })
            .collect();
        let r_max = particles.max_radius();
        let cutoff = 2.0 * r_max + self.skin;
        let (h1, h2) = cell.heights();
        if h1 <= cutoff || h2 <= cutoff {
            return Err(SimError::InvalidPacking(format!(
                "cell heights ({h1:.4}, {h2:.4}) must exceed the pair cutoff 2 R_max + skin = {cutoff:.4}: the cell is too small or too sheared"
            )));
        }
        let nb1 = (h1 / cutoff).floor() as usize;
        let nb2 = (h2 / cutoff).floor() as usize;
        let new_pairs = if nb1 >= 3 && nb2 >= 3 {
            binned_pairs(particles, cell, self.skin, nb1, nb2)
        } else {
            all_pairs(particles, cell, self.skin)
        };
        // carry tangential history over: old shift n becomes n + w_j - w_i
        let mut new_ut = vec![0.0; new_pairs.len()];
        for (p, &ut) in self.pairs.iter().zip(&self.ut) {
            if ut == 0.0 {
                continue;
            }
            let (wi, wj) = (wraps[p.i as usize], wraps[p.j as usize]);
            let key = Pair {
                i: p.i,
                j: p.j,
                n1: p.n1 + (wj[0] - wi[0]) as i16,
                n2: p.n2 + (wj[1] - wi[1]) as i16,
            };
            if let Ok(k) = new_pairs.binary_search(&key) {
                new_ut[k] = ut;
            }
        }
        let m = new_pairs.len();
        self.pairs = new_pairs;
        self.ut = new_ut;
        self.fnorm = vec![0.0; m];
        self.ftan = vec![0.0; m];
        self.s_build.clone_from(&particles.s);
        self.s_build.truncate(n);
        self.h_build = cell.h;
        self.builds += 1;
        Ok(())
    }
}

#[inline]
fn within(cell: &Cell, particles: &Particles, i: usize, j: usize, shift: Vec2, skin: f64) -> bool {
    let l = cell.h * (particles.s[j] + shift - particles.s[i]);
    let reach = particles.radius[i] + particles.radius[j] + skin;
    l.norm_squared() < reach * reach
}

/// Cell-list search: bins of reduced size `1/nb1 x 1/nb2`, each at least one cutoff high.
fn binned_pairs(
    particles: &Particles,
    cell: &Cell,
    skin: f64,
    nb1: usize,
    nb2: usize,
) -> Vec<Pair> {
    let n = particles.len();
    let bin_of = |s: &Vec2| -> (usize, usize) {
        let b1 = ((s.x * nb1 as f64) as usize).min(nb1 - 1);
        let b2 = ((s.y * nb2 as f64) as usize).min(nb2 - 1);
        (b1, b2)
    };
    // counting sort of particles into bins (deterministic: particle order within a bin)
    let mut start = vec![0u32; nb1 * nb2 + 1];
    let bins: Vec<(usize, usize)> = particles.s.iter().map(bin_of).collect();
    for &(b1, b2) in &bins {
        start[b2 * nb1 + b1 + 1] += 1;
    }
    for b in 0..nb1 * nb2 {
        start[b + 1] += start[b];
    }
    let mut fill = start.clone();
    let mut members = vec![0u32; n];
    for (p, &(b1, b2)) in bins.iter().enumerate() {
        let b = b2 * nb1 + b1;
        members[fill[b] as usize] = p as u32;
        fill[b] += 1;
    }
    let per_particle: Vec<Vec<Pair>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let (b1, b2) = bins[i];
            let mut found = Vec::new();
            for d2 in -1i64..=1 {
                let (c2, n2) = wrap_bin(b2 as i64 + d2, nb2);
                for d1 in -1i64..=1 {
                    let (c1, n1) = wrap_bin(b1 as i64 + d1, nb1);
                    let b = c2 * nb1 + c1;
                    let shift = Vec2::new(n1 as f64, n2 as f64);
                    for &j in &members[start[b] as usize..start[b + 1] as usize] {
                        let j = j as usize;
                        if j > i && within(cell, particles, i, j, shift, skin) {
                            found.push(Pair {
                                i: i as u32,
                                j: j as u32,
                                n1,
                                n2,
                            });
                        }
                    }
                }
            }
            found.sort_unstable();
            found
        })
        .collect();
    per_particle.concat()
}

#[inline]
fn wrap_bin(b: i64, nb: usize) -> (usize, i16) {
    if b < 0 {
        (nb - 1, -1)
    } else if b >= nb as i64 {
        (0, 1)
    } else {
        (b as usize, 0)
    }
}

/// All-pairs search over the nine nearest images, for cells fewer than three bins wide.
fn all_pairs(particles: &Particles, cell: &Cell, skin: f64) -> Vec<Pair> {
    let n = particles.len();
    let per_particle: Vec<Vec<Pair>> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut found = Vec::new();
            for j in i + 1..n {
                for n1 in -1i16..=1 {
                    for n2 in -1i16..=1 {
                        let shift = Vec2::new(n1 as f64, n2 as f64);
                        if within(cell, particles, i, j, shift, skin) {
                            found.push(Pair {
                                i: i as u32,
                                j: j as u32,
                                n1,
                                n2,
                            });
                        }
                    }
                }
            }
            found
        })
        .collect();
    per_particle.concat()
}
