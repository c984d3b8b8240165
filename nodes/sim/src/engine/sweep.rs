//! The step inside a run as one sweep over the force blocks: each block's pairs, then, as soon
//! as their sums are complete, the fused pass (force combination, second half kick, first half
//! kick and drift) over the disks of that block's ranges ([`super::disk_range_starts`]), while
//! the block's sums and the bodies its pairs just read are still in the core's caches. The two
//! passes over the disks' data become one, and on a thread team one job a step instead of two.
//!
//! The order is valid, and the bits those of the two passes, because each range waits for
//! every block that touches one of its disks ([`SweepFlags`]):
//!
//! * once those blocks are done, the range's disks' sums are complete, and no block left to
//!   run reads their bodies (the ranges of block `b` hold the disks from its first pair's `i`,
//!   rounded down to a multiple of 8, up to the next block's; the pairs are sorted by `i < j`,
//!   so every pair of such a disk lies in block `b` or before, and the blocks a range waits
//!   for are few and near `b` in a spatially ordered packing);
//! * every disk's arithmetic is its own, and each block adds its pairs into a buffer of its
//!   own, so the order of blocks and ranges, and which thread runs them, changes no bit.
//!
//! On a team, blocks are claimed as parts of [`crate::team::Team::for_each_thread_claiming`].
//! A range is run by the thread that ran its own block (`b`), whose caches hold the range's
//! sums and bodies: as soon as they are ready after one of its blocks, or else at the end,
//! as the other threads' blocks complete. A disk's body thus stays in one core's cache from
//! step to step; a range run by the other thread took its disks away, and that thread's
//! first block in the next step, which reads them, then ran 1.7 times as long (measured on 2
//! vCPUs, BENCHMARKS.md). Each thread runs its share in order but for its last two blocks,
//! which it swaps ([`block_order`]; not in the last share): the next share's first ranges
//! wait for the share's last block, and so they can run before the share's end instead of
//! after it.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::team::share_start;

use super::{
    Accumulated, Body, CellStep, CombineInputs, DriftInputs, Engine, FusedPass, Mat2, PairLoop,
    Particles, SimState, Vec2, WorstOverlap, contact_forces_add_by_slot, worst_drift,
};
use crate::force_blocks::ForceBlocks;
use crate::forces::{ForceInputs, worse};
use crate::neighbors::Pair;
use crate::params::ContactLaw;

/// The sweeps' bookkeeping: per block, the number of the last sweep that finished it; per
/// range, the blocks it waits for; and the order of the blocks. Sweep numbers only grow, so
/// nothing is ever reset.
#[derive(Debug, Default)]
pub(super) struct SweepFlags {
    /// Number of the current sweep (the first is 1).
    sweep: u64,
    done: Vec<AtomicU64>,
    /// Per range, the blocks it waits for ([`range_waits`]), and what they were made from:
    /// (pair list build count, pairs, disks, force blocks).
    waits: ((u64, usize, usize, usize), RangeWaits),
    /// The block each claimed part runs ([`block_order`]), and for how many blocks and
    /// threads.
    order: ((usize, usize), Vec<usize>),
}

impl Clone for SweepFlags {
    /// Flags of no sweep yet (a clone's sweeps start afresh).
    fn clone(&self) -> Self {
        SweepFlags::default()
    }
}

impl SweepFlags {
    /// Readies the flags for a new sweep, on `threads` threads, of the blocks of `layout` (made
    /// for `key`) and the ranges `starts`; returns the sweep's number.
    fn begin(
        &mut self,
        key: (u64, usize, usize, usize),
        layout: &ForceBlocks,
        starts: &[usize],
        threads: usize,
    ) -> u64 {
        let blocks = layout.blocks();
        if self.done.len() != blocks {
            self.done = (0..blocks).map(|_| AtomicU64::new(0)).collect();
            self.sweep = 0;
        }
        if self.waits.0 != key || self.waits.1.ranges() + 1 != starts.len() {
            self.waits = (key, range_waits(layout, starts));
        }
        if self.order.0 != (blocks, threads) {
            self.order = ((blocks, threads), block_order(blocks, threads));
        }
        self.sweep += 1;
        self.sweep
    }
}

/// Per range, the blocks it waits for: `blocks[starts[r]..starts[r + 1]]`.
#[derive(Debug, Default)]
struct RangeWaits {
    starts: Vec<usize>,
    blocks: Vec<u32>,
}

impl RangeWaits {
    fn ranges(&self) -> usize {
        self.starts.len().saturating_sub(1)
    }

    fn of(&self, r: usize) -> &[u32] {
        &self.blocks[self.starts[r]..self.starts[r + 1]]
    }
}

/// Per range of `starts` over `layout`, the blocks that touch one of its disks (every block
/// that adds into their sums or reads their bodies) and the range's own block, `range /
/// (ranges / blocks)`, ascending.
fn range_waits(layout: &ForceBlocks, starts: &[usize]) -> RangeWaits {
    let per_block = ((starts.len() - 1) / layout.blocks().max(1)).max(1);
    let mut waits = RangeWaits {
        starts: vec![0],
        blocks: Vec::new(),
    };
    for (r, w) in starts.windows(2).enumerate() {
        let mut blocks: Vec<u32> = (w[0]..w[1])
            .flat_map(|k| layout.entries(k))
            .map(|&e| layout.block_of_entry(e) as u32)
            .chain(std::iter::once((r / per_block) as u32))
            .collect();
        blocks.sort_unstable();
        blocks.dedup();
        waits.blocks.extend_from_slice(&blocks);
        waits.starts.push(waits.blocks.len());
    }
    waits
}

/// The block that the `k`-th claimed part of a sweep of `blocks` blocks runs, for every `k`,
/// on a team of `threads`: every thread's share ([`share_start`]) in order, but for the last
/// share with its last two blocks swapped. The next share's first ranges wait for the share's
/// last block, which is thus done one block before the share's end. No share waits for the
/// last share's last block (the pairs across the cell's periodic boundary lie in the first
/// block, with their lower disk numbers), so that share keeps its order and its last ranges
/// run right after their block. One thread: the blocks in order.
pub(super) fn block_order(blocks: usize, threads: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..blocks).collect();
    if threads > 1 {
        for t in 0..threads - 1 {
            let (first, end) = (
                share_start(t, blocks, threads),
                share_start(t + 1, blocks, threads),
            );
            if end >= first + 2 {
                order.swap(end - 1, end - 2);
            }
        }
    }
    order
}

/// What the blocks and ranges of one sweep read and write. Each block writes only its own
/// sums and tangential histories, each range only its own disks; the flags order the rest
/// (see the module doc), so the raw views are never written where another thread reads.
struct Sweep<'a> {
    loops: PairLoop,
    law: &'a ContactLaw,
    h: &'a Mat2,
    l_cell: &'a Mat2,
    dt: f64,
    /// Read for the masses (per-pair dashpots) only; its position, velocity and force arrays
    /// are written through the views below.
    particles: &'a Particles,
    pairs: &'a [Pair],
    layout: &'a ForceBlocks,
    recip: &'a [[f64; 2]],
    drift: DriftInputs<'a>,
    kick: (f64, Mat2),
    block_pairs: usize,
    per_block: usize,
    starts: &'a [usize],
    flags: &'a SweepFlags,
    /// What each block reads from other threads, to prefetch while the block before it runs.
    plan: &'a crate::share_plan::SharePlan,
    /// Threads of the sweep (the team's size, or 1).
    threads: usize,
    sweep: u64,
    /// Set when a thread panics, so that the others stop waiting.
    abort: AtomicBool,
    disks: usize,
    bodies: *mut Body,
    sums: *mut Accumulated,
    sums_len: usize,
    ut: *mut f64,
    s: *mut Vec2,
    v: *mut Vec2,
    omega: *mut f64,
    force: *mut Vec2,
    torque: *mut f64,
}

// SAFETY: the raw views are written only as the module doc lays out: block `b`'s sums and
// histories by the one thread that claimed `b`, range `r`'s disks by the one thread that ran
// its own block, after every block that reads those disks or writes their sums has released
// its done flag (acquired before). No location is written by one thread while another reads
// it.
unsafe impl Sync for Sweep<'_> {}

impl Sweep<'_> {
    /// The pairs of block `b` into its sums; its worst overlap.
    fn block(&self, b: usize) -> WorstOverlap {
        let pairs = b * self.block_pairs..((b + 1) * self.block_pairs).min(self.pairs.len());
        let buffers = self.layout.buffer_starts();
        let (first, end) = (buffers[b], buffers[b + 1]);
        // SAFETY: block `b`'s sums and histories are written by this call alone, and read by
        // no range before its done flag; the bodies it reads are written by no range before
        // then (see `Sweep`).
        let (sums, ut, bodies) = unsafe {
            (
                std::slice::from_raw_parts_mut(self.sums.add(first), end - first),
                std::slice::from_raw_parts_mut(self.ut.add(pairs.start), pairs.len()),
                std::slice::from_raw_parts(self.bodies, self.disks),
            )
        };
        sums.fill(Accumulated::default());
        let inputs = ForceInputs {
            law: self.law,
            bodies,
            h: self.h,
            l: self.l_cell,
            dt: self.dt,
        };
        let mut w = contact_forces_add_by_slot(
            self.loops,
            &inputs,
            self.particles,
            &self.pairs[pairs.clone()],
            &self.layout.slots()[pairs],
            ut,
            None,
            sums,
        );
        w.pair += b * self.block_pairs;
        w
    }

    /// The fused pass over range `r`; its drift note.
    fn range(&self, r: usize) -> (f64, Option<usize>) {
        let (first, end) = (self.starts[r], self.starts[r + 1]);
        let n = end - first;
        // SAFETY: range `r`'s disks are written by this call alone, once the blocks that read
        // them or add into their sums are done; the sums it reads are those blocks'.
        let (sums, s, v, omega, force, torque, bodies) = unsafe {
            use std::slice::{from_raw_parts as view, from_raw_parts_mut as part};
            (
                view(self.sums.cast_const(), self.sums_len),
                part(self.s.add(first), n),
                part(self.v.add(first), n),
                part(self.omega.add(first), n),
                part(self.force.add(first), n),
                part(self.torque.add(first), n),
                part(self.bodies.add(first), n),
            )
        };
        let combine = CombineInputs {
            recip: self.recip,
            sums,
            layout: Some(self.layout),
            kick: Some(self.kick),
        };
        let pass = FusedPass::new(&combine, &self.drift, self.loops);
        let mut out = (0.0, None);
        pass.disks::<true, true>(first, s, v, omega, force, torque, bodies, &mut out);
        out
    }

    /// Whether the blocks range `r` waits for are all done in this sweep.
    fn ready(&self, r: usize) -> bool {
        self.flags
            .waits
            .1
            .of(r)
            .iter()
            .all(|&b| self.flags.done[b as usize].load(Ordering::Acquire) == self.sweep)
    }

    /// Runs the ranges of `pending` that are ready, and keeps the others.
    fn run_ready(&self, pending: &mut Vec<usize>, drift: &mut (f64, Option<usize>)) {
        pending.retain(|&r| {
            let ready = self.ready(r);
            if ready {
                *drift = worst_drift(*drift, self.range(r));
            }
            !ready
        });
    }

    /// Asks the cache for what block `b` reads from other threads.
    fn prefetch_for(&self, b: usize) {
        self.plan
            .prefetch_block_bodies_raw(b, (self.bodies.cast_const(), self.disks));
    }

    /// One thread's share of the sweep: the blocks `next` hands it (as claimed parts, run in
    /// [`block_order`]), each followed by the ranges of its blocks that are ready, then those
    /// still waiting as the other threads' blocks complete. Returns the worst overlap and
    /// drift note of what it ran.
    fn run(
        &self,
        me: usize,
        next: &mut dyn FnMut() -> Option<usize>,
    ) -> (WorstOverlap, (f64, Option<usize>)) {
        /// Tells the other threads to stop waiting if this one unwinds.
        struct Abort<'a>(&'a AtomicBool);
        impl Drop for Abort<'_> {
            fn drop(&mut self) {
                if std::thread::panicking() {
                    self.0.store(true, Ordering::Release);
                }
            }
        }
        let _abort = Abort(&self.abort);
        let order = &self.flags.order.1;
        let blocks = order.len();
        let own_share =
            share_start(me, blocks, self.threads)..share_start(me + 1, blocks, self.threads);
        let (mut worst, mut drift) = (WorstOverlap::default(), (0.0, None));
        let mut pending = Vec::with_capacity(4 * self.per_block);
        let mut first = true;
        while let Some(k) = next() {
            let b = order[k];
            if first {
                self.prefetch_for(b);
                first = false;
            }
            // the next block of the share, while this one runs
            if own_share.contains(&k) && own_share.contains(&(k + 1)) {
                self.prefetch_for(order[k + 1]);
            }
            worst = worse(worst, self.block(b));
            self.flags.done[b].store(self.sweep, Ordering::Release);
            pending.extend(b * self.per_block..(b + 1) * self.per_block);
            self.run_ready(&mut pending, &mut drift);
        }
        while !pending.is_empty() && !self.abort.load(Ordering::Acquire) {
            std::hint::spin_loop();
            self.run_ready(&mut pending, &mut drift);
        }
        (worst, drift)
    }
}

impl Engine {
    /// The force pass (no pair forces stored) and the fused pass of an inner step of
    /// [`Engine::run`] as one sweep over the blocks (see the module doc), on the engine's team
    /// or the calling thread: returns the worst overlap of the force pass (not judged here)
    /// and the first half's drift note, as the two passes return them. `None` (nothing done)
    /// for a list whose ranges do not follow its blocks (no pairs): the caller then runs the
    /// two passes.
    pub(super) fn sweep_inner_step(
        &mut self,
        state: &mut SimState,
        l: &Mat2,
        kick: (f64, Mat2),
        cell: CellStep,
    ) -> Option<(WorstOverlap, (f64, Option<usize>))> {
        let n = state.particles.len();
        // the layout made for the current pairs, and the ranges that follow it
        state.neighbors.force_pass_parts(n);
        self.refresh_plan(state);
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
        self.acc.resize(layout.buffer_len(), Accumulated::default());
        let threads = self.team_threads().max(1);
        let sweep = self
            .sweep_flags
            .begin(self.ranges.0, &layout, &self.ranges.1, threads);
        let p = &mut state.particles;
        let (s, v, omega, force, torque) = (
            p.s.as_mut_ptr(),
            p.v.as_mut_ptr(),
            p.omega.as_mut_ptr(),
            p.force.as_mut_ptr(),
            p.torque.as_mut_ptr(),
        );
        let ut = state.neighbors.ut.as_mut_ptr();
        let job = Sweep {
            loops,
            law: &state.law,
            h: &state.cell.h,
            l_cell: &state.cell.l,
            dt: state.dt,
            particles: &state.particles,
            pairs: &state.neighbors.pairs,
            layout: &layout,
            recip: &self.reciprocals,
            drift: DriftInputs {
                s_build: &state.neighbors.s_build,
                l: *l,
                h1: cell.h1,
                h_mid_inv: cell.h_mid_inv,
                dt: state.dt,
            },
            kick,
            block_pairs: layout.block_pairs().max(1),
            per_block: ranges / blocks,
            starts: &self.ranges.1,
            flags: &self.sweep_flags,
            plan: &self.plan,
            threads,
            sweep,
            abort: AtomicBool::new(false),
            disks: n,
            bodies: self.bodies.as_mut_ptr(),
            sums: self.acc.as_mut_ptr(),
            sums_len: self.acc.len(),
            ut,
            s,
            v,
            omega,
            force,
            torque,
        };
        let results = Mutex::new((WorstOverlap::default(), (0.0, None)));
        let work = |me: usize, next: &mut dyn FnMut() -> Option<usize>| {
            let (w, d) = job.run(me, next);
            let mut all = results.lock().unwrap_or_else(|e| e.into_inner());
            *all = (worse(all.0, w), worst_drift(all.1, d));
        };
        match &self.team {
            Some(team) => team.for_each_thread_claiming(blocks, work),
            None => {
                let mut all = 0..blocks;
                work(0, &mut || all.next());
            }
        }
        let done = results.into_inner().unwrap_or_else(|e| e.into_inner());
        state.neighbors.restore_force_blocks(layout);
        // the velocities, spins and net forces are now in the bodies and the block sums alone
        self.deferred = true;
        Some(done)
    }
}

#[cfg(test)]
mod tests {
    use super::block_order;

    #[test]
    fn each_share_runs_in_order_but_its_last_two_blocks_swapped() {
        assert_eq!(block_order(6, 1), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(block_order(16, 2)[..8], [0, 1, 2, 3, 4, 5, 7, 6]);
        assert_eq!(block_order(16, 2)[8..], [8, 9, 10, 11, 12, 13, 14, 15]);
        // shares of 3, 3 and 4 blocks; a share of one block stays as it is
        assert_eq!(block_order(10, 3), vec![0, 2, 1, 3, 5, 4, 6, 7, 8, 9]);
        assert_eq!(block_order(3, 3), vec![0, 1, 2]);
        for (blocks, threads) in [(16, 2), (16, 3), (7, 4), (2, 2)] {
            let mut seen = block_order(blocks, threads);
            seen.sort_unstable();
            assert_eq!(seen, (0..blocks).collect::<Vec<_>>());
        }
    }
}
