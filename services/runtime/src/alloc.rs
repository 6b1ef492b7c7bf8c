//! Allocation counting for the stage processes (issue 16: the steady-state
//! tick loops allocate nothing). Each stage binary installs the counting
//! allocator, the system allocator plus two relaxed atomic counters:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;
//! ```
//!
//! and the runtime reports the allocations of its steady state in
//! `stats/<process>.json` ([`crate::StageStats::steady_allocations`]).
//!
//! What is allocated while the thread is inside iceoryx2's loan call
//! ([`transport::in_iceoryx2_loan`]) is counted apart
//! ([`loan_allocations`]): iceoryx2 0.10 allocates one small
//! reference-counted state per loaned sample and offers no way to pool it,
//! so the process's own code (runtime, transport wrapper, stage step) is
//! held to zero and the library's share is reported next to the number of
//! loans. (`stats_alloc`, used by the library crates' own allocation
//! tests, counts every allocation alike: this attribution is why the stage
//! processes have their own few lines.)
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static LOAN_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting allocations and reallocations.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAllocator;

fn count() {
    let counter = if transport::in_iceoryx2_loan() {
        &LOAN_ALLOCATIONS
    } else {
        &ALLOCATIONS
    };
    counter.fetch_add(1, Ordering::Relaxed);
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds the
// `GlobalAlloc` contract; counting touches only atomics and a
// const-initialised thread-local `Cell<bool>` (no allocation, no lazy
// initialisation, no destructor), so it cannot re-enter the allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations plus reallocations so far outside iceoryx2's loan call
/// (process-wide; 0 if the counting allocator is not installed).
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Allocations made inside iceoryx2's loan call so far.
pub fn loan_allocations() -> u64 {
    LOAN_ALLOCATIONS.load(Ordering::Relaxed)
}

/// True if this process counts its allocations (the counting allocator is
/// its global allocator): an allocation made here shows in the count.
pub fn counting() -> bool {
    let before = allocations();
    let probe = std::hint::black_box(Box::new(0u64));
    drop(probe);
    allocations() > before
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static TEST_ALLOC: CountingAllocator = CountingAllocator;

    #[test]
    fn counts_this_threads_allocations() {
        assert!(counting());
        let before = allocations();
        let v = std::hint::black_box(vec![1u8; 100]);
        let mut w = std::hint::black_box(Vec::<u64>::with_capacity(1));
        w.extend([1, 2, 3]); // a reallocation
        drop((v, w));
        // Other test threads may allocate too: at least ours.
        assert!(allocations() >= before + 2);
    }
}
