//! The header every message starts with.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::{MAX_STAGES, PROTOCOL_VERSION};

/// A pipeline stage; its discriminant indexes [`FrameHeader::stamps`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Mobility and ground truth (docs/model.md §1).
    World = 0,
    /// Onboard sensing and sensor-level tracking (docs/model.md §2-§3).
    Sensing = 1,
    /// CPM generation, GNSS fixes and packet delivery (docs/model.md §4).
    Channel = 2,
    /// The ego's track-to-track fusion (docs/model.md §5).
    Fusion = 3,
    /// Metrics (docs/model.md §7).
    Eval = 4,
}

impl Stage {
    /// All stages in pipeline order.
    pub const ALL: [Stage; 5] = [
        Stage::World,
        Stage::Sensing,
        Stage::Channel,
        Stage::Fusion,
        Stage::Eval,
    ];

    /// Lower-case name, as used in service names, logs and `latency.json`.
    pub fn name(self) -> &'static str {
        match self {
            Stage::World => "world",
            Stage::Sensing => "sensing",
            Stage::Channel => "channel",
            Stage::Fusion => "fusion",
            Stage::Eval => "eval",
        }
    }

    /// Index into [`FrameHeader::stamps`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// What produced a message; stored as `u32` in [`FrameHeader::source_kind`].
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SourceKind {
    /// Ground truth from the world stage.
    World = 1,
    /// One onboard sensor of one perceiving vehicle.
    OnboardSensor = 2,
    /// A CPM (one transmitter, one virtual sensor at the receiver).
    Cpm = 3,
    /// A fusion output (the ego's, or a CAV's own fused view).
    Fusion = 4,
    /// GNSS fixes from the channel stage.
    Gnss = 5,
    /// Evaluation side channel (truth labels).
    Eval = 6,
}

impl SourceKind {
    /// Decodes the wire value; `None` for an unknown kind.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => SourceKind::World,
            2 => SourceKind::OnboardSensor,
            3 => SourceKind::Cpm,
            4 => SourceKind::Fusion,
            5 => SourceKind::Gnss,
            6 => SourceKind::Eval,
            _ => return None,
        })
    }
}

/// Timestamps one stage writes while handling a message, nanoseconds of
/// `CLOCK_MONOTONIC`; 0 = not stamped. Stamped by the runtime around the
/// stage function, never by stage logic (which has no clock).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.StageStamp.v1")]
pub struct StageStamp {
    /// When the stage took the input from its transport.
    pub receive_ns: u64,
    /// When the stage function started on it.
    pub start_ns: u64,
    /// When the stage function returned.
    pub end_ns: u64,
    /// When the output was handed to the transport.
    pub publish_ns: u64,
}

/// Header of every message.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.FrameHeader.v1")]
pub struct FrameHeader {
    /// Layout version, [`PROTOCOL_VERSION`] when written by this build.
    pub version: u32,
    /// [`SourceKind`] as `u32`.
    pub source_kind: u32,
    /// Producer id: vehicle id for sensors, CPMs and fusion outputs.
    pub source_id: u32,
    /// Sensor index on its vehicle (0..S) for onboard track lists, else 0.
    pub sensor_index: u32,
    /// Run number within a campaign.
    pub run: u64,
    /// Tick number (10 Hz) within the run; tick 0 is the first simulated tick.
    pub tick: u64,
    /// Per-publisher sequence number, to detect lost or overflowed samples.
    pub sequence: u64,
    /// Simulated time of the tick, seconds.
    pub sim_time_s: f64,
    /// Wall-clock (monotonic, ns) time at which the tick was scheduled; the
    /// reference for latency without coordinated omission. 0 in lockstep and
    /// in-process runs that have no schedule.
    pub scheduled_ns: u64,
    /// Per-stage timestamps, indexed by [`Stage::index`].
    pub stamps: [StageStamp; MAX_STAGES],
}

impl FrameHeader {
    /// A header of this build's version for `tick` from `kind`/`source_id`.
    pub fn new(kind: SourceKind, source_id: u32, tick: u64, sim_time_s: f64) -> Self {
        FrameHeader {
            version: PROTOCOL_VERSION,
            source_kind: kind as u32,
            source_id,
            tick,
            sim_time_s,
            ..Zeroable::zeroed()
        }
    }

    /// The stamps of `stage`.
    pub fn stamp(&self, stage: Stage) -> &StageStamp {
        &self.stamps[stage.index()]
    }

    /// The stamps of `stage`, mutable.
    pub fn stamp_mut(&mut self, stage: Stage) -> &mut StageStamp {
        &mut self.stamps[stage.index()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn new_header_has_version_and_kind() {
        let h = FrameHeader::new(SourceKind::Cpm, 5, 12, 1.2);
        assert_eq!(h.version, PROTOCOL_VERSION);
        assert_eq!(SourceKind::from_u32(h.source_kind), Some(SourceKind::Cpm));
        assert_eq!((h.source_id, h.tick), (5, 12));
        assert!(h.stamps.iter().all(|s| *s == StageStamp::zeroed()));
    }

    #[test]
    fn stage_indices_are_distinct_and_in_range() {
        let mut seen = [false; MAX_STAGES];
        for s in Stage::ALL {
            assert!(!seen[s.index()]);
            seen[s.index()] = true;
        }
        assert_eq!(SourceKind::from_u32(0), None);
    }
}
