//! A global allocator that asks Linux for transparent huge pages (2 MiB) under large arrays.
//!
//! A packing of tens of thousands of disks streams tens of MiB through every step: the pair
//! list, the tangential histories, the bodies, the force sums. On 4 KiB pages that is
//! thousands of pages, more than the core's TLB holds, so the step pays page walks (costly
//! under a hypervisor) on top of its cache misses. Most Linux systems hand out huge pages only
//! to memory that asks for them (`/sys/kernel/mm/transparent_hugepage/enabled` = `madvise`).
//! [`HugePages`] asks: every allocation of [`HUGE_PAGE`] bytes or more is aligned to a huge
//! page and advised `MADV_HUGEPAGE` before it is first touched; smaller ones go to the system
//! allocator unchanged. Where the kernel refuses (or on other systems) the advice is ignored
//! and the memory is ordinary memory: nothing but the speed depends on it.
//!
//! Install it in a binary with
//! `#[global_allocator] static ALLOC: dem_sim::huge_pages::HugePages = dem_sim::huge_pages::HugePages;`.
//! Where the memory lies changes no arithmetic: results are the same bits with or without it.

use std::alloc::{GlobalAlloc, Layout, System};

/// Size of a huge page, and the size from which an allocation is placed on them (bytes).
pub const HUGE_PAGE: usize = 2 << 20;

/// The system allocator, with allocations of [`HUGE_PAGE`] bytes or more aligned to huge pages
/// and advised to be backed by them (see the module documentation).
#[derive(Debug, Clone, Copy, Default)]
pub struct HugePages;

/// Whether an allocation of `size` bytes goes on huge pages.
#[inline]
fn is_large(size: usize) -> bool {
    size >= HUGE_PAGE
}

/// The layout asked of the system allocator for `layout`: aligned to a huge page if large.
#[inline]
fn system_layout(layout: Layout) -> Layout {
    if is_large(layout.size()) && layout.align() < HUGE_PAGE {
        // (a size too close to `isize::MAX` to round up to a huge page keeps its layout)
        Layout::from_size_align(layout.size(), HUGE_PAGE).unwrap_or(layout)
    } else {
        layout
    }
}

/// Advises the kernel to back `size` bytes from `ptr` with huge pages (no effect on errors).
#[inline]
fn advise(ptr: *mut u8, size: usize) {
    #[cfg(target_os = "linux")]
    if !ptr.is_null() && (ptr as usize).is_multiple_of(HUGE_PAGE) {
        // the advice covers whole huge pages inside the allocation only
        let len = size / HUGE_PAGE * HUGE_PAGE;
        if len > 0 {
            // SAFETY: `ptr..ptr + len` lies inside an allocation this process owns; the advice
            // changes how it is backed, never its contents, and its failure is harmless.
            unsafe {
                libc::madvise(ptr.cast(), len, libc::MADV_HUGEPAGE);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (ptr, size);
}

// SAFETY: every request goes to `System` with a layout at least as aligned as the caller's and
// of the same size; `dealloc` and `realloc` hand back the layout the block was allocated with
// (`system_layout` depends on the size and alignment alone).
unsafe impl GlobalAlloc for HugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let system = system_layout(layout);
        // SAFETY: `system` has the caller's non-zero size.
        let ptr = unsafe { System.alloc(system) };
        if system.align() != layout.align() {
            advise(ptr, layout.size());
        }
        ptr
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let system = system_layout(layout);
        if system.align() == layout.align() {
            // SAFETY: as in `alloc`.
            return unsafe { System.alloc_zeroed(system) };
        }
        // advised before the zeroing touches it, so that the zeroing faults in huge pages
        // SAFETY: as in `alloc`.
        let ptr = unsafe { System.alloc(system) };
        if !ptr.is_null() {
            advise(ptr, layout.size());
            // SAFETY: `ptr` holds `layout.size()` bytes.
            unsafe { std::ptr::write_bytes(ptr, 0, layout.size()) };
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `system_layout(layout)`.
        unsafe { System.dealloc(ptr, system_layout(layout)) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !is_large(layout.size()) && !is_large(new_size) {
            // SAFETY: small before and after: the system's own block and layout.
            return unsafe { System.realloc(ptr, layout, new_size) };
        }
        // SAFETY: the caller guarantees `new_size` with `layout.align()` is a valid layout.
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        // SAFETY: `new_layout` has a non-zero size (the caller's guarantee).
        let new = unsafe { self.alloc(new_layout) };
        if !new.is_null() {
            // SAFETY: both blocks hold at least the smaller size and do not overlap; the old
            // block was allocated by this allocator with `layout`.
            unsafe {
                std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size));
                self.dealloc(ptr, layout);
            }
        }
        new
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn large_blocks_are_aligned_to_huge_pages_and_small_ones_keep_their_alignment() {
        let a = HugePages;
        for (size, align) in [
            (HUGE_PAGE, 8),
            (3 * HUGE_PAGE + 5, 64),
            (100, 8),
            (4096, 4096),
        ] {
            let layout = Layout::from_size_align(size, align).expect("layout");
            // SAFETY: non-zero size; freed below with the same layout.
            let p = unsafe { a.alloc(layout) };
            assert!(!p.is_null());
            assert!((p as usize).is_multiple_of(align), "{size} bytes at {p:p}");
            if size >= HUGE_PAGE {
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
    }

    #[test]
    fn large_blocks_are_advised_where_the_kernel_has_huge_pages() {
        // the kernel marks an advised mapping `hg` in its flags (/proc/self/smaps)
        if !std::path::Path::new("/sys/kernel/mm/transparent_hugepage/enabled").exists() {
            eprintln!("no transparent huge pages on this system: nothing to check");
            return;
        }
        let a = HugePages;
        let layout = Layout::from_size_align(4 * HUGE_PAGE, 8).expect("layout");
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
