//! The iceoryx2 transport layer of the v2xfuse multi-process pipeline
//! (docs/model.md §8): every stage process talks to the others only through this
//! crate, so that service sizing, isolation and cleanup are decided in one
//! place.
//!
//! Module map:
//! - [`run`]: per-run isolation. A [`RunConfig`] (prefix + root directory)
//!   yields the iceoryx2 [`iceoryx2::config::Config`] of the run, built in
//!   code (never read from a config file in the working directory), so every
//!   file of a run carries its prefix and can be found and removed.
//! - [`limits`]: [`ServiceLimits`], the explicit QoS every service is created
//!   or opened with (iceoryx2: the first creator's QoS wins), and
//!   [`topic_limits`], the one table of sizes per ipc-types topic.
//! - [`message`]: the [`Message`] trait (an ipc-types payload with a
//!   [`ipc_types::FrameHeader`]), implemented for every ipc-types message.
//! - [`endpoint`]: [`Endpoint`] (one iceoryx2 node of a process) and the one
//!   helper through which every service is opened ([`Endpoint::service`]):
//!   a publish-subscribe service paired with an event service of the same
//!   name for wake-ups.
//! - [`port`]: [`Publisher`] (loan, write in place, sequence, stamp, send,
//!   notify for a waking publisher) and [`Subscriber`] (receive in place,
//!   validate, count rejections and sequence gaps).
//! - [`wait`]: [`Waiter`], a WaitSet that sleeps until one of several
//!   subscribers has data or a timeout/deadline passes (no busy polling;
//!   tools and the launcher).
//! - [`wake`]: one wake-up service per stage process ([`WakeListener`],
//!   [`WakeNotifier`]): data go out without notification, a producer wakes
//!   each consumer once per tick after its completion marker.
//! - [`cleanup`]: dead-node cleanup (processes killed with -9), removal of a
//!   run's resources, and the list of a run's remaining files.
//! - [`clock`]: [`now_ns`], `CLOCK_MONOTONIC` in nanoseconds, for header
//!   stamps (the runtime's clock; stage logic never reads a clock).
//!
//! Ports are not `Send` (iceoryx2 `ipc::Service`): create an [`Endpoint`] and
//! its ports on the thread that uses them.

pub mod cleanup;
pub mod clock;
pub mod endpoint;
pub mod error;
pub mod limits;
pub mod message;
pub mod port;
pub mod run;
pub mod wait;
pub mod wake;

pub use cleanup::{
    CleanupReport, StaleReport, cleanup_dead_nodes, cleanup_stale_runs, remaining_files, remove_run,
};
pub use clock::now_ns;
pub use endpoint::{Endpoint, Service, Termination};
pub use error::TransportError;
pub use limits::{ServiceLimits, service_limits, topic_limits, wake_limits};
pub use message::Message;
pub use port::{Loan, Publisher, Received, Subscriber, SubscriberStats, in_iceoryx2_loan, loans};
pub use run::{RunConfig, unique_prefix};
pub use wait::{ReadySet, WaitOutcome, Waitable, Waiter};
pub use wake::{WakeListener, WakeNotifier, WakeService};
