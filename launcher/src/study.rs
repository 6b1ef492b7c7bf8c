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
//!
//! Integrity: a checkpoint carries two SHA-256 digests
//! ([`CheckpointDigest`]): one of its own contents (everything in it but
//! the digest of the contents) and one of the result-defining
//! configuration it was made with. [`load_checkpoint`] recomputes both and
//! refuses a checkpoint whose contents do not match (edited or damaged: a
//! resume would give wrong numbers) or whose configuration is not the
//! current one (naming the first key that differs).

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

/// Checkpoint format version (2: with [`CheckpointDigest`]).
const CHECKPOINT_VERSION: u32 = 2;

/// The digests of a checkpoint (SHA-256, 64 hex digits each).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointDigest {
    /// Of the checkpoint's JSON as this build writes it, with this field
    /// empty: any edit of a value (accumulators, rows, run count,
    /// configuration, the other digest) changes it.
    pub contents_sha256: String,
    /// Of the result-defining configuration ([`Checkpoint::config`]); the
    /// same text as the configuration digest of a shard's `part.json`.
    pub config_sha256: String,
}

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
    /// Digests of the contents and of the configuration (absent in a
    /// version 1 file, which is refused by its version).
    #[serde(default)]
    pub digest: CheckpointDigest,
}

impl Checkpoint {
    /// The SHA-256 of the contents: the JSON of `self` with
    /// `digest.contents_sha256` empty.
    fn contents_digest(&self) -> Result<String> {
        let mut c = self.clone();
        c.digest.contents_sha256.clear();
        let text = serde_json::to_vec(&c).context("serialising the checkpoint")?;
        Ok(crate::shard::sha256_hex(&text))
    }

    /// Fills both digests (the configuration's from `config`).
    fn seal(mut self) -> Result<Checkpoint> {
        self.digest.config_sha256 = config_sha256(&self.config)?;
        self.digest.contents_sha256 = self.contents_digest()?;
        Ok(self)
    }
}

/// The SHA-256 of a result-defining configuration ([`fingerprint`]).
fn config_sha256(fp: &serde_json::Value) -> Result<String> {
    // serde_json's maps are ordered by key: the text is canonical.
    let text = serde_json::to_vec(fp).context("serialising the configuration")?;
    Ok(crate::shard::sha256_hex(&text))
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
                    (u, w) => {
                        let show =
                            |v: Option<&Value>| v.map_or("absent".to_string(), Value::to_string);
                        Some(format!("{p}: {} vs {}", show(u), show(w)))
                    }
                }
            })
        }
        _ if a == b => None,
        _ => Some(format!("{path}: {a} vs {b}")),
    }
}

/// Reads the checkpoint at `path` for a study of `cfg`: `Ok(None)` if there
/// is none; an error naming the file if its contents do not match their
/// digest (edited or damaged), naming the key if it was made with another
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
    let found = cp.contents_digest()?;
    if found != cp.digest.contents_sha256 {
        bail!(
            "{}: the checkpoint's contents do not match their digest (contents_sha256 {}, \
             computed {found}): the file was edited or damaged, and resuming from it would give \
             wrong numbers; start afresh without --resume",
            path.display(),
            cp.digest.contents_sha256
        );
    }
    let want = fingerprint(cfg)?;
    if config_sha256(&cp.config)? != cp.digest.config_sha256 {
        bail!(
            "{}: the checkpoint's configuration does not match its config_sha256; \
             start afresh without --resume",
            path.display()
        );
    }
    if config_sha256(&want)? != cp.digest.config_sha256 {
        let d = first_difference(&cp.config, &want, "")
            .unwrap_or_else(|| "the configuration digests differ".to_string());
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
            digest: CheckpointDigest::default(),
        }
        .seal()?;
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

    let next_run = || {
        let run = next.fetch_add(1, Ordering::Relaxed);
        (run < runs).then_some(run)
    };
    run_on_workers(&plan, cfg.study.seed, jobs, next_run, |run, result| {
        let row = row_of.map(|f| f(&result)).unwrap_or_default();
        let mut guard = pending
            .lock()
            .map_err(|_| anyhow!("a worker thread panicked"))?;
        let (ref mut next_merge, ref mut waiting, ref mut total, ref mut rows) = *guard;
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
            let written = write_checkpoint(*next_merge, total, rows);
            if let Ok(mut t) = last_write.lock() {
                *t = Instant::now();
            }
            written?;
        }
        drop(guard);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, runs);
        Ok(())
    })?;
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

/// Runs the campaign's runs on `jobs` worker threads: each worker takes
/// the next run from `next_run` (None: no more), runs it with its seed
/// (`v2x_common::rng::run_seed(seed, run)`) and hands the result to
/// `on_result(run, result)` on its own thread. The first error, of a run
/// (named with its seed) or of `on_result`, stops every worker before its
/// next run and is returned.
pub(crate) fn run_on_workers(
    plan: &Plan,
    seed: u64,
    jobs: u32,
    next_run: impl Fn() -> Option<u64> + Sync,
    on_result: impl Fn(u64, RunResult) -> Result<()> + Sync,
) -> Result<()> {
    let first_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let fail = |e: anyhow::Error| {
        if let Ok(mut slot) = first_error.lock() {
            slot.get_or_insert(e);
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                while first_error.lock().is_ok_and(|e| e.is_none()) {
                    let Some(run) = next_run() else {
                        return;
                    };
                    let seed = v2x_common::rng::run_seed(seed, run);
                    let done = run_one(plan, run, seed)
                        .map_err(|e| e.context(format!("run {run} (seed {seed})")))
                        .and_then(|result| on_result(run, result));
                    if let Err(e) = done {
                        fail(e);
                        return;
                    }
                }
            });
        }
    });
    match first_error
        .into_inner()
        .map_err(|_| anyhow!("a worker thread panicked"))?
    {
        Some(e) => Err(e),
        None => Ok(()),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    fn small(extra: &[&str]) -> Config {
        let mut sets: Vec<String> = [
            "world.record_s=1.0",
            "study.checkpoint_s=0",
            "study.runs=3",
            "study.seed=5",
            "study.scenarios=[\"O2\"]",
            "study.noise=[\"high\"]",
            "study.jobs=1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        sets.extend(extra.iter().map(|s| s.to_string()));
        Config::load(None, &sets).unwrap()
    }

    /// Issue 17: a well-formed but edited checkpoint resumed to wrong
    /// numbers with exit 0. Now one edited number is refused naming the
    /// file and the cause; another configuration is refused naming the key;
    /// a checkpoint sealed again after the edit is read as written (so the
    /// refusal is the digest's doing, and a resume really starts from the
    /// stored accumulators: their runs counted twice change the numbers).
    #[test]
    fn edited_checkpoint_is_refused_and_config_change_named() {
        let d = tempfile::tempdir().unwrap();
        let path = checkpoint_path(d.path());
        let mut two = small(&[]);
        two.study.runs = 2;
        run_study_with(
            &two,
            &|_, _| {},
            StudyOptions {
                checkpoint: Some(path.clone()),
                ..Default::default()
            },
        )
        .unwrap();
        let cfg = small(&[]);
        let cp = load_checkpoint(&cfg, &path).unwrap().unwrap();
        assert_eq!(cp.merged, 2);
        assert_eq!(cp.digest.contents_sha256.len(), 64);
        assert_eq!(
            cp.digest.config_sha256,
            config_sha256(&fingerprint(&cfg).unwrap()).unwrap()
        );

        // One number edited in place (the first positive count of the file).
        let text = std::fs::read_to_string(&path).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["merged"] = serde_json::Value::from(1u64);
        let edited = d.path().join("edited");
        std::fs::create_dir_all(&edited).unwrap();
        std::fs::write(checkpoint_path(&edited), v.to_string()).unwrap();
        let e = format!(
            "{:#}",
            load_checkpoint(&cfg, &checkpoint_path(&edited)).unwrap_err()
        );
        assert!(
            e.contains(&checkpoint_path(&edited).display().to_string())
                && e.contains("edited or damaged")
                && e.contains("contents_sha256"),
            "{e}"
        );
        // An accumulator edited: refused the same way.
        let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
        let first_number = find_positive_int(&mut w["stages"]).expect("a count in the stages");
        *first_number = serde_json::Value::from(first_number.as_u64().unwrap() + 1);
        std::fs::write(checkpoint_path(&edited), w.to_string()).unwrap();
        let e = format!(
            "{:#}",
            load_checkpoint(&cfg, &checkpoint_path(&edited)).unwrap_err()
        );
        assert!(e.contains("edited or damaged"), "{e}");

        // Another configuration: named, not called an edit.
        let other = small(&["fusion.gate_m=4"]);
        let e = format!("{:#}", load_checkpoint(&other, &path).unwrap_err());
        assert!(
            e.contains("another configuration") && e.contains("fusion.gate_m: 5.0 vs 4.0"),
            "{e}"
        );
        assert!(!e.contains("Some(") && !e.contains("Number("), "{e}");

        // Edited, then sealed again: accepted, and resuming counts runs 0..1
        // twice, so the numbers differ from the uninterrupted study's.
        let mut resealed = cp.clone();
        resealed.merged = 1;
        let resealed = resealed.seal().unwrap();
        let whole = run_study_with(&cfg, &|_, _| {}, StudyOptions::default()).unwrap();
        let from_cp = run_study_with(
            &cfg,
            &|_, _| {},
            StudyOptions {
                resume: Some(cp),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(from_cp.results, whole.results);
        let doubled = run_study_with(
            &cfg,
            &|_, _| {},
            StudyOptions {
                resume: Some(resealed),
                ..Default::default()
            },
        )
        .unwrap();
        assert_ne!(doubled.results, whole.results);

        // A version 1 file (no digests): refused by its version.
        v["version"] = serde_json::Value::from(1u64);
        std::fs::write(checkpoint_path(&edited), v.to_string()).unwrap();
        let e = format!(
            "{:#}",
            load_checkpoint(&cfg, &checkpoint_path(&edited)).unwrap_err()
        );
        assert!(e.contains("checkpoint version 1"), "{e}");
    }

    /// Issue 17: a key present on one side only reads "absent", not
    /// `None` / `Some(Number(..))`.
    #[test]
    fn first_difference_in_plain_words() {
        let a = serde_json::json!({"fusion": {"gate_m": 5.0, "extra": 1}});
        let b = serde_json::json!({"fusion": {"gate_m": 5.0}});
        assert_eq!(
            first_difference(&a, &b, "").unwrap(),
            "fusion.extra: 1 vs absent"
        );
    }

    fn find_positive_int(v: &mut serde_json::Value) -> Option<&mut serde_json::Value> {
        match v {
            serde_json::Value::Number(n) if n.as_u64().is_some_and(|k| k > 0) => Some(v),
            serde_json::Value::Array(a) => a.iter_mut().find_map(find_positive_int),
            serde_json::Value::Object(o) => o.values_mut().find_map(find_positive_int),
            _ => None,
        }
    }
}
