//! `v2xfuse run`: one run of one scenario through the stage processes over
//! iceoryx2 (or `--in-process`, the same stages in this process), with the
//! fleet file or the built-in default (V4 at high noise). Writes
//! `summary.json`, `latency.json` and the HdrHistogram logs into `--out`.
//! See docs/pipeline.md.

use std::path::PathBuf;

use anyhow::{Context, Result};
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
    /// Sensing shards (overrides the fleet file).
    #[arg(long)]
    pub shards: Option<u32>,
    /// Configuration override KEY=VALUE (after the fleet's), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// Runs the command.
pub fn run(args: Args) -> Result<()> {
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
    let scenario = Scenario::from_id(&fleet.scenario)?;
    let label = NoiseLevel::from_name(&fleet.noise)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let summary = if args.in_process {
        crate::pipeline::run_in_process(&cfg, scenario, label, false)?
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
