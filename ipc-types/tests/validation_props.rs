//! Property tests of message validation at the shared-memory boundary
//! (issue 17): whatever bytes a sample holds, `validate` returns `Ok` or
//! `Err` and never panics, and a message that passes is safe to use: every
//! count within capacity, every float finite, every covariance symmetric
//! and positive definite, every member range inside the member array
//! (checked here by code independent of `validate.rs`). Single faults
//! injected into valid messages (NaN, infinity, a count over capacity, an
//! unknown version or kind, a non-positive-definite covariance) are
//! always refused.

use bytemuck::Pod;
use ipc_types::*;
use proptest::prelude::*;

/// A message of type `T` whose bytes come from a seeded generator
/// (xorshift64*), optionally with a valid header and a count in range so
/// that validation gets past the first checks.
fn noise<T: Pod>(seed: u64) -> Box<T> {
    let mut m: Box<T> = bytemuck::zeroed_box();
    let mut x = seed | 1;
    for chunk in bytemuck::bytes_of_mut(&mut *m).chunks_mut(8) {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        let v = x.wrapping_mul(0x2545_F491_4F6C_DD1D).to_le_bytes();
        chunk.copy_from_slice(&v[..chunk.len()]);
    }
    m
}

/// Cholesky of a symmetric 4x4 (independent of `validate.rs`).
fn spd(c: &[f64; 16]) -> bool {
    if c.iter().any(|v| !v.is_finite()) {
        return false;
    }
    let scale = c.iter().fold(1.0f64, |m, v| m.max(v.abs()));
    for i in 0..4 {
        for j in 0..4 {
            if (c[i * 4 + j] - c[j * 4 + i]).abs() > 1e-9 * scale {
                return false;
            }
        }
    }
    let mut l = [0.0f64; 16];
    for j in 0..4 {
        let d = c[j * 4 + j] - (0..j).map(|k| l[j * 4 + k] * l[j * 4 + k]).sum::<f64>();
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        l[j * 4 + j] = d.sqrt();
        for i in j + 1..4 {
            let s = c[i * 4 + j] - (0..j).map(|k| l[i * 4 + k] * l[j * 4 + k]).sum::<f64>();
            l[i * 4 + j] = s / l[j * 4 + j];
        }
    }
    true
}

fn header_ok(h: &FrameHeader) -> bool {
    h.version == PROTOCOL_VERSION
        && SourceKind::from_u32(h.source_kind).is_some()
        && h.sim_time_s.is_finite()
}

fn tracks_ok(t: &[Track]) -> bool {
    t.iter()
        .all(|t| t.state.iter().all(|v| v.is_finite()) && t.time_s.is_finite() && spd(&t.cov))
}

/// What "safe to use" means for each message.
trait Safe {
    fn safe(&self) -> bool;
}

impl Safe for TrackList {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_TRACKS
            && self.tracks().len() == self.count as usize
            && tracks_ok(self.tracks())
    }
}

impl Safe for Cpm {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_TRACKS
            && self.objects().len() == self.count as usize
            && self.reference_position.iter().all(|v| v.is_finite())
            && self.generation_time_s.is_finite()
            && tracks_ok(self.objects())
    }
}

impl Safe for FusedList {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_CLUSTERS
            && (self.member_count as usize) <= MAX_MEMBERS
            && self.origin.iter().all(|v| v.is_finite())
            && self.objects().len() == self.count as usize
            && self.objects().iter().all(|o| {
                o.state.iter().all(|v| v.is_finite())
                    && spd(&o.cov)
                    && self.members_of(o).len() == o.member_count as usize
                    && self.members_of(o).iter().all(|m| {
                        matches!(
                            SourceKind::from_u32(m.source_kind),
                            Some(SourceKind::OnboardSensor | SourceKind::Cpm)
                        )
                    })
            })
    }
}

impl Safe for GroundTruthFrame {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_VEHICLES
            && self.vehicles().len() == self.count as usize
            && self.vehicles().iter().all(|v| {
                [v.x, v.y, v.vx, v.vy, v.heading]
                    .iter()
                    .all(|f| f.is_finite())
                    && v.length > 0.0
                    && v.length.is_finite()
                    && v.width > 0.0
                    && v.width.is_finite()
                    && v.lane <= 3
                    && v.flags & !VEHICLE_FLAGS_KNOWN == 0
            })
    }
}

impl Safe for GnssFixes {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_VEHICLES
            && self.fixes().len() == self.count as usize
            && self.fixes().iter().all(|g| {
                g.x.is_finite() && g.y.is_finite() && g.sigma.is_finite() && g.sigma >= 0.0
            })
    }
}

impl Safe for LinkReport {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_VEHICLES
            && self.samples().len() == self.count as usize
            && self
                .samples()
                .iter()
                .all(|l| l.distance_m.is_finite() && l.distance_m >= 0.0 && l.received <= 1)
    }
}

impl Safe for TickDone {
    fn safe(&self) -> bool {
        header_ok(&self.header)
            && (self.count as usize) <= MAX_DONE_COUNTS
            && (self.stage as usize) < MAX_STAGES
            && self.flags & !DONE_FLAGS_KNOWN == 0
    }
}

impl Safe for TruthLabels {
    fn safe(&self) -> bool {
        self.header.version == PROTOCOL_VERSION
            && SourceKind::from_u32(self.header.source_kind).is_some()
            && (self.count as usize) <= MAX_TRACKS
            && self.labels().len() == self.count as usize
    }
}

/// Validates `m`; if it passes, it must be safe, and its error text must
/// name the message type when it does not.
fn check<T: Validate + Safe>(m: &T, name: &str) -> Result<bool, TestCaseError> {
    match m.validate() {
        Ok(()) => {
            prop_assert!(m.safe(), "{name} passed validation but is not safe to use");
            Ok(true)
        }
        Err(e) => {
            let text = e.to_string();
            prop_assert!(text.contains(name), "{text}");
            Ok(false)
        }
    }
}

/// Random bytes, then optionally a valid header and a count `count`.
fn arbitrary_case<T: Pod + Validate + Safe>(
    name: &str,
    seed: u64,
    fix_header: Option<SourceKind>,
    count: Option<u32>,
    set: impl Fn(&mut T, FrameHeader, Option<u32>),
) -> Result<(), TestCaseError> {
    let mut m: Box<T> = noise(seed);
    if let Some(kind) = fix_header {
        set(&mut m, FrameHeader::new(kind, 1, 2, 0.2), count);
    }
    check(&*m, name)?;
    Ok(())
}

fn kind() -> impl Strategy<Value = SourceKind> {
    prop_oneof![
        Just(SourceKind::World),
        Just(SourceKind::OnboardSensor),
        Just(SourceKind::Cpm),
        Just(SourceKind::Fusion),
        Just(SourceKind::Gnss),
        Just(SourceKind::Eval),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// Arbitrary bytes in every message type (with a valid header and a
    /// small or over-capacity count in part of the cases): no panic, and
    /// whatever passes is safe.
    #[test]
    fn arbitrary_bytes_never_panic_and_what_passes_is_safe(
        seed in any::<u64>(),
        header in proptest::option::of(kind()),
        count in proptest::option::of(prop_oneof![0u32..3, 0u32..2000, Just(u32::MAX)]),
    ) {
        arbitrary_case::<TrackList>("TrackList", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<Cpm>("Cpm", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<FusedList>("FusedList", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; m.member_count = c.wrapping_mul(3); }
        })?;
        arbitrary_case::<GroundTruthFrame>("GroundTruthFrame", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<GnssFixes>("GnssFixes", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<LinkReport>("LinkReport", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<TickDone>("TickDone", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
        arbitrary_case::<TruthLabels>("TruthLabels", seed, header, count, |m, h, c| {
            m.header = h;
            if let Some(c) = c { m.count = c; }
        })?;
    }
}

/// A valid track with a random positive-definite covariance (A A^T + I).
fn track() -> impl Strategy<Value = Track> {
    (
        any::<u32>(),
        proptest::array::uniform4(-1e4f64..1e4),
        proptest::array::uniform16(-3.0f64..3.0),
        0.0f64..100.0,
    )
        .prop_map(|(id, state, a, time_s)| {
            let mut cov = [0.0; 16];
            for i in 0..4 {
                for j in 0..4 {
                    cov[i * 4 + j] = (0..4).map(|k| a[i * 4 + k] * a[j * 4 + k]).sum::<f64>()
                        + if i == j { 1.0 } else { 0.0 };
                }
            }
            // exactly symmetric
            for i in 0..4 {
                for j in 0..i {
                    cov[i * 4 + j] = cov[j * 4 + i];
                }
            }
            Track {
                track_id: id,
                sub_source: 0,
                state,
                cov,
                time_s,
            }
        })
}

/// One fault injected into a valid message.
#[derive(Debug, Clone, Copy)]
enum Fault {
    None,
    NanState(usize),
    InfCov(usize),
    CountOverCapacity(u32),
    Version(u32),
    Kind(u32),
    NotPd(usize),
    NanTime,
}

fn fault() -> impl Strategy<Value = Fault> {
    prop_oneof![
        2 => Just(Fault::None),
        1 => (0usize..4).prop_map(Fault::NanState),
        1 => (0usize..16).prop_map(Fault::InfCov),
        1 => (1u32..=u32::MAX - 300).prop_map(Fault::CountOverCapacity),
        1 => any::<u32>().prop_filter("not the version", |&v| v != PROTOCOL_VERSION).prop_map(Fault::Version),
        1 => (7u32..=u32::MAX).prop_map(Fault::Kind),
        1 => (0usize..4).prop_map(Fault::NotPd),
        1 => Just(Fault::NanTime),
    ]
}

/// Applies `f` to track `t` / the message fields; returns whether a
/// refusal is required.
fn inject(
    f: Fault,
    h: &mut FrameHeader,
    count: &mut u32,
    cap: usize,
    t: Option<&mut Track>,
) -> bool {
    match f {
        Fault::None => false,
        Fault::Version(v) => {
            h.version = v;
            true
        }
        Fault::Kind(k) => {
            h.source_kind = k;
            true
        }
        Fault::CountOverCapacity(extra) => {
            *count = (cap as u32).saturating_add(extra);
            true
        }
        Fault::NanTime => {
            h.sim_time_s = f64::NAN;
            true
        }
        Fault::NanState(k) => match t {
            Some(t) => {
                t.state[k] = f64::NAN;
                true
            }
            None => false,
        },
        Fault::InfCov(k) => match t {
            Some(t) => {
                t.cov[k] = f64::INFINITY;
                true
            }
            None => false,
        },
        Fault::NotPd(k) => match t {
            Some(t) => {
                // a non-positive diagonal entry: never positive definite
                t.cov[k * 5] = -t.cov[k * 5];
                true
            }
            None => false,
        },
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Valid track lists and CPMs pass; one injected fault is refused.
    #[test]
    fn track_messages_refuse_every_injected_fault(
        tracks in proptest::collection::vec(track(), 1..12),
        f in fault(),
        which in any::<proptest::sample::Index>(),
    ) {
        let n = tracks.len();
        let k = which.index(n);
        let mut l: Box<TrackList> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::OnboardSensor, 3, 9, 0.9);
        l.frame = PositionFrame::HostRelative as u32;
        l.count = n as u32;
        l.tracks[..n].copy_from_slice(&tracks);
        let mut t = l.tracks[k];
        let (mut h, mut c) = (l.header, l.count);
        let must_fail = inject(f, &mut h, &mut c, MAX_TRACKS, Some(&mut t));
        l.header = h;
        l.count = c;
        l.tracks[k] = t;
        let passed = check(&*l, "TrackList")?;
        prop_assert_eq!(passed, !must_fail, "{:?}", f);

        let mut m: Box<Cpm> = bytemuck::zeroed_box();
        m.header = FrameHeader::new(SourceKind::Cpm, 3, 9, 0.9);
        m.count = n as u32;
        m.objects[..n].copy_from_slice(&tracks);
        let (mut h, mut c) = (m.header, m.count);
        let mut t = m.objects[k];
        let must_fail = inject(f, &mut h, &mut c, MAX_TRACKS, Some(&mut t));
        m.header = h;
        m.count = c;
        m.objects[k] = t;
        let passed = check(&*m, "Cpm")?;
        prop_assert_eq!(passed, !must_fail, "{:?}", f);
    }

    /// Valid fused lists pass; a fault, or a member range outside the
    /// members, is refused.
    #[test]
    fn fused_lists_refuse_every_injected_fault(
        tracks in proptest::collection::vec(track(), 1..8),
        members in 0u32..4,
        f in fault(),
        which in any::<proptest::sample::Index>(),
        bad_range in any::<bool>(),
    ) {
        let n = tracks.len();
        let mut l: Box<FusedList> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::Fusion, 3, 9, 0.9);
        l.frame = PositionFrame::Absolute as u32;
        l.count = n as u32;
        l.member_count = n as u32 * members;
        for (i, t) in tracks.iter().enumerate() {
            l.objects[i] = FusedObject {
                cluster_id: i as u32,
                member_offset: i as u32 * members,
                member_count: members,
                _pad: 0,
                state: t.state,
                cov: t.cov,
            };
        }
        for j in 0..(n as u32 * members) as usize {
            l.members[j] = MemberRef { source_kind: SourceKind::Cpm as u32, source_id: 1, sub_source: 0, track_id: j as u32 };
        }
        let k = which.index(n);
        let mut t = Track { track_id: 0, sub_source: 0, state: l.objects[k].state, cov: l.objects[k].cov, time_s: 0.0 };
        let (mut h, mut c) = (l.header, l.count);
        let mut must_fail = inject(f, &mut h, &mut c, MAX_CLUSTERS, Some(&mut t));
        if matches!(f, Fault::NanTime) {
            // (objects carry no time; the header's is checked)
        }
        l.header = h;
        l.count = c;
        l.objects[k].state = t.state;
        l.objects[k].cov = t.cov;
        if bad_range {
            l.objects[k].member_count = l.member_count - l.objects[k].member_offset + 1;
            must_fail = true;
        }
        let passed = check(&*l, "FusedList")?;
        prop_assert_eq!(passed, !must_fail, "{:?} bad_range {}", f, bad_range);
    }

    /// Ground truth, GNSS fixes and link reports: valid ones pass, a
    /// non-finite or out-of-range value is refused.
    #[test]
    fn vehicle_messages_refuse_non_finite_values(
        n in 1usize..20,
        which in any::<proptest::sample::Index>(),
        field in 0usize..7,
        bad in prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), Just(-1.0), Just(0.0)],
    ) {
        let k = which.index(n);
        let mut g: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        g.header = FrameHeader::new(SourceKind::World, 0, 1, 0.1);
        g.count = n as u32;
        for i in 0..n {
            g.vehicles[i] = VehicleState { id: i as u32, flags: FLAG_CAV, lane: (i % 4) as u32, _pad: 0, x: i as f64 * 20.0, y: 1.75, vx: 30.0, vy: 0.0, heading: 0.0, length: 4.5, width: 1.8 };
        }
        check(&*g, "GroundTruthFrame").and_then(|ok| { prop_assert!(ok); Ok(()) })?;
        let v = &mut g.vehicles[k];
        // x, y, vx, vy, heading: any finite value is valid; length, width > 0
        let must_fail = match field {
            0 => { v.x = bad; !bad.is_finite() }
            1 => { v.y = bad; !bad.is_finite() }
            2 => { v.vx = bad; !bad.is_finite() }
            3 => { v.vy = bad; !bad.is_finite() }
            4 => { v.heading = bad; !bad.is_finite() }
            5 => { v.length = bad; true }
            _ => { v.width = bad; true }
        };
        prop_assert_eq!(check(&*g, "GroundTruthFrame")?, !must_fail);

        let mut fx: Box<GnssFixes> = bytemuck::zeroed_box();
        fx.header = FrameHeader::new(SourceKind::Gnss, 0, 1, 0.1);
        fx.count = n as u32;
        for i in 0..n {
            fx.fixes[i] = GnssFix { vehicle_id: i as u32, _pad: 0, x: 1.0, y: 2.0, sigma: 1.5 };
        }
        let must_fail = match field % 3 {
            0 => { fx.fixes[k].x = bad; !bad.is_finite() }
            1 => { fx.fixes[k].y = bad; !bad.is_finite() }
            _ => { fx.fixes[k].sigma = bad; !(bad.is_finite() && bad >= 0.0) }
        };
        prop_assert_eq!(check(&*fx, "GnssFixes")?, !must_fail);

        let mut r: Box<LinkReport> = bytemuck::zeroed_box();
        r.header = FrameHeader::new(SourceKind::Cpm, 0, 1, 0.1);
        r.count = n as u32;
        for i in 0..n {
            r.samples[i] = LinkSample { transmitter_id: i as u32, received: 1, distance_m: 10.0 };
        }
        r.samples[k].distance_m = bad;
        let must_fail = !(bad.is_finite() && bad >= 0.0);
        prop_assert_eq!(check(&*r, "LinkReport")?, !must_fail);
    }
}
