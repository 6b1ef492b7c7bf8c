//! Channel stage benchmark (docs/model.md §4, CV2X.md):
//!
//! 1. PDR curve computation: building the C-V2X Mode 4 model and its table
//!    (as every study does at start-up) for several betas, and the cost of
//!    one distance with the tabulated inner sum against the literal double
//!    sum of CV2X.md §6 (baseline, same run).
//! 2. PDR lookup: the interpolated table against direct model evaluation.
//! 3. One tick for the full fleet (300 vehicles, 150 CAVs with 25 objects
//!    each): GNSS fixes, CPM generation (`all` and `etsi`), delivery to the
//!    ego and to every CAV (150 x 149 links).
//! 4. CPM generation under `all` into reused buffers: the direct path
//!    against the candidate path (baseline, same run, alternated).
//!
//! `cargo run --release -p bench --bin channel [-- --ticks N]`

use std::hint::black_box;
use std::time::{Duration, Instant};

use channel::cv2x::{Cv2xModel, Cv2xParams, distance_grid, p_sinr_direct};
use channel::{
    CpmConfig, CpmGenerator, GnssConfig, GnssModel, Inclusion, LinkConfig, LinkStats, VehicleIndex,
    channel_from_config, deliver_to, track_list,
};
use ipc_types::{
    FLAG_CAV, FLAG_EGO, FrameHeader, GroundTruthFrame, MAX_VEHICLES, SourceKind, TICK_S, Track,
    VehicleState,
};
use rand::Rng;
use v2x_common::rng::{Stream, stream_rng};

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn zero_vehicle() -> VehicleState {
    VehicleState {
        id: 0,
        flags: 0,
        lane: 0,
        _pad: 0,
        x: 0.0,
        y: 0.0,
        vx: 0.0,
        vy: 0.0,
        heading: 0.0,
        length: 0.0,
        width: 0.0,
    }
}

/// 300 vehicles on 4 lanes of 5 km, every other one a CAV, vehicle 0 the ego.
fn fleet(tick: u64) -> Box<GroundTruthFrame> {
    let mut f = Box::new(GroundTruthFrame {
        header: FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * TICK_S),
        count: 0,
        ego_id: 0,
        vehicles: [zero_vehicle(); MAX_VEHICLES],
    });
    let lanes = [-5.25, -1.75, 1.75, 5.25];
    let mut rng = stream_rng(1, Stream::Test, 0, 0);
    let mut n = 0usize;
    for (l, &y) in lanes.iter().enumerate() {
        let dir = if y < 0.0 { 1.0 } else { -1.0 };
        for k in 0..75 {
            let speed = 27.0 + 6.0 * rng.random::<f64>();
            let x0 = k as f64 * 5000.0 / 75.0 + rng.random_range(-20.0..20.0);
            f.vehicles[n] = VehicleState {
                id: n as u32,
                flags: if n.is_multiple_of(2) { FLAG_CAV } else { 0 },
                lane: l as u32,
                x: (x0 + dir * speed * tick as f64 * TICK_S).rem_euclid(5000.0),
                y,
                vx: dir * speed,
                heading: if dir > 0.0 { 0.0 } else { std::f64::consts::PI },
                length: 4.5,
                width: 1.8,
                ..zero_vehicle()
            };
            n += 1;
        }
    }
    f.vehicles[0].flags |= FLAG_EGO;
    f.count = n as u32;
    f
}

/// 25 tracks around `host` (host-relative), drawn per host and tick.
fn objects(host: u32, tick: u64) -> Vec<Track> {
    let mut rng = stream_rng(2, Stream::Test, host as u64, tick);
    let mut cov = [0.0; 16];
    for i in 0..4 {
        cov[i * 5] = 0.25;
    }
    (0..25)
        .map(|i| Track {
            track_id: i,
            sub_source: 0,
            state: [
                rng.random_range(-200.0..200.0),
                rng.random_range(-7.0..7.0),
                rng.random_range(25.0..33.0),
                0.0,
            ],
            cov,
            time_s: tick as f64 * TICK_S,
        })
        .collect()
}

fn bench_curve() {
    println!("== PDR curve computation (release build, single thread) ==");
    let p = Cv2xParams::default();
    for beta in [0.06, 0.1, 0.2, 0.3] {
        let reps = 3;
        let mut best_model = f64::MAX;
        let mut best_curve = f64::MAX;
        let mut best_table = f64::MAX;
        for _ in 0..reps {
            let t0 = Instant::now();
            let m = Cv2xModel::new(&p, beta).expect("valid");
            let t1 = Instant::now();
            let rows: Vec<_> = distance_grid(25.0, 1000.0)
                .iter()
                .map(|&d| m.row(d))
                .collect();
            black_box(&rows);
            let t2 = Instant::now();
            let cfg = LinkConfig {
                beta: Some(beta),
                ..Default::default()
            };
            let t3 = Instant::now();
            black_box(channel_from_config(&cfg, beta).expect("valid"));
            let t4 = Instant::now();
            best_model = best_model.min(ms(t1 - t0));
            best_curve = best_curve.min(ms(t2 - t1));
            best_table = best_table.min(ms(t4 - t3));
        }
        println!(
            "beta {beta:.2}: model setup {best_model:7.2} ms, 41-point curve (25 m grid) {best_curve:7.2} ms, \
             full table (default 5 m grid, 201 points, incl. setup) {best_table:7.2} ms"
        );
    }

    // One distance: tabulated inner sum vs the literal double sum.
    let beta = 0.06;
    let d = 300.0;
    let m = Cv2xModel::new(&p, beta).expect("valid");
    let reps = 20;
    let t0 = Instant::now();
    for _ in 0..reps {
        black_box(m.terms(black_box(d)));
    }
    let tab = t0.elapsed() / reps;
    // Baseline: p_SINR of every interferer distance class by the literal sum
    // (the only term that differs; the rest is shared).
    let k = (p.interferer_range_m * beta).round() as i64;
    let t0 = Instant::now();
    let mut acc = 0.0;
    for c in 1..=k {
        acc += p_sinr_direct(&p, d, c as f64 / beta);
    }
    black_box(acc);
    let direct = t0.elapsed();
    println!(
        "one distance (beta {beta}, d {d} m, {k} interferer classes): tabulated {:.3} ms, literal double sum {:.1} ms, ratio {:.0}x",
        ms(tab),
        ms(direct),
        direct.as_secs_f64() / tab.as_secs_f64()
    );
}

fn bench_lookup() {
    println!("\n== PDR lookup ==");
    let cfg = LinkConfig::default();
    let table = channel_from_config(&cfg, 0.06).expect("valid");
    let m = Cv2xModel::new(&cfg.cv2x, 0.06).expect("valid");
    let n = 200_000usize;
    let ds: Vec<f64> = (0..n).map(|i| (i as f64 * 0.613) % 1100.0).collect();
    let t0 = Instant::now();
    let mut s = 0.0;
    for &d in &ds {
        s += table.pdr(black_box(d));
    }
    black_box(s);
    let tab = t0.elapsed().as_secs_f64() / n as f64;
    let nd = 200usize;
    let t0 = Instant::now();
    let mut s = 0.0;
    for &d in ds.iter().take(nd) {
        s += m.row(black_box(d)).pdr;
    }
    black_box(s);
    let dir = t0.elapsed().as_secs_f64() / nd as f64;
    println!(
        "interpolated table {:.1} ns/lookup, direct model evaluation {:.1} us/eval, ratio {:.0}x",
        tab * 1e9,
        dir * 1e6,
        dir / tab
    );
}

fn bench_tick(ticks: u64) {
    println!("\n== One tick, full fleet (300 vehicles, 150 CAVs x 25 objects) ==");
    let cfg = LinkConfig::default();
    let link = channel_from_config(&cfg, 0.06).expect("valid");
    let ideal = channel_from_config(
        &LinkConfig {
            model: channel::LinkKind::Ideal,
            ..Default::default()
        },
        0.06,
    )
    .expect("valid");
    for inclusion in [Inclusion::All, Inclusion::Etsi] {
        let ccfg = CpmConfig {
            inclusion,
            ..Default::default()
        };
        let gt0 = fleet(0);
        let cavs: Vec<u32> = gt0
            .vehicles()
            .iter()
            .filter(|v| v.is_cav())
            .map(|v| v.id)
            .collect();
        let mut gens: Vec<CpmGenerator> = cavs
            .iter()
            .map(|&id| CpmGenerator::new(&ccfg, id))
            .collect();
        let mut gnss = GnssModel::new(&GnssConfig::default(), 5).expect("valid");
        let (mut t_gnss, mut t_gen, mut t_ego, mut t_all, mut t_ideal) = (
            Duration::ZERO,
            Duration::ZERO,
            Duration::ZERO,
            Duration::ZERO,
            Duration::ZERO,
        );
        let mut stats_ego = LinkStats::default();
        let mut stats_all = LinkStats::default();
        let mut stats_ideal = LinkStats::default();
        let mut objs = 0u64;
        let warm = 5;
        for tick in 0..ticks + warm {
            let gt = fleet(tick);
            let views: Vec<_> = cavs
                .iter()
                .map(|&id| track_list(id, tick, tick as f64 * TICK_S, &objects(id, tick)))
                .collect();
            let t0 = Instant::now();
            let fixes = gnss.fixes(&gt);
            let t1 = Instant::now();
            let cpms: Vec<_> = gens
                .iter_mut()
                .zip(&views)
                .map(|(g, v)| {
                    let fix = fixes.fixes[g.transmitter_id() as usize];
                    g.generate(tick, tick as f64 * TICK_S, [fix.x, fix.y], &[v], &[])
                        .0
                })
                .collect();
            let t2 = Instant::now();
            let refs: Vec<&ipc_types::Cpm> = cpms.iter().map(|c| c.as_ref()).collect();
            let index = VehicleIndex::new(&gt);
            let got = deliver_to(link.as_ref(), 5, tick, &index, 0, &refs, &mut stats_ego);
            let t3 = Instant::now();
            let mut n_all = 0usize;
            for &rx in &cavs {
                n_all +=
                    deliver_to(link.as_ref(), 5, tick, &index, rx, &refs, &mut stats_all).len();
            }
            let t4 = Instant::now();
            for &rx in &cavs {
                n_all +=
                    deliver_to(ideal.as_ref(), 5, tick, &index, rx, &refs, &mut stats_ideal).len();
            }
            let t5 = Instant::now();
            black_box((got, n_all));
            if tick >= warm {
                t_gnss += t1 - t0;
                t_gen += t2 - t1;
                t_ego += t3 - t2;
                t_all += t4 - t3;
                t_ideal += t5 - t4;
                objs += cpms.iter().map(|c| c.count as u64).sum::<u64>();
            }
        }
        let per = |d: Duration| ms(d) / ticks as f64;
        println!(
            "inclusion {:4}: GNSS fixes {:.3} ms/tick, CPM generation (150 CPMs, {:.1} objects/CPM) {:.3} ms/tick, \
             delivery to ego (149 links) {:.3} ms/tick, to every CAV ({} links) {:.3} ms/tick (ideal channel: {:.3} ms/tick, ratio cv2x/ideal {:.2}); \
             total {:.3} ms/tick = {:.1} % of the 100 ms tick",
            inclusion.name(),
            per(t_gnss),
            objs as f64 / (ticks as f64 * cavs.len() as f64),
            per(t_gen),
            per(t_ego),
            cavs.len() * (cavs.len() - 1),
            per(t_all),
            per(t_ideal),
            t_all.as_secs_f64() / t_ideal.as_secs_f64(),
            per(t_gnss + t_gen + t_all),
            per(t_gnss + t_gen + t_all),
        );
        let measured = stats_all.pdr_by_bin();
        println!(
            "  measured PDR (all CAV links) 0-50 m {:.3}, 250-300 m {:.3}, 450-500 m {:.3}; ego links {}",
            measured[0].pdr.unwrap_or(f64::NAN),
            measured[5].pdr.unwrap_or(f64::NAN),
            measured[9].pdr.unwrap_or(f64::NAN),
            stats_ego.total_sent()
        );
    }
}

/// CPM generation under the `all` rule into reused buffers (as the
/// pipeline does): the direct path (`generate_into`) against the
/// candidate path it shortcuts (`generate_general_into`), alternated,
/// best of 5, 7 stages x 70 CAVs x 30 objects a tick (the study's scale).
fn bench_cpm_paths(ticks: u64) {
    println!("\n== CPM generation, `all` rule, reused buffers: direct vs candidate path ==");
    let ccfg = CpmConfig::default();
    let (stages, ncav, nobj) = (7usize, 70u32, 30usize);
    let views: Vec<Vec<_>> = (0..ticks)
        .map(|tick| {
            (0..ncav)
                .map(|id| {
                    track_list(
                        id,
                        tick,
                        tick as f64 * TICK_S,
                        &objects(id, tick)[..nobj.min(25)],
                    )
                })
                .collect()
        })
        .collect();
    let mut gens: Vec<CpmGenerator> = (0..stages as u32 * ncav)
        .map(|k| CpmGenerator::new(&ccfg, k % ncav))
        .collect();
    let mut bufs: Vec<(Box<ipc_types::Cpm>, Box<ipc_types::TruthLabels>)> = (0..gens.len())
        .map(|_| (bytemuck::zeroed_box(), bytemuck::zeroed_box()))
        .collect();
    let mut best = [f64::INFINITY; 2];
    for _round in 0..5 {
        for (p, b) in best.iter_mut().enumerate() {
            let t0 = Instant::now();
            for (tick, vs) in views.iter().enumerate() {
                for (k, (g, (c, l))) in gens.iter_mut().zip(bufs.iter_mut()).enumerate() {
                    let v = [&*vs[k % ncav as usize]];
                    let t = tick as u64;
                    let st = if p == 0 {
                        g.generate_into(t, t as f64 * TICK_S, [0.0, 0.0], &v, &[], c, l)
                    } else {
                        g.generate_general_into(t, t as f64 * TICK_S, [0.0, 0.0], &v, &[], c, l)
                    };
                    black_box(st);
                }
            }
            *b = b.min(ms(t0.elapsed()) / ticks as f64);
        }
    }
    println!(
        "direct {:.3} ms/tick, candidate path {:.3} ms/tick (ratio {:.2}), {} CPMs a tick",
        best[0],
        best[1],
        best[1] / best[0],
        gens.len()
    );
}

fn main() {
    let mut ticks = 50u64;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--ticks") {
        match args.get(i + 1).and_then(|s| s.parse().ok()) {
            Some(n) => ticks = n,
            None => {
                eprintln!("--ticks needs a number");
                std::process::exit(2);
            }
        }
    }
    println!(
        "channel benchmark: {} logical CPUs, release build expected (debug numbers are meaningless)",
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    );
    bench_curve();
    bench_lookup();
    bench_tick(ticks);
    bench_cpm_paths(ticks);
}
