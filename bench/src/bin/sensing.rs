//! Sensing for the full fleet per tick (docs/model.md §2-§3): visibility, noise
//! and tracking for every perceiving vehicle (~150 x 5 sensors), with the
//! sorted-x occluder index against a brute-force scan of every vehicle in
//! the same run (`sensing::testing::brute_force_engine`), and the noise +
//! tracking step (`SensingShard::step_into`) against the original
//! implementation kept as `sensing::testing::ReferenceShard` (BTreeMap of
//! nalgebra 4x4 filters, one ChaCha8 refill per draw) on the same frames
//! and visibility. The baselines are the crate's `testing` API, not
//! configuration keys.
//!
//! Frames: a synthetic road (300 vehicles on 4 lanes over 5 km, 60 veh/km,
//! 10 % trucks, 50 % CAVs, moved at constant speed), and the recorded
//! window of a `world::World` run (built-in IDM + MOBIL, seed 1).
//!
//! `cargo run --release -p bench --bin sensing [-- --ticks N]`

use std::time::{Duration, Instant};

use ipc_types::{FLAG_CAV, FLAG_EGO, FLAG_TRUCK, GroundTruthFrame, TICK_S, VehicleState};
use rand::Rng;
use sensing::testing::{ReferenceShard, brute_force_engine};
use sensing::{
    SensingConfig, SensingShard, ShardSpec, Visibility, VisibilityEngine, all_perceivers,
};
use v2x_common::rng::{Stream, stream_rng};

/// 300 vehicles on 4 lanes of a 5 km road, tick `tick` of constant motion.
fn synthetic(tick: u64) -> Box<GroundTruthFrame> {
    let mut rng = stream_rng(1, Stream::Test, 0, 0);
    let lanes = [-5.25, -1.75, 1.75, 5.25];
    let mut vs = Vec::new();
    for (l, &y) in lanes.iter().enumerate() {
        let dir = if y < 0.0 { 1.0 } else { -1.0 };
        // 75 vehicles per lane: a jittered grid of mean spacing 66.7 m
        for k in 0..75 {
            let id = vs.len() as u32;
            let truck = rng.random::<f64>() < 0.1;
            let speed = if truck {
                24.0
            } else {
                27.0 + 6.0 * rng.random::<f64>()
            };
            let x0 = k as f64 * 5000.0 / 75.0 + rng.random_range(-20.0..20.0);
            let x = (x0 + dir * speed * tick as f64 * TICK_S).rem_euclid(5000.0);
            let cav = rng.random::<f64>() < 0.5;
            vs.push(VehicleState {
                id,
                flags: if cav { FLAG_CAV } else { 0 } | if truck { FLAG_TRUCK } else { 0 },
                lane: l as u32,
                _pad: 0,
                x,
                y,
                vx: dir * speed,
                vy: 0.0,
                heading: if dir > 0.0 { 0.0 } else { std::f64::consts::PI },
                length: if truck { 12.0 } else { 4.5 },
                width: if truck { 2.5 } else { 1.8 },
            });
        }
    }
    vs[0].flags |= FLAG_EGO | FLAG_CAV;
    sensing::synth::frame(&vs, tick, 0)
}

#[derive(Default)]
struct Timing {
    vis: Duration,
    step: Duration,
    ticks: u32,
    perceivers: u64,
    tracks: u64,
    checksum: f64,
}

/// The occluder lookups timed: the sorted-x index and the brute-force
/// baseline.
#[derive(Clone, Copy, PartialEq)]
enum Index {
    SortedX,
    BruteForce,
}

impl Index {
    fn name(self) -> &'static str {
        match self {
            Index::SortedX => "sorted-x",
            Index::BruteForce => "brute-force",
        }
    }

    fn engine(self, cfg: &SensingConfig) -> VisibilityEngine {
        match self {
            Index::SortedX => VisibilityEngine::new(cfg),
            Index::BruteForce => brute_force_engine(cfg),
        }
        .expect("valid config")
    }
}

/// The noise + tracking step timed: the current shard or the original
/// implementation.
enum Shard {
    Current(Box<SensingShard>),
    Reference(ReferenceShard),
}

/// One pass over `frames` with the occluder lookup `index`; `reference`
/// times the original shard.
fn run(
    cfg: &SensingConfig,
    frames: &[Box<GroundTruthFrame>],
    index: Index,
    reference: bool,
) -> Timing {
    let mut shard = if reference {
        Shard::Reference(ReferenceShard::new(cfg, 7, ShardSpec::ALL).expect("valid config"))
    } else {
        Shard::Current(Box::new(
            SensingShard::new(cfg, 7, ShardSpec::ALL).expect("valid config"),
        ))
    };
    let mut engine = index.engine(cfg);
    let mut vis = Visibility::default();
    let mut t = Timing::default();
    let mut out = Vec::new();
    for gt in frames {
        let perceivers = all_perceivers(gt);
        let a = Instant::now();
        engine
            .compute_into(gt, &perceivers, &mut vis)
            .expect("perceivers are in the frame");
        let b = Instant::now();
        match &mut shard {
            Shard::Current(s) => s.step_into(gt, &vis, &mut out),
            Shard::Reference(s) => s.step_into(gt, &vis, &mut out),
        }
        let c = Instant::now();
        t.vis += b - a;
        t.step += c - b;
        t.ticks += 1;
        t.perceivers += perceivers.len() as u64;
        for o in &out {
            t.tracks += o.list.count as u64;
            t.checksum += o.list.tracks().iter().map(|tr| tr.state[0]).sum::<f64>();
        }
    }
    t
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn report(name: &str, cfg: &SensingConfig, frames: &[Box<GroundTruthFrame>]) {
    println!(
        "== {name}: visibility {}, noise {}, {} frames",
        cfg.visibility,
        cfg.noise,
        frames.len()
    );
    let mut results = Vec::new();
    for index in [Index::SortedX, Index::BruteForce] {
        let t = run(cfg, frames, index, false);
        let per_tick = (t.vis + t.step) / t.ticks;
        let perceivers = t.perceivers as f64 / t.ticks as f64;
        println!(
            "  {:<12} per tick {:8.3} ms (visibility {:8.3} ms, noise+tracking {:6.3} ms)  per perceiver {:7.1} us  [{perceivers:.0} perceivers x {} sensors, {:.0} tracks/tick]",
            index.name(),
            ms(per_tick),
            ms(t.vis / t.ticks),
            ms(t.step / t.ticks),
            per_tick.as_secs_f64() * 1e6 / perceivers,
            cfg.sensors,
            t.tracks as f64 / t.ticks as f64,
        );
        results.push(t);
    }
    let (f, b) = (&results[0], &results[1]);
    assert_eq!(f.tracks, b.tracks, "both indices must give the same tracks");
    assert!((f.checksum - b.checksum).abs() <= 1e-6 * f.checksum.abs().max(1.0));
    println!(
        "  ratio brute-force / sorted-x: visibility {:.1}x, whole tick {:.1}x (identical outputs)",
        b.vis.as_secs_f64() / f.vis.as_secs_f64(),
        (b.vis + b.step).as_secs_f64() / (f.vis + f.step).as_secs_f64()
    );
    // noise + tracking: the original implementation against the current
    // one, alternated, best of 3 each (robust to a shared, loaded machine)
    let (mut rs, mut fs) = (Duration::MAX, Duration::MAX);
    for _ in 0..3 {
        let r = run(cfg, frames, Index::SortedX, true);
        let o = run(cfg, frames, Index::SortedX, false);
        assert_eq!(
            r.tracks, o.tracks,
            "reference and optimised give the same tracks"
        );
        assert!((r.checksum - o.checksum).abs() <= 1e-6 * o.checksum.abs().max(1.0));
        rs = rs.min(r.step / r.ticks);
        fs = fs.min(o.step / o.ticks);
    }
    println!(
        "  noise+tracking per tick (best of 3): reference (BTreeMap + nalgebra 4x4 + one refill per draw) {:7.3} ms, optimised {:7.3} ms  -> {:.1}x faster (same tracks)",
        ms(rs),
        ms(fs),
        rs.as_secs_f64() / fs.as_secs_f64()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let ticks: u64 = args
        .iter()
        .position(|a| a == "--ticks")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let frames: Vec<_> = (0..ticks).map(synthetic).collect();
    let base = SensingConfig::default();
    report("synthetic 300 vehicles", &base, &frames);
    // The recorded window of a built-in world run (IDM + MOBIL, docs/model.md §1).
    match world::World::new(&world::WorldConfig::default(), 1) {
        Ok(mut w) => {
            let first = w.first_recorded_tick();
            let wf: Vec<_> = std::iter::from_fn(|| w.next_frame())
                .filter(|f| f.header.tick >= first)
                .take(ticks as usize)
                .collect();
            report("world seed 1 (built-in)", &base, &wf);
        }
        Err(e) => println!("== world frames skipped: {e}"),
    }
    for rule in ["corner", "fraction:0.5"] {
        let c = SensingConfig {
            visibility: rule.parse().expect("a visibility rule"),
            ..base.clone()
        };
        report("synthetic 300 vehicles", &c, &frames[..frames.len().min(5)]);
    }
}
