//! `v2xfuse run`: one run of one scenario through the stage processes over
//! iceoryx2 (or `--in-process`, the same stages in this process), with the
//! fleet file or the built-in default (V4 at high noise). Writes
//! `summary.json`, `latency.json` and the HdrHistogram logs into `--out`.
//! See docs/pipeline.md.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use stage_runtime::Clock;

use crate::config::Config;
use crate::fleet::Fleet;
use crate::scenario::{NoiseLevel, Scenario};

/// Arguments of `v2xfuse run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Fleet file (TOML, docs/pipeline.md); default: one run of V4 at high noise.
    #[arg(long)]
    pub fleet: Option<PathBuf>,
    /// Clock mode (overrides the fleet file).
    #[arg(long, value_enum)]
    pub clock: Option<Clock>,
    /// Recorded ticks (sets world.record_s = N / 10).
    #[arg(long)]
    pub ticks: Option<u64>,
    /// Run seed (study.seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory.
    #[arg(long, default_value = "results/run")]
    pub out: PathBuf,
    /// Run the same stages in this process instead (comparison baseline).
    #[arg(long)]
    pub in_process: bool,
    /// With `--in-process`: each stage on its own thread, passing the
    /// messages over bounded crossbeam channels (same numbers).
    #[arg(long, requires = "in_process")]
    pub threads: bool,
    /// Sensing shards (overrides the fleet file).
    #[arg(long)]
    pub shards: Option<u32>,
    /// Configuration override KEY=VALUE (after the fleet's), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Write into a non-empty --out that holds no earlier run (its files of
    /// the names a run writes are replaced).
    #[arg(long)]
    pub force: bool,
}

/// The lock and marker file of a run directory: held (an exclusive file
/// lock) while a run writes into the directory, holding its pid.
pub const RUN_LOCK: &str = ".v2xfuse-run.lock";
/// Written instead of `summary.json` when a run fails: the error.
pub const FAILED: &str = "FAILED";
/// Everything a run writes into `--out` (removed before a new run starts, so
/// that no result of an older run stands beside the new run's files).
pub const RUN_OUTPUTS: [&str; 8] = [
    "summary.json",
    "latency.json",
    "config.toml",
    "eval-accumulators.json",
    FAILED,
    "logs",
    "stats",
    "latency",
];

/// Claims `out` for this run: creates it, refuses a non-empty directory
/// that holds no earlier run unless `force`, takes the exclusive lock
/// (another run writing there is refused, naming its pid), and removes the
/// earlier run's outputs. The returned file holds the lock until dropped.
pub fn claim_out(out: &Path, force: bool) -> Result<std::fs::File> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let lock = out.join(RUN_LOCK);
    let earlier_run = lock.exists();
    let entries = std::fs::read_dir(out).with_context(|| format!("reading {}", out.display()))?;
    let foreign: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != RUN_LOCK)
        .collect();
    if !foreign.is_empty() && !earlier_run && !force {
        bail!(
            "--out {}: the directory is not empty ({} entries, e.g. {}) and holds no earlier v2xfuse run; choose a new directory or pass --force",
            out.display(),
            foreign.len(),
            foreign[0]
        );
    }
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&lock)
        .with_context(|| format!("opening {}", lock.display()))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&lock).unwrap_or_default();
            bail!(
                "--out {}: another v2xfuse run (pid {}) is writing into this directory; wait for it or choose another --out",
                out.display(),
                holder.trim()
            );
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("locking {}", lock.display()));
        }
    }
    file.set_len(0)?;
    writeln!(file, "{}", std::process::id())?;
    for name in RUN_OUTPUTS {
        let p = out.join(name);
        let removed = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        match removed {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(e).with_context(|| format!("removing the earlier {}", p.display()));
            }
        }
    }
    Ok(file)
}

/// Runs the command. A fleet file or configuration that is refused
/// touches nothing (`--out` is not even created); a run that fails later
/// leaves `FAILED` (the error) in `--out` and none of an earlier run's
/// results.
pub fn run(args: Args) -> Result<()> {
    let out = args.out.clone();
    let prepared = prepare(&args)?;
    let _lock = claim_out(&out, args.force)?;
    let result = run_claimed(args, prepared);
    if let Err(e) = &result {
        let text = format!("{e:#}\n");
        let _ = v2x_common::atomic::write_atomic(&out.join(FAILED), text.as_bytes());
    }
    result
}

/// The checked fleet, configuration, scenario and noise label of a run.
type Prepared = (Fleet, Config, Scenario, NoiseLevel);

fn prepare(args: &Args) -> Result<Prepared> {
    let mut fleet = match &args.fleet {
        Some(p) => Fleet::read(p)?,
        None => Fleet::default(),
    };
    if let Some(c) = args.clock {
        fleet.clock = c;
    }
    if let Some(s) = args.shards {
        fleet.shards = s;
    }
    if let Some(t) = args.ticks {
        fleet.ticks = Some(t);
    }
    if let Some(s) = args.seed {
        fleet.seed = Some(s);
    }
    fleet.validate()?;
    let mut sets = fleet.set.clone();
    sets.extend(args.sets.iter().cloned());
    let mut cfg = Config::load(fleet.config.as_deref(), &sets)?;
    if let Some(s) = fleet.seed {
        cfg.study.seed = s;
    }
    if let Some(t) = fleet.ticks {
        cfg.world.record_s = t as f64 / 10.0;
    }
    cfg.validate()?;
    let (scenario, label) = (fleet.scenario, fleet.noise);
    Ok((fleet, cfg, scenario, label))
}

fn run_claimed(args: Args, (fleet, cfg, scenario, label): Prepared) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let summary = if args.in_process {
        crate::pipeline::run_in_process(&cfg, scenario, label, args.threads)?
    } else {
        let r = crate::orchestrate::run_processes(&cfg, scenario, label, &fleet, &args.out)?;
        let lat = crate::orchestrate::write_latency(&args.out, fleet.clock, r.window)?;
        print!("{}", lat.table);
        println!(
            "iceoryx2 prefix {} (files removed: {})",
            r.run.prefix,
            transport::remaining_files(&r.run)
                .map(|f| f.is_empty())
                .unwrap_or(false)
        );
        let _ = &lat.json;
        r.summary
    };
    let path = args.out.join("summary.json");
    v2x_common::atomic::write_atomic(&path, serde_json::to_string_pretty(&summary)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "{} {} ({}): {} ticks recorded, summary in {}",
        scenario.id(),
        label.name(),
        summary.provenance.mode,
        cfg.world.total_ticks() - cfg.world.first_recorded_tick(),
        path.display()
    );
    Ok(())
}
