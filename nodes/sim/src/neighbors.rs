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
use crate::force_blocks::{
    CachedForceBlocks, FORCE_BLOCKS, ForceBlocks, LEGACY_FORCE_BLOCKS, MAX_FORCE_BLOCKS,
};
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
    /// Number of blocks of the force pass ([`crate::force_blocks`]): part of the arithmetic
    /// (the order in which each disk's forces are added), hence kept with the state. Lists
    /// saved before it was kept read back as
    /// [`crate::force_blocks::LEGACY_FORCE_BLOCKS`], the count they were computed with. Set it
    /// with [`NeighborList::set_force_blocks_count`].
    #[serde(default = "legacy_force_blocks")]
    force_blocks_count: usize,
    /// Where the force pass adds up its blocks' forces, made from `pairs` at each build (not
    /// saved: a list read back makes it again when first asked).
    #[serde(skip)]
    force_blocks: CachedForceBlocks,
}

/// The block count of a list saved before the count was kept.
fn legacy_force_blocks() -> usize {
    LEGACY_FORCE_BLOCKS
}

impl NeighborList {
    /// An empty list with the given skin; the first [`NeighborList::needs_rebuild`] is true.
    pub fn new(skin: f64) -> Self {
        NeighborList {
            skin,
            force_blocks_count: FORCE_BLOCKS,
            ..Default::default()
        }
    }

    /// Number of blocks of the force pass (see the field's documentation).
    pub fn force_blocks_count(&self) -> usize {
        self.force_blocks_count
    }

    /// Sets the number of blocks of the force pass, 1 to
    /// [`crate::force_blocks::MAX_FORCE_BLOCKS`]: more blocks balance threads of unequal
    /// speed better, fewer cost less to add up. It changes the order of additions, hence the
    /// last bits of the forces, and takes effect at the next force evaluation.
    pub fn set_force_blocks_count(&mut self, count: usize) -> SimResult<()> {
        if !(1..=MAX_FORCE_BLOCKS).contains(&count) {
            return Err(SimError::InvalidParameter {
                field: "force_blocks".into(),
                value: count.to_string(),
                allowed: format!("an integer from 1 to {MAX_FORCE_BLOCKS}"),
            });
        }
        self.force_blocks_count = count;
        Ok(())
    }

    /// Checks a list that did not come from [`NeighborList::rebuild`] (one read back from a
    /// checkpoint) against a packing of `disks` disks: one contact state per pair, and every
    /// pair `i < j < disks`. An error names the field and the allowed range.
    pub fn check(&self, disks: usize) -> SimResult<()> {
        let pairs = self.pairs.len();
        for (field, len) in [
            ("neighbors.ut", self.ut.len()),
            ("neighbors.fnorm", self.fnorm.len()),
            ("neighbors.ftan", self.ftan.len()),
        ] {
            if len != pairs {
                return Err(SimError::invalid(
                    format!("{field} (length)"),
                    len,
                    format!("{pairs}, one entry per pair"),
                ));
            }
        }
        if self.builds > 0 && self.s_build.len() != disks {
            return Err(SimError::invalid(
                "neighbors.s_build (length)",
                self.s_build.len(),
                format!("{disks}, one entry per disk"),
            ));
        }
        if let Some((k, p)) = self
            .pairs
            .iter()
            .enumerate()
            .find(|(_, p)| p.i >= p.j || p.j as usize >= disks)
        {
            return Err(SimError::invalid(
                format!("neighbors.pairs[{k}] (disks i, j)"),
                format!("({}, {})", p.i, p.j),
                format!("i < j < {disks}"),
            ));
        }
        Ok(())
    }

    /// The layout of the force pass's block sums for the current pairs over `disks` disks
    /// (made at each build, or here for a list that has none, such as one read back from a
    /// checkpoint), with the pairs and their contact state: `(layout, pairs, u_T, F_N, F_T)`.
    #[allow(clippy::type_complexity)]
    pub fn force_pass_parts(
        &mut self,
        disks: usize,
    ) -> (&ForceBlocks, &[Pair], &mut [f64], &mut [f64], &mut [f64]) {
        let count = self.force_blocks_count;
        if let Some(b) = &self.force_blocks.0
            && !b.fits(self.pairs.len(), disks, count)
        {
            self.force_blocks.0 = None;
        }
        let layout = self
            .force_blocks
            .0
            .get_or_insert_with(|| ForceBlocks::new(&self.pairs, disks, count));
        (
            layout,
            &self.pairs,
            &mut self.ut,
            &mut self.fnorm,
            &mut self.ftan,
        )
    }

    /// Takes the force pass's layout out of the list, made first for the current pairs over
    /// `disks` disks as [`NeighborList::force_pass_parts`] makes it: a pass can then read it
    /// while it writes the list's contact state. [`NeighborList::restore_force_blocks`] gives
    /// it back (a list without it makes it again when next asked).
    pub(crate) fn take_force_blocks(&mut self, disks: usize) -> ForceBlocks {
        self.force_pass_parts(disks);
        match self.force_blocks.0.take() {
            Some(layout) => layout,
            None => ForceBlocks::new(&self.pairs, disks, self.force_blocks_count),
        }
    }

    /// Gives back the layout [`NeighborList::take_force_blocks`] took.
    pub(crate) fn restore_force_blocks(&mut self, layout: ForceBlocks) {
        self.force_blocks.0 = Some(layout);
    }

    /// The layout [`NeighborList::force_pass_parts`] last used, if any.
    pub fn force_blocks(&self) -> Option<&ForceBlocks> {
        self.force_blocks.0.as_ref()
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
        self.force_blocks = CachedForceBlocks(Some(ForceBlocks::new(
            &self.pairs,
            n,
            self.force_blocks_count,
        )));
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
