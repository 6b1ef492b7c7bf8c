//! Stage-level tests: alignment, self-report removal, own-sensor fusion,
//! bad input.

use ipc_types::{
    Cpm, CpmContent, FrameHeader, FusedList, PositionFrame, SourceKind, Track, TrackList,
    TruthLabels, Validate,
};

use crate::config::FuserKind;
use crate::gate::CandidateSearch;
use crate::*;

fn track(id: u32, x: f64, y: f64, var: f64) -> Track {
    Track {
        track_id: id,
        sub_source: 0,
        state: [x, y, 30.0, 0.0],
        cov: linalg::diag([var, var, 0.01, 0.01]),
        time_s: 1.0,
    }
}

fn list(sensor: u32, tracks: &[Track]) -> Box<TrackList> {
    let mut l = bytemuck::zeroed_box::<TrackList>();
    l.header = FrameHeader::new(SourceKind::OnboardSensor, 7, 10, 1.0);
    l.header.sensor_index = sensor;
    l.host_id = 7;
    l.frame = PositionFrame::HostRelative as u32;
    l.count = tracks.len() as u32;
    l.tracks[..tracks.len()].copy_from_slice(tracks);
    l
}

fn cpm(tx: u32, reference: [f64; 2], objs: &[Track]) -> Box<Cpm> {
    let mut c = bytemuck::zeroed_box::<Cpm>();
    c.header = FrameHeader::new(SourceKind::Cpm, tx, 10, 1.0);
    c.transmitter_id = tx;
    c.content = CpmContent::Fused as u32;
    c.generation_time_s = 1.0;
    c.reference_position = reference;
    c.count = objs.len() as u32;
    c.objects[..objs.len()].copy_from_slice(objs);
    c
}

fn input<'a>(onboard: &'a [&'a TrackList], cpms: &'a [&'a Cpm]) -> EgoInput<'a> {
    EgoInput {
        tick: 10,
        sim_time_s: 1.0,
        ego_id: 7,
        ego_fix: [1000.0, -1.75],
        ego_velocity: [30.0, 0.0],
        gnss_sigma_m: 0.0,
        onboard,
        cpms,
    }
}

#[test]
fn onboard_lists_fuse_into_absolute_frame() {
    let a = list(0, &[track(1, 20.0, 0.0, 0.5), track(2, -40.0, 3.5, 0.5)]);
    let b = list(1, &[track(5, 20.4, 0.1, 0.5), track(6, -40.2, 3.4, 0.5)]);
    let lists = [&*a, &*b];
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    let mut out = bytemuck::zeroed_box::<FusedList>();
    f.fuse_ego(&input(&lists, &[]), &mut out);
    out.validate().unwrap();
    assert_eq!(out.count, 2);
    assert_eq!(out.frame, PositionFrame::Absolute as u32);
    assert_eq!(out.counters.input_tracks, 4);
    assert_eq!(out.counters.clusters, 2);
    // Canonical order: first member (sensor 0, track 1) comes first.
    let o = &out.objects()[0];
    assert!((o.state[0] - 1020.2).abs() < 1e-9 && (o.state[1] - (-1.75 + 0.05)).abs() < 1e-9);
    let m = out.members_of(o);
    assert_eq!(m.len(), 2);
    assert_eq!(
        (m[0].source_kind, m[0].source_id, m[0].track_id),
        (SourceKind::OnboardSensor as u32, 0, 1)
    );
    assert_eq!((m[1].source_id, m[1].track_id), (1, 5));
}

#[test]
fn ego_relative_frame() {
    let a = list(0, &[track(1, 20.0, 0.0, 0.5)]);
    let c = cpm(9, [1100.0, -1.75], &[track(3, -79.8, 0.0, 0.5)]);
    let lists = [&*a];
    let cpms = [&*c];
    let cfg = FusionConfig {
        frame: "ego-relative".parse().unwrap(),
        ..Default::default()
    };
    let mut f = Fusion::new(&cfg).unwrap();
    let mut out = bytemuck::zeroed_box::<FusedList>();
    f.fuse_ego(&input(&lists, &cpms), &mut out);
    assert_eq!(out.frame, PositionFrame::EgoRelative as u32);
    assert_eq!(out.origin, [1000.0, -1.75]);
    assert_eq!(out.count, 1);
    assert!((out.objects[0].state[0] - 20.1).abs() < 1e-9);
}

#[test]
fn self_reports_removed_with_ego_in_three_cpms() {
    // Three CAVs report the ego (true position 1000, -1.75) with noise, plus
    // an object at 1050; the ego's sensors see the object and a neighbour
    // alongside the ego (2 m away, which must survive).
    let ego = [1000.0, -1.75];
    let onboard = list(0, &[track(1, 50.0, 0.0, 0.5), track(2, 0.0, 3.5, 0.5)]);
    let c1 = cpm(
        11,
        [900.0, -5.25],
        &[track(1, 100.3, 3.4, 1.0), track(2, 150.0, 3.5, 1.0)],
    );
    let c2 = cpm(
        12,
        [1080.0, -1.75],
        &[track(1, -80.2, 0.1, 1.0), track(2, -30.0, 0.0, 1.0)],
    );
    let c3 = cpm(13, [1020.0, 1.75], &[track(7, -19.6, -3.6, 1.0)]);
    let lists = [&*onboard];
    let cpms = [&*c1, &*c2, &*c3];
    for association in crate::config::Association::NAMES {
        let cfg = FusionConfig {
            association: association.parse().unwrap(),
            ..Default::default()
        };
        let mut f = Fusion::new(&cfg).unwrap();
        let mut out = bytemuck::zeroed_box::<FusedList>();
        f.fuse_ego(&input(&lists, &cpms), &mut out);
        out.validate().unwrap();
        for o in out.objects() {
            let d = ((o.state[0] - ego[0]).powi(2) + (o.state[1] - ego[1]).powi(2)).sqrt();
            assert!(
                d > 2.0,
                "{association}: fused object at the ego ({d} m): {:?}",
                o.state
            );
        }
        assert_eq!(out.counters.self_reports_removed, 1, "{association}");
        // The neighbour alongside (onboard track 2) is still there.
        assert!(
            out.objects()
                .iter()
                .any(|o| (o.state[1] - 1.75).abs() < 0.5 && (o.state[0] - 1000.0).abs() < 1.0)
        );
        // The object at 1050 fused from onboard + c1 and c2 track 2.
        assert!(
            out.objects()
                .iter()
                .any(|o| out.members_of(o).len() == 3 && (o.state[0] - 1050.0).abs() < 1.0)
        );
    }
}

/// A gate wider than the road (the sequential assignments without a gate
/// in effect) must not let the ego's track take a CPM object far away into
/// its cluster, which is dropped (docs/model.md §5.1, the self-report
/// radius `fusion.self_report_radius_m`). Before the radius, every
/// associator here absorbed the object at 2000 m into the ego's cluster.
#[test]
fn wide_gates_do_not_let_the_ego_track_absorb_a_far_cpm_object() {
    let onboard = list(0, &[track(1, 50.0, 0.0, 0.5)]);
    // c1 reports the ego (100.3 m ahead of it) and an object at 1400;
    // c2, far ahead, the object at 1400 and one at 2000 that only it sees.
    let c1 = cpm(
        11,
        [900.0, -1.75],
        &[track(1, 100.3, 0.05, 1.0), track(2, 500.0, 0.0, 1.0)],
    );
    let c2 = cpm(
        12,
        [1500.0, -1.75],
        &[track(1, -100.2, 0.0, 1.0), track(2, 500.0, 3.5, 1.0)],
    );
    let lists = [&*onboard];
    let cpms = [&*c1, &*c2];
    for association in crate::config::Association::NAMES {
        for radius in [None, Some(1e5)] {
            let mut cfg = FusionConfig {
                association: association.parse().unwrap(),
                gate_m: 1e5,
                ..Default::default()
            };
            if let Some(r) = radius {
                cfg.self_report_radius_m = r;
            }
            let mut f = Fusion::new(&cfg).unwrap();
            let mut out = bytemuck::zeroed_box::<FusedList>();
            f.fuse_ego(&input(&lists, &cpms), &mut out);
            out.validate().unwrap();
            assert_eq!(out.counters.self_reports_removed, 1, "{association}");
            let far = out
                .objects()
                .iter()
                .any(|o| (o.state[0] - 2000.0).abs() < 1.0 && (o.state[1] - 1.75).abs() < 1.0);
            // With the radius as wide as the gate the object is absorbed
            // again: the test sees the difference the radius makes.
            assert_eq!(far, radius.is_none(), "{association}, radius {radius:?}");
        }
    }
}

/// The study's CPM window keeps the CPM objects placed within it of the
/// ego's fix, in both frames, and fuses the rest of the tick as without it;
/// the received tracks are still counted.
#[test]
fn cpm_window_fuses_only_the_objects_within_it() {
    let onboard = list(0, &[track(1, 50.0, 0.0, 0.5)]);
    // Objects at 1050 (seen by the ego too), 1300 and 1600 (x).
    let c1 = cpm(
        11,
        [900.0, -1.75],
        &[
            track(1, 150.2, 0.0, 1.0),
            track(2, 400.0, 0.0, 1.0),
            track(3, 700.0, 3.5, 1.0),
        ],
    );
    let lists = [&*onboard];
    let cpms = [&*c1];
    for frame in ["absolute", "ego-relative"] {
        let cfg = FusionConfig {
            frame: frame.parse().unwrap(),
            ..Default::default()
        };
        let xs = |window: Option<f64>| {
            let mut f = Fusion::new(&cfg).unwrap();
            f.set_cpm_window(window);
            let mut out = bytemuck::zeroed_box::<FusedList>();
            f.fuse_ego(&input(&lists, &cpms), &mut out);
            out.validate().unwrap();
            assert_eq!(out.counters.input_tracks, 4, "{frame}");
            let mut xs: Vec<i64> = out
                .objects()
                .iter()
                .map(|o| (o.state[0] + out.origin[0]).round() as i64)
                .collect();
            xs.sort();
            xs
        };
        assert_eq!(xs(None), [1050, 1300, 1600], "{frame}");
        assert_eq!(xs(Some(500.0)), [1050, 1300], "{frame}");
        assert_eq!(xs(Some(100.0)), [1050], "{frame}");
        assert!(
            xs(Some(10.0)).len() == 1,
            "{frame}: the onboard track stays"
        );
    }
}

#[test]
fn onboard_only_has_no_ego_track() {
    let onboard = list(0, &[track(1, 0.0, 0.0, 0.5)]);
    let lists = [&*onboard];
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    let mut out = bytemuck::zeroed_box::<FusedList>();
    f.fuse_ego(&input(&lists, &[]), &mut out);
    assert_eq!(out.count, 1);
    assert_eq!(out.counters.self_reports_removed, 0);
}

#[test]
fn no_nan_on_bad_input() {
    let mut bad = vec![track(1, 0.0, 0.0, 0.5); 6];
    bad[0].state[0] = f64::NAN;
    bad[1].cov[5] = f64::INFINITY;
    bad[2].cov = linalg::diag([1.0, -1.0, 1.0, 1.0]); // not PD: repaired
    bad[3].cov[1] = 0.3; // asymmetric: symmetrised
    bad[4].cov = [0.0; 16]; // singular: repaired
    bad[5].state[1] = 1e300; // out of range
    for (k, t) in bad.iter_mut().enumerate() {
        t.track_id = k as u32;
    }
    let a = list(0, &bad);
    let b = list(1, &[track(1, 0.2, 0.0, 0.5)]);
    let lists = [&*a, &*b];
    for fusion in crate::config::FuserKind::NAMES {
        for non_pd in ["repair", "reject"] {
            let cfg = FusionConfig {
                fusion: fusion.parse().unwrap(),
                non_pd: non_pd.parse().unwrap(),
                ..Default::default()
            };
            let mut f = Fusion::new(&cfg).unwrap();
            let mut out = bytemuck::zeroed_box::<FusedList>();
            f.fuse_ego(&input(&lists, &[]), &mut out);
            out.validate().unwrap();
            let r = f.last_reasons();
            assert_eq!(r.non_finite, 2);
            assert_eq!(r.out_of_range, 1);
            assert_eq!(r.asymmetric_repaired, 1);
            if non_pd == "repair" {
                assert_eq!(r.not_pd_repaired, 2);
                assert_eq!(out.counters.rejected_tracks, 3);
            } else {
                assert_eq!(r.not_pd_rejected, 2);
                assert_eq!(out.counters.rejected_tracks, 5);
            }
            for o in out.objects() {
                assert!(o.state.iter().chain(o.cov.iter()).all(|v| v.is_finite()));
            }
        }
    }
}

#[test]
fn own_sensors_fused_with_members_and_labels() {
    let s0 = list(0, &[track(1, 10.0, 0.0, 0.5), track(2, 60.0, 3.5, 0.5)]);
    let s1 = list(1, &[track(9, 10.3, 0.0, 0.5)]);
    let s2 = list(2, &[track(4, 60.2, 3.4, 0.5), track(5, 10.1, 0.1, 0.5)]);
    let lists = [&*s0, &*s1, &*s2];
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    let mut out = bytemuck::zeroed_box::<TrackList>();
    let mut members = ClusterMembers::default();
    f.fuse_own_sensors_with_members(7, 10, 1.0, &lists, &mut out, &mut members);
    out.validate().unwrap();
    assert_eq!(out.count, 2);
    assert_eq!(out.header.source_kind, SourceKind::Fusion as u32);
    assert_eq!(out.frame, PositionFrame::HostRelative as u32);
    assert_eq!(members.len(), 2);
    assert_eq!(members.of(0).len(), 3);
    assert_eq!(members.of(1).len(), 2);
    let mut labels = Vec::new();
    for (l, ids) in lists.iter().zip([[100u32, 200], [100, 0], [200, 300]]) {
        let mut t = bytemuck::zeroed_box::<TruthLabels>();
        t.header = l.header;
        t.count = l.count;
        t.truth_ids[..2].copy_from_slice(&ids);
        labels.push(t);
    }
    let refs: Vec<&TruthLabels> = labels.iter().map(|b| &**b).collect();
    let mut out_labels = bytemuck::zeroed_box::<TruthLabels>();
    members.majority_labels(&refs, &mut out_labels);
    // Cluster 0 = {s0#0 (100), s1#0 (100), s2#1 (300)} -> 100.
    // Cluster 1 = {s0#1 (200), s2#0 (200)} -> 200.
    assert_eq!(out_labels.labels(), &[100, 200]);
}

#[test]
fn late_inputs_dropped_or_predicted() {
    let mut t = track(1, 10.0, 0.0, 0.5);
    t.time_s = 0.9;
    let a = list(0, &[t]);
    let lists = [&*a];
    for (policy, count) in [("drop", 0u32), ("predict", 1)] {
        let cfg = FusionConfig {
            temporal: "timestamp".parse().unwrap(),
            late_policy: policy.parse().unwrap(),
            ..Default::default()
        };
        let mut f = Fusion::new(&cfg).unwrap();
        let mut out = bytemuck::zeroed_box::<FusedList>();
        f.fuse_ego(&input(&lists, &[]), &mut out);
        assert_eq!(out.counters.late_inputs, 1);
        assert_eq!(out.count, count);
        if count == 1 {
            // Object and ego both at 30 m/s: the relative position is unchanged.
            assert!((out.objects[0].state[0] - 1010.0).abs() < 1e-9);
            assert!(out.objects[0].cov[0] > 0.5);
        } else {
            assert_eq!(out.counters.late_dropped, 1);
        }
    }
}

/// Deterministic pseudo-random source for the equivalence test.
struct Lcg(u64);

impl Lcg {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A realistic noisy track of a vehicle at `rel` (relative position) seen
/// from distance `d`; position/velocity correlation, sometimes a
/// (tolerably) asymmetric covariance or a late time stamp.
fn noisy_track(r: &mut Lcg, id: u32, sub: u32, rel: [f64; 2], vel: [f64; 2]) -> Track {
    let d = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt();
    let sp = 0.05 + d / 200.0 * (0.5 + r.uniform());
    let sv = 0.05 + d / 1000.0;
    let (vp, vv) = (sp * sp, sv * sv);
    let c = 0.3 * (r.uniform() - 0.5) * (vp * vv).sqrt();
    let mut cov = linalg::diag([vp, vp * (0.5 + r.uniform()), vv, vv]);
    cov[1] = 0.2 * (r.uniform() - 0.5) * vp;
    cov[4] = cov[1];
    cov[2] = c;
    cov[8] = c;
    if r.uniform() < 0.05 {
        cov[4] *= 1.0 + 1e-12;
    }
    let time_s = if r.uniform() < 0.03 { 0.8 } else { 1.0 };
    Track {
        track_id: id,
        sub_source: sub,
        state: [
            rel[0] + sp * r.normal(),
            rel[1] + sp * r.normal(),
            vel[0] + sv * r.normal(),
            vel[1] + sv * r.normal(),
        ],
        cov,
        time_s,
    }
}

struct RandomFrame {
    onboard: Vec<Box<TrackList>>,
    cpms: Vec<Box<Cpm>>,
    ego_fix: [f64; 2],
    ego_vel: [f64; 2],
}

fn random_frame(seed: u64) -> RandomFrame {
    let mut r = Lcg(seed);
    let lanes = [-5.25, -1.75, 1.75, 5.25];
    let n = 120;
    let veh: Vec<([f64; 2], [f64; 2], bool)> = (0..n)
        .map(|k| {
            let lane = (r.uniform() * 4.0) as usize % 4;
            let x = if k == 0 { 1000.0 } else { r.uniform() * 2000.0 };
            let s = 25.0 + 8.0 * r.uniform();
            let lane = if k == 0 { 1 } else { lane };
            (
                [x, lanes[lane]],
                [if lane < 2 { s } else { -s }, 0.0],
                k == 0 || r.uniform() < 0.5,
            )
        })
        .collect();
    let seen = |r: &mut Lcg, h: usize| -> Vec<usize> {
        (0..n)
            .filter(|&j| {
                j != h
                    && (veh[j].0[0] - veh[h].0[0]).hypot(veh[j].0[1] - veh[h].0[1]) < 200.0
                    && r.uniform() < 0.7
            })
            .collect()
    };
    let gnss = |r: &mut Lcg, p: [f64; 2]| [p[0] + 2.0 * r.normal(), p[1] + 2.0 * r.normal()];
    let ego_fix = gnss(&mut r, veh[0].0);
    let mut onboard = Vec::new();
    for s in 0..5u32 {
        let vis = seen(&mut r, 0);
        let tracks: Vec<Track> = vis
            .iter()
            .enumerate()
            .map(|(k, &j)| {
                let rel = [veh[j].0[0] - veh[0].0[0], veh[j].0[1] - veh[0].0[1]];
                // Track ids not in list order sometimes (canonical sort).
                let id = if s == 3 { 1000 - k as u32 } else { k as u32 };
                noisy_track(&mut r, id, 0, rel, veh[j].1)
            })
            .collect();
        let mut l = list(s, &tracks);
        l.host_id = 0;
        onboard.push(l);
    }
    let mut cpms = Vec::new();
    for tx in 1..n {
        if !veh[tx].2 || (veh[tx].0[0] - veh[0].0[0]).abs() > 600.0 {
            continue;
        }
        let raw = r.uniform() < 0.2;
        let vis = seen(&mut r, tx);
        let objs: Vec<Track> = vis
            .iter()
            .take(MAX_TRACKS_TEST)
            .enumerate()
            .map(|(k, &j)| {
                let rel = [veh[j].0[0] - veh[tx].0[0], veh[j].0[1] - veh[tx].0[1]];
                let sub = if raw { (k % 3) as u32 } else { 0 };
                noisy_track(&mut r, k as u32, sub, rel, veh[j].1)
            })
            .collect();
        let mut c = cpm(tx as u32, gnss(&mut r, veh[tx].0), &objs);
        if raw {
            c.content = CpmContent::Raw as u32;
        }
        cpms.push(c);
    }
    RandomFrame {
        onboard,
        cpms,
        ego_fix,
        ego_vel: veh[0].1,
    }
}

const MAX_TRACKS_TEST: usize = 256;

fn close_to(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= tol * x.abs().max(y.abs()).max(1.0))
}

/// Tolerance of the optimised-vs-reference comparison: 1e-9 where both
/// compute the same closed form; for the CI family 1e-6, because both run
/// the weight optimiser to its stopping rule (relative change of the
/// criterion below `ci_tolerance` = 1e-9) along paths that differ in
/// round-off (separable 2x2 form, sort-free projection), and at a flat
/// minimum a criterion tolerance of 1e-9 leaves the weights, hence the
/// fused state, free at the order of its square root times the spread of
/// the inputs (observed: 2e-7 m). The criterion itself is checked to 1e-9.
fn tolerance_for(fusion: FuserKind) -> f64 {
    if fusion.as_str().starts_with("ci") {
        1e-6
    } else {
        1e-9
    }
}

fn assert_same_fused_to(a: &FusedList, b: &FusedList, what: &str, tol: f64) {
    assert_eq!(a.count, b.count, "{what}: cluster count");
    assert_eq!(a.member_count, b.member_count, "{what}: member count");
    assert_eq!(a.counters, b.counters, "{what}: counters");
    assert_eq!(a.members, b.members, "{what}: members");
    for (k, (x, y)) in a.objects().iter().zip(b.objects()).enumerate() {
        assert_eq!(
            (x.member_offset, x.member_count),
            (y.member_offset, y.member_count),
            "{what}: cluster {k}"
        );
        assert!(
            close_to(&x.state, &y.state, tol),
            "{what}: cluster {k} state"
        );
        assert!(close_to(&x.cov, &y.cov, tol), "{what}: cluster {k} cov");
        let (ta, tb) = (x.cov[0] + x.cov[5], y.cov[0] + y.cov[5]);
        assert!(
            (ta - tb).abs() <= 1e-9 * tb.abs().max(1.0),
            "{what}: cluster {k} position trace {ta} vs {tb}"
        );
    }
}

/// The optimised stage equals the reference (previous) implementation on
/// random realistic frames, for every association x fusion pair and both
/// gates: identical clusters and members, states and covariances within
/// [`tolerance_for`] (1e-9 relative; 1e-6 for the CI family, whose
/// position trace must still agree to 1e-9).
#[test]
fn optimised_path_equals_reference() {
    let frames: Vec<RandomFrame> = (0..3).map(|k| random_frame(77 + k)).collect();
    let mut out_a = bytemuck::zeroed_box::<FusedList>();
    let mut out_b = bytemuck::zeroed_box::<FusedList>();
    let mut own_a = bytemuck::zeroed_box::<TrackList>();
    let mut own_b = bytemuck::zeroed_box::<TrackList>();
    let (mut mem_a, mut mem_b) = (ClusterMembers::default(), ClusterMembers::default());
    let mut configs = Vec::new();
    for assoc in crate::config::Association::NAMES {
        for fu in crate::config::FuserKind::NAMES {
            configs.push(FusionConfig {
                association: assoc.parse().unwrap(),
                fusion: fu.parse().unwrap(),
                ..Default::default()
            });
        }
    }
    configs.push(FusionConfig {
        gate: "mahalanobis".parse().unwrap(),
        ..Default::default()
    });
    configs.push(FusionConfig {
        temporal: "timestamp".parse().unwrap(),
        late_policy: "predict".parse().unwrap(),
        cam: true,
        ..Default::default()
    });
    configs.push(FusionConfig {
        frame: "ego-relative".parse().unwrap(),
        ..Default::default()
    });
    let n_configs = configs.len();
    for (k, cfg) in configs.iter().enumerate() {
        // the last one also on the all-pairs search
        let search = if k + 1 == n_configs {
            CandidateSearch::AllPairs
        } else {
            CandidateSearch::Sweep
        };
        let mut a = Fusion::new(cfg).unwrap().with_candidate_search(search);
        let mut b = Fusion::new_reference(cfg).unwrap();
        let what = format!("{} + {} ({})", cfg.association, cfg.fusion, cfg.gate);
        for f in &frames {
            let onboard: Vec<&TrackList> = f.onboard.iter().map(|l| &**l).collect();
            let cpms: Vec<&Cpm> = f.cpms.iter().map(|c| &**c).collect();
            let mut inp = input(&onboard, &cpms);
            inp.ego_id = 0;
            inp.ego_fix = f.ego_fix;
            inp.ego_velocity = f.ego_vel;
            inp.gnss_sigma_m = 2.0;
            a.fuse_ego(&inp, &mut out_a);
            b.fuse_ego(&inp, &mut out_b);
            assert!(out_a.count > 20, "{what}: realistic frame");
            let tol = tolerance_for(cfg.fusion);
            assert_same_fused_to(&out_a, &out_b, &what, tol);
            assert_eq!(a.last_reasons(), b.last_reasons(), "{what}: reasons");
            a.fuse_own_sensors_with_members(0, 10, 1.0, &onboard, &mut own_a, &mut mem_a);
            b.fuse_own_sensors_with_members(0, 10, 1.0, &onboard, &mut own_b, &mut mem_b);
            assert_eq!(own_a.count, own_b.count, "{what}: own count");
            assert_eq!(mem_a, mem_b, "{what}: own members");
            for (x, y) in own_a.tracks().iter().zip(own_b.tracks()) {
                assert!(
                    close_to(&x.state, &y.state, tol) && close_to(&x.cov, &y.cov, tol),
                    "{what}: own"
                );
            }
        }
    }
}

#[test]
fn over_capacity_keeps_the_nearest_clusters() {
    use ipc_types::{MAX_CLUSTERS, MAX_MEMBERS};
    // Members bound: n CPMs each report the same 256 objects (one every
    // 10 m ahead of the ego, exact positions): 256 clusters of n tracks >
    // MAX_MEMBERS; the nearest clusters that fit are kept.
    // (Track ids run from far to near, so the canonical order alone would
    // keep the farthest.)
    let objs: Vec<Track> = (0..256)
        .map(|k| track(k, 10.0 * (256 - k) as f64, 0.0, 0.5))
        .collect();
    let n = (MAX_MEMBERS / 256 + 1) as u32;
    let cpms: Vec<Box<Cpm>> = (0..n)
        .map(|tx| cpm(100 + tx, [1000.0, -1.75], &objs))
        .collect();
    let refs: Vec<&Cpm> = cpms.iter().map(|c| &**c).collect();
    let mut f = Fusion::new(&FusionConfig::default()).unwrap();
    let mut out = bytemuck::zeroed_box::<FusedList>();
    f.fuse_ego(&input(&[], &refs), &mut out);
    out.validate().unwrap();
    let fit = MAX_MEMBERS / n as usize;
    assert_eq!(out.count as usize, fit);
    assert_eq!(out.overflow as usize, 256 - fit);
    let far = out
        .objects()
        .iter()
        .map(|o| o.state[0] - 1000.0)
        .fold(0.0, f64::max);
    assert!(
        (far - 10.0 * fit as f64).abs() < 1e-9,
        "farthest kept {far}"
    );
    // Clusters bound: m CPMs of 256 distinct objects each, 256 m singletons
    // > MAX_CLUSTERS: the nearest MAX_CLUSTERS are kept, in canonical order.
    let m = (MAX_CLUSTERS / 256 + 2) as u32;
    let cpms: Vec<Box<Cpm>> = (0..m)
        .map(|tx| {
            let o: Vec<Track> = (0..256)
                .map(|k| track(k, 10.0 * (m * k + tx + 1) as f64, 0.0, 0.5))
                .collect();
            cpm(200 + tx, [1000.0, -1.75], &o)
        })
        .collect();
    let refs: Vec<&Cpm> = cpms.iter().map(|c| &**c).collect();
    f.fuse_ego(&input(&[], &refs), &mut out);
    out.validate().unwrap();
    assert_eq!(out.count as usize, MAX_CLUSTERS);
    assert_eq!(out.overflow as usize, 256 * m as usize - MAX_CLUSTERS);
    let mut xs: Vec<f64> = out.objects().iter().map(|o| o.state[0] - 1000.0).collect();
    xs.sort_by(f64::total_cmp);
    let want: Vec<f64> = (1..=MAX_CLUSTERS).map(|k| 10.0 * k as f64).collect();
    assert!(xs.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-9));
}

/// One own-fusion call on both stages: the same output list (bit for bit),
/// members, counters and reasons.
fn assert_same_own_fusion(fast: &mut Fusion, slow: &mut Fusion, lists: &[&TrackList], what: &str) {
    let (mut a, mut b) = (
        bytemuck::zeroed_box::<TrackList>(),
        bytemuck::zeroed_box::<TrackList>(),
    );
    let (mut ma, mut mb) = (ClusterMembers::default(), ClusterMembers::default());
    fast.fuse_own_sensors_with_members(7, 10, 1.0, lists, &mut a, &mut ma);
    slow.fuse_own_sensors_with_members(7, 10, 1.0, lists, &mut b, &mut mb);
    assert!(
        bytemuck::bytes_of(&*a) == bytemuck::bytes_of(&*b),
        "{what}: lists differ ({} vs {} tracks)",
        a.count,
        b.count
    );
    let all = |m: &ClusterMembers| (0..m.len()).map(|k| m.of(k).to_vec()).collect::<Vec<_>>();
    assert_eq!(all(&ma), all(&mb), "{what}");
    assert_eq!(fast.last_counters(), slow.last_counters(), "{what}");
    assert_eq!(fast.last_reasons(), slow.last_reasons(), "{what}");
}

/// Own fusion of identical lists (sensors at one mount without noise): the
/// shortcut gives the general path's output bit for bit (tracks, members,
/// counters, reasons), and takes the general path when its conditions fail
/// (two tracks at one position, lists that differ, another associator).
#[test]
fn identical_own_lists_equal_the_general_path() {
    let mut r = Lcg(17);
    let mut taken_cases = 0;
    for case in 0..60 {
        let n = 1 + case % 25;
        let mut tracks: Vec<Track> = (0..n)
            .map(|k| {
                let x = -200.0 + 400.0 * r.uniform();
                let var = 0.01 + r.uniform();
                let mut t = track(1000 - 7 * k as u32, x, -5.25 + 3.5 * (k % 4) as f64, var);
                t.cov[2] = 0.3 * var;
                t.cov[8] = 0.3 * var;
                t
            })
            .collect();
        if n > 3 {
            // a neighbour 1.5 m ahead of track 0
            let mut t = tracks[0];
            t.track_id = 5;
            t.state[0] += 1.5;
            tracks.push(t);
        }
        match case % 6 {
            1 => tracks[0].state[1] = f64::NAN,
            2 => tracks[0].cov[4] += 1e-3,
            3 => tracks[0].cov[10] = -1.0,
            _ => {}
        }
        let twin = case % 12 == 6 && n > 1;
        if twin {
            tracks[1].state[0] = tracks[0].state[0];
            tracks[1].state[1] = tracks[0].state[1];
        }
        let lists: Vec<Box<TrackList>> = (0..5)
            .map(|s| list(if case % 7 == 5 { 0 } else { 4 - s }, &tracks))
            .collect();
        let mut refs: Vec<&TrackList> = lists.iter().map(|b| &**b).collect();
        let mut other = list(9, &tracks);
        if case % 11 == 3 {
            other.tracks[0].state[0] += 1e-9;
            refs[2] = &other;
        }
        for assoc in ["greedy", "hungarian"] {
            let cfg = FusionConfig {
                association: assoc.parse().unwrap(),
                ..FusionConfig::default()
            };
            let mut fast = Fusion::new(&cfg).unwrap();
            let mut slow = Fusion::new(&cfg).unwrap().without_shortcuts();
            assert_same_own_fusion(&mut fast, &mut slow, &refs, &format!("case {case} {assoc}"));
            let expect = assoc == "greedy" && !twin && case % 11 != 3;
            assert_eq!(
                fast.identical_list_calls(),
                expect as u64,
                "case {case} {assoc}"
            );
            taken_cases += fast.identical_list_calls();
        }
    }
    assert!(taken_cases > 40, "{taken_cases}");
}

/// Own fusion of aligned lists (one vehicle's sensors: the same objects at
/// the same list positions, independent noise): the aligned-lists check
/// gives the general path's output bit for bit (tracks, members, counters,
/// reasons) whenever it answers, and declines when the copies of one
/// object are not closer to each other than to any other object's (large
/// noise, close neighbours), when one list is out of order, shorter, or
/// holds a rejected track.
#[test]
fn aligned_own_lists_equal_the_general_path() {
    let mut r = Lcg(41);
    let (mut taken, mut declined) = (0u64, 0u64);
    let mut taken_by_sigma = [0u64; 5];
    for case in 0..150 {
        let n = 1 + case % 19;
        let sigma: f64 = [0.02, 0.1, 0.4, 1.2, 3.0][case % 5];
        let truth: Vec<[f64; 2]> = (0..n)
            .map(|k| {
                let x = -200.0 + 400.0 * r.uniform();
                // a close neighbour now and then (1-2 m ahead of object 0)
                if k == 1 && case % 3 == 0 {
                    return [0.0, 0.0];
                }
                [x, -5.25 + 3.5 * (k % 4) as f64]
            })
            .collect();
        let mut truth = truth;
        if n > 1 && case % 3 == 0 {
            truth[1] = [truth[0][0] + 1.0 + r.uniform(), truth[0][1]];
        }
        let var = (sigma * sigma).max(1e-4);
        let mut lists: Vec<Box<TrackList>> = (0..5)
            .map(|s| {
                let tracks: Vec<Track> = truth
                    .iter()
                    .enumerate()
                    .map(|(k, p)| {
                        let x = p[0] + sigma * r.normal();
                        let y = p[1] + sigma * r.normal();
                        track(100 + k as u32, x, y, var)
                    })
                    .collect();
                list(4 - s as u32, &tracks)
            })
            .collect();
        match case % 10 {
            7 if n > 2 => {
                // one list out of order
                let l = &mut lists[2];
                l.tracks.swap(0, n - 1);
            }
            8 if n > 1 => lists[3].count -= 1,
            9 => lists[1].tracks[0].state[0] = f64::NAN,
            _ => {}
        }
        let refs: Vec<&TrackList> = lists.iter().map(|b| &**b).collect();
        let mut fast = Fusion::new(&FusionConfig::default()).unwrap();
        let mut slow = Fusion::new(&FusionConfig::default())
            .unwrap()
            .without_shortcuts();
        assert_same_own_fusion(&mut fast, &mut slow, &refs, &format!("case {case}"));
        let hit = fast.aligned_list_calls();
        if case % 10 == 8 && n > 1 || case % 10 == 9 {
            assert_eq!(hit, 0, "case {case}: not aligned, the check must decline");
        }
        taken += hit;
        declined += 1 - hit;
        taken_by_sigma[case % 5] += hit;
    }
    // the small-noise cases are answered, the large-noise ones mostly not
    assert!(taken_by_sigma[0] >= 20, "{taken_by_sigma:?}");
    assert!(taken_by_sigma[4] <= 10, "{taken_by_sigma:?}");
    assert!(
        taken > 40 && declined > 40,
        "taken {taken} declined {declined}"
    );
}

/// The own fusion's covariance memo (one object's tracks in every sensor
/// list at the same position, with the same covariance) changes nothing:
/// the same output, members, counters and reasons as the intake without it,
/// on lists whose states differ but whose covariances repeat by position,
/// with asymmetric, non-positive-definite, non-finite, out-of-range and
/// signed-zero covariances, under both non-PD policies.
#[test]
fn own_intake_memo_equals_add_track() {
    let mut r = Lcg(29);
    for case in 0..80 {
        let n = 1 + case % 20;
        let covs: Vec<[f64; 16]> = (0..n)
            .map(|k| {
                let v = 0.01 + r.uniform();
                let mut c = linalg::diag([v, v, 0.02, 0.02]);
                c[2] = 0.3 * v;
                c[8] = 0.3 * v;
                match (case + k) % 9 {
                    1 => c[4] = 1e-3,
                    2 => c[10] = -1.0,
                    3 => c[15] = f64::INFINITY,
                    4 => c[0] = 1e12,
                    5 => c[1] = -0.0,
                    _ => {}
                }
                c
            })
            .collect();
        let lists: Vec<Box<TrackList>> = (0..5)
            .map(|s| {
                let tracks: Vec<Track> = covs
                    .iter()
                    .enumerate()
                    .map(|(k, c)| {
                        let mut t = track(k as u32, 10.0 * k as f64 + r.normal(), r.normal(), 1.0);
                        t.cov = if (s + k) % 4 == 3 {
                            linalg::diag([2.0; 4])
                        } else {
                            *c
                        };
                        if (case + s + k) % 13 == 0 {
                            t.state[2] = f64::NAN;
                        }
                        t
                    })
                    .collect();
                list(s as u32, &tracks)
            })
            .collect();
        let refs: Vec<&TrackList> = lists.iter().map(|b| &**b).collect();
        for non_pd in ["repair", "reject"] {
            let cfg = FusionConfig {
                non_pd: non_pd.parse().unwrap(),
                ..FusionConfig::default()
            };
            let mut fast = Fusion::new(&cfg).unwrap();
            let mut slow = Fusion::new(&cfg).unwrap().without_shortcuts();
            // twice: the memo carried over from the first call must not matter
            for _ in 0..2 {
                assert_same_own_fusion(
                    &mut fast,
                    &mut slow,
                    &refs,
                    &format!("case {case} {non_pd}"),
                );
            }
        }
    }
}
