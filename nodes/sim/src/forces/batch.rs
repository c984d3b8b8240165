//! The engine's pair loop evaluated [`super::LANES`] pairs at a time, branch-free, one pair per lane
//! of a 256-bit AVX2 register ([`super::avx2`]), on x86-64 CPUs that have AVX2.
//!
//! Every lane performs exactly the IEEE operations of [`Kernel::pair`] (or
//! [`Kernel::pair_frictionless`]) on its pair, in the same order, and the outcome of a pair
//! that is not touching is selected to be the scalar one (`u_T = 0`, zero forces, ratio 0, or
//! infinite for NaN geometry). No fused multiply-add is used (none is enabled, and Rust never
//! contracts), so a batch gives the bits of the scalar loop. The per-disk sums are then added
//! serially, in pair order, exactly as the scalar loop adds them.

use super::{Accumulated, Kernel, PairLoop, SumEntries, WorstOverlap};
use crate::cell::Vec2;
use crate::neighbors::Pair;

/// The per-pair slices a pass, or one batch of [`super::LANES`] pairs of it, reads and writes (the
/// contact state of the neighbour list).
pub(super) struct PairState<'s> {
    /// Candidate pairs.
    pub pairs: &'s [Pair],
    /// Tangential displacement of each pair (length); `None` without friction (not touched).
    pub ut: Option<&'s mut [f64]>,
    /// Normal and tangential force of each pair (written); `None`: not stored.
    pub forces: Option<(&'s mut [f64], &'s mut [f64])>,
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

/// Runs the batched pass for `isa` ([`Kernel::pass_avx512vl`] or [`Kernel::pass_avx2`]) if the
/// CPU has its features; `None` (nothing done) if not.
pub(super) fn dispatch<const FRICTIONAL: bool, const DAMPED: bool, S: SumEntries>(
    isa: PairLoop,
    kernel: &Kernel<'_>,
    s: PairState<'_>,
    acc: &mut [Accumulated],
    at: S,
) -> Option<WorstOverlap> {
    if !isa.is_available() {
        return None;
    }
    match isa {
        // SAFETY: the CPU supports AVX2, AVX-512F and AVX-512VL (`is_available` just above),
        // the requirements of this `target_feature` function.
        PairLoop::BatchedAvx512Vl => {
            Some(unsafe { kernel.pass_avx512vl::<FRICTIONAL, DAMPED, S>(s, acc, at) })
        }
        // SAFETY: the CPU supports AVX2 (`is_available` just above), the only requirement of
        // a `target_feature(enable = "avx2")` function.
        PairLoop::BatchedAvx2 => {
            Some(unsafe { kernel.pass_avx2::<FRICTIONAL, DAMPED, S>(s, acc, at) })
        }
        PairLoop::Scalar => None,
    }
}
