//! Contact detection and contact forces (paper §2): for every candidate pair, the overlap
//! `h_N = R_i + R_j - |l_ij|`; when `h_N > 0`
//!
//! * normal: `F_N = max(0, K_N h_N + alpha_N dh_N/dt)` (unilateral, no attraction);
//! * tangential: `u_T += v_T dt` (incremental, a scalar along the rotating tangent
//!   `t = (-n_y, n_x)`), `F_T = -K_T u_T`, projected on `|F_T| <= mu F_N` (the clipped total);
//!
//! Forces are evaluated after the drift with the mid-step velocities: the tangential increment
//! is then the exact displacement increment of the drift, and the dashpot lags by half a step
//! (first order in `dt`, as in LAMMPS' granular styles). A dashpot fed with velocities
//! *predicted* at the end of the step is second order for an isolated collision but, in a
//! packing, feeds a period-2 force oscillation that the integer-step velocities do not show;
//! it is deliberately not used. Both parts use
//! the relative velocity of the contact point of `j` with respect to `i`
//! `v_rel = v'_j - v'_i + L l_ij - (omega_i R_i + omega_j R_j) t` — the affine term `L l_ij`
//! enters every contact, interior or across the boundary. A pair that is not touching loses its
//! history. The force on `j` is `F_N n + F_T t`, on `i` its opposite; both disks receive the
//! torque `-R F_T`.
//!
//! What a law does not model costs nothing: without damping (`zeta = 0`) the dashpot is
//! skipped; without friction (`mu = 0`, the lubricated preparation) the engine's pass
//! ([`contact_forces_accumulate`]) runs a loop of its own that computes no tangential
//! increment, adds nothing to the sums the torques come from, and neither reads nor writes the
//! tangential history. The history stays at zero, so a later switch to friction starts every
//! contact from `u_T = 0` (the first frictionless pass after a frictional one clears what
//! friction left). The gather path [`contact_forces`] keeps the general loop, which writes
//! `u_T = 0` pair by pair without friction: the same state.
//!
//! On x86-64 CPUs with AVX2 (detected at run time; the binary stays portable) the engine's pass
//! evaluates the pairs in batches of [`LANES`], one pair per SIMD lane; elsewhere it runs the
//! scalar loop (see [`PairLoop`]). Every lane does the scalar kernel's IEEE operations in the
//! same order, and the per-disk sums are added pair by pair in list order, so both loops give
//! the same bits. Where the CPU also has AVX-512F and AVX-512VL, the batched loop is the same
//! source compiled with those features ([`PairLoop::BatchedAvx512Vl`]): the same 256-bit
//! operations with 32 vector registers instead of 16.

use rayon::prelude::*;

use crate::cell::{Mat2, Vec2};

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod batch;

/// Pairs per batch of the batched pair loop: one AVX2 register of doubles.
pub const LANES: usize = 4;

/// Which implementation evaluates the pair loop of [`contact_forces_accumulate_with`]. Both
/// give bit-identical results; they differ only in speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairLoop {
    /// One pair at a time, with branches: the portable reference.
    Scalar,
    /// Batches of [`LANES`] pairs with AVX2 intrinsics (x86-64 CPUs that have AVX2).
    BatchedAvx2,
    /// The same batches compiled for AVX-512F and AVX-512VL as well (x86-64 CPUs that have
    /// them): 32 vector registers instead of 16, still 256 bits wide.
    BatchedAvx512Vl,
}

impl PairLoop {
    /// Whether this implementation can run on the current CPU.
    pub fn is_available(self) -> bool {
        match self {
            PairLoop::Scalar => true,
            PairLoop::BatchedAvx2 => avx2_detected(),
            PairLoop::BatchedAvx512Vl => avx512vl_detected(),
        }
    }

    /// Every implementation, the portable one first.
    pub const ALL: [PairLoop; 3] = [
        PairLoop::Scalar,
        PairLoop::BatchedAvx2,
        PairLoop::BatchedAvx512Vl,
    ];

    /// The name of `--pair-loop` options and JSON summaries: `scalar`, `avx2`, `avx512vl`.
    pub fn name(self) -> &'static str {
        match self {
            PairLoop::Scalar => "scalar",
            PairLoop::BatchedAvx2 => "avx2",
            PairLoop::BatchedAvx512Vl => "avx512vl",
        }
    }

    /// The fastest implementation the current CPU runs.
    pub fn fastest() -> Self {
        if avx512vl_detected() {
            PairLoop::BatchedAvx512Vl
        } else if avx2_detected() {
            PairLoop::BatchedAvx2
        } else {
            PairLoop::Scalar
        }
    }
}

/// Whether the CPU supports AVX2, AVX-512F and AVX-512VL (false on other architectures).
fn avx512vl_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2_detected()
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the CPU supports AVX2 (false on other architectures).
fn avx2_detected() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

use crate::neighbors::Pair;
use crate::params::ContactLaw;
use crate::particles::Particles;

/// Where a pass adds the forces of its pair `k` (index within the pass's pairs): the entries
/// `[i, j]` of the sums buffer that receive `-f` and `+f`.
pub(crate) trait SumEntries: Copy {
    /// The entries of pair `k`, `p`.
    fn of(self, k: usize, p: Pair) -> [usize; 2];

    /// The entries of the [`LANES`] pairs `k..k + LANES`, `p`.
    #[inline(always)]
    fn batch(self, k: usize, p: &[Pair]) -> [[usize; 2]; LANES] {
        std::array::from_fn(|l| self.of(k + l, p[l]))
    }

    /// The largest entry of the pass's pairs `p` (`None` without pairs).
    fn largest(self, p: &[Pair]) -> Option<usize>;
}

/// The largest disk index of the pairs `p` (`None` without pairs).
pub(crate) fn largest_disk(p: &[Pair]) -> Option<usize> {
    // a fold without early exit, so that it vectorises
    (!p.is_empty()).then(|| p.iter().fold(0, |m: u32, q| m.max(q.i).max(q.j)) as usize)
}

/// Sums indexed by disk: pair `(i, j)` adds to entries `i` and `j`.
#[derive(Clone, Copy)]
pub(crate) struct ByDisk;

impl SumEntries for ByDisk {
    #[inline(always)]
    fn of(self, _: usize, p: Pair) -> [usize; 2] {
        [p.i as usize, p.j as usize]
    }

    fn largest(self, p: &[Pair]) -> Option<usize> {
        largest_disk(p)
    }
}

/// Sums of a block of [`crate::force_blocks::ForceBlocks`]: pair `k` adds to the entries
/// `slots[k]` of the block's buffer.
#[derive(Clone, Copy)]
pub(crate) struct BySlot<'a>(pub &'a [[u32; 2]]);

impl SumEntries for BySlot<'_> {
    #[inline(always)]
    fn of(self, k: usize, _: Pair) -> [usize; 2] {
        let s = self.0[k];
        [s[0] as usize, s[1] as usize]
    }

    #[inline(always)]
    fn batch(self, k: usize, _: &[Pair]) -> [[usize; 2]; LANES] {
        // one bounds check for the batch
        let s = &self.0[k..k + LANES];
        std::array::from_fn(|l| [s[l][0] as usize, s[l][1] as usize])
    }

    fn largest(self, _: &[Pair]) -> Option<usize> {
        // a flat array of u32: a vectorised maximum
        self.0
            .as_flattened()
            .iter()
            .copied()
            .max()
            .map(|e| e as usize)
    }
}

/// Pairs per parallel task: fixed, so results never depend on the number of threads.
pub const PAIR_CHUNK: usize = 2048;

/// The worst overlap seen in a force pass: ratio to the smaller diameter and its pair index.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WorstOverlap {
    /// `h_N / min(2 R_i, 2 R_j)`; NaN is reported as infinite.
    pub ratio: f64,
    /// Index of the pair in the neighbour list.
    pub pair: usize,
}

/// What the pair loop reads of a disk, packed together for locality (one cache line per disk
/// instead of one per array). `repr(C)`: the batched pair loop reads `[r, v]` and
/// `[v.y, omega, radius, inv_diameter]` as two runs of four doubles.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Body {
    /// Physical position `r = H s` (length).
    pub r: Vec2,
    /// Fluctuating velocity (length/time).
    pub v: Vec2,
    /// Angular velocity (1/time).
    pub omega: f64,
    /// Radius (length).
    pub radius: f64,
    /// `1 / (2 R)`: overlaps are judged relative to the smaller diameter without a division.
    pub inv_diameter: f64,
}

impl Body {
    /// The bodies of all disks at the current configuration, `r = H s`.
    pub fn collect(particles: &Particles, h: &Mat2) -> Vec<Body> {
        (0..particles.len())
            .map(|k| Body {
                r: h * particles.s[k],
                v: particles.v[k],
                omega: particles.omega[k],
                radius: particles.radius[k],
                inv_diameter: 0.5 / particles.radius[k],
            })
            .collect()
    }
}

/// Inputs of the force pass that are not per pair.
pub struct ForceInputs<'a> {
    /// The contact law.
    pub law: &'a ContactLaw,
    /// Positions, velocities, spins and radii of the disks.
    pub bodies: &'a [Body],
    /// Cell matrix.
    pub h: &'a Mat2,
    /// Velocity gradient.
    pub l: &'a Mat2,
    /// Time step (for the tangential increment).
    pub dt: f64,
}

/// What one pair evaluation produced.
#[derive(Clone, Copy)]
struct PairOutcome {
    /// Force on `j` (on `i`: its opposite).
    f: Vec2,
    /// Normal force (>= 0).
    f_n: f64,
    /// Tangential force on `j` along `t`.
    f_t: f64,
    /// Overlap over the smaller diameter (0 when apart, infinite for NaN geometry).
    ratio: f64,
}

/// Per-pass constants of the contact law.
struct Kernel<'a> {
    inp: &'a ForceInputs<'a>,
    particles: &'a Particles,
    a1: Vec2,
    a2: Vec2,
    frictional: bool,
    damped: bool,
    alpha_global: f64,
    per_pair_alpha: bool,
    inv_kt: f64,
}

impl<'a> Kernel<'a> {
    fn new(inp: &'a ForceInputs<'a>, particles: &'a Particles) -> Self {
        let law = inp.law;
        Kernel {
            inp,
            particles,
            a1: inp.h.column(0).into_owned(),
            a2: inp.h.column(1).into_owned(),
            frictional: law.mu > 0.0,
            damped: law.zeta > 0.0,
            alpha_global: law.alpha_global(),
            per_pair_alpha: matches!(law.damping, crate::params::DampingModel::PerPairReducedMass),
            inv_kt: 1.0 / law.kt,
        }
    }

    /// The contact law on one pair; updates its tangential displacement `ut`. Written on
    /// scalar components: this is the innermost loop of the engine.
    #[inline(always)]
    fn pair(&self, p: Pair, ut: &mut f64) -> PairOutcome {
        let (inp, law) = (self.inp, self.inp.law);
        let (bi, bj) = (&inp.bodies[p.i as usize], &inp.bodies[p.j as usize]);
        let (n1, n2) = (p.n1 as f64, p.n2 as f64);
        let lx = bj.r.x - bi.r.x + self.a1.x * n1 + self.a2.x * n2;
        let ly = bj.r.y - bi.r.y + self.a1.y * n1 + self.a2.y * n2;
        let sum = bi.radius + bj.radius;
        let d2 = lx * lx + ly * ly;
        if d2 >= sum * sum || d2.is_nan() {
            *ut = 0.0;
            return PairOutcome {
                f: Vec2::zeros(),
                f_n: 0.0,
                f_t: 0.0,
                ratio: if d2.is_nan() { f64::INFINITY } else { 0.0 },
            };
        }
        let dist = d2.sqrt();
        let inv = 1.0 / dist;
        let (nx, ny) = (lx * inv, ly * inv);
        let h = sum - dist;
        let (l, v) = (inp.l, (bj.v - bi.v));
        let dvx = v.x + l[(0, 0)] * lx + l[(0, 1)] * ly;
        let dvy = v.y + l[(1, 0)] * lx + l[(1, 1)] * ly;
        let mut f_n = law.kn * h;
        if self.damped {
            let alpha = if self.per_pair_alpha {
                law.alpha(
                    self.particles.mass[p.i as usize],
                    self.particles.mass[p.j as usize],
                )
            } else {
                self.alpha_global
            };
            f_n -= alpha * (dvx * nx + dvy * ny);
        }
        let f_n = f_n.max(0.0);
        let mut f_t = 0.0;
        if self.frictional {
            // t = (-n_y, n_x)
            let vt = -dvx * ny + dvy * nx - (bi.omega * bi.radius + bj.omega * bj.radius);
            let mut u = *ut + vt * inp.dt;
            f_t = -law.kt * u;
            let bound = law.mu * f_n;
            if f_t.abs() > bound {
                f_t = bound.copysign(f_t);
                u = -f_t * self.inv_kt;
            }
            *ut = u;
        } else {
            *ut = 0.0;
        }
        PairOutcome {
            f: Vec2::new(nx * f_n - ny * f_t, ny * f_n + nx * f_t),
            f_n,
            f_t,
            ratio: h * bi.inv_diameter.max(bj.inv_diameter),
        }
    }

    /// [`Kernel::pair`] for a law without friction: the normal force alone, the same
    /// arithmetic bit for bit, with no tangential history read or written.
    #[inline(always)]
    fn pair_frictionless<const DAMPED: bool>(&self, p: Pair) -> PairOutcome {
        let (inp, law) = (self.inp, self.inp.law);
        let (bi, bj) = (&inp.bodies[p.i as usize], &inp.bodies[p.j as usize]);
        let (n1, n2) = (p.n1 as f64, p.n2 as f64);
        let lx = bj.r.x - bi.r.x + self.a1.x * n1 + self.a2.x * n2;
        let ly = bj.r.y - bi.r.y + self.a1.y * n1 + self.a2.y * n2;
        let sum = bi.radius + bj.radius;
        let d2 = lx * lx + ly * ly;
        if d2 >= sum * sum || d2.is_nan() {
            return PairOutcome {
                f: Vec2::zeros(),
                f_n: 0.0,
                f_t: 0.0,
                ratio: if d2.is_nan() { f64::INFINITY } else { 0.0 },
            };
        }
        let dist = d2.sqrt();
        let inv = 1.0 / dist;
        let (nx, ny) = (lx * inv, ly * inv);
        let h = sum - dist;
        let mut f_n = law.kn * h;
        if DAMPED {
            let (l, v) = (inp.l, (bj.v - bi.v));
            let dvx = v.x + l[(0, 0)] * lx + l[(0, 1)] * ly;
            let dvy = v.y + l[(1, 0)] * lx + l[(1, 1)] * ly;
            let alpha = if self.per_pair_alpha {
                law.alpha(
                    self.particles.mass[p.i as usize],
                    self.particles.mass[p.j as usize],
                )
            } else {
                self.alpha_global
            };
            f_n -= alpha * (dvx * nx + dvy * ny);
        }
        let f_n = f_n.max(0.0);
        // the expression of the frictional law with F_T = 0 (it fixes the signs of zeros)
        let f_t = 0.0;
        PairOutcome {
            f: Vec2::new(nx * f_n - ny * f_t, ny * f_n + nx * f_t),
            f_n,
            f_t,
            ratio: h * bi.inv_diameter.max(bj.inv_diameter),
        }
    }
}

/// Clears the tangential history a frictional pass left (a law switched from `mu > 0` to
/// `mu = 0`), as the frictionless branch of [`Kernel::pair`] would, pair by pair. When the
/// history is clear already (every later frictionless pass) this is one read of the array.
fn clear_history(ut: &mut [f64]) {
    // on the bits: -0.0 is cleared to +0.0 too
    if ut.iter().fold(0u64, |a, u| a | u.to_bits()) != 0 {
        ut.fill(0.0);
    }
}

/// The worse of two overlaps: larger ratio, ties by smaller pair index (exact, order-free).
#[inline]
pub fn worse(a: WorstOverlap, b: WorstOverlap) -> WorstOverlap {
    // exact and order-independent: larger ratio wins, ties by smaller pair index
    if b.ratio > a.ratio || (b.ratio == a.ratio && b.pair < a.pair && b.ratio > 0.0) {
        b
    } else {
        a
    }
}

/// Evaluates every pair in parallel chunks; writes `F_N`, `F_T`, the force on `j` and
/// updates `u_T`. Returns the worst overlap (for blow-up detection). Net forces are then
/// gathered per disk by the caller, in pair order.
pub fn contact_forces(
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    fnorm: &mut [f64],
    ftan: &mut [f64],
    force_on_j: &mut [Vec2],
) -> WorstOverlap {
    let kernel = Kernel::new(inp, particles);
    pairs
        .par_chunks(PAIR_CHUNK)
        .zip(ut.par_chunks_mut(PAIR_CHUNK))
        .zip(fnorm.par_chunks_mut(PAIR_CHUNK))
        .zip(ftan.par_chunks_mut(PAIR_CHUNK))
        .zip(force_on_j.par_chunks_mut(PAIR_CHUNK))
        .enumerate()
        .map(|(chunk, ((((pairs, ut), fnorm), ftan), fj))| {
            let mut worst = WorstOverlap::default();
            for k in 0..pairs.len() {
                let out = kernel.pair(pairs[k], &mut ut[k]);
                fnorm[k] = out.f_n;
                ftan[k] = out.f_t;
                fj[k] = out.f;
                worst = worse(
                    worst,
                    WorstOverlap {
                        ratio: out.ratio,
                        pair: chunk * PAIR_CHUNK + k,
                    },
                );
            }
            worst
        })
        .reduce(WorstOverlap::default, worse)
}

/// Evaluates a run of pairs and accumulates the net force and the sum of tangential forces of
/// each disk into `acc` (zeroed first), in pair order; updates `u_T`. Without friction
/// (`mu = 0`) a loop of its own evaluates the normal forces alone and leaves `u_T` at zero
/// (see the module documentation). Returns the worst overlap with its pair index relative to
/// `pairs`. Runs the fastest pair loop of the CPU ([`PairLoop::fastest`]).
#[allow(clippy::too_many_arguments)]
pub fn contact_forces_accumulate(
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    fnorm: &mut [f64],
    ftan: &mut [f64],
    acc: &mut [Accumulated],
) -> WorstOverlap {
    let which = PairLoop::fastest();
    contact_forces_accumulate_with(which, inp, particles, pairs, ut, fnorm, ftan, acc)
}

/// [`contact_forces_accumulate`] with the pair loop `which` (both give the same bits; one the
/// CPU lacks falls back to [`PairLoop::Scalar`]).
#[allow(clippy::too_many_arguments)]
pub fn contact_forces_accumulate_with(
    which: PairLoop,
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    fnorm: &mut [f64],
    ftan: &mut [f64],
    acc: &mut [Accumulated],
) -> WorstOverlap {
    acc.fill(Accumulated::default());
    let pair_forces = Some((fnorm, ftan));
    add_into(which, inp, particles, pairs, ut, pair_forces, acc, ByDisk)
}

/// The normal and tangential force of each pair, to be written by a pass (`F_N`, `F_T`, one
/// per pair, as [`crate::neighbors::NeighborList::fnorm`] and `ftan`); a pass given `None`
/// computes them and adds them up but stores neither.
pub type PairForces<'a> = Option<(&'a mut [f64], &'a mut [f64])>;

/// [`contact_forces_accumulate_with`] into the buffer of one block of
/// [`crate::force_blocks::ForceBlocks`]: pair `k` adds to the entries `slots[k]` of `acc`
/// (`slots` as long as `pairs`), adding onto its entries (the caller zeroes them). The pairs'
/// normal and tangential forces are written to `pair_forces` if given (as long as `pairs`);
/// with `None` they are not stored, and everything else (the sums, `u_T`, the worst
/// overlap) has the same bits.
#[allow(clippy::too_many_arguments)]
pub fn contact_forces_add_by_slot(
    which: PairLoop,
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    slots: &[[u32; 2]],
    ut: &mut [f64],
    pair_forces: PairForces<'_>,
    acc: &mut [Accumulated],
) -> WorstOverlap {
    assert_eq!(slots.len(), pairs.len(), "one pair of entries per pair");
    let at = BySlot(slots);
    add_into(which, inp, particles, pairs, ut, pair_forces, acc, at)
}

/// The pass of [`contact_forces_accumulate_with`], adding onto `acc` (not zeroed) at the
/// entries given by `at`, storing the pair forces if `pair_forces` is given.
#[allow(clippy::too_many_arguments)]
fn add_into<S: SumEntries>(
    which: PairLoop,
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    mut pair_forces: PairForces<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> WorstOverlap {
    if let Some((fnorm, ftan)) = &pair_forces {
        assert!(
            fnorm.len() == pairs.len() && ftan.len() == pairs.len(),
            "one normal and one tangential force per pair"
        );
    }
    let frictional = inp.law.mu > 0.0;
    if !frictional {
        clear_history(ut);
    }
    #[cfg(target_arch = "x86_64")]
    if which != PairLoop::Scalar {
        let kernel = Kernel::new(inp, particles);
        let s = batch::PairState {
            pairs,
            ut: frictional.then_some(&mut *ut),
            forces: pair_forces.as_mut().map(|(n, t)| (&mut **n, &mut **t)),
        };
        let done = match (frictional, kernel.damped) {
            (true, true) => batch::dispatch::<true, true, S>(which, &kernel, s, acc, at),
            (true, false) => batch::dispatch::<true, false, S>(which, &kernel, s, acc, at),
            (false, true) => batch::dispatch::<false, true, S>(which, &kernel, s, acc, at),
            (false, false) => batch::dispatch::<false, false, S>(which, &kernel, s, acc, at),
        };
        if let Some(worst) = done {
            return worst;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = which; // only x86-64 has a batched loop
    if frictional {
        accumulate(inp, particles, pairs, ut, pair_forces, acc, at)
    } else if inp.law.zeta > 0.0 {
        accumulate_frictionless::<true, S>(inp, particles, pairs, pair_forces, acc, at)
    } else {
        accumulate_frictionless::<false, S>(inp, particles, pairs, pair_forces, acc, at)
    }
}

/// Stores pair `k`'s normal and tangential forces, if the pass stores them.
#[inline(always)]
fn store_pair_forces(pair_forces: &mut PairForces<'_>, k: usize, out: &PairOutcome) {
    if let Some((fnorm, ftan)) = pair_forces {
        fnorm[k] = out.f_n;
        ftan[k] = out.f_t;
    }
}

/// [`contact_forces_accumulate`] with friction, one pair at a time ([`PairLoop::Scalar`],
/// the reference of the batched loops). Out of line, so that it compiles to the same loop as
/// before the frictionless one existed (inlined into the dispatcher, register allocation
/// around it changed and the step got about 6 % slower).
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn accumulate<S: SumEntries>(
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    ut: &mut [f64],
    mut pair_forces: PairForces<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> WorstOverlap {
    let kernel = Kernel::new(inp, particles);
    let mut worst = WorstOverlap::default();
    for (k, (&p, ut)) in pairs.iter().zip(ut.iter_mut()).enumerate() {
        let out = kernel.pair(p, ut);
        store_pair_forces(&mut pair_forces, k, &out);
        let [ei, ej] = at.of(k, p);
        let ai = &mut acc[ei];
        ai.force -= out.f;
        ai.ft_sum += out.f_t;
        let aj = &mut acc[ej];
        aj.force += out.f;
        aj.ft_sum += out.f_t;
        if out.ratio > worst.ratio {
            worst = WorstOverlap {
                ratio: out.ratio,
                pair: k,
            };
        }
    }
    worst
}

/// [`contact_forces_accumulate`] without friction, one pair at a time
/// ([`PairLoop::Scalar`]): net normal forces only (the sums of tangential forces stay 0, hence
/// no torque).
#[inline(never)]
fn accumulate_frictionless<const DAMPED: bool, S: SumEntries>(
    inp: &ForceInputs<'_>,
    particles: &Particles,
    pairs: &[Pair],
    mut pair_forces: PairForces<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> WorstOverlap {
    let kernel = Kernel::new(inp, particles);
    let mut worst = WorstOverlap::default();
    for (k, &p) in pairs.iter().enumerate() {
        let out = kernel.pair_frictionless::<DAMPED>(p);
        store_pair_forces(&mut pair_forces, k, &out);
        let [ei, ej] = at.of(k, p);
        acc[ei].force -= out.f;
        acc[ej].force += out.f;
        if out.ratio > worst.ratio {
            worst = WorstOverlap {
                ratio: out.ratio,
                pair: k,
            };
        }
    }
    worst
}

/// Net force and sum of tangential forces of one disk, accumulated in pair order. Four
/// doubles (`repr(C)`, with a padding one), so that the batched pair loop adds a pair to a
/// disk with one 256-bit register.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Accumulated {
    /// Net contact force.
    pub force: Vec2,
    /// Sum of the tangential forces of the disk's pairs (torque = -R * this).
    pub ft_sum: f64,
    /// Padding; stays 0.
    pad: f64,
}
