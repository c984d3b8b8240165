//! The engine's pair loop evaluated [`LANES`] pairs at a time, branch-free, so that the
//! arithmetic runs in SIMD registers (one pair per lane).
//!
//! Every lane performs exactly the IEEE operations of [`Kernel::pair`] (or
//! [`Kernel::pair_frictionless`]) on its pair, in the same order, and the outcome of a pair
//! that is not touching is selected to be the scalar one (`u_T = 0`, zero forces, ratio 0, or
//! infinite for NaN geometry). No fused multiply-add is used (none is enabled, and Rust never
//! contracts), so a batch gives the bits of the scalar loop. The per-disk sums are then added
//! serially, in pair order, exactly as the scalar loop adds them.
//!
//! The same code is compiled twice: for the baseline instruction set of the target (SSE2 on
//! x86-64) and, on x86-64, for AVX2 (4 doubles per register), chosen at run time by
//! [`PairLoop::fastest`].

use super::{Accumulated, Kernel, WorstOverlap};
use crate::cell::Vec2;
use crate::neighbors::Pair;

/// Pairs per batch: one AVX2 register of doubles.
pub const LANES: usize = 4;

/// Which implementation evaluates the pair loop of [`super::contact_forces_accumulate_with`].
/// All give bit-identical results; they differ only in speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairLoop {
    /// One pair at a time, with branches ([`Kernel::pair`]): the reference.
    Scalar,
    /// Batches of [`LANES`] pairs compiled for the target's baseline instruction set.
    Batched,
    /// Batches of [`LANES`] pairs compiled for AVX2 (x86-64 CPUs that have it).
    BatchedAvx2,
}

impl PairLoop {
    /// Whether this implementation can run on the current CPU.
    pub fn is_available(self) -> bool {
        match self {
            PairLoop::Scalar | PairLoop::Batched => true,
            PairLoop::BatchedAvx2 => avx2_detected(),
        }
    }

    /// The fastest implementation the current CPU runs.
    pub fn fastest() -> Self {
        if avx2_detected() {
            PairLoop::BatchedAvx2
        } else {
            PairLoop::Batched
        }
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

/// The per-pair slices a pass reads and writes (the contact state of the neighbour list).
pub(super) struct PairState<'s> {
    /// Candidate pairs.
    pub pairs: &'s [Pair],
    /// Tangential displacement of each pair (length); `None` without friction (not touched).
    pub ut: Option<&'s mut [f64]>,
    /// Normal force of each pair (written).
    pub fnorm: &'s mut [f64],
    /// Tangential force of each pair (written).
    pub ftan: &'s mut [f64],
}

/// What a batch needs of its pairs, one lane per pair: the differences of the two disks'
/// values, taken with the scalar kernel's operations.
#[derive(Default)]
struct Gathered {
    /// `x_j - x_i` of the physical positions (length), before the image shift.
    dx: [f64; LANES],
    /// `y_j - y_i` (length).
    dy: [f64; LANES],
    /// Image shift of `j` along `a1` (cell vectors).
    n1: [f64; LANES],
    /// Image shift of `j` along `a2`.
    n2: [f64; LANES],
    /// `v_j - v_i`, x component (length/time).
    dvx: [f64; LANES],
    /// `v_j - v_i`, y component (length/time).
    dvy: [f64; LANES],
    /// `omega_i R_i + omega_j R_j` (length/time).
    spin: [f64; LANES],
    /// `R_i + R_j` (length).
    sum: [f64; LANES],
    /// `max(1 / 2 R_i, 1 / 2 R_j)` (1/length).
    inv_d: [f64; LANES],
    /// Dashpot coefficient of the pair (force*time/length).
    alpha: [f64; LANES],
    /// Tangential displacement before the step (length).
    ut: [f64; LANES],
}

/// What a batch produced, one lane per pair (the fields of [`super::PairOutcome`]).
#[derive(Default)]
pub(super) struct Outcomes {
    /// Force on `j`, x component.
    pub fx: [f64; LANES],
    /// Force on `j`, y component.
    pub fy: [f64; LANES],
    /// Normal force (>= 0).
    pub f_n: [f64; LANES],
    /// Tangential force on `j` along `t`.
    pub f_t: [f64; LANES],
    /// Overlap over the smaller diameter (0 apart, infinite for NaN geometry).
    pub ratio: [f64; LANES],
    /// Tangential displacement after the step (length).
    pub ut: [f64; LANES],
}

impl Kernel<'_> {
    /// Reads the disks of `pairs` into lanes, with the first operations of [`Kernel::pair`]
    /// (the differences `j - i`), done per lane in scalar registers.
    #[inline(always)]
    fn gather<const FRICTIONAL: bool>(&self, pairs: &[Pair], ut: &[f64], g: &mut Gathered) {
        let (bodies, law) = (self.inp.bodies, self.inp.law);
        for l in 0..LANES {
            let p = pairs[l];
            let (bi, bj) = (&bodies[p.i as usize], &bodies[p.j as usize]);
            g.dx[l] = bj.r.x - bi.r.x;
            g.dy[l] = bj.r.y - bi.r.y;
            g.n1[l] = p.n1 as f64;
            g.n2[l] = p.n2 as f64;
            let v = bj.v - bi.v;
            g.dvx[l] = v.x;
            g.dvy[l] = v.y;
            g.sum[l] = bi.radius + bj.radius;
            g.inv_d[l] = bi.inv_diameter.max(bj.inv_diameter);
            g.alpha[l] = if self.per_pair_alpha {
                let m = &self.particles.mass;
                law.alpha(m[p.i as usize], m[p.j as usize])
            } else {
                self.alpha_global
            };
            if FRICTIONAL {
                g.spin[l] = bi.omega * bi.radius + bj.omega * bj.radius;
                g.ut[l] = ut[l];
            }
        }
    }

    /// The contact law on every lane of `g`, branch-free: both sides of every branch of
    /// [`Kernel::pair`] are computed and the scalar one is selected, so each lane gets the
    /// scalar bits. Pure arithmetic on arrays, which the compiler turns into SIMD code.
    #[inline(always)]
    fn evaluate<const FRICTIONAL: bool, const DAMPED: bool>(&self, g: &Gathered, o: &mut Outcomes) {
        let (inp, law) = (self.inp, self.inp.law);
        let (a1, a2, lg) = (self.a1, self.a2, inp.l);
        let (l00, l01, l10, l11) = (lg[(0, 0)], lg[(0, 1)], lg[(1, 0)], lg[(1, 1)]);
        for l in 0..LANES {
            let (n1, n2) = (g.n1[l], g.n2[l]);
            let lx = g.dx[l] + a1.x * n1 + a2.x * n2;
            let ly = g.dy[l] + a1.y * n1 + a2.y * n2;
            let sum = g.sum[l];
            let d2 = lx * lx + ly * ly;
            let apart = d2 >= sum * sum || d2.is_nan();
            let dist = d2.sqrt();
            let inv = 1.0 / dist;
            let (nx, ny) = (lx * inv, ly * inv);
            let h = sum - dist;
            let dvx = g.dvx[l] + l00 * lx + l01 * ly;
            let dvy = g.dvy[l] + l10 * lx + l11 * ly;
            let mut f_n = law.kn * h;
            if DAMPED {
                f_n -= g.alpha[l] * (dvx * nx + dvy * ny);
            }
            let f_n = f_n.max(0.0);
            let (f_t, u) = if FRICTIONAL {
                // t = (-n_y, n_x)
                let vt = -dvx * ny + dvy * nx - g.spin[l];
                let u = g.ut[l] + vt * inp.dt;
                let f_t = -law.kt * u;
                let bound = law.mu * f_n;
                let clipped = bound.copysign(f_t);
                let slips = f_t.abs() > bound;
                let u_clipped = -clipped * self.inv_kt;
                (
                    if slips { clipped } else { f_t },
                    if slips { u_clipped } else { u },
                )
            } else {
                (0.0, 0.0)
            };
            let fx = nx * f_n - ny * f_t;
            let fy = ny * f_n + nx * f_t;
            let ratio = h * g.inv_d[l];
            let apart_ratio = if d2.is_nan() { f64::INFINITY } else { 0.0 };
            o.fx[l] = if apart { 0.0 } else { fx };
            o.fy[l] = if apart { 0.0 } else { fy };
            o.f_n[l] = if apart { 0.0 } else { f_n };
            o.f_t[l] = if apart { 0.0 } else { f_t };
            o.ratio[l] = if apart { apart_ratio } else { ratio };
            o.ut[l] = if apart { 0.0 } else { u };
        }
    }
}

/// Adds the force `f` on `j` (and `-f` on `i`) of pair `p` and, with friction, its
/// tangential force `f_t` to both disks' sums: the scalar loop's additions, in its order.
#[inline(always)]
pub(super) fn add_pair<const FRICTIONAL: bool>(
    acc: &mut [Accumulated],
    p: Pair,
    f: Vec2,
    f_t: f64,
) {
    let ai = &mut acc[p.i as usize];
    ai.force -= f;
    if FRICTIONAL {
        ai.ft_sum += f_t;
    }
    let aj = &mut acc[p.j as usize];
    aj.force += f;
    if FRICTIONAL {
        aj.ft_sum += f_t;
    }
}

/// One batch of [`LANES`] pairs with its slices of the contact state.
pub(super) struct Batch<'b> {
    /// The pairs.
    pub pairs: &'b [Pair],
    /// Their tangential displacements (read and written; `None` without friction).
    pub ut: Option<&'b mut [f64]>,
    /// Their normal forces (written).
    pub fnorm: &'b mut [f64],
    /// Their tangential forces (written).
    pub ftan: &'b mut [f64],
}

/// The pass of [`super::contact_forces_accumulate`] in batches. `batch(b, acc)` evaluates the
/// [`LANES`] pairs of `b`, writes their contact state, adds their forces to `acc` in pair
/// order and returns their overlap ratios. Zeroes `acc` first, and returns the worst overlap
/// (first pair of the largest ratio). The pairs beyond the last full batch go through the
/// scalar kernel.
#[inline(always)]
fn pass<const FRICTIONAL: bool, const DAMPED: bool>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
    mut batch: impl FnMut(Batch<'_>, &mut [Accumulated]) -> [f64; LANES],
) -> WorstOverlap {
    acc.fill(Accumulated::default());
    let PairState {
        pairs,
        mut ut,
        fnorm,
        ftan,
    } = s;
    let mut worst = WorstOverlap::default();
    let full = pairs.len() / LANES * LANES;
    for k in (0..full).step_by(LANES) {
        let b = Batch {
            pairs: &pairs[k..k + LANES],
            ut: ut.as_deref_mut().map(|u| &mut u[k..k + LANES]),
            fnorm: &mut fnorm[k..k + LANES],
            ftan: &mut ftan[k..k + LANES],
        };
        let ratio = batch(b, acc);
        for (l, &r) in ratio.iter().enumerate() {
            if r > worst.ratio {
                worst = WorstOverlap {
                    ratio: r,
                    pair: k + l,
                };
            }
        }
    }
    for (k, &p) in pairs.iter().enumerate().skip(full) {
        let out = match ut.as_deref_mut() {
            Some(u) if FRICTIONAL => kernel.pair(p, &mut u[k]),
            _ => kernel.pair_frictionless::<DAMPED>(p),
        };
        fnorm[k] = out.f_n;
        ftan[k] = out.f_t;
        add_pair::<FRICTIONAL>(acc, p, out.f, out.f_t);
        if out.ratio > worst.ratio {
            worst = WorstOverlap {
                ratio: out.ratio,
                pair: k,
            };
        }
    }
    worst
}

/// [`pass`] compiled for the baseline instruction set, with the lane code of
/// [`Kernel::evaluate`] and scalar additions.
#[inline(never)]
pub(super) fn pass_baseline<const FRICTIONAL: bool, const DAMPED: bool>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
) -> WorstOverlap {
    let mut g = Gathered::default();
    let mut o = Outcomes::default();
    pass::<FRICTIONAL, DAMPED>(kernel, s, acc, |b, acc| {
        kernel.gather::<FRICTIONAL>(b.pairs, b.ut.as_deref().unwrap_or(&[0.0; LANES]), &mut g);
        kernel.evaluate::<FRICTIONAL, DAMPED>(&g, &mut o);
        if let Some(u) = b.ut {
            u.copy_from_slice(&o.ut);
        }
        b.fnorm.copy_from_slice(&o.f_n);
        b.ftan.copy_from_slice(&o.f_t);
        for (l, &p) in b.pairs.iter().enumerate() {
            add_pair::<FRICTIONAL>(acc, p, Vec2::new(o.fx[l], o.fy[l]), o.f_t[l]);
        }
        o.ratio
    })
}

/// [`pass`] compiled for AVX2 (and the SSE/AVX levels it implies; no FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
pub(super) fn pass_avx2<const FRICTIONAL: bool, const DAMPED: bool>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
) -> WorstOverlap {
    pass::<FRICTIONAL, DAMPED>(kernel, s, acc, |b, acc| {
        kernel.batch_avx2::<FRICTIONAL, DAMPED>(b, acc)
    })
}

/// Runs [`pass`] with the instruction set `which` asks for; [`PairLoop::BatchedAvx2`] falls
/// back to the baseline build where AVX2 is missing. `which` must not be
/// [`PairLoop::Scalar`] (the caller runs its own loop).
pub(super) fn dispatch<const FRICTIONAL: bool, const DAMPED: bool>(
    which: PairLoop,
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
) -> WorstOverlap {
    #[cfg(target_arch = "x86_64")]
    if which == PairLoop::BatchedAvx2 && avx2_detected() {
        // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of a
        // `target_feature(enable = "avx2")` function.
        return unsafe { pass_avx2::<FRICTIONAL, DAMPED>(kernel, s, acc) };
    }
    let _ = which;
    pass_baseline::<FRICTIONAL, DAMPED>(kernel, s, acc)
}
