//! Where the force pass adds up the forces of its pair blocks.
//!
//! The pair list is cut into [`FORCE_BLOCKS`] contiguous blocks of equal length, a number fixed
//! independently of the thread count, so that a machine whose cores run at different speeds
//! can hand more blocks to the faster one. Each block adds the forces of its pairs, in pair
//! order, into a buffer of its own that holds one entry for every disk the block touches (and
//! only those: a block of a spatially ordered packing touches little more than its own disks).
//! Each disk then adds its entries, in block order. The arithmetic depends on the pair list
//! alone, never on which thread ran which block: results are bit-identical for any number of
//! threads.
//!
//! [`ForceBlocks`] is that layout for one pair list: the entry of each pair's two disks in its
//! block's buffer, where each block's buffer starts in one flat buffer, and the entries of every
//! disk.

use crate::forces::Accumulated;
use crate::neighbors::Pair;

/// Default number of blocks of the force pass (fewer when the list has fewer pairs). The count
/// is part of the arithmetic (each disk adds its blocks' sums in block order), so a state keeps
/// its own ([`crate::neighbors::NeighborList::force_blocks_count`]); results never depend on the
/// number of threads. The default is the count the committed fixtures and the tests tuned on
/// their specimens were made with; [`BALANCED_FORCE_BLOCKS`] lets two threads of unequal speed
/// share the pass better.
pub const FORCE_BLOCKS: usize = 2;

/// A block count that lets two or three threads balance the force pass when their cores run
/// at different speeds (measured in BENCHMARKS.md), at no measurable cost on one thread.
pub const BALANCED_FORCE_BLOCKS: usize = 16;

/// The largest block count a state accepts.
pub const MAX_FORCE_BLOCKS: usize = 4096;

/// The block count of lists saved before the count was kept: the one they were computed with.
pub const LEGACY_FORCE_BLOCKS: usize = 2;

/// The layout of the per-block force sums of one pair list (see the module documentation).
#[derive(Debug, Clone)]
pub struct ForceBlocks {
    /// Pairs per block (the last block may be shorter); 0 for an empty list.
    block_pairs: usize,
    /// Block count asked for (the list may have fewer blocks).
    count: usize,
    /// Length of the pair list this layout was made for.
    pairs: usize,
    /// Number of disks this layout was made for.
    disks: usize,
    /// Per pair: the entries, in its block's buffer, of its disks `[i, j]`.
    slots: Vec<[u32; 2]>,
    /// Start of each block's buffer in the flat buffer, and its end (blocks + 1 values).
    buffer_start: Vec<usize>,
    /// Per disk `k`: its entries are `entries[disk_start[k]..disk_start[k + 1]]`.
    disk_start: Vec<usize>,
    /// Flat-buffer entries of every disk, each disk's in block order.
    entries: Vec<u32>,
    /// `i` of each block's first pair.
    first_disks: Vec<u32>,
}

impl ForceBlocks {
    /// The layout of `pairs` (sorted as a [`crate::neighbors::NeighborList`] keeps them) over
    /// `disks` disks in `count` blocks of equal length (at least 1; fewer blocks when there
    /// are fewer pairs).
    pub fn new(pairs: &[Pair], disks: usize, count: usize) -> Self {
        let count = count.max(1);
        let block_pairs = pairs.len().div_ceil(count);
        let mut slots = Vec::with_capacity(pairs.len());
        let mut buffer_start = vec![0];
        // the disk of every flat entry, block after block, ascending within a block
        let mut owner: Vec<u32> = Vec::new();
        // per disk: the last block that touched it and its entry there
        let mut seen = vec![(usize::MAX, 0u32); disks];
        for (b, block) in pairs.chunks(block_pairs.max(1)).enumerate() {
            let first = owner.len();
            for p in block {
                for d in [p.i, p.j] {
                    if seen[d as usize].0 != b {
                        seen[d as usize].0 = b;
                        owner.push(d);
                    }
                }
            }
            owner[first..].sort_unstable();
            for (e, &d) in owner[first..].iter().enumerate() {
                seen[d as usize].1 = e as u32;
            }
            slots.extend(
                block
                    .iter()
                    .map(|p| [seen[p.i as usize].1, seen[p.j as usize].1]),
            );
            buffer_start.push(owner.len());
        }
        let mut disk_start = vec![0usize; disks + 1];
        for &d in &owner {
            disk_start[d as usize + 1] += 1;
        }
        for k in 0..disks {
            disk_start[k + 1] += disk_start[k];
        }
        let mut fill = disk_start.clone();
        let mut entries = vec![0u32; owner.len()];
        for (e, &d) in owner.iter().enumerate() {
            entries[fill[d as usize]] = e as u32;
            fill[d as usize] += 1;
        }
        let first_disks = pairs.chunks(block_pairs.max(1)).map(|b| b[0].i).collect();
        ForceBlocks {
            first_disks,
            block_pairs,
            count,
            pairs: pairs.len(),
            disks,
            slots,
            buffer_start,
            disk_start,
            entries,
        }
    }

    /// Whether this layout was made for a list of `pairs` pairs over `disks` disks, in
    /// `count` blocks.
    pub fn fits(&self, pairs: usize, disks: usize, count: usize) -> bool {
        self.pairs == pairs && self.disks == disks && self.count == count.max(1)
    }

    /// Number of blocks (0 for an empty list).
    pub fn blocks(&self) -> usize {
        self.buffer_start.len() - 1
    }

    /// Pairs per block (the last block may be shorter).
    pub fn block_pairs(&self) -> usize {
        self.block_pairs
    }

    /// Entries of the flat buffer: every block's buffer, one after the other.
    pub fn buffer_len(&self) -> usize {
        self.buffer_start.last().copied().unwrap_or(0)
    }

    /// The flat buffer cut into the blocks' buffers, in block order.
    pub fn split<'b, T>(&self, mut flat: &'b mut [T]) -> Vec<&'b mut [T]> {
        let mut out = Vec::with_capacity(self.blocks());
        for w in self.buffer_start.windows(2) {
            let (head, rest) = flat.split_at_mut(w[1] - w[0]);
            out.push(head);
            flat = rest;
        }
        out
    }

    /// Where each block's buffer starts in the flat buffer, then the flat buffer's length
    /// (blocks + 1 values, ascending).
    pub fn buffer_starts(&self) -> &[usize] {
        &self.buffer_start
    }

    /// The block whose buffer holds flat-buffer entry `e` (an entry of [`ForceBlocks::entries`]
    /// or [`ForceBlocks::slots`]).
    pub fn block_of_entry(&self, e: u32) -> usize {
        self.buffer_start.partition_point(|&s| s <= e as usize) - 1
    }

    /// The disks of every block's first pair, `i` of pairs `0, B, 2B, ...` (`B` the pairs per
    /// block): block `b`'s pairs have their first disk `i` in
    /// `first_disks()[b]..=first_disks()[b + 1]` (the list is sorted by `i`).
    pub fn first_disks(&self) -> &[u32] {
        &self.first_disks
    }

    /// Per pair: the entries of its disks `[i, j]` in its block's buffer.
    pub fn slots(&self) -> &[[u32; 2]] {
        &self.slots
    }

    /// The flat-buffer entries of disk `k`, in block order.
    #[inline]
    pub fn entries(&self, k: usize) -> &[u32] {
        &self.entries[self.disk_start[k]..self.disk_start[k + 1]]
    }

    /// Disk `k`'s net sums from the blocks' buffers `sums` (the flat buffer): its first entry
    /// as it is, then the others added in block order (zero for a disk no pair touches). This
    /// order is part of the arithmetic: every pass that combines the forces uses it.
    #[inline(always)]
    pub fn disk_sum(&self, sums: &[Accumulated], k: usize) -> Accumulated {
        let mut entries = self.entries(k).iter();
        let Some(&first) = entries.next() else {
            return Accumulated::default();
        };
        let mut sum = sums[first as usize];
        for &e in entries {
            let a = &sums[e as usize];
            sum.force += a.force;
            sum.ft_sum += a.ft_sum;
        }
        sum
    }
}

/// A [`ForceBlocks`] kept next to the pair list it was derived from. Not part of the list's
/// value: it is never saved, and two lists compare equal whatever their caches hold.
#[derive(Debug, Clone, Default)]
pub struct CachedForceBlocks(pub Option<ForceBlocks>);

impl PartialEq for CachedForceBlocks {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(i: u32, j: u32) -> Pair {
        Pair { i, j, n1: 0, n2: 0 }
    }

    /// Adds `value(p)` to both disks of every pair through the layout, then per disk in
    /// block order, and compares with adding straight into per-disk sums block by block.
    fn sums_agree(pairs: &[Pair], disks: usize) {
        let layout = ForceBlocks::new(pairs, disks, BALANCED_FORCE_BLOCKS);
        let value = |k: usize| (k as f64 + 1.0).sqrt();
        let mut flat = vec![0.0; layout.buffer_len()];
        let mut direct = vec![vec![0.0; disks]; layout.blocks()];
        {
            let mut bufs = layout.split(&mut flat);
            for (k, p) in pairs.iter().enumerate() {
                let b = k / layout.block_pairs();
                let [si, sj] = layout.slots()[k];
                bufs[b][si as usize] += value(k);
                bufs[b][sj as usize] -= value(k);
                direct[b][p.i as usize] += value(k);
                direct[b][p.j as usize] -= value(k);
            }
        }
        for d in 0..disks {
            let via: f64 = layout.entries(d).iter().map(|&e| flat[e as usize]).sum();
            let want: f64 = direct
                .iter()
                .map(|b| b[d])
                .filter(|x| *x != 0.0)
                .sum::<f64>();
            assert_eq!(via.to_bits(), want.to_bits(), "disk {d}");
        }
    }

    #[test]
    fn every_pair_reaches_the_entries_of_its_disks_in_block_order() {
        // a chain, a star and a random-looking list, each over more blocks than threads
        let chain: Vec<Pair> = (0..200).map(|k| pair(k, k + 1)).collect();
        sums_agree(&chain, 201);
        let star: Vec<Pair> = (1..100).map(|k| pair(0, k)).collect();
        sums_agree(&star, 100);
        let mut mixed: Vec<Pair> = (0..500u32)
            .map(|k| {
                let i = (k * 37) % 97;
                pair(i, i + 1 + (k * 53) % 200)
            })
            .collect();
        mixed.sort();
        mixed.dedup();
        sums_agree(&mixed, 300);
        // one block per pair, and a single block
        for count in [1, 2, 7, 1000] {
            let layout = ForceBlocks::new(&chain, 201, count);
            assert_eq!(layout.blocks(), count.min(chain.len()));
        }
    }

    #[test]
    fn a_block_holds_one_entry_per_disk_it_touches() {
        let pairs: Vec<Pair> = (0..64).map(|k| pair(k, k + 1)).collect();
        let layout = ForceBlocks::new(&pairs, 65, BALANCED_FORCE_BLOCKS);
        assert_eq!(layout.blocks(), 16);
        assert_eq!(layout.block_pairs(), 4);
        // 4 pairs of a chain touch 5 disks; neighbouring blocks share one
        assert_eq!(layout.buffer_len(), 16 * 5);
        assert_eq!(layout.entries(0).len(), 1);
        assert_eq!(layout.entries(4).len(), 2);
        assert!(layout.fits(64, 65, 16));
        assert!(!layout.fits(63, 65, 16));
        assert!(!layout.fits(64, 65, 2));
        let two = ForceBlocks::new(&pairs, 65, 2);
        assert_eq!((two.blocks(), two.buffer_len()), (2, 66));
    }

    #[test]
    fn an_empty_list_has_no_blocks() {
        let layout = ForceBlocks::new(&[], 3, FORCE_BLOCKS);
        assert_eq!(layout.blocks(), 0);
        assert_eq!(layout.buffer_len(), 0);
        assert!(layout.entries(2).is_empty());
        assert!(layout.fits(0, 3, FORCE_BLOCKS));
        assert!(!layout.fits(0, 4, FORCE_BLOCKS));
    }
}
