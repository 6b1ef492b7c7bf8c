//! `v2xfuse config`: prints the effective configuration (defaults, then the
//! file, then `--set` overrides) as TOML — the schema with every key and its
//! value, ready to copy into a config file.

use std::path::PathBuf;

use anyhow::{Context, Result};

use crate::config::Config;

/// Arguments of `v2xfuse config`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A TOML config file to layer over the defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override any key: --set fusion.gate_m=4 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

/// Runs `v2xfuse config`.
pub fn run(args: Args) -> Result<()> {
    let cfg = Config::load(args.config.as_deref(), &args.sets)?;
    print!(
        "{}",
        toml::to_string_pretty(&cfg).context("serialising the configuration")?
    );
    if cfg.study.perceiver_radius_m.is_none() {
        // A comment, so that a copied file keeps deriving it.
        // The comment says what the two pipelines simulate.
        let study = match cfg.perceiver_reach_m() {
            Some(r) => format!(
                "the CAVs that come within {r} m of the ego at a recorded tick \
                 and fuses at the ego the CPM objects within {} m of it",
                cfg.cpm_window_m().unwrap_or(r)
            ),
            None => "every CAV".into(),
        };
        println!(
            "\n# study.perceiver_radius_m is absent: a study simulates {study}; \
             `v2xfuse run` the CAVs within {} m at each tick (0: every CAV; \
             see docs/config.md)",
            cfg.perceiver_radius_m()
        );
    }
    Ok(())
}
