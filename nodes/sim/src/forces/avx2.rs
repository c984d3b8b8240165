//! The batch evaluator of [`super::batch`] written with AVX2 intrinsics: [`LANES`] = 4 pairs,
//! one per lane of a 256-bit register of doubles.
//!
//! Each disk's values are read with two 256-bit loads (`[x, y, v_x, v_y]` and
//! `[v_y, omega, R, 1/2R]`) and transposed into one register per quantity. The arithmetic is
//! that of [`Kernel::pair`] operation for operation (no FMA: none is enabled); branches become
//! masks, and lanes whose pair is not touching are set to the scalar outcome. The pass is
//! compiled twice from one source ([`Kernel::pass_avx2`], [`Kernel::pass_avx512vl`]): with
//! AVX2 alone, and with AVX-512F/VL for their 32 vector registers.

use std::arch::x86_64::*;

use super::batch::{PairState, add_pair};
use super::{Accumulated, Body, Kernel, LANES, SumEntries, WorstOverlap};
use crate::neighbors::Pair;
use crate::simd::{load, neg, store, transpose};

/// `[x, y, v_x, v_y]` of a disk (one 256-bit load).
#[inline]
#[target_feature(enable = "avx2")]
fn head(b: &Body) -> __m256d {
    // SAFETY: `Body` is `repr(C)` of seven doubles (`Vec2` is two contiguous doubles), so
    // doubles 0-3 are readable; unaligned loads are allowed.
    unsafe { _mm256_loadu_pd((b as *const Body).cast::<f64>()) }
}

/// `[v_y, omega, R, 1/2R]` of a disk (one 256-bit load).
#[inline]
#[target_feature(enable = "avx2")]
fn tail(b: &Body) -> __m256d {
    // SAFETY: as in `head`, doubles 3-6 of the seven are readable.
    unsafe { _mm256_loadu_pd((b as *const Body).cast::<f64>().add(3)) }
}

/// Lane-wise `f64::max` (IEEE maxNum): a NaN operand yields the other one.
#[inline]
#[target_feature(enable = "avx2")]
fn max_num(a: __m256d, b: __m256d) -> __m256d {
    // vmaxpd returns its second operand when either is NaN; keep `a` where `b` is NaN
    let m = _mm256_max_pd(a, b);
    _mm256_blendv_pd(m, a, _mm256_cmp_pd::<_CMP_UNORD_Q>(b, b))
}

/// `[force.x, force.y, ft_sum, pad]` of a disk's sums.
#[inline]
#[target_feature(enable = "avx2")]
fn load_sums(a: &Accumulated) -> __m256d {
    // SAFETY: `Accumulated` is `repr(C)` of four doubles (`Vec2` is two contiguous doubles),
    // so the reference covers 32 readable bytes; unaligned loads are allowed.
    unsafe { _mm256_loadu_pd((a as *const Accumulated).cast::<f64>()) }
}

/// Writes `[force.x, force.y, ft_sum, pad]` of a disk's sums.
#[inline]
#[target_feature(enable = "avx2")]
fn store_sums(a: &mut Accumulated, v: __m256d) {
    // SAFETY: as in `load_sums`, 32 writable bytes of four doubles.
    unsafe { _mm256_storeu_pd((a as *mut Accumulated).cast::<f64>(), v) }
}

/// Adds the batch's forces to the disks' sums, pair by pair in order: `acc[e_i] -= f`,
/// `acc[e_j] += f` (`entries` `[e_i, e_j]` per pair) on the force and `ft_sum += f_t` on both (the additions of the scalar
/// loop, two lanes of a register at a time). `f` holds `[f_x, f_y, f_t, 0]` per pair, with
/// `f_t = 0` without friction (whose sums then stay untouched: `x + 0 = x` for the `+0` they
/// hold).
///
/// # Safety
/// Every entry must be below `acc.len()` (the pass checks this once for all its pairs).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn scatter(acc: &mut [Accumulated], entries: [[usize; 2]; LANES], f: [__m256d; 4]) {
    for ([ei, ej], f) in entries.into_iter().zip(f) {
        // SAFETY: `ei` and `ej` are below `acc.len()` (the caller's guarantee).
        let ai = unsafe { acc.get_unchecked_mut(ei) };
        let a = load_sums(ai);
        // lanes 0, 1 (force) and 3 (pad - 0): a - f; lane 2 (ft_sum): a + f
        store_sums(
            ai,
            _mm256_blend_pd::<0b0100>(_mm256_sub_pd(a, f), _mm256_add_pd(a, f)),
        );
        // SAFETY: as for `ei`.
        let aj = unsafe { acc.get_unchecked_mut(ej) };
        store_sums(aj, _mm256_add_pd(load_sums(aj), f));
    }
}

/// The per-pass constants of the batched pass ([`Kernel::pass_avx2`]), each broadcast to all
/// lanes once per pass instead of once per batch.
pub(super) struct Splats {
    a1x: __m256d,
    a1y: __m256d,
    a2x: __m256d,
    a2y: __m256d,
    l00: __m256d,
    l01: __m256d,
    l10: __m256d,
    l11: __m256d,
    kn: __m256d,
    alpha: __m256d,
    minus_kt: __m256d,
    mu: __m256d,
    dt: __m256d,
    inv_kt: __m256d,
}

impl Splats {
    /// The constants of `kernel`'s pass.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) fn new(kernel: &Kernel<'_>) -> Self {
        let (inp, law) = (kernel.inp, kernel.inp.law);
        let l = inp.l;
        let splat = |x: f64| _mm256_set1_pd(x);
        Splats {
            a1x: splat(kernel.a1.x),
            a1y: splat(kernel.a1.y),
            a2x: splat(kernel.a2.x),
            a2y: splat(kernel.a2.y),
            l00: splat(l[(0, 0)]),
            l01: splat(l[(0, 1)]),
            l10: splat(l[(1, 0)]),
            l11: splat(l[(1, 1)]),
            kn: splat(law.kn),
            alpha: splat(kernel.alpha_global),
            minus_kt: neg(splat(law.kt)),
            mu: splat(law.mu),
            dt: splat(inp.dt),
            inv_kt: splat(kernel.inv_kt),
        }
    }
}

impl Kernel<'_> {
    /// The dashpot coefficients of four pairs under the per-pair reduced-mass model.
    #[cold]
    #[inline(never)]
    fn pair_alphas(&self, p: &[Pair; LANES]) -> [f64; LANES] {
        let (m, law) = (&self.particles.mass, self.inp.law);
        p.map(|q| law.alpha(m[q.i as usize], m[q.j as usize]))
    }
}

/// Defines the batched pass under the name `$name`, compiled for the CPU features
/// `$features`. The same source is compiled twice: for AVX2, and for AVX2 with AVX-512F and
/// AVX-512VL, whose 32 vector registers (16 with AVX2 alone) hold the per-pass constants and
/// the batch's intermediate values without spilling them to the stack. Both use 256-bit
/// registers and the same IEEE operations, so both give the same bits.
macro_rules! batched_pass {
    ($name:ident, $features:literal) => {
        impl Kernel<'_> {
            /// The pass of [`super::contact_forces_accumulate`] in batches of [`LANES`] pairs, one pair
            /// per lane, with for every lane the bits of [`Kernel::pair`] (with friction) or
            /// [`Kernel::pair_frictionless`]: writes the pairs' contact state, adds their forces to
            /// the `entries` of `acc` that `at` gives (onto what `acc` holds), in pair order, and
            /// returns the worst overlap (first pair of the largest ratio). The pairs beyond the last
            /// full batch go through the scalar kernel.
            ///
            /// The loop and the batch body are one function, so that the body is not a call per batch
            /// (an AVX2 function cannot be forced inline) and the per-pass constants are broadcast once.
            #[target_feature(enable = $features)]
            pub(super) fn $name<const FRICTIONAL: bool, const DAMPED: bool, S: SumEntries>(
                &self,
                s: PairState<'_>,
                acc: &mut [Accumulated],
                at: S,
            ) -> WorstOverlap {
                let c = &Splats::new(self);
                let PairState {
                    pairs,
                    mut ut,
                    mut forces,
                } = s;
                let mut worst = WorstOverlap::default();
                // the indices of every pair checked once: the batches then read and write
                // without bounds checks
                let bodies = self.inp.bodies;
                assert!(
                    super::largest_disk(pairs).is_none_or(|d| d < bodies.len()),
                    "a pair's disk has no body"
                );
                assert!(
                    at.largest(pairs).is_none_or(|e| e < acc.len()),
                    "a pair's sums entry is beyond the buffer"
                );
                // SAFETY: every pair's `i` and `j` are below `bodies.len()` (asserted above).
                let body = |d: u32| unsafe { bodies.get_unchecked(d as usize) };
                let (mut lane_ratio, mut lane_batch) = (_mm256_setzero_pd(), _mm256_setzero_pd());
                let full = pairs.len() / LANES * LANES;
                let mut ut_batches = ut.as_deref_mut().map(|u| u[..full].chunks_exact_mut(LANES));
                // where the batches store their pair forces, if the pass stores them: one
                // pointer each, indexed by the batch's first pair, so that the loop keeps no
                // more state than a pass that stores none
                let force_outputs = forces.as_mut().map(|(n, t)| {
                    assert!(
                        n.len() == pairs.len() && t.len() == pairs.len(),
                        "one normal and one tangential force per pair"
                    );
                    (n.as_mut_ptr(), t.as_mut_ptr())
                });
                for (batch, p4) in pairs[..full].chunks_exact(LANES).enumerate() {
                    let k = batch * LANES;
                    let b = PairState {
                        pairs: p4,
                        ut: ut_batches.as_mut().and_then(Iterator::next),
                        forces: None,
                    };
                    let ratio = {
                        let p: &[Pair; LANES] = match p4.try_into() {
                            Ok(p) => p,
                            Err(_) => unreachable!("exact chunks of LANES pairs"),
                        };
                        // the leading edge of the disks `j` to come, some 256 disks ahead of
                        // this batch's first `i` (a hint: nothing is read)
                        {
                            let ahead = bodies.as_ptr().wrapping_add(p[0].i as usize + 256);
                            _mm_prefetch::<_MM_HINT_T0>(ahead.cast());
                            _mm_prefetch::<_MM_HINT_T0>(ahead.cast::<i8>().wrapping_add(64));
                        }
                        let bi = p.map(|q| body(q.i));
                        // per-pair dashpots first, out of line, while few registers are live
                        let alpha = if DAMPED && self.per_pair_alpha {
                            let a = self.pair_alphas(p);
                            // SAFETY: `a` holds four doubles; unaligned loads are allowed.
                            unsafe { _mm256_loadu_pd(a.as_ptr()) }
                        } else {
                            c.alpha
                        };
                        let bj = p.map(|q| body(q.j));
                        // [x, y, v_x, v_y]_j - [x, y, v_x, v_y]_i, then one register per component
                        let [dx, dy, dvx, dvy] = transpose([0, 1, 2, 3].map(|l| {
                            let (hi, hj) = (head(bi[l]), head(bj[l]));
                            _mm256_sub_pd(hj, hi)
                        }));
                        let [_, omega_i, r_i, inv_i] = transpose(bi.map(|b| tail(b)));
                        let [_, omega_j, r_j, inv_j] = transpose(bj.map(|b| tail(b)));
                        // the image shifts of each pair as one 32-bit word `n1 | n2 << 16` (two
                        // adjacent fields: one load), split in the register by sign-extending
                        // shifts; exact, as the scalar `n as f64`
                        let word = |q: &Pair| (q.n1 as u16 as i32) | ((q.n2 as i32) << 16);
                        let w = _mm_setr_epi32(word(&p[0]), word(&p[1]), word(&p[2]), word(&p[3]));
                        let n1 = _mm256_cvtepi32_pd(_mm_srai_epi32::<16>(_mm_slli_epi32::<16>(w)));
                        let n2 = _mm256_cvtepi32_pd(_mm_srai_epi32::<16>(w));
                        let splat = |x: f64| _mm256_set1_pd(x);
                        let (add, sub, mul) = (_mm256_add_pd, _mm256_sub_pd, _mm256_mul_pd);
                        let lx = add(add(dx, mul(c.a1x, n1)), mul(c.a2x, n2));
                        let ly = add(add(dy, mul(c.a1y, n1)), mul(c.a2y, n2));
                        let sum = add(r_i, r_j);
                        let d2 = add(mul(lx, lx), mul(ly, ly));
                        let nan = _mm256_cmp_pd::<_CMP_UNORD_Q>(d2, d2);
                        let apart =
                            _mm256_or_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(d2, mul(sum, sum)), nan);
                        let dist = _mm256_sqrt_pd(d2);
                        let inv = _mm256_div_pd(splat(1.0), dist);
                        let (nx, ny) = (mul(lx, inv), mul(ly, inv));
                        let h = sub(sum, dist);
                        let dvx = add(add(dvx, mul(c.l00, lx)), mul(c.l01, ly));
                        let dvy = add(add(dvy, mul(c.l10, lx)), mul(c.l11, ly));
                        let mut f_n = mul(c.kn, h);
                        if DAMPED {
                            f_n = sub(f_n, mul(alpha, add(mul(dvx, nx), mul(dvy, ny))));
                        }
                        // f64::max(f_n, 0.0): vmaxpd gives its second operand, 0, for a NaN f_n
                        let f_n = _mm256_max_pd(f_n, _mm256_setzero_pd());
                        let zero = _mm256_setzero_pd();
                        let (f_t, u) = match b.ut.as_deref() {
                            Some(ut) if FRICTIONAL => {
                                // t = (-n_y, n_x)
                                let spin = add(mul(omega_i, r_i), mul(omega_j, r_j));
                                let vt = sub(add(mul(neg(dvx), ny), mul(dvy, nx)), spin);
                                let u = add(load(ut), mul(vt, c.dt));
                                let f_t = mul(c.minus_kt, u);
                                let bound = mul(c.mu, f_n);
                                let sign = splat(-0.0);
                                // bound.copysign(f_t)
                                let clipped = _mm256_or_pd(
                                    _mm256_andnot_pd(sign, bound),
                                    _mm256_and_pd(sign, f_t),
                                );
                                let slips =
                                    _mm256_cmp_pd::<_CMP_GT_OQ>(_mm256_andnot_pd(sign, f_t), bound);
                                let u_clipped = mul(neg(clipped), c.inv_kt);
                                (
                                    _mm256_blendv_pd(f_t, clipped, slips),
                                    _mm256_blendv_pd(u, u_clipped, slips),
                                )
                            }
                            _ => (zero, zero),
                        };
                        let fx = sub(mul(nx, f_n), mul(ny, f_t));
                        let fy = add(mul(ny, f_n), mul(nx, f_t));
                        let ratio = mul(h, max_num(inv_i, inv_j));
                        // apart: +0 everywhere; the ratio is infinite for NaN geometry, else 0
                        let apart_ratio = _mm256_and_pd(nan, splat(f64::INFINITY));
                        let keep = |x: __m256d| _mm256_andnot_pd(apart, x);
                        let f_t = keep(f_t);
                        if let Some(ut) = b.ut {
                            store(ut, keep(u));
                        }
                        if let Some((fnorm, ftan)) = force_outputs {
                            // SAFETY: both arrays hold one double per pair (asserted above) and
                            // this batch's pairs `k..k + LANES` lie within the pairs; unaligned
                            // stores are allowed.
                            unsafe {
                                _mm256_storeu_pd(fnorm.add(k), keep(f_n));
                                _mm256_storeu_pd(ftan.add(k), f_t);
                            }
                        }
                        let entries = at.batch(k, p4);
                        // SAFETY: every pair's entries are below `acc.len()` (asserted above).
                        unsafe {
                            scatter(acc, entries, transpose([keep(fx), keep(fy), f_t, zero]))
                        };
                        _mm256_blendv_pd(ratio, apart_ratio, apart)
                    };
                    // per lane, the first batch of its largest ratio (NaN never compares greater)
                    let better = _mm256_cmp_pd::<_CMP_GT_OQ>(ratio, lane_ratio);
                    lane_ratio = _mm256_blendv_pd(lane_ratio, ratio, better);
                    lane_batch = _mm256_blendv_pd(lane_batch, _mm256_set1_pd(k as f64), better);
                }
                // the first pair of the largest ratio over the lanes: the larger ratio, ties by the
                // smaller pair index (the sequential scan's answer; nothing above 0 leaves pair 0)
                let (mut ratios, mut batches) = ([0.0; LANES], [0.0; LANES]);
                store(&mut ratios, lane_ratio);
                store(&mut batches, lane_batch);
                for (l, (&ratio, &batch)) in ratios.iter().zip(&batches).enumerate() {
                    let lane = WorstOverlap {
                        ratio,
                        pair: batch as usize + l,
                    };
                    worst = super::worse(worst, lane);
                }
                for (k, &p) in pairs.iter().enumerate().skip(full) {
                    let out = match ut.as_deref_mut() {
                        Some(u) if FRICTIONAL => self.pair(p, &mut u[k]),
                        _ => self.pair_frictionless::<DAMPED>(p),
                    };
                    if let Some((fnorm, ftan)) = forces.as_mut() {
                        fnorm[k] = out.f_n;
                        ftan[k] = out.f_t;
                    }
                    add_pair::<FRICTIONAL>(acc, at.of(k, p), out.f, out.f_t);
                    if out.ratio > worst.ratio {
                        worst = WorstOverlap {
                            ratio: out.ratio,
                            pair: k,
                        };
                    }
                }
                worst
            }
        }
    };
}

batched_pass!(pass_avx2, "avx2");
batched_pass!(pass_avx512vl, "avx2,avx512f,avx512vl");
