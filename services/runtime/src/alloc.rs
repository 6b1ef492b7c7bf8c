//! Allocation counting for the stage processes (issue 16: the steady-state
//! tick loops allocate nothing). Each stage binary installs the counting
//! allocator (`stats_alloc`'s instrumented system allocator: the system
//! allocator plus a few relaxed atomic counters):
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: stage_runtime::alloc::CountingAllocator = &stage_runtime::alloc::INSTRUMENTED_SYSTEM;
//! ```
//!
//! and the runtime reports the allocations of its steady state in
//! `stats/<process>.json` ([`crate::StageStats::steady_allocations`]).

pub use stats_alloc::INSTRUMENTED_SYSTEM;

/// The type of the global allocator a stage binary installs.
pub type CountingAllocator = &'static stats_alloc::StatsAlloc<std::alloc::System>;

/// Allocations plus reallocations so far (process-wide; 0 if the counting
/// allocator is not installed).
pub fn allocations() -> u64 {
    let s = INSTRUMENTED_SYSTEM.stats();
    (s.allocations + s.reallocations) as u64
}

/// True if this process counts its allocations (the counting allocator is
/// its global allocator): an allocation made here shows in the count.
pub fn counting() -> bool {
    let before = allocations();
    let probe = std::hint::black_box(Box::new(0u64));
    drop(probe);
    allocations() > before
}
