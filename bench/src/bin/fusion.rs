//! Fusion benchmark (issue 5): one ego frame with realistic inputs (5
//! onboard lists + ~40 CPMs, ~700 tracks), timed per association x fusion
//! pair (p50, p99 per frame), and the pruned candidate-pair search against
//! all pairs in the same run (ratio).
//!
//! Synthetic frames: 300 vehicles on 5 km x 4 lanes (60 veh/km), 50 % CAVs,
//! the ego in a central lane near x = 2500 m; a sensor sees a vehicle within
//! 200 m with probability 0.7 (a stand-in for occlusion), every track is
//! truth + Gaussian noise of docs/model.md §2 (`--noise low|high`), CPMs come
//! from the CAVs within 650 m of the ego, reference positions carry 2 m GNSS
//! error. Run: `cargo run --release -p bench --bin fusion [-- --noise high]`.
//!
//! Target section (`FUSION_BENCH_ONLY=target`, or `target-current` for the
//! current path only): 3000 `fuse_ego` calls on one frame, greedy + ci,
//! CPU mean and p50/p90/p99/max, reference and current, against the
//! issue's p99 < 200 us: the synthetic frame nearest 700 tracks, then two
//! simulated frames, the ego's real fusion input at a recorded tick of a
//! built-in run (seed 1, default configuration, scenario V4 at low and at
//! high noise: world, sensing with the CAVs' own fusion, C-V2X channel
//! with GNSS error; the tick nearest 700 tracks among the first 20).
//!
//! First table: before/after, the previous implementation
//! (`Fusion::new_reference`) against the current one on the same frames,
//! interleaved in three rounds, with p50/p99 ratios (the equivalence of the
//! two is the test `optimised_path_equals_reference`).
//! `FUSION_BENCH_ONLY=before-after` prints only that table;
//! `FUSION_BENCH_ONLY=greedy/ci` (any `ASSOC/FUSION`) times one pair only,
//! for `perf record`.
//!
//! Robust section (`FUSION_BENCH_ONLY=robust`, also part of the full run):
//! the profile of `configs/robust.toml` (`mahalanobis4` gate with the 5 m
//! Euclidean floor, `greedy-consistent`, `split-ci`) against today's
//! greedy + ci on the same ego frames (the synthetic frame nearest 700
//! tracks and the two simulated V4 frames), interleaved in 30 rounds of
//! 100 calls; the target: under 2x greedy + ci's cost.
//! `ROBUST_FRAMES=synthetic,low,high` picks frames, `ROBUST_STAGE=greedy`
//! or `robust` times one configuration only (for `perf record` or
//! callgrind).

use std::time::Instant;

use hdrhistogram::Histogram;
use ipc_types::{
    Cpm, CpmContent, FrameHeader, FusedList, PositionFrame, SourceKind, Track, TrackList,
};
use rand::Rng;
use v2x_common::rng::{Stream, stream_rng};

use bench::fusion_frame::study_frame;
use fusion::config::{Association, FuserKind, GateKind};
use fusion::gate::{AssocItem, Gate, PairScratch, TrackClass, candidate_pairs};
use fusion::testing::CandidateSearch;
use fusion::{EgoInput, Fusion, FusionConfig};

const LANES: [f64; 4] = [-5.25, -1.75, 1.75, 5.25];
const FRAMES: usize = 20;
const WARMUP: usize = 40;
const ITERS: usize = 400;

struct Frame {
    onboard: Vec<Box<TrackList>>,
    cpms: Vec<Box<Cpm>>,
    ego_fix: [f64; 2],
    ego_vel: [f64; 2],
}

impl Frame {
    /// The frame's lists as the stage takes them.
    fn refs(&self) -> (Vec<&TrackList>, Vec<&Cpm>) {
        (
            self.onboard.iter().map(|b| &**b).collect(),
            self.cpms.iter().map(|b| &**b).collect(),
        )
    }

    /// The ego's fusion input of this frame (tick 10, GNSS sigma 2 m).
    fn input<'a>(&self, onboard: &'a [&'a TrackList], cpms: &'a [&'a Cpm]) -> EgoInput<'a> {
        EgoInput {
            tick: 10,
            sim_time_s: 1.0,
            ego_id: 0,
            ego_fix: self.ego_fix,
            ego_velocity: self.ego_vel,
            gnss_sigma_m: 2.0,
            onboard,
            cpms,
        }
    }
}

fn normal(rng: &mut impl Rng) -> f64 {
    // Box-Muller (rand_distr is not a bench dependency).
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn sigmas(d: f64, high: bool) -> (f64, f64) {
    if high {
        (0.01 + d / 20.0, d / 1000.0)
    } else {
        (d / 1000.0, d / 1000.0)
    }
}

fn make_track(
    id: u32,
    rel: [f64; 2],
    vel: [f64; 2],
    d: f64,
    high: bool,
    rng: &mut impl Rng,
) -> Track {
    let (sp, sv) = sigmas(d, high);
    let vp = (sp * sp).max(1e-4);
    let vv = (sv * sv).max(1e-4);
    Track {
        track_id: id,
        sub_source: 0,
        state: [
            rel[0] + sp * normal(rng),
            rel[1] + sp * normal(rng),
            vel[0] + sv * normal(rng),
            vel[1] + sv * normal(rng),
        ],
        cov: [
            vp, 0.0, 0.0, 0.0, 0.0, vp, 0.0, 0.0, 0.0, 0.0, vv, 0.0, 0.0, 0.0, 0.0, vv,
        ],
        time_s: 1.0,
    }
}

fn synth(frame: u64, high: bool) -> Frame {
    let mut rng = stream_rng(42, Stream::Mobility, 0, frame);
    let n = 300;
    let mut veh: Vec<([f64; 2], [f64; 2], bool)> = (0..n)
        .map(|_| {
            let lane = rng.random_range(0..4usize);
            let x = rng.random::<f64>() * 5000.0;
            let speed = 25.0 + 8.0 * rng.random::<f64>();
            let vx = if lane < 2 { speed } else { -speed };
            ([x, LANES[lane]], [vx, 0.0], rng.random::<f64>() < 0.5)
        })
        .collect();
    // Ego: the central-lane vehicle nearest x = 2500, a CAV.
    let ego = (0..n)
        .filter(|&i| veh[i].0[1].abs() < 2.0)
        .min_by(|&a, &b| {
            (veh[a].0[0] - 2500.0)
                .abs()
                .total_cmp(&(veh[b].0[0] - 2500.0).abs())
        })
        .unwrap_or(0);
    veh[ego].2 = true;
    let (ego_pos, ego_vel) = (veh[ego].0, veh[ego].1);
    fn gnss(rng: &mut impl Rng, p: [f64; 2]) -> [f64; 2] {
        [p[0] + 2.0 * normal(rng), p[1] + 2.0 * normal(rng)]
    }
    let ego_fix = gnss(&mut rng, ego_pos);
    let visible = |rng: &mut dyn rand::RngCore, host: usize| -> Vec<usize> {
        (0..n)
            .filter(|&j| {
                j != host && {
                    let d = ((veh[j].0[0] - veh[host].0[0]).powi(2)
                        + (veh[j].0[1] - veh[host].0[1]).powi(2))
                    .sqrt();
                    d < 200.0
                }
            })
            .filter(|_| rng.random::<f64>() < 0.7)
            .collect()
    };
    let seen = visible(&mut rng, ego);
    let mut onboard = Vec::new();
    for s in 0..5u32 {
        let mut l = bytemuck::zeroed_box::<TrackList>();
        l.header = FrameHeader::new(SourceKind::OnboardSensor, ego as u32, 10, 1.0);
        l.header.sensor_index = s;
        l.host_id = ego as u32;
        l.frame = PositionFrame::HostRelative as u32;
        for (k, &j) in seen.iter().enumerate() {
            let rel = [veh[j].0[0] - ego_pos[0], veh[j].0[1] - ego_pos[1]];
            let d = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt();
            l.tracks[k] = make_track(k as u32, rel, veh[j].1, d, high, &mut rng);
        }
        l.count = seen.len() as u32;
        onboard.push(l);
    }
    let mut cpms = Vec::new();
    for tx in 0..n {
        if tx == ego || !veh[tx].2 || (veh[tx].0[0] - ego_pos[0]).abs() > 650.0 {
            continue;
        }
        let seen = visible(&mut rng, tx);
        let mut c = bytemuck::zeroed_box::<Cpm>();
        c.header = FrameHeader::new(SourceKind::Cpm, tx as u32, 10, 1.0);
        c.transmitter_id = tx as u32;
        c.content = CpmContent::Fused as u32;
        c.generation_time_s = 1.0;
        c.reference_position = gnss(&mut rng, veh[tx].0);
        for (k, &j) in seen.iter().enumerate().take(256) {
            let rel = [veh[j].0[0] - veh[tx].0[0], veh[j].0[1] - veh[tx].0[1]];
            let d = (rel[0] * rel[0] + rel[1] * rel[1]).sqrt();
            c.objects[k] = make_track(k as u32, rel, veh[j].1, d, high, &mut rng);
        }
        c.count = seen.len().min(256) as u32;
        cpms.push(c);
    }
    Frame {
        onboard,
        cpms,
        ego_fix,
        ego_vel,
    }
}

fn assoc_items(f: &Frame) -> Vec<AssocItem> {
    let mut v = Vec::new();
    for (s, l) in f.onboard.iter().enumerate() {
        for t in l.tracks() {
            v.push(AssocItem::planar(
                [t.state[0] + f.ego_fix[0], t.state[1] + f.ego_fix[1]],
                [t.cov[0], t.cov[1], t.cov[5]],
                s as u32,
                TrackClass::Onboard,
            ));
        }
    }
    for (s, c) in f.cpms.iter().enumerate() {
        for t in c.objects() {
            v.push(AssocItem {
                pos: [
                    t.state[0] + c.reference_position[0],
                    t.state[1] + c.reference_position[1],
                ],
                pos_cov: [t.cov[0], t.cov[1], t.cov[5]],
                vel: [0.0; 2],
                cov: [0.0; 16],
                reference: 0,
                source: 5 + s as u32,
                class: TrackClass::Cpm,
            });
        }
    }
    v
}

fn pct(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64 / 1000.0
}

fn time_fusion(cfg: &FusionConfig, frames: &[Frame], out: &mut FusedList) -> (Histogram<u64>, f64) {
    time_fusion_on(
        Fusion::new(cfg).expect("valid benchmark config"),
        frames,
        out,
    )
}

fn time_fusion_on(
    mut stage: Fusion,
    frames: &[Frame],
    out: &mut FusedList,
) -> (Histogram<u64>, f64) {
    let mut h = Histogram::<u64>::new(3).expect("histogram");
    let mut clusters = 0u64;
    for it in 0..(WARMUP + ITERS) {
        let f = &frames[it % frames.len()];
        let (onboard, cpms) = f.refs();
        let input = f.input(&onboard, &cpms);
        let t0 = Instant::now();
        stage.fuse_ego(&input, out);
        let ns = t0.elapsed().as_nanos() as u64;
        if it >= WARMUP {
            h.record(ns.max(1)).expect("record");
            clusters += out.count as u64;
        }
    }
    (h, clusters as f64 / ITERS as f64)
}

/// `fuse_own_sensors_with_members` on each frame's five onboard lists (the
/// campaign's per-CAV call).
fn time_own(mut stage: Fusion, frames: &[Frame]) -> Histogram<u64> {
    let mut h = Histogram::<u64>::new(3).expect("histogram");
    let mut out = bytemuck::zeroed_box::<TrackList>();
    let mut members = fusion::ClusterMembers::default();
    for it in 0..(WARMUP + ITERS) {
        let f = &frames[it % frames.len()];
        let onboard: Vec<&TrackList> = f.onboard.iter().map(|b| &**b).collect();
        let t0 = Instant::now();
        stage.fuse_own_sensors_with_members(0, 10, 1.0, &onboard, &mut out, &mut members);
        let ns = t0.elapsed().as_nanos() as u64;
        if it >= WARMUP {
            h.record(ns.max(1)).expect("record");
        }
    }
    h
}

/// Before/after: the previous implementation (`Fusion::new_reference`)
/// against the current one, interleaved in rounds so machine noise hits
/// both alike; p50/p99 over all rounds and the ratios.
fn before_after(frames: &[Frame], out: &mut FusedList) {
    println!("\nbefore (reference implementation) / after (current), same run:");
    println!(
        "{:<34} {:>10} {:>10} {:>10} {:>10} {:>7} {:>7}",
        "case", "before p50", "before p99", "after p50", "after p99", "p50 x", "p99 x"
    );
    let row = |name: &str, b: &Histogram<u64>, a: &Histogram<u64>| {
        println!(
            "{:<34} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>6.2}x {:>6.2}x",
            name,
            pct(b, 0.5),
            pct(b, 0.99),
            pct(a, 0.5),
            pct(a, 0.99),
            pct(b, 0.5) / pct(a, 0.5),
            pct(b, 0.99) / pct(a, 0.99)
        );
    };
    let mut cases: Vec<(String, FusionConfig)> = Vec::new();
    for fu in [
        FuserKind::Ci,
        FuserKind::CiDet,
        FuserKind::FastCi,
        FuserKind::WeightedAverage,
    ] {
        cases.push((
            format!("fuse_ego greedy + {fu}"),
            FusionConfig {
                fusion: fu,
                ..Default::default()
            },
        ));
    }
    cases.push((
        "fuse_ego greedy + ci (mahalanobis)".into(),
        FusionConfig {
            gate: GateKind::Mahalanobis,
            ..Default::default()
        },
    ));
    for (name, cfg) in &cases {
        let mut hb = Histogram::<u64>::new(3).expect("histogram");
        let mut ha = Histogram::<u64>::new(3).expect("histogram");
        for _ in 0..3 {
            let stage = Fusion::new_reference(cfg).expect("valid config");
            hb.add(time_fusion_on(stage, frames, out).0).expect("add");
            let stage = Fusion::new(cfg).expect("valid config");
            ha.add(time_fusion_on(stage, frames, out).0).expect("add");
        }
        row(name, &hb, &ha);
    }
    let cfg = FusionConfig::default();
    let mut hb = Histogram::<u64>::new(3).expect("histogram");
    let mut ha = Histogram::<u64>::new(3).expect("histogram");
    for _ in 0..3 {
        hb.add(time_own(
            Fusion::new_reference(&cfg).expect("valid"),
            frames,
        ))
        .expect("add");
        ha.add(time_own(Fusion::new(&cfg).expect("valid"), frames))
            .expect("add");
    }
    row("fuse_own_sensors_with_members", &hb, &ha);
}

/// CPU time this thread has run, ns (Linux `/proc/thread-self/schedstat`;
/// 0 elsewhere): the mean per call from it is not inflated by preemption,
/// unlike the wall-clock percentiles, so it compares runs on a loaded
/// machine.
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

fn only_is(v: Option<&str>) -> bool {
    std::env::var("FUSION_BENCH_ONLY").ok().as_deref() == v
}

/// The target case: one ego frame of ~700 tracks (the synthetic
/// frame whose track count is nearest 700), greedy + ci, timed over many
/// calls on that frame: p50 and p99 per call against the 200 us target.
/// The load average is printed with it (p99 on a shared machine is
/// preemption as much as code).
fn target(frames: &[Frame], tracks: &[usize], out: &mut FusedList) {
    let k = (0..frames.len())
        .min_by_key(|&k| tracks[k].abs_diff(700))
        .unwrap_or(0);
    let f = &frames[k];
    let (onboard, cpms) = f.refs();
    let input = f.input(&onboard, &cpms);
    time_target(
        &format!(
            "one synthetic ego frame, {} tracks (5 onboard lists + {} CPMs)",
            tracks[k],
            f.cpms.len()
        ),
        &input,
        out,
    );
}

/// Times `fuse_ego` on one frame, reference and current, 3000 calls each.
fn time_target(what: &str, input: &EgoInput, out: &mut FusedList) {
    const CALLS: usize = 3000;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load = load.split_whitespace().next().unwrap_or("?").to_string();
    println!("\ntarget: {what}, greedy + ci, {CALLS} calls, load average {load}");
    for (name, mut stage) in [
        (
            "reference",
            Fusion::new_reference(&FusionConfig::default()).expect("valid"),
        ),
        (
            "current",
            Fusion::new(&FusionConfig::default()).expect("valid"),
        ),
    ] {
        // FUSION_BENCH_ONLY=target-current: the current path only (perf).
        if name == "reference" && only_is(Some("target-current")) {
            continue;
        }
        let mut h = Histogram::<u64>::new(3).expect("histogram");
        let mut cpu0 = 0;
        for it in 0..(WARMUP + CALLS) {
            if it == WARMUP {
                cpu0 = thread_cpu_ns();
            }
            let t0 = Instant::now();
            stage.fuse_ego(input, out);
            let ns = t0.elapsed().as_nanos() as u64;
            if it >= WARMUP {
                h.record(ns.max(1)).expect("record");
            }
        }
        let cpu_us = (thread_cpu_ns() - cpu0) as f64 / CALLS as f64 / 1000.0;
        println!(
            "  {name:<9} CPU mean {cpu_us:>6.1} us  p50 {:>7.1} us  p90 {:>7.1} us  p99 {:>7.1} us  max {:>7.1} us  clusters {}  {}",
            pct(&h, 0.5),
            pct(&h, 0.9),
            pct(&h, 0.99),
            h.max() as f64 / 1000.0,
            out.count,
            if name == "current" {
                if pct(&h, 0.99) < 200.0 {
                    "p99 < 200 us: target met"
                } else {
                    "p99 >= 200 us: target NOT met"
                }
            } else {
                ""
            }
        );
        if name == "current" {
            let (face, iterative) = stage.fuser_paths();
            let calls = (WARMUP + CALLS) as u64;
            println!(
                "            multi-track clusters per call {}: CI closed form (face check) {}, optimiser {} ({:.1} % closed form)",
                (face + iterative) / calls,
                face / calls,
                iterative / calls,
                100.0 * face as f64 / (face + iterative).max(1) as f64
            );
        }
    }
}

fn study_target(out: &mut FusedList) {
    for noise in ["low", "high"] {
        match study_frame(1, noise) {
            Ok(f) => {
                let onboard: Vec<&TrackList> = f.onboard.iter().map(|l| &**l).collect();
                let cpms: Vec<&Cpm> = f.cpms.iter().map(|c| &**c).collect();
                let n = onboard.iter().map(|l| l.count as usize).sum::<usize>()
                    + cpms.iter().map(|c| c.count as usize).sum::<usize>();
                let input = EgoInput {
                    tick: f.tick,
                    sim_time_s: f.sim_time_s,
                    ego_id: f.ego_id,
                    ego_fix: f.ego_fix,
                    ego_velocity: [0.0, 0.0],
                    gnss_sigma_m: f.gnss_sigma_m,
                    onboard: &onboard,
                    cpms: &cpms,
                };
                time_target(
                    &format!(
                        "one simulated ego frame (seed 1, V4, {noise} noise, tick {}), {n} tracks (5 onboard lists + {} CPMs)",
                        f.tick,
                        cpms.len()
                    ),
                    &input,
                    out,
                );
            }
            Err(e) => println!("\ntarget: simulated frame ({noise} noise) skipped: {e}"),
        }
    }
}

/// The fusion configuration of `configs/robust.toml`.
/// `ROBUST_PARTS=GATE,ASSOCIATION,FUSION` replaces the three names (to
/// time the parts one at a time).
fn robust_config() -> FusionConfig {
    let parts = std::env::var("ROBUST_PARTS").unwrap_or_default();
    let mut p = parts.split(',').filter(|s| !s.is_empty());
    let bad = "ROBUST_PARTS: a gate, an association and a fusion name";
    FusionConfig {
        gate: p.next().unwrap_or("mahalanobis4").parse().expect(bad),
        gate_floor_m: 5.0,
        association: p.next().unwrap_or("greedy-consistent").parse().expect(bad),
        fusion: p.next().unwrap_or("split-ci").parse().expect(bad),
        ..Default::default()
    }
}

/// The robust profile against greedy + ci on one ego frame: 30
/// interleaved rounds of 100 calls each per configuration (so that a
/// change of the machine's speed during the run weighs on both alike),
/// after 5 untimed calls per round; CPU mean per call, p50 and p99 over all
/// rounds, and the ratios. `ROBUST_STAGE=greedy|robust` times one of the
/// two only (for profiles; no ratio).
fn time_robust(what: &str, input: &EgoInput, out: &mut FusedList) {
    const ROUNDS: usize = 30;
    const CALLS: usize = 100;
    const ROUND_WARMUP: usize = 5;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load = load.split_whitespace().next().unwrap_or("?").to_string();
    println!(
        "
robust: {what}, {ROUNDS} rounds x {CALLS} calls, load average {load}"
    );
    let names = ["greedy + ci", "robust"];
    let only = std::env::var("ROBUST_STAGE")
        .ok()
        .map(|s| match s.as_str() {
            "greedy" => 0,
            "robust" => 1,
            other => panic!("ROBUST_STAGE: greedy or robust, not {other:?}"),
        });
    let mut stages = [
        Fusion::new(&FusionConfig::default()).expect("valid"),
        Fusion::new(&robust_config()).expect("valid"),
    ];
    let mut hist = [
        Histogram::<u64>::new(3).expect("histogram"),
        Histogram::<u64>::new(3).expect("histogram"),
    ];
    let mut cpu = [0u64; 2];
    let mut clusters = [0u32; 2];
    let timed = |k: usize| only.is_none_or(|o| o == k);
    for (k, stage) in stages.iter_mut().enumerate() {
        if timed(k) {
            for _ in 0..WARMUP {
                stage.fuse_ego(input, out);
            }
        }
    }
    for _round in 0..ROUNDS {
        for (k, stage) in stages.iter_mut().enumerate() {
            if !timed(k) {
                continue;
            }
            for _ in 0..ROUND_WARMUP {
                stage.fuse_ego(input, out);
            }
            let c0 = thread_cpu_ns();
            for _ in 0..CALLS {
                let t0 = Instant::now();
                stage.fuse_ego(input, out);
                hist[k]
                    .record((t0.elapsed().as_nanos() as u64).max(1))
                    .expect("record");
            }
            cpu[k] += thread_cpu_ns() - c0;
            clusters[k] = out.count;
        }
    }
    let mean = |k: usize| cpu[k] as f64 / (ROUNDS * CALLS) as f64 / 1000.0;
    for (k, name) in names.iter().enumerate() {
        if timed(k) {
            println!(
                "  {name:<12} CPU mean {:>7.1} us  p50 {:>7.1} us  p99 {:>7.1} us  clusters {}",
                mean(k),
                pct(&hist[k], 0.5),
                pct(&hist[k], 0.99),
                clusters[k]
            );
        }
    }
    if only.is_some() {
        return;
    }
    let ratio = mean(1) / mean(0);
    println!(
        "  robust / greedy + ci: CPU mean {ratio:.2}x, p50 {:.2}x, p99 {:.2}x ({})",
        pct(&hist[1], 0.5) / pct(&hist[0], 0.5),
        pct(&hist[1], 0.99) / pct(&hist[0], 0.99),
        if ratio < 2.0 {
            "under 2x: target met"
        } else {
            "2x or more: target NOT met"
        }
    );
}

/// [`time_robust`] on the synthetic frame nearest 700 tracks and on the
/// two simulated V4 frames of [`study_target`].
fn robust_target(frames: &[Frame], tracks: &[usize], out: &mut FusedList) {
    let k = (0..frames.len())
        .min_by_key(|&k| tracks[k].abs_diff(700))
        .unwrap_or(0);
    let f = &frames[k];
    let (onboard, cpms) = f.refs();
    // ROBUST_FRAMES=synthetic,low,high (any of them; default all)
    let chosen = std::env::var("ROBUST_FRAMES").ok();
    for name in chosen.iter().flat_map(|c| c.split(',')) {
        assert!(
            ["synthetic", "low", "high"].contains(&name),
            "ROBUST_FRAMES: synthetic, low or high, not {name:?}"
        );
    }
    let chosen = |name: &str| {
        chosen
            .as_deref()
            .is_none_or(|c| c.split(',').any(|n| n == name))
    };
    if chosen("synthetic") {
        time_robust(
            &format!(
                "synthetic ego frame, {} tracks (5 onboard lists + {} CPMs)",
                tracks[k],
                f.cpms.len()
            ),
            &f.input(&onboard, &cpms),
            out,
        );
    }
    for noise in ["low", "high"] {
        if !chosen(noise) {
            continue;
        }
        match study_frame(1, noise) {
            Ok(f) => {
                let onboard: Vec<&TrackList> = f.onboard.iter().map(|l| &**l).collect();
                let cpms: Vec<&Cpm> = f.cpms.iter().map(|c| &**c).collect();
                let input = EgoInput {
                    tick: f.tick,
                    sim_time_s: f.sim_time_s,
                    ego_id: f.ego_id,
                    ego_fix: f.ego_fix,
                    ego_velocity: [0.0, 0.0],
                    gnss_sigma_m: f.gnss_sigma_m,
                    onboard: &onboard,
                    cpms: &cpms,
                };
                time_robust(
                    &format!(
                        "simulated ego frame (seed 1, V4, {noise} noise, tick {}), {} tracks (5 onboard lists + {} CPMs)",
                        f.tick,
                        f.tracks(),
                        cpms.len()
                    ),
                    &input,
                    out,
                );
            }
            Err(e) => println!(
                "
robust: simulated frame ({noise} noise) skipped: {e}"
            ),
        }
    }
}

/// The CAVs' own fusion (`fuse_own_sensors_with_members`) on the real
/// sensor lists of every CAV of the first 10 recorded ticks of a built-in
/// run (seed 1, 1200 m perceiver radius), per noise level: mean us per call
/// and per track, current against the reference implementation.
fn own_study() {
    let wcfg = world::WorldConfig::default();
    let fcfg = FusionConfig::default();
    // OWN_NOISE=none|low|high: that level only (for profiles).
    let only = std::env::var("OWN_NOISE").ok();
    for noise in ["none", "low", "high"] {
        if only.as_deref().is_some_and(|o| o != noise) {
            continue;
        }
        let scfg = sensing::SensingConfig {
            noise: noise.parse().expect("a noise model name"),
            ..Default::default()
        };
        let mut w = world::World::new(&wcfg, 1).expect("world");
        let first = w.first_recorded_tick();
        let mut sens = sensing::pipeline::SensingStage::new(
            &scfg,
            &fcfg,
            true,
            1,
            sensing::ShardSpec { index: 0, count: 1 },
        )
        .expect("sensing");
        let mut inputs: Vec<Vec<Box<TrackList>>> = Vec::new();
        while let Some(gt) = w.next_frame() {
            let tick = gt.header.tick;
            if tick >= first + 10 {
                break;
            }
            let perceivers = sensing::pipeline::perceivers_near_ego(&gt, 1200.0);
            let vis = sensing::Visibility::compute(&scfg, &gt, &perceivers).expect("vis");
            let out = sens.step_ref(&gt, &vis);
            if tick >= first {
                inputs.extend(out.cavs.iter().map(|c| c.lists.clone()));
            }
        }
        let tracks: usize = inputs
            .iter()
            .map(|l| l.iter().map(|t| t.count as usize).sum::<usize>())
            .sum();
        let mut out = bytemuck::zeroed_box::<TrackList>();
        let mut members = fusion::ClusterMembers::default();
        // Each input is copied into the same five hot buffers first (as in
        // the campaign, where a CAV's lists are fused right after sensing).
        let mut hot: Vec<Box<TrackList>> = (0..8).map(|_| bytemuck::zeroed_box()).collect();
        // CPU time of the loop (preemption excluded) minus the same loop
        // without the call.
        // PASSES passes over the inputs per timing: the thread's CPU time may
        // be tick-accounted (4 ms steps on this kernel), so each timing spans
        // ~0.2 s.
        const PASSES: usize = 25;
        let mut time = |stage: Option<&mut Fusion>| {
            let t0 = thread_cpu_ns();
            let mut stage = stage;
            for l in (0..PASSES).flat_map(|_| inputs.iter()) {
                for (h, b) in hot.iter_mut().zip(l) {
                    let n = b.count as usize;
                    h.header = b.header;
                    h.host_id = b.host_id;
                    h.frame = b.frame;
                    h.count = b.count;
                    h.overflow = b.overflow;
                    h.tracks[..n].copy_from_slice(&b.tracks[..n]);
                }
                if let Some(st) = stage.as_deref_mut() {
                    let refs: Vec<&TrackList> = hot[..l.len()].iter().map(|b| &**b).collect();
                    st.fuse_own_sensors_with_members(0, 10, 1.0, &refs, &mut out, &mut members);
                }
                std::hint::black_box(&hot);
            }
            (thread_cpu_ns() - t0) as f64 * 1e-9 / PASSES as f64
        };
        let mut cur = Fusion::new(&fcfg).expect("valid");
        let mut refr = Fusion::new_reference(&fcfg).expect("valid");
        let (mut tc, mut tr) = (f64::INFINITY, f64::INFINITY);
        // OWN_REPS=N (default 5): rounds; OWN_CURRENT_ONLY=1 skips the
        // reference (for `perf record`).
        let reps: usize = std::env::var("OWN_REPS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(5);
        let current_only = std::env::var("OWN_CURRENT_ONLY").is_ok();
        let mut tb = f64::INFINITY;
        for _ in 0..reps {
            tb = tb.min(time(None));
            tc = tc.min(time(Some(&mut cur)));
            if !current_only {
                tr = tr.min(time(Some(&mut refr)));
            }
        }
        tc -= tb;
        tr -= tb;
        let n = inputs.len() as f64;
        let identical = cur.identical_list_calls() as f64 / (reps * PASSES) as f64 / n;
        let aligned = cur.aligned_list_calls() as f64 / (reps * PASSES) as f64 / n;
        println!(
            "own fusion, {noise:>4} noise: {} calls, {:.1} tracks/call, {:.0} % of calls on identical lists, {:.0} % on aligned lists: current {:.2} us/call ({:.0} ns/track), reference {:.2} us/call, {:.2}x",
            inputs.len(),
            tracks as f64 / n,
            100.0 * identical,
            100.0 * aligned,
            tc / n * 1e6,
            tc / tracks as f64 * 1e9,
            tr / n * 1e6,
            tr / tc
        );
    }
}

fn main() {
    let high = std::env::args().any(|a| a == "high");
    let frames: Vec<Frame> = (0..FRAMES as u64).map(|k| synth(k, high)).collect();
    let tracks: Vec<usize> = frames
        .iter()
        .map(|f| {
            f.onboard.iter().map(|l| l.count as usize).sum::<usize>()
                + f.cpms.iter().map(|c| c.count as usize).sum::<usize>()
        })
        .collect();
    let cpus = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    println!(
        "fusion benchmark: {FRAMES} synthetic frames, {WARMUP} warm-up + {ITERS} timed calls per pair"
    );
    println!(
        "conditions: CPU {cpus}, {} logical cores, single thread, profile {}, noise {}, GNSS 2 m",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0),
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        },
        if high { "high" } else { "low" }
    );
    println!(
        "inputs per frame: 5 onboard lists + {:.1} CPMs, tracks mean {:.0} (min {}, max {})",
        frames.iter().map(|f| f.cpms.len()).sum::<usize>() as f64 / FRAMES as f64,
        tracks.iter().sum::<usize>() as f64 / FRAMES as f64,
        tracks.iter().min().unwrap_or(&0),
        tracks.iter().max().unwrap_or(&0)
    );
    let mut out = bytemuck::zeroed_box::<FusedList>();
    if only_is(None) || only_is(Some("target")) || only_is(Some("target-current")) {
        target(&frames, &tracks, &mut out);
        study_target(&mut out);
        if only_is(Some("target")) || only_is(Some("target-current")) {
            return;
        }
    }
    if only_is(None) || only_is(Some("robust")) {
        robust_target(&frames, &tracks, &mut out);
        if only_is(Some("robust")) {
            return;
        }
    }
    // FUSION_BENCH_ONLY=own-study: the CAVs' own fusion on real inputs.
    if only_is(Some("own-study")) {
        own_study();
        return;
    }
    // FUSION_BENCH_ONLY=own: the current own-sensor path only (perf).
    if only_is(Some("own")) {
        let mut h = Histogram::<u64>::new(3).expect("histogram");
        for _ in 0..20 {
            let stage = Fusion::new(&FusionConfig::default()).expect("valid");
            h.add(time_own(stage, &frames)).expect("add");
        }
        println!("fuse_own_sensors_with_members p50 {:.1} us", pct(&h, 0.5));
        return;
    }
    // FUSION_BENCH_ONLY=before-after or =ASSOC/FUSION (for profiling).
    let only = std::env::var("FUSION_BENCH_ONLY").ok();
    if only.is_none() || only.as_deref() == Some("before-after") {
        before_after(&frames, &mut out);
    }
    if only.as_deref() == Some("before-after") {
        return;
    }
    println!(
        "\n{:<11} {:<17} {:>9} {:>9} {:>9} {:>9}",
        "association", "fusion", "p50 us", "p99 us", "max us", "clusters"
    );
    for assoc in Association::NAMES {
        for fu in FuserKind::NAMES {
            if only
                .as_deref()
                .is_some_and(|o| o != format!("{assoc}/{fu}"))
            {
                continue;
            }
            let cfg = FusionConfig {
                association: assoc.parse().expect("a valid name"),
                fusion: fu.parse().expect("a valid name"),
                ..Default::default()
            };
            let (h, cl) = time_fusion(&cfg, &frames, &mut out);
            println!(
                "{:<11} {:<17} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
                assoc,
                fu,
                pct(&h, 0.5),
                pct(&h, 0.99),
                h.max() as f64 / 1000.0,
                cl
            );
        }
    }
    if only.is_some() {
        return;
    }
    let cfg = FusionConfig {
        gate: GateKind::Mahalanobis,
        ..Default::default()
    };
    let (h, cl) = time_fusion(&cfg, &frames, &mut out);
    println!(
        "{:<11} {:<17} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
        "greedy",
        "ci (mahalanobis)",
        pct(&h, 0.5),
        pct(&h, 0.99),
        h.max() as f64 / 1000.0,
        cl
    );

    // Whole frame, greedy + ci, with the all-pairs search.
    let all_pairs = Fusion::new(&FusionConfig::default())
        .expect("valid")
        .with_candidate_search(CandidateSearch::AllPairs);
    let (hb, _) = time_fusion_on(all_pairs, &frames, &mut out);
    let (hs, _) = time_fusion(&FusionConfig::default(), &frames, &mut out);
    println!(
        "\ngreedy + ci frame: sweep p50 {:.1} us, all-pairs p50 {:.1} us, ratio all-pairs/sweep {:.1}x",
        pct(&hs, 0.5),
        pct(&hb, 0.5),
        pct(&hb, 0.5) / pct(&hs, 0.5)
    );

    // Candidate search alone.
    for (name, gate) in [
        ("euclidean 5 m", Gate::euclidean(5.0)),
        (
            "mahalanobis",
            Gate {
                kind: GateKind::Mahalanobis,
                ..Gate::euclidean(5.0)
            },
        ),
    ] {
        let items: Vec<Vec<AssocItem>> = frames.iter().map(assoc_items).collect();
        let mut scratch = PairScratch::default();
        let mut pairs = Vec::new();
        let mut res = Vec::new();
        for search in [CandidateSearch::Sweep, CandidateSearch::AllPairs] {
            let mut h = Histogram::<u64>::new(3).expect("histogram");
            let mut npairs = 0usize;
            for it in 0..(WARMUP + ITERS) {
                let its = &items[it % items.len()];
                let t0 = Instant::now();
                candidate_pairs(its, &gate, search, &mut scratch, &mut pairs);
                let ns = t0.elapsed().as_nanos() as u64;
                if it >= WARMUP {
                    h.record(ns.max(1)).expect("record");
                    npairs += pairs.len();
                }
            }
            res.push((pct(&h, 0.5), pct(&h, 0.99), npairs as f64 / ITERS as f64));
        }
        println!(
            "candidate pairs ({name}): sweep p50 {:.1} us p99 {:.1} us, all-pairs p50 {:.1} us p99 {:.1} us, {:.0} pairs each, ratio {:.1}x",
            res[0].0,
            res[0].1,
            res[1].0,
            res[1].1,
            res[0].2,
            res[1].0 / res[0].0
        );
    }
}
