//! Tests of the shard: lockstep against per-sensor filters, shared draws,
//! and the equivalence with the reference implementation.

use super::reference::ReferenceShard;
use super::*;
use crate::config::NoiseModel;
use crate::noise::NoiseStream;
use ipc_types::{FLAG_CAV, FLAG_EGO, FLAG_TRUCK};
use rand::Rng;
use v2x_common::rng::{Stream, stream_rng};

/// 160 vehicles on 4 lanes of 2 km, moving at per-vehicle speeds with
/// lateral jitter, so objects enter and leave range and occlusion and
/// filters start, coast, die and restart; ids are shuffled so they are
/// not ordered along the road.
fn frames(n: u64) -> Vec<Box<GroundTruthFrame>> {
    let mut rng = stream_rng(9, Stream::Test, 0, 0);
    let mut ids: Vec<u32> = (0..160).collect();
    for i in (1..ids.len()).rev() {
        ids.swap(i, rng.random_range(0..=i));
    }
    let base: Vec<(f64, f64, f64, bool, bool)> = (0..160)
        .map(|k| {
            let lane = k % 4;
            let y = [-5.25, -1.75, 1.75, 5.25][lane];
            let dir = if y < 0.0 { 1.0 } else { -1.0 };
            (
                rng.random_range(0.0..2000.0),
                y,
                dir * rng.random_range(20.0..34.0),
                rng.random::<f64>() < 0.1,
                rng.random::<f64>() < 0.5,
            )
        })
        .collect();
    (0..n)
        .map(|tick| {
            let t = tick as f64 * 0.1;
            let vs: Vec<VehicleState> = base
                .iter()
                .enumerate()
                .map(|(k, &(x0, y, v, truck, cav))| VehicleState {
                    id: ids[k],
                    flags: if cav || k == 0 { FLAG_CAV } else { 0 }
                        | if truck { FLAG_TRUCK } else { 0 }
                        | if k == 0 { FLAG_EGO } else { 0 },
                    lane: 0,
                    _pad: 0,
                    x: (x0 + v * t).rem_euclid(2000.0),
                    y: y + 0.3 * (t + k as f64).sin(),
                    vx: v,
                    vy: 0.03 * (t + k as f64).cos(),
                    heading: 0.0,
                    length: if truck { 12.0 } else { 4.5 },
                    width: if truck { 2.5 } else { 1.8 },
                })
                .collect();
            crate::synth::frame(&vs, tick, ids[0])
        })
        .collect()
}

/// Shared draws change nothing: shards of the three noise levels fed
/// one `TickDraws` per tick give bit-identical outputs to shards that
/// draw their own, including ticks where the draws are stale (another
/// tick or run seed: ignored) and hand-built unsorted visible lists.
/// Lockstep hosts (one covariance per object for all sensors, one
/// state for all with noise `none`) give bit-identical outputs to
/// per-sensor filters: three noise levels, both measurement models,
/// with and without shared draws, ticks with no output (warm-up), and
/// hosts leaving lockstep mid-run (a sensor seeing other ids, a sensor
/// at another position).
#[test]
fn lockstep_hosts_equal_per_sensor_filters() {
    let fr = frames(36);
    let bits = |o: &SensorOutput| {
        // every field of every track, as bits
        let tr: Vec<Vec<u64>> = o
            .list
            .tracks()
            .iter()
            .map(|t| {
                let mut v = vec![t.track_id as u64, t.sub_source as u64, t.time_s.to_bits()];
                v.extend(t.state.map(f64::to_bits));
                v.extend(t.cov.map(f64::to_bits));
                v
            })
            .collect();
        (
            o.host_id,
            o.sensor,
            o.list.header,
            o.list.count,
            o.list.overflow,
            tr,
            o.labels.labels().to_vec(),
        )
    };
    let mut tracks = 0usize;
    for noise in [NoiseModel::None, NoiseModel::Low, NoiseModel::High] {
        for measure_velocity in [true, false] {
            let cfg = SensingConfig {
                noise,
                measure_velocity,
                ..SensingConfig::default()
            };
            let mut a = SensingShard::new(&cfg, 4, ShardSpec::ALL).unwrap();
            let mut b = SensingShard::new(&cfg, 4, ShardSpec::ALL).unwrap();
            b.set_lockstep(false);
            let mut draws = TickDraws::new();
            for gt in &fr {
                let tick = gt.header.tick;
                let mut vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
                if tick == 9 {
                    vis.perceivers[1].sensors[3].visible.pop();
                }
                if tick == 15 {
                    vis.perceivers[2].sensors[0].position[0] += 1.0;
                }
                draws.fill(4, &vis);
                let d = (tick % 3 != 0).then_some(&draws);
                if matches!(tick, 4 | 5) {
                    for sh in [&mut a, &mut b] {
                        let n = sh.begin_tick(gt, &vis);
                        for k in 0..n {
                            let h = sh.tick_host(k);
                            sh.step_host(gt, &vis, d, h, &mut Vec::new(), None);
                        }
                    }
                    continue;
                }
                let (mut x, mut y) = (Vec::new(), Vec::new());
                a.step_into_with(gt, &vis, d, &mut x);
                b.step_into_with(gt, &vis, d, &mut y);
                assert_eq!(x.len(), y.len());
                for (x, y) in x.iter().zip(&y) {
                    assert_eq!(bits(x), bits(y), "{noise} tick {tick}");
                    tracks += x.list.count as usize;
                }
                assert_eq!(a.live_filters(), b.live_filters());
            }
            let lockstep = a.hosts.values().filter(|h| h.lockstep).count();
            assert!(lockstep > 10 && lockstep < a.hosts.len(), "{lockstep}");
        }
    }
    assert!(tracks > 50_000, "{tracks} tracks");
}

#[test]
fn shared_draws_are_bit_identical() {
    let fr = frames(30);
    let bits = |o: &SensorOutput| {
        let tr: Vec<(u32, [u64; 4], Vec<u64>)> = o
            .list
            .tracks()
            .iter()
            .map(|t| {
                (
                    t.track_id,
                    t.state.map(f64::to_bits),
                    t.cov.iter().map(|c| c.to_bits()).collect(),
                )
            })
            .collect();
        (
            o.host_id,
            o.sensor,
            o.list.count,
            tr,
            o.labels.labels().to_vec(),
        )
    };
    let mk = |noise: NoiseModel| {
        let cfg = SensingConfig {
            noise,
            ..SensingConfig::default()
        };
        (
            SensingShard::new(&cfg, 11, ShardSpec::ALL).unwrap(),
            SensingShard::new(&cfg, 11, ShardSpec::ALL).unwrap(),
        )
    };
    let mut pairs = [
        mk(NoiseModel::None),
        mk(NoiseModel::Low),
        mk(NoiseModel::High),
    ];
    let mut draws = TickDraws::new();
    let (mut shared_used, mut tracks) = (0usize, 0usize);
    for gt in &fr {
        let cfg = SensingConfig::default();
        let mut vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
        if gt.header.tick == 7 {
            // a hand-built, unsorted view (the shard sorts it)
            if let Some(v) = vis.perceivers[0].sensors[1].visible.get_mut(..2) {
                v.reverse();
            }
        }
        match gt.header.tick {
            12 => draws.fill(12, &vis), // another run: ignored
            13 => {}                    // last tick's draws: ignored
            _ => draws.fill(11, &vis),
        }
        if !matches!(gt.header.tick, 12 | 13) {
            shared_used += 1;
        }
        for (own, with) in pairs.iter_mut() {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            own.step_into(gt, &vis, &mut a);
            with.step_into_with(gt, &vis, Some(&draws), &mut b);
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b) {
                assert_eq!(bits(x), bits(y));
                tracks += x.list.count as usize;
            }
        }
    }
    assert!(shared_used > 20 && tracks > 10_000, "{tracks} tracks");
}

/// The shared draws are the shard's own draws: `TickDraws::get` returns
/// exactly `NoiseStream::fill_normals` of the sorted detected ids, and
/// nothing for another run, tick, host or sensor.
#[test]
fn tick_draws_match_noise_stream() {
    let fr = frames(2);
    let cfg = SensingConfig::default();
    let gt = &fr[1];
    let vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
    let mut draws = TickDraws::new();
    assert!(draws.get(4, 1, vis.perceivers[0].host_id, 0).is_none());
    draws.fill(4, &vis);
    let mut n = Vec::new();
    let mut seen = 0;
    for p in &vis.perceivers {
        let mut rng = NoiseStream::new(4, p.host_id, 1);
        for (s, v) in p.sensors.iter().enumerate() {
            rng.fill_normals(s as u32, &v.visible, &mut n);
            let got = draws.get(4, 1, p.host_id, s as u32).unwrap();
            assert_eq!(got.len(), n.len());
            for (a, b) in got.iter().zip(&n) {
                assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
            }
            seen += got.len();
        }
        assert!(draws.get(4, 1, p.host_id, p.sensors.len() as u32).is_none());
        assert!(draws.get(5, 1, p.host_id, 0).is_none());
        assert!(draws.get(4, 2, p.host_id, 0).is_none());
    }
    assert!(draws.get(4, 1, u32::MAX, 0).is_none());
    assert!(seen > 1000, "{seen} draws");
}

/// The optimised shard against the original implementation: same
/// outputs (hosts, sensors, counts, track ids, truth labels, times,
/// headers) and states and covariances equal to 1e-9 relative, for the
/// three noise models and both measurement models, with a perceiver
/// missing for a few ticks (its filters dropped) and `step_into`
/// buffer reuse; and with sensors at different mounts (each sensor's
/// own distances, shared only by sensors at the same mount).
#[test]
fn optimised_shard_matches_reference() {
    let fr = frames(40);
    let mounts = vec![[0.0, 0.0], [0.0, 0.0], [2.0, 0.5], [2.0, 0.5], [0.0, 0.0]];
    for (noise, mv, mount_offsets) in [
        (NoiseModel::None, true, vec![]),
        (NoiseModel::Low, true, vec![]),
        (NoiseModel::High, true, vec![]),
        (NoiseModel::High, false, vec![]),
        (NoiseModel::High, true, mounts.clone()),
        (NoiseModel::Low, true, mounts),
    ] {
        let cfg = SensingConfig {
            noise,
            measure_velocity: mv,
            mount_offsets,
            ..SensingConfig::default()
        };
        let mut a = SensingShard::new(&cfg, 3, ShardSpec::ALL).unwrap();
        let mut b = ReferenceShard::new(&cfg, 3, ShardSpec::ALL).unwrap();
        let (mut out, mut rb) = (Vec::new(), Vec::new());
        let (mut tracks, mut worst) = (0usize, 0.0f64);
        for gt in &fr {
            let mut p = all_perceivers(gt);
            if (10..14).contains(&gt.header.tick) {
                p.retain(|&h| h % 7 != 0);
            }
            let vis = Visibility::compute(&cfg, gt, &p).unwrap();
            a.step_into(gt, &vis, &mut out);
            b.step_into(gt, &vis, &mut rb);
            assert_eq!(out.len(), rb.len());
            assert_eq!(a.live_filters(), b.live_filters());
            for (x, y) in out.iter().zip(&rb) {
                assert_eq!((x.host_id, x.sensor), (y.host_id, y.sensor));
                assert_eq!(x.list.header, y.list.header);
                assert_eq!(x.labels.header, y.labels.header);
                assert_eq!(
                    (x.list.count, x.list.overflow, x.list.host_id, x.list.frame),
                    (y.list.count, y.list.overflow, y.list.host_id, y.list.frame)
                );
                let n = x.labels.count as usize;
                assert_eq!(x.labels.count, y.labels.count);
                assert_eq!(x.labels.truth_ids[..n], y.labels.truth_ids[..n]);
                for (s, r) in x.list.tracks().iter().zip(y.list.tracks()) {
                    assert_eq!(
                        (s.track_id, s.sub_source, s.time_s),
                        (r.track_id, r.sub_source, r.time_s)
                    );
                    for i in 0..4 {
                        let e = (s.state[i] - r.state[i]).abs()
                            / (r.state[i].abs() + r.cov[i * 5].sqrt());
                        assert!(e <= 1e-9, "{s:?} vs {r:?}");
                        worst = worst.max(e);
                        for j in 0..4 {
                            let (u, v) = (s.cov[i * 4 + j], r.cov[i * 4 + j]);
                            let e = (u - v).abs() / (r.cov[i * 5] * r.cov[j * 5]).sqrt();
                            assert!(e <= 1e-9, "{s:?} vs {r:?}");
                            worst = worst.max(e);
                        }
                    }
                }
                tracks += x.list.count as usize;
            }
        }
        eprintln!(
            "noise {noise} measure_velocity {mv}: {tracks} tracks, worst relative difference {worst:.2e}"
        );
        assert!(
            tracks > 10_000,
            "the scene exercises the filters ({tracks} tracks)"
        );
    }
}
