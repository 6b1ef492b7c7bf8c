//! The multi-process run (docs/model.md §8, docs/pipeline.md): one iceoryx2
//! prefix per run, every service pre-created with the table's limits, the
//! stage processes started downstream first and waited for (readiness
//! markers), the world started last, N ticks, then stop in order (stop
//! request, grace period, kill, reap) and removal of the run's shared
//! memory, also after a failure ([`RunGuard`]'s `Drop`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use ipc_types::{DONE_READY, DONE_STOP, FrameHeader, SourceKind, Stage, TickDone};
use stage_runtime::topics::{Topics, Topology, open};
use transport::{Endpoint, RunConfig, Subscriber, Waitable, Waiter};

use crate::campaign::{Plan, RunResult};
use crate::config::Config;
use crate::fleet::{Fleet, Restart, StageSpec};
use crate::pipeline::single_scenario_config;
use crate::scenario::{NoiseLevel, Scenario};
use crate::summary::{Provenance, Summary};

/// One started stage process.
struct Proc {
    name: String,
    /// The stage (`sensing` for every shard): its fleet spec.
    stage: String,
    child: Child,
    log: PathBuf,
    /// Executable and arguments, to start it again (restart policy).
    exe: PathBuf,
    args: Vec<String>,
    /// Restarts so far.
    restarts: u32,
}

/// Starts a stage process with its log (appended to: a restarted stage's
/// log follows the one of the process it replaces).
fn start_child(exe: &Path, args: &[String], run: &RunConfig, log: &Path) -> Result<Child> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("creating {}", log.display()))?;
    let err = file.try_clone()?;
    Command::new(exe)
        .args(args)
        .envs(run.env())
        // The stage ties itself to this process (PR_SET_PDEATHSIG).
        .env(
            stage_runtime::stage::ENV_LAUNCHER_PID,
            std::process::id().to_string(),
        )
        .stdin(Stdio::null())
        .stdout(file)
        .stderr(err)
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))
}

/// Restarts and lost ticks of a run (`summary.json` provenance,
/// `stats/<name>.json`).
#[derive(Debug, Default)]
struct Restarts {
    /// Per process: restarts.
    count: std::collections::BTreeMap<String, u32>,
    /// Per process: ticks it finished none of because of its restarts.
    lost: std::collections::BTreeMap<String, u64>,
    /// Per process restarted and not yet heard from: the last tick it
    /// finished before (None: none).
    pending: std::collections::BTreeMap<String, Option<u64>>,
    /// Per process restarted since the supervisor last looked: when.
    started: std::collections::BTreeMap<String, Instant>,
}

/// Owns a run's children and transport resources; dropping it kills and
/// reaps every child still running, closes the launcher's node and removes
/// the run's files (also on error paths and panics).
struct RunGuard {
    run: RunConfig,
    procs: Vec<Proc>,
    ep: Option<Endpoint>,
    topology: Option<Topology>,
    subs: Vec<Subscriber<TickDone>>,
    control: Option<transport::Publisher<TickDone>>,
    /// The process name behind each of `subs` (the watched stages).
    watch_names: Vec<String>,
    /// Restart policies by stage.
    policies: std::collections::BTreeMap<String, StageSpec>,
    restarts: Restarts,
}

impl RunGuard {
    fn close_transport(&mut self) {
        self.control = None;
        self.subs.clear();
        self.topology = None;
        self.ep = None;
    }
}

impl Drop for RunGuard {
    fn drop(&mut self) {
        for p in &mut self.procs {
            if matches!(p.child.try_wait(), Ok(None)) {
                let _ = p.child.kill();
            }
            let _ = p.child.wait();
        }
        self.close_transport();
        if let Err(e) = transport::remove_run(&self.run) {
            eprintln!("warning: cleaning up run {}: {e}", self.run.prefix);
        }
    }
}

/// The result of a multi-process run.
#[derive(Debug)]
pub struct ProcessRun {
    /// The summary (same schema and numbers as the in-process run).
    pub summary: Summary,
    /// The iceoryx2 prefix the run used (files removed at the end).
    pub run: RunConfig,
    /// Wall-clock start (the world's start) and length of the run: the
    /// interval logs' `StartTime`/`BaseTime` and interval length.
    pub window: crate::hlog::RunWindow,
}

/// The executable of `stage`: the fleet's path, else `v2xfuse-<stage>` in
/// the directory of the running `v2xfuse`.
fn stage_exe(fleet: &Fleet, stage: &str) -> Result<PathBuf> {
    if let Some(p) = fleet.stage(stage).exe {
        return Ok(p);
    }
    let me = std::env::current_exe().context("locating the v2xfuse executable")?;
    let dir = me
        .parent()
        .ok_or_else(|| anyhow!("{} has no directory", me.display()))?;
    Ok(dir.join(format!("v2xfuse-{stage}")))
}

/// Runs `scenario` at `label` as stage processes under `fleet`, writing
/// logs, counters and latency files into `out`. On failure every child is
/// killed and reaped and the run's files are removed before the error
/// (which names the run's prefix) is returned.
pub fn run_processes(
    cfg: &Config,
    scenario: Scenario,
    label: NoiseLevel,
    fleet: &Fleet,
    out: &Path,
) -> Result<ProcessRun> {
    let stale = transport::cleanup_stale_runs(
        Path::new(transport::run::DEFAULT_ROOT_BASE),
        RUN_PREFIX_START,
    );
    if !stale.removed.is_empty() {
        println!(
            "removed the files of {} dead earlier run(s): {}",
            stale.removed.len(),
            stale.removed.join(", ")
        );
    }
    let run = RunConfig::unique("run");
    run_with(cfg, scenario, label, fleet, out, run.clone())
        .with_context(|| format!("pipeline run with iceoryx2 prefix {}", run.prefix))
}

/// How every prefix of a `v2xfuse run` starts ([`RunConfig::unique`] with
/// the tag `run`): the runs whose leftovers a later run removes.
pub const RUN_PREFIX_START: &str = "v2x_run_";

/// The launcher stopped its fleet because of SIGINT or SIGTERM: the ordered
/// stop ran (stop request, grace period, kill, reap) and the run's files
/// were removed. `v2xfuse` prints it as one line and exits with 128 + the
/// signal number (130, 143).
#[derive(Debug)]
pub struct Interrupted {
    /// The signal.
    pub signal: transport::Termination,
    /// The processes that were running and were stopped.
    pub stopped: Vec<String>,
    /// The run's iceoryx2 prefix.
    pub prefix: String,
    /// Whether the run's files are all gone.
    pub files_removed: bool,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let stopped = if self.stopped.is_empty() {
            "no stage was running".to_string()
        } else {
            format!("stopped {}", self.stopped.join(", "))
        };
        let files = if self.files_removed {
            "removed"
        } else {
            "NOT all removed"
        };
        write!(
            f,
            "{} received: {stopped}; files of run {} {files}",
            self.signal.name(),
            self.prefix
        )
    }
}

impl std::error::Error for Interrupted {}

/// The ordered stop after a termination signal: stop request, grace,
/// kill, reap, the run's files removed; the error to return.
fn interrupt(g: &mut RunGuard, signal: transport::Termination, grace: Duration) -> anyhow::Error {
    let mut stopped: Vec<String> = Vec::new();
    for p in &mut g.procs {
        if matches!(p.child.try_wait(), Ok(None)) {
            stopped.push(p.name.clone());
        }
    }
    let order = ["world", "sensing", "channel", "fusion", "eval"];
    stopped.sort_by_key(|n| order.iter().position(|o| n.starts_with(o)));
    let _ = stop_all(g, grace);
    g.close_transport();
    let _ = transport::remove_run(&g.run);
    let files_removed = transport::remaining_files(&g.run).is_ok_and(|f| f.is_empty());
    anyhow::Error::new(Interrupted {
        signal,
        stopped,
        prefix: g.run.prefix.clone(),
        files_removed,
    })
}

/// One run of the fleet under the iceoryx2 prefix `run`: checks the
/// fleet, prepares `out`, creates the run's services, starts the stages
/// downstream first and waits for their readiness, starts the world,
/// supervises the ticks, stops in order and builds the summary from the
/// eval process's accumulators.
fn run_with(
    cfg: &Config,
    scenario: Scenario,
    label: NoiseLevel,
    fleet: &Fleet,
    out: &Path,
    run: RunConfig,
) -> Result<ProcessRun> {
    let cfg = single_scenario_config(cfg, scenario, label);
    let plan = Plan::new(&cfg)?;
    check_restart_clock(fleet)?;
    let cfg_path = prepare_out(out, &cfg)?;
    let watch = watched(fleet.shards);
    let mut g = open_run(&run, fleet, &watch)?;
    let launch = Launch {
        fleet,
        run: &run,
        out,
        cfg_path: &cfg_path,
        scenario,
        noise: NoiseLevel::for_scenario(scenario, label),
        first_recorded_tick: cfg.world.first_recorded_tick(),
    };
    let waiter = Waiter::new(false)?;
    let mut sv = Supervisor {
        waiter,
        grace: Duration::from_millis(fleet.grace_ms),
        timeout: Duration::from_millis(fleet.timeout_ms),
        ready: vec![false; watch.len()],
        last: vec![None; watch.len()],
        last_eval: None,
        watch,
    };
    launch.start_downstream(&mut g)?;
    sv.wait_ready(&mut g)?;
    let wall_start = std::time::SystemTime::now();
    launch.spawn(&mut g, "world", "world", &[])?;
    let run_started = Instant::now();
    sv.supervise(&mut g, fleet, out, cfg.world.total_ticks())?;
    let elapsed = run_started.elapsed();
    stop_all(&mut g, sv.grace)?;
    let supervision = supervision_report(&g.restarts, out)?;
    let mut summary = summary_of(out, &plan, &cfg)?;
    summary.provenance = Provenance {
        version: env!("CARGO_PKG_VERSION").to_string(),
        jobs: 4 + fleet.shards,
        elapsed_s: elapsed.as_secs_f64(),
        mode: "processes".into(),
        supervision,
    };
    drop(g);
    Ok(ProcessRun {
        summary,
        run,
        window: crate::hlog::RunWindow {
            start: wall_start,
            length: elapsed,
        },
    })
}

/// A restart policy needs the real-time clock: in lockstep every stage
/// waits for the tick the restarted one lost.
fn check_restart_clock(fleet: &Fleet) -> Result<()> {
    if fleet.clock == stage_runtime::Clock::Lockstep
        && let Some((name, s)) = fleet
            .stages
            .iter()
            .find(|(_, s)| s.restart != Restart::Never)
    {
        bail!(
            "fleet: stages.{name}.restart = \"{}\" needs clock = \"realtime\": in lockstep every stage waits for the tick the restarted one lost",
            s.restart.name()
        );
    }
    Ok(())
}

/// Empties `out`'s `logs`, `latency` and `stats`, removes an earlier
/// run's accumulators and writes the run's configuration
/// (`out/config.toml`, which every stage reads); returns its path.
fn prepare_out(out: &Path, cfg: &Config) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for sub in ["logs", "latency", "stats"] {
        let d = out.join(sub);
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d)?;
    }
    let _ = std::fs::remove_file(out.join(eval::pipeline::EvalOutput::FILE));
    let cfg_path = out.join("config.toml");
    std::fs::write(
        &cfg_path,
        toml::to_string(cfg).context("serialising the config")?,
    )
    .with_context(|| format!("writing {}", cfg_path.display()))?;
    Ok(cfg_path)
}

/// The stages whose completion markers the launcher watches: every
/// sensing shard, channel, fusion, eval (process name, stage, shard).
fn watched(shards: u32) -> Vec<(String, Stage, u32)> {
    let mut watch: Vec<(String, Stage, u32)> = (0..shards)
        .map(|i| (format!("sensing-{i}"), Stage::Sensing, i))
        .collect();
    watch.extend([
        ("channel".to_string(), Stage::Channel, 0),
        ("fusion".to_string(), Stage::Fusion, 0),
        ("eval".to_string(), Stage::Eval, 0),
    ]);
    watch
}

/// The launcher's side of the run: its node (SIGINT/SIGTERM become a flag
/// read by `poll`, for the ordered stop), every service pre-created, a
/// subscriber to each watched stage's markers and the stop topic, in the
/// guard that cleans up.
fn open_run(run: &RunConfig, fleet: &Fleet, watch: &[(String, Stage, u32)]) -> Result<RunGuard> {
    let ep = Endpoint::new_handling_termination(run, "launcher")?;
    let topology = Topology::create(&ep, fleet.shards)?;
    let t = Topics::new(&run.prefix);
    let mut subs = Vec::new();
    for (_, s, i) in watch {
        subs.push(open::<TickDone>(&ep, &t.done(*s, *i))?.subscriber()?);
    }
    let control = open::<TickDone>(&ep, &t.control())?.publisher(None)?;
    Ok(RunGuard {
        run: run.clone(),
        procs: Vec::new(),
        ep: Some(ep),
        topology: Some(topology),
        subs,
        control: Some(control),
        watch_names: watch.iter().map(|w| w.0.clone()).collect(),
        policies: crate::fleet::STAGES
            .iter()
            .map(|st| (st.to_string(), fleet.stage(st)))
            .collect(),
        restarts: Restarts::default(),
    })
}

/// What every stage process is started with.
struct Launch<'a> {
    fleet: &'a Fleet,
    run: &'a RunConfig,
    out: &'a Path,
    cfg_path: &'a Path,
    scenario: Scenario,
    /// The scenario's noise level (`none` without sensing error).
    noise: NoiseLevel,
    first_recorded_tick: u64,
}

impl Launch<'_> {
    /// The common arguments of `stage` (`stage_runtime::StageArgs`).
    fn common_args(&self, stage: &str) -> Vec<String> {
        let mut a = vec![
            "--prefix".into(),
            self.run.prefix.clone(),
            "--iox-root".into(),
            self.run.root.to_string_lossy().into_owned(),
            "--config".into(),
            self.cfg_path.to_string_lossy().into_owned(),
            "--scenario".into(),
            self.scenario.id().into(),
            "--noise".into(),
            self.noise.name().into(),
            "--clock".into(),
            self.fleet.clock.name().into(),
            "--shards".into(),
            self.fleet.shards.to_string(),
            "--out".into(),
            self.out.to_string_lossy().into_owned(),
        ];
        if stage == "eval" {
            a.extend([
                "--first-recorded-tick".into(),
                self.first_recorded_tick.to_string(),
            ]);
        }
        a
    }

    /// Starts process `name` of `stage` with the common arguments, the
    /// fleet's deployment knobs, `extra` and the fleet's own arguments.
    fn spawn(&self, g: &mut RunGuard, stage: &str, name: &str, extra: &[String]) -> Result<()> {
        let exe = stage_exe(self.fleet, stage)?;
        let log = self.out.join("logs").join(format!("{name}.log"));
        let spec = self.fleet.stage(stage);
        let mut args = self.common_args(stage);
        args.extend(spec.deploy_args());
        args.extend(extra.iter().cloned());
        args.extend(spec.args.iter().cloned());
        let child = start_child(&exe, &args, self.run, &log)
            .with_context(|| format!("starting stage {name}"))?;
        g.procs.push(Proc {
            name: name.to_string(),
            stage: stage.to_string(),
            child,
            log,
            exe,
            args,
            restarts: 0,
        });
        Ok(())
    }

    /// Starts every stage but the world, downstream first, so every
    /// subscriber exists before its publisher sends.
    fn start_downstream(&self, g: &mut RunGuard) -> Result<()> {
        self.spawn(g, "eval", "eval", &[])?;
        self.spawn(g, "fusion", "fusion", &[])?;
        self.spawn(g, "channel", "channel", &[])?;
        let shards = self.fleet.shards;
        for i in 0..shards {
            let shard = ["--shard".into(), format!("{i}/{shards}")];
            self.spawn(g, "sensing", &format!("sensing-{i}"), &shard)?;
        }
        Ok(())
    }
}

/// The launcher's view of the watched stages while the run goes on.
struct Supervisor {
    waiter: Waiter,
    grace: Duration,
    /// Longest wait for readiness, or for progress of eval.
    timeout: Duration,
    watch: Vec<(String, Stage, u32)>,
    ready: Vec<bool>,
    /// The last tick each watched stage finished.
    last: Vec<Option<u64>>,
    last_eval: Option<u64>,
}

impl Supervisor {
    fn poll(&mut self, g: &mut RunGuard) -> Result<()> {
        poll(
            g,
            &self.waiter,
            self.grace,
            &mut self.ready,
            &mut self.last,
            &mut self.last_eval,
        )
    }

    /// Waits until every watched stage has published its readiness marker;
    /// after `timeout`, fails naming those that have not.
    fn wait_ready(&mut self, g: &mut RunGuard) -> Result<()> {
        let started = Instant::now();
        while !self.ready.iter().all(|r| *r) {
            self.poll(g)?;
            if started.elapsed() > self.timeout {
                let missing: Vec<&str> = self
                    .watch
                    .iter()
                    .zip(&self.ready)
                    .filter(|(_, r)| !**r)
                    .map(|(w, _)| w.0.as_str())
                    .collect();
                bail!(
                    "stages not ready after {} ms: {}",
                    self.timeout.as_millis(),
                    missing.join(", ")
                );
            }
        }
        Ok(())
    }

    /// Runs until eval has finished the last of `total` ticks: restarts
    /// hung stages where their policy allows (else fails naming them), and
    /// fails when eval makes no progress for `timeout`.
    fn supervise(&mut self, g: &mut RunGuard, fleet: &Fleet, out: &Path, total: u64) -> Result<()> {
        let mut last_progress = Instant::now();
        let mut seen = None;
        let mut health = Health::new(&self.watch, fleet);
        // The world publishes no marker: it is hung when no stage finishes
        // a tick for the world's health timeout while none of them has the
        // inputs of its next tick (each waits for a frame).
        let world_timeout = Duration::from_millis(fleet.health_timeout_ms("world"));
        let mut last_marker = Instant::now();
        let mut marks = self.last.clone();
        while self.last_eval.map(|k| k + 1) != Some(total) {
            self.poll(g)?;
            if self.last != marks {
                marks.clone_from(&self.last);
                last_marker = Instant::now();
            }
            for (i, w) in self.watch.iter().enumerate() {
                if let Some(at) = g.restarts.started.remove(&w.0) {
                    health.restarted(i, at);
                    last_marker = last_marker.max(at);
                }
            }
            if let Some((i, hung)) = health.check(&self.watch, &self.last, total, Instant::now()) {
                self.handle_hung(g, fleet, out, &mut health, i, &hung)?;
            } else if health.all_wait_for_inputs() && last_marker.elapsed() >= world_timeout {
                let after = self
                    .last
                    .iter()
                    .flatten()
                    .max()
                    .map_or("before the first tick".to_string(), |t| {
                        format!("after tick {t}")
                    });
                bail!(
                    "stage world hung {after}: no stage finished a tick for {} ms \
                     (health_timeout_ms of the world) while every stage waited for a frame; \
                     last tick finished per stage: {}; see the logs in {}",
                    world_timeout.as_millis(),
                    per_stage(&self.watch, &self.last),
                    out.join("logs").display()
                );
            }
            if self.last_eval != seen {
                seen = self.last_eval;
                last_progress = Instant::now();
            }
            if last_progress.elapsed() > self.timeout {
                // Which stage stalled: the last tick each one finished (a
                // hung stage and everything downstream of it stop at the
                // same tick; the logs say which one stopped first).
                let eval_done = self
                    .last_eval
                    .map_or("none".to_string(), |t| format!("tick {t}"));
                bail!(
                    "no progress for {} ms: eval finished {eval_done} of {total} ticks; last tick finished per stage: {}; see the logs in {}",
                    self.timeout.as_millis(),
                    per_stage(&self.watch, &self.last),
                    out.join("logs").display()
                );
            }
        }
        Ok(())
    }

    /// Watched stage `i` is hung (`hung` says how): restart it if its
    /// policy allows, else fail naming it and every stage's last tick.
    fn handle_hung(
        &self,
        g: &mut RunGuard,
        fleet: &Fleet,
        out: &Path,
        health: &mut Health,
        i: usize,
        hung: &str,
    ) -> Result<()> {
        let j = g.procs.iter().position(|p| p.name == self.watch[i].0);
        let spec = fleet.stage(self.watch[i].1.name());
        let done = j.map_or(0, |j| g.procs[j].restarts);
        match (j, may_restart(&spec, false, done)) {
            (Some(j), Ok(())) => {
                restart(g, j, hung, &self.last)?;
                g.restarts.started.remove(&self.watch[i].0);
                health.restarted(i, Instant::now());
                Ok(())
            }
            (_, Err(why)) => bail!(
                "{hung}; {why}; last tick finished per stage: {}; see the logs in {}",
                per_stage(&self.watch, &self.last),
                out.join("logs").display()
            ),
            (None, Ok(())) => bail!("{hung}"),
        }
    }
}

/// The run's summary from the eval process's accumulators (the campaign's
/// code, so the same schema and numbers as the in-process run).
fn summary_of(out: &Path, plan: &Plan, cfg: &Config) -> Result<Summary> {
    let acc = eval::pipeline::EvalOutput::read(out)?;
    let mut result = RunResult::empty(plan);
    result.runs = 1;
    result.stages[0] = acc.scenario_acc;
    if let (Some(slot), Some(v)) = (result.v2x.first_mut(), acc.v2x_acc) {
        *slot = v;
    }
    Ok(result.summary(plan, cfg))
}

/// The restarts and lost ticks of a run, if any stage was restarted: also
/// added to each restarted process's `stats/<name>.json` (`restarts`,
/// `lost_ticks`).
fn supervision_report(r: &Restarts, out: &Path) -> Result<Option<crate::summary::Supervision>> {
    if r.count.is_empty() {
        return Ok(None);
    }
    for (name, n) in &r.count {
        let p = out.join("stats").join(format!("{name}.json"));
        let Ok(text) = std::fs::read_to_string(&p) else {
            continue;
        };
        let mut v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
        if let Some(o) = v.as_object_mut() {
            o.insert("restarts".into(), (*n).into());
            o.insert(
                "lost_ticks".into(),
                r.lost.get(name).copied().unwrap_or(0).into(),
            );
        }
        std::fs::write(&p, serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(Some(crate::summary::Supervision {
        restarts: r.count.clone(),
        lost_ticks: r.lost.clone(),
    }))
}

/// "sensing-0 41, channel 29, ...": the last tick each watched stage
/// finished.
fn per_stage(watch: &[(String, Stage, u32)], last: &[Option<u64>]) -> String {
    let v: Vec<String> = watch
        .iter()
        .zip(last)
        .map(|(w, t)| match t {
            Some(t) => format!("{} {t}", w.0),
            None => format!("{} none", w.0),
        })
        .collect();
    v.join(", ")
}

/// Default health timeout in real time: ten ticks.
pub const HEALTH_TIMEOUT_REALTIME_MS: u64 = 1000;
/// Default health timeout in lockstep (a tick has no wall-clock length;
/// long enough for the slowest step of a dense road on a loaded machine).
pub const HEALTH_TIMEOUT_LOCKSTEP_MS: u64 = 10_000;

/// Hang detection (docs/pipeline.md, "supervision"): a watched stage whose
/// inputs of its next tick have arrived and that publishes no marker for
/// its health timeout is hung, in every clock. In real time the stages
/// downstream of a hung one go on with incomplete ticks, so progress of the
/// run as a whole says nothing; the check is per stage.
#[derive(Debug)]
pub(crate) struct Health {
    /// Per watched stage: its timeout.
    timeout: Vec<Duration>,
    /// Per watched stage: since when the inputs of its next tick are
    /// known to have arrived (reset by each of its markers).
    waiting_since: Vec<Option<(u64, Instant)>>,
    /// Lockstep clock: the world publishes tick `k` once eval finished
    /// `k - 1`.
    lockstep: bool,
}

impl Health {
    pub(crate) fn new(watch: &[(String, Stage, u32)], fleet: &Fleet) -> Health {
        let timeout = watch
            .iter()
            .map(|(_, s, _)| Duration::from_millis(fleet.health_timeout_ms(s.name())))
            .collect();
        Health {
            timeout,
            waiting_since: vec![None; watch.len()],
            lockstep: fleet.clock == stage_runtime::Clock::Lockstep,
        }
    }

    /// Whether the inputs of tick `k` of watched stage `i` are known to
    /// have arrived, from the markers of the others: a sensing shard's
    /// input is the world's frame (out once another stage finished tick
    /// `k`, or in lockstep once eval finished `k - 1`: there a world that
    /// stops looks like a hung shard); the channel's are
    /// every shard's outputs; fusion's the channel's and the shards';
    /// eval's fusion's. A stage whose producer is missing (hung,
    /// restarting) is not blamed: in real time it may skip ticks without
    /// output.
    fn inputs_arrived(
        lockstep: bool,
        watch: &[(String, Stage, u32)],
        last: &[Option<u64>],
        i: usize,
        k: u64,
    ) -> bool {
        let done = |j: usize| last[j].is_some_and(|t| t >= k);
        let of = |stage: Stage| (0..watch.len()).filter(move |j| watch[*j].1 == stage);
        match watch[i].1 {
            Stage::Sensing => {
                (0..watch.len()).any(|j| j != i && done(j))
                    || (lockstep
                        && k > 0
                        && of(Stage::Eval).any(|j| last[j].is_some_and(|t| t + 1 >= k)))
            }
            Stage::Channel => of(Stage::Sensing).all(done),
            Stage::Fusion => of(Stage::Channel).all(done) && of(Stage::Sensing).all(done),
            Stage::Eval => of(Stage::Fusion).all(done),
            Stage::World => false,
        }
    }

    /// True if, at the last [`Health::check`], no watched stage had the
    /// inputs of its next tick (every one waits for the world's frame).
    pub(crate) fn all_wait_for_inputs(&self) -> bool {
        self.waiting_since.iter().all(Option::is_none)
    }

    /// Watched stage `i` was restarted at `now`: it has a whole timeout
    /// from then to finish a tick.
    pub(crate) fn restarted(&mut self, i: usize, now: Instant) {
        if let Some((_, at)) = &mut self.waiting_since[i] {
            *at = now;
        }
    }

    /// The first hung stage (pipeline order) at `now`, as a message naming
    /// it and its tick.
    pub(crate) fn check(
        &mut self,
        watch: &[(String, Stage, u32)],
        last: &[Option<u64>],
        total: u64,
        now: Instant,
    ) -> Option<(usize, String)> {
        for i in 0..watch.len() {
            let k = last[i].map_or(0, |t| t + 1);
            if k >= total || !Self::inputs_arrived(self.lockstep, watch, last, i, k) {
                self.waiting_since[i] = None;
                continue;
            }
            let since = match self.waiting_since[i] {
                Some((tick, at)) if tick == k => at,
                _ => {
                    self.waiting_since[i] = Some((k, now));
                    now
                }
            };
            if now.duration_since(since) >= self.timeout[i] {
                let after = last[i].map_or("before its first tick".to_string(), |t| {
                    format!("after tick {t}")
                });
                return Some((
                    i,
                    format!(
                        "stage {} hung at tick {k}: no tick finished for {} ms (health_timeout_ms) {after} while the inputs of tick {k} had arrived",
                        watch[i].0,
                        self.timeout[i].as_millis()
                    ),
                ));
            }
        }
        None
    }
}

/// Waits up to 200 ms for markers, records readiness, the last tick each
/// watched stage finished and the last one eval finished, and fails if a
/// child exited.
fn poll(
    g: &mut RunGuard,
    waiter: &Waiter,
    grace: Duration,
    ready: &mut [bool],
    last: &mut [Option<u64>],
    last_eval: &mut Option<u64>,
) -> Result<()> {
    {
        let w: Vec<&dyn Waitable> = g.subs.iter().map(|s| s as &dyn Waitable).collect();
        waiter.wait(&w, Duration::from_millis(100))?;
    }
    // A termination signal first: stages that got it too (Ctrl-C to the
    // process group) may already have exited, which is not a failure.
    if let Some(signal) = Endpoint::take_termination() {
        return Err(interrupt(g, signal, grace));
    }
    let n = g.subs.len();
    let RunGuard {
        subs,
        watch_names,
        restarts,
        ..
    } = g;
    for (i, sub) in subs.iter_mut().enumerate() {
        while let Some(m) = sub.receive()? {
            if m.flags & DONE_READY != 0 {
                ready[i] = true;
            } else {
                let tick = m.header.tick;
                last[i] = Some(tick);
                if i == n - 1 {
                    *last_eval = Some(tick);
                }
                // The first tick of a restarted process: the ones between
                // are lost.
                if let Some(before) = restarts.pending.remove(&watch_names[i]) {
                    let from = before.map_or(0, |t| t + 1);
                    *restarts.lost.entry(watch_names[i].clone()).or_default() +=
                        tick.saturating_sub(from);
                }
            }
        }
    }
    let mut exited = Vec::new();
    for (j, p) in g.procs.iter_mut().enumerate() {
        if let Some(status) = p.child.try_wait()? {
            let spec = g.policies.get(&p.stage).cloned().unwrap_or_default();
            if let Err(why) = may_restart(&spec, status.success(), p.restarts) {
                let tail = log_tail(&p.log);
                bail!(
                    "stage {} exited early ({status}); {why}; log {}:\n{tail}",
                    p.name,
                    p.log.display()
                );
            }
            exited.push((j, format!("stage {} exited ({status})", p.name)));
        }
    }
    for (j, why) in exited {
        restart(g, j, &why, last)?;
    }
    Ok(())
}

/// Whether a stage's policy restarts it after it failed (`failed`) or
/// ended, with `done` restarts so far; else why not, in words.
fn may_restart(spec: &StageSpec, success: bool, done: u32) -> std::result::Result<(), String> {
    match spec.restart {
        Restart::Never => Err("restart policy never".into()),
        Restart::OnFailure if success => {
            Err("restart policy on-failure, and it ended successfully".into())
        }
        _ if done >= spec.max_restarts => Err(format!(
            "not restarted again: {done} restart(s) already (max_restarts = {})",
            spec.max_restarts
        )),
        _ => Ok(()),
    }
}

/// Restarts process `j` (killing it first if it still runs, e.g. hung)
/// after its backoff; it rejoins at the next tick with fresh state.
fn restart(g: &mut RunGuard, j: usize, why: &str, last: &[Option<u64>]) -> Result<()> {
    let run = g.run.clone();
    let p = &mut g.procs[j];
    if matches!(p.child.try_wait(), Ok(None)) {
        let _ = p.child.kill();
    }
    let _ = p.child.wait();
    let spec = g.policies.get(&p.stage).cloned().unwrap_or_default();
    p.restarts += 1;
    eprintln!(
        "{why}: restart {} of at most {} in {} ms",
        p.restarts, spec.max_restarts, spec.backoff_ms
    );
    std::thread::sleep(Duration::from_millis(spec.backoff_ms));
    p.child = start_child(&p.exe, &p.args, &run, &p.log)
        .with_context(|| format!("restarting stage {}", p.name))?;
    let name = p.name.clone();
    *g.restarts.count.entry(name.clone()).or_default() += 1;
    let before = g
        .watch_names
        .iter()
        .position(|w| *w == name)
        .and_then(|i| last[i]);
    // A second restart before any tick keeps the first one's start.
    g.restarts.pending.entry(name.clone()).or_insert(before);
    g.restarts.started.insert(name, Instant::now());
    Ok(())
}

/// Stop in order: a stop request to every stage (world first, in pipeline
/// order), wait up to `grace` for each, kill the rest, reap all.
fn stop_all(g: &mut RunGuard, grace: Duration) -> Result<()> {
    if let Some(c) = &mut g.control {
        c.publish_with(|m| {
            m.header = FrameHeader::new(SourceKind::Eval, 0, 0, 0.0);
            m.flags = DONE_STOP;
        })?;
    }
    // The stages sleep on their wake-up services, not on the control
    // topic: wake each so that it reads the request at once.
    if let Some(t) = &g.topology {
        t.wake_all();
    }
    let order = ["world", "sensing", "channel", "fusion", "eval"];
    g.procs
        .sort_by_key(|p| order.iter().position(|o| p.name.starts_with(o)));
    let mut failed = Vec::new();
    for p in &mut g.procs {
        let deadline = Instant::now() + grace;
        let status = loop {
            if let Some(s) = p.child.try_wait()? {
                break Some(s);
            }
            if Instant::now() >= deadline {
                break None;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        match status {
            Some(s) if s.success() => {}
            Some(s) => failed.push(format!("{} ({s})", p.name)),
            None => {
                let _ = p.child.kill();
                let _ = p.child.wait();
                failed.push(format!("{} (killed after the grace period)", p.name));
            }
        }
    }
    if !failed.is_empty() {
        bail!("stages failed while stopping: {}", failed.join(", "));
    }
    Ok(())
}

fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

/// What [`write_latency`] produced.
#[derive(Debug)]
pub struct LatencyReport {
    /// The printed table.
    pub table: String,
    /// `latency.json`'s content.
    pub json: serde_json::Value,
}

/// Merges the stages' histograms (`<out>/latency/<name>.<metric>.hdr`,
/// sensing shards merged into `sensing`) and counters
/// (`<out>/stats/<name>.json`) into `<out>/latency.json` (per stage and
/// metric: count, p50, p90, p99, p99.9, max in microseconds) and one
/// HdrHistogram interval log per stage (`<out>/latency/<stage>.hlog`, the
/// standard format of [`crate::hlog`]: one interval per metric over
/// `window`, tagged with the metric name). The table ends with one line per
/// deployment knob a process refused.
pub fn write_latency(
    out: &Path,
    clock: stage_runtime::Clock,
    window: crate::hlog::RunWindow,
) -> Result<LatencyReport> {
    use hdrhistogram::Histogram;
    use stage_runtime::latency::{Metric, new_histogram, read_histogram};
    use std::collections::BTreeMap;

    let dir = out.join("latency");
    let mut merged: BTreeMap<(usize, String), Histogram<u64>> = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(stem) = name.strip_suffix(".hdr") else {
            continue;
        };
        let Some((proc_name, metric)) = stem.split_once('.') else {
            continue;
        };
        let stage = proc_name.split('-').next().unwrap_or(proc_name).to_string();
        let order = ["world", "sensing", "channel", "fusion", "eval"]
            .iter()
            .position(|s| *s == stage)
            .unwrap_or(9);
        let h = read_histogram(&path)?;
        let key = (order, format!("{stage}.{metric}"));
        let slot = merged.entry(key).or_insert_with(new_histogram);
        slot.add(&h)
            .map_err(|e| anyhow!("merging {}: {e}", path.display()))?;
    }
    let us = |v: u64| v as f64 / 1000.0;
    let mut stages = serde_json::Map::new();
    let mut table = format!(
        "latency ({} clock), microseconds\n{:<24} {:>7} {:>10} {:>10} {:>10} {:>10} {:>10}\n",
        clock.name(),
        "stage.metric",
        "count",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max"
    );
    let mut logs: BTreeMap<String, Vec<(String, Histogram<u64>)>> = BTreeMap::new();
    for ((_, key), h) in &merged {
        let (stage, metric) = key.split_once('.').unwrap_or((key, ""));
        let q = |p: f64| us(h.value_at_quantile(p));
        let entry = serde_json::json!({
            "count": h.len(),
            "p50_us": q(0.5),
            "p90_us": q(0.9),
            "p99_us": q(0.99),
            "p99_9_us": q(0.999),
            "max_us": us(h.max()),
        });
        stages
            .entry(stage.to_string())
            .or_insert_with(|| serde_json::json!({}))
            .as_object_mut()
            .map(|o| o.insert(metric.to_string(), entry));
        table.push_str(&format!(
            "{:<24} {:>7} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1}\n",
            key,
            h.len(),
            q(0.5),
            q(0.9),
            q(0.99),
            q(0.999),
            us(h.max())
        ));
        logs.entry(stage.to_string())
            .or_default()
            .push((metric.to_string(), h.clone()));
    }
    for (stage, hs) in &logs {
        let comment = format!(
            "v2xfuse {stage} latency, nanoseconds, {} clock",
            clock.name()
        );
        let buf = crate::hlog::interval_log(&comment, window, hs)
            .with_context(|| format!("writing {stage}.hlog"))?;
        let p = dir.join(format!("{stage}.hlog"));
        std::fs::write(&p, &buf).with_context(|| format!("writing {}", p.display()))?;
    }
    // Counters per process.
    let mut counters = serde_json::Map::new();
    let sdir = out.join("stats");
    if let Ok(entries) = std::fs::read_dir(&sdir) {
        let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            let text = std::fs::read_to_string(&p)?;
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            let name = p
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("?")
                .to_string();
            let mut c = v.clone();
            if let Some(o) = c.as_object_mut() {
                o.remove("inputs");
            }
            table.push_str(&format!(
                "{name}: ticks {} incomplete {} deadline_misses {} late {} rejected {} gaps {}\n",
                v["ticks"],
                v["incomplete_ticks"],
                v["deadline_misses"],
                v["late_inputs"],
                v["rejected"],
                v["gaps"]
            ));
            if let Some(knobs) = v["deployment"]["knobs"].as_array() {
                for k in knobs.iter().filter(|k| k["applied"] == false) {
                    table.push_str(&format!(
                        "warning: {name}: deployment knob {} = {} refused: {}\n",
                        k["knob"].as_str().unwrap_or("?"),
                        k["requested"].as_str().unwrap_or("?"),
                        k["detail"].as_str().unwrap_or("?")
                    ));
                }
            }
            counters.insert(name, c);
        }
    }
    let _ = Metric::ALL;
    let json = serde_json::json!({
        "clock": clock.name(),
        "unit": "microseconds",
        "stages": stages,
        "processes": counters,
    });
    let p = out.join("latency.json");
    v2x_common::atomic::write_atomic(&p, serde_json::to_string_pretty(&json)?.as_bytes())
        .with_context(|| format!("writing {}", p.display()))?;
    Ok(LatencyReport { table, json })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hlog::tests::read_log;
    use crate::hlog::{LEGEND, RunWindow};
    use stage_runtime::latency::{LatencyRecorder, Metric};
    use std::collections::BTreeMap;
    use std::time::SystemTime;

    /// Deterministic pseudo-random latencies, ns (1 us .. 50 ms).
    fn values(seed: u64, n: usize) -> Vec<u64> {
        let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                1_000 + (x >> 33) % 50_000_000
            })
            .collect()
    }

    #[test]
    fn interval_logs_of_write_latency_decode_to_the_counts_written() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path();
        let lat = out.join("latency");
        // Histograms written by the stages' own writer; two sensing shards
        // merged into one `sensing` log.
        let procs = ["world", "sensing-0", "sensing-1", "fusion", "eval"];
        let mut expected: BTreeMap<(String, String), hdrhistogram::Histogram<u64>> =
            BTreeMap::new();
        for (i, p) in procs.iter().enumerate() {
            let mut r = LatencyRecorder::default();
            for (j, m) in Metric::ALL.iter().enumerate() {
                if *m == Metric::EndToEnd && *p != "eval" {
                    continue;
                }
                for (tick, v) in values((i * 10 + j) as u64, 300 + 7 * i).iter().enumerate() {
                    r.record(*m, tick as u64, 1_000_000, 1_000_000 + v);
                }
                let stage = p.split('-').next().unwrap().to_string();
                expected
                    .entry((stage, m.name().to_string()))
                    .or_insert_with(stage_runtime::latency::new_histogram)
                    .add(r.get(*m))
                    .unwrap();
            }
            r.write(&lat, p).unwrap();
        }
        std::fs::create_dir_all(out.join("stats")).unwrap();
        let mut stats = stage_runtime::StageStats {
            name: "world".into(),
            ..Default::default()
        };
        stats
            .deployment
            .knobs
            .push(stage_runtime::deploy::KnobReport {
                knob: "sched_fifo_priority".into(),
                requested: "80".into(),
                applied: false,
                detail: "sched_setscheduler: InsufficientPermissions".into(),
            });
        std::fs::write(
            out.join("stats/world.json"),
            serde_json::to_string(&stats).unwrap(),
        )
        .unwrap();
        let window = RunWindow {
            start: SystemTime::now(),
            length: Duration::from_millis(31_250),
        };
        let report = write_latency(out, stage_runtime::Clock::Realtime, window).unwrap();
        assert!(report.table.contains("world.since_tick"));
        assert!(
            report.table.contains(
                "warning: world: deployment knob sched_fifo_priority = 80 refused: sched_setscheduler: InsufficientPermissions"
            ),
            "{}",
            report.table
        );
        let start_s = window
            .start
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        let mut seen = 0;
        for stage in ["world", "sensing", "fusion", "eval"] {
            let bytes = std::fs::read(lat.join(format!("{stage}.hlog"))).unwrap();
            let text = String::from_utf8(bytes.clone()).unwrap();
            assert!(text.contains("#[StartTime: "), "{stage}");
            assert!(text.contains("#[BaseTime: "), "{stage}");
            assert!(text.contains(LEGEND), "{stage}");
            // The legend follows the headers and precedes every interval.
            let legend_at = text.find(LEGEND).unwrap();
            assert!(legend_at > text.find("#[BaseTime: ").unwrap());
            assert!(legend_at < text.find("Tag=").unwrap());
            let (st, bt, intervals) = read_log(&bytes);
            let st = st.expect("StartTime parsed").as_secs_f64();
            assert!((st - start_s).abs() < 0.001, "{st} vs {start_s}");
            assert_eq!(bt.map(|b| b.as_secs_f64()), Some(st));
            let want: Vec<_> = expected.iter().filter(|((s, _), _)| s == stage).collect();
            assert_eq!(intervals.len(), want.len(), "{stage}");
            for (tag, max_ms, length, h) in &intervals {
                let e = &expected[&(stage.to_string(), tag.clone())];
                assert_eq!(h.len(), e.len(), "{stage}.{tag}");
                assert_eq!(h.max(), e.max(), "{stage}.{tag}");
                assert_eq!(h.min(), e.min(), "{stage}.{tag}");
                for q in [0.0, 0.25, 0.5, 0.9, 0.99, 0.999, 1.0] {
                    assert_eq!(
                        h.value_at_quantile(q),
                        e.value_at_quantile(q),
                        "{stage}.{tag} q{q}"
                    );
                }
                // Every recorded value, bucket by bucket.
                let a: Vec<(u64, u64)> = h
                    .iter_recorded()
                    .map(|v| (v.value_iterated_to(), v.count_at_value()))
                    .collect();
                let b: Vec<(u64, u64)> = e
                    .iter_recorded()
                    .map(|v| (v.value_iterated_to(), v.count_at_value()))
                    .collect();
                assert_eq!(a, b, "{stage}.{tag}");
                // Interval_Max in ms (ratio 1e6, 3 decimals).
                assert!(
                    (max_ms - e.max() as f64 / 1e6).abs() < 0.0006,
                    "{stage}.{tag}"
                );
                assert_eq!(*length, Duration::from_millis(31_250));
                seen += 1;
            }
        }
        // Every metric but end_to_end per stage, end_to_end for eval too.
        let per_stage = Metric::ALL.len() - 1;
        assert_eq!(seen, 4 * per_stage + 1);
    }
}
