//! The `v2xfuse` command: parses the command line and dispatches to the
//! subcommand's module of the `launcher` library (`launcher::cmd`), which
//! holds every capability; errors are printed with their whole chain and
//! turn into a non-zero exit code.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use launcher::{cmd, orchestrate};

/// V2X cooperative perception: simulate, fuse, evaluate.
#[derive(Parser, Debug)]
#[command(name = "v2xfuse", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Highway mobility and ground truth (docs/model.md §1).
    World(cmd::world::Args),
    /// Onboard sensing statistics for the ego (docs/model.md §2-§3).
    Sense(cmd::sense::Args),
    /// C-V2X Mode 4 packet delivery ratio curve (docs/model.md §4.3, CV2X.md).
    Pdr(cmd::pdr::Args),
    /// Fuse one frame of track lists read as JSON on stdin (docs/model.md §5).
    Fuse(cmd::fuse::Args),
    /// Run the study campaign: scenarios O1..V4 at both noise levels over many runs (docs/model.md §6).
    Study(cmd::study::Args),
    /// Compare readings of the model: variants run as studies on the same seeds, paired differences.
    Sweep(cmd::sweep::Args),
    /// Merge the parts of a sharded study or sweep (`--shard I/N`) into its outputs.
    Merge(cmd::merge::Args),
    /// Submit a study or sweep to Slurm as a job array of shards plus a merge job.
    Slurm(cmd::slurm::Args),
    /// Print the effective configuration (all keys) as TOML.
    Config(cmd::config::Args),
    /// One run through the stage processes over iceoryx2 (or --in-process), with latency.
    Run(cmd::run::Args),
    /// Redraw the figures and tables of a study from its summary.json.
    Plot(cmd::plot::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::World(a) => cmd::world::run(a),
        Command::Sense(a) => cmd::sense::run(a),
        Command::Pdr(a) => cmd::pdr::run(a),
        Command::Fuse(a) => cmd::fuse::run(a),
        Command::Plot(a) => cmd::plot::run(a),
        Command::Config(a) => cmd::config::run(a),
        Command::Study(a) => cmd::study::run(a),
        Command::Sweep(a) => cmd::sweep::run(a),
        Command::Merge(a) => cmd::merge::run(a),
        Command::Slurm(a) => cmd::slurm::run(a),
        Command::Run(a) => cmd::run::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(i) = e.downcast_ref::<orchestrate::Interrupted>() {
                // One line: what was stopped; 128 + the signal number.
                eprintln!("v2xfuse: {i}");
                return ExitCode::from(128 + i.signal.number() as u8);
            }
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
