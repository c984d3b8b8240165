//! The step inside a run on one thread as one sweep over the force blocks: each block's pairs,
//! then at once the fused pass (force combination, second half kick, first half kick and
//! drift) over the disks of that block's ranges ([`super::disk_range_starts`]), while the
//! block's sums and the bodies its pairs just read are still in the core's caches. Two passes
//! over the disks' data become one: on a packing far larger than the caches, each step moves
//! about a third fewer bytes through the memory hierarchy.
//!
//! The order is valid, and the bits those of the two passes, because the pairs are sorted by
//! `i < j` and the ranges follow the blocks:
//!
//! * the ranges of block `b` hold the disks from its first pair's `i` (rounded down to a
//!   multiple of 8) up to the next block's; every pair of such a disk, as `i` or as `j`
//!   (`i < j`), lies in block `b` or before, so its sums are complete once block `b` is done;
//! * the pairs of a later block have both disks at or beyond that block's first `i`, so no
//!   later block reads a body that an earlier range has already moved on.
//!
//! Every disk's arithmetic is its own and each block adds its pairs into a buffer of its own,
//! so the order of blocks and ranges changes no bit.

use super::{
    Accumulated, CellStep, CombineInputs, DriftInputs, Engine, FusedPass, Mat2, SimState,
    WorstOverlap, contact_forces_add_by_slot, worst_drift,
};
use crate::forces::{ForceInputs, worse};

impl Engine {
    /// The force pass (no pair forces stored) and the fused pass of an inner step of
    /// [`Engine::run`] as one sweep over the blocks, on the calling thread: returns the worst
    /// overlap of the force pass (not judged here) and the first half's drift note, as the two
    /// passes return them. `None` (nothing done) for a list whose ranges do not follow its
    /// blocks (no pairs): the caller then runs the two passes.
    pub(super) fn sweep(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        kick: (f64, Mat2),
        cell: CellStep,
    ) -> Option<(WorstOverlap, (f64, Option<usize>))> {
        let n = state.particles.len();
        // the layout made for the current pairs, and the ranges that follow it
        state.neighbors.force_pass_parts(n);
        self.refresh_ranges(state);
        let loops = self.loops_in_use();
        // the layout is read while the list's contact state is written: out of the list for
        // the sweep, back in before returning
        let layout = state.neighbors.take_force_blocks(n);
        let blocks = layout.blocks();
        let ranges = self.ranges.1.len().saturating_sub(1);
        if blocks == 0 || !ranges.is_multiple_of(blocks) {
            state.neighbors.restore_force_blocks(layout);
            return None;
        }
        let per_block = ranges / blocks;
        let block_pairs = layout.block_pairs().max(1);
        let total_pairs = state.neighbors.pairs.len();
        self.acc.resize(layout.buffer_len(), Accumulated::default());
        let starts = &self.ranges.1;
        let shared = DriftInputs {
            s_build: &state.neighbors.s_build,
            l: *l,
            h1: cell.h1,
            h_mid_inv: cell.h_mid_inv,
            dt: state.dt,
        };
        let (mut worst, mut drift) = (WorstOverlap::default(), (0.0, None));
        for b in 0..blocks {
            let pairs = b * block_pairs..((b + 1) * block_pairs).min(total_pairs);
            let buffer = layout.buffer_starts()[b]..layout.buffer_starts()[b + 1];
            let sums = &mut self.acc[buffer];
            sums.fill(Accumulated::default());
            let inputs = ForceInputs {
                law: &state.law,
                bodies: &self.bodies,
                h: &state.cell.h,
                l: &state.cell.l,
                dt: state.dt,
            };
            let mut w = contact_forces_add_by_slot(
                loops,
                &inputs,
                &state.particles,
                &state.neighbors.pairs[pairs.clone()],
                &layout.slots()[pairs.clone()],
                &mut state.neighbors.ut[pairs],
                None,
                sums,
            );
            w.pair += b * block_pairs;
            worst = worse(worst, w);
            let combine = CombineInputs {
                recip: &self.reciprocals,
                sums: &self.acc,
                layout: Some(&layout),
                kick: Some(kick),
            };
            let pass = FusedPass::new(&combine, &shared, loops);
            for r in b * per_block..(b + 1) * per_block {
                let (first, end) = (starts[r], starts[r + 1]);
                let p = &mut state.particles;
                let mut out = (0.0, None);
                pass.disks::<true, true>(
                    first,
                    &mut p.s[first..end],
                    &mut p.v[first..end],
                    &mut p.omega[first..end],
                    &mut p.force[first..end],
                    &mut p.torque[first..end],
                    &mut self.bodies[first..end],
                    &mut out,
                );
                drift = worst_drift(drift, out);
            }
        }
        state.neighbors.restore_force_blocks(layout);
        // the velocities, spins and net forces are now in the bodies and the block sums alone
        self.deferred = true;
        Some((worst, drift))
    }
}
