//! The runtime of the v2xfuse stage processes (docs/model.md §8, issue 7): what
//! every stage's `main.rs` shares, so that each stays a thin wiring of its
//! stage step.
//!
//! Module map:
//! - [`args`]: the common command line ([`StageArgs`]), the [`Clock`], and
//!   [`stage_main`], the `main` of every stage process (common plus the
//!   stage's own arguments, exit status).
//! - [`config`]: the full effective configuration (TOML written by the
//!   launcher) from which each stage deserialises only its sections
//!   ([`FullConfig`]).
//! - [`gather`]: [`TickGate`], the gathering of one tick's inputs (markers
//!   first, stale ticks dropped, real-time deadlines) shared by the channel,
//!   fusion and eval processes.
//! - [`topics`]: the service name of every topic of a run and
//!   [`topics::Topology`], which the launcher uses to pre-create them all.
//! - [`inbox`]: [`Inbox`], the messages of one topic by tick, held in place
//!   in shared memory, with late inputs counted; [`DoneInbox`] for the
//!   per-tick completion markers.
//! - [`latency`]: HdrHistogram recording of processing time, input-to-output
//!   and since-tick latency, written as HdrHistogram V2 files.
//! - [`alloc`]: the counting allocator of the stage binaries.
//! - [`clock`]: precise absolute sleeps on `CLOCK_MONOTONIC`
//!   (`clock_nanosleep(TIMER_ABSTIME)`, 1 ns timer slack, optional final
//!   spin) for the real-time clock.
//! - [`deploy`]: the deployment-rehearsal knobs of a process (CPU affinity,
//!   `SCHED_FIFO`, `mlockall`), applied at start and reported.
//! - [`stage`]: [`StageRuntime`], the per-process harness: endpoint, wake-ups,
//!   stop requests, readiness and completion markers, deadlines, counters,
//!   the files written at the end.
//!
//! This crate depends on no stage crate (the stage binaries depend on it),
//! so stage-specific configuration is read by each `main.rs`.

pub mod alloc;
pub mod args;
pub mod clock;
pub mod config;
pub mod deploy;
pub mod fusion_process;
pub mod gather;
pub mod inbox;
pub mod latency;
pub mod stage;
pub mod topics;

pub use args::{Clock, Fault, FaultKind, NoArgs, StageArgs, stage_main};
pub use config::FullConfig;
pub use gather::{Admitted, TickGate};
pub use inbox::{DoneInbox, Inbox, Input, Item};
pub use latency::{LatencyRecorder, Metric};
pub use stage::{ALLOC_WARMUP_TICKS, InputStats, StageRuntime, StageStats, publish_used, stamp};
