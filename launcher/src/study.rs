//! `v2xfuse study`: the campaign of docs/model.md §6 — every requested scenario at
//! every requested noise level over many independent runs.
//!
//! Each run draws mobility, ego and CAVs once and evaluates all scenarios on
//! it with common random numbers ([`crate::campaign::run_one`]). Runs are
//! distributed over `jobs` worker threads; their accumulators are merged in
//! run order, so the numbers do not depend on `--jobs` or on scheduling.
//!
//! Checkpoints: with [`StudyOptions::checkpoint`] set, the runs merged so
//! far (always a prefix 0..k of the run order) are written atomically every
//! `study.checkpoint_s` seconds; [`load_checkpoint`] reads them back, and a
//! study started from one merges runs k.. onto it. The merge is exact
//! (integer accumulators) and in the same order, so a resumed study gives
//! the same numbers as an uninterrupted one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};

use crate::campaign::{Plan, RunResult, run_one};
use crate::config::Config;
use crate::summary::{Provenance, Summary};

/// Progress callback: (runs done, runs total).
pub type Progress<'a> = &'a (dyn Fn(u64, u64) + Sync);

/// Checkpoint format version.
const CHECKPOINT_VERSION: u32 = 1;

/// The checkpoint of a study: its result-defining configuration and the
/// accumulators of runs `0..merged`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Format version ([`CHECKPOINT_VERSION`]).
    pub version: u32,
    /// The effective configuration without the keys that do not change
    /// results (`study.runs`, `study.jobs`, `study.out`,
    /// `study.checkpoint_s`).
    pub config: serde_json::Value,
    /// Runs merged: 0..merged.
    pub merged: u64,
    /// Accumulators per combo of the plan.
    pub stages: Vec<eval::ScenarioAccumulator>,
    /// Accumulators per V2X entry of the plan.
    pub v2x: Vec<eval::V2xAccumulator>,
    /// Per-run rows of runs `0..merged` ([`StudyOptions::run_rows`]; the
    /// sweep's paired statistics), as `f64::to_bits` so that they read back
    /// exactly (NaN included). Empty for a plain study, and then not written.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rows: Vec<Vec<u64>>,
}

/// A function of one run's accumulators, kept per run in run order (see
/// [`StudyOptions::run_rows`]).
pub type RunRows<'a> = &'a (dyn Fn(&RunResult) -> Vec<f64> + Sync);

/// How [`run_study_with`] checkpoints and where it starts.
#[derive(Default)]
pub struct StudyOptions<'a> {
    /// Write checkpoints to this file.
    pub checkpoint: Option<PathBuf>,
    /// Continue from this checkpoint (see [`load_checkpoint`]).
    pub resume: Option<Checkpoint>,
    /// Also keep, for every run, this function of its own accumulators
    /// (before it is merged; checkpointed with the merged prefix):
    /// [`run_study_rows`] returns them in run order. The study's results do
    /// not depend on it.
    pub run_rows: Option<RunRows<'a>>,
}

impl std::fmt::Debug for StudyOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StudyOptions")
            .field("checkpoint", &self.checkpoint)
            .field("resume", &self.resume.as_ref().map(|c| c.merged))
            .field("run_rows", &self.run_rows.is_some())
            .finish()
    }
}

/// The checkpoint file of a study writing to `out`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    out.join("checkpoint.json")
}

/// The part of `cfg` a checkpoint must agree with.
pub(crate) fn fingerprint(cfg: &Config) -> Result<serde_json::Value> {
    let mut v = serde_json::to_value(cfg).context("serialising the config")?;
    if let Some(study) = v.get_mut("study").and_then(|s| s.as_object_mut()) {
        for k in ["runs", "jobs", "out", "checkpoint_s"] {
            study.remove(k);
        }
    }
    Ok(v)
}

/// The first key path at which two JSON values differ, with both values.
pub(crate) fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    path: &str,
) -> Option<String> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(w)) => first_difference(u, w, &p),
                    (u, w) => Some(format!("{p}: {u:?} vs {w:?}")),
                }
            })
        }
        _ if a == b => None,
        _ => Some(format!("{path}: {a} vs {b}")),
    }
}

/// Reads the checkpoint at `path` for a study of `cfg`: `Ok(None)` if there
/// is none; an error naming the key if it was made with another
/// configuration, or if it holds more runs than `study.runs`.
pub fn load_checkpoint(cfg: &Config, path: &Path) -> Result<Option<Checkpoint>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let cp: Checkpoint =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    if cp.version != CHECKPOINT_VERSION {
        bail!(
            "{}: checkpoint version {} (this build reads {CHECKPOINT_VERSION})",
            path.display(),
            cp.version
        );
    }
    let want = fingerprint(cfg)?;
    if let Some(d) = first_difference(&cp.config, &want, "") {
        bail!(
            "{}: the checkpoint was made with another configuration ({d}; checkpoint vs now); \
             resume with the same config or start afresh without --resume",
            path.display()
        );
    }
    let plan = Plan::new(cfg)?;
    if cp.stages.len() != plan.combos.len() || cp.v2x.len() != plan.v2x.len() {
        bail!(
            "{}: {} scenario rows and {} V2X rows, the plan has {} and {}",
            path.display(),
            cp.stages.len(),
            cp.v2x.len(),
            plan.combos.len(),
            plan.v2x.len()
        );
    }
    if cp.merged > cfg.study.runs {
        bail!(
            "{}: {} runs are merged already, more than study.runs = {}",
            path.display(),
            cp.merged,
            cfg.study.runs
        );
    }
    Ok(Some(cp))
}

/// Runs the campaign described by `cfg` and returns its summary, writing
/// checkpoints and/or starting from one as `opts` says.
pub fn run_study_with(cfg: &Config, progress: Progress, opts: StudyOptions) -> Result<Summary> {
    run_study_rows(cfg, progress, opts).map(|(s, _, _)| s)
}

/// [`run_study_with`], also returning the rows of [`StudyOptions::run_rows`]
/// of every run in run order (empty without it) and the merged
/// accumulators the summary was made from.
pub fn run_study_rows(
    cfg: &Config,
    progress: Progress,
    opts: StudyOptions,
) -> Result<(Summary, Vec<Vec<f64>>, RunResult)> {
    let plan = Plan::new(cfg)?;
    let runs = cfg.study.runs;
    let jobs = effective_jobs(cfg.study.jobs)
        .min(runs.max(1) as u32)
        .max(1);
    let started = Instant::now();
    let row_of = opts.run_rows;
    let (start, total0, rows0) = match opts.resume {
        Some(cp) => {
            if row_of.is_some() && cp.rows.len() as u64 != cp.merged {
                bail!(
                    "the checkpoint holds {} per-run rows for {} merged runs \
                     (not written by this command?); start afresh without --resume",
                    cp.rows.len(),
                    cp.merged
                );
            }
            let rows: Vec<Vec<f64>> = cp
                .rows
                .iter()
                .map(|r| r.iter().map(|&b| f64::from_bits(b)).collect())
                .collect();
            (
                cp.merged,
                RunResult {
                    runs: cp.merged,
                    stages: cp.stages,
                    v2x: cp.v2x,
                },
                rows,
            )
        }
        None => (0, RunResult::empty(&plan), Vec::new()),
    };
    let fp = fingerprint(cfg)?;
    let every = std::time::Duration::from_secs_f64(cfg.study.checkpoint_s);
    let last_write = Mutex::new(Instant::now());
    // Writes the merged prefix (called with the merge lock held, so the
    // file always holds a consistent prefix 0..merged).
    let write_checkpoint = |merged: u64, total: &RunResult, rows: &[Vec<f64>]| -> Result<()> {
        let Some(path) = &opts.checkpoint else {
            return Ok(());
        };
        let cp = Checkpoint {
            version: CHECKPOINT_VERSION,
            config: fp.clone(),
            merged,
            stages: total.stages.clone(),
            v2x: total.v2x.clone(),
            rows: rows
                .iter()
                .map(|r| r.iter().map(|v| v.to_bits()).collect())
                .collect(),
        };
        let text = serde_json::to_vec(&cp).context("serialising the checkpoint")?;
        v2x_common::atomic::write_atomic(path, &text)
            .with_context(|| format!("writing {}", path.display()))
    };
    progress(start, runs);

    let next = AtomicU64::new(start);
    let done = AtomicU64::new(start);
    // Completed runs wait here until every earlier run is merged: the merge
    // order is the run order whatever the scheduling.
    type Pending = (
        u64,
        BTreeMap<u64, (RunResult, Vec<f64>)>,
        RunResult,
        Vec<Vec<f64>>,
    );
    let pending: Mutex<Pending> = Mutex::new((start, BTreeMap::new(), total0, rows0));
    let first_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);

    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    if first_error.lock().map(|e| e.is_some()).unwrap_or(true) {
                        return;
                    }
                    let run = next.fetch_add(1, Ordering::Relaxed);
                    if run >= runs {
                        return;
                    }
                    let seed = v2x_common::rng::run_seed(cfg.study.seed, run);
                    match run_one(&plan, run, seed) {
                        Ok(result) => {
                            let row = row_of.map(|f| f(&result)).unwrap_or_default();
                            if let Ok(mut guard) = pending.lock() {
                                let (
                                    ref mut next_merge,
                                    ref mut waiting,
                                    ref mut total,
                                    ref mut rows,
                                ) = *guard;
                                waiting.insert(run, (result, row));
                                let before = *next_merge;
                                while let Some((r, row)) = waiting.remove(next_merge) {
                                    total.merge(&r);
                                    if row_of.is_some() {
                                        rows.push(row);
                                    }
                                    *next_merge += 1;
                                }
                                let due = last_write
                                    .lock()
                                    .map(|t| t.elapsed() >= every)
                                    .unwrap_or(false);
                                if *next_merge > before && due {
                                    if let Err(e) = write_checkpoint(*next_merge, total, rows)
                                        && let Ok(mut slot) = first_error.lock()
                                    {
                                        slot.get_or_insert(e);
                                    }
                                    if let Ok(mut t) = last_write.lock() {
                                        *t = Instant::now();
                                    }
                                }
                            }
                            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                            progress(d, runs);
                        }
                        Err(e) => {
                            if let Ok(mut slot) = first_error.lock() {
                                slot.get_or_insert(e.context(format!("run {run} (seed {seed})")));
                            }
                            return;
                        }
                    }
                }
            });
        }
    });

    if let Some(e) = first_error
        .into_inner()
        .map_err(|_| anyhow!("worker panicked"))?
    {
        return Err(e);
    }
    let (merged_runs, waiting, total, rows) = pending
        .into_inner()
        .map_err(|_| anyhow!("a worker thread panicked"))?;
    if merged_runs != runs || !waiting.is_empty() {
        return Err(anyhow!(
            "internal error: merged {merged_runs} of {runs} runs"
        ));
    }
    let mut summary = total.summary(&plan, cfg);
    summary.provenance = Provenance {
        version: env!("CARGO_PKG_VERSION").to_string(),
        jobs,
        elapsed_s: started.elapsed().as_secs_f64(),
        mode: "campaign".into(),
        supervision: None,
    };
    Ok((summary, rows, total))
}

/// `jobs = 0` means one worker per core.
pub fn effective_jobs(jobs: u32) -> u32 {
    if jobs > 0 {
        jobs
    } else {
        std::thread::available_parallelism()
            .map(|n| n.get() as u32)
            .unwrap_or(1)
    }
}
