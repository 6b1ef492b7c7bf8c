//! Shards of a campaign (issue 20): `v2xfuse study --shard I/N` and
//! `v2xfuse sweep --shard I/N` run a share of the runs and write a partial
//! result, `<out>/part.json`, that `v2xfuse merge` ([`crate::merge`]) turns
//! into the outputs of the whole campaign.
//!
//! The split: run `r` (of `0..study.runs`) belongs to shard `r mod N`, so
//! shard `I` runs `I, I + N, I + 2N, ...`. It depends on the run index
//! alone: every N from 1 up is valid, and with N larger than the run count
//! shards `runs..N` hold no run and write a part with no runs. Each run is
//! the same run as in an unsharded study (its seed is
//! `v2x_common::rng::run_seed(study.seed, r)`), and the accumulators merge
//! exactly in any order (integer counts and fixed-point sums), so merged
//! shards give the unsharded numbers value for value.
//!
//! A part holds, per variant (one for a study), the effective configuration
//! and the merged accumulators of the shard's runs (for a sweep also the
//! per-run rows of its paired statistics, by run index), plus the run
//! indices covered and a digest of the result-defining configuration
//! ([`config_digest`]). It is written atomically (temporary file, then
//! rename): a shard that fails leaves no part, or the part of an earlier
//! attempt, never a half-written one.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::campaign::{Plan, RunResult};
use crate::config::Config;
use crate::study::{Progress, RunRows, effective_jobs, fingerprint, run_on_workers};

/// Name of the partial result in a shard's output directory.
pub const PART_FILE: &str = "part.json";

/// `format` of a part file.
pub const PART_FORMAT: &str = "v2xfuse-part";

/// Part format version.
pub const PART_VERSION: u32 = 1;

/// One shard of a split into `count` shards: the runs `r` with
/// `r mod count == index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Shard {
    /// Shard index, `0..count`.
    pub index: u64,
    /// Number of shards, at least 1.
    pub count: u64,
}

impl Shard {
    /// Shard `index` of `count` (`index < count`, `count >= 1`).
    pub fn new(index: u64, count: u64) -> Result<Shard> {
        if count == 0 {
            bail!("--shard {index}/{count}: the number of shards must be at least 1");
        }
        if index >= count {
            bail!(
                "--shard {index}/{count}: the shard index must be below the number of shards \
                 (0..{count})"
            );
        }
        Ok(Shard { index, count })
    }

    /// The runs of this shard among `0..runs`, ascending.
    pub fn runs(&self, runs: u64) -> Vec<u64> {
        (self.index..runs).step_by(self.count as usize).collect()
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> Result<Shard> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| anyhow!("--shard expects I/N (e.g. 0/4), got `{s}`"))?;
        let parse = |x: &str, what: &str| {
            x.trim().parse::<u64>().map_err(|_| {
                anyhow!("--shard `{s}`: the {what} `{x}` is not a non-negative integer")
            })
        };
        Shard::new(parse(i, "index")?, parse(n, "number of shards")?)
    }
}

/// The command that wrote a part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PartKind {
    /// `v2xfuse study --shard`.
    Study,
    /// `v2xfuse sweep --shard`.
    Sweep,
}

impl PartKind {
    /// The subcommand's name.
    pub fn name(self) -> &'static str {
        match self {
            PartKind::Study => "study",
            PartKind::Sweep => "sweep",
        }
    }
}

/// What a sweep's comparison needs besides its variants.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepPlot {
    /// `--plot-scenario`.
    pub scenario: String,
    /// `--plot-noise`.
    pub noise: String,
}

/// One variant's share of a part (the study's only one has an empty name).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PartVariant {
    /// Variant name (its directory under the sweep's `--out`); empty for a
    /// study.
    pub name: String,
    /// The variant's `KEY=VALUE` keys (a sweep's), for the comparison.
    #[serde(default)]
    pub sets: Vec<String>,
    /// The full effective configuration of the shard.
    pub config: serde_json::Value,
    /// Merged accumulators of the shard's runs, per combo of the plan.
    pub stages: Vec<eval::ScenarioAccumulator>,
    /// Merged accumulators of the shard's runs, per V2X entry of the plan.
    pub v2x: Vec<eval::V2xAccumulator>,
    /// A sweep's per-run rows ([`crate::paired::Layout::row`]), one per
    /// entry of [`Part::run_indices`] in that order, as `f64::to_bits`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rows: Vec<Vec<u64>>,
}

/// The partial result of one shard (`<out>/part.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Part {
    /// Always [`PART_FORMAT`].
    pub format: String,
    /// [`PART_VERSION`].
    pub version: u32,
    /// The command that wrote it.
    pub kind: PartKind,
    /// Which shard.
    pub shard: Shard,
    /// `study.runs` of the whole campaign.
    pub runs: u64,
    /// The runs this part covers, ascending.
    pub run_indices: Vec<u64>,
    /// [`config_digest`] of the variants (and a sweep's plot).
    pub config_digest: String,
    /// A sweep's figure choice.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plot: Option<SweepPlot>,
    /// v2xfuse version that wrote the part.
    pub v2xfuse_version: String,
    /// Worker threads used.
    pub jobs: u32,
    /// Wall-clock seconds of the shard.
    pub elapsed_s: f64,
    /// One entry per variant, in the sweep's order.
    pub variants: Vec<PartVariant>,
}

/// The SHA-256 (hex) of what defines the results of a campaign: the kind,
/// the total run count, every variant's name, keys and configuration
/// without the keys that do not change results (as in a checkpoint:
/// `study.runs`, `study.jobs`, `study.out`, `study.checkpoint_s`), and a
/// sweep's plot choice. Two parts with the same digest belong to one
/// campaign.
pub fn config_digest(
    kind: PartKind,
    runs: u64,
    variants: &[(String, Vec<String>, serde_json::Value)],
    plot: Option<&SweepPlot>,
) -> Result<String> {
    // serde_json's maps are ordered by key: the text is canonical.
    let canon = serde_json::json!({
        "kind": kind,
        "runs": runs,
        "variants": variants
            .iter()
            .map(|(n, s, fp)| serde_json::json!({"name": n, "sets": s, "config": fp}))
            .collect::<Vec<_>>(),
        "plot": plot,
    });
    let text = serde_json::to_vec(&canon).context("serialising the configuration")?;
    Ok(sha256_hex(&text))
}

/// The SHA-256 of `bytes` as 64 lower-case hex digits (the digests of
/// `part.json` and of the study checkpoint).
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The accumulators and per-run rows of one variant's share of runs.
pub struct ShardRuns {
    /// Merged accumulators of the runs.
    pub total: RunResult,
    /// Per-run rows by run, ascending (empty without a row function).
    pub rows: Vec<(u64, Vec<f64>)>,
    /// Worker threads used.
    pub jobs: u32,
}

/// Runs `runs` (run indices of the campaign `cfg`) on `study.jobs` worker
/// threads and merges their accumulators; with `row_of`, also keeps that
/// function of every run's own accumulators. The first failing run stops
/// the shard with an error naming it.
pub fn run_runs(
    cfg: &Config,
    plan: &Plan,
    runs: &[u64],
    row_of: Option<RunRows>,
    progress: Progress,
) -> Result<ShardRuns> {
    let n = runs.len() as u64;
    let jobs = effective_jobs(cfg.study.jobs).min(n.max(1) as u32).max(1);
    let next = AtomicU64::new(0);
    let done = AtomicU64::new(0);
    let total = Mutex::new((RunResult::empty(plan), Vec::new()));
    progress(0, n);
    let next_run = || {
        let k = next.fetch_add(1, Ordering::Relaxed);
        runs.get(k as usize).copied()
    };
    run_on_workers(plan, cfg.study.seed, jobs, next_run, |run, result| {
        let row = row_of.map(|f| f(&result));
        let mut t = total
            .lock()
            .map_err(|_| anyhow!("a worker thread panicked"))?;
        // Exact integer sums: the order of merging does not change them.
        t.0.merge(&result);
        if let Some(row) = row {
            t.1.push((run, row));
        }
        drop(t);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, n);
        Ok(())
    })?;
    let (total, mut rows) = total
        .into_inner()
        .map_err(|_| anyhow!("a worker thread panicked"))?;
    if total.runs != n {
        bail!("internal error: merged {} of {n} runs", total.runs);
    }
    rows.sort_by_key(|r| r.0);
    Ok(ShardRuns { total, rows, jobs })
}

/// One variant to run in a shard: its name, keys, configuration and, for a
/// sweep, the per-run row function.
pub struct ShardVariant<'a> {
    /// Name (empty for a study).
    pub name: String,
    /// `KEY=VALUE` keys of the variant.
    pub sets: Vec<String>,
    /// Effective configuration.
    pub cfg: &'a Config,
}

/// Runs `shard` of every variant (in order) and returns the part; the
/// sweep's rows are [`crate::paired::Layout::row`].
/// `progress(variant index, runs done, runs of the shard)`.
pub fn run_part(
    kind: PartKind,
    shard: Shard,
    variants: &[ShardVariant],
    plot: Option<SweepPlot>,
    progress: &(dyn Fn(usize, u64, u64) + Sync),
) -> Result<Part> {
    let started = Instant::now();
    let first = variants.first().ok_or_else(|| anyhow!("no variants"))?;
    let runs = first.cfg.study.runs;
    let indices = shard.runs(runs);
    let mut fps = Vec::new();
    let mut out = Vec::new();
    let mut jobs = 1;
    for (vi, v) in variants.iter().enumerate() {
        let plan = Plan::new(v.cfg)?;
        let layout_row = |r: &RunResult| crate::paired::Layout::row(&plan, v.cfg, r);
        let row_of: Option<RunRows> = match kind {
            PartKind::Sweep => Some(&layout_row),
            PartKind::Study => None,
        };
        let each = |d: u64, t: u64| progress(vi, d, t);
        let r = run_runs(v.cfg, &plan, &indices, row_of, &each).with_context(|| {
            if v.name.is_empty() {
                format!("shard {shard}")
            } else {
                format!("shard {shard}, variant `{}`", v.name)
            }
        })?;
        jobs = r.jobs;
        fps.push((v.name.clone(), v.sets.clone(), fingerprint(v.cfg)?));
        out.push(PartVariant {
            name: v.name.clone(),
            sets: v.sets.clone(),
            config: serde_json::to_value(v.cfg).context("serialising the config")?,
            stages: r.total.stages,
            v2x: r.total.v2x,
            rows: r
                .rows
                .into_iter()
                .map(|(_, row)| row.iter().map(|x| x.to_bits()).collect())
                .collect(),
        });
    }
    Ok(Part {
        format: PART_FORMAT.into(),
        version: PART_VERSION,
        kind,
        shard,
        runs,
        run_indices: indices,
        config_digest: config_digest(kind, runs, &fps, plot.as_ref())?,
        plot,
        v2xfuse_version: env!("CARGO_PKG_VERSION").to_string(),
        jobs,
        elapsed_s: started.elapsed().as_secs_f64(),
        variants: out,
    })
}

/// The part file of a shard writing to `out`.
pub fn part_path(out: &Path) -> PathBuf {
    out.join(PART_FILE)
}

/// Writes `part` to `<out>/part.json` atomically (`out` created if
/// missing). Returns the path.
pub fn write_part(part: &Part, out: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let json = serde_json::to_vec(part).context("serialising the part")?;
    crate::outputs::write(out, PART_FILE, &json)
}

/// Reads a part file; errors name the file.
pub fn read_part(path: &Path) -> Result<Part> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    if v.get("format").and_then(|f| f.as_str()) != Some(PART_FORMAT) {
        bail!(
            "{}: not a v2xfuse part (no \"format\": \"{PART_FORMAT}\"); parts are written by \
             `v2xfuse study --shard I/N` or `v2xfuse sweep --shard I/N`",
            path.display()
        );
    }
    let version = v.get("version").and_then(|x| x.as_u64());
    if version != Some(PART_VERSION as u64) {
        bail!(
            "{}: part version {} (this build reads {PART_VERSION})",
            path.display(),
            version.map_or("?".to_string(), |x| x.to_string())
        );
    }
    let part: Part = serde_path_to_error::deserialize(v)
        .map_err(|e| anyhow!("{}: at {}: {}", path.display(), e.path(), e.inner()))?;
    Ok(part)
}

/// Prints what a shard wrote.
pub fn report(part: &Part, path: &Path) {
    eprintln!(
        "shard {}: {} of {} runs ({}) in {:.1} s on {} threads; wrote {}",
        part.shard,
        part.run_indices.len(),
        part.runs,
        describe_runs(&part.run_indices),
        part.elapsed_s,
        part.jobs,
        path.display()
    );
}

/// A short list of run indices: `0, 4, 8` or `0, 4, 8, ... (25 runs)`;
/// `none` when empty.
pub fn describe_runs(runs: &[u64]) -> String {
    if runs.is_empty() {
        return "none".into();
    }
    let head: Vec<String> = runs.iter().take(8).map(|r| r.to_string()).collect();
    if runs.len() > 8 {
        format!("{}, ... ({} runs)", head.join(", "), runs.len())
    } else {
        head.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_covers_every_run_once_for_any_n() {
        for runs in [0u64, 1, 5, 12] {
            for n in 1..=15u64 {
                let mut seen = vec![0u32; runs as usize];
                for i in 0..n {
                    let s = Shard::new(i, n).unwrap();
                    for r in s.runs(runs) {
                        assert_eq!(r % n, i);
                        seen[r as usize] += 1;
                    }
                }
                assert!(seen.iter().all(|&c| c == 1), "runs {runs} n {n}: {seen:?}");
            }
        }
        assert_eq!(Shard::new(1, 4).unwrap().runs(10), [1, 5, 9]);
        assert!(Shard::new(6, 8).unwrap().runs(5).is_empty());
    }

    #[test]
    fn shard_parse_errors_name_the_value() {
        assert_eq!("2/5".parse::<Shard>().unwrap(), Shard::new(2, 5).unwrap());
        for (s, needle) in [
            ("4/4", "below"),
            ("0/0", "at least 1"),
            ("x/4", "`x`"),
            ("1", "I/N"),
            ("1/-3", "`-3`"),
        ] {
            let e = format!("{:#}", s.parse::<Shard>().unwrap_err());
            assert!(e.contains(needle), "{s}: {e}");
        }
    }

    #[test]
    fn digest_depends_on_result_keys_only() {
        let load = |sets: &[&str]| {
            let s: Vec<String> = sets.iter().map(|x| x.to_string()).collect();
            let c = Config::load(None, &s).unwrap();
            config_digest(
                PartKind::Study,
                c.study.runs,
                &[(String::new(), Vec::new(), fingerprint(&c).unwrap())],
                None,
            )
            .unwrap()
        };
        let a = load(&["study.runs=4"]);
        assert_eq!(a.len(), 64);
        assert_eq!(
            a,
            load(&["study.runs=4", "study.jobs=3", "study.out=\"x\""])
        );
        assert_ne!(a, load(&["study.runs=4", "fusion.gate_m=4.0"]));
        assert_ne!(a, load(&["study.runs=5"]));
    }

    #[test]
    fn part_read_errors_name_the_file() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join(PART_FILE);
        std::fs::write(&p, "{\"a\": 1}").unwrap();
        let e = format!("{:#}", read_part(&p).unwrap_err());
        assert!(
            e.contains("part.json") && e.contains("not a v2xfuse part"),
            "{e}"
        );
        std::fs::write(&p, "{\"format\": \"v2xfuse-part\", \"version\": 9}").unwrap();
        let e = format!("{:#}", read_part(&p).unwrap_err());
        assert!(e.contains("version 9"), "{e}");
        std::fs::write(
            &p,
            "{\"format\": \"v2xfuse-part\", \"version\": 1, \"kind\": 3}",
        )
        .unwrap();
        let e = format!("{:#}", read_part(&p).unwrap_err());
        assert!(e.contains("kind"), "{e}");
    }
}
