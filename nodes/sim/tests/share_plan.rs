//! The per-disk ranges follow the force blocks, so that a team cuts both passes of a step at
//! the same disks; a thread's share plan lists exactly what it reads that another thread
//! wrote (checked against a direct enumeration of every thread's reads).

mod common;

use std::collections::BTreeSet;

use common::*;
use dem_sim::engine::{KICK_CHUNK, disk_range_starts};
use dem_sim::force_blocks::ForceBlocks;
use dem_sim::share_plan::SharePlan;
use dem_sim::team::share_start;

/// The A4 fixture tiled 2 x 2 (1600 disks), its list built with 16 force blocks.
fn tiled_state() -> dem_sim::SimState {
    let fixture = a4_lab();
    let (p, c) = dem_sim::tiling::tile(&fixture.sim.particles, &fixture.sim.cell, 2).unwrap();
    let mut sim = dem_sim::SimState::new(p, c, fixture.sim.law, fixture.sim.dt, 0.1).unwrap();
    sim.neighbors.set_force_blocks_count(16).unwrap();
    dem_sim::Engine::new().ensure_ready(&mut sim).unwrap();
    sim
}

fn layout(sim: &dem_sim::SimState) -> &ForceBlocks {
    sim.neighbors
        .force_blocks()
        .expect("the first step made the layout")
}

#[test]
fn disk_ranges_start_where_the_shares_of_the_force_blocks_start() {
    let sim = tiled_state();
    let n = sim.particles.len();
    let layout = layout(&sim);
    let starts = disk_range_starts(n, Some(layout));
    let ranges = starts.len() - 1;
    assert_eq!((starts[0], starts[ranges]), (0, n));
    assert!(starts.windows(2).all(|w| w[0] <= w[1]), "{starts:?}");
    assert!(starts[..ranges].iter().all(|s| s % 8 == 0), "{starts:?}");
    assert!(
        starts.windows(2).all(|w| w[1] - w[0] <= 2 * KICK_CHUNK),
        "{starts:?}"
    );
    let blocks = layout.blocks();
    assert_eq!(blocks, 16);
    assert_eq!(ranges % blocks, 0, "every block has as many ranges");
    for threads in [2, 4, 8, 16] {
        for t in 1..threads {
            let first_pair_disk = layout.first_disks()[share_start(t, blocks, threads)] as usize;
            assert_eq!(
                starts[share_start(t, ranges, threads)],
                first_pair_disk / 8 * 8,
                "thread {t} of {threads}"
            );
        }
    }
    // without a layout: ranges of KICK_CHUNK disks
    let plain = disk_range_starts(1000, None);
    assert_eq!(plain, vec![0, 256, 512, 768, 1000]);
    assert_eq!(disk_range_starts(0, None), vec![0]);
}

/// Every thread's reads across threads, enumerated directly: the disks each thread
/// integrates, the pairs of each thread's blocks, the block of every flat entry.
fn reads_across(
    sim: &dem_sim::SimState,
    starts: &[usize],
    threads: usize,
) -> Vec<(BTreeSet<u32>, BTreeSet<u32>)> {
    let layout = layout(sim);
    let n = sim.particles.len();
    let (ranges, blocks) = (starts.len() - 1, layout.blocks());
    let integrates = |t: usize, d: usize| {
        (share_start(t, ranges, threads)..share_start(t + 1, ranges, threads))
            .any(|r| starts[r] <= d && d < starts[r + 1])
    };
    let buffer = layout.buffer_starts();
    let block_of_entry = |e: usize| (0..blocks).find(|&b| buffer[b] <= e && e < buffer[b + 1]);
    let computes = |t: usize, b: usize| {
        share_start(t, blocks, threads) <= b && b < share_start(t + 1, blocks, threads)
    };
    let per_block = layout.block_pairs();
    (0..threads)
        .map(|t| {
            let mut bodies = BTreeSet::new();
            for (q, p) in sim.neighbors.pairs.iter().enumerate() {
                if computes(t, q / per_block) {
                    for d in [p.i, p.j] {
                        if !integrates(t, d as usize) {
                            bodies.insert(d);
                        }
                    }
                }
            }
            let mut entries = BTreeSet::new();
            for d in (0..n).filter(|&d| integrates(t, d)) {
                for &e in layout.entries(d) {
                    let b = block_of_entry(e as usize).expect("every entry is in a block");
                    if !computes(t, b) {
                        entries.insert(e);
                    }
                }
            }
            (bodies, entries)
        })
        .collect()
}

/// Pairs whose first disk `i` is integrated by another thread than the one that computes them.
fn first_disks_across(sim: &dem_sim::SimState, starts: &[usize], threads: usize) -> usize {
    let layout = layout(sim);
    let (ranges, blocks) = (starts.len() - 1, layout.blocks());
    let thread_of_range = |r: usize| {
        (0..threads)
            .find(|&t| r < share_start(t + 1, ranges, threads))
            .unwrap_or(threads - 1)
    };
    let thread_of_block = |b: usize| {
        (0..threads)
            .find(|&t| b < share_start(t + 1, blocks, threads))
            .unwrap_or(threads - 1)
    };
    let per_block = layout.block_pairs();
    sim.neighbors
        .pairs
        .iter()
        .enumerate()
        .filter(|(q, p)| {
            let r = starts.partition_point(|&s| s <= p.i as usize) - 1;
            thread_of_range(r) != thread_of_block(q / per_block)
        })
        .count()
}

#[test]
fn a_share_plan_lists_exactly_the_reads_across_threads() {
    let sim = tiled_state();
    let n = sim.particles.len();
    let (list, layout) = (&sim.neighbors, layout(&sim));
    let starts = disk_range_starts(n, Some(layout));
    for threads in [2, 3] {
        let plan = SharePlan::new(list.builds, &list.pairs, n, layout, &starts, threads);
        assert!(plan.fits(list.builds, list.pairs.len(), n, threads, 16));
        assert!(!plan.fits(list.builds + 1, list.pairs.len(), n, threads, 16));
        let expected = reads_across(&sim, &starts, threads);
        let (mut bodies, mut entries) = (0, 0);
        for (t, (b, e)) in expected.iter().enumerate() {
            let listed_bodies: BTreeSet<u32> = plan.foreign_bodies(t).iter().copied().collect();
            let listed_entries: BTreeSet<u32> = plan.foreign_entries(t).iter().copied().collect();
            assert_eq!(&listed_bodies, b, "bodies of thread {t} of {threads}");
            assert_eq!(&listed_entries, e, "entries of thread {t} of {threads}");
            assert_eq!(
                listed_bodies.len(),
                plan.foreign_bodies(t).len(),
                "no repeats"
            );
            (bodies, entries) = (bodies + b.len(), entries + e.len());
        }
        // a periodic packing cut into strips has pairs across every cut
        assert!(bodies > 0 && entries > 0, "{threads} threads");
        // the ranges follow the blocks: the first disk of a pair is integrated by the thread
        // that computes the pair, but near a cut (the up to 7 disks the rounding of a range's
        // start moves, and the disk that two blocks share)
        let i_across = first_disks_across(&sim, &starts, threads);
        let most_pairs_of_a_disk = (0..n)
            .map(|d| {
                sim.neighbors
                    .pairs
                    .iter()
                    .filter(|p| p.i as usize == d)
                    .count()
            })
            .max()
            .unwrap_or(0);
        let cuts = threads - 1;
        eprintln!(
            "{threads} threads, {n} disks: {bodies} bodies, {entries} entries across; first \
             disks across: {i_across} ({} with ranges of {KICK_CHUNK} disks)",
            first_disks_across(&sim, &disk_range_starts(n, None), threads)
        );
        assert!(
            i_across <= cuts * 8 * most_pairs_of_a_disk,
            "{threads} threads: {i_across} pairs whose first disk another thread integrates"
        );
        assert!(plan.foreign_bodies(threads).is_empty());
        // per block: the foreign bodies of its own pairs, and together the thread's
        let per_block = layout.block_pairs();
        let thread_of = |parts: usize, k: usize| {
            (0..threads)
                .find(|&t| k < share_start(t + 1, parts, threads))
                .unwrap_or(threads - 1)
        };
        let ranges = starts.len() - 1;
        let range_of = |d: usize| starts.partition_point(|&s| s <= d) - 1;
        let mut union = vec![BTreeSet::new(); threads];
        for b in 0..layout.blocks() {
            let t = thread_of(layout.blocks(), b);
            let foreign: BTreeSet<u32> = sim.neighbors.pairs[b * per_block..]
                .iter()
                .take(per_block)
                .flat_map(|p| [p.i, p.j])
                .filter(|&d| thread_of(ranges, range_of(d as usize)) != t)
                .collect();
            let listed = plan.block_foreign_bodies(b);
            assert_eq!(listed.len(), foreign.len(), "block {b}: no repeats");
            assert_eq!(
                listed.iter().copied().collect::<BTreeSet<u32>>(),
                foreign,
                "block {b} of {threads} threads"
            );
            union[t].extend(foreign);
        }
        for (t, u) in union.iter().enumerate() {
            assert_eq!(u, &expected[t].0, "thread {t}: the blocks' lists together");
        }
        assert!(plan.block_foreign_bodies(layout.blocks()).is_empty());
        // ranges with a disk whose sums another thread's block writes
        let buffer = layout.buffer_starts();
        let across = (0..ranges)
            .filter(|&r| {
                (starts[r]..starts[r + 1]).any(|d| {
                    layout.entries(d).iter().any(|&e| {
                        let b = (0..layout.blocks())
                            .find(|&b| buffer[b] <= e as usize && (e as usize) < buffer[b + 1])
                            .expect("every entry is in a block");
                        thread_of(layout.blocks(), b) != thread_of(ranges, r)
                    })
                })
            })
            .count();
        assert_eq!(plan.ranges_across(), (across, ranges), "{threads} threads");
        assert!(across > 0);
    }
    let alone = SharePlan::new(list.builds, &list.pairs, n, layout, &starts, 1);
    assert!(alone.foreign_bodies(0).is_empty() && alone.foreign_entries(0).is_empty());
    assert!(alone.block_foreign_bodies(0).is_empty());
    assert_eq!(alone.ranges_across(), (0, 0));
}
