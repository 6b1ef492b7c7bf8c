//! `v2xfuse sense`: the ego's onboard visibility statistics over one run
//! (docs/model.md §2): the fraction of vehicles its sensors detect per 50 m bin
//! and the mean number of perceiving vehicles that detect each vehicle
//! within 500 m of it. The logic lives in `sensing::report`; this module
//! only parses flags.

use std::path::PathBuf;

use anyhow::Context;
use sensing::SensingConfig;
use world::WorldConfig;

/// Arguments of `v2xfuse sense`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Run seed.
    #[arg(long)]
    pub seed: u64,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Visibility rule: center, corner or fraction:F (overrides the config).
    #[arg(long)]
    pub visibility: Option<String>,
    /// TOML file with `[world]` and `[sensing]` sections (defaults: docs/model.md).
    #[arg(long, value_name = "CONFIG.toml")]
    pub config: Option<PathBuf>,
}

#[derive(serde::Deserialize, Default)]
struct File {
    #[serde(default)]
    world: WorldConfig,
    #[serde(default)]
    sensing: SensingConfig,
}

/// Runs `v2xfuse sense`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut file = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str::<File>(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => File::default(),
    };
    if let Some(v) = &args.visibility {
        file.sensing.visibility = sensing::VisibilityRuleKind::parse(v).context("--visibility")?;
    }
    let report = sensing::report::ego_visibility_report(&file.world, &file.sensing, args.seed)
        .with_context(|| format!("sensing report for seed {}", args.seed))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!(
        "seed {}  ego {}  visibility {}  {} recorded ticks  {:.1} perceivers per tick",
        report.seed, report.ego_id, report.visibility, report.ticks, report.perceivers_per_tick
    );
    println!("ego: fraction of vehicles detected by distance");
    for b in &report.visible_fraction_by_bin {
        let f = b
            .fraction
            .map_or("   -  ".to_string(), |f| format!("{f:6.3}"));
        println!(
            "  {:>5.0}-{:<5.0} m  {f}  ({} vehicle-ticks)",
            b.bin_m[0], b.bin_m[1], b.objects
        );
    }
    println!(
        "perceiving vehicles per vehicle within {} m of the ego: {:.2}",
        sensing::report::REGION_M,
        report.perceivers_per_object
    );
    Ok(())
}
