//! World-stage benchmark: built-in mobility ticks per second on the full
//! 5 km, 4-lane, 60 veh/km road (docs/model.md §1), the cost of one run (warm-up
//! included), and the same with the naive O(n^2) leader search as the
//! baseline (`world::testing`, not a configuration key), reported as a
//! ratio.
//!
//! `cargo run --release -p bench --bin world [-- RUNS]`

use std::time::Instant;

use world::builtin::Traffic;
use world::{World, WorldConfig, WorldError};

fn cpu() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// How a benchmark builds its traffic and its worlds: the production
/// constructors or the baseline's.
struct Build {
    traffic: fn(&WorldConfig, u64) -> Result<Traffic, WorldError>,
    world: fn(&WorldConfig, u64) -> Result<World, WorldError>,
}

const SORTED: Build = Build {
    traffic: Traffic::new,
    world: World::new,
};

const NAIVE: Build = Build {
    traffic: world::testing::naive_traffic,
    world: world::testing::naive_world,
};

/// Ticks per second of `Traffic::tick` after the warm-up.
fn tick_rate(b: &Build, cfg: &WorldConfig, ticks: u64) -> f64 {
    let mut t = (b.traffic)(cfg, 7).expect("valid config");
    t.advance(cfg.mobility_warmup_s);
    let start = Instant::now();
    for _ in 0..ticks {
        t.tick();
    }
    ticks as f64 / start.elapsed().as_secs_f64()
}

/// Mean wall time of one whole run (World::new + every frame), ms.
fn run_cost(b: &Build, cfg: &WorldConfig, runs: u64) -> (f64, f64) {
    let mut frames = 0u64;
    let start = Instant::now();
    for seed in 0..runs {
        let mut w = (b.world)(cfg, seed).expect("valid config");
        while let Some(f) = w.next_frame() {
            frames += u64::from(f.count > 0);
        }
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / runs as f64;
    (ms, frames as f64 / runs as f64)
}

fn main() {
    let runs: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let sorted = WorldConfig::default();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    println!("world benchmark (built-in mobility, docs/model.md §1)");
    println!(
        "conditions: CPU {} ({cores} logical cores, 1 thread used), profile {}, road {} m x {} lanes, {} vehicles, dt 0.1 s x {} substeps, mobility warm-up {} s, run = warm-up + {} ticks",
        cpu(),
        if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        },
        sorted.road_length_m,
        sorted.lanes,
        sorted.vehicle_count(),
        sorted.substeps,
        sorted.mobility_warmup_s,
        sorted.total_ticks()
    );
    let ticks = 3000;
    let rs = tick_rate(&SORTED, &sorted, ticks);
    let rn = tick_rate(&NAIVE, &sorted, ticks / 10);
    println!(
        "ticks/s, sorted per-lane leader search : {rs:>10.0} ({:.1} us/tick)",
        1e6 / rs
    );
    println!(
        "ticks/s, naive O(n^2) leader search     : {rn:>10.0} ({:.1} us/tick)",
        1e6 / rn
    );
    println!(
        "speed-up sorted / naive                 : {:>10.1}x",
        rs / rn
    );
    let (ms, frames) = run_cost(&SORTED, &sorted, runs);
    let (msn, _) = run_cost(&NAIVE, &sorted, (runs / 10).max(1));
    println!(
        "one run (World::new + {frames:.0} frames), sorted : {ms:>8.2} ms (mean of {runs} seeds)"
    );
    println!(
        "one run, naive                          : {msn:>8.2} ms (mean of {} seeds)",
        (runs / 10).max(1)
    );
    println!(
        "run cost ratio naive / sorted           : {:>10.1}x",
        msn / ms
    );
    println!(
        "1000-run campaign mobility, sorted      : {:>8.1} s on one core",
        ms
    );
}
