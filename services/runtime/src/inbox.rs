//! Receiving side of the tick protocol: messages of one topic kept by tick
//! until the stage has all inputs of a tick (docs/pipeline.md, "tick
//! protocol").

use std::collections::BTreeMap;

use ipc_types::{DONE_READY, DONE_STOP, TickDone};
use transport::{Endpoint, Message, Subscriber, TransportError, Waitable};

/// One received message, copied out of shared memory (so that the
/// subscriber's borrowed-sample limit never holds back the publisher).
#[derive(Debug)]
pub struct Item<T> {
    /// The message.
    pub msg: Box<T>,
    /// When it was taken from the transport (`CLOCK_MONOTONIC` ns).
    pub received_ns: u64,
}

/// The messages of one topic, by tick.
pub struct Inbox<T: Message> {
    sub: Subscriber<T>,
    pending: BTreeMap<u64, Vec<Item<T>>>,
    /// Messages of a tick the stage had already finished (dropped, counted;
    /// kept in `held` when `keep_late` is set).
    pub late: u64,
    keep_late: bool,
    held: Vec<Item<T>>,
}

impl<T: Message> core::fmt::Debug for Inbox<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Inbox")
            .field("sub", &self.sub)
            .field("pending_ticks", &self.pending.len())
            .field("late", &self.late)
            .finish()
    }
}

impl<T: Message> Inbox<T> {
    /// Subscribes to `name` (limits from the table).
    pub fn open(ep: &Endpoint, name: &str) -> Result<Inbox<T>, TransportError> {
        Ok(Inbox {
            sub: crate::topics::open::<T>(ep, name)?.subscriber()?,
            pending: BTreeMap::new(),
            late: 0,
            keep_late: false,
            held: Vec::new(),
        })
    }

    /// Keep late messages (still counted in `late`) for
    /// [`Inbox::take_late`] instead of dropping them.
    pub fn keep_late(&mut self, on: bool) {
        self.keep_late = on;
    }

    /// The late messages kept since the last call (arrival order).
    pub fn take_late(&mut self) -> Vec<Item<T>> {
        std::mem::take(&mut self.held)
    }

    /// For a [`transport::Waiter`].
    pub fn waitable(&self) -> &dyn Waitable {
        &self.sub
    }

    /// The subscriber (its counters: rejections, gaps).
    pub fn subscriber(&self) -> &Subscriber<T> {
        &self.sub
    }

    /// Moves every queued valid message into the inbox; a message of a tick
    /// below `next_tick` (already finished) is counted in `late` and
    /// dropped. Returns the number of messages moved.
    pub fn drain(&mut self, next_tick: u64) -> Result<usize, TransportError> {
        let mut n = 0;
        loop {
            let mut msg: Box<T> = bytemuck::zeroed_box();
            let Some(received_ns) = self.sub.receive_into(&mut msg)? else {
                return Ok(n);
            };
            let tick = msg.header().tick;
            if tick < next_tick {
                self.late += 1;
                if self.keep_late {
                    self.held.push(Item { msg, received_ns });
                }
                continue;
            }
            self.pending
                .entry(tick)
                .or_default()
                .push(Item { msg, received_ns });
            n += 1;
        }
    }

    /// Takes the messages of `tick` (arrival order), dropping older ones
    /// (counted as late).
    pub fn take(&mut self, tick: u64) -> Vec<Item<T>> {
        let older: Vec<u64> = self.pending.range(..tick).map(|(k, _)| *k).collect();
        for k in older {
            if let Some(v) = self.pending.remove(&k) {
                self.late += v.len() as u64;
                if self.keep_late {
                    self.held.extend(v);
                }
            }
        }
        self.pending.remove(&tick).unwrap_or_default()
    }

    /// The first message held for `tick`.
    pub fn peek(&self, tick: u64) -> Option<&T> {
        self.pending
            .get(&tick)
            .and_then(|v| v.first())
            .map(|i| &*i.msg)
    }

    /// Number of messages held for `tick`.
    pub fn count(&self, tick: u64) -> usize {
        self.pending.get(&tick).map_or(0, Vec::len)
    }

    /// The lowest tick held.
    pub fn first_tick(&self) -> Option<u64> {
        self.pending.keys().next().copied()
    }

    /// The latest receive time among the messages of `tick`.
    pub fn last_received(&self, tick: u64) -> u64 {
        self.pending
            .get(&tick)
            .and_then(|v| v.iter().map(|i| i.received_ns).max())
            .unwrap_or(0)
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

    /// For a [`transport::Waiter`].
    pub fn waitable(&self) -> &dyn Waitable {
        self.inner.waitable()
    }

    /// The subscriber.
    pub fn subscriber(&self) -> &Subscriber<TickDone> {
        self.inner.subscriber()
    }

    /// Drains the topic (see [`Inbox::drain`]); readiness markers dropped.
    pub fn drain(&mut self, next_tick: u64) -> Result<(), TransportError> {
        self.inner.drain(0)?;
        let ticks: Vec<u64> = self.inner.pending.keys().copied().collect();
        for t in ticks {
            if let Some(v) = self.inner.pending.get_mut(&t) {
                v.retain(|i| {
                    if i.msg.flags & DONE_STOP != 0 {
                        self.stop = true;
                    }
                    i.msg.flags & (DONE_READY | DONE_STOP) == 0
                });
                if v.is_empty() {
                    self.inner.pending.remove(&t);
                } else if t < next_tick {
                    self.inner.late += v.len() as u64;
                    self.inner.pending.remove(&t);
                }
            }
        }
        Ok(())
    }

    /// The marker of `tick`, if received.
    pub fn get(&self, tick: u64) -> Option<&TickDone> {
        self.inner
            .pending
            .get(&tick)
            .and_then(|v| v.first())
            .map(|i| &*i.msg)
    }

    /// When the marker of `tick` was received.
    pub fn received_ns(&self, tick: u64) -> u64 {
        self.inner.last_received(tick)
    }

    /// Forgets markers up to and including `tick`.
    pub fn consume(&mut self, tick: u64) {
        let _ = self.inner.take(tick);
        self.inner.late = 0;
    }

    /// The lowest tick with a marker.
    pub fn first_tick(&self) -> Option<u64> {
        self.inner.first_tick()
    }
}
