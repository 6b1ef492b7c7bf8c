//! Small pieces every v2xfuse stage shares, kept out of `ipc-types` (which
//! holds messages only):
//! - [`rng`]: the seeding scheme that makes every random draw reproducible
//!   and independent of process layout, sharding and scenario order;
//! - [`atomic`]: atomic file writes (temporary file + rename);
//! - [`reuse`]: keeping the allocation of per-tick vectors of references;
//! - [`scenario`]: the scenarios of docs/model.md §6 ([`scenario::Scenario`]);
//! - [`union_find`]: disjoint sets over slice indices (fusion, evaluation).

pub mod atomic;
pub mod reuse;
pub mod rng;
pub mod scenario;
pub mod union_find;
