//! Receiving side of the tick protocol: the messages of one topic, kept in
//! place in shared memory until the stage has all inputs of a tick and has
//! worked on them (docs/pipeline.md, "tick protocol"). Nothing is copied
//! out of shared memory and, after the first ticks, nothing is allocated:
//! the samples wait in vectors sized once from the topic's
//! borrowed-sample limit (`transport::topic_limits`).

use hdrhistogram::Histogram;
use ipc_types::{DONE_READY, DONE_STOP, FrameHeader, TickDone};
use transport::{Endpoint, Message, Received, Subscriber, TransportError, service_limits};

use crate::latency::new_histogram;
use crate::stage::InputStats;

/// A valid received message, in place in shared memory (see
/// [`transport::Received`]): dereferences to the message; `received_ns()`
/// is when it was taken from the transport.
pub type Item<T> = Received<T>;

/// What the runtime reads of every input at the end: counters and the
/// per-hop latency (docs/pipeline.md, "latency").
pub trait Input {
    /// The counters.
    fn stats(&self) -> InputStats;
    /// Receive time minus the producer's publish stamp of every sample.
    fn hop(&self) -> &Histogram<u64>;
}

/// The latest `publish_ns` stamp of a header: the producer's (it stamps
/// last).
fn last_publish_ns(h: &FrameHeader) -> u64 {
    h.stamps.iter().map(|s| s.publish_ns).max().unwrap_or(0)
}

/// The messages of one topic, by tick, in place.
pub struct Inbox<T: Message> {
    sub: Subscriber<T>,
    /// Received, not yet taken, in arrival order.
    pending: Vec<Received<T>>,
    /// The messages of the tick taken last (held until the next
    /// [`Inbox::take`] or [`Inbox::release`]).
    current: Vec<Received<T>>,
    /// Messages of a tick the stage had already finished (dropped, counted;
    /// kept in `held` when `keep_late` is set).
    pub late: u64,
    keep_late: bool,
    held: Vec<Received<T>>,
    hop: Histogram<u64>,
}

impl<T: Message> core::fmt::Debug for Inbox<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Inbox")
            .field("sub", &self.sub)
            .field("pending", &self.pending.len())
            .field("late", &self.late)
            .finish()
    }
}

impl<T: Message> Inbox<T> {
    /// Subscribes to `name` (limits from the table) without a listener:
    /// the stage is woken by its producers' markers, not by every sample.
    pub fn open(ep: &Endpoint, name: &str) -> Result<Inbox<T>, TransportError> {
        let cap = service_limits(ep.run(), name).subscriber_max_borrowed_samples;
        Ok(Inbox {
            sub: crate::topics::open::<T>(ep, name)?.quiet_subscriber()?,
            pending: Vec::with_capacity(cap),
            current: Vec::with_capacity(cap),
            late: 0,
            keep_late: false,
            held: Vec::with_capacity(cap),
            hop: new_histogram(),
        })
    }

    /// One inbox per sensing shard `0..shards`, of the topic `name(i)`.
    pub fn open_shards(
        ep: &Endpoint,
        shards: u32,
        name: impl Fn(u32) -> String,
    ) -> Result<Vec<Inbox<T>>, TransportError> {
        (0..shards).map(|i| Inbox::open(ep, &name(i))).collect()
    }

    /// Keep late messages (still counted in `late`) for
    /// [`Inbox::take_late`] instead of dropping them.
    pub fn keep_late(&mut self, on: bool) {
        self.keep_late = on;
    }

    /// The late messages kept since the last call (arrival order).
    pub fn take_late(&mut self) -> std::vec::Drain<'_, Received<T>> {
        self.held.drain(..)
    }

    /// The subscriber (its counters: rejections, gaps).
    pub fn subscriber(&self) -> &Subscriber<T> {
        &self.sub
    }

    /// Takes every queued valid message from the transport; a message of a
    /// tick below `next_tick` (already finished) is counted in `late` and
    /// released (or kept, see [`Inbox::keep_late`]). Returns the number
    /// kept for later ticks.
    pub fn drain(&mut self, next_tick: u64) -> Result<usize, TransportError> {
        let mut n = 0;
        while let Some(r) = self.sub.receive()? {
            let published = last_publish_ns(r.header());
            if published > 0 {
                self.hop
                    .saturating_record(r.received_ns().saturating_sub(published).max(1));
            }
            if r.header().tick < next_tick {
                self.late += 1;
                if self.keep_late {
                    self.held.push(r);
                }
                continue;
            }
            self.pending.push(r);
            n += 1;
        }
        Ok(n)
    }

    /// The messages of `tick` (arrival order), held in place until the next
    /// call or [`Inbox::release`]; older ones are counted as late and
    /// released (or kept).
    pub fn take(&mut self, tick: u64) -> &[Received<T>] {
        self.current.clear();
        for r in self.pending.extract_if(.., |r| r.header().tick <= tick) {
            if r.header().tick == tick {
                self.current.push(r);
            } else {
                self.late += 1;
                if self.keep_late {
                    self.held.push(r);
                }
            }
        }
        &self.current
    }

    /// The messages taken last (see [`Inbox::take`]).
    pub fn current(&self) -> &[Received<T>] {
        &self.current
    }

    /// Returns the samples of the tick taken last to their publisher.
    pub fn release(&mut self) {
        self.current.clear();
    }

    /// The first message held for `tick`.
    pub fn peek(&self, tick: u64) -> Option<&T> {
        self.pending
            .iter()
            .find(|r| r.header().tick == tick)
            .map(|r| &**r)
    }

    /// Number of messages held for `tick`.
    pub fn count(&self, tick: u64) -> usize {
        self.pending
            .iter()
            .filter(|r| r.header().tick == tick)
            .count()
    }

    /// The lowest tick held.
    pub fn first_tick(&self) -> Option<u64> {
        self.pending.iter().map(|r| r.header().tick).min()
    }

    /// The scheduled time of the lowest tick held (0 if none, or in
    /// lockstep).
    pub fn first_scheduled_ns(&self) -> u64 {
        self.first_tick()
            .and_then(|t| self.peek(t))
            .map_or(0, |m| m.header().scheduled_ns)
    }

    /// The latest receive time among the messages of `tick`.
    pub fn last_received(&self, tick: u64) -> u64 {
        self.pending
            .iter()
            .filter(|r| r.header().tick == tick)
            .map(|r| r.received_ns())
            .max()
            .unwrap_or(0)
    }
}

impl<T: Message> Input for Inbox<T> {
    fn stats(&self) -> InputStats {
        InputStats::of(&self.sub)
    }
    fn hop(&self) -> &Histogram<u64> {
        &self.hop
    }
}

/// Completion markers of one producer (a [`TickDone`] topic): readiness
/// markers are ignored, stop markers remembered.
pub struct DoneInbox {
    inner: Inbox<TickDone>,
    /// A stop request was received.
    pub stop: bool,
}

impl core::fmt::Debug for DoneInbox {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("DoneInbox")
            .field("inner", &self.inner)
            .field("stop", &self.stop)
            .finish()
    }
}

impl DoneInbox {
    /// Subscribes to the marker topic `name`.
    pub fn open(ep: &Endpoint, name: &str) -> Result<DoneInbox, TransportError> {
        Ok(DoneInbox {
            inner: Inbox::open(ep, name)?,
            stop: false,
        })
    }

    /// The subscriber.
    pub fn subscriber(&self) -> &Subscriber<TickDone> {
        self.inner.subscriber()
    }

    /// Drains the topic (see [`Inbox::drain`]); readiness and stop markers
    /// are dropped (a stop sets [`DoneInbox::stop`]), markers of ticks
    /// below `next_tick` counted as late and dropped.
    pub fn drain(&mut self, next_tick: u64) -> Result<(), TransportError> {
        self.inner.drain(0)?;
        let mut stop = false;
        let mut late = 0;
        for m in self.inner.pending.extract_if(.., |m| {
            m.flags & (DONE_READY | DONE_STOP) != 0 || m.header.tick < next_tick
        }) {
            if m.flags & DONE_STOP != 0 {
                stop = true;
            } else if m.flags & DONE_READY == 0 {
                late += 1;
            }
        }
        self.stop |= stop;
        self.inner.late += late;
        Ok(())
    }

    /// The marker of `tick`, if received.
    pub fn get(&self, tick: u64) -> Option<&TickDone> {
        self.inner.peek(tick)
    }

    /// When the marker of `tick` was received.
    pub fn received_ns(&self, tick: u64) -> u64 {
        self.inner.last_received(tick)
    }

    /// Forgets markers up to and including `tick`.
    pub fn consume(&mut self, tick: u64) {
        self.inner.pending.retain(|m| m.header.tick > tick);
        self.inner.late = 0;
    }

    /// The lowest tick with a marker.
    pub fn first_tick(&self) -> Option<u64> {
        self.inner.first_tick()
    }
}

impl Input for DoneInbox {
    fn stats(&self) -> InputStats {
        self.inner.stats()
    }
    fn hop(&self) -> &Histogram<u64> {
        self.inner.hop()
    }
}
