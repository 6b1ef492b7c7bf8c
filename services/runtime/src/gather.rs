//! Gathering one tick's inputs (docs/pipeline.md, "tick protocol"): the
//! one loop every consuming stage process (channel, fusion, eval) runs.
//!
//! A [`TickGate`] holds the completion-marker topics of a stage's
//! producers. [`TickGate::wait`] sleeps until a producer wakes the process
//! (or the real-time deadline of the oldest pending tick passes), then
//! drains the markers first and the stage's data topics after them (a
//! marker's data were queued before it was sent, so draining the data
//! after the markers never misses any); markers and data of ticks already
//! finished are counted as late and dropped. [`TickGate::admit`] decides
//! whether a tick can be worked on now: every marker has arrived, or, in
//! real time, its deadline has passed (the tick is then incomplete). An
//! admitted tick's markers are consumed (copies stay readable through
//! [`TickGate::marker`]) and the next tick expected moves past it.
//!
//! ```text
//! while gate.wait(&mut rt, inbox.first_scheduled_ns(), |next| data.drain(next))? {
//!     while let Some(tick) = inbox.first_tick() {
//!         let Some(t) = gate.admit(&rt, tick, inbox.first_scheduled_ns()) else { break };
//!         // take the data of t.tick, step, publish, rt.finish_tick(..)
//!     }
//! }
//! ```

use anyhow::Result;
use ipc_types::TickDone;
use transport::{Endpoint, TransportError};

use crate::inbox::{DoneInbox, Input};
use crate::stage::StageRuntime;

/// A tick admitted by [`TickGate::admit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Admitted {
    /// The tick.
    pub tick: u64,
    /// Every producer's marker had arrived (else the real-time deadline
    /// passed first).
    pub complete: bool,
    /// When the last of its markers was received (0 if none).
    pub completed_ns: u64,
}

/// The completion markers a stage waits for, one topic per producer, and
/// the next tick it expects.
pub struct TickGate {
    markers: Vec<DoneInbox>,
    /// The markers of the tick admitted last, per topic (copies).
    admitted: Vec<Option<TickDone>>,
    next: u64,
}

impl core::fmt::Debug for TickGate {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TickGate")
            .field("markers", &self.markers)
            .field("next", &self.next)
            .finish()
    }
}

impl TickGate {
    /// Subscribes to the marker topics `names` (in this order for
    /// [`TickGate::marker`] and [`TickGate::inputs`]).
    pub fn open(
        ep: &Endpoint,
        names: impl IntoIterator<Item = String>,
    ) -> Result<TickGate, TransportError> {
        let markers = names
            .into_iter()
            .map(|n| DoneInbox::open(ep, &n))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(TickGate {
            admitted: vec![None; markers.len()],
            markers,
            next: 0,
        })
    }

    /// The lowest tick not yet admitted (inputs of lower ticks are late).
    pub fn next(&self) -> u64 {
        self.next
    }

    /// Sleeps until woken or until the deadline of a tick scheduled at
    /// `scheduled_ns` (0: none known), then drains the markers and, with
    /// `drain_data(next)`, the stage's data topics. Returns false when the
    /// stage must stop.
    pub fn wait(
        &mut self,
        rt: &mut StageRuntime,
        scheduled_ns: u64,
        drain_data: impl FnOnce(u64) -> Result<(), TransportError>,
    ) -> Result<bool> {
        let deadline = rt.wait_deadline(scheduled_ns);
        if !rt.wait(deadline)? {
            return Ok(false);
        }
        for d in &mut self.markers {
            d.drain(self.next)?;
        }
        drain_data(self.next)?;
        Ok(true)
    }

    /// The oldest tick any producer's marker announces.
    pub fn first_marked(&self) -> Option<u64> {
        self.markers.iter().filter_map(|d| d.first_tick()).min()
    }

    /// The earliest scheduled time among the producers' oldest markers (0
    /// if none: lockstep, or nothing pending).
    pub fn marked_scheduled_ns(&self) -> u64 {
        self.markers
            .iter()
            .filter_map(|d| d.first_tick().and_then(|t| d.get(t)))
            .map(|d| d.header.scheduled_ns)
            .min()
            .unwrap_or(0)
    }

    /// Admits `tick` (scheduled at `scheduled_ns`) if every producer's
    /// marker of it has arrived or its real-time deadline has passed: its
    /// markers are then consumed, copies kept for [`TickGate::marker`],
    /// and later ticks become the next expected. `None`: wait for more.
    pub fn admit(&mut self, rt: &StageRuntime, tick: u64, scheduled_ns: u64) -> Option<Admitted> {
        let complete = self.markers.iter().all(|d| d.get(tick).is_some());
        if !complete && !rt.past_deadline(scheduled_ns) {
            return None;
        }
        self.next = tick + 1;
        let mut completed_ns = 0;
        for (d, slot) in self.markers.iter_mut().zip(&mut self.admitted) {
            *slot = d.get(tick).copied();
            completed_ns = completed_ns.max(d.received_ns(tick));
            d.consume(tick);
        }
        Some(Admitted {
            tick,
            complete,
            completed_ns,
        })
    }

    /// The marker of topic `i` of the tick admitted last, if it had
    /// arrived.
    pub fn marker(&self, i: usize) -> Option<&TickDone> {
        self.admitted.get(i).and_then(|m| m.as_ref())
    }

    /// The markers of the tick admitted last, in topic order (missing ones
    /// skipped).
    pub fn markers(&self) -> impl Iterator<Item = &TickDone> {
        self.admitted.iter().flatten()
    }

    /// The marker topics as inputs of the process's report.
    pub fn inputs(&self) -> impl Iterator<Item = &dyn Input> {
        self.markers.iter().map(|d| d as &dyn Input)
    }
}
