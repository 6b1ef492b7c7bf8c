//! Typed ports. [`Publisher`]: loan a sample in shared memory, zero its
//! fixed part ([`Message::FIXED_BYTES`]), let the caller write the message
//! in place, set `header.sequence` and the stage's `publish_ns`, send, and
//! (for a waking publisher) notify. [`Subscriber`]: receive, validate at the
//! boundary, count rejections and sequence gaps, hand out the valid payload
//! in place in shared memory ([`Received`]); nothing is copied out.
//!
//! This is the one module of the workspace with `unsafe` code: the
//! `assume_init` of a loan (see [`Publisher::publish_with`]).
#![allow(unsafe_code)]

use core::cell::Cell;
use core::ops::Deref;
use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::ipc;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use ipc_types::{Stage, ValidationError};

use crate::clock::now_ns;
use crate::error::TransportError;
use crate::message::Message;

thread_local! {
    /// True while this thread is inside iceoryx2's loan call.
    static IN_LOAN: Cell<bool> = const { Cell::new(false) };
}

/// Samples loaned by every publisher of this process so far.
static LOANS: AtomicU64 = AtomicU64::new(0);

/// True while the calling thread is inside iceoryx2's `loan_uninit`: a
/// counting allocator attributes what is allocated then to the transport
/// library (iceoryx2 0.10 allocates one reference-counted shared state of a
/// few words per loaned sample, `SampleMutUninit::new`, freed when the
/// sample is sent; it offers no way to pool it). A plain thread-local read,
/// so a global allocator may call it.
pub fn in_iceoryx2_loan() -> bool {
    IN_LOAN.get()
}

/// Samples loaned by every publisher of this process so far.
pub fn loans() -> u64 {
    LOANS.load(Ordering::Relaxed)
}

/// Marks the thread as inside the loan call until dropped (also on unwind).
struct LoanScope;

impl LoanScope {
    fn enter() -> LoanScope {
        IN_LOAN.set(true);
        LoanScope
    }
}

impl Drop for LoanScope {
    fn drop(&mut self) {
        IN_LOAN.set(false);
    }
}

/// Sends messages `T` on one topic. Not `Send` (iceoryx2 ports).
pub struct Publisher<T: Message> {
    service: String,
    publisher: IoxPublisher<ipc::Service, T, ()>,
    notifier: Option<Notifier<ipc::Service>>,
    stage: Option<Stage>,
    next_sequence: u64,
}

impl<T: Message> core::fmt::Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Publisher")
            .field("service", &self.service)
            .field("type", &T::NAME)
            .field("next_sequence", &self.next_sequence)
            .field("wakes", &self.notifier.is_some())
            .finish()
    }
}

impl<T: Message> Publisher<T> {
    pub(crate) fn new(
        service: String,
        publisher: IoxPublisher<ipc::Service, T, ()>,
        notifier: Option<Notifier<ipc::Service>>,
        stage: Option<Stage>,
    ) -> Self {
        Publisher {
            service,
            publisher,
            notifier,
            stage,
            next_sequence: 0,
        }
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// The sequence number the next message will carry (the first is 0).
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence
    }

    /// Loans a sample, zeroes its fixed part (header, counts and scalar
    /// fields: the bytes before its first capacity array,
    /// [`Message::FIXED_BYTES`]), calls `fill` to write the message in place
    /// (no serialisation, no copy), then sets `header.sequence` to this
    /// publisher's counter and, if the publisher has a stage, that stage's
    /// `publish_ns` stamp, sends it and, for a waking publisher
    /// ([`crate::Service::publisher`]), notifies the paired event service.
    /// Returns the sequence number used.
    ///
    /// `fill` must set the header (e.g. `FrameHeader::new`), or the
    /// receivers reject it (version 0), and every array entry below the
    /// counts it sets. Entries above the counts hold whatever an earlier
    /// sample of this service left there: every reader (validation, the
    /// accessors `tracks()`, `objects()`, ...) stops at the count, so they
    /// never influence a result.
    pub fn publish_with(&mut self, fill: impl FnOnce(&mut T)) -> Result<u64, TransportError> {
        let mut loan = self.loan()?;
        fill(&mut loan);
        loan.send()
    }

    /// A loaned sample with its fixed part zeroed, to write in place and
    /// [`Loan::send`] later (e.g. a frame computed ahead of its scheduled
    /// time); dropping it unsent returns it. See [`Publisher::publish_with`].
    pub fn loan(&mut self) -> Result<Loan<'_, T>, TransportError> {
        let scope = LoanScope::enter();
        let uninit = self.publisher.loan_uninit();
        drop(scope);
        let uninit = uninit.map_err(|e| TransportError::Publish {
            service: self.service.clone(),
            step: "loaning",
            detail: e.to_string(),
        })?;
        LOANS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: `T` is `bytemuck::Pod` (the `Message` bound): every bit
        // pattern is a valid `T`, it has no padding, no pointers and no
        // drop glue. The chunk lies in the publisher's data segment, a POSIX
        // shared-memory object mapped by iceoryx2, so its bytes are always
        // initialised: zero-filled by the kernel when the segment was
        // created, later the bytes of an earlier sample of this service.
        // iceoryx2 returns `MaybeUninit` because it cannot know that for an
        // arbitrary payload type. Zeroing every message whole instead
        // would write about 6 MB per tick of the pipeline (some
        // 240 messages, most of them TrackLists and CPMs holding a few
        // dozen of their 256 entries) for nothing a reader looks at
        // (docs/transport.md, "zero-copy").
        let mut sample = unsafe { uninit.assume_init() };
        bytemuck::bytes_of_mut(sample.payload_mut())[..T::FIXED_BYTES].fill(0);
        Ok(Loan {
            sample,
            publisher: self,
        })
    }

    /// Publishes a copy of `message` (a tool or benchmark that holds the
    /// message elsewhere; the stage processes write in place with
    /// [`Publisher::publish_with`]): one copy of the whole message straight
    /// into shared memory.
    pub fn publish_copy(&mut self, message: &T) -> Result<u64, TransportError> {
        self.publish_with(|m| *m = *message)
    }
}

/// A sample loaned from a [`Publisher`], dereferencing to the message in
/// shared memory; [`Loan::send`] publishes it.
pub struct Loan<'a, T: Message> {
    sample: SampleMut<ipc::Service, T, ()>,
    publisher: &'a mut Publisher<T>,
}

impl<T: Message> Loan<'_, T> {
    /// Sets `header.sequence` and the publisher's stage `publish_ns`
    /// stamp, sends, and notifies for a waking publisher. Returns the
    /// sequence number used.
    pub fn send(mut self) -> Result<u64, TransportError> {
        let p = self.publisher;
        let sequence = p.next_sequence;
        let header = self.sample.payload_mut().header_mut();
        header.sequence = sequence;
        if let Some(stage) = p.stage {
            header.stamp_mut(stage).publish_ns = now_ns();
        }
        let err = |step: &'static str, detail: String| TransportError::Publish {
            service: p.service.clone(),
            step,
            detail,
        };
        self.sample
            .send()
            .map_err(|e| err("sending", e.to_string()))?;
        p.next_sequence += 1;
        if let Some(n) = &p.notifier {
            n.notify().map_err(|e| err("notifying", e.to_string()))?;
        }
        Ok(sequence)
    }
}

impl<T: Message> Deref for Loan<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> core::ops::DerefMut for Loan<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        self.sample.payload_mut()
    }
}

impl<T: Message> core::fmt::Debug for Loan<'_, T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Loan")
            .field("service", &self.publisher.service)
            .field("tick", &self.header().tick)
            .finish()
    }
}

/// What a subscriber has seen so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SubscriberStats {
    /// Samples taken from the transport (valid or not).
    pub received: u64,
    /// Samples that failed [`ipc_types::Validate::validate`] (skipped).
    pub rejected: u64,
    /// The last validation failure.
    pub last_rejection: Option<ValidationError>,
    /// Samples missing between two consecutive samples of one publisher
    /// (`header.sequence` jumped): lost, or overwritten in a full buffer.
    pub gaps: u64,
    /// Samples whose sequence was not above the previous one of their
    /// publisher (duplicates or reordering; never expected).
    pub out_of_order: u64,
    /// Sum over publishers of the first sequence number seen: samples
    /// published before this subscriber got the first one (late join).
    pub missed_before_first: u64,
    /// Distinct publishers seen.
    pub publishers: u64,
}

/// A valid received message, borrowed from shared memory (the sample is
/// returned to the publisher when this is dropped). Dereferences to `T`.
pub struct Received<T: Message> {
    sample: Sample<ipc::Service, T, ()>,
    received_ns: u64,
}

impl<T: Message> Received<T> {
    /// `CLOCK_MONOTONIC` ns at which the sample was taken from the transport
    /// (for the receiving stage's `receive_ns` stamp).
    pub fn received_ns(&self) -> u64 {
        self.received_ns
    }
}

impl<T: Message> Deref for Received<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> core::fmt::Debug for Received<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Received")
            .field("type", &T::NAME)
            .field("sequence", &self.header().sequence)
            .field("tick", &self.header().tick)
            .field("received_ns", &self.received_ns)
            .finish()
    }
}

/// Receives messages `T` from one topic. Not `Send` (iceoryx2 ports).
pub struct Subscriber<T: Message> {
    service: String,
    subscriber: IoxSubscriber<ipc::Service, T, ()>,
    pub(crate) listener: Option<Listener<ipc::Service>>,
    stats: SubscriberStats,
    last_sequence: Vec<(UniquePublisherId, u64)>,
}

impl<T: Message> core::fmt::Debug for Subscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &self.service)
            .field("type", &T::NAME)
            .field("stats", &self.stats)
            .finish()
    }
}

impl<T: Message> Subscriber<T> {
    pub(crate) fn new(
        service: String,
        subscriber: IoxSubscriber<ipc::Service, T, ()>,
        listener: Option<Listener<ipc::Service>>,
        max_publishers: usize,
    ) -> Self {
        Subscriber {
            service,
            subscriber,
            listener,
            stats: SubscriberStats::default(),
            // Sized once: a publisher appearing later allocates nothing.
            last_sequence: Vec::with_capacity(max_publishers),
        }
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Counters so far.
    pub fn stats(&self) -> &SubscriberStats {
        &self.stats
    }

    /// True if a sample is waiting (valid or not).
    pub fn has_pending(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(|e| TransportError::Receive {
                service: self.service.clone(),
                detail: e.to_string(),
            })
    }

    /// The next valid message, or `None` if none is waiting. Invalid samples
    /// are counted in [`SubscriberStats::rejected`] (with the last error) and
    /// skipped; sequence numbers are tracked per publisher.
    pub fn receive(&mut self) -> Result<Option<Received<T>>, TransportError> {
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|e| TransportError::Receive {
                    service: self.service.clone(),
                    detail: e.to_string(),
                })?;
            let Some(sample) = sample else {
                return Ok(None);
            };
            let received_ns = now_ns();
            self.stats.received += 1;
            let sequence = sample.payload().header().sequence;
            self.track_sequence(sample.origin(), sequence);
            match sample.payload().validate() {
                Ok(()) => {
                    return Ok(Some(Received {
                        sample,
                        received_ns,
                    }));
                }
                Err(e) => {
                    self.stats.rejected += 1;
                    self.stats.last_rejection = Some(e);
                }
            }
        }
    }

    /// Sleeps until this subscriber has a sample queued or `timeout` passes,
    /// on its own listener (no WaitSet; for a stage with one input). Returns
    /// `true` if a sample is queued. Same race-free order as
    /// [`crate::Waiter::wait`].
    pub fn wait(&self, timeout: core::time::Duration) -> Result<bool, TransportError> {
        let listener = self.wake_listener()?;
        let deadline =
            now_ns().saturating_add(u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX));
        loop {
            if self.has_pending()? {
                self.drain_notifications()?;
                return Ok(true);
            }
            let now = now_ns();
            if now >= deadline {
                return Ok(false);
            }
            listener
                .timed_wait(|_| {}, core::time::Duration::from_nanos(deadline - now))
                .map_err(|e| TransportError::Wait {
                    detail: e.to_string(),
                })?;
        }
    }

    /// Discards pending wake-up notifications (the [`crate::Waiter`] does
    /// this; needed only when waiting on the listener by other means).
    pub fn drain_notifications(&self) -> Result<u64, TransportError> {
        self.wake_listener()?
            .try_wait(|_| {})
            .map_err(|e| TransportError::Wait {
                detail: e.to_string(),
            })
    }

    /// The paired listener, or an error for a subscriber made without one
    /// ([`crate::Service::quiet_subscriber`]).
    pub(crate) fn wake_listener(&self) -> Result<&Listener<ipc::Service>, TransportError> {
        self.listener.as_ref().ok_or_else(|| TransportError::Wait {
            detail: format!(
                "subscriber of {} has no listener (quiet subscriber)",
                self.service
            ),
        })
    }

    fn track_sequence(&mut self, origin: UniquePublisherId, sequence: u64) {
        match self.last_sequence.iter_mut().find(|(o, _)| *o == origin) {
            None => {
                self.last_sequence.push((origin, sequence));
                self.stats.publishers += 1;
                self.stats.missed_before_first += sequence;
            }
            Some((_, last)) => {
                if sequence > *last {
                    self.stats.gaps += sequence - *last - 1;
                    *last = sequence;
                } else {
                    self.stats.out_of_order += 1;
                }
            }
        }
    }
}
