//! `v2xfuse sweep`: several readings of the model (variants, each a set of
//! configuration keys) run as studies on the same seeds, compared side by
//! side with the standard error of each paired difference (issue 19).
//!
//! Variants come from `--vary KEY=V1,V2,...` (repeatable; several make a
//! grid, the first `--vary` varying slowest) or from `--variants FILE.toml`
//! (named variants, `[[variant]]` tables with a `name` and any config
//! keys). Layering per variant: defaults, `--config`, `--set`, the
//! variant's keys, then the study flags (`--runs`, `--seed`, `--scenarios`,
//! `--noise`, `--jobs`), so every variant has the same runs and seeds; a
//! variant may not set those keys. Every variant is checked before the
//! first run.
//!
//! Each variant is a study ([`crate::study::run_study_rows`], the study's
//! code, checkpoints and resume included) writing `--out/<variant>/` in the
//! study's schema, plus `runs.json`: the per-run rows of
//! [`crate::paired::Layout::row`] that the paired standard errors need.
//! The comparison (`sweep.csv`, `sweep.md`, the figure
//! `sweep_oar_<scenario>_<noise>`) goes into `--out`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};

use crate::campaign::Plan;
use crate::config::Config;
use crate::paired::{Layout, MetricKey, paired_se};
use crate::study::{StudyOptions, checkpoint_path, load_checkpoint, run_study_rows};
use crate::summary::Summary;

/// Arguments of `v2xfuse sweep`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The study's flags (`--runs`, `--seed`, `--scenarios`, `--noise`,
    /// `--jobs`, `--config`, `--set`, `--quiet`, `--resume`); `--out`
    /// defaults to `sweep`.
    #[command(flatten)]
    pub study: super::study::Args,
    /// A key and its values: `--vary sensing.filter_motion=relative,ground-velocity`
    /// (repeatable: every combination). Values are TOML values or bare words.
    #[arg(long = "vary", value_name = "KEY=V1,V2,...")]
    pub vary: Vec<String>,
    /// Named variants: `[[variant]]` tables, each with `name = "..."` and
    /// config keys (`sensing.q = 1000`). The first is the reference.
    #[arg(long, value_name = "FILE.toml", conflicts_with = "vary")]
    pub variants: Option<PathBuf>,
    /// Scenario of the figure (OAR vs distance per variant).
    #[arg(long, default_value = "V2")]
    pub plot_scenario: String,
    /// Noise label of the figure.
    #[arg(long, default_value = "high")]
    pub plot_noise: String,
}

/// One variant: a name (its directory under `--out`) and its keys.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Name, also the directory `--out/<name>`.
    pub name: String,
    /// `KEY=VALUE` overrides.
    pub sets: Vec<String>,
}

/// Keys every variant shares (set by the sweep's flags).
const SHARED_KEYS: [&str; 7] = [
    "study.runs",
    "study.seed",
    "study.scenarios",
    "study.noise",
    "study.jobs",
    "study.out",
    "study.checkpoint_s",
];

/// Splits `a,b,[c,d],"e,f"` at the commas outside brackets and quotes.
fn split_values(s: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth, mut quote) = (Vec::new(), String::new(), 0i32, None);
    for ch in s.chars() {
        match (quote, ch) {
            (Some(q), c) if c == q => quote = None,
            (None, '"' | '\'') => quote = Some(ch),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ',') if depth == 0 => {
                out.push(cur.trim().to_string());
                cur.clear();
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    out.push(cur.trim().to_string());
    out
}

/// A directory-safe variant name.
fn sanitise(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._=+-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The variants of `--vary` options: the grid of every combination.
pub fn grid(vary: &[String]) -> Result<Vec<Variant>> {
    let mut axes: Vec<(String, Vec<String>)> = Vec::new();
    for v in vary {
        let (key, vals) = v.split_once('=').ok_or_else(|| {
            anyhow!("--vary expects KEY=V1,V2,... (e.g. sensing.q=1,1000), got `{v}`")
        })?;
        let key = key.trim();
        if key.is_empty() {
            bail!("--vary `{v}`: the key is empty");
        }
        let vals = split_values(vals);
        if vals.iter().any(|x| x.is_empty()) {
            bail!("--vary {key}: an empty value in `{v}`");
        }
        if axes.iter().any(|(k, _)| k == key) {
            bail!("--vary {key} is given twice");
        }
        axes.push((key.to_string(), vals));
    }
    if axes.is_empty() {
        bail!("nothing to compare: give --vary KEY=V1,V2,... or --variants FILE.toml");
    }
    let mut out = vec![Variant {
        name: String::new(),
        sets: Vec::new(),
    }];
    for (key, vals) in &axes {
        let short = key.rsplit('.').next().unwrap_or(key);
        let mut next = Vec::new();
        for base in &out {
            for val in vals {
                let part = if axes.len() == 1 {
                    val.trim_matches('"').to_string()
                } else {
                    format!("{short}={}", val.trim_matches('"'))
                };
                let mut sets = base.sets.clone();
                sets.push(format!("{key}={val}"));
                next.push(Variant {
                    name: if base.name.is_empty() {
                        part
                    } else {
                        format!("{}+{part}", base.name)
                    },
                    sets,
                });
            }
        }
        out = next;
    }
    for v in &mut out {
        v.name = sanitise(&v.name);
    }
    Ok(out)
}

/// Flattens a TOML table into `a.b=VALUE` overrides.
fn flatten(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            toml::Value::Table(sub) => flatten(&key, sub, out),
            other => out.push(format!("{key}={other}")),
        }
    }
}

/// The variants of a `--variants` file.
pub fn variants_file(path: &Path) -> Result<Vec<Variant>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let parse = || -> Result<Vec<Variant>> {
        let mut doc: toml::Table = toml::from_str(&text)?;
        let list = doc
            .remove("variant")
            .ok_or_else(|| anyhow!("no [[variant]] tables"))?;
        if let Some(k) = doc.keys().next() {
            bail!("unknown top-level key `{k}` (only [[variant]] tables)");
        }
        let toml::Value::Array(list) = list else {
            bail!("`variant` must be an array of tables ([[variant]])");
        };
        let mut out = Vec::new();
        for (i, v) in list.into_iter().enumerate() {
            let toml::Value::Table(mut t) = v else {
                bail!("variant {i}: not a table");
            };
            let name = match t.remove("name") {
                Some(toml::Value::String(s)) if !s.trim().is_empty() => s,
                _ => bail!("variant {i}: needs a `name = \"...\"`"),
            };
            if sanitise(&name) != name {
                bail!(
                    "variant `{name}`: a name may hold only letters, digits and . _ = + - \
                     (it names a directory)"
                );
            }
            let mut sets = Vec::new();
            flatten("", &t, &mut sets);
            out.push(Variant { name, sets });
        }
        if out.is_empty() {
            bail!("no [[variant]] tables");
        }
        Ok(out)
    };
    parse().with_context(|| format!("in variants file {}", path.display()))
}

/// Everything a sweep needs besides its variants.
#[derive(Debug, Clone, Default)]
pub struct SweepSpec {
    /// `--config`.
    pub config: Option<PathBuf>,
    /// `--set` overrides (before the variant's keys).
    pub sets: Vec<String>,
    /// The study flags as overrides (after the variant's keys).
    pub flags: Vec<String>,
    /// Output directory: `<out>/<variant>/` per variant.
    pub out: PathBuf,
    /// Continue an interrupted sweep.
    pub resume: bool,
}

/// Builds and checks the configuration of every variant (before any run):
/// errors name the variant, the key and the value.
pub fn configs(spec: &SweepSpec, variants: &[Variant]) -> Result<Vec<Config>> {
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for v in variants {
        if !seen.insert(v.name.clone()) {
            bail!("two variants are named `{}`", v.name);
        }
        if let Some(s) = v.sets.iter().find(|s| {
            let k = s.split_once('=').map(|p| p.0.trim()).unwrap_or(s);
            SHARED_KEYS.contains(&k)
        }) {
            bail!(
                "variant `{}`: `{s}` would differ between variants; runs, seed, scenarios, \
                 noise and jobs are the sweep's flags, the same for every variant",
                v.name
            );
        }
        let mut sets = spec.sets.clone();
        sets.extend(v.sets.iter().cloned());
        sets.extend(spec.flags.iter().cloned());
        let dir = spec.out.join(&v.name);
        sets.push(format!(
            "study.out={}",
            super::study::toml_str(&dir.to_string_lossy())
        ));
        let cfg = Config::load(spec.config.as_deref(), &sets)
            .with_context(|| format!("variant `{}` ({})", v.name, v.sets.join(" ")))?;
        out.push(cfg);
    }
    let first = out.first().ok_or_else(|| anyhow!("no variants"))?;
    for (v, c) in variants.iter().zip(&out).skip(1) {
        if c.eval.bin_width_m != first.eval.bin_width_m
            || c.eval.max_distance_m != first.eval.max_distance_m
        {
            bail!(
                "variant `{}` changes the evaluation bins (eval.bin_width_m, eval.max_distance_m); the variants of one \
                 sweep must share them to be compared bin by bin",
                v.name
            );
        }
    }
    Ok(out)
}

/// The per-run rows of a finished variant (`<out>/<variant>/runs.json`),
/// with its merged accumulators, so that `--resume` rebuilds its summary
/// exactly (`summary.json` floats read back only to one ULP).
#[derive(Debug, Serialize, Deserialize)]
struct RunsFile {
    /// The variant's result-defining configuration (as in a checkpoint).
    config: serde_json::Value,
    /// One row per run, as `f64::to_bits`.
    rows: Vec<Vec<u64>>,
    /// The merged accumulators per combo of the plan.
    stages: Vec<eval::ScenarioAccumulator>,
    /// The merged accumulators per V2X entry of the plan.
    v2x: Vec<eval::V2xAccumulator>,
}

/// Name of the per-run rows file in a variant's directory.
pub const RUNS_FILE: &str = "runs.json";

/// One finished variant.
#[derive(Debug, Clone)]
pub struct VariantResult {
    /// The variant.
    pub variant: Variant,
    /// Its summary (the study's `summary.json`).
    pub summary: Summary,
    /// Per-run rows in run order ([`Layout::row`]).
    pub rows: Vec<Vec<f64>>,
}

/// A finished variant found in its directory (`--resume`): a `summary.json`
/// and a `runs.json` of the same configuration and runs; the summary is
/// rebuilt from the accumulators (exactly the uninterrupted numbers), with
/// the provenance of the file.
fn finished(cfg: &Config, plan: &Plan) -> Option<(Summary, Vec<Vec<f64>>)> {
    let dir = &cfg.study.out;
    let text = std::fs::read_to_string(dir.join(RUNS_FILE)).ok()?;
    let f: RunsFile = serde_json::from_str(&text).ok()?;
    if f.config != crate::study::fingerprint(cfg).ok()?
        || f.rows.len() as u64 != cfg.study.runs
        || f.stages.len() != plan.combos.len()
        || f.v2x.len() != plan.v2x.len()
    {
        return None;
    }
    let on_disk = crate::outputs::read_summary(&dir.join(crate::outputs::SUMMARY_FILE)).ok()?;
    if on_disk.runs != cfg.study.runs {
        return None;
    }
    let total = crate::campaign::RunResult {
        runs: cfg.study.runs,
        stages: f.stages,
        v2x: f.v2x,
    };
    let mut s = total.summary(plan, cfg);
    s.provenance = on_disk.provenance;
    let rows = f
        .rows
        .iter()
        .map(|r| r.iter().map(|&b| f64::from_bits(b)).collect())
        .collect();
    Some((s, rows))
}

/// Writes a finished variant into its directory (`study.out` of `cfg`):
/// `runs.json` (per-run rows and merged accumulators) and the study's
/// outputs. Used by the sweep and by `v2xfuse merge` of sweep parts.
pub fn write_variant(
    cfg: &Config,
    summary: &Summary,
    rows: &[Vec<f64>],
    total: crate::campaign::RunResult,
) -> Result<()> {
    let dir = &cfg.study.out;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let runs_file = RunsFile {
        config: crate::study::fingerprint(cfg)?,
        rows: rows
            .iter()
            .map(|r| r.iter().map(|x| x.to_bits()).collect())
            .collect(),
        stages: total.stages,
        v2x: total.v2x,
    };
    let json = serde_json::to_vec(&runs_file).context("serialising runs.json")?;
    crate::outputs::write(dir, RUNS_FILE, &json)?;
    crate::outputs::write_outputs(summary, dir)?;
    Ok(())
}

/// Runs every variant (in order, each over all runs) and writes its
/// outputs; `progress(variant index, runs done, runs per variant)`.
pub fn run_variants(
    spec: &SweepSpec,
    variants: &[Variant],
    cfgs: &[Config],
    progress: &(dyn Fn(usize, u64, u64) + Sync),
) -> Result<Vec<VariantResult>> {
    let mut out = Vec::new();
    for (vi, (v, cfg)) in variants.iter().zip(cfgs).enumerate() {
        let dir = cfg.study.out.clone();
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let plan = Plan::new(cfg)?;
        if spec.resume
            && let Some((summary, rows)) = finished(cfg, &plan)
        {
            progress(vi, cfg.study.runs, cfg.study.runs);
            out.push(VariantResult {
                variant: v.clone(),
                summary,
                rows,
            });
            continue;
        }
        let checkpoint = checkpoint_path(&dir);
        let resume = if spec.resume {
            load_checkpoint(cfg, &checkpoint).with_context(|| format!("variant `{}`", v.name))?
        } else {
            None
        };
        let row = |r: &crate::campaign::RunResult| Layout::row(&plan, cfg, r);
        let opts = StudyOptions {
            checkpoint: Some(checkpoint.clone()),
            resume,
            run_rows: Some(&row),
        };
        let each = |done: u64, total: u64| progress(vi, done, total);
        let (summary, rows, total) =
            run_study_rows(cfg, &each, opts).with_context(|| format!("variant `{}`", v.name))?;
        write_variant(cfg, &summary, &rows, total)?;
        if let Err(e) = std::fs::remove_file(&checkpoint)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            eprintln!("warning: removing {}: {e}", checkpoint.display());
        }
        out.push(VariantResult {
            variant: v.clone(),
            summary,
            rows,
        });
    }
    Ok(out)
}

/// One row of the comparison: a metric's value in every variant, and the
/// difference to the first variant with its paired standard error.
#[derive(Debug, Clone)]
pub struct Compared {
    /// The metric.
    pub key: MetricKey,
    /// Value per variant (the numbers of each variant's `summary.json`).
    pub values: Vec<f64>,
    /// Value minus the first variant's (0 for the first).
    pub diffs: Vec<f64>,
    /// Standard error of each paired difference (NaN for the first).
    pub ses: Vec<f64>,
}

/// The comparison table of finished variants.
pub fn compare(results: &[VariantResult]) -> Result<Vec<Compared>> {
    let first = results.first().ok_or_else(|| anyhow!("no variants"))?;
    let layout = Layout::of(&first.summary);
    let values: Vec<Vec<f64>> = results.iter().map(|r| Layout::values(&r.summary)).collect();
    for r in results {
        if Layout::of(&r.summary) != layout
            || r.rows.iter().any(|row| row.len() != 2 * layout.keys.len())
        {
            bail!(
                "variant `{}` reports other metrics than `{}`",
                r.variant.name,
                first.variant.name
            );
        }
    }
    Ok(layout
        .keys
        .iter()
        .enumerate()
        .map(|(j, key)| {
            let vals: Vec<f64> = values.iter().map(|v| v[j]).collect();
            Compared {
                key: key.clone(),
                diffs: vals.iter().map(|v| v - vals[0]).collect(),
                ses: results
                    .iter()
                    .enumerate()
                    .map(|(i, r)| {
                        if i == 0 {
                            f64::NAN
                        } else {
                            paired_se(&first.rows, &r.rows, j)
                        }
                    })
                    .collect(),
                values: vals,
            }
        })
        .collect())
}

/// `sweep.csv`: one row per (metric, variant).
pub fn csv(results: &[VariantResult], rows: &[Compared]) -> String {
    use crate::outputs::{number, text};
    let mut s = String::from("scenario,noise,metric,variant,value,diff,se_diff\n");
    for c in rows {
        for (i, r) in results.iter().enumerate() {
            let (d, se) = if i == 0 {
                (String::new(), String::new())
            } else {
                (number(c.diffs[i]), number(c.ses[i]))
            };
            let _ = writeln!(
                s,
                "{},{},{},{},{},{d},{se}",
                text(&c.key.scenario),
                text(&c.key.noise),
                text(&c.key.metric),
                text(&r.variant.name),
                number(c.values[i]),
            );
        }
    }
    s
}

/// A compact number for the tables.
fn fmt(v: f64) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{v:.2e}")
    } else if a >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.4}")
    }
}

/// The cell of variant `i` of a comparison row: the value, and for the
/// other variants the difference and its paired SE.
fn cell(c: &Compared, i: usize) -> String {
    if i == 0 {
        fmt(c.values[0])
    } else {
        format!(
            "{} ({:+} ± {})",
            fmt(c.values[i]),
            fmt(c.diffs[i]),
            fmt(c.ses[i])
        )
        .replace("+-", "-")
    }
}

/// `sweep.md`: the variants and one Markdown table of every metric.
pub fn markdown(results: &[VariantResult], rows: &[Compared], runs: u64, seed: u64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Sweep: {} variants, {runs} runs each, seed {seed} (the same run seeds for every variant)\n",
        results.len()
    );
    for r in results {
        let keys = if r.variant.sets.is_empty() {
            "(the base configuration)".to_string()
        } else {
            r.variant
                .sets
                .iter()
                .map(|k| format!("`{k}`"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(s, "- `{}`: {keys}", r.variant.name);
    }
    let _ = writeln!(
        s,
        "\nEach cell after the first variant: value (difference to `{}` ± standard error of \
         the paired difference over runs).\n",
        results[0].variant.name
    );
    let names: Vec<String> = results
        .iter()
        .map(|r| format!("`{}`", r.variant.name))
        .collect();
    let _ = writeln!(s, "| scenario | noise | metric | {} |", names.join(" | "));
    let _ = writeln!(s, "|---|---|---|{}", "---|".repeat(results.len()));
    for c in rows {
        let cells: Vec<String> = (0..results.len()).map(|i| cell(c, i)).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            c.key.scenario,
            c.key.noise,
            c.key.metric,
            cells.join(" | ")
        );
    }
    s
}

/// The metrics printed on the terminal (all are in `sweep.md`).
const HEADLINE: [&str; 8] = [
    "oar 0-50",
    "oar 100-150",
    "oar 150-200",
    "oar 450-500",
    "ghosts/tick",
    "loc p50",
    "cavs/object",
    "cpms/object",
];

/// Prints the comparison of the variants as a table on stdout.
pub fn print_table(results: &[VariantResult], rows: &[Compared]) {
    let w = results
        .iter()
        .map(|r| r.variant.name.len())
        .max()
        .unwrap_or(8)
        .max(28);
    print!("{:<8} {:<6} {:<12}", "scenario", "noise", "metric");
    for r in results {
        print!(" {:>w$}", r.variant.name);
    }
    println!();
    for c in rows
        .iter()
        .filter(|c| HEADLINE.contains(&c.key.metric.as_str()))
    {
        if c.key.metric.starts_with("oar") && c.values.iter().all(|v| *v == 0.0) {
            continue; // onboard scenarios beyond the sensor range
        }
        print!(
            "{:<8} {:<6} {:<12}",
            c.key.scenario, c.key.noise, c.key.metric
        );
        for i in 0..results.len() {
            print!(" {:>w$}", cell(c, i));
        }
        println!();
    }
}

/// The figure: OAR vs distance of `scenario` at `noise`, one line per
/// variant (None if no variant reports that row).
pub fn figure(
    results: &[VariantResult],
    scenario: &str,
    noise: &str,
) -> Result<Option<crate::figures::Figure>> {
    let lines: Vec<crate::figures::VariantLine> = results
        .iter()
        .filter_map(|r| {
            let row = r
                .summary
                .results
                .iter()
                .find(|x| x.scenario == scenario && x.noise == noise)?;
            Some((
                r.variant.name.clone(),
                row.oar.iter().map(|b| (b.bin_m, b.oar)).collect(),
            ))
        })
        .collect();
    if lines.is_empty() {
        return Ok(None);
    }
    let s = &results[0].summary;
    let title = format!(
        "OAR vs distance, {scenario} at {noise} noise, per variant ({} runs, seed {})",
        s.runs, s.seed
    );
    let name = format!("sweep_oar_{scenario}_{noise}");
    crate::figures::render_variant_oar(&name, &title, &lines).map(Some)
}

/// Writes `sweep.csv`, `sweep.md` and the figure into `out`.
pub fn write_comparison(
    out: &Path,
    results: &[VariantResult],
    rows: &[Compared],
    plot: (&str, &str),
) -> Result<Vec<PathBuf>> {
    let s = &results[0].summary;
    let mut files = vec![
        ("sweep.csv".to_string(), csv(results, rows).into_bytes()),
        (
            "sweep.md".to_string(),
            markdown(results, rows, s.runs, s.seed).into_bytes(),
        ),
    ];
    match figure(results, plot.0, plot.1)? {
        Some(f) => {
            files.push((format!("{}.svg", f.name), f.svg.into_bytes()));
            files.push((format!("{}.png", f.name), f.png));
        }
        None => eprintln!(
            "note: no variant reports {} at {} noise: no figure (see --plot-scenario, --plot-noise)",
            plot.0, plot.1
        ),
    }
    files
        .iter()
        .map(|(n, b)| crate::outputs::write(out, n, b))
        .collect()
}

/// `v2xfuse sweep --shard I/N`: the shard's runs of every variant,
/// written as one part into `out`.
fn run_shard(
    args: &Args,
    out: &Path,
    variants: &[Variant],
    cfgs: &[Config],
    shard: crate::shard::Shard,
) -> Result<()> {
    use crate::shard::{PartKind, ShardVariant, SweepPlot, run_part, write_part};
    let each = shard.runs(cfgs[0].study.runs).len() as u64;
    let bar = super::study::progress_bar(each * variants.len() as u64, args.study.quiet);
    let progress = |vi: usize, done: u64, _: u64| {
        bar.set_position(vi as u64 * each + done);
        bar.set_message(format!("variant {}/{}", vi + 1, variants.len()));
    };
    let list: Vec<ShardVariant> = variants
        .iter()
        .zip(cfgs)
        .map(|(v, cfg)| ShardVariant {
            name: v.name.clone(),
            sets: v.sets.clone(),
            cfg,
        })
        .collect();
    let plot = SweepPlot {
        scenario: args.plot_scenario.clone(),
        noise: args.plot_noise.clone(),
    };
    let part = run_part(PartKind::Sweep, shard, &list, Some(plot), &progress)?;
    bar.finish_and_clear();
    let path = write_part(&part, out)?;
    crate::shard::report(&part, &path);
    Ok(())
}

/// Runs `v2xfuse sweep`.
pub fn run(args: Args) -> Result<()> {
    let variants = match &args.variants {
        Some(p) => variants_file(p)?,
        None => grid(&args.vary)?,
    };
    let out = args
        .study
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("sweep"));
    let spec = SweepSpec {
        config: args.study.config.clone(),
        sets: args.study.sets.clone(),
        flags: args.study.flag_sets(),
        out: out.clone(),
        resume: args.study.resume,
    };
    let cfgs = configs(&spec, &variants)?;
    if let Some(shard) = args.study.shard {
        return run_shard(&args, &out, &variants, &cfgs, shard);
    }
    let runs = cfgs[0].study.runs;
    let bar = super::study::progress_bar(runs * variants.len() as u64, args.study.quiet);
    let progress = |vi: usize, done: u64, _total: u64| {
        bar.set_position(vi as u64 * runs + done);
        bar.set_message(format!(
            "variant {}/{} {}",
            vi + 1,
            variants.len(),
            variants[vi].name
        ));
    };
    let started = std::time::Instant::now();
    let results = run_variants(&spec, &variants, &cfgs, &progress)?;
    bar.finish_and_clear();
    let rows = compare(&results)?;
    let files = write_comparison(
        &out,
        &results,
        &rows,
        (&args.plot_scenario, &args.plot_noise),
    )?;
    eprintln!(
        "{} variants x {runs} runs in {:.1} s; per variant results in {}/<variant>/, \
         comparison in {} files ({})",
        variants.len(),
        started.elapsed().as_secs_f64(),
        out.display(),
        files.len(),
        files
            .iter()
            .filter_map(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(", ")
    );
    print_table(&results, &rows);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_names_and_values() {
        let g = grid(&[
            "sensing.filter_motion=relative,ground-velocity".into(),
            "sensing.q=1,1000".into(),
        ])
        .unwrap();
        let names: Vec<&str> = g.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "filter_motion=relative+q=1",
                "filter_motion=relative+q=1000",
                "filter_motion=ground-velocity+q=1",
                "filter_motion=ground-velocity+q=1000"
            ]
        );
        assert_eq!(
            g[3].sets,
            ["sensing.filter_motion=ground-velocity", "sensing.q=1000"]
        );
        let g = grid(&["study.scenarios=[\"V3\", \"V4\"],[\"V2\"]".into()]).unwrap();
        assert_eq!(g.len(), 2);
        assert_eq!(g[0].sets, ["study.scenarios=[\"V3\", \"V4\"]"]);
        assert!(grid(&[]).is_err());
        assert!(grid(&["sensing.q".into()]).is_err());
        assert!(grid(&["sensing.q=1,".into()]).is_err());
    }

    /// `--vary` errors name the unknown key or the bad value, before any run.
    #[test]
    fn vary_errors_name_unknown_keys_and_bad_values() {
        let spec = SweepSpec {
            out: PathBuf::from("/nonexistent/sweep"),
            ..Default::default()
        };
        let err = |vary: &str| {
            let v = grid(&[vary.to_string()]).unwrap();
            format!("{:#}", configs(&spec, &v).unwrap_err())
        };
        let e = err("sensing.filter_motin=relative,ground-velocity");
        assert!(e.contains("filter_motin"), "{e}");
        let e = err("sensing.filter_motion=relative,sideways");
        assert!(
            e.contains("filter_motion") && e.contains("sideways") && e.contains("ground-velocity"),
            "{e}"
        );
        let e = err("sensing.q=1,abc");
        assert!(e.contains("sensing.q") && e.contains("abc"), "{e}");
        let e = err("nosuch.key=1,2");
        assert!(e.contains("nosuch"), "{e}");
        let e = err("study.seed=1,2");
        assert!(e.contains("study.seed"), "{e}");
        let e = err("world.density_veh_per_km=60,300");
        assert!(e.contains("density_veh_per_km") && e.contains("300"), "{e}");
    }

    #[test]
    fn variants_file_is_read_in_order() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("v.toml");
        std::fs::write(
            &p,
            "[[variant]]\nname = \"model\"\n\n[[variant]]\nname = \"paper\"\n\
             sensing.filter_motion = \"ground-velocity\"\nsensing.q = 1000.0\n\
             world.idm_car.time_gap_s = 0.6\n",
        )
        .unwrap();
        let v = variants_file(&p).unwrap();
        assert_eq!(v[0].name, "model");
        assert!(v[0].sets.is_empty());
        assert_eq!(v[1].name, "paper");
        assert!(
            v[1].sets
                .contains(&"sensing.filter_motion=\"ground-velocity\"".to_string())
        );
        assert!(
            v[1].sets
                .contains(&"world.idm_car.time_gap_s=0.6".to_string())
        );
        let spec = SweepSpec {
            out: d.path().to_path_buf(),
            ..Default::default()
        };
        let c = configs(&spec, &v).unwrap();
        assert_eq!(
            c[1].sensing.filter_motion,
            sensing::FilterMotion::GroundVelocity
        );
        assert_eq!(c[1].world.idm_car.time_gap_s, 0.6);
        std::fs::write(&p, "[[variant]]\nname = \"a b\"\n").unwrap();
        assert!(format!("{:#}", variants_file(&p).unwrap_err()).contains("a b"));
    }

    /// A sweep of two variants equals two separate studies with the same
    /// seeds, value for value (summary `results` and `v2x`), and its
    /// comparison holds each paired difference.
    #[test]
    fn sweep_of_two_variants_equals_two_studies() {
        let d = tempfile::tempdir().unwrap();
        let base = vec![
            "world.record_s=1.0".to_string(),
            "study.checkpoint_s=0".to_string(),
        ];
        let flags = vec![
            "study.runs=3".to_string(),
            "study.seed=5".to_string(),
            "study.scenarios=[\"O2\", \"V2\"]".to_string(),
            "study.noise=[\"high\"]".to_string(),
            "study.jobs=2".to_string(),
        ];
        let spec = SweepSpec {
            sets: base.clone(),
            flags: flags.clone(),
            out: d.path().join("sw"),
            ..Default::default()
        };
        let variants = grid(&["sensing.filter_motion=relative,ground-velocity".into()]).unwrap();
        let cfgs = configs(&spec, &variants).unwrap();
        let results = run_variants(&spec, &variants, &cfgs, &|_, _, _| {}).unwrap();
        assert_eq!(results.len(), 2);
        for (v, r) in variants.iter().zip(&results) {
            let mut sets = base.clone();
            sets.extend(v.sets.iter().cloned());
            sets.extend(flags.iter().cloned());
            let cfg = Config::load(None, &sets).unwrap();
            let alone =
                crate::study::run_study_with(&cfg, &|_, _| {}, StudyOptions::default()).unwrap();
            assert_eq!(alone.results, r.summary.results, "{}", v.name);
            assert_eq!(alone.v2x, r.summary.v2x, "{}", v.name);
            // on disk in the study's schema (floats read back to one ULP)
            let on_disk = crate::outputs::read_summary(
                &d.path().join("sw").join(&v.name).join("summary.json"),
            )
            .unwrap();
            assert_eq!(on_disk.runs, 3);
            assert_eq!(on_disk.results.len(), alone.results.len());
            assert_eq!(r.rows.len(), 3);
        }
        assert_ne!(results[0].summary.results, results[1].summary.results);
        let rows = compare(&results).unwrap();
        let o2 = rows
            .iter()
            .find(|c| c.key.scenario == "O2" && c.key.metric == "oar 0-50")
            .unwrap();
        assert_eq!(o2.values[0], results[0].summary.results[0].oar[0].oar);
        assert_eq!(o2.diffs[1], o2.values[1] - o2.values[0]);
        assert!(o2.ses[1].is_finite() && o2.ses[0].is_nan());
        let files =
            write_comparison(&d.path().join("sw"), &results, &rows, ("V2", "high")).unwrap();
        assert_eq!(files.len(), 4, "{files:?}");
        let md = std::fs::read_to_string(d.path().join("sw/sweep.md")).unwrap();
        assert!(md.contains("| O2 | high | oar 0-50 |"), "{md}");
        // An interrupted variant: its checkpoint holds runs 0..2 (written by
        // the study's code with the per-run rows); --resume runs only run 2
        // and gives the same numbers and rows as the uninterrupted sweep.
        let vdir = d.path().join("sw").join(&variants[1].name);
        std::fs::remove_file(vdir.join(RUNS_FILE)).unwrap();
        let mut two = cfgs[1].clone();
        two.study.runs = 2;
        let plan = Plan::new(&two).unwrap();
        let row = |r: &crate::campaign::RunResult| Layout::row(&plan, &two, r);
        run_study_rows(
            &two,
            &|_, _| {},
            StudyOptions {
                checkpoint: Some(checkpoint_path(&vdir)),
                resume: None,
                run_rows: Some(&row),
            },
        )
        .unwrap();
        let cp = load_checkpoint(&cfgs[1], &checkpoint_path(&vdir))
            .unwrap()
            .unwrap();
        assert_eq!((cp.merged, cp.rows.len()), (2, 2));
        let resumed = SweepSpec {
            resume: true,
            ..spec.clone()
        };
        let done = std::sync::Mutex::new(Vec::new());
        let again = run_variants(&resumed, &variants, &cfgs, &|vi, d, _| {
            done.lock().unwrap().push((vi, d))
        })
        .unwrap();
        assert_eq!(again[1].summary.results, results[1].summary.results);
        assert_eq!(again[1].summary.v2x, results[1].summary.v2x);
        let bits = |r: &VariantResult| -> Vec<Vec<u64>> {
            r.rows
                .iter()
                .map(|x| x.iter().map(|v| v.to_bits()).collect())
                .collect()
        };
        assert_eq!(bits(&again[1]), bits(&results[1]));
        let done = done.into_inner().unwrap();
        assert!(done.contains(&(0, 3)) && done.contains(&(1, 2)), "{done:?}");
        assert!(!checkpoint_path(&vdir).exists(), "removed once written");
        // --resume finds both variants finished: nothing runs again, same
        // numbers exactly.
        let spec = SweepSpec {
            resume: true,
            ..spec
        };
        let again = run_variants(&spec, &variants, &cfgs, &|_, _, _| {}).unwrap();
        for (a, b) in again.iter().zip(&results) {
            assert_eq!(a.summary.results, b.summary.results);
            assert_eq!(
                a.rows
                    .iter()
                    .map(|r| r.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
                    .collect::<Vec<_>>(),
                b.rows
                    .iter()
                    .map(|r| r.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
                    .collect::<Vec<_>>()
            );
        }
    }
}
