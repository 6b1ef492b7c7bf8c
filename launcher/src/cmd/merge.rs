//! `v2xfuse merge`: the parts of a sharded study or sweep made into the
//! campaign's outputs (see `crate::merge`).

use std::path::PathBuf;

use anyhow::Result;

use crate::merge::{Outcome, merge_to};

/// Arguments of `v2xfuse merge`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Parts: directories holding a `part.json` (a shard's `--out`), part
    /// files, or directories whose subdirectories hold them.
    #[arg(required = true, value_name = "PART_DIR")]
    pub parts: Vec<PathBuf>,
    /// Output directory of the whole campaign.
    #[arg(long)]
    pub out: PathBuf,
    /// No table on the terminal.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `v2xfuse merge`.
pub fn run(args: Args) -> Result<()> {
    let (checked, outcome) = merge_to(&args.parts, &args.out)?;
    let p0 = &checked.parts[0].1;
    eprintln!(
        "merged {} {} parts ({} runs in {} shards, configuration {}) into {}",
        checked.parts.len(),
        p0.kind.name(),
        p0.runs,
        p0.shard.count,
        &p0.config_digest[..12],
        args.out.display()
    );
    if !args.quiet {
        match &outcome {
            Outcome::Study(s) => super::study::print_table(s),
            Outcome::Sweep(results, rows) => super::sweep::print_table(results, rows),
        }
    }
    Ok(())
}
