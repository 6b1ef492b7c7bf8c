//! The messages the transport floor sends: the project's real
//! `ipc_types` messages at full capacity and at a typical fill, the bytes a
//! socket has to carry for each, and how each is filled.

use ipc_types::{
    Cpm, CpmContent, FLAG_CAV, FrameHeader, GroundTruthFrame, MAX_TRACKS, MAX_VEHICLES,
    PositionFrame, SourceKind, Stage, Track, TrackList, VehicleState,
};
use transport::Message;

/// Tracks (objects) of a "typical" TrackList or CPM: a sensor list or a
/// CPM of the default V4 run carries a few tens of objects (a 200 m sensor
/// range at 60 veh/km on 4 lanes), so 30.
pub const TYPICAL_TRACKS: usize = 30;

/// The stamp the ping side's publisher sets (`header.stamps[Sensing]`).
pub const PING_STAGE: Stage = Stage::Sensing;
/// The stamp the echo side's publisher sets (`header.stamps[Fusion]`).
pub const PONG_STAGE: Stage = Stage::Fusion;

/// A message the floor sends: an ipc-types message with a fill.
pub trait Payload: Message + Send + 'static {
    /// Bytes a receiver needs: everything up to the end of the last used
    /// entry (header, scalars, `count` entries). What the Unix-socket
    /// variant sends; iceoryx2 shares the whole chunk and copies nothing.
    fn used_len(&self) -> usize;
    /// Writes the whole message for `tick` with `entries` entries.
    fn fill(&mut self, tick: u64, entries: usize);
}

fn track(i: usize, tick: u64) -> Track {
    let mut cov = [0.0; 16];
    for d in 0..4 {
        cov[d * 5] = 0.5 + d as f64;
    }
    Track {
        track_id: i as u32 + 1,
        sub_source: 0,
        state: [i as f64, 1.0, 20.0, 0.0],
        cov,
        time_s: tick as f64 * 0.1,
    }
}

impl Payload for TrackList {
    fn used_len(&self) -> usize {
        std::mem::offset_of!(TrackList, tracks)
            + (self.count as usize).min(MAX_TRACKS) * std::mem::size_of::<Track>()
    }
    fn fill(&mut self, tick: u64, entries: usize) {
        self.header = FrameHeader::new(SourceKind::OnboardSensor, 7, tick, tick as f64 * 0.1);
        self.host_id = 7;
        self.frame = PositionFrame::HostRelative as u32;
        self.count = entries as u32;
        for (i, t) in self.tracks[..entries].iter_mut().enumerate() {
            *t = track(i, tick);
        }
    }
}

impl Payload for Cpm {
    fn used_len(&self) -> usize {
        std::mem::offset_of!(Cpm, objects)
            + (self.count as usize).min(MAX_TRACKS) * std::mem::size_of::<Track>()
    }
    fn fill(&mut self, tick: u64, entries: usize) {
        self.header = FrameHeader::new(SourceKind::Cpm, 9, tick, tick as f64 * 0.1);
        self.transmitter_id = 9;
        self.content = CpmContent::Fused as u32;
        self.generation_time_s = tick as f64 * 0.1;
        self.reference_position = [1000.0, 1.75];
        self.count = entries as u32;
        for (i, t) in self.objects[..entries].iter_mut().enumerate() {
            *t = track(i, tick);
        }
    }
}

impl Payload for GroundTruthFrame {
    fn used_len(&self) -> usize {
        std::mem::offset_of!(GroundTruthFrame, vehicles)
            + (self.count as usize).min(MAX_VEHICLES) * std::mem::size_of::<VehicleState>()
    }
    fn fill(&mut self, tick: u64, entries: usize) {
        self.header = FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * 0.1);
        self.count = entries as u32;
        self.ego_id = 0;
        for (i, v) in self.vehicles[..entries].iter_mut().enumerate() {
            *v = VehicleState {
                id: i as u32,
                flags: if i % 3 == 0 { FLAG_CAV } else { 0 },
                lane: (i % 4) as u32,
                _pad: 0,
                x: 10.0 * i as f64 + tick as f64,
                y: 1.75,
                vx: 30.0,
                vy: 0.0,
                heading: 0.0,
                length: 4.5,
                width: 1.8,
            };
        }
    }
}

/// The payloads of the floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `TrackList`, 256 tracks (full capacity).
    TrackListFull,
    /// `TrackList`, [`TYPICAL_TRACKS`] tracks.
    TrackListTypical,
    /// `Cpm`, 256 objects (full capacity).
    CpmFull,
    /// `Cpm`, [`TYPICAL_TRACKS`] objects.
    CpmTypical,
    /// `GroundTruthFrame`, 512 vehicles (full capacity).
    GroundTruth,
}

impl Kind {
    /// Every payload, in table order.
    pub const ALL: [Kind; 5] = [
        Kind::TrackListFull,
        Kind::TrackListTypical,
        Kind::CpmFull,
        Kind::CpmTypical,
        Kind::GroundTruth,
    ];

    /// Short name (command lines, JSON, log tags).
    pub fn name(self) -> &'static str {
        match self {
            Kind::TrackListFull => "tracklist-256",
            Kind::TrackListTypical => "tracklist-30",
            Kind::CpmFull => "cpm-256",
            Kind::CpmTypical => "cpm-30",
            Kind::GroundTruth => "groundtruth-512",
        }
    }

    /// Parses [`Kind::name`].
    pub fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == s)
    }

    /// Entries written per message.
    pub fn entries(self) -> usize {
        match self {
            Kind::TrackListFull | Kind::CpmFull => MAX_TRACKS,
            Kind::TrackListTypical | Kind::CpmTypical => TYPICAL_TRACKS,
            Kind::GroundTruth => MAX_VEHICLES,
        }
    }

    /// Size of the whole message (the iceoryx2 chunk), bytes.
    pub fn struct_bytes(self) -> usize {
        match self {
            Kind::TrackListFull | Kind::TrackListTypical => std::mem::size_of::<TrackList>(),
            Kind::CpmFull | Kind::CpmTypical => std::mem::size_of::<Cpm>(),
            Kind::GroundTruth => std::mem::size_of::<GroundTruthFrame>(),
        }
    }

    /// Bytes the socket carries per message (header + used entries).
    pub fn used_bytes(self) -> usize {
        fn used<T: Payload>(k: Kind) -> usize {
            let mut m: Box<T> = bytemuck::zeroed_box();
            m.fill(0, k.entries());
            m.used_len()
        }
        match self {
            Kind::TrackListFull | Kind::TrackListTypical => used::<TrackList>(self),
            Kind::CpmFull | Kind::CpmTypical => used::<Cpm>(self),
            Kind::GroundTruth => used::<GroundTruthFrame>(self),
        }
    }

    /// Human label: type and fill.
    pub fn label(self) -> String {
        match self {
            Kind::TrackListFull | Kind::TrackListTypical => {
                format!("TrackList {} tracks", self.entries())
            }
            Kind::CpmFull | Kind::CpmTypical => format!("Cpm {} objects", self.entries()),
            Kind::GroundTruth => format!("GroundTruthFrame {} vehicles", self.entries()),
        }
    }
}

/// Calls `$body` with the type alias `$t` bound to the message type of the
/// payload kind `$kind` (a generic dispatch without trait objects).
#[macro_export]
macro_rules! with_payload {
    ($kind:expr, $t:ident => $body:expr) => {
        match $kind {
            $crate::payload::Kind::TrackListFull | $crate::payload::Kind::TrackListTypical => {
                type $t = ::ipc_types::TrackList;
                $body
            }
            $crate::payload::Kind::CpmFull | $crate::payload::Kind::CpmTypical => {
                type $t = ::ipc_types::Cpm;
                $body
            }
            $crate::payload::Kind::GroundTruth => {
                type $t = ::ipc_types::GroundTruthFrame;
                $body
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Validate;

    #[test]
    fn fills_validate_and_sizes_add_up() {
        for k in Kind::ALL {
            with_payload!(k, T => {
                let mut m: Box<T> = bytemuck::zeroed_box();
                m.fill(3, k.entries());
                m.validate().unwrap();
                assert!(m.used_len() <= std::mem::size_of::<T>());
            });
            assert_eq!(Kind::parse(k.name()), Some(k));
        }
        assert_eq!(
            Kind::TrackListFull.used_bytes(),
            Kind::TrackListFull.struct_bytes()
        );
        assert!(Kind::TrackListTypical.used_bytes() < 6000);
    }
}
