//! Small pieces every v2xfuse stage shares, kept out of `ipc-types` (which
//! holds messages only):
//! - [`rng`]: the seeding scheme that makes every random draw reproducible
//!   and independent of process layout, sharding and scenario order;
//! - [`atomic`]: atomic file writes (temporary file + rename);
//! - [`reuse`]: keeping the allocation of per-tick vectors of references.

pub mod atomic;
pub mod reuse;
pub mod rng;
