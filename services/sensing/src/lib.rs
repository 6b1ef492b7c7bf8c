//! The sensing stage of v2xfuse (docs/model.md §2-§3): onboard sensors of every
//! perceiving vehicle (the ego and every CAV) with occlusion, distance-
//! dependent noise and one constant-velocity Kalman filter per sensor per
//! object, producing one `TrackList` per sensor per tick.
//!
//! Per tick the stage is two calls:
//! 1. [`Visibility::compute`] — which vehicles each sensor detects
//!    ([`visibility`]: rules `center`, `corner`, `fraction:F` behind the
//!    [`visibility::VisibilityRule`] trait, occluders looked up in a
//!    [`visibility::Scene`] sorted along the road). It does not depend on
//!    the noise model, so the study's noise levels reuse one result.
//! 2. [`SensingShard::step`] — noise ([`noise`], keyed draws, common random
//!    numbers) and tracking ([`tracking`]) for the perceivers of one shard
//!    ([`ShardSpec`]: `id % count == index`), returning [`SensorOutput`]s:
//!    the list in `ipc_types` form plus its truth labels (the evaluation
//!    side channel; fusion must only ever see `list`).
//!
//! [`config`] holds [`SensingConfig`] (TOML section `[sensing]`), [`report`]
//! the ego visibility statistics behind `v2xfuse sense`. No global state, no
//! clock: everything a tick needs is passed in. The `testing` feature adds
//! `testing`, the baselines the benchmark and the tests compare against.

pub mod config;
pub mod error;
pub mod geometry;
pub mod noise;
pub mod pipeline;
pub mod report;
pub mod shard;
pub mod synth;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
pub mod tracking;
pub mod visibility;

#[cfg(test)]
mod tests;

pub use config::{FilterMotion, NoiseModel, SensingConfig, VisibilityRuleKind};
pub use error::{ConfigError, SensingError};
pub use shard::{SensingShard, SensorOutput, ShardSpec, all_perceivers};
pub use visibility::{Visibility, VisibilityEngine};
