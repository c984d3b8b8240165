//! The step inside a run as one sweep over the force blocks: each block's pairs, then, as soon
//! as their sums are complete, the fused pass (force combination, second half kick, first half
//! kick and drift) over the disks of that block's ranges ([`super::disk_range_starts`]), while
//! the block's sums and the bodies its pairs just read are still in the core's caches. The two
//! passes over the disks' data become one, and on a thread team one job a step instead of two.
//!
//! The order is valid, and the bits those of the two passes, because the pairs are sorted by
//! `i < j` and the ranges follow the blocks:
//!
//! * the ranges of block `b` hold the disks from its first pair's `i` (rounded down to a
//!   multiple of 8) up to the next block's; every pair of such a disk, as `i` or as `j`
//!   (`i < j`), lies in block `b` or before, so the disk's sums are complete, and no block left
//!   to run reads its body, once the blocks from the first one holding a pair of the range's
//!   disks up to `b` are done ([`SweepFlags`]);
//! * every disk's arithmetic is its own, and each block adds its pairs into a buffer of its
//!   own, so the order of blocks and ranges, and which thread runs them, changes no bit.
//!
//! On a team, blocks are claimed as parts of [`crate::team::Team::for_each_thread_claiming`];
//! after each block, its thread runs the ranges that became ready, and at the end every thread
//! runs the ranges still waiting, as their blocks complete.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use super::{
    Accumulated, Body, CellStep, CombineInputs, DriftInputs, Engine, FusedPass, Mat2, PairLoop,
    Particles, SimState, Vec2, WorstOverlap, contact_forces_add_by_slot, worst_drift,
};
use crate::force_blocks::ForceBlocks;
use crate::forces::{ForceInputs, worse};
use crate::neighbors::Pair;
use crate::params::ContactLaw;

/// The sweeps' bookkeeping: per block, the number of the last sweep that finished it; per
/// range, of the last sweep that claimed it; and per range, the first block holding a pair of
/// its disks. Sweep numbers only grow, so nothing is ever reset.
#[derive(Debug, Default)]
pub(super) struct SweepFlags {
    /// Number of the current sweep (the first is 1).
    sweep: u64,
    done: Vec<AtomicU64>,
    claimed: Vec<AtomicU64>,
    /// Per range, the first block that holds a pair of one of its disks, and what the list was
    /// made from: (pair list build count, pairs, disks, force blocks).
    first_block: ((u64, usize, usize, usize), Vec<usize>),
}

impl Clone for SweepFlags {
    /// Flags of no sweep yet (a clone's sweeps start afresh).
    fn clone(&self) -> Self {
        SweepFlags::default()
    }
}

impl SweepFlags {
    /// Readies the flags for a new sweep of `blocks` blocks and the ranges `starts` over
    /// `layout` (made for `key`); returns the sweep's number.
    fn begin(
        &mut self,
        key: (u64, usize, usize, usize),
        layout: &ForceBlocks,
        starts: &[usize],
    ) -> u64 {
        let (blocks, ranges) = (layout.blocks(), starts.len() - 1);
        if self.done.len() != blocks || self.claimed.len() != ranges {
            self.done = (0..blocks).map(|_| AtomicU64::new(0)).collect();
            self.claimed = (0..ranges).map(|_| AtomicU64::new(0)).collect();
            self.sweep = 0;
        }
        if self.first_block.0 != key || self.first_block.1.len() != ranges {
            self.first_block = (key, first_blocks(layout, starts));
        }
        self.sweep += 1;
        self.sweep
    }
}

/// Per range of `starts`, the first block of `layout` holding a pair of one of its disks (the
/// range's own block, `range / (ranges / blocks)`, if none does).
fn first_blocks(layout: &ForceBlocks, starts: &[usize]) -> Vec<usize> {
    let buffers = layout.buffer_starts();
    let per_block = (starts.len() - 1) / layout.blocks().max(1);
    starts
        .windows(2)
        .enumerate()
        .map(|(r, w)| {
            (w[0]..w[1])
                .filter_map(|k| layout.entries(k).first())
                .map(|&e| buffers.partition_point(|&s| s <= e as usize) - 1)
                .min()
                .unwrap_or(r / per_block.max(1))
        })
        .collect()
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
    /// What each thread of the team reads from the others, to prefetch as it starts.
    plan: &'a crate::share_plan::SharePlan,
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
// histories by the one thread that claimed `b`, range `r`'s disks by the one thread that
// claimed `r`, after every block that reads those disks or writes their sums has released its
// done flag (acquired before). No location is written by one thread while another reads it.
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

    /// Whether range `r`'s blocks are all done in this sweep.
    fn ready(&self, r: usize) -> bool {
        let own = r / self.per_block;
        (self.flags.first_block.1[r]..=own)
            .all(|b| self.flags.done[b].load(Ordering::Acquire) == self.sweep)
    }

    /// Claims range `r` for the calling thread if no thread has.
    fn claim(&self, r: usize) -> bool {
        let c = &self.flags.claimed[r];
        c.load(Ordering::Relaxed) != self.sweep
            && c.swap(self.sweep, Ordering::AcqRel) != self.sweep
    }

    /// One thread's share of the sweep: the blocks `next` hands it, each followed by its ready
    /// ranges, then every range still waiting as its blocks complete. Returns the worst overlap
    /// and drift note of what it ran.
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
        self.plan.prefetch_raw(
            me,
            (self.bodies.cast_const(), self.disks),
            (self.sums.cast_const(), self.sums_len),
        );
        let (mut worst, mut drift) = (WorstOverlap::default(), (0.0, None));
        while let Some(b) = next() {
            worst = worse(worst, self.block(b));
            self.flags.done[b].store(self.sweep, Ordering::Release);
            for r in b * self.per_block..(b + 1) * self.per_block {
                if self.ready(r) && self.claim(r) {
                    drift = worst_drift(drift, self.range(r));
                }
            }
        }
        let ranges = self.starts.len() - 1;
        loop {
            let mut waiting = false;
            for r in 0..ranges {
                if self.flags.claimed[r].load(Ordering::Relaxed) == self.sweep {
                    continue;
                }
                if !self.ready(r) {
                    waiting = true;
                } else if self.claim(r) {
                    drift = worst_drift(drift, self.range(r));
                }
            }
            if !waiting || self.abort.load(Ordering::Acquire) {
                return (worst, drift);
            }
            std::hint::spin_loop();
        }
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
        let sweep = self
            .sweep_flags
            .begin(self.ranges.0, &layout, &self.ranges.1);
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
