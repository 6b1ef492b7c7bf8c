//! Crate-level tests: hand-built scenes (geometry), properties, noise
//! statistics and the tracking life cycle through [`SensingShard`].

#![allow(clippy::needless_range_loop)] // index loops mirror the maths

use ipc_types::{
    FLAG_CAV, FLAG_EGO, FLAG_TRUCK, FrameHeader, GroundTruthFrame, SourceKind, TICK_S, Validate,
    VehicleState,
};
use proptest::prelude::*;

use crate::config::{FilterMotion, NoiseModel, SensingConfig, VisibilityRuleKind};
use crate::noise::NoiseStream;
use crate::shard::{SensingShard, ShardSpec, all_perceivers, measure};
use crate::visibility::{Scene, Visibility, VisibilityEngine, rule_of};

/// Scene builder for tests.
pub(crate) mod scene {
    use super::*;

    /// A passenger car (4.5 m x 1.8 m) heading +x at 30 m/s.
    pub fn car(id: u32, x: f64, y: f64) -> VehicleState {
        VehicleState {
            id,
            flags: 0,
            lane: lane_of(y),
            _pad: 0,
            x,
            y,
            vx: 30.0,
            vy: 0.0,
            heading: 0.0,
            length: 4.5,
            width: 1.8,
        }
    }

    /// A truck (12 m x 2.5 m) heading +x at 25 m/s.
    pub fn truck(id: u32, x: f64, y: f64) -> VehicleState {
        VehicleState {
            flags: FLAG_TRUCK,
            vx: 25.0,
            length: 12.0,
            width: 2.5,
            ..car(id, x, y)
        }
    }

    /// `v` as the ego (a CAV).
    pub fn ego(v: VehicleState) -> VehicleState {
        VehicleState {
            flags: v.flags | FLAG_EGO | FLAG_CAV,
            ..v
        }
    }

    /// `v` as a CAV.
    pub fn cav(v: VehicleState) -> VehicleState {
        VehicleState {
            flags: v.flags | FLAG_CAV,
            ..v
        }
    }

    fn lane_of(y: f64) -> u32 {
        (((y + 5.25) / 3.5).round().clamp(0.0, 3.0)) as u32
    }

    /// A valid frame of `vs` at `tick`; the ego is the first vehicle
    /// flagged ego (else the first vehicle).
    pub fn frame(vs: &[VehicleState], tick: u64) -> Box<GroundTruthFrame> {
        let mut f = bytemuck::zeroed_box::<GroundTruthFrame>();
        f.header = FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * TICK_S);
        f.count = vs.len() as u32;
        f.ego_id = vs
            .iter()
            .find(|v| v.is_ego())
            .or(vs.first())
            .map_or(0, |v| v.id);
        f.vehicles[..vs.len()].copy_from_slice(vs);
        f
    }
}

use scene::*;

fn cfg(visibility: &str) -> SensingConfig {
    SensingConfig {
        visibility: VisibilityRuleKind::parse(visibility).unwrap(),
        ..Default::default()
    }
}

fn sees(visibility: &str, vs: &[VehicleState], host: u32, target: u32) -> bool {
    let gt = frame(vs, 0);
    let v = Visibility::compute(&cfg(visibility), &gt, &[host]).unwrap();
    let all: Vec<bool> = (0..5)
        .map(|s| v.visible(host, s).contains(&target))
        .collect();
    assert!(
        all.iter().all(|&b| b == all[0]),
        "sensors at the same mount agree"
    );
    all[0]
}

fn fraction(vs: &[VehicleState], host: u32, target: u32) -> f64 {
    let scene = Scene::new(vs);
    let h = scene.index_of(host).unwrap();
    let t = scene.index_of(target).unwrap();
    let hv = &vs[h];
    scene.visible_fraction([hv.x, hv.y], h, t, 1000)
}

// ---------------------------------------------------------------- geometry

#[test]
fn car_directly_behind_truck_is_hidden() {
    let vs = [
        ego(car(1, 0.0, -1.75)),
        truck(2, 20.0, -1.75),
        car(3, 40.0, -1.75),
    ];
    assert!(!sees("center", &vs, 1, 3));
    assert!(
        !sees("corner", &vs, 1, 3),
        "the truck is wider than the car"
    );
    assert_eq!(fraction(&vs, 1, 3), 0.0);
    assert!(sees("center", &vs, 1, 2), "the truck itself is visible");
    // without the truck the car is visible
    assert!(sees("center", &[vs[0], vs[2]], 1, 3));
}

#[test]
fn half_hidden_car_corner_yes_center_no_fraction_about_half() {
    // The occluder's upper edge is at y = 0.025 (50 m ahead); the target's
    // centre line y = 0 is blocked, its upper half is free. Hand-computed
    // covered angle: from the target's lower extreme -atan(0.9/97.75) up to
    // atan(0.025/47.75), i.e. 0.528 of the extent: visible 0.472.
    let vs = [
        ego(car(1, 0.0, 0.0)),
        car(2, 50.0, 0.025 - 0.9),
        car(3, 100.0, 0.0),
    ];
    assert!(!sees("center", &vs, 1, 3));
    assert!(sees("corner", &vs, 1, 3));
    let f = fraction(&vs, 1, 3);
    let half_ext = (0.9f64 / 97.75).atan();
    let expect = (half_ext - (0.025f64 / 47.75).atan()) / (2.0 * half_ext);
    assert!(
        (f - expect).abs() < 0.005,
        "fraction {f}, expected {expect}"
    );
    assert!((f - 0.5).abs() < 0.05);
    assert!(sees("fraction:0.4", &vs, 1, 3));
    assert!(!sees("fraction:0.6", &vs, 1, 3));
}

#[test]
fn range_boundary_200_m() {
    for (dx, inside) in [
        (199.9, true),
        (200.0, true),
        (200.1, false),
        (-199.9, true),
        (-200.1, false),
    ] {
        let vs = [ego(car(1, 1000.0, -1.75)), car(2, 1000.0 + dx, -1.75)];
        assert_eq!(sees("center", &vs, 1, 2), inside, "dx = {dx}");
    }
    // diagonal: 3.5 m across, so the range limit in x is sqrt(200^2 - 3.5^2)
    let lim = (200.0f64 * 200.0 - 3.5 * 3.5).sqrt();
    assert!(sees(
        "center",
        &[ego(car(1, 0.0, -1.75)), car(2, lim - 0.01, 1.75)],
        1,
        2
    ));
    assert!(!sees(
        "center",
        &[ego(car(1, 0.0, -1.75)), car(2, lim + 0.01, 1.75)],
        1,
        2
    ));
}

#[test]
fn a_vehicle_never_sees_itself() {
    let vs: Vec<VehicleState> = (0..40)
        .map(|i| cav(car(i, i as f64 * 9.0, -5.25 + 3.5 * (i % 4) as f64)))
        .collect();
    let gt = frame(&vs, 0);
    for rule in ["center", "corner", "fraction:0.5"] {
        let v = Visibility::compute(&cfg(rule), &gt, &all_perceivers(&gt)).unwrap();
        assert_eq!(v.perceivers.len(), 40);
        for p in &v.perceivers {
            for s in &p.sensors {
                assert!(
                    !s.visible.contains(&p.host_id),
                    "{rule}: {} sees itself",
                    p.host_id
                );
                assert!(!s.visible.is_empty(), "neighbours are visible");
            }
        }
    }
}

#[test]
fn opposite_lanes_and_mount_offsets() {
    // A car in the opposite direction, heading pi, is seen across the road.
    let mut other = car(2, 60.0, 5.25);
    other.heading = std::f64::consts::PI;
    other.vx = -30.0;
    assert!(sees("center", &[ego(car(1, 0.0, -5.25)), other], 1, 2));
    // Sensor 1 mounted 2 m to the left sees past an occluder that sensor 0
    // (at the centre) cannot: the occluder covers y in [-0.9, 0.9] at x=10.
    let vs = [ego(car(1, 0.0, 0.0)), car(2, 10.0, 0.0), car(3, 30.0, 2.0)];
    let c = SensingConfig {
        sensors: 2,
        mount_offsets: vec![[0.0, 0.0], [0.0, 2.0]],
        ..Default::default()
    };
    let gt = frame(&vs, 0);
    let v = Visibility::compute(&c, &gt, &[1]).unwrap();
    assert!(!v.visible(1, 0).contains(&3));
    assert!(v.visible(1, 1).contains(&3));
    assert_eq!(v.perceiver(1).unwrap().sensors[1].position, [0.0, 2.0]);
}

#[test]
fn unknown_perceiver_is_an_error() {
    let gt = frame(&[ego(car(1, 0.0, 0.0))], 3);
    let e = Visibility::compute(&SensingConfig::default(), &gt, &[9]).unwrap_err();
    assert!(e.to_string().contains("perceiver 9"), "{e}");
}

// -------------------------------------------------------------- properties

fn arb_vehicle(id: u32) -> impl Strategy<Value = VehicleState> {
    (
        0.0..120.0f64,
        0u32..4,
        -0.3..0.3f64,
        any::<bool>(),
        any::<bool>(),
        -0.5..0.5f64,
    )
        .prop_map(move |(x, lane, dy, is_truck, reverse, dh)| {
            let y = -5.25 + 3.5 * lane as f64 + dy;
            let mut v = if is_truck {
                truck(id, x, y)
            } else {
                car(id, x, y)
            };
            v.heading = dh * 0.2 + if reverse { std::f64::consts::PI } else { 0.0 };
            v
        })
}

fn arb_scene(n: usize) -> impl Strategy<Value = Vec<VehicleState>> {
    (0..n as u32)
        .map(arb_vehicle)
        .collect::<Vec<_>>()
        .prop_map(|mut vs| {
            vs[0].flags |= FLAG_EGO | FLAG_CAV;
            vs
        })
}

fn visible_sets(c: &SensingConfig, vs: &[VehicleState]) -> Vec<Vec<u32>> {
    let gt = frame(vs, 0);
    let ids: Vec<u32> = vs.iter().map(|v| v.id).collect();
    let v = Visibility::compute(c, &gt, &ids).unwrap();
    v.perceivers
        .iter()
        .map(|p| p.sensors[0].visible.clone())
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn adding_an_occluder_never_reveals(vs in arb_scene(14), extra in arb_vehicle(1000)) {
        for rule in ["center", "corner", "fraction:0.3"] {
            let mut c = cfg(rule);
            c.sensors = 1;
            let before = visible_sets(&c, &vs);
            let mut more = vs.clone();
            more.push(extra);
            let after = visible_sets(&c, &more);
            for (b, a) in before.iter().zip(&after) {
                for id in a.iter().filter(|&&id| id != 1000) {
                    prop_assert!(b.contains(id), "{}: {} became visible", rule, id);
                }
            }
        }
    }

    /// `segment_blocked` (x slice and y-band rejection) equals the plain
    /// slab test against every other footprint, for segments between
    /// vehicle centres and corners and to arbitrary points across the
    /// lanes, on scenes with trucks and turned vehicles.
    #[test]
    fn segment_blocked_equals_testing_every_footprint(
        vs in arb_scene(16),
        ends in prop::collection::vec((0.0..120.0f64, -8.0..8.0f64), 8),
    ) {
        let scene = Scene::new(&vs);
        let mut pts: Vec<([f64; 2], usize)> = Vec::new();
        for (i, v) in vs.iter().enumerate() {
            pts.push(([v.x, v.y], i));
            pts.push((scene.rect(i).corners()[i % 4], i));
        }
        for &(x, y) in &ends {
            pts.push(([x, y], usize::MAX));
        }
        let mut blocked = 0;
        for &(a, ia) in &pts {
            for &(b, ib) in &pts {
                let want = (0..vs.len())
                    .filter(|&k| k != ia && k != ib)
                    .any(|k| scene.rect(k).hits_segment(a, b));
                prop_assert_eq!(scene.segment_blocked(a, b, [ia, ib]), want);
                blocked += usize::from(want);
            }
        }
        prop_assert!(blocked > 0);
    }

    #[test]
    fn sorted_index_matches_brute_force(vs in arb_scene(20)) {
        for rule in ["center", "corner", "fraction:0.5"] {
            let mut c = cfg(rule);
            c.sensors = 1;
            let fast = visible_sets(&c, &vs);
            let gt = frame(&vs, 0);
            let ids: Vec<u32> = vs.iter().map(|v| v.id).collect();
            let mut brute = Visibility::default();
            VisibilityEngine::new(&c)
                .unwrap()
                .brute_force()
                .compute_into(&gt, &ids, &mut brute)
                .unwrap();
            let brute: Vec<Vec<u32>> = brute
                .perceivers
                .iter()
                .map(|p| p.sensors[0].visible.clone())
                .collect();
            prop_assert_eq!(fast, brute);
        }
    }

    #[test]
    fn center_agrees_with_point_sampling(vs in arb_scene(12)) {
        // Brute force: 1 cm steps along each segment, point-in-rectangle
        // against every other footprint. A sampled hit is a true hit, so
        // `center` must call it hidden; a `center` block that sampling misses
        // must be a chord shorter than two steps (a clipped corner).
        let step = 0.01;
        let rects: Vec<_> = vs.iter().map(crate::geometry::Rect::of).collect();
        let rule = rule_of(&cfg("center"));
        let scene = Scene::new(&vs);
        for h in 0..vs.len() {
            let a = rects[h].c;
            for t in (0..vs.len()).filter(|&t| t != h) {
                let b = rects[t].c;
                let len = crate::geometry::dist(a, b);
                let n = (len / step).ceil() as usize;
                let sampled = (0..=n).any(|k| {
                    let s = k as f64 / n as f64;
                    let p = [a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s];
                    (0..vs.len()).filter(|&o| o != h && o != t).any(|o| rects[o].contains(p))
                });
                let visible = rule.visible(&scene, a, h, t);
                if sampled {
                    prop_assert!(!visible, "sampled hit but center says visible ({h}->{t})");
                } else if !visible {
                    let d = [b[0] - a[0], b[1] - a[1]];
                    let back = [-d[0], -d[1]];
                    let chord = (0..vs.len()).filter(|&o| o != h && o != t).filter_map(|o| {
                        let t0 = rects[o].entry(a, d, 0.0, 1.0)?;
                        let t1 = 1.0 - rects[o].entry(b, back, 0.0, 1.0)?;
                        Some((t1 - t0) * len)
                    }).fold(0.0, f64::max);
                    prop_assert!(chord < 2.0 * step, "blocked by a chord of {chord} m that sampling missed");
                }
            }
        }
    }
}

// ------------------------------------------------------------------- noise

/// Sample std of `n` draws of N(0, sigma^2) lies in sigma * (1 +- z /
/// sqrt(2 (n - 1))) with z = 4 (normal approximation of the chi-square
/// distribution of (n - 1) s^2 / sigma^2; false alarm < 1e-4 per check).
fn assert_std(samples: &[f64], sigma: f64, what: &str) {
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<f64>() / n;
    let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let s = var.sqrt();
    let tol = 4.0 / (2.0 * (n - 1.0)).sqrt();
    assert!(
        (s / sigma - 1.0).abs() < tol,
        "{what}: std {s}, expected {sigma} (+- {:.4} rel)",
        tol
    );
    assert!(mean.abs() < 4.0 * sigma / n.sqrt(), "{what}: mean {mean}");
}

#[test]
fn noise_std_matches_model_at_several_distances() {
    // 100k draws per component pair: relative tolerance 0.9 %, so the
    // high model's 0.01 m offset (2 % at 10 m) and a swapped pos/vel formula
    // would both fail.
    let host = car(1, 0.0, 0.0);
    for model in [NoiseModel::Low, NoiseModel::High] {
        for d in [10.0, 50.0, 120.0, 199.0] {
            let obj = car(2, d, 0.0);
            let (mut ep, mut ev) = (Vec::new(), Vec::new());
            for tick in 0..10_000u64 {
                let mut rng = NoiseStream::new(42, 1, tick);
                for s in 0..5 {
                    let (z, sp, sv) = measure(model, &mut rng, s, [0.0, 0.0], &host, &obj);
                    assert_eq!((sp, sv), model.sigmas(d));
                    ep.push(z[0] - d);
                    ep.push(z[1]);
                    ev.push(z[2] - 30.0);
                    ev.push(z[3]);
                }
            }
            let (sp, sv) = match model {
                NoiseModel::Low => (d / 1000.0, d / 1000.0),
                NoiseModel::High => (0.01 + d / 20.0, d / 1000.0),
                NoiseModel::None => unreachable!(),
            };
            assert_std(&ep, sp, &format!("{model:?} pos at {d} m"));
            assert_std(&ev, sv, &format!("{model:?} vel at {d} m"));
        }
    }
}

#[test]
fn noise_levels_share_draws_and_sensors_are_independent() {
    let host = car(1, 0.0, 0.0);
    let obj = car(2, 100.0, 0.0);
    let mut a = NoiseStream::new(7, 1, 3);
    let (lo, _, _) = measure(NoiseModel::Low, &mut a, 2, [0.0, 0.0], &host, &obj);
    let (hi, _, _) = measure(NoiseModel::High, &mut a, 2, [0.0, 0.0], &host, &obj);
    // same standard normal, scaled: (hi - truth) / 5.01 == (lo - truth) / 0.1
    assert!(((hi[0] - 100.0) / 5.01 - (lo[0] - 100.0) / 0.1).abs() < 1e-9);
    let (other, _, _) = measure(NoiseModel::Low, &mut a, 3, [0.0, 0.0], &host, &obj);
    assert_ne!(other[0], lo[0]);
}

// ---------------------------------------------------------------- tracking

/// Ego at x0 + 30 t, a car 40 m ahead at the same speed; `hide` ticks
/// place a truck between them.
fn scene_at(tick: u64, hidden: bool) -> Box<GroundTruthFrame> {
    let x0 = 1000.0 + 30.0 * tick as f64 * TICK_S;
    let mut vs = vec![ego(car(1, x0, -1.75)), car(2, x0 + 40.0, -1.75)];
    if hidden {
        let mut t = truck(3, x0 + 20.0, -1.75);
        t.vx = 30.0;
        vs.push(t);
    }
    frame(&vs, tick)
}

/// Tracks (id, truth) of sensor 0 for the car (truth id 2) per tick.
fn run_ticks(
    shard: &mut SensingShard,
    c: &SensingConfig,
    ticks: impl Iterator<Item = (u64, bool)>,
) -> Vec<Vec<(u32, u32)>> {
    ticks
        .map(|(tick, hidden)| {
            let gt = scene_at(tick, hidden);
            let vis = Visibility::compute(c, &gt, &shard.perceivers(&gt)).unwrap();
            let out = shard.step(&gt, &vis);
            assert_eq!(out.len(), c.sensors as usize);
            out.iter()
                .filter(|o| o.sensor == 0)
                .flat_map(|o| {
                    o.list.validate().unwrap();
                    o.list
                        .tracks()
                        .iter()
                        .zip(o.labels.labels())
                        .map(|(t, &l)| (t.track_id, l))
                        .filter(|&(_, l)| l == 2)
                        .collect::<Vec<_>>()
                })
                .collect()
        })
        .collect()
}

#[test]
fn first_detection_silent_second_outputs() {
    let c = SensingConfig::default();
    let mut shard = SensingShard::new(&c, 1, ShardSpec::ALL).unwrap();
    let out = run_ticks(&mut shard, &c, (0..3).map(|t| (t, false)));
    assert!(out[0].is_empty(), "no output on the first detection");
    assert_eq!(out[1].len(), 1, "output from the second");
    assert_eq!(out[1][0].1, 2, "label carries the truth id");
    assert_eq!(out[1][0].0, out[2][0].0, "same filter, same track id");
}

#[test]
fn coast_limit_keeps_then_restarts() {
    let c = SensingConfig::default();
    // Hidden for 10 ticks (1.0 s, not longer than the limit): same track,
    // output on the first tick it is seen again.
    let mut shard = SensingShard::new(&c, 1, ShardSpec::ALL).unwrap();
    let ticks = (0..14).map(|t| (t, (2..12).contains(&t)));
    let out = run_ticks(&mut shard, &c, ticks);
    assert_eq!(out[1].len(), 1);
    assert!(
        out[2..12].iter().all(|o| o.is_empty()),
        "coasting outputs nothing"
    );
    assert_eq!(out[12].len(), 1, "still alive after 1.0 s");
    assert_eq!(out[12][0].0, out[1][0].0);
    // Hidden for 11 ticks (1.1 s): the filter died; it starts over.
    let mut shard = SensingShard::new(&c, 1, ShardSpec::ALL).unwrap();
    let ticks = (0..15).map(|t| (t, (2..13).contains(&t)));
    let out = run_ticks(&mut shard, &c, ticks);
    assert!(out[13].is_empty(), "restart: first detection again");
    assert_eq!(out[14].len(), 1);
    assert_ne!(out[14][0].0, out[1][0].0, "a new track id");
    assert_eq!(
        shard.live_filters(),
        5 * 2,
        "one filter per sensor for the car and the truck"
    );
}

#[test]
fn noise_none_tracks_equal_truth_with_floor() {
    let c = SensingConfig {
        noise: NoiseModel::None,
        ..Default::default()
    };
    let mut shard = SensingShard::new(&c, 1, ShardSpec::ALL).unwrap();
    for tick in 0..5 {
        // the car accelerates: the truth is not constant velocity
        let mut gt = scene_at(tick, false);
        gt.vehicles[1].vx = 30.0 + tick as f64;
        let vis = Visibility::compute(&c, &gt, &[1]).unwrap();
        for o in shard.step(&gt, &vis) {
            for t in o.list.tracks() {
                let truth = [40.0, 0.0, 30.0 + tick as f64, 0.0];
                for k in 0..4 {
                    assert!((t.state[k] - truth[k]).abs() < 1e-9, "{:?}", t.state);
                    assert!((t.cov[k * 5] - 1e-4).abs() < 1e-12);
                }
                assert_eq!(t.time_s, gt.header.sim_time_s);
            }
        }
    }
}

#[test]
fn sharding_does_not_change_outputs() {
    let vs: Vec<VehicleState> = (0..30)
        .map(|i| {
            let v = car(i, i as f64 * 13.0, -5.25 + 3.5 * (i % 4) as f64);
            if i % 2 == 0 { cav(v) } else { v }
        })
        .collect();
    let c = SensingConfig {
        noise: NoiseModel::High,
        ..Default::default()
    };
    let mut whole = SensingShard::new(&c, 9, ShardSpec::ALL).unwrap();
    let mut parts: Vec<SensingShard> = (0..3)
        .map(|i| SensingShard::new(&c, 9, ShardSpec { index: i, count: 3 }).unwrap())
        .collect();
    for tick in 0..4 {
        let mut moved = vs.clone();
        for v in &mut moved {
            v.x += v.vx * tick as f64 * TICK_S;
        }
        let gt = frame(&moved, tick);
        let vis = Visibility::compute(&c, &gt, &all_perceivers(&gt)).unwrap();
        let a = whole.step(&gt, &vis);
        let mut b: Vec<_> = parts.iter_mut().flat_map(|p| p.step(&gt, &vis)).collect();
        b.sort_by_key(|o| (o.host_id, o.sensor));
        assert_eq!(a.len(), 15 * 5);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!((x.host_id, x.sensor), (y.host_id, y.sensor));
            assert_eq!(x.list, y.list);
            assert_eq!(x.labels, y.labels);
            assert_eq!(x.list.header.source_kind, SourceKind::OnboardSensor as u32);
            assert_eq!(x.list.header.sensor_index, x.sensor);
            assert_eq!(x.list.header.source_id, x.host_id);
        }
        assert!(
            a.windows(2)
                .all(|w| (w[0].host_id, w[0].sensor) < (w[1].host_id, w[1].sensor))
        );
    }
    assert!(SensingShard::new(&c, 9, ShardSpec { index: 3, count: 3 }).is_err());
}

/// Runs both filter motions (docs/model.md §3) over the same 15 ticks of a
/// 30-vehicle scene (every other vehicle a CAV, high noise) and returns
/// whether every list of every tick is equal. `hosts_move`: the perceivers
/// drive at 30 m/s, else they stand still while the others drive.
/// `mounts`: distinct sensor mounts (per-sensor filters instead of the
/// lockstep groups).
fn filter_motions_agree(hosts_move: bool, mounts: bool) -> bool {
    let vs: Vec<VehicleState> = (0..30)
        .map(|i| {
            let mut v = car(i, 900.0 + i as f64 * 13.0, -5.25 + 3.5 * (i % 4) as f64);
            v.vx = 20.0 + i as f64 * 0.5;
            if i % 2 == 0 {
                let mut v = cav(v);
                if !hosts_move {
                    v.vx = 0.0;
                }
                if i == 0 {
                    v = ego(v);
                }
                v
            } else {
                v
            }
        })
        .collect();
    let mut c = SensingConfig {
        noise: NoiseModel::High,
        ..Default::default()
    };
    if mounts {
        c.mount_offsets = (0..5).map(|s| [s as f64 * 0.5, 0.0]).collect();
    }
    let g = SensingConfig {
        filter_motion: FilterMotion::GroundVelocity,
        ..c.clone()
    };
    let mut rel = SensingShard::new(&c, 4, ShardSpec::ALL).unwrap();
    let mut gv = SensingShard::new(&g, 4, ShardSpec::ALL).unwrap();
    let mut same = true;
    let mut tracks = 0;
    for tick in 0..15 {
        let mut moved = vs.clone();
        for v in &mut moved {
            v.x += v.vx * tick as f64 * TICK_S;
        }
        let gt = frame(&moved, tick);
        let vis = Visibility::compute(&c, &gt, &all_perceivers(&gt)).unwrap();
        let (a, b) = (rel.step(&gt, &vis), gv.step(&gt, &vis));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.labels, y.labels, "same detections, same track ids");
            tracks += x.list.count;
            same &= x.list == y.list;
        }
    }
    assert!(tracks > 1000, "{tracks} tracks");
    same
}

/// With every perceiver at rest the two filter motions of docs/model.md §3
/// coincide (v_host = 0): the same tracks, bit for bit, in the lockstep and
/// the per-sensor filter paths; with the hosts driving they differ.
#[test]
fn filter_motions_coincide_for_hosts_at_rest() {
    assert!(filter_motions_agree(false, false));
    assert!(filter_motions_agree(false, true));
    assert!(!filter_motions_agree(true, false));
    assert!(!filter_motions_agree(true, true));
}

/// The filter arena's less common call patterns keep each host's filters
/// exactly as if it were alone: a kept host skipped for a tick (its filters
/// carried to the next arena) and then stepped twice in one tick equals a
/// shard that skipped that whole tick and was stepped twice on the later
/// frame, while the other hosts' filters stream through the same arena.
#[test]
fn arena_skipped_and_repeated_hosts() {
    let vs: Vec<VehicleState> = (0..24)
        .map(|i| {
            let v = car(i, i as f64 * 11.0, -5.25 + 3.5 * (i % 4) as f64);
            if i % 3 == 0 { cav(v) } else { v }
        })
        .collect();
    let c = SensingConfig {
        noise: NoiseModel::High,
        ..Default::default()
    };
    let frame_at = |tick: u64| {
        let mut moved = vs.clone();
        for v in &mut moved {
            v.x += v.vx * tick as f64 * TICK_S;
        }
        frame(&moved, tick)
    };
    let host = 9u32;
    let mut whole = SensingShard::new(&c, 4, ShardSpec::ALL).unwrap();
    let mut alone = SensingShard::new(&c, 4, ShardSpec::ALL).unwrap();
    let mine = |o: &[crate::SensorOutput]| -> Vec<crate::SensorOutput> {
        o.iter().filter(|x| x.host_id == host).cloned().collect()
    };
    let mut compared = 0;
    for tick in 0..7u64 {
        let gt = frame_at(tick);
        let vis = Visibility::compute(&c, &gt, &all_perceivers(&gt)).unwrap();
        // `whole`: every host each tick, except `host`: skipped on tick 2,
        // stepped twice on tick 4
        let n = whole.begin_tick(&gt, &vis);
        let mut spare = Vec::new();
        let mut out = Vec::new();
        for k in 0..n {
            let h = whole.tick_host(k);
            if h == host && tick == 2 {
                continue;
            }
            if h == host && tick == 4 {
                let mut first = Vec::new();
                whole.step_host(&gt, &vis, None, h, &mut spare, Some(&mut first));
            }
            whole.step_host(&gt, &vis, None, h, &mut spare, Some(&mut out));
        }
        // `alone`: the same for the whole shard
        let a = match tick {
            2 => Vec::new(),
            4 => {
                let _ = alone.step(&gt, &vis);
                alone.step(&gt, &vis)
            }
            _ => alone.step(&gt, &vis),
        };
        let (got, want) = (mine(&out), mine(&a));
        assert_eq!(got.len(), want.len(), "tick {tick}");
        for (x, y) in got.iter().zip(&want) {
            assert_eq!(x.list, y.list, "tick {tick} sensor {}", x.sensor);
            assert_eq!(x.labels, y.labels);
            compared += usize::from(x.list.count > 0);
        }
        if tick < 2 {
            assert_eq!(out.len(), a.len());
            for (x, y) in out.iter().zip(&a) {
                assert_eq!(x.list, y.list);
            }
        }
    }
    assert!(compared >= 10, "{compared}");
}

#[test]
fn overflow_is_counted() {
    // 300 small cars on a 180 m circle around the ego: none occludes
    // another, so all 300 are detected and 44 do not fit in a list.
    let mut vs = vec![ego(car(0, 0.0, -1.75))];
    for i in 1..=300u32 {
        let a = i as f64 / 301.0 * std::f64::consts::TAU;
        let mut v = car(i, 180.0 * a.cos(), 180.0 * a.sin());
        v.length = 1.0;
        v.width = 1.0;
        vs.push(v);
    }
    let gt = frame(&vs, 0);
    let c = SensingConfig {
        sensors: 1,
        ..Default::default()
    };
    let mut shard = SensingShard::new(&c, 1, ShardSpec::ALL).unwrap();
    let vis = Visibility::compute(&c, &gt, &[0]).unwrap();
    assert_eq!(vis.visible(0, 0).len(), 300);
    shard.step(&gt, &vis);
    let mut gt1 = frame(&vs, 1);
    gt1.header.sim_time_s = TICK_S;
    let out = shard.step(&gt1, &vis);
    assert_eq!(out[0].list.count, 256);
    assert_eq!(out[0].list.overflow, 44);
    assert_eq!(out[0].labels.count, 256);
}

// ------------------------------------------------------------------ report

#[test]
fn report_on_a_hand_built_scene() {
    // Ego at 1000; a CAV 30 m ahead (bin 0, visible); a truck 70 m ahead
    // (bin 1, visible) hiding a car 90 m ahead (bin 1, hidden from the ego
    // but seen over the truck's left edge by the CAV across the road); a
    // car 300 m ahead (outside range,
    // inside the 500 m region, seen by nobody: 300-30 = 270 m from the CAV).
    let vs = [
        ego(car(1, 1000.0, -1.75)),
        cav(car(2, 1030.0, 5.25)),
        truck(3, 1070.0, -1.75),
        car(4, 1090.0, -1.75),
        car(5, 1300.0, -1.75),
    ];
    let mut b = crate::report::ReportBuilder::new(&SensingConfig::default(), 3).unwrap();
    b.add(&frame(&vs, 10)).unwrap();
    b.add(&frame(&vs, 11)).unwrap();
    let r = b.finish();
    assert_eq!(r.ticks, 2);
    assert_eq!(r.visible_fraction_by_bin.len(), 4);
    assert_eq!(r.visible_fraction_by_bin[0].bin_m, [0.0, 50.0]);
    assert_eq!(r.visible_fraction_by_bin[0].fraction, Some(1.0));
    assert_eq!(r.visible_fraction_by_bin[1].fraction, Some(0.5));
    assert_eq!(r.visible_fraction_by_bin[1].objects, 4);
    assert_eq!(r.visible_fraction_by_bin[3].fraction, None);
    // Seen by: CAV 2 <- ego (1); truck 3 <- ego, CAV (2); car 4 <- CAV (1);
    // car 5 <- nobody (0): mean 4 / 4 = 1.
    assert!(
        (r.perceivers_per_object - 1.0).abs() < 1e-12,
        "{}",
        r.perceivers_per_object
    );
    let json = serde_json::to_value(&r).unwrap();
    assert!(json["visible_fraction_by_bin"][0]["bin_m"].is_array());
    assert!(json["perceivers_per_object"].is_f64());
}
