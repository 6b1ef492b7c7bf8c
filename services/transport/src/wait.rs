//! [`Waiter`]: sleeps (epoll, through an iceoryx2 WaitSet) until one of
//! several subscribers has a sample or a timeout/deadline passes. No busy
//! polling: the thread is blocked in the kernel until a publisher's notifier
//! fires the paired event. For tools and the launcher (a WaitSet allocates
//! on every wake-up); the stage processes sleep on one [`crate::WakeListener`]
//! each instead (docs/transport.md, "wake-ups").
//!
//! Race-free order: a wait first checks for samples already queued (their
//! notification may have been consumed earlier) and returns at once if any;
//! otherwise it attaches the listeners and sleeps; on wake-up it drains the
//! notifications and reports which subscribers have samples. A notification
//! without a sample (consumed earlier) makes it sleep again until the
//! deadline, so a caller only ever sees [`WaitOutcome::Ready`] with data.

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{CallbackProgression, SignalHandlingMode, WaitSet, WaitSetBuilder, ipc};
use iceoryx2::waitset::WaitSetRunResult;

use crate::clock::now_ns;
use crate::error::TransportError;
use crate::message::Message;
use crate::port::Subscriber;

/// Something a [`Waiter`] can sleep on (a [`Subscriber`] of any type).
pub trait Waitable {
    /// The listener of the paired event service (an error for a quiet
    /// subscriber, which has none).
    #[doc(hidden)]
    fn wake_listener(&self) -> Result<&Listener<ipc::Service>, TransportError>;
    /// True if a sample is queued.
    fn pending(&self) -> Result<bool, TransportError>;
}

impl<T: Message> Waitable for Subscriber<T> {
    fn wake_listener(&self) -> Result<&Listener<ipc::Service>, TransportError> {
        Subscriber::wake_listener(self)
    }
    fn pending(&self) -> Result<bool, TransportError> {
        self.has_pending()
    }
}

/// Which of the waited-on subscribers (by index in the slice passed to
/// [`Waiter::wait`]) have samples queued. At most 64.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadySet(u64);

impl ReadySet {
    /// True if subscriber `index` has samples.
    pub fn contains(&self, index: usize) -> bool {
        index < 64 && self.0 & (1 << index) != 0
    }
    /// True if none has.
    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }
    /// Indices with samples, ascending.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        (0..64).filter(|i| self.contains(*i))
    }
}

/// Why a wait returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// These subscribers have samples queued.
    Ready(ReadySet),
    /// The timeout or deadline passed with nothing queued.
    Timeout,
    /// SIGTERM or SIGINT arrived (only if the waiter handles them).
    TerminationRequest,
}

/// A WaitSet for one thread. Not `Send`.
pub struct Waiter {
    waitset: WaitSet<ipc::Service>,
}

impl core::fmt::Debug for Waiter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Waiter").finish_non_exhaustive()
    }
}

impl Waiter {
    /// A waiter. With `handle_termination`, iceoryx2 installs SIGTERM/SIGINT
    /// handlers for the process and waits return
    /// [`WaitOutcome::TerminationRequest`] after such a signal (how a stage
    /// process learns that the launcher asks it to stop); without, signals
    /// keep their default action.
    pub fn new(handle_termination: bool) -> Result<Self, TransportError> {
        let mode = if handle_termination {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(mode)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::Wait {
                detail: e.to_string(),
            })?;
        Ok(Waiter { waitset })
    }

    /// Sleeps until one of `subs` has a sample or `timeout` passes.
    pub fn wait(
        &self,
        subs: &[&dyn Waitable],
        timeout: Duration,
    ) -> Result<WaitOutcome, TransportError> {
        let deadline =
            now_ns().saturating_add(u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX));
        self.wait_until(subs, deadline)
    }

    /// Sleeps until one of `subs` has a sample or [`crate::now_ns`] reaches
    /// `deadline_ns` (an absolute `CLOCK_MONOTONIC` time, e.g. a tick's
    /// scheduled end).
    pub fn wait_until(
        &self,
        subs: &[&dyn Waitable],
        deadline_ns: u64,
    ) -> Result<WaitOutcome, TransportError> {
        if subs.len() > 64 {
            return Err(TransportError::Wait {
                detail: format!("{} subscribers given, at most 64 supported", subs.len()),
            });
        }
        let werr = |e: &dyn std::fmt::Display| TransportError::Wait {
            detail: e.to_string(),
        };
        let mut guards = Vec::with_capacity(subs.len());
        loop {
            let ready = ready_set(subs)?;
            if !ready.is_empty() {
                drain(subs)?;
                return Ok(WaitOutcome::Ready(ready));
            }
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(WaitOutcome::Timeout);
            }
            if guards.is_empty() {
                for s in subs {
                    guards.push(
                        self.waitset
                            .attach_notification(s.wake_listener()?)
                            .map_err(|e| werr(&e))?,
                    );
                }
            }
            let result = self
                .waitset
                .wait_and_process_once_with_timeout(
                    |_| CallbackProgression::Continue,
                    Duration::from_nanos(deadline_ns - now),
                )
                .map_err(|e| werr(&e))?;
            match result {
                WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                    return Ok(WaitOutcome::TerminationRequest);
                }
                WaitSetRunResult::StopRequest | WaitSetRunResult::AllEventsHandled => {}
            }
            drain(subs)?;
        }
    }
}

fn ready_set(subs: &[&dyn Waitable]) -> Result<ReadySet, TransportError> {
    let mut bits = 0u64;
    for (i, s) in subs.iter().enumerate() {
        if s.pending()? {
            bits |= 1 << i;
        }
    }
    Ok(ReadySet(bits))
}

fn drain(subs: &[&dyn Waitable]) -> Result<(), TransportError> {
    for s in subs {
        s.wake_listener()?
            .try_wait(|_| {})
            .map_err(|e| TransportError::Wait {
                detail: e.to_string(),
            })?;
    }
    Ok(())
}
