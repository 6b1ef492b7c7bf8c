//! The payloads. Field order is chosen so that no implicit padding exists
//! (checked by `bytemuck::Pod` and by the size asserts at the bottom).

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::header::FrameHeader;
use crate::{MAX_CLUSTERS, MAX_MEMBERS, MAX_TRACKS, MAX_VEHICLES};

/// Bit in [`VehicleState::flags`]: the vehicle is a CAV (docs/model.md §1).
pub const FLAG_CAV: u32 = 1;
/// Bit in [`VehicleState::flags`]: the vehicle is the ego (docs/model.md §1).
pub const FLAG_EGO: u32 = 1 << 1;
/// Bit in [`VehicleState::flags`]: the vehicle is a truck.
pub const FLAG_TRUCK: u32 = 1 << 2;
/// All defined vehicle flag bits; others are rejected by validation.
pub const VEHICLE_FLAGS_KNOWN: u32 = FLAG_CAV | FLAG_EGO | FLAG_TRUCK;

/// Truth id meaning "no ground-truth vehicle" (a ghost) in [`TruthLabels`].
pub const NO_TRUTH: u32 = u32::MAX;

/// Ground truth of one vehicle at one tick (docs/model.md §1): road frame, metres,
/// seconds; x along the road, y across it; the pose is the footprint centre.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.VehicleState.v1")]
pub struct VehicleState {
    /// Vehicle id, unique within a run.
    pub id: u32,
    /// [`FLAG_CAV`], [`FLAG_EGO`], [`FLAG_TRUCK`].
    pub flags: u32,
    /// Lane 0..3 from y = -5.25 to y = +5.25 (docs/model.md §1).
    pub lane: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Centre x, m.
    pub x: f64,
    /// Centre y, m.
    pub y: f64,
    /// Velocity x, m/s.
    pub vx: f64,
    /// Velocity y, m/s.
    pub vy: f64,
    /// Heading, rad, counter-clockwise from +x (0 for the +x direction, pi
    /// for the -x direction).
    pub heading: f64,
    /// Footprint length along the heading, m.
    pub length: f64,
    /// Footprint width, m.
    pub width: f64,
}

impl VehicleState {
    /// True if the vehicle is a CAV.
    pub fn is_cav(&self) -> bool {
        self.flags & FLAG_CAV != 0
    }
    /// True if the vehicle is the ego.
    pub fn is_ego(&self) -> bool {
        self.flags & FLAG_EGO != 0
    }
    /// True if the vehicle is a truck.
    pub fn is_truck(&self) -> bool {
        self.flags & FLAG_TRUCK != 0
    }
}

/// All vehicles of one tick, published by the world stage.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.GroundTruthFrame.v1")]
pub struct GroundTruthFrame {
    /// Header; source kind [`crate::SourceKind::World`].
    pub header: FrameHeader,
    /// Number of valid entries in `vehicles`.
    pub count: u32,
    /// Id of the ego vehicle of this run.
    pub ego_id: u32,
    /// Vehicles; entries at `count..` are unused (zero).
    pub vehicles: [VehicleState; MAX_VEHICLES],
}

impl GroundTruthFrame {
    /// The valid vehicles.
    pub fn vehicles(&self) -> &[VehicleState] {
        &self.vehicles[..(self.count as usize).min(MAX_VEHICLES)]
    }
}

/// One track or CPM object: state, covariance, time (docs/model.md §3, §4.1).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.Track.v1")]
pub struct Track {
    /// Opaque track id, unique within its source; never a ground-truth id.
    pub track_id: u32,
    /// Sub-source within the list: the sensor index for raw CPM content
    /// (each sensor a source of its own at the receiver), else 0.
    pub sub_source: u32,
    /// State [x, y, vx, vy]; the position's frame is given by the list.
    pub state: [f64; 4],
    /// 4x4 covariance of `state`, row-major.
    pub cov: [f64; 16],
    /// Time the state refers to, simulated seconds.
    pub time_s: f64,
}

/// Position frame of a list, stored as `u32` in the lists' `frame` field.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PositionFrame {
    /// Relative to the host vehicle's centre (sensor output, docs/model.md §3) or,
    /// in a CPM, to the transmitter's reference position (docs/model.md §4.1).
    HostRelative = 0,
    /// Road frame (fusion frame `absolute`, docs/model.md §5.1).
    Absolute = 1,
    /// Relative to the ego's measured position (fusion frame `ego-relative`).
    EgoRelative = 2,
}

impl PositionFrame {
    /// Decodes the wire value; `None` if unknown.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => PositionFrame::HostRelative,
            1 => PositionFrame::Absolute,
            2 => PositionFrame::EgoRelative,
            _ => return None,
        })
    }
}

/// One sensor's track list for one tick (docs/model.md §3).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.TrackList.v1")]
pub struct TrackList {
    /// Header; `source_id` is the host vehicle, `sensor_index` the sensor.
    pub header: FrameHeader,
    /// Perceiving (host) vehicle id.
    pub host_id: u32,
    /// [`PositionFrame`] of the track positions.
    pub frame: u32,
    /// Number of valid tracks.
    pub count: u32,
    /// Tracks the producer could not fit (counted, never silently dropped).
    pub overflow: u32,
    /// Tracks; entries at `count..` are unused.
    pub tracks: [Track; MAX_TRACKS],
}

impl TrackList {
    /// The valid tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks[..(self.count as usize).min(MAX_TRACKS)]
    }
}

/// CPM content: the transmitter's fused view or each sensor's tracks.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CpmContent {
    /// The CAV's own fusion output: one virtual sensor (docs/model.md §4.1 default).
    Fused = 0,
    /// Each sensor's tracks unfused, tagged by [`Track::sub_source`].
    Raw = 1,
}

/// A cooperative perception message (docs/model.md §4.1).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.Cpm.v1")]
pub struct Cpm {
    /// Header; `source_id` is the transmitter.
    pub header: FrameHeader,
    /// Transmitting CAV id.
    pub transmitter_id: u32,
    /// [`CpmContent`] as `u32`.
    pub content: u32,
    /// Number of valid objects.
    pub count: u32,
    /// Objects left out because the message was full (counted).
    pub overflow: u32,
    /// Generation time, simulated seconds.
    pub generation_time_s: f64,
    /// The transmitter's reference position (its GNSS fix), road frame, m.
    pub reference_position: [f64; 2],
    /// Objects; positions relative to `reference_position`.
    pub objects: [Track; MAX_TRACKS],
}

impl Cpm {
    /// The valid objects.
    pub fn objects(&self) -> &[Track] {
        &self.objects[..(self.count as usize).min(MAX_TRACKS)]
    }
}

/// Reference from a fused object to one of its input tracks.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.MemberRef.v1")]
pub struct MemberRef {
    /// [`crate::SourceKind`] of the source (onboard sensor or CPM).
    pub source_kind: u32,
    /// Source id: the sensor index for onboard lists, the transmitter id for
    /// CPMs.
    pub source_id: u32,
    /// Sub-source ([`Track::sub_source`]) for raw CPM content, else 0.
    pub sub_source: u32,
    /// The track's id within its source.
    pub track_id: u32,
}

/// One fused object (one cluster, docs/model.md §5.3).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.FusedObject.v1")]
pub struct FusedObject {
    /// Cluster id, unique within the list.
    pub cluster_id: u32,
    /// First member in [`FusedList::members`].
    pub member_offset: u32,
    /// Number of members (tracks fused), all from different sources.
    pub member_count: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Fused state [x, y, vx, vy] in the list's frame.
    pub state: [f64; 4],
    /// Fused 4x4 covariance, row-major.
    pub cov: [f64; 16],
}

/// Per-call counters of the fusion stage (docs/model.md §5).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.FusionCounters.v1")]
pub struct FusionCounters {
    /// Sources (track lists and CPMs) given to the call.
    pub input_sources: u32,
    /// Tracks given to the call.
    pub input_tracks: u32,
    /// Tracks rejected (non-finite, non-positive-definite covariance, ...).
    pub rejected_tracks: u32,
    /// Clusters formed before self-report removal.
    pub clusters: u32,
    /// Clusters dropped because they held the ego's own track (docs/model.md §5.1).
    pub self_reports_removed: u32,
    /// Inputs that arrived late for their tick (real-time mode, docs/model.md §5.1).
    pub late_inputs: u32,
    /// Inputs dropped because they were late.
    pub late_dropped: u32,
    /// Covariances repaired (symmetrised / eigenvalues clamped).
    pub repaired_covariances: u32,
}

/// The fused object list of one host for one tick (docs/model.md §5).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.FusedList.v1")]
pub struct FusedList {
    /// Header; `source_id` is the host (ego or CAV).
    pub header: FrameHeader,
    /// Host vehicle id.
    pub host_id: u32,
    /// [`PositionFrame`] of the fused positions.
    pub frame: u32,
    /// Number of valid objects.
    pub count: u32,
    /// Number of valid entries in `members`.
    pub member_count: u32,
    /// Clusters that did not fit (counted).
    pub overflow: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Origin of the frame in road coordinates as the host knows it (its
    /// GNSS fix) for `EgoRelative`, else zero.
    pub origin: [f64; 2],
    /// Counters of the call that produced the list.
    pub counters: FusionCounters,
    /// Fused objects.
    pub objects: [FusedObject; MAX_CLUSTERS],
    /// Members of all objects, addressed by offset and count.
    pub members: [MemberRef; MAX_MEMBERS],
}

impl FusedList {
    /// The valid objects.
    pub fn objects(&self) -> &[FusedObject] {
        &self.objects[..(self.count as usize).min(MAX_CLUSTERS)]
    }

    /// Members of `obj` (empty if its range is invalid; validation rejects that).
    pub fn members_of(&self, obj: &FusedObject) -> &[MemberRef] {
        let start = obj.member_offset as usize;
        let end = start + obj.member_count as usize;
        if end > (self.member_count as usize).min(MAX_MEMBERS) {
            return &[];
        }
        &self.members[start..end]
    }
}

/// Evaluation side channel: the ground-truth id of each track of one list
/// (docs/model.md §3: identities never reach fusion, only evaluation).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.TruthLabels.v1")]
pub struct TruthLabels {
    /// Header copied from the labelled list (same kind, source, sensor, tick).
    pub header: FrameHeader,
    /// Number of labels, equal to the labelled list's count.
    pub count: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Ground-truth vehicle id per track, in list order; [`NO_TRUTH`] if none.
    pub truth_ids: [u32; MAX_TRACKS],
}

impl TruthLabels {
    /// The valid labels.
    pub fn labels(&self) -> &[u32] {
        &self.truth_ids[..(self.count as usize).min(MAX_TRACKS)]
    }
}

/// One vehicle's GNSS fix (docs/model.md §4.2).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.GnssFix.v1")]
pub struct GnssFix {
    /// Vehicle id.
    pub vehicle_id: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Fix x, road frame, m.
    pub x: f64,
    /// Fix y, road frame, m.
    pub y: f64,
    /// Standard deviation of the fix per axis, m (0 when GNSS error is off).
    pub sigma: f64,
}

/// Every vehicle's GNSS fix for one tick, published by the channel stage.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.GnssFixes.v1")]
pub struct GnssFixes {
    /// Header; source kind [`crate::SourceKind::Gnss`].
    pub header: FrameHeader,
    /// Number of valid fixes.
    pub count: u32,
    /// Explicit padding (always 0).
    pub _pad: u32,
    /// Fixes.
    pub fixes: [GnssFix; MAX_VEHICLES],
}

impl GnssFixes {
    /// The valid fixes.
    pub fn fixes(&self) -> &[GnssFix] {
        &self.fixes[..(self.count as usize).min(MAX_VEHICLES)]
    }
}

/// One CPM sent towards a receiver: the link's distance and whether the
/// packet arrived (docs/model.md §4.3; measured PDR per bin, §7).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.LinkSample.v1")]
pub struct LinkSample {
    /// Transmitter id.
    pub transmitter_id: u32,
    /// 1 if the CPM was received, 0 if lost.
    pub received: u32,
    /// Transmitter-receiver distance, m.
    pub distance_m: f64,
}

/// Every CPM sent towards one receiver in one tick, published by the
/// channel stage for evaluation.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.LinkReport.v1")]
pub struct LinkReport {
    /// Header; source kind [`crate::SourceKind::Cpm`], `source_id` the receiver.
    pub header: FrameHeader,
    /// Receiver id.
    pub receiver_id: u32,
    /// Number of valid samples.
    pub count: u32,
    /// Samples, one per transmitter.
    pub samples: [LinkSample; MAX_VEHICLES],
}

impl LinkReport {
    /// The valid samples.
    pub fn samples(&self) -> &[LinkSample] {
        &self.samples[..(self.count as usize).min(MAX_VEHICLES)]
    }
}

/// Bit in [`TickDone::flags`]: a readiness signal (the stage's ports are
/// open), not the end of a tick.
pub const DONE_READY: u32 = 1;
/// Bit in [`TickDone::flags`]: the stage worked on the tick with inputs
/// missing (real-time mode: the tick's deadline passed first).
pub const DONE_INCOMPLETE: u32 = 1 << 1;
/// Bit in [`TickDone::flags`]: the stage's output was published after the
/// tick's deadline (real-time mode).
pub const DONE_DEADLINE_MISSED: u32 = 1 << 2;
/// Bit in [`TickDone::flags`]: a stop request (launcher to stages).
pub const DONE_STOP: u32 = 1 << 3;
/// All defined [`TickDone::flags`] bits; others are rejected by validation.
pub const DONE_FLAGS_KNOWN: u32 = DONE_READY | DONE_INCOMPLETE | DONE_DEADLINE_MISSED | DONE_STOP;
/// Capacity of [`TickDone::published`].
pub const MAX_DONE_COUNTS: usize = 8;

/// The per-tick completion marker of the multi-process pipeline (docs/model.md
/// §8): a producer publishes it on its `done` topic after every message of
/// tick `header.tick`, so a consumer knows when it has all of them.
/// iceoryx2 queues a sample in the subscribers' buffers when it is sent, so
/// when the marker is received, the producer's data of that tick is already
/// queued; `published` lets the consumer check the counts.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("v2xfuse.TickDone.v1")]
pub struct TickDone {
    /// Header; `tick` is the finished tick, the source kind that of the
    /// stage's outputs (any known kind).
    pub header: FrameHeader,
    /// The stage ([`crate::Stage`] as `u32`).
    pub stage: u32,
    /// Shard index (sensing), else 0.
    pub shard: u32,
    /// `DONE_*` bits.
    pub flags: u32,
    /// Number of valid entries in `published`.
    pub count: u32,
    /// The run's ego vehicle id as the stage saw it (so that fusion learns
    /// it without reading ground truth); `u32::MAX` if unknown.
    pub ego_id: u32,
    /// Inputs of earlier ticks that arrived after the stage had finished
    /// their tick (counted, cumulative).
    pub late_inputs: u32,
    /// Messages published for this tick on each output topic, in the
    /// stage's documented order (docs/pipeline.md).
    pub published: [u32; MAX_DONE_COUNTS],
}

// Layout checks: a change here is a protocol change (bump PROTOCOL_VERSION).
const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<crate::StageStamp>() == 32);
    assert!(size_of::<FrameHeader>() == 56 + 32 * crate::MAX_STAGES);
    assert!(size_of::<VehicleState>() == 72);
    assert!(size_of::<GroundTruthFrame>() == size_of::<FrameHeader>() + 8 + 72 * MAX_VEHICLES);
    assert!(size_of::<Track>() == 176);
    assert!(size_of::<TrackList>() == size_of::<FrameHeader>() + 16 + 176 * MAX_TRACKS);
    assert!(size_of::<Cpm>() == size_of::<FrameHeader>() + 40 + 176 * MAX_TRACKS);
    assert!(size_of::<MemberRef>() == 16);
    assert!(size_of::<FusedObject>() == 176);
    assert!(size_of::<FusionCounters>() == 32);
    assert!(
        size_of::<FusedList>()
            == size_of::<FrameHeader>() + 40 + 32 + 176 * MAX_CLUSTERS + 16 * MAX_MEMBERS
    );
    assert!(size_of::<TruthLabels>() == size_of::<FrameHeader>() + 8 + 4 * MAX_TRACKS);
    assert!(size_of::<GnssFix>() == 32);
    assert!(size_of::<GnssFixes>() == size_of::<FrameHeader>() + 8 + 32 * MAX_VEHICLES);
    assert!(align_of::<FrameHeader>() == 8);
    assert!(align_of::<GroundTruthFrame>() == 8);
    assert!(align_of::<TrackList>() == 8);
    assert!(align_of::<Cpm>() == 8);
    assert!(align_of::<FusedList>() == 8);
    assert!(align_of::<TruthLabels>() == 8);
    assert!(align_of::<GnssFixes>() == 8);
    assert!(size_of::<LinkSample>() == 16);
    assert!(size_of::<TickDone>() == size_of::<FrameHeader>() + 24 + 4 * MAX_DONE_COUNTS);
    assert!(align_of::<TickDone>() == 8);
    assert!(size_of::<LinkReport>() == size_of::<FrameHeader>() + 8 + 16 * MAX_VEHICLES);
    // The messages sized by MAX_VEHICLES = 1024, MAX_CLUSTERS = 1024 and
    // MAX_MEMBERS = 8192 (PROTOCOL_VERSION 2), in bytes.
    assert!(size_of::<FusedList>() == 312 + 72 + 180_224 + 131_072);
    assert!(size_of::<GroundTruthFrame>() == 312 + 8 + 73_728);
    assert!(size_of::<GnssFixes>() == 312 + 8 + 32_768);
    assert!(size_of::<LinkReport>() == 312 + 8 + 16_384);
};
