//! A global allocator that asks Linux for transparent huge pages (2 MiB) under large arrays.
//!
//! A packing of tens of thousands of disks streams tens of MiB through every step: the pair
//! list, the tangential histories, the bodies, the force sums. On 4 KiB pages that is
//! thousands of pages, more than the core's TLB holds, so the step pays page walks (costly
//! under a hypervisor) on top of its cache misses. Most Linux systems hand out huge pages only
//! to memory that asks for them (`/sys/kernel/mm/transparent_hugepage/enabled` = `madvise`).
//! [`HugePages`] asks: every allocation of [`LARGE_ALLOCATION`] bytes or more gets whole huge
//! pages, aligned to one and advised `MADV_HUGEPAGE` before they are first touched; smaller
//! ones go to the system allocator unchanged. Where the kernel refuses (or on other systems)
//! the advice is ignored and the memory is ordinary memory: nothing but the speed depends on
//! it. The price is the slack of rounding up: at most half of a large block, and no more than
//! 2 MiB per block.
//!
//! Install it in a binary with
//! `#[global_allocator] static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;`.
//! Where the memory lies changes no arithmetic: results are the same bits with or without it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, Ordering};

/// Size of a huge page (bytes).
pub const HUGE_PAGE: usize = 2 << 20;

/// Size from which an allocation is placed on huge pages (bytes): its block is then a whole
/// number of huge pages, so at most half of it is slack.
pub const LARGE_ALLOCATION: usize = HUGE_PAGE / 2;

/// The system allocator, with allocations of [`LARGE_ALLOCATION`] bytes or more rounded up to
/// whole huge pages, aligned to them and advised to be backed by them (see the module
/// documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct HugePages;

/// Whether large allocations are advised (see [`set_advice`]).
static ADVICE: AtomicBool = AtomicBool::new(true);

/// Turns the huge-page advice for allocations made from now on on or off (on by default), so
/// that a benchmark can compare the two in one binary. Large allocations stay rounded up and
/// aligned to huge pages either way; blocks already advised keep their advice.
pub fn set_advice(on: bool) {
    ADVICE.store(on, Ordering::Relaxed);
}

/// Whether large allocations made now are advised to use huge pages ([`set_advice`]).
pub fn advice() -> bool {
    ADVICE.load(Ordering::Relaxed)
}

/// The layout asked of the system allocator for a request of `size` bytes aligned to `align`:
/// for a large one, whole huge pages aligned to a huge page; otherwise the request itself.
/// `None` if the rounded size would overflow (the request then goes as it is).
#[inline]
fn large_layout(size: usize, align: usize) -> Option<Layout> {
    if size < LARGE_ALLOCATION || align > HUGE_PAGE {
        return None;
    }
    let pages = size.checked_add(HUGE_PAGE - 1)? / HUGE_PAGE;
    Layout::from_size_align(pages.checked_mul(HUGE_PAGE)?, HUGE_PAGE).ok()
}

/// Advises the kernel to back the `layout.size()` bytes from `ptr` (whole huge pages) with
/// huge pages; ignores its refusal.
#[inline]
fn advise(ptr: *mut u8, layout: Layout) {
    #[cfg(target_os = "linux")]
    if !ptr.is_null() && advice() {
        // SAFETY: `ptr..ptr + layout.size()` is a block this allocator owns; the advice changes
        // how it is backed, never its contents, and its failure is harmless.
        unsafe {
            libc::madvise(ptr.cast(), layout.size(), libc::MADV_HUGEPAGE);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (ptr, layout);
}

// SAFETY: every request goes to `System`, as it is or as whole huge pages aligned to one (at
// least the caller's size and alignment); `dealloc` and `realloc` hand back the layout the
// block was allocated with, since `large_layout` depends on the size and alignment alone.
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        match large_layout(layout.size(), layout.align()) {
            Some(large) => {
                // SAFETY: `large` has a non-zero size.
                let ptr = unsafe { System.alloc(large) };
                advise(ptr, large);
                ptr
            }
            // SAFETY: the caller's layout, of non-zero size.
            None => unsafe { System.alloc(layout) },
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        match large_layout(layout.size(), layout.align()) {
            Some(large) => {
                // advised before the zeroing touches it, so that the zeroing faults in huge
                // pages
                // SAFETY: `large` has a non-zero size.
                let ptr = unsafe { System.alloc(large) };
                if !ptr.is_null() {
                    advise(ptr, large);
                    // SAFETY: `ptr` holds at least `layout.size()` bytes.
                    unsafe { std::ptr::write_bytes(ptr, 0, layout.size()) };
                }
                ptr
            }
            // SAFETY: the caller's layout, of non-zero size.
            None => unsafe { System.alloc_zeroed(layout) },
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let system = large_layout(layout.size(), layout.align()).unwrap_or(layout);
        // SAFETY: `ptr` was allocated by `System` with `system`.
        unsafe { System.dealloc(ptr, system) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = large_layout(layout.size(), layout.align());
        let new = large_layout(new_size, layout.align());
        match (old, new) {
            // SAFETY: small before and after: the system's own block and layout.
            (None, None) => unsafe { System.realloc(ptr, layout, new_size) },
            // the same whole huge pages hold the new size: the block stays where it is
            (Some(a), Some(b)) if a == b => ptr,
            _ => {
                // SAFETY: the caller guarantees `new_size` with `layout.align()` is a valid
                // layout of non-zero size.
                let new_layout =
                    unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
                // SAFETY: as above.
                let moved = unsafe { self.alloc(new_layout) };
                if !moved.is_null() {
                    // SAFETY: both blocks hold at least the smaller size and do not overlap;
                    // the old block was allocated by this allocator with `layout`.
                    unsafe {
                        std::ptr::copy_nonoverlapping(ptr, moved, layout.size().min(new_size));
                        self.dealloc(ptr, layout);
                    }
                }
                moved
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_blocks_are_aligned_to_huge_pages_and_small_ones_keep_their_alignment() {
        let a = HugePages;
        for (size, align) in [
            (LARGE_ALLOCATION, 8),
            (HUGE_PAGE, 8),
            (3 * HUGE_PAGE + 5, 64),
            (LARGE_ALLOCATION - 8, 8),
            (100, 8),
            (4096, 4096),
        ] {
            let layout = Layout::from_size_align(size, align).expect("layout");
            // SAFETY: non-zero size; freed below with the same layout.
            let p = unsafe { a.alloc(layout) };
            assert!(!p.is_null());
            assert!((p as usize).is_multiple_of(align), "{size} bytes at {p:p}");
            if size >= LARGE_ALLOCATION {
                assert!(
                    (p as usize).is_multiple_of(HUGE_PAGE),
                    "{size} bytes at {p:p}"
                );
            }
            // SAFETY: allocated above with `layout`.
            unsafe { a.dealloc(p, layout) };
        }
    }

    #[test]
    fn zeroed_large_blocks_are_zero_and_growth_across_the_threshold_keeps_the_contents() {
        let a = HugePages;
        let layout = Layout::from_size_align(HUGE_PAGE + 24, 8).expect("layout");
        // SAFETY: non-zero size.
        let p = unsafe { a.alloc_zeroed(layout) };
        assert!(!p.is_null());
        // SAFETY: `p` holds `layout.size()` bytes.
        let bytes = unsafe { std::slice::from_raw_parts(p, layout.size()) };
        assert!(bytes.iter().all(|&b| b == 0));
        // SAFETY: allocated above with `layout`.
        unsafe { a.dealloc(p, layout) };

        // small -> large -> small, the contents kept each time
        let small = Layout::from_size_align(1000, 8).expect("layout");
        // SAFETY: non-zero size; each realloc hands over the block it returned.
        unsafe {
            let p = a.alloc(small);
            assert!(!p.is_null());
            for k in 0..1000 {
                *p.add(k) = (k % 251) as u8;
            }
            let big = a.realloc(p, small, 3 * HUGE_PAGE);
            assert!(!big.is_null() && (big as usize).is_multiple_of(HUGE_PAGE));
            for k in 0..1000 {
                assert_eq!(*big.add(k), (k % 251) as u8);
            }
            *big.add(3 * HUGE_PAGE - 1) = 7;
            let big_layout = Layout::from_size_align(3 * HUGE_PAGE, 8).expect("layout");
            let back = a.realloc(big, big_layout, 500);
            assert!(!back.is_null());
            for k in 0..500 {
                assert_eq!(*back.add(k), (k % 251) as u8);
            }
            a.dealloc(back, Layout::from_size_align(500, 8).expect("layout"));
        }

        // growth inside the same whole huge pages keeps the block where it is; beyond, it moves
        let layout = Layout::from_size_align(LARGE_ALLOCATION + 100, 8).expect("layout");
        // SAFETY: non-zero sizes; each realloc hands over the block it returned.
        unsafe {
            let p = a.alloc(layout);
            assert!(!p.is_null());
            *p.add(LARGE_ALLOCATION) = 42;
            let same = a.realloc(p, layout, HUGE_PAGE);
            assert_eq!(same, p, "grown within its huge page");
            *same.add(HUGE_PAGE - 1) = 9;
            let grown = Layout::from_size_align(HUGE_PAGE, 8).expect("layout");
            let moved = a.realloc(same, grown, HUGE_PAGE + 1);
            assert!(!moved.is_null() && (moved as usize).is_multiple_of(HUGE_PAGE));
            assert_eq!(
                (*moved.add(LARGE_ALLOCATION), *moved.add(HUGE_PAGE - 1)),
                (42, 9)
            );
            a.dealloc(
                moved,
                Layout::from_size_align(HUGE_PAGE + 1, 8).expect("layout"),
            );
        }
    }

    #[test]
    fn large_blocks_are_advised_where_the_kernel_has_huge_pages() {
        // the kernel marks an advised mapping `hg` in its flags (/proc/self/smaps)
        if !std::path::Path::new("/sys/kernel/mm/transparent_hugepage/enabled").exists() {
            eprintln!("no transparent huge pages on this system: nothing to check");
            return;
        }
        let a = HugePages;
        // a block of less than one huge page is advised too (its whole huge page)
        let layout = Layout::from_size_align(LARGE_ALLOCATION + 4096, 8).expect("layout");
        // SAFETY: non-zero size; freed below with the same layout.
        let p = unsafe { a.alloc(layout) } as usize;
        assert!(p != 0);
        let smaps = std::fs::read_to_string("/proc/self/smaps").expect("reading /proc/self/smaps");
        // SAFETY: allocated above with `layout`.
        unsafe { a.dealloc(p as *mut u8, layout) };
        let mut inside = false;
        let mut flags = None;
        for line in smaps.lines() {
            if let Some((range, _)) = line.split_once(' ')
                && let Some((lo, hi)) = range.split_once('-')
                && let (Ok(lo), Ok(hi)) =
                    (usize::from_str_radix(lo, 16), usize::from_str_radix(hi, 16))
            {
                inside = lo <= p && p < hi;
            } else if inside && let Some(f) = line.strip_prefix("VmFlags:") {
                flags = Some(f.to_string());
            }
        }
        let flags = flags.expect("the block's mapping in /proc/self/smaps");
        assert!(
            flags.split_whitespace().any(|f| f == "hg"),
            "the block's mapping is not advised for huge pages: VmFlags{flags}"
        );
    }
}
