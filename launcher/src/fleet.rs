//! The fleet file of `v2xfuse run` (docs/pipeline.md, "fleet file"): one
//! declarative TOML file naming the run (scenario, noise, seed, ticks,
//! clock, shards), the configuration overrides (algorithms by name) and,
//! per stage, the executable, its extra arguments and its restart policy.
//! Without a file the built-in default is one run of V4 at high noise.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use stage_runtime::Clock;

use crate::scenario::{NoiseLevel, Scenario};
use stage_runtime::deploy::DeployRequest;

/// Largest `max_restarts` accepted.
pub const MAX_RESTARTS: u32 = 100;
/// Largest `backoff_ms` accepted (one minute).
pub const MAX_BACKOFF_MS: u64 = 60_000;

/// Largest `health_timeout_ms` accepted (one hour).
pub const MAX_HEALTH_TIMEOUT_MS: u64 = 3_600_000;
/// Largest `timeout_ms` / `grace_ms` accepted (one day).
pub const MAX_TIMEOUT_MS: u64 = 86_400_000;

/// Stage names a fleet may configure, in start-up order reversed (the
/// launcher starts them downstream first).
pub const STAGES: [&str; 5] = ["world", "sensing", "channel", "fusion", "eval"];

/// Restart policy of a stage (dora's vocabulary; docs/pipeline.md,
/// "restart policies"). A restarted process starts with fresh state (its
/// filters re-initialise, as a rebooted ECU's would) and rejoins at the
/// next tick whose inputs reach it; needs the real-time clock (in lockstep
/// the pipeline would wait for the lost tick forever). Not for the world
/// (the clock) nor eval (it holds the run's results).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// A failing stage fails the run (default).
    #[default]
    Never,
    /// Restart after a failure: a non-zero exit, a signal, or a hang
    /// (no tick for `health_timeout_ms`).
    OnFailure,
    /// Restart after any exit or hang before the run ends.
    Always,
}

impl Restart {
    /// The fleet file's word for it.
    pub fn name(self) -> &'static str {
        match self {
            Restart::Never => "never",
            Restart::OnFailure => "on-failure",
            Restart::Always => "always",
        }
    }
}

/// One stage of the fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StageSpec {
    /// Executable; default `v2xfuse-<stage>` next to the `v2xfuse`
    /// executable. A relative path is relative to the fleet file.
    pub exe: Option<PathBuf>,
    /// Extra arguments after the common ones (e.g. `["--association",
    /// "hungarian"]` for fusion).
    pub args: Vec<String>,
    /// Restart policy.
    pub restart: Restart,
    /// Restarts at most (for `on-failure` / `always`; 0..=100, default 3).
    pub max_restarts: u32,
    /// Delay before a restart, ms (0..=60000, default 200).
    pub backoff_ms: u64,
    /// A stage whose inputs of its next tick have arrived and that
    /// finishes no tick for this long is hung, ms (1..=3600000; default
    /// the fleet's `health_timeout_ms`). The world, which publishes no
    /// marker, is hung when no stage finishes a tick for its timeout while
    /// none has its inputs (real time; docs/pipeline.md).
    pub health_timeout_ms: Option<u64>,
    /// Deployment rehearsal: cores the process may run on (empty: any).
    /// Every sensing shard gets the same set.
    pub cpu_affinity: Vec<usize>,
    /// Deployment rehearsal: `SCHED_FIFO` at this priority (1..=99).
    pub sched_fifo_priority: Option<u32>,
    /// Deployment rehearsal: `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub mlockall: bool,
}

impl Default for StageSpec {
    fn default() -> Self {
        StageSpec {
            exe: None,
            args: Vec::new(),
            restart: Restart::Never,
            max_restarts: 3,
            backoff_ms: 200,
            health_timeout_ms: None,
            cpu_affinity: Vec::new(),
            sched_fifo_priority: None,
            mlockall: false,
        }
    }
}

impl StageSpec {
    /// The deployment knobs as a request (`stage_runtime::deploy`).
    pub fn deploy_request(&self) -> DeployRequest {
        DeployRequest {
            cpu_affinity: self.cpu_affinity.clone(),
            sched_fifo_priority: self.sched_fifo_priority,
            mlockall: self.mlockall,
        }
    }

    /// The common arguments that pass the deployment knobs to the stage
    /// (`--cpu-affinity 0,1`, `--sched-fifo-priority N`, `--mlockall`);
    /// none if none is set.
    pub fn deploy_args(&self) -> Vec<String> {
        let mut a = Vec::new();
        if !self.cpu_affinity.is_empty() {
            let cores: Vec<String> = self.cpu_affinity.iter().map(|c| c.to_string()).collect();
            a.extend(["--cpu-affinity".to_string(), cores.join(",")]);
        }
        if let Some(p) = self.sched_fifo_priority {
            a.extend(["--sched-fifo-priority".to_string(), p.to_string()]);
        }
        if self.mlockall {
            a.push("--mlockall".to_string());
        }
        a
    }
}

/// The fleet file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Fleet {
    /// Scenario id (O1, O2, V1..V4).
    pub scenario: Scenario,
    /// Noise label (low, high).
    pub noise: NoiseLevel,
    /// Run seed (default: `study.seed` of the configuration).
    pub seed: Option<u64>,
    /// Recorded ticks (sets `world.record_s = ticks / 10`); default: the
    /// configuration's `world.record_s`.
    pub ticks: Option<u64>,
    /// Clock mode.
    pub clock: Clock,
    /// Sensing shards (processes).
    pub shards: u32,
    /// Grace period between a stop request and a kill, ms.
    pub grace_ms: u64,
    /// Longest wait for a stage's readiness or for a tick, ms
    /// (1..=86400000).
    pub timeout_ms: u64,
    /// Health timeout of every watched stage, ms (1..=3600000; default
    /// 1000 in real time, 10000 in lockstep); see
    /// [`StageSpec::health_timeout_ms`].
    pub health_timeout_ms: Option<u64>,
    /// A configuration file (same schema as `v2xfuse study --config`),
    /// relative to the fleet file.
    pub config: Option<PathBuf>,
    /// `KEY=VALUE` overrides (e.g. `"fusion.association=hungarian"`),
    /// applied after `config`.
    pub set: Vec<String>,
    /// Per stage: `[stages.fusion]` etc.
    pub stages: BTreeMap<String, StageSpec>,
}

impl Default for Fleet {
    fn default() -> Self {
        Fleet {
            scenario: Scenario::V4,
            noise: NoiseLevel::High,
            seed: None,
            ticks: None,
            clock: Clock::Lockstep,
            shards: 1,
            grace_ms: 2000,
            timeout_ms: 60_000,
            health_timeout_ms: None,
            config: None,
            set: Vec::new(),
            stages: BTreeMap::new(),
        }
    }
}

impl Fleet {
    /// Reads a fleet file; relative paths in it become relative to its
    /// directory.
    pub fn read(path: &Path) -> Result<Fleet> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading fleet file {}", path.display()))?;
        let mut f: Fleet = toml::from_str(&text)
            .with_context(|| format!("parsing fleet file {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        if let Some(c) = &f.config
            && c.is_relative()
        {
            f.config = Some(base.join(c));
        }
        for s in f.stages.values_mut() {
            if let Some(e) = &s.exe
                && e.is_relative()
                && e.components().count() > 1
            {
                s.exe = Some(base.join(e));
            }
        }
        f.validate()?;
        Ok(f)
    }

    /// Checks stage names, shards, policies and deployment knobs
    /// (priority 1..=99, cores that the machine has).
    pub fn validate(&self) -> Result<()> {
        self.validate_on(stage_runtime::deploy::machine_cpus())
    }

    /// [`Fleet::validate`] for a machine of `cpus` cores.
    pub fn validate_on(&self, cpus: usize) -> Result<()> {
        self.noise.as_label().context("fleet: noise")?;
        for (name, s) in &self.stages {
            if !STAGES.contains(&name.as_str()) {
                bail!(
                    "fleet: unknown stage `{name}` in [stages]: expected one of {}",
                    STAGES.join(", ")
                );
            }
            if s.restart != Restart::Never && (name == "world" || name == "eval") {
                let why = if name == "world" {
                    "the world is the clock of the run"
                } else {
                    "eval holds the run's results, a restart would lose them"
                };
                bail!(
                    "fleet: stages.{name}.restart = \"{}\": only never for {name} ({why})",
                    s.restart.name()
                );
            }
            if s.max_restarts > MAX_RESTARTS {
                bail!(
                    "fleet: stages.{name}.max_restarts = {}: expected 0..={MAX_RESTARTS}",
                    s.max_restarts
                );
            }
            if s.backoff_ms > MAX_BACKOFF_MS {
                bail!(
                    "fleet: stages.{name}.backoff_ms = {}: expected 0..={MAX_BACKOFF_MS} ms",
                    s.backoff_ms
                );
            }
            stage_runtime::deploy::validate(&s.deploy_request(), &format!("stages.{name}"), cpus)
                .map_err(|e| anyhow::anyhow!("fleet: {e}"))?;
        }
        let health = |key: String, v: Option<u64>| -> Result<()> {
            match v {
                Some(v) if !(1..=MAX_HEALTH_TIMEOUT_MS).contains(&v) => bail!(
                    "fleet: {key} = {v}: expected 1..={MAX_HEALTH_TIMEOUT_MS} ms (a hung stage is reported after this long)"
                ),
                _ => Ok(()),
            }
        };
        health("health_timeout_ms".into(), self.health_timeout_ms)?;
        for (name, s) in &self.stages {
            health(
                format!("stages.{name}.health_timeout_ms"),
                s.health_timeout_ms,
            )?;
        }
        if !(1..=MAX_TIMEOUT_MS).contains(&self.timeout_ms) {
            bail!(
                "fleet: timeout_ms = {}: expected 1..={MAX_TIMEOUT_MS} ms",
                self.timeout_ms
            );
        }
        if self.grace_ms > MAX_TIMEOUT_MS {
            bail!(
                "fleet: grace_ms = {}: expected 0..={MAX_TIMEOUT_MS} ms",
                self.grace_ms
            );
        }
        if self.shards == 0 || self.shards > 8 {
            bail!("fleet: shards = {}: expected 1..=8", self.shards);
        }
        if self.ticks == Some(0) {
            bail!("fleet: ticks = 0: at least one tick");
        }
        Ok(())
    }

    /// The health timeout of `stage`, ms: its own, else the fleet's, else
    /// the clock's default.
    pub fn health_timeout_ms(&self, stage: &str) -> u64 {
        self.stages
            .get(stage)
            .and_then(|s| s.health_timeout_ms)
            .or(self.health_timeout_ms)
            .unwrap_or(match self.clock {
                Clock::Realtime => crate::orchestrate::HEALTH_TIMEOUT_REALTIME_MS,
                Clock::Lockstep => crate::orchestrate::HEALTH_TIMEOUT_LOCKSTEP_MS,
            })
    }

    /// The spec of `stage` (default if absent).
    pub fn stage(&self, stage: &str) -> StageSpec {
        self.stages.get(stage).cloned().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 17: every numeric key of the fleet file is range-checked,
    /// 0 for `timeout_ms` / `health_timeout_ms` included, with the key and
    /// the value in the error (table of docs/config.md's last paragraph).
    #[test]
    fn every_numeric_fleet_key_is_range_checked() {
        for (text, key) in [
            ("timeout_ms = 0", "timeout_ms = 0"),
            ("timeout_ms = 86400001", "timeout_ms = 86400001"),
            ("health_timeout_ms = 0", "health_timeout_ms = 0"),
            ("health_timeout_ms = 3600001", "health_timeout_ms = 3600001"),
            ("grace_ms = 86400001", "grace_ms = 86400001"),
            ("shards = 0", "shards = 0"),
            ("shards = 9", "shards = 9"),
            ("ticks = 0", "ticks = 0"),
            (
                "[stages.fusion]\nhealth_timeout_ms = 0",
                "stages.fusion.health_timeout_ms = 0",
            ),
            (
                "[stages.fusion]\nmax_restarts = 101",
                "stages.fusion.max_restarts = 101",
            ),
            (
                "[stages.fusion]\nbackoff_ms = 60001",
                "stages.fusion.backoff_ms = 60001",
            ),
            (
                "[stages.fusion]\nsched_fifo_priority = 0",
                "sched_fifo_priority",
            ),
            (
                "[stages.fusion]\nsched_fifo_priority = 100",
                "sched_fifo_priority",
            ),
        ] {
            let f: Fleet = toml::from_str(text).unwrap();
            let e = format!("{:#}", f.validate_on(4).unwrap_err());
            assert!(e.contains(key), "{text}: {e}");
        }
        Fleet::default().validate_on(4).unwrap();
    }

    #[test]
    fn parse_defaults_and_errors() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.toml");
        std::fs::write(
            &p,
            "clock = \"realtime\"\nshards = 2\nset = [\"fusion.association=hungarian\"]\n\
             [stages.fusion]\nexe = \"bin/x\"\nargs = [\"--association\", \"auction\"]\n",
        )
        .unwrap();
        let f = Fleet::read(&p).unwrap();
        assert_eq!(f.clock, Clock::Realtime);
        assert_eq!(f.shards, 2);
        assert_eq!(f.stage("fusion").exe, Some(d.path().join("bin/x")));
        assert_eq!(f.stage("world"), StageSpec::default());
        std::fs::write(&p, "[stages.fuse]\n").unwrap();
        assert!(format!("{:#}", Fleet::read(&p).unwrap_err()).contains("fuse"));
        std::fs::write(&p, "[stages.eval]\nrestart = \"always\"\n").unwrap();
        let e = format!("{:#}", Fleet::read(&p).unwrap_err());
        assert!(
            e.contains("stages.eval.restart = \"always\": only never"),
            "{e}"
        );
        std::fs::write(&p, "[stages.world]\nrestart = \"on-failure\"\n").unwrap();
        assert!(format!("{:#}", Fleet::read(&p).unwrap_err()).contains("clock"));
        std::fs::write(
            &p,
            "[stages.fusion]\nrestart = \"on-failure\"\nmax_restarts = 2\nbackoff_ms = 100\n",
        )
        .unwrap();
        assert_eq!(Fleet::read(&p).unwrap().stage("fusion").max_restarts, 2);
        std::fs::write(&p, "[stages.fusion]\nmax_restarts = 101\n").unwrap();
        assert!(format!("{:#}", Fleet::read(&p).unwrap_err()).contains("max_restarts = 101"));
        for (key, v) in [("timeout_ms", "0"), ("health_timeout_ms", "0")] {
            std::fs::write(&p, format!("{key} = {v}\n")).unwrap();
            let e = format!("{:#}", Fleet::read(&p).unwrap_err());
            assert!(e.contains(&format!("{key} = 0: expected 1..=")), "{e}");
        }
        std::fs::write(&p, "[stages.sensing]\nhealth_timeout_ms = 0\n").unwrap();
        let e = format!("{:#}", Fleet::read(&p).unwrap_err());
        assert!(e.contains("stages.sensing.health_timeout_ms = 0"), "{e}");
        std::fs::write(&p, "bogus = 1\n").unwrap();
        assert!(Fleet::read(&p).is_err());
    }

    #[test]
    fn deployment_knobs_parse_and_pass_as_arguments() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.toml");
        std::fs::write(
            &p,
            "clock = \"realtime\"\n[stages.world]\ncpu_affinity = [0]\n\
             sched_fifo_priority = 80\nmlockall = true\n[stages.eval]\ncpu_affinity = [0]\n",
        )
        .unwrap();
        let f = Fleet::read(&p).unwrap();
        let w = f.stage("world");
        assert_eq!(w.cpu_affinity, vec![0]);
        assert_eq!(w.sched_fifo_priority, Some(80));
        assert!(w.mlockall);
        assert_eq!(
            w.deploy_args(),
            [
                "--cpu-affinity",
                "0",
                "--sched-fifo-priority",
                "80",
                "--mlockall"
            ]
        );
        assert_eq!(f.stage("eval").deploy_args(), ["--cpu-affinity", "0"]);
        assert!(f.stage("fusion").deploy_args().is_empty());
        let two = StageSpec {
            cpu_affinity: vec![0, 1],
            ..Default::default()
        };
        assert_eq!(two.deploy_args(), ["--cpu-affinity", "0,1"]);
    }

    #[test]
    fn deployment_knobs_are_validated_naming_the_field() {
        let mut f = Fleet::default();
        f.stages.insert(
            "fusion".into(),
            StageSpec {
                sched_fifo_priority: Some(0),
                ..Default::default()
            },
        );
        let e = format!("{:#}", f.validate_on(2).unwrap_err());
        assert!(e.contains("stages.fusion.sched_fifo_priority = 0"), "{e}");
        assert!(e.contains("1..=99"), "{e}");
        f.stages.get_mut("fusion").unwrap().sched_fifo_priority = Some(100);
        assert!(f.validate_on(2).is_err());
        f.stages.get_mut("fusion").unwrap().sched_fifo_priority = Some(99);
        f.validate_on(2).unwrap();
        f.stages.get_mut("fusion").unwrap().cpu_affinity = vec![1, 2];
        let e = format!("{:#}", f.validate_on(2).unwrap_err());
        assert!(
            e.contains("stages.fusion.cpu_affinity: core 2 beyond the machine"),
            "{e}"
        );
        f.validate_on(3).unwrap();
        // A file with a type error names the key.
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("f.toml");
        std::fs::write(&p, "[stages.world]\nsched_fifo_priority = -3\n").unwrap();
        let e = format!("{:#}", Fleet::read(&p).unwrap_err());
        assert!(e.contains("sched_fifo_priority"), "{e}");
    }
}
