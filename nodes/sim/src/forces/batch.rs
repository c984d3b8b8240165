//! The engine's pair loop evaluated [`LANES`] pairs at a time, branch-free, one pair per lane
//! of a 256-bit AVX2 register ([`super::avx2`]), on x86-64 CPUs that have AVX2.
//!
//! Every lane performs exactly the IEEE operations of [`Kernel::pair`] (or
//! [`Kernel::pair_frictionless`]) on its pair, in the same order, and the outcome of a pair
//! that is not touching is selected to be the scalar one (`u_T = 0`, zero forces, ratio 0, or
//! infinite for NaN geometry). No fused multiply-add is used (none is enabled, and Rust never
//! contracts), so a batch gives the bits of the scalar loop. The per-disk sums are then added
//! serially, in pair order, exactly as the scalar loop adds them.

use super::{Accumulated, Kernel, LANES, SumEntries, WorstOverlap};
use crate::cell::Vec2;
use crate::neighbors::Pair;

/// The per-pair slices a pass, or one batch of [`LANES`] pairs of it, reads and writes (the
/// contact state of the neighbour list).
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

/// Adds the force `f` on `j` (and `-f` on `i`) of a pair whose sums are the entries `[ei, ej]`
/// of `acc` and, with friction, its
/// tangential force `f_t` to both disks' sums: the scalar loop's additions, in its order.
#[inline(always)]
pub(super) fn add_pair<const FRICTIONAL: bool>(
    acc: &mut [Accumulated],
    [ei, ej]: [usize; 2],
    f: Vec2,
    f_t: f64,
) {
    let ai = &mut acc[ei];
    ai.force -= f;
    if FRICTIONAL {
        ai.ft_sum += f_t;
    }
    let aj = &mut acc[ej];
    aj.force += f;
    if FRICTIONAL {
        aj.ft_sum += f_t;
    }
}

/// The pass of [`super::contact_forces_accumulate`] in batches. `batch(b, acc, entries)` evaluates the
/// [`LANES`] pairs of `b`, writes their contact state, adds their forces to the `entries` of
/// `acc` (those `at` gives) in pair order and returns their overlap ratios. Adds onto `acc` (the caller zeroes it), and returns the worst overlap
/// (first pair of the largest ratio). The pairs beyond the last full batch go through the
/// scalar kernel.
#[inline(always)]
fn pass<const FRICTIONAL: bool, const DAMPED: bool, S: SumEntries>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
    at: S,
    mut batch: impl FnMut(PairState<'_>, &mut [Accumulated], [[usize; 2]; LANES]) -> [f64; LANES],
) -> WorstOverlap {
    let PairState {
        pairs,
        mut ut,
        fnorm,
        ftan,
    } = s;
    let mut worst = WorstOverlap::default();
    let full = pairs.len() / LANES * LANES;
    for k in (0..full).step_by(LANES) {
        let b = PairState {
            pairs: &pairs[k..k + LANES],
            ut: ut.as_deref_mut().map(|u| &mut u[k..k + LANES]),
            fnorm: &mut fnorm[k..k + LANES],
            ftan: &mut ftan[k..k + LANES],
        };
        let entries = std::array::from_fn(|l| at.of(k + l, pairs[k + l]));
        let ratio = batch(b, acc, entries);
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

/// [`pass`] compiled for AVX2 (and the SSE/AVX levels it implies; no FMA).
#[target_feature(enable = "avx2")]
#[inline(never)]
fn pass_avx2<const FRICTIONAL: bool, const DAMPED: bool, S: SumEntries>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> WorstOverlap {
    let c = super::avx2::Splats::new(kernel);
    pass::<FRICTIONAL, DAMPED, S>(kernel, s, acc, at, |b, acc, entries| {
        kernel.batch_avx2::<FRICTIONAL, DAMPED>(&c, b, acc, entries)
    })
}

/// Runs [`pass`] compiled for AVX2 if the CPU has it; `None` (nothing done) if not.
pub(super) fn dispatch_avx2<const FRICTIONAL: bool, const DAMPED: bool, S: SumEntries>(
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> Option<WorstOverlap> {
    if !std::arch::is_x86_feature_detected!("avx2") {
        return None;
    }
    // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of a
    // `target_feature(enable = "avx2")` function.
    Some(unsafe { pass_avx2::<FRICTIONAL, DAMPED, S>(kernel, s, acc, at) })
}
