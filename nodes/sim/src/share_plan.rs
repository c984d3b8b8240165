//! What each thread of a team reads, in a step's two parallel passes, that another thread
//! wrote: fetched in one burst at the start of the thread's share instead of one cache miss at
//! a time in the middle of its work.
//!
//! A [`crate::team::Team`] gives thread `t` of `T` the same fraction of the parts of every pass
//! ([`crate::team::share_start`]). The per-disk ranges follow the force blocks
//! ([`crate::engine::disk_range_starts`]), so a thread integrates the disks whose pairs its
//! blocks computed, and most of what a thread reads it wrote itself in the pass before. The
//! rest crosses between the cores' caches:
//!
//! - in the force pass, the bodies (positions, velocities, spins) of the disks `j` of pairs
//!   whose other disk is in the thread's blocks but `j` in another thread's ranges (pairs
//!   across the boundary between two shares, and across the cell's periodic boundary);
//! - in the per-disk pass, the blocks' sums, for the thread's disks, that another thread's
//!   blocks wrote.
//!
//! On 2 vCPUs these few hundred reads made each force block of the first thread 15-20 %
//! slower than on one thread (BENCHMARKS.md). A [`SharePlan`] lists them per thread, once per
//! pair list; the two passes prefetch a thread's list when the thread starts the first part
//! of its share. It also lists the bodies per force block, for the sweep of
//! `nodes/sim/src/engine/sweep.rs`, which prefetches a block's while the thread runs the block
//! before it: there the other thread is still working on those disks at the start of the
//! sweep, and reading them then takes them out of its cache while it needs them (measured on
//! 2 vCPUs: its first block then ran 1.7 times as long). Prefetching changes no result: it only
//! moves data into a cache sooner.

use crate::force_blocks::ForceBlocks;
use crate::forces::{Accumulated, Body};
use crate::neighbors::Pair;
use crate::team::share_start;

/// The cross-thread reads of every thread of a team of one size, for one pair list.
#[derive(Debug, Clone, Default)]
pub struct SharePlan {
    /// What the plan was made for: (neighbour-list build count, pairs, disks, team size,
    /// force blocks).
    key: (u64, usize, usize, usize, usize),
    /// Per thread: disks whose bodies its force blocks read and another thread integrates.
    bodies: Vec<Vec<u32>>,
    /// Per thread: entries of the blocks' flat sum buffer that its disks add up and another
    /// thread's blocks write.
    entries: Vec<Vec<u32>>,
    /// Per force block `b`: disks whose bodies its pairs read and a thread other than the
    /// block's (its share's) integrates, `block_bodies[block_starts[b]..block_starts[b + 1]]`.
    block_bodies: Vec<u32>,
    block_starts: Vec<usize>,
    /// Ranges whose disks add up an entry that another thread's block writes, and all ranges.
    ranges_across: (usize, usize),
}

/// The thread whose share of `parts` parts, in a team of `threads`, holds part `k`.
fn owner(k: usize, parts: usize, threads: usize) -> usize {
    (1..threads)
        .take_while(|&t| share_start(t, parts, threads) <= k)
        .last()
        .unwrap_or(0)
}

impl SharePlan {
    /// The plan for a team of `threads` on `pairs` (sorted by `i`, as a
    /// [`crate::neighbors::NeighborList`] keeps them, build number `builds`) over `disks`
    /// disks, with the force blocks `layout` and the per-disk ranges starting at
    /// `range_starts` (the last value `disks`). Empty for one thread.
    pub fn new(
        builds: u64,
        pairs: &[Pair],
        disks: usize,
        layout: &ForceBlocks,
        range_starts: &[usize],
        threads: usize,
    ) -> Self {
        let key = (builds, pairs.len(), disks, threads, layout.blocks());
        if threads < 2 || layout.blocks() == 0 {
            return SharePlan {
                key,
                ..SharePlan::default()
            };
        }
        let ranges = range_starts.len().saturating_sub(1);
        // the thread that integrates each disk
        let mut disk_owner = vec![0u8; disks];
        for (r, w) in range_starts.windows(2).enumerate() {
            let t = owner(r, ranges, threads) as u8;
            disk_owner[w[0]..w[1]].fill(t);
        }
        let blocks = layout.blocks();
        let block_owner: Vec<usize> = (0..blocks).map(|b| owner(b, blocks, threads)).collect();
        let per_block = layout.block_pairs().max(1);
        let mut bodies = vec![Vec::new(); threads];
        let (mut block_bodies, mut block_starts) = (Vec::new(), vec![0]);
        for (b, block) in pairs.chunks(per_block).enumerate() {
            let t = block_owner[b];
            let mut foreign: Vec<u32> = block
                .iter()
                .flat_map(|p| [p.i, p.j])
                .filter(|&d| disk_owner[d as usize] as usize != t)
                .collect();
            foreign.sort_unstable();
            foreign.dedup();
            bodies[t].extend_from_slice(&foreign);
            block_bodies.extend_from_slice(&foreign);
            block_starts.push(block_bodies.len());
        }
        for list in &mut bodies {
            list.sort_unstable();
            list.dedup();
        }
        // per range, the entries of its disks that another thread's blocks write
        let mut entries = vec![Vec::new(); threads];
        let mut ranges_across = 0;
        for (r, w) in range_starts.windows(2).enumerate() {
            let t = owner(r, ranges, threads);
            let before = entries[t].len();
            for d in w[0]..w[1] {
                for &e in layout.entries(d) {
                    if block_owner[layout.block_of_entry(e)] != t {
                        entries[t].push(e);
                    }
                }
            }
            ranges_across += usize::from(entries[t].len() > before);
        }
        SharePlan {
            key,
            bodies,
            entries,
            block_bodies,
            block_starts,
            ranges_across: (ranges_across, ranges),
        }
    }

    /// Whether this plan was made for these inputs (see [`SharePlan::new`]).
    pub fn fits(
        &self,
        builds: u64,
        pairs: usize,
        disks: usize,
        threads: usize,
        blocks: usize,
    ) -> bool {
        self.key == (builds, pairs, disks, threads, blocks)
    }

    /// The disks whose bodies thread `t`'s force blocks read and another thread integrates,
    /// ascending (empty for an unknown thread).
    pub fn foreign_bodies(&self, t: usize) -> &[u32] {
        self.bodies.get(t).map_or(&[], Vec::as_slice)
    }

    /// The flat-buffer entries that thread `t`'s disks add up and another thread's blocks
    /// write (empty for an unknown thread).
    pub fn foreign_entries(&self, t: usize) -> &[u32] {
        self.entries.get(t).map_or(&[], Vec::as_slice)
    }

    /// Of the per-disk ranges, those with a disk whose sums another thread's block writes
    /// (which must wait for that thread in a sweep), and all ranges: `(0, 0)` for one thread.
    pub fn ranges_across(&self) -> (usize, usize) {
        self.ranges_across
    }

    /// The disks whose bodies force block `b` reads and a thread other than the one whose
    /// share holds `b` integrates, ascending (empty for an unknown block or one thread).
    pub fn block_foreign_bodies(&self, b: usize) -> &[u32] {
        match (self.block_starts.get(b), self.block_starts.get(b + 1)) {
            (Some(&first), Some(&end)) => &self.block_bodies[first..end],
            _ => &[],
        }
    }

    /// Asks the cache for the bodies thread `t`'s force blocks will read from other threads.
    pub fn prefetch_bodies(&self, t: usize, bodies: &[Body]) {
        for &d in self.foreign_bodies(t) {
            if let Some(b) = bodies.get(d as usize) {
                prefetch(b);
            }
        }
    }

    /// Asks the cache for the block sums thread `t`'s disks will read from other threads.
    pub fn prefetch_entries(&self, t: usize, sums: &[Accumulated]) {
        for &e in self.foreign_entries(t) {
            if let Some(a) = sums.get(e as usize) {
                prefetch(a);
            }
        }
    }

    /// Asks the cache for the bodies, in the array at `bodies` (`disks` long), that force
    /// block `b` reads from other threads ([`SharePlan::block_foreign_bodies`]), without making
    /// a reference to the array: for a pass in which other threads write other parts of it.
    pub(crate) fn prefetch_block_bodies_raw(
        &self,
        b: usize,
        (bodies, disks): (*const Body, usize),
    ) {
        for &d in self.block_foreign_bodies(b) {
            if (d as usize) < disks {
                prefetch_at(bodies.wrapping_add(d as usize));
            }
        }
    }
}

/// Asks the cache for the lines of `*value` (a hint: it reads nothing and cannot fault).
#[inline]
fn prefetch<T>(value: &T) {
    prefetch_at(value as *const T);
}

/// Asks the cache for the lines of the `T` at `at` (a hint: it reads nothing and cannot
/// fault, whatever the address).
#[inline]
fn prefetch_at<T>(at: *const T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let first = at.cast::<i8>();
        let last = first.wrapping_add(std::mem::size_of::<T>().saturating_sub(1));
        // SAFETY: a prefetch is only a hint to the cache: it does not dereference the address
        // and raises no fault, and SSE (which provides it) is part of every x86_64 CPU.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(first);
            _mm_prefetch::<_MM_HINT_T0>(last);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}
