//! A counting global allocator, armed per thread: the instrument behind every
//! "allocates nothing" test and the benchmark's per-cycle heap figures. Each test binary
//! installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: tdc_tests::counting::Counting = tdc_tests::counting::Counting;
//! ```
//!
//! Counting is per thread because tests run in parallel and each end of a transport
//! runs on its own thread: only the armed thread's own heap calls are its business.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Forwards to the system allocator and counts the calls of armed threads.
#[derive(Debug)]
pub struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
}

fn note(alloc: bool, free: bool) {
    if ARMED.with(Cell::get) {
        if alloc {
            ALLOCS.with(|n| n.set(n.get() + 1));
        }
        if free {
            FREES.with(|n| n.set(n.get() + 1));
        }
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; counting touches
// only const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(true, false);
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(false, true);
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(true, true);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Zeroes this thread's counters and starts counting.
pub fn arm() {
    ALLOCS.with(|n| n.set(0));
    FREES.with(|n| n.set(0));
    ARMED.with(|a| a.set(true));
}

/// Stops counting; (allocations, frees) since [`arm`].
pub fn disarm() -> (u64, u64) {
    ARMED.with(|a| a.set(false));
    (ALLOCS.with(Cell::get), FREES.with(Cell::get))
}

/// Heap calls (allocations plus frees) this thread makes inside `f`.
pub fn count<R>(f: impl FnOnce() -> R) -> (u64, R) {
    arm();
    let r = f();
    let (a, f) = disarm();
    (a + f, r)
}
