//! The pipeline benchmark: the real stage processes through the launcher
//! (`v2xfuse run`), lockstep at full rate and real time at 10 Hz, against
//! `v2xfuse run --in-process` in the same run, read back from each run's
//! `latency.json` and `summary.json`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde_json::Value;

/// The stages in pipeline order.
pub const STAGES: [&str; 5] = ["world", "sensing", "channel", "fusion", "eval"];

/// The command that builds the launcher and every stage binary.
pub const BUILD_COMMAND: &str =
    "cargo build --release -p launcher -p world -p sensing -p channel -p fusion -p eval --bins";

/// Warm-up ticks the world adds to the recorded ones (the sensing warm-up).
pub const WARMUP_TICKS: u64 = 10;

/// `v2xfuse` next to this binary, with its stage binaries; or the command
/// that builds them.
pub fn launcher() -> Result<PathBuf, String> {
    let me = std::env::current_exe().map_err(|e| e.to_string())?;
    let dir = me.parent().unwrap_or(Path::new("."));
    let missing: Vec<String> = std::iter::once("v2xfuse".to_string())
        .chain(STAGES.iter().map(|s| format!("v2xfuse-{s}")))
        .filter(|b| !dir.join(b).is_file())
        .collect();
    if missing.is_empty() {
        Ok(dir.join("v2xfuse"))
    } else {
        Err(format!(
            "{} not found in {}: build them first with `{BUILD_COMMAND}`",
            missing.join(", "),
            dir.display()
        ))
    }
}

/// One `v2xfuse run`.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// `lockstep`, `realtime` or `in-process`.
    pub mode: String,
    /// Recorded ticks asked for (the run adds [`WARMUP_TICKS`]).
    pub ticks: u64,
    /// The run's own elapsed time (`summary.json` provenance: from the
    /// world's start to the last tick, process start-up and readiness
    /// excluded), s; the command's wall time if absent.
    pub run_s: f64,
    /// The command's wall time, s.
    pub command_s: f64,
    /// `latency.json` (null for in-process runs, which write none).
    pub latency: Value,
    /// Output directory.
    pub dir: PathBuf,
}

impl RunOutcome {
    /// Run time per tick (warm-up ticks included), ms.
    pub fn ms_per_tick(&self) -> f64 {
        1e3 * self.run_s / (self.ticks + WARMUP_TICKS) as f64
    }

    /// A metric of a stage from `latency.json`, if recorded.
    pub fn metric(&self, stage: &str, metric: &str) -> Option<&Value> {
        self.latency["stages"][stage].get(metric)
    }
}

fn read_json(path: &Path) -> Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

/// Runs `v2xfuse run --out <dir> <extra>`; fails with the stderr's tail.
pub fn run(
    exe: &Path,
    dir: &Path,
    mode: &str,
    ticks: u64,
    extra: &[&str],
) -> Result<RunOutcome, String> {
    let _ = std::fs::remove_dir_all(dir);
    let t = Instant::now();
    let out = Command::new(exe)
        .arg("run")
        .arg("--out")
        .arg(dir)
        .arg("--ticks")
        .arg(ticks.to_string())
        .args(extra)
        .output()
        .map_err(|e| format!("running {}: {e}", exe.display()))?;
    let command_s = t.elapsed().as_secs_f64();
    let _ = std::fs::write(dir.join("stdout.txt"), &out.stdout);
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(15).collect();
        return Err(format!(
            "v2xfuse run {mode} failed ({}):\n{}",
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        ));
    }
    let summary = read_json(&dir.join("summary.json"));
    Ok(RunOutcome {
        mode: mode.to_string(),
        ticks,
        run_s: summary["provenance"]["elapsed_s"]
            .as_f64()
            .unwrap_or(command_s),
        command_s,
        latency: read_json(&dir.join("latency.json")),
        dir: dir.to_path_buf(),
    })
}

/// The three runs of the benchmark.
#[derive(Debug, Clone)]
pub struct PipelineRuns {
    /// `--in-process`, the baseline.
    pub in_process: RunOutcome,
    /// `--clock lockstep`.
    pub lockstep: RunOutcome,
    /// `--clock realtime`.
    pub realtime: RunOutcome,
}

/// In-process and lockstep with `ticks` recorded ticks, real time for
/// `realtime_s` seconds (10 ticks per second), outputs under `dir`.
pub fn run_all(dir: &Path, ticks: u64, realtime_s: f64) -> Result<PipelineRuns, String> {
    let exe = launcher()?;
    let in_process = run(
        &exe,
        &dir.join("in-process"),
        "in-process",
        ticks,
        &["--in-process"],
    )?;
    let lockstep = run(
        &exe,
        &dir.join("lockstep"),
        "lockstep",
        ticks,
        &["--clock", "lockstep"],
    )?;
    let rt_ticks = (realtime_s * 10.0).round().max(1.0) as u64;
    let realtime = run(
        &exe,
        &dir.join("realtime"),
        "realtime",
        rt_ticks,
        &["--clock", "realtime"],
    )?;
    Ok(PipelineRuns {
        in_process,
        lockstep,
        realtime,
    })
}
