//! `v2xfuse world`: one run of the world stage (docs/model.md §1), its
//! statistics over the recorded window and, optionally, the CSV trace.
//! The logic lives in `world::report`; this module only parses flags.

use std::path::PathBuf;

use anyhow::Context;
use world::{Size, World, WorldConfig};

/// Arguments of `v2xfuse world`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Run seed.
    #[arg(long)]
    pub seed: u64,
    /// Ground-truth source: builtin, sumo or fcd:PATH.
    #[arg(long, default_value = "builtin")]
    pub mobility: String,
    /// Write every vehicle at every tick as CSV (tick,id,x,y,vx,vy,length,width,cav).
    #[arg(long, value_name = "OUT.csv")]
    pub trace: Option<PathBuf>,
    /// Print the statistics as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Footprint of FCD type `car` (LENGTHxWIDTH, m) when no vType gives one.
    #[arg(long, value_name = "LxW")]
    pub car_size: Option<String>,
    /// Footprint of FCD type `truck` (LENGTHxWIDTH, m) when no vType gives one.
    #[arg(long, value_name = "LxW")]
    pub truck_size: Option<String>,
    /// SUMO route file whose vTypes give the FCD types' sizes.
    #[arg(long, value_name = "ROU.xml")]
    pub route_file: Option<String>,
    /// TOML file with a `[world]` section (defaults: docs/model.md §1).
    #[arg(long, value_name = "CONFIG.toml")]
    pub config: Option<PathBuf>,
}

#[derive(serde::Deserialize, Default)]
struct File {
    #[serde(default)]
    world: WorldConfig,
}

/// Runs `v2xfuse world`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<File>(&text)
                .with_context(|| format!("parsing {}", p.display()))?
                .world
        }
        None => WorldConfig::default(),
    };
    cfg.mobility = args.mobility.parse().context("--mobility")?;
    if let Some(s) = &args.car_size {
        cfg.sumo.car_size = Size::parse(s).context("--car-size")?;
    }
    if let Some(s) = &args.truck_size {
        cfg.sumo.truck_size = Size::parse(s).context("--truck-size")?;
    }
    if let Some(r) = &args.route_file {
        cfg.sumo.route_file = r.clone();
    }
    let mut w = World::new(&cfg, args.seed).context("building the world")?;
    let (summary, trace) = world::report::run(&mut w, args.trace.is_some());
    if let (Some(path), Some(csv)) = (&args.trace, trace) {
        v2x_common::atomic::write_atomic(path, csv.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print!("{}", summary.human());
    }
    Ok(())
}
