//! Wake-ups of the stage processes: one event service per consuming
//! process (`<prefix>/wake/<process>`), one [`WakeListener`] in that process
//! and a [`WakeNotifier`] in each of its producers.
//!
//! Data samples are sent without a notification
//! ([`crate::Service::quiet_publisher`]); after the data of a tick a
//! producer publishes its completion marker and then notifies each
//! consumer's wake service once. A consumer therefore sleeps in one
//! blocking receive on one socket, is woken once per producer per tick, and
//! needs no WaitSet (which allocates on every wake-up). No wake-up is lost:
//! a notification sent while the consumer is busy stays queued in its
//! listener and ends its next wait at once; the consumer drains its inputs
//! after every wake-up, markers first (a marker's data were queued before
//! it was sent).

use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use iceoryx2::service::port_factory::event;

use crate::clock::now_ns;
use crate::error::TransportError;

/// An opened wake-up service (see [`crate::Endpoint::wake`]). Holding it
/// keeps the service alive.
pub struct WakeService {
    pub(crate) name: String,
    pub(crate) event: event::PortFactory<ipc::Service>,
}

impl core::fmt::Debug for WakeService {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeService")
            .field("name", &self.name)
            .finish()
    }
}

impl WakeService {
    /// The service name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The listener of the process this service wakes.
    pub fn listener(&self) -> Result<WakeListener, TransportError> {
        let listener =
            self.event
                .listener_builder()
                .create()
                .map_err(|e| TransportError::Port {
                    port: "listener",
                    service: self.name.clone(),
                    detail: e.to_string(),
                })?;
        Ok(WakeListener {
            name: self.name.clone(),
            listener,
        })
    }

    /// A notifier for a producer of that process.
    pub fn notifier(&self) -> Result<WakeNotifier, TransportError> {
        let notifier =
            self.event
                .notifier_builder()
                .create()
                .map_err(|e| TransportError::Port {
                    port: "notifier",
                    service: self.name.clone(),
                    detail: e.to_string(),
                })?;
        Ok(WakeNotifier {
            name: self.name.clone(),
            notifier,
        })
    }
}

/// Sleeps until a producer wakes this process. Not `Send`.
pub struct WakeListener {
    name: String,
    listener: Listener<ipc::Service>,
}

impl core::fmt::Debug for WakeListener {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeListener")
            .field("name", &self.name)
            .finish()
    }
}

impl WakeListener {
    /// Returns `true` at once if a notification is queued (consuming every
    /// queued one), else sleeps in the kernel until one arrives (`true`)
    /// or [`crate::now_ns`] reaches `deadline_ns` or a signal interrupts
    /// the sleep (`false`). Allocates
    /// nothing.
    pub fn wait_until(&self, deadline_ns: u64) -> Result<bool, TransportError> {
        let werr = |e: &dyn std::fmt::Display| TransportError::Wait {
            detail: format!("{}: {e}", self.name),
        };
        if self.listener.try_wait(|_| {}).map_err(|e| werr(&e))? > 0 {
            return Ok(true);
        }
        let now = now_ns();
        if now >= deadline_ns {
            return Ok(false);
        }
        match self
            .listener
            .timed_wait(|_| {}, Duration::from_nanos(deadline_ns - now))
        {
            Ok(n) => Ok(n > 0),
            // A signal (SIGTERM/SIGINT: a stop request the caller reads
            // next) interrupted the sleep: not a failure.
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(false),
            Err(e) => Err(werr(&e)),
        }
    }
}

/// Wakes one process. Not `Send`.
pub struct WakeNotifier {
    name: String,
    notifier: Notifier<ipc::Service>,
}

impl core::fmt::Debug for WakeNotifier {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("WakeNotifier")
            .field("name", &self.name)
            .finish()
    }
}

impl WakeNotifier {
    /// Wakes the listening process (a no-op if it has not opened its
    /// listener yet or has exited).
    pub fn notify(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| TransportError::Publish {
                service: self.name.clone(),
                step: "notifying",
                detail: e.to_string(),
            })
    }
}
