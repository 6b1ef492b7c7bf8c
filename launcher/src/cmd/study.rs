//! `v2xfuse study`: the campaign of docs/model.md §6 (see `crate::study`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};

use crate::config::Config;

/// Arguments of `v2xfuse study`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Number of runs (default: `study.runs`).
    #[arg(long)]
    pub runs: Option<u64>,
    /// Campaign seed (default: `study.seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Scenarios, comma separated: O1,O2,V1,V2,V3,V4.
    #[arg(long, value_delimiter = ',')]
    pub scenarios: Option<Vec<String>>,
    /// Noise levels, comma separated: low,high.
    #[arg(long, value_delimiter = ',')]
    pub noise: Option<Vec<String>>,
    /// Mobility: builtin, sumo or fcd:PATH (sets `world.mobility`).
    #[arg(long)]
    pub mobility: Option<String>,
    /// A TOML config file (sections [study], [world], [sensing], [channel], [fusion], [eval]).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any config key: --set fusion.gate_m=4 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Output directory (default: `study.out`, `results/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores); results do not depend on it.
    #[arg(long)]
    pub jobs: Option<u32>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Continue an interrupted study from `<out>/checkpoint.json` (same
    /// configuration; the runs merged there are not run again). Without it
    /// a study starts afresh and replaces an old checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Run only shard I of N (runs r with r mod N = I) and write the partial
    /// result `<out>/part.json`, for `v2xfuse merge` (docs/cluster.md).
    #[arg(long, value_name = "I/N", conflicts_with = "resume")]
    pub shard: Option<crate::shard::Shard>,
}

impl Args {
    /// The dedicated flags as `KEY=VALUE` overrides (applied after
    /// `--set`, so that explicit flags win; docs/config.md).
    pub fn flag_sets(&self) -> Vec<String> {
        let args = self;
        let mut sets = Vec::new();
        if let Some(r) = args.runs {
            sets.push(format!("study.runs={r}"));
        }
        if let Some(s) = args.seed {
            sets.push(format!("study.seed={s}"));
        }
        if let Some(s) = &args.scenarios {
            sets.push(format!("study.scenarios={}", toml_list(s)));
        }
        if let Some(n) = &args.noise {
            sets.push(format!("study.noise={}", toml_list(n)));
        }
        if let Some(m) = &args.mobility {
            sets.push(format!("world.mobility={}", toml_str(m)));
        }
        if let Some(o) = &args.out {
            sets.push(format!("study.out={}", toml_str(&o.to_string_lossy())));
        }
        if let Some(j) = args.jobs {
            sets.push(format!("study.jobs={j}"));
        }
        sets
    }
}

/// The progress bar of a study or sweep over `total` runs (hidden with
/// `quiet`); `{msg}` shows what runs (the sweep's variant).
pub fn progress_bar(total: u64, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(total);
    b.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs  {per_sec}  ETA {eta}  {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// Runs `v2xfuse study`.
pub fn run(args: Args) -> Result<()> {
    // Command-line flags after --set so that explicit flags win.
    let mut all = args.sets.clone();
    all.extend(args.flag_sets());
    let cfg = Config::load(args.config.as_deref(), &all)?;
    if let Some(shard) = args.shard {
        return run_shard(&cfg, shard, args.quiet);
    }
    let runs = cfg.study.runs;
    let bar = progress_bar(runs, args.quiet);
    let progress = |done: u64, _total: u64| bar.set_position(done);
    std::fs::create_dir_all(&cfg.study.out)
        .with_context(|| format!("creating {}", cfg.study.out.display()))?;
    let checkpoint = crate::study::checkpoint_path(&cfg.study.out);
    let resume = if args.resume {
        let cp = crate::study::load_checkpoint(&cfg, &checkpoint)?;
        match &cp {
            Some(c) => eprintln!(
                "resuming from {}: {} of {} runs merged",
                checkpoint.display(),
                c.merged,
                runs
            ),
            None => eprintln!(
                "no checkpoint in {}: starting from run 0",
                cfg.study.out.display()
            ),
        }
        cp
    } else {
        if checkpoint.exists() {
            eprintln!(
                "note: replacing {} of an earlier study (use --resume to continue it)",
                checkpoint.display()
            );
        }
        None
    };
    let opts = crate::study::StudyOptions {
        checkpoint: Some(checkpoint.clone()),
        resume,
        ..Default::default()
    };
    let summary = crate::study::run_study_with(&cfg, &progress, opts)?;
    bar.finish_and_clear();
    let files = crate::outputs::write_outputs(&summary, &cfg.study.out)?;
    // The outputs are complete: the checkpoint has served its purpose.
    if let Err(e) = std::fs::remove_file(&checkpoint)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        eprintln!("warning: removing {}: {e}", checkpoint.display());
    }
    let p = &summary.provenance;
    eprintln!(
        "{} runs x {} rows in {:.1} s on {} threads ({:.2} runs/s); wrote {} files to {}",
        summary.runs,
        summary.results.len(),
        p.elapsed_s,
        p.jobs,
        summary.runs as f64 / p.elapsed_s.max(1e-9),
        files.len(),
        cfg.study.out.display()
    );
    if summary.runs < 1000 {
        eprintln!("(the full study has 1000 runs: `v2xfuse study --runs 1000`)");
    }
    print_table(&summary);
    Ok(())
}

/// `v2xfuse study --shard I/N`: the shard's runs, written as a part.
fn run_shard(cfg: &Config, shard: crate::shard::Shard, quiet: bool) -> Result<()> {
    use crate::shard::{PartKind, ShardVariant, run_part, write_part};
    let bar = progress_bar(shard.runs(cfg.study.runs).len() as u64, quiet);
    let progress = |_: usize, done: u64, _: u64| bar.set_position(done);
    let variant = ShardVariant {
        name: String::new(),
        sets: Vec::new(),
        cfg,
    };
    let part = run_part(PartKind::Study, shard, &[variant], None, &progress)?;
    bar.finish_and_clear();
    let path = write_part(&part, &cfg.study.out)?;
    crate::shard::report(&part, &path);
    Ok(())
}

pub(crate) fn toml_str(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn toml_list(items: &[String]) -> String {
    let inner: Vec<String> = items.iter().map(|s| toml_str(s.trim())).collect();
    format!("[{}]", inner.join(", "))
}

/// A short table of the headline numbers.
pub fn print_table(s: &crate::summary::Summary) {
    println!(
        "scenario noise   OAR@0-50 OAR@200-250 OAR@450-500  loc p50   ghosts/tick  clusters/bin  GOSPA"
    );
    for r in &s.results {
        let oar = |k: usize| r.oar.get(k).map(|b| b.oar).unwrap_or(f64::NAN);
        println!(
            "{:<8} {:<6} {:>9.3} {:>11.3} {:>11.3} {:>8.3} m {:>11.3} {:>13.2} {:>7.2}",
            r.scenario,
            r.noise,
            oar(0),
            oar(4),
            oar(9),
            r.loc_error_m.p50,
            r.ghosts_per_tick,
            r.clusters_per_bin,
            r.gospa.total
        );
    }
}
