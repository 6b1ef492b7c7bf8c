//! Study throughput: runs per second and ticks per second of the full
//! campaign (all scenarios, both noise levels) at `--jobs 1` and on all
//! cores, and the projected time of the full 1000-run study.
//!
//! It runs the study in this process through the launcher library (the
//! code behind `v2xfuse study`: `launcher::config::Config::load`,
//! `launcher::study::run_study_with`) and reads the campaign's own timing
//! from its summary (`provenance.elapsed_s`, which excludes writing the
//! outputs). Baselines in the same run: `--jobs 1` (the ratio
//! is the parallel speed-up) and, on all cores, every CAV simulated
//! (`study.perceiver_radius_m = 0`, the model taken literally; the ratio is
//! what the default perceiver selection saves, with the same results).
//!
//! `cargo run --release -p bench --bin study -- [RUNS]` (default 20 runs).

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Runs the study with the `KEY=VALUE` overrides `sets` and returns
/// (elapsed seconds of the campaign, runs, rows).
fn study(runs: u64, jobs: u32, sets: &[&str]) -> (f64, u64, usize) {
    let mut all = vec![
        format!("study.runs={runs}"),
        format!("study.jobs={jobs}"),
        "study.seed=1".to_string(),
    ];
    all.extend(sets.iter().map(|s| s.to_string()));
    let cfg = launcher::config::Config::load(None, &all).expect("the study configuration");
    let summary = launcher::study::run_study_with(&cfg, &|_, _| {}, Default::default())
        .unwrap_or_else(|e| {
            eprintln!("the study failed: {e:#}");
            std::process::exit(1);
        });
    (
        summary.provenance.elapsed_s,
        summary.runs,
        summary.results.len(),
    )
}

fn main() {
    let runs: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get() as u32)
        .unwrap_or(1);
    let ticks_per_run = 110.0; // 1 s sensing warm-up + 10 s recorded, 10 Hz
    println!("study throughput: {runs} runs, all scenarios x noise levels");
    println!(
        "conditions: {} | {cores} cores | release profile | built-in mobility",
        cpu_model()
    );
    let (t1, r1, rows) = study(runs, 1, &[]);
    let (tn, rn, _) = study(runs, cores, &[]);
    let (t0, r0, _) = study(runs, cores, &["study.perceiver_radius_m=0"]);
    for (label, t, r) in [
        ("--jobs 1", t1, r1),
        ("all cores", tn, rn),
        ("every CAV", t0, r0),
    ] {
        println!(
            "{label:>10}: {t:8.2} s  {:7.3} runs/s  {:8.1} ticks/s ({rows} result rows per run)  full 1000-run study: {:.1} min",
            r as f64 / t,
            r as f64 * ticks_per_run / t,
            1000.0 * t / r as f64 / 60.0
        );
    }
    println!("parallel speed-up (all cores / --jobs 1): {:.2}x", t1 / tn);
    println!(
        "every CAV simulated / default selection (all cores): {:.2}x",
        (t0 / r0 as f64) / (tn / rn as f64)
    );
    println!("target: the full 1000-run study in at most 3 minutes on 2 cores");
    // On another core count, scale the all-cores rate to 2 cores (the
    // speed-up above is near linear); the ratio is how far the run is
    // from the target on this machine's cores.
    let on_two = 1000.0 * tn / rn as f64 / 60.0 * (cores as f64 / 2.0);
    println!(
        "  projected on 2 cores of this machine: {on_two:.1} min ({}: {:.2}x the target)",
        if on_two <= 3.0 { "met" } else { "not met" },
        on_two / 3.0
    );
}
