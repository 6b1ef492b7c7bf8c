//! Boundary validation: every message received from another process passes
//! through its [`Validate::validate`] before any stage logic sees it.
//!
//! Checks: known layout version and source kind, counts within capacity,
//! finite floating-point values, symmetric positive-definite covariances,
//! known flag bits, member ranges inside the member array, positive
//! footprints.

use core::fmt;

use crate::header::{FrameHeader, SourceKind};
use crate::messages::*;
use crate::{MAX_CLUSTERS, MAX_MEMBERS, MAX_TRACKS, MAX_VEHICLES, PROTOCOL_VERSION};

/// Why a message was rejected. Every variant names the message type, the
/// field and the offending value so a log line is actionable.
#[derive(Debug, Clone, PartialEq)]
pub enum ValidationError {
    /// The header's layout version is not [`PROTOCOL_VERSION`].
    Version {
        /// Message type name.
        message: &'static str,
        /// Version found.
        found: u32,
    },
    /// The header's source kind is unknown or wrong for this message.
    SourceKind {
        /// Message type name.
        message: &'static str,
        /// Kind found.
        found: u32,
    },
    /// A count exceeds the fixed capacity.
    CountOverCapacity {
        /// Message type name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Count found.
        count: u64,
        /// Capacity.
        capacity: usize,
    },
    /// A floating-point field is NaN or infinite.
    NonFinite {
        /// Message type name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Index of the element (object, track, vehicle).
        index: usize,
        /// Value found.
        value: f64,
    },
    /// A value is outside its allowed range.
    OutOfRange {
        /// Message type name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Index of the element.
        index: usize,
        /// Value found.
        value: f64,
        /// What was expected, e.g. "> 0".
        expected: &'static str,
    },
    /// A covariance is not symmetric.
    NotSymmetric {
        /// Message type name.
        message: &'static str,
        /// Index of the element.
        index: usize,
        /// Row of the first asymmetric entry.
        row: usize,
        /// Column of the first asymmetric entry.
        col: usize,
    },
    /// A covariance is not positive definite (its Cholesky factorisation
    /// breaks down at `row`).
    NotPositiveDefinite {
        /// Message type name.
        message: &'static str,
        /// Index of the element.
        index: usize,
        /// Row at which the factorisation failed.
        row: usize,
        /// The non-positive pivot.
        pivot: f64,
    },
    /// An enumeration or flag field holds an unknown value.
    UnknownValue {
        /// Message type name.
        message: &'static str,
        /// Field name.
        field: &'static str,
        /// Index of the element (0 for message-level fields).
        index: usize,
        /// Value found.
        value: u64,
    },
    /// A fused object's member range lies outside the member array.
    MemberRange {
        /// Index of the object.
        index: usize,
        /// Its member offset.
        offset: u32,
        /// Its member count.
        count: u32,
        /// The list's member count.
        total: u32,
    },
}

impl fmt::Display for ValidationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use ValidationError::*;
        match self {
            Version { message, found } => write!(
                f,
                "{message}: header.version = {found}, this build speaks version {PROTOCOL_VERSION}"
            ),
            SourceKind { message, found } => {
                write!(
                    f,
                    "{message}: header.source_kind = {found} is unknown or not allowed here"
                )
            }
            CountOverCapacity {
                message,
                field,
                count,
                capacity,
            } => {
                write!(
                    f,
                    "{message}: {field} = {count} exceeds the capacity {capacity}"
                )
            }
            NonFinite {
                message,
                field,
                index,
                value,
            } => {
                write!(f, "{message}: {field}[{index}] = {value} is not finite")
            }
            OutOfRange {
                message,
                field,
                index,
                value,
                expected,
            } => {
                write!(
                    f,
                    "{message}: {field}[{index}] = {value}, expected {expected}"
                )
            }
            NotSymmetric {
                message,
                index,
                row,
                col,
            } => write!(
                f,
                "{message}: covariance of element {index} is not symmetric at ({row}, {col})"
            ),
            NotPositiveDefinite {
                message,
                index,
                row,
                pivot,
            } => write!(
                f,
                "{message}: covariance of element {index} is not positive definite (pivot {pivot} at row {row})"
            ),
            UnknownValue {
                message,
                field,
                index,
                value,
            } => {
                write!(
                    f,
                    "{message}: {field}[{index}] = {value} is not a known value"
                )
            }
            MemberRange {
                index,
                offset,
                count,
                total,
            } => write!(
                f,
                "FusedList: objects[{index}] members {offset}..{} exceed member_count {total}",
                *offset as u64 + *count as u64
            ),
        }
    }
}

impl std::error::Error for ValidationError {}

/// A message that can check itself at the process boundary.
pub trait Validate {
    /// `Ok(())` if every field is well formed, else the first problem found.
    fn validate(&self) -> Result<(), ValidationError>;
}

/// Relative tolerance of the symmetry check.
pub const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// Checks that a row-major 4x4 covariance is finite, symmetric (relative
/// tolerance [`SYMMETRY_TOLERANCE`]) and positive definite (Cholesky).
pub fn check_covariance(
    message: &'static str,
    index: usize,
    cov: &[f64; 16],
) -> Result<(), ValidationError> {
    for &value in cov.iter() {
        if !value.is_finite() {
            return Err(ValidationError::NonFinite {
                message,
                field: "cov",
                index,
                value,
            });
        }
    }
    let scale = cov.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for row in 0..4 {
        for col in (row + 1)..4 {
            if (cov[row * 4 + col] - cov[col * 4 + row]).abs() > SYMMETRY_TOLERANCE * scale {
                return Err(ValidationError::NotSymmetric {
                    message,
                    index,
                    row,
                    col,
                });
            }
        }
    }
    // Cholesky factorisation L L^T = P; fails iff P is not positive definite.
    let mut l = [0.0f64; 16];
    for j in 0..4 {
        let mut d = cov[j * 4 + j];
        for k in 0..j {
            d -= l[j * 4 + k] * l[j * 4 + k];
        }
        if d.is_nan() || d <= 0.0 {
            return Err(ValidationError::NotPositiveDefinite {
                message,
                index,
                row: j,
                pivot: d,
            });
        }
        let djj = d.sqrt();
        l[j * 4 + j] = djj;
        for i in (j + 1)..4 {
            let mut s = cov[i * 4 + j];
            for k in 0..j {
                s -= l[i * 4 + k] * l[j * 4 + k];
            }
            l[i * 4 + j] = s / djj;
        }
    }
    Ok(())
}

fn check_header(
    message: &'static str,
    h: &FrameHeader,
    allowed: &[SourceKind],
) -> Result<(), ValidationError> {
    if h.version != PROTOCOL_VERSION {
        return Err(ValidationError::Version {
            message,
            found: h.version,
        });
    }
    match SourceKind::from_u32(h.source_kind) {
        Some(k) if allowed.contains(&k) => {}
        _ => {
            return Err(ValidationError::SourceKind {
                message,
                found: h.source_kind,
            });
        }
    }
    if !h.sim_time_s.is_finite() {
        return Err(ValidationError::NonFinite {
            message,
            field: "header.sim_time_s",
            index: 0,
            value: h.sim_time_s,
        });
    }
    Ok(())
}

fn check_count(
    message: &'static str,
    field: &'static str,
    count: u32,
    capacity: usize,
) -> Result<(), ValidationError> {
    if count as usize > capacity {
        return Err(ValidationError::CountOverCapacity {
            message,
            field,
            count: count as u64,
            capacity,
        });
    }
    Ok(())
}

fn check_finite(
    message: &'static str,
    field: &'static str,
    index: usize,
    values: &[f64],
) -> Result<(), ValidationError> {
    for &value in values {
        if !value.is_finite() {
            return Err(ValidationError::NonFinite {
                message,
                field,
                index,
                value,
            });
        }
    }
    Ok(())
}

fn check_frame(message: &'static str, frame: u32) -> Result<(), ValidationError> {
    if PositionFrame::from_u32(frame).is_none() {
        return Err(ValidationError::UnknownValue {
            message,
            field: "frame",
            index: 0,
            value: frame as u64,
        });
    }
    Ok(())
}

fn check_tracks(message: &'static str, tracks: &[Track]) -> Result<(), ValidationError> {
    for (i, t) in tracks.iter().enumerate() {
        check_finite(message, "state", i, &t.state)?;
        check_finite(message, "time_s", i, &[t.time_s])?;
        check_covariance(message, i, &t.cov)?;
    }
    Ok(())
}

impl Validate for GroundTruthFrame {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "GroundTruthFrame";
        check_header(M, &self.header, &[SourceKind::World])?;
        check_count(M, "count", self.count, MAX_VEHICLES)?;
        for (i, v) in self.vehicles().iter().enumerate() {
            check_finite(M, "vehicles.pose", i, &[v.x, v.y, v.vx, v.vy, v.heading])?;
            for (field, value) in [("vehicles.length", v.length), ("vehicles.width", v.width)] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(ValidationError::OutOfRange {
                        message: M,
                        field,
                        index: i,
                        value,
                        expected: "a finite value > 0",
                    });
                }
            }
            if v.flags & !VEHICLE_FLAGS_KNOWN != 0 {
                return Err(ValidationError::UnknownValue {
                    message: M,
                    field: "vehicles.flags",
                    index: i,
                    value: v.flags as u64,
                });
            }
            if v.lane > 3 {
                return Err(ValidationError::UnknownValue {
                    message: M,
                    field: "vehicles.lane",
                    index: i,
                    value: v.lane as u64,
                });
            }
        }
        Ok(())
    }
}

impl Validate for TrackList {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "TrackList";
        check_header(
            M,
            &self.header,
            &[SourceKind::OnboardSensor, SourceKind::Fusion],
        )?;
        check_count(M, "count", self.count, MAX_TRACKS)?;
        check_frame(M, self.frame)?;
        check_tracks(M, self.tracks())
    }
}

impl Validate for Cpm {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "Cpm";
        check_header(M, &self.header, &[SourceKind::Cpm])?;
        check_count(M, "count", self.count, MAX_TRACKS)?;
        if self.content > CpmContent::Raw as u32 {
            return Err(ValidationError::UnknownValue {
                message: M,
                field: "content",
                index: 0,
                value: self.content as u64,
            });
        }
        check_finite(M, "reference_position", 0, &self.reference_position)?;
        check_finite(M, "generation_time_s", 0, &[self.generation_time_s])?;
        check_tracks(M, self.objects())
    }
}

impl Validate for FusedList {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "FusedList";
        check_header(M, &self.header, &[SourceKind::Fusion])?;
        check_count(M, "count", self.count, MAX_CLUSTERS)?;
        check_count(M, "member_count", self.member_count, MAX_MEMBERS)?;
        check_frame(M, self.frame)?;
        check_finite(M, "origin", 0, &self.origin)?;
        for (i, o) in self.objects().iter().enumerate() {
            check_finite(M, "state", i, &o.state)?;
            check_covariance(M, i, &o.cov)?;
            let end = o.member_offset as u64 + o.member_count as u64;
            if end > self.member_count as u64 {
                return Err(ValidationError::MemberRange {
                    index: i,
                    offset: o.member_offset,
                    count: o.member_count,
                    total: self.member_count,
                });
            }
        }
        for (i, m) in self.members[..self.member_count as usize]
            .iter()
            .enumerate()
        {
            match SourceKind::from_u32(m.source_kind) {
                Some(SourceKind::OnboardSensor) | Some(SourceKind::Cpm) => {}
                _ => {
                    return Err(ValidationError::UnknownValue {
                        message: M,
                        field: "members.source_kind",
                        index: i,
                        value: m.source_kind as u64,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Validate for TruthLabels {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "TruthLabels";
        if self.header.version != PROTOCOL_VERSION {
            return Err(ValidationError::Version {
                message: M,
                found: self.header.version,
            });
        }
        if SourceKind::from_u32(self.header.source_kind).is_none() {
            return Err(ValidationError::SourceKind {
                message: M,
                found: self.header.source_kind,
            });
        }
        check_count(M, "count", self.count, MAX_TRACKS)
    }
}

impl Validate for GnssFixes {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "GnssFixes";
        check_header(M, &self.header, &[SourceKind::Gnss])?;
        check_count(M, "count", self.count, MAX_VEHICLES)?;
        for (i, g) in self.fixes().iter().enumerate() {
            check_finite(M, "fixes.position", i, &[g.x, g.y])?;
            if !(g.sigma.is_finite() && g.sigma >= 0.0) {
                return Err(ValidationError::OutOfRange {
                    message: M,
                    field: "fixes.sigma",
                    index: i,
                    value: g.sigma,
                    expected: "a finite value >= 0",
                });
            }
        }
        Ok(())
    }
}

impl Validate for TickDone {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "TickDone";
        check_header(
            M,
            &self.header,
            &[
                SourceKind::World,
                SourceKind::OnboardSensor,
                SourceKind::Cpm,
                SourceKind::Fusion,
                SourceKind::Gnss,
                SourceKind::Eval,
            ],
        )?;
        check_count(M, "count", self.count, MAX_DONE_COUNTS)?;
        if self.stage as usize >= crate::MAX_STAGES {
            return Err(ValidationError::UnknownValue {
                message: M,
                field: "stage",
                index: 0,
                value: u64::from(self.stage),
            });
        }
        if self.flags & !DONE_FLAGS_KNOWN != 0 {
            return Err(ValidationError::UnknownValue {
                message: M,
                field: "flags",
                index: 0,
                value: u64::from(self.flags),
            });
        }
        Ok(())
    }
}

impl Validate for LinkReport {
    fn validate(&self) -> Result<(), ValidationError> {
        const M: &str = "LinkReport";
        check_header(M, &self.header, &[SourceKind::Cpm])?;
        check_count(M, "count", self.count, MAX_VEHICLES)?;
        for (i, l) in self.samples().iter().enumerate() {
            if !(l.distance_m.is_finite() && l.distance_m >= 0.0) {
                return Err(ValidationError::OutOfRange {
                    message: M,
                    field: "samples.distance_m",
                    index: i,
                    value: l.distance_m,
                    expected: "a finite value >= 0",
                });
            }
            if l.received > 1 {
                return Err(ValidationError::UnknownValue {
                    message: M,
                    field: "samples.received",
                    index: i,
                    value: l.received as u64,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::header::FrameHeader;
    use bytemuck::Zeroable;

    fn spd() -> [f64; 16] {
        let mut c = [0.0; 16];
        for i in 0..4 {
            c[i * 4 + i] = 1.0;
        }
        c[1] = 0.5;
        c[4] = 0.5;
        c
    }

    fn track(id: u32) -> Track {
        Track {
            track_id: id,
            sub_source: 0,
            state: [1.0, 2.0, 3.0, 4.0],
            cov: spd(),
            time_s: 0.1,
        }
    }

    fn gt() -> Box<GroundTruthFrame> {
        let mut f: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        f.header = FrameHeader::new(SourceKind::World, 0, 3, 0.3);
        f.count = 2;
        for i in 0..2 {
            f.vehicles[i] = VehicleState {
                id: i as u32,
                flags: FLAG_CAV,
                lane: 1,
                _pad: 0,
                x: 10.0 * i as f64,
                y: -1.75,
                vx: 30.0,
                vy: 0.0,
                heading: 0.0,
                length: 4.5,
                width: 1.8,
            };
        }
        f
    }

    fn tracklist() -> Box<TrackList> {
        let mut l: Box<TrackList> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::OnboardSensor, 7, 3, 0.3);
        l.count = 3;
        for i in 0..3 {
            l.tracks[i] = track(i as u32);
        }
        l
    }

    fn cpm() -> Box<Cpm> {
        let mut c: Box<Cpm> = bytemuck::zeroed_box();
        c.header = FrameHeader::new(SourceKind::Cpm, 7, 3, 0.3);
        c.count = 2;
        c.objects[0] = track(0);
        c.objects[1] = track(1);
        c
    }

    fn fused() -> Box<FusedList> {
        let mut f: Box<FusedList> = bytemuck::zeroed_box();
        f.header = FrameHeader::new(SourceKind::Fusion, 7, 3, 0.3);
        f.frame = PositionFrame::Absolute as u32;
        f.count = 1;
        f.member_count = 2;
        f.objects[0] = FusedObject {
            cluster_id: 0,
            member_offset: 0,
            member_count: 2,
            _pad: 0,
            state: [0.0; 4],
            cov: spd(),
        };
        f.members[0] = MemberRef {
            source_kind: SourceKind::OnboardSensor as u32,
            source_id: 0,
            sub_source: 0,
            track_id: 1,
        };
        f.members[1] = MemberRef {
            source_kind: SourceKind::Cpm as u32,
            source_id: 9,
            sub_source: 0,
            track_id: 4,
        };
        f
    }

    fn gnss() -> Box<GnssFixes> {
        let mut g: Box<GnssFixes> = bytemuck::zeroed_box();
        g.header = FrameHeader::new(SourceKind::Gnss, 0, 3, 0.3);
        g.count = 1;
        g.fixes[0] = GnssFix {
            vehicle_id: 1,
            _pad: 0,
            x: 1.0,
            y: 2.0,
            sigma: 2.0,
        };
        g
    }

    fn labels() -> Box<TruthLabels> {
        let mut l: Box<TruthLabels> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::OnboardSensor, 7, 3, 0.3);
        l.count = 3;
        l
    }

    #[test]
    fn good_messages_pass() {
        gt().validate().unwrap();
        tracklist().validate().unwrap();
        cpm().validate().unwrap();
        fused().validate().unwrap();
        gnss().validate().unwrap();
        labels().validate().unwrap();
    }

    #[test]
    fn covariance_checks() {
        check_covariance("t", 0, &spd()).unwrap();
        let mut c = spd();
        c[1] = 0.6; // asymmetric
        assert!(matches!(
            check_covariance("t", 0, &c),
            Err(ValidationError::NotSymmetric { row: 0, col: 1, .. })
        ));
        let mut c = spd();
        c[1] = 2.0;
        c[4] = 2.0; // |rho| > 1: indefinite
        assert!(matches!(
            check_covariance("t", 0, &c),
            Err(ValidationError::NotPositiveDefinite { row: 1, .. })
        ));
        let mut c = spd();
        c[15] = 0.0; // singular
        assert!(matches!(
            check_covariance("t", 0, &c),
            Err(ValidationError::NotPositiveDefinite { row: 3, .. })
        ));
        let mut c = spd();
        c[5] = f64::NAN;
        assert!(matches!(
            check_covariance("t", 0, &c),
            Err(ValidationError::NonFinite { .. })
        ));
    }

    #[test]
    fn ground_truth_rejections() {
        let mut f = gt();
        f.header.version = 99;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::Version { found: 99, .. })
        ));
        let mut f = gt();
        f.header.source_kind = SourceKind::Cpm as u32;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::SourceKind { .. })
        ));
        let mut f = gt();
        f.count = MAX_VEHICLES as u32 + 1;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::CountOverCapacity { field: "count", .. })
        ));
        let mut f = gt();
        f.vehicles[1].x = f64::INFINITY;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::NonFinite { index: 1, .. })
        ));
        let mut f = gt();
        f.vehicles[0].length = 0.0;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::OutOfRange {
                field: "vehicles.length",
                ..
            })
        ));
        let mut f = gt();
        f.vehicles[0].flags = 1 << 7;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::UnknownValue {
                field: "vehicles.flags",
                ..
            })
        ));
        let mut f = gt();
        f.vehicles[0].lane = 4;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::UnknownValue {
                field: "vehicles.lane",
                ..
            })
        ));
        let mut f = gt();
        f.header.sim_time_s = f64::NAN;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::NonFinite { .. })
        ));
    }

    #[test]
    fn track_list_rejections() {
        let mut l = tracklist();
        l.header.version = 0;
        assert!(matches!(l.validate(), Err(ValidationError::Version { .. })));
        let mut l = tracklist();
        l.count = 1000;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::CountOverCapacity { count: 1000, .. })
        ));
        let mut l = tracklist();
        l.tracks[2].state[0] = f64::NAN;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::NonFinite {
                field: "state",
                index: 2,
                ..
            })
        ));
        let mut l = tracklist();
        l.tracks[1].cov[0] = -1.0;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::NotPositiveDefinite { index: 1, .. })
        ));
        let mut l = tracklist();
        l.frame = 17;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::UnknownValue { field: "frame", .. })
        ));
        let mut l = tracklist();
        l.header.source_kind = 0;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::SourceKind { .. })
        ));
        // Garbage beyond `count` is ignored.
        let mut l = tracklist();
        l.tracks[10].state[0] = f64::NAN;
        l.validate().unwrap();
    }

    #[test]
    fn cpm_rejections() {
        let mut c = cpm();
        c.content = 5;
        assert!(matches!(
            c.validate(),
            Err(ValidationError::UnknownValue {
                field: "content",
                ..
            })
        ));
        let mut c = cpm();
        c.reference_position[1] = f64::NEG_INFINITY;
        assert!(matches!(
            c.validate(),
            Err(ValidationError::NonFinite {
                field: "reference_position",
                ..
            })
        ));
        let mut c = cpm();
        c.count = MAX_TRACKS as u32 + 1;
        assert!(matches!(
            c.validate(),
            Err(ValidationError::CountOverCapacity { .. })
        ));
        let mut c = cpm();
        c.objects[0].cov[6] = 0.3; // asymmetric
        assert!(matches!(
            c.validate(),
            Err(ValidationError::NotSymmetric { .. })
        ));
        let mut c = cpm();
        c.header.version = crate::PROTOCOL_VERSION + 1;
        assert!(matches!(c.validate(), Err(ValidationError::Version { .. })));
    }

    #[test]
    fn fused_list_rejections() {
        let mut f = fused();
        f.objects[0].member_count = 3;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::MemberRange { .. })
        ));
        let mut f = fused();
        f.member_count = MAX_MEMBERS as u32 + 1;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::CountOverCapacity {
                field: "member_count",
                ..
            })
        ));
        let mut f = fused();
        f.count = MAX_CLUSTERS as u32 + 1;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::CountOverCapacity { field: "count", .. })
        ));
        let mut f = fused();
        f.members[1].source_kind = SourceKind::World as u32;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::UnknownValue {
                field: "members.source_kind",
                ..
            })
        ));
        let mut f = fused();
        f.objects[0].cov = [0.0; 16];
        assert!(matches!(
            f.validate(),
            Err(ValidationError::NotPositiveDefinite { .. })
        ));
        let mut f = fused();
        f.objects[0].state[3] = f64::NAN;
        assert!(matches!(
            f.validate(),
            Err(ValidationError::NonFinite { .. })
        ));
        let mut f = fused();
        f.header.version = 7;
        assert!(matches!(f.validate(), Err(ValidationError::Version { .. })));
    }

    #[test]
    fn gnss_and_label_rejections() {
        let mut g = gnss();
        g.fixes[0].sigma = -1.0;
        assert!(matches!(
            g.validate(),
            Err(ValidationError::OutOfRange {
                field: "fixes.sigma",
                ..
            })
        ));
        let mut g = gnss();
        g.fixes[0].x = f64::NAN;
        assert!(matches!(
            g.validate(),
            Err(ValidationError::NonFinite { .. })
        ));
        let mut g = gnss();
        g.count = crate::MAX_VEHICLES as u32 + 1;
        assert!(matches!(
            g.validate(),
            Err(ValidationError::CountOverCapacity { .. })
        ));
        let mut g = gnss();
        g.header.version = 0;
        assert!(matches!(g.validate(), Err(ValidationError::Version { .. })));
        let mut l = labels();
        l.count = 257;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::CountOverCapacity { .. })
        ));
        let mut l = labels();
        l.header.version = 9;
        assert!(matches!(l.validate(), Err(ValidationError::Version { .. })));
        let mut l = labels();
        l.header.source_kind = 42;
        assert!(matches!(
            l.validate(),
            Err(ValidationError::SourceKind { .. })
        ));
    }

    #[test]
    fn link_report_rejections() {
        let mut r: Box<LinkReport> = bytemuck::zeroed_box();
        r.header = FrameHeader::new(SourceKind::Cpm, 1, 0, 0.0);
        r.count = 1;
        r.samples[0] = LinkSample {
            transmitter_id: 2,
            received: 1,
            distance_m: 10.0,
        };
        r.validate().unwrap();
        r.samples[0].received = 2;
        assert!(matches!(
            r.validate(),
            Err(ValidationError::UnknownValue { .. })
        ));
        r.samples[0].received = 0;
        r.samples[0].distance_m = f64::NAN;
        assert!(matches!(
            r.validate(),
            Err(ValidationError::OutOfRange { .. })
        ));
        r.samples[0].distance_m = 1.0;
        r.count = crate::MAX_VEHICLES as u32 + 88;
        assert!(matches!(
            r.validate(),
            Err(ValidationError::CountOverCapacity { .. })
        ));
    }

    #[test]
    fn errors_name_field_and_value() {
        let mut l = tracklist();
        l.count = 1000;
        let msg = l.validate().unwrap_err().to_string();
        assert!(
            msg.contains("TrackList")
                && msg.contains("count")
                && msg.contains("1000")
                && msg.contains("256"),
            "{msg}"
        );
        let _ = FrameHeader::zeroed();
    }

    #[test]
    fn tick_done_checks_count_stage_flags_and_header() {
        let mut d = TickDone::zeroed();
        assert!(matches!(d.validate(), Err(ValidationError::Version { .. })));
        d.header = FrameHeader::new(SourceKind::Fusion, 0, 4, 0.4);
        d.stage = crate::Stage::Fusion as u32;
        d.flags = DONE_READY | DONE_DEADLINE_MISSED;
        d.count = 2;
        d.published[0] = 1;
        assert_eq!(d.validate(), Ok(()));
        d.count = MAX_DONE_COUNTS as u32 + 1;
        assert!(matches!(
            d.validate(),
            Err(ValidationError::CountOverCapacity { field: "count", .. })
        ));
        d.count = 1;
        d.stage = crate::MAX_STAGES as u32;
        assert!(matches!(
            d.validate(),
            Err(ValidationError::UnknownValue { field: "stage", .. })
        ));
        d.stage = 0;
        d.flags = 1 << 9;
        assert!(matches!(
            d.validate(),
            Err(ValidationError::UnknownValue { field: "flags", .. })
        ));
        d.flags = 0;
        d.header.source_kind = 99;
        assert!(matches!(
            d.validate(),
            Err(ValidationError::SourceKind { .. })
        ));
    }
}
