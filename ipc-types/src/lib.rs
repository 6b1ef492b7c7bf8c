//! Fixed-layout messages exchanged by the v2xfuse stages, and their service names.
//!
//! Every message is `#[repr(C)]`, [`bytemuck::Pod`] (no implicit padding, any bit
//! pattern is a value) and iceoryx2 [`ZeroCopySend`] with an explicit, versioned
//! type name, so two processes built from different crates agree on it and a
//! publisher can write a message in place in shared memory.
//!
//! The same types travel over crossbeam channels in the in-process pipeline, so
//! the in-process and multi-process runs exchange byte-identical data.
//!
//! Module map:
//! - [`header`]: the [`FrameHeader`] every message starts with (tick, times,
//!   source, per-stage timestamps);
//! - [`messages`]: the payloads ([`GroundTruthFrame`], [`TrackList`], [`Cpm`],
//!   [`FusedList`], [`TruthLabels`], [`GnssFixes`], [`LinkReport`], [`TickDone`]);
//! - [`validate`]: the boundary checks, one `validate()` per message, returning a
//!   typed [`ValidationError`];
//! - [`services`]: service names under a per-run prefix.
//!
//! Floating point values are `f64`: positions reach 5000 m while covariance
//! floors are 1e-4 m², which `f32` (7 significant digits) would blur; the cost is
//! a larger payload (under 128 KiB per message except the fused list, 305 KiB
//! with the capacities of version 2).
//!
//! **Architecture invariant**: this crate depends on nothing but bytemuck and
//! iceoryx2, and holds no logic beyond layout and validation.

pub mod header;
pub mod messages;
pub mod services;
pub mod validate;

pub use header::{FrameHeader, SourceKind, Stage, StageStamp};
pub use messages::*;
pub use validate::{Validate, ValidationError};

/// Version of the message layout. Bumped on every layout change; a receiver
/// rejects a message with another version ([`ValidationError::Version`]).
///
/// Version 2: [`MAX_VEHICLES`] 512 -> 1024, [`MAX_CLUSTERS`] 512 -> 1024,
/// [`MAX_MEMBERS`] 2048 -> 8192 (issue 19: 120 veh/km on the 5 km road).
pub const PROTOCOL_VERSION: u32 = 2;

/// Maximum vehicles in one ground-truth frame.
///
/// The study's road holds 60 veh/km x 5 km = 300 vehicles; SUMO windows hold
/// 250-360 (SUMO.md). The readings of issue 19 compare densities up to
/// 120 veh/km on the same 5 km road (600 vehicles); 1024 covers them with
/// 70 % margin (up to 204 veh/km on 5 km) and stays a power of two. The
/// built-in world refuses a configuration whose road would hold more
/// (`world.density_veh_per_km` x `world.road_length_m`), before a run starts.
pub const MAX_VEHICLES: usize = 1024;

/// Maximum tracks in one track list or objects in one CPM.
///
/// A 200 m sensor on 4 lanes covers 1.6 lane-km: 24 vehicles at the study's
/// density, about 100 at a standstill jam (7 m per vehicle and lane, partly
/// occluded). 256 covers a jam with margin and lets one CPM carry a CAV's
/// fused view of the whole range.
pub const MAX_TRACKS: usize = 256;

/// Maximum fused objects (clusters) in one fused list.
///
/// The ego fuses its onboard lists and every CPM received: every object
/// that a CAV within `study.perceiver_radius_m` (1200 m) sees, so objects
/// within about 1400 m of the ego: 168 vehicles at the study's density,
/// 336 at the 120 veh/km of issue 19's readings, plus ghosts (high noise).
/// 1024 matches [`MAX_VEHICLES`] (version 2; 512 before).
pub const MAX_CLUSTERS: usize = 1024;

/// Maximum member references (source, track) over all clusters of one fused
/// list: one per input track. 5 onboard lists + ~70 CPMs of ~15 objects
/// give about 1100 tracks per frame at the study's density; at 120 veh/km
/// (issue 19) about 140 CPMs of ~20 objects exceeded the former 2048.
/// 8192 (version 2) leaves room for that load at high noise.
pub const MAX_MEMBERS: usize = 8192;

/// Maximum number of stages that stamp a header ([`Stage`] indexes it).
pub const MAX_STAGES: usize = 8;

/// Tick period of the whole pipeline in nanoseconds (10 Hz, docs/model.md §1).
pub const TICK_NS: u64 = 100_000_000;

/// Tick period in seconds (10 Hz, docs/model.md §1).
pub const TICK_S: f64 = 0.1;
