//! [`StageRuntime`]: the harness around one stage process's step.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use ipc_types::{
    DONE_DEADLINE_MISSED, DONE_INCOMPLETE, DONE_READY, FrameHeader, MAX_DONE_COUNTS, SourceKind,
    Stage, TICK_NS, TickDone,
};
use serde::{Deserialize, Serialize};
use transport::{
    Endpoint, Message, Publisher, Subscriber, WakeListener, WakeNotifier, now_ns, wake_limits,
};

use crate::args::{Clock, FaultKind, StageArgs};
use crate::config::FullConfig;
use crate::inbox::{DoneInbox, Input};
use crate::latency::{LatencyRecorder, Metric};
use crate::topics::Topics;

/// Counters of one input topic.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InputStats {
    /// Service name.
    pub service: String,
    /// Samples taken (valid or not).
    pub received: u64,
    /// Samples rejected by validation.
    pub rejected: u64,
    /// Sequence gaps (lost or overwritten samples).
    pub gaps: u64,
    /// The last rejection, as text.
    pub last_rejection: Option<String>,
}

impl InputStats {
    /// From a subscriber's counters.
    pub fn of<T: Message>(sub: &Subscriber<T>) -> InputStats {
        let s = sub.stats();
        InputStats {
            service: sub.service().to_string(),
            received: s.received,
            rejected: s.rejected,
            gaps: s.gaps,
            last_rejection: s.last_rejection.as_ref().map(|e| e.to_string()),
        }
    }
}

/// What a stage process reports at its end (`<out>/stats/<name>.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StageStats {
    /// Stage name.
    pub stage: String,
    /// Process name (`sensing-1` for shard 1).
    pub name: String,
    /// Clock mode.
    pub clock: String,
    /// Ticks finished.
    pub ticks: u64,
    /// Ticks worked on with inputs missing (real-time deadline passed).
    pub incomplete_ticks: u64,
    /// Ticks whose completion marker was published after the deadline.
    pub deadline_misses: u64,
    /// Inputs that arrived after their tick was finished (dropped, or kept
    /// for the next tick where the stage uses late inputs).
    pub late_inputs: u64,
    /// Late inputs used at a later tick (fusion with `late_policy =
    /// predict` and `temporal = timestamp`: predicted to that tick).
    #[serde(default)]
    pub late_used: u64,
    /// Messages rejected at the boundary over all inputs.
    pub rejected: u64,
    /// Sequence gaps over all inputs.
    pub gaps: u64,
    /// Per input topic.
    pub inputs: Vec<InputStats>,
    /// Heap allocations (and reallocations) of the whole process from the
    /// end of tick [`ALLOC_WARMUP_TICKS`] to the end of its last tick, the
    /// steady state, outside iceoryx2's loan call: none (tested).
    #[serde(default)]
    pub steady_allocations: u64,
    /// Allocations inside iceoryx2's loan call in the same window (its one
    /// shared state per loaned sample, [`crate::alloc`]).
    #[serde(default)]
    pub steady_loan_allocations: u64,
    /// Samples loaned in the same window (one per published message).
    #[serde(default)]
    pub steady_loans: u64,
    /// Ticks finished in that window.
    #[serde(default)]
    pub steady_ticks: u64,
    /// True if the process counts its allocations (the stage binaries
    /// install [`crate::alloc::CountingAllocator`]); false: the two fields
    /// above say nothing.
    #[serde(default)]
    pub allocations_counted: bool,
    /// Wake-ups of a consumer that could not be sent (its listener gone or
    /// full); the consumer still finds the data at its next wake-up or
    /// deadline.
    #[serde(default)]
    pub wake_failures: u64,
    /// Deployment knobs requested for this process, each applied or
    /// refused (`crate::deploy`).
    #[serde(default)]
    pub deployment: crate::deploy::Deployment,
}

/// Ticks after which a stage is in its steady state for the allocation
/// count (the sensing warm-up is 10 ticks; every buffer has reached its
/// size by then).
pub const ALLOC_WARMUP_TICKS: u64 = 20;

/// The harness of one stage process.
pub struct StageRuntime {
    /// The arguments.
    pub args: StageArgs,
    /// The full configuration.
    pub cfg: FullConfig,
    /// Topic names of the run.
    pub topics: Topics,
    /// This process's iceoryx2 node.
    pub ep: Endpoint,
    /// The stage.
    pub stage: Stage,
    /// Shard index (sensing), else 0.
    pub shard: u32,
    /// Counters.
    pub stats: StageStats,
    /// Histograms.
    pub latency: LatencyRecorder,
    /// Deadline budget after a tick's scheduled time (real-time), ns.
    pub deadline_ns: u64,
    wake: WakeListener,
    consumers: Vec<WakeNotifier>,
    control: DoneInbox,
    done: Option<Publisher<TickDone>>,
    stop: bool,
    alloc_base: Option<[u64; 3]>,
}

impl core::fmt::Debug for StageRuntime {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StageRuntime")
            .field("stage", &self.stage)
            .field("shard", &self.shard)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl StageRuntime {
    /// Reads the configuration, opens the node `<stage>[-<shard>]` (with
    /// SIGTERM/SIGINT as stop requests), its wake-up listener, a wake-up
    /// notifier per consuming process, the stop topic and (except for the
    /// world) the stage's completion topic.
    pub fn start(stage: Stage, args: StageArgs) -> Result<StageRuntime> {
        tie_to_launcher()?;
        let deployment = crate::deploy::apply_args(&args);
        if let Some(f) = args.fault
            && stage == Stage::World
        {
            bail!(
                "--fault {}@{}: the world stage cannot inject faults (it publishes no completion marker and is the run's clock); put the fault on sensing, channel, fusion or eval",
                f.kind.name(),
                f.tick
            );
        }
        if args.fault.is_some_and(|f| f.kind == FaultKind::Lag) && stage != Stage::Channel {
            bail!(
                "--fault lag@T: only the channel stage delays its output (CPMs), not {}",
                stage.name()
            );
        }
        let cfg = FullConfig::read(&args.config)?;
        let run = args.run_config()?;
        let (shard, _) = if stage == Stage::Sensing {
            args.shard()?
        } else {
            (0, 1)
        };
        let name = if stage == Stage::Sensing {
            format!("sensing-{shard}")
        } else {
            stage.name().to_string()
        };
        let ep =
            Endpoint::new_handling_termination(&run, &name).context("opening the transport")?;
        let topics = Topics::new(&run.prefix);
        let control = DoneInbox::open(&ep, &topics.control())?;
        let done = if stage == Stage::World {
            None
        } else {
            let n = topics.done(stage, shard);
            Some(crate::topics::open::<TickDone>(&ep, &n)?.publisher(Some(stage))?)
        };
        let wake = ep.wake(&topics.wake(&name), &wake_limits())?.listener()?;
        let mut consumers = Vec::new();
        for c in crate::topics::consumers(stage, args.shards) {
            consumers.push(ep.wake(&topics.wake(&c), &wake_limits())?.notifier()?);
        }
        let stats = StageStats {
            stage: stage.name().into(),
            name,
            clock: args.clock.name().into(),
            allocations_counted: crate::alloc::counting(),
            deployment,
            ..Default::default()
        };
        Ok(StageRuntime {
            args,
            cfg,
            topics,
            ep,
            stage,
            shard,
            stats,
            latency: LatencyRecorder::default(),
            deadline_ns: TICK_NS,
            wake,
            consumers,
            control,
            done,
            stop: false,
            alloc_base: None,
        })
    }

    /// The clock mode.
    pub fn clock(&self) -> Clock {
        self.args.clock
    }

    /// The process name (`sensing-1`, `fusion`, ...).
    pub fn name(&self) -> &str {
        &self.stats.name
    }

    /// True once a stop was requested (launcher or SIGTERM/SIGINT).
    pub fn stopping(&self) -> bool {
        self.stop
    }

    /// Signals readiness: every port is open.
    pub fn ready(&mut self) -> Result<()> {
        let (stage, shard) = (self.stage, self.shard);
        if let Some(p) = &mut self.done {
            p.publish_with(|m| {
                m.header = FrameHeader::new(SourceKind::Eval, 0, 0, 0.0);
                m.stage = stage as u32;
                m.shard = shard;
                m.flags = DONE_READY;
                m.ego_id = u32::MAX;
            })?;
        }
        Ok(())
    }

    /// The deadline to wait for inputs of a tick scheduled at
    /// `scheduled_ns` (0 = unknown or lockstep): real time, the tick's
    /// deadline; else half a second from now (then the caller checks for a
    /// stop request and waits again).
    pub fn wait_deadline(&self, scheduled_ns: u64) -> u64 {
        if self.args.clock == Clock::Realtime && scheduled_ns > 0 {
            scheduled_ns + self.deadline_ns
        } else {
            now_ns() + 500_000_000
        }
    }

    /// True if the real-time deadline of a tick scheduled at `scheduled_ns`
    /// has passed.
    pub fn past_deadline(&self, scheduled_ns: u64) -> bool {
        self.args.clock == Clock::Realtime
            && scheduled_ns > 0
            && now_ns() >= scheduled_ns + self.deadline_ns
    }

    /// Sleeps until a producer wakes this process (or the launcher's stop
    /// request does) or the deadline passes, then reads the stop topic and
    /// the termination flag. Returns false if the stage must stop. The
    /// caller then drains its inputs, markers first. Allocates nothing.
    pub fn wait(&mut self, deadline_ns: u64) -> Result<bool> {
        self.wake.wait_until(deadline_ns)?;
        if Endpoint::termination_requested() {
            self.stop = true;
        }
        self.control.drain(0)?;
        if self.control.stop {
            self.stop = true;
        }
        Ok(!self.stop)
    }

    /// Wakes every process that consumes this stage's outputs (after the
    /// data and the marker of a tick; [`StageRuntime::finish_tick`] does it,
    /// the world calls it after each frame).
    pub fn wake_consumers(&mut self) {
        for c in &self.consumers {
            if c.notify().is_err() {
                self.stats.wake_failures += 1;
            }
        }
    }

    /// Counts the process's allocations for the steady-state figure (see
    /// [`StageStats::steady_allocations`]); called at the end of every tick.
    pub fn count_allocations(&mut self, tick: u64) {
        let now = [
            crate::alloc::allocations(),
            crate::alloc::loan_allocations(),
            transport::loans(),
        ];
        match self.alloc_base {
            None if tick >= ALLOC_WARMUP_TICKS => self.alloc_base = Some(now),
            Some(base) => {
                self.stats.steady_allocations = now[0] - base[0];
                self.stats.steady_loan_allocations = now[1] - base[1];
                self.stats.steady_loans = now[2] - base[2];
                self.stats.steady_ticks += 1;
            }
            None => {}
        }
    }

    /// The injected fault of `--fault`, if it is due at `tick` (supervision
    /// tests; see docs/pipeline.md, "fault injection").
    fn inject_fault(
        &mut self,
        tick: u64,
        reference: &FrameHeader,
        kind: SourceKind,
        ego_id: u32,
    ) -> Result<()> {
        let Some(f) = self.args.fault.filter(|f| f.tick == tick) else {
            return Ok(());
        };
        let name = self.stats.name.clone();
        match f.kind {
            FaultKind::Crash => {
                eprintln!("{name}: injected fault: crash at tick {tick}");
                std::process::abort();
            }
            FaultKind::Hang => {
                // Deaf to the launcher's stop request (a hung stage), but
                // a termination signal (the launcher's death, see
                // `tie_to_launcher`) ends it through the normal exit path,
                // which drops its node.
                eprintln!("{name}: injected fault: hang at tick {tick}");
                loop {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                    if Endpoint::termination_requested() {
                        bail!("{name}: injected hang at tick {tick} ended by a termination signal");
                    }
                }
            }
            FaultKind::Garbage => {
                eprintln!("{name}: injected fault: garbage marker at tick {tick}");
                let (stage, shard) = (self.stage, self.shard);
                if let Some(p) = &mut self.done {
                    p.publish_with(|m| {
                        m.header = FrameHeader::new(kind, ego_id, tick, reference.sim_time_s);
                        m.header.version = ipc_types::PROTOCOL_VERSION + 1000;
                        m.stage = stage as u32;
                        m.shard = shard;
                        m.ego_id = ego_id;
                    })?;
                }
                Ok(())
            }
            // Carried out by the stage itself (the channel's CPM output).
            FaultKind::Lag => Ok(()),
        }
    }

    /// The tick from which `--fault lag@T` delays this stage's CPMs.
    pub fn lag_from(&self) -> Option<u64> {
        self.args
            .fault
            .filter(|f| f.kind == FaultKind::Lag)
            .map(|f| f.tick)
    }

    /// Publishes the completion marker of `tick` and records the latency
    /// of the tick. `reference` is a header of the tick carrying the
    /// scheduled time and the world's publish stamp (copied into the
    /// marker so downstream stages see them); `completed_ns` is when the
    /// last input of the tick arrived; `start_ns`/`end_ns` bracket the
    /// stage step; `published` the messages sent per output topic.
    #[allow(clippy::too_many_arguments)]
    pub fn finish_tick(
        &mut self,
        tick: u64,
        reference: &FrameHeader,
        kind: SourceKind,
        ego_id: u32,
        incomplete: bool,
        completed_ns: u64,
        start_ns: u64,
        end_ns: u64,
        published: &[u32],
    ) -> Result<()> {
        self.inject_fault(tick, reference, kind, ego_id)?;
        let scheduled = reference.scheduled_ns;
        let world_pub = reference.stamp(Stage::World).publish_ns;
        let (stage, shard) = (self.stage, self.shard);
        let late = self.stats.late_inputs.min(u64::from(u32::MAX)) as u32;
        let deadline_at = scheduled + self.deadline_ns;
        let realtime = self.args.clock == Clock::Realtime && scheduled > 0;
        let mut flags = 0;
        if incomplete {
            flags |= DONE_INCOMPLETE;
            self.stats.incomplete_ticks += 1;
        }
        if realtime && now_ns() > deadline_at {
            flags |= DONE_DEADLINE_MISSED;
        }
        let mut publish_ns = now_ns();
        if let Some(p) = &mut self.done {
            p.publish_with(|m| {
                m.header = FrameHeader::new(kind, ego_id, tick, reference.sim_time_s);
                m.header.run = reference.run;
                m.header.scheduled_ns = scheduled;
                *m.header.stamp_mut(Stage::World) = *reference.stamp(Stage::World);
                let st = m.header.stamp_mut(stage);
                st.receive_ns = completed_ns;
                st.start_ns = start_ns;
                st.end_ns = end_ns;
                m.stage = stage as u32;
                m.shard = shard;
                m.flags = flags;
                m.ego_id = ego_id;
                m.late_inputs = late;
                let n = published.len().min(MAX_DONE_COUNTS);
                m.published[..n].copy_from_slice(&published[..n]);
                m.count = n as u32;
            })?;
            publish_ns = now_ns();
        }
        self.wake_consumers();
        if realtime && publish_ns > deadline_at {
            self.stats.deadline_misses += 1;
        }
        self.stats.ticks += 1;
        self.latency
            .record(Metric::Processing, tick, start_ns, end_ns);
        self.latency
            .record(Metric::InputToOutput, tick, completed_ns, publish_ns);
        let reference_ns = if realtime { scheduled } else { world_pub };
        self.latency
            .record(Metric::SinceTick, tick, reference_ns, publish_ns);
        self.count_allocations(tick);
        Ok(())
    }

    /// The tick reference time of a header: scheduled time in real time,
    /// the world's publish time in lockstep.
    pub fn reference_ns(&self, h: &FrameHeader) -> u64 {
        if self.args.clock == Clock::Realtime && h.scheduled_ns > 0 {
            h.scheduled_ns
        } else {
            h.stamp(Stage::World).publish_ns
        }
    }

    /// Writes the counters (`<out>/stats/<name>.json`, with `inputs`) and
    /// the histograms (`<out>/latency/<name>.<metric>.hdr`, with the hop
    /// latency of every input merged into `hop`).
    pub fn write_reports(&mut self, sources: &[&dyn Input]) -> Result<PathBuf> {
        let inputs: Vec<InputStats> = sources.iter().map(|s| s.stats()).collect();
        for s in sources {
            self.latency.add(Metric::Hop, s.hop())?;
        }
        self.stats.rejected = inputs.iter().map(|i| i.rejected).sum();
        self.stats.gaps = inputs.iter().map(|i| i.gaps).sum();
        self.stats.inputs = inputs;
        let dir = self.args.out.join("stats");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let p = dir.join(format!("{}.json", self.stats.name));
        let text = serde_json::to_string_pretty(&self.stats)?;
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
        self.latency
            .write(&self.args.out.join("latency"), &self.stats.name.clone())?;
        Ok(p)
    }
}

/// Stamps an output header: copies the tick's scheduled time and the
/// world's stamps from `reference` (so every downstream stage can compute
/// latency against the tick) and writes `stage`'s receive/start/end (the
/// publisher writes `publish_ns`).
pub fn stamp(
    out: &mut FrameHeader,
    reference: &FrameHeader,
    stage: Stage,
    receive_ns: u64,
    start_ns: u64,
    end_ns: u64,
) {
    out.scheduled_ns = reference.scheduled_ns;
    out.run = reference.run;
    *out.stamp_mut(Stage::World) = *reference.stamp(Stage::World);
    let s = out.stamp_mut(stage);
    s.receive_ns = receive_ns;
    s.start_ns = start_ns;
    s.end_ns = end_ns;
}

/// Publishes `msg` (computed in the stage's own buffer) with one copy of
/// its used part into the loan ([`Message::copy_used_from`]: header and
/// counted entries), then [`stamp`]s it with `times` = receive, start, end.
pub fn publish_used<T: Message>(
    publisher: &mut Publisher<T>,
    msg: &T,
    reference: &FrameHeader,
    stage: Stage,
    times: [u64; 3],
) -> Result<()> {
    publisher.publish_with(|m| {
        m.copy_used_from(msg);
        stamp(
            m.header_mut(),
            reference,
            stage,
            times[0],
            times[1],
            times[2],
        );
    })?;
    Ok(())
}

/// Environment variable carrying the launcher's process id to its stages
/// (see [`tie_to_launcher`]).
pub const ENV_LAUNCHER_PID: &str = "V2XFUSE_LAUNCHER_PID";

/// The launcher's pid if this process was started by one
/// ([`ENV_LAUNCHER_PID`]).
fn launcher_pid() -> Option<i32> {
    std::env::var(ENV_LAUNCHER_PID).ok()?.parse().ok()
}

/// True if this process was started by a launcher that is gone (its
/// parent is no longer the launcher).
fn orphaned() -> bool {
    launcher_pid().is_some_and(|pid| {
        rustix::process::getppid().map(|p| p.as_raw_nonzero().get()) != Some(pid)
    })
}

/// Ties a stage process started by the launcher ([`ENV_LAUNCHER_PID`]
/// set) to it: the kernel sends SIGTERM to the stage when the launcher
/// dies, even of SIGKILL (`PR_SET_PDEATHSIG`), which the stage treats as a
/// stop request; the launcher's death before this call is detected by the
/// parent check. A stage started by hand is not tied to anything.
pub fn tie_to_launcher() -> Result<()> {
    let Some(pid) = launcher_pid() else {
        return Ok(());
    };
    rustix::process::set_parent_process_death_signal(Some(rustix::process::Signal::TERM))
        .context("setting the parent-death signal (PR_SET_PDEATHSIG)")?;
    if orphaned() {
        bail!("the launcher (pid {pid}) that started this stage is gone");
    }
    Ok(())
}

/// The exit code of a stage process: success, or the error chain on stderr
/// (the launcher redirects it to the stage's log file) and failure. A stage
/// whose launcher is gone (killed, see [`tie_to_launcher`]) then removes the
/// run's files if it is the last process of the run: nobody else will.
pub fn exit(result: Result<()>) -> std::process::ExitCode {
    if orphaned()
        && let Ok(run) = transport::RunConfig::from_env()
    {
        match transport::remove_run(&run) {
            Ok(_) => eprintln!(
                "launcher gone: this was the run's last process; removed the run's files ({})",
                run.prefix
            ),
            Err(_) => eprintln!("launcher gone: other processes of the run remain"),
        }
    }
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            std::process::ExitCode::FAILURE
        }
    }
}
