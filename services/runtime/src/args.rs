//! The command line every stage process accepts.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::{Args, CommandFactory, FromArgMatches};
use v2x_common::scenario::Scenario;

/// How ticks advance (docs/model.md §8).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// The world publishes tick k+1 once every stage has finished tick k.
    Lockstep,
    /// The world ticks at 10 Hz on `CLOCK_MONOTONIC` with absolute
    /// deadlines; every tick has a deadline.
    Realtime,
}

impl Clock {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

/// Arguments common to every stage process.
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// iceoryx2 prefix of the run (else `V2XFUSE_IOX_PREFIX`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Root directory of the run's iceoryx2 files (else `V2XFUSE_IOX_ROOT`
    /// or `/tmp/iceoryx2/<prefix>`).
    #[arg(long)]
    pub iox_root: Option<PathBuf>,
    /// The full effective configuration (TOML written by the launcher).
    #[arg(long)]
    pub config: PathBuf,
    /// Scenario id (O1, O2, V1..V4; case-insensitive).
    #[arg(long, default_value = "V4")]
    pub scenario: Scenario,
    /// Sensing noise of this run: none, low or high.
    #[arg(long, default_value = "high")]
    pub noise: String,
    /// Clock mode.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub clock: Clock,
    /// Shard `i/n` (sensing only).
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Number of sensing shards of the run (the consumers' view of `--shard`).
    #[arg(long, default_value_t = 1)]
    pub shards: u32,
    /// Output directory: latency histograms, counters, results.
    #[arg(long)]
    pub out: PathBuf,
    /// Run number within a campaign (header.run).
    #[arg(long, default_value_t = 0)]
    pub run: u64,
    /// Fault injection, for supervision tests (off by default):
    /// `crash@T` aborts the process when it finishes tick T, `hang@T` stops
    /// responding there (sleeps until killed), `garbage@T` also publishes an
    /// invalid completion marker (unknown layout version) just before the
    /// valid one of tick T; `lag@T` (channel only) delivers every CPM from
    /// tick T on one tick late (a V2X latency of one tick).
    #[arg(long, value_parser = parse_fault)]
    pub fault: Option<Fault>,
    /// Deployment rehearsal: run on these cores only (`0,1`;
    /// `sched_setaffinity`), reported as applied or refused
    /// (docs/pipeline.md, "Fleet file").
    #[arg(long, value_delimiter = ',')]
    pub cpu_affinity: Vec<usize>,
    /// Deployment rehearsal: `SCHED_FIFO` at this priority (1..=99),
    /// reported as applied or refused.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=99))]
    pub sched_fifo_priority: Option<u32>,
    /// Deployment rehearsal: lock every page in memory
    /// (`mlockall(MCL_CURRENT | MCL_FUTURE)`), reported as applied or
    /// refused.
    #[arg(long)]
    pub mlockall: bool,
}

/// A stage that takes no arguments beyond [`StageArgs`].
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct NoArgs {}

/// The command line of a stage process: [`StageArgs`] plus the stage's own
/// arguments `X`.
#[derive(Debug, clap::Parser)]
struct StageCli<X: Args> {
    #[command(flatten)]
    common: StageArgs,
    #[command(flatten)]
    extra: X,
}

/// The `main` of a stage process: parses the command line of `name`
/// (`--help` shows `about`; a bad argument prints clap's message and
/// exits with status 2), runs `run` with the common and the stage's own
/// arguments, and turns its result into the exit status
/// ([`crate::stage::exit`]: the error chain on stderr, the run's files
/// removed if the launcher is gone).
pub fn stage_main<X: Args>(
    name: &'static str,
    about: &'static str,
    run: impl FnOnce(StageArgs, X) -> Result<()>,
) -> std::process::ExitCode {
    let matches = StageCli::<X>::command()
        .name(name)
        .bin_name(name)
        .about(about)
        .get_matches();
    let cli = StageCli::<X>::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    crate::stage::exit(run(cli.common, cli.extra))
}

/// What an injected fault does (see [`StageArgs::fault`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Abort (SIGABRT, no clean-up: like a crash).
    Crash,
    /// Stop responding, without exiting.
    Hang,
    /// Publish one invalid message before the valid marker.
    Garbage,
    /// From the tick on, publish each tick's CPMs one tick late (channel).
    Lag,
}

impl FaultKind {
    /// The `--fault` word.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::Crash => "crash",
            FaultKind::Hang => "hang",
            FaultKind::Garbage => "garbage",
            FaultKind::Lag => "lag",
        }
    }
}

/// An injected fault: what, and at which tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault {
    /// What happens.
    pub kind: FaultKind,
    /// When: as the stage finishes this tick.
    pub tick: u64,
}

/// Parses `crash@T`, `hang@T`, `garbage@T` or `lag@T`.
pub fn parse_fault(s: &str) -> Result<Fault, String> {
    let Some((kind, tick)) = s.split_once('@') else {
        return Err(format!(
            "--fault {s:?}: expected KIND@TICK with KIND crash, hang, garbage or lag (e.g. crash@20)"
        ));
    };
    let kind = match kind.trim() {
        "crash" => FaultKind::Crash,
        "hang" => FaultKind::Hang,
        "garbage" => FaultKind::Garbage,
        "lag" => FaultKind::Lag,
        other => {
            return Err(format!(
                "--fault {s:?}: unknown kind {other:?}; valid: crash, hang, garbage, lag"
            ));
        }
    };
    let tick = tick
        .trim()
        .parse::<u64>()
        .map_err(|_| format!("--fault {s:?}: tick {tick:?} is not a non-negative integer"))?;
    Ok(Fault { kind, tick })
}

impl StageArgs {
    /// The transport run: `--prefix`/`--iox-root`, else the environment.
    pub fn run_config(&self) -> Result<transport::RunConfig> {
        let mut run = match &self.prefix {
            Some(p) => transport::RunConfig::new(p.clone())?,
            None => transport::RunConfig::from_env()?,
        };
        if let Some(root) = &self.iox_root {
            run.root = root.clone();
            run.validate()?;
        }
        Ok(run)
    }

    /// `--shard i/n` parsed and checked.
    pub fn shard(&self) -> Result<(u32, u32)> {
        parse_shard(&self.shard)
    }
}

/// Parses `i/n` with `n >= 1`, `i < n`.
pub fn parse_shard(s: &str) -> Result<(u32, u32)> {
    let Some((i, n)) = s.split_once('/') else {
        bail!("--shard {s:?}: expected i/n (e.g. 0/2)");
    };
    let (Ok(i), Ok(n)) = (i.trim().parse::<u32>(), n.trim().parse::<u32>()) else {
        bail!("--shard {s:?}: expected two integers i/n");
    };
    if n == 0 || i >= n {
        bail!("--shard {s:?}: need n >= 1 and i < n");
    }
    Ok((i, n))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn faults_parse_and_reject() {
        assert_eq!(
            parse_fault("crash@20").unwrap(),
            Fault {
                kind: FaultKind::Crash,
                tick: 20
            }
        );
        assert_eq!(parse_fault("hang@0").unwrap().kind, FaultKind::Hang);
        assert_eq!(parse_fault("garbage@7").unwrap().tick, 7);
        assert_eq!(parse_fault("lag@12").unwrap().kind, FaultKind::Lag);
        for bad in ["crash", "boom@3", "hang@-1", "garbage@x", ""] {
            let e = parse_fault(bad).unwrap_err();
            assert!(e.contains("--fault"), "{bad}: {e}");
        }
        assert!(
            parse_fault("boom@3")
                .unwrap_err()
                .contains("crash, hang, garbage, lag")
        );
    }

    #[test]
    fn common_and_stage_arguments_parse_together() {
        #[derive(Debug, clap::Args)]
        struct Extra {
            #[arg(long, default_value_t = 0)]
            first_recorded_tick: u64,
        }
        let cli = StageCli::<Extra>::try_parse_from([
            "v2xfuse-eval",
            "--config",
            "c.toml",
            "--out",
            "o",
            "--scenario",
            "v3",
            "--first-recorded-tick",
            "10",
        ])
        .unwrap();
        assert_eq!(cli.common.scenario, Scenario::V3);
        assert_eq!(cli.extra.first_recorded_tick, 10);
        let e = StageCli::<NoArgs>::try_parse_from([
            "v2xfuse-channel",
            "--config",
            "c.toml",
            "--out",
            "o",
            "--scenario",
            "V9",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("V9") && e.contains(Scenario::IDS), "{e}");
        assert!(
            StageCli::<NoArgs>::try_parse_from(["x", "--config", "c", "--out", "o", "--bogus"])
                .is_err()
        );
    }

    #[test]
    fn shards_parse_and_reject() {
        assert_eq!(parse_shard("1/3").unwrap(), (1, 3));
        assert!(parse_shard("3/3").is_err());
        assert!(parse_shard("0/0").is_err());
        assert!(parse_shard("x").is_err());
    }
}
