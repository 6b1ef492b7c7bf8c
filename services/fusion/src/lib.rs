//! The fusion stage of v2xfuse (docs/model.md §5): memoryless track-to-track
//! fusion of onboard sensor lists and received CPMs into one fused object
//! list, and the same fusion of a CAV's own sensors into the object list its
//! CPM carries (§4.1, content `fused`).
//!
//! Module map:
//! - [`config`]: [`FusionConfig`] (TOML section `[fusion]`) and the named
//!   variants as serde enums; it depends on no algorithm;
//! - [`stage`]: [`Fusion`], the stage: intake (validation, alignment
//!   §5.1, canonical ordering), association driving (self-report removal,
//!   calls into association and fusion), output in the ipc-types messages;
//! - [`gate`]: the gate (Euclidean / Mahalanobis / 4-D Mahalanobis) and
//!   the candidate-pair sweep along x;
//! - [`assoc`]: the [`Associator`] trait, its algorithms (`greedy`,
//!   `hungarian`, `auction`, `greedy-consistent`) and [`assoc::build`] from
//!   [`config::Association`];
//! - [`fuser`]: the [`Fuser`] trait, its rules (`ci`, `ci-full-trace`,
//!   `ci-det`, `fast-ci`, `weighted-average`, `split-ci`) and
//!   [`fuser::build`] from [`config::FuserKind`];
//! - [`linalg`]: 4x4 symmetric matrix helpers;
//! - [`json`]: the JSON frame format of `v2xfuse fuse`;
//! - `testing` (feature `testing`, and the crate's tests): the plain
//!   reference implementations and the all-pairs baseline, for the
//!   equivalence tests and the benchmarks.
//!
//! Canonical order: before association every track is ordered by its
//! source key (kind, source id, sub-source) and track id, and every
//! algorithm is a deterministic function of that order, so results do not
//! depend on the order in which lists or tracks are given. Output clusters
//! come in the order of their first member in canonical order.
//!
//! **Architecture invariant**: fusion never sees ground-truth identities;
//! truth labels are only mapped through member references afterwards.

// Index loops over 4x4 arrays read like the formulas they implement.
#![allow(clippy::needless_range_loop)]

pub mod assoc;
pub mod config;
pub mod error;
pub mod fuser;
pub mod gate;
pub mod json;
pub mod linalg;
pub mod pipeline;
pub mod stage;
#[cfg(any(test, feature = "testing"))]
pub mod testing;

pub use assoc::Associator;
pub use config::FusionConfig;
pub use error::FusionError;
pub use fuser::Fuser;
pub use stage::{
    CAM_SUB_SOURCE, ClusterMembers, EgoInput, EgoTrack, FuseResult, FusedCluster, Fusion, InputRef,
    Reasons, Source, SourceTrack,
};

#[cfg(test)]
mod tests;
