//! Study throughput: runs per second and ticks per second of the full
//! campaign (all scenarios, both noise levels) at `--jobs 1` and on all
//! cores, and the projected time of the full 1000-run study.
//!
//! It drives the real `v2xfuse study` binary (built next to this one:
//! `cargo build --release -p launcher` first) and reads the campaign's own
//! timing from `summary.json` (`provenance.elapsed_s`, which excludes
//! writing the figures). Baseline in the same run: `--jobs 1`; the ratio is
//! the parallel speed-up.
//!
//! `cargo run --release -p bench --bin study -- [RUNS]` (default 20 runs).

use std::path::PathBuf;
use std::process::Command;

fn v2xfuse() -> PathBuf {
    let exe = std::env::current_exe().expect("current_exe");
    let p = exe.parent().expect("target dir").join("v2xfuse");
    if !p.exists() {
        eprintln!(
            "{} not found: run `cargo build --release -p launcher` first",
            p.display()
        );
        std::process::exit(2);
    }
    p
}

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

/// Runs the study and returns (elapsed seconds of the campaign, runs, rows).
fn study(runs: u64, jobs: u32) -> (f64, u64, usize) {
    let dir =
        std::env::temp_dir().join(format!("v2xfuse-bench-study-{}-{jobs}", std::process::id()));
    let out = Command::new(v2xfuse())
        .args([
            "study",
            "--quiet",
            "--runs",
            &runs.to_string(),
            "--jobs",
            &jobs.to_string(),
            "--seed",
            "1",
        ])
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("running v2xfuse study");
    if !out.status.success() {
        eprintln!(
            "v2xfuse study failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::process::exit(1);
    }
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    let v: serde_json::Value = serde_json::from_str(&text).expect("summary.json parses");
    let _ = std::fs::remove_dir_all(&dir);
    (
        v["provenance"]["elapsed_s"].as_f64().unwrap_or(f64::NAN),
        v["runs"].as_u64().unwrap_or(0),
        v["results"].as_array().map(|a| a.len()).unwrap_or(0),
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
    let (t1, r1, rows) = study(runs, 1);
    let (tn, rn, _) = study(runs, cores);
    for (label, t, r) in [("--jobs 1", t1, r1), ("all cores", tn, rn)] {
        println!(
            "{label:>10}: {t:8.2} s  {:7.3} runs/s  {:8.1} ticks/s ({rows} result rows per run)  full 1000-run study: {:.1} min",
            r as f64 / t,
            r as f64 * ticks_per_run / t,
            1000.0 * t / r as f64 / 60.0
        );
    }
    println!("parallel speed-up (all cores / --jobs 1): {:.2}x", t1 / tn);
    println!("target: the full 1000-run study in under 2 minutes on 2 cores");
    // On another core count, scale the all-cores rate to 2 cores (the
    // speed-up above is near linear); the ratio is how far the run is
    // from the target on this machine's cores.
    let on_two = 1000.0 * tn / rn as f64 / 60.0 * (cores as f64 / 2.0);
    println!(
        "  projected on 2 cores of this machine: {on_two:.1} min ({}: {:.2}x the target)",
        if on_two < 2.0 { "met" } else { "not met" },
        on_two / 2.0
    );
}
