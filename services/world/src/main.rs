//! `v2xfuse-world`: the world stage process (MODEL.md §1, §8). Publishes one
//! ground-truth frame per tick on `ground_truth`: in lockstep once the eval
//! stage has finished the previous tick (`done/eval`), in real time at 10 Hz
//! on absolute `CLOCK_MONOTONIC` deadlines (tick k at t0 + k x 100 ms,
//! stamped in `header.scheduled_ns`). In real time it waits in its waiter
//! (a stop request wakes it) until `COARSE_GUARD_NS` before the tick, then
//! sleeps precisely (`clock_nanosleep(TIMER_ABSTIME)`, 1 ns timer slack,
//! `--spin-us` of final spin; `stage_runtime::clock`). See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use ipc_types::{GroundTruthFrame, Stage, TICK_NS};
use stage_runtime::clock::{self, COARSE_GUARD_NS, DEFAULT_SPIN_NS, WaitPlan};
use stage_runtime::deploy::KnobReport;
use stage_runtime::latency::Metric;
use stage_runtime::{Clock, DoneInbox, InputStats, StageArgs, StageRuntime, topics};
use transport::now_ns;

/// The world stage process.
#[derive(Parser, Debug)]
#[command(name = "v2xfuse-world", version, about = "v2xfuse world stage process")]
struct Args {
    #[command(flatten)]
    common: StageArgs,
    /// Real time: spin on the clock for this long at the end of each
    /// precise sleep, microseconds (0: `clock_nanosleep` alone).
    #[arg(long, default_value_t = DEFAULT_SPIN_NS / 1000,
          value_parser = clap::value_parser!(u64).range(0..=clock::MAX_SPIN_NS / 1000))]
    spin_us: u64,
}

fn main() -> ExitCode {
    stage_runtime::stage::exit(run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::World, args.common)?;
    let wcfg: world::WorldConfig = rt.cfg.section("world")?;
    let seed = rt.cfg.seed()?;
    let mut world = world::World::new(&wcfg, seed).context("building the world")?;
    let mut gt_pub = topics::open::<GroundTruthFrame>(&rt.ep, &rt.topics.ground_truth())?
        .publisher(Some(Stage::World))?;
    let mut eval_done = DoneInbox::open(&rt.ep, &rt.topics.done(Stage::Eval, 0))?;
    let realtime = rt.clock() == Clock::Realtime;
    let spin_ns = args.spin_us * 1000;
    if realtime {
        // The kernel adds the timer slack (default 50 us) to every sleep.
        // A SCHED_FIFO thread has no slack at all (the kernel reports 0).
        let k = match clock::set_timer_slack_ns(1) {
            Ok((before, after)) => KnobReport {
                knob: "timer_slack_ns".into(),
                requested: "1".into(),
                applied: after <= 1,
                detail: format!("PR_SET_TIMERSLACK: was {before} ns, now {after} ns"),
            },
            Err(e) => KnobReport {
                knob: "timer_slack_ns".into(),
                requested: "1".into(),
                applied: false,
                detail: format!("PR_SET_TIMERSLACK: {e}"),
            },
        };
        rt.stats.deployment.push(k);
        eprintln!(
            "world: precise sleep: clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME), waiter until {} us before each tick, final spin {} us",
            COARSE_GUARD_NS / 1000,
            spin_ns / 1000
        );
    }
    let cpu_start = clock::process_cpu_ns();
    // How late each precise sleep woke (ns), and how often the waiter
    // itself overshot the tick (its millisecond timeout past the guard).
    let mut wake_late = stage_runtime::latency::new_histogram();
    let mut coarse_overshoots = 0u64;
    let mut publish_cost = stage_runtime::latency::new_histogram();
    // CPU time spent waiting for ticks: in the waiter, in the precise sleep.
    let (mut cpu_coarse, mut cpu_precise) = (0u64, 0u64);
    // Real time: the first tick is scheduled one period after start-up.
    let t0 = now_ns() + TICK_NS;
    let mut index = 0u64;
    'ticks: loop {
        let start = now_ns();
        let mut woke = 0;
        let Some(mut gt) = world.next_frame() else {
            break;
        };
        let end = now_ns();
        let tick = gt.header.tick;
        gt.header.run = rt.args.run;
        if realtime {
            let scheduled = t0 + index * TICK_NS;
            // In the waiter (millisecond-granular, but a stop request
            // wakes it) until shortly before the tick, then precisely.
            let c0 = clock::thread_cpu_ns();
            while let WaitPlan::Coarse(until) =
                clock::precise_wait_plan(now_ns(), scheduled, COARSE_GUARD_NS)
            {
                if !rt.wait(&[], until)? {
                    break 'ticks;
                }
            }
            if now_ns() > scheduled {
                coarse_overshoots += 1;
            }
            let c1 = clock::thread_cpu_ns();
            wake_late.saturating_record(clock::sleep_until_ns(scheduled, spin_ns).max(1));
            woke = now_ns();
            cpu_precise += clock::thread_cpu_ns() - c1;
            cpu_coarse += c1 - c0;
            gt.header.scheduled_ns = scheduled;
        }
        let s = gt.header.stamp_mut(Stage::World);
        s.start_ns = start;
        s.end_ns = end;
        gt_pub.publish_copy(&gt)?;
        let published = now_ns();
        rt.latency.record(Metric::Processing, tick, start, end);
        if realtime {
            publish_cost.saturating_record(published.saturating_sub(woke).max(1));
            rt.latency
                .record(Metric::SinceTick, tick, gt.header.scheduled_ns, published);
            if published > gt.header.scheduled_ns + rt.deadline_ns {
                rt.stats.deadline_misses += 1;
            }
        }
        rt.stats.ticks += 1;
        index += 1;
        if !realtime {
            // Lockstep: tick k+1 once every stage has finished tick k (the
            // eval stage is last: it needs every other stage's output).
            loop {
                eval_done.drain(0)?;
                if eval_done.get(tick).is_some() {
                    eval_done.consume(tick);
                    break;
                }
                let deadline = rt.wait_deadline(0);
                if !rt.wait(&[eval_done.waitable()], deadline)? {
                    break 'ticks;
                }
            }
        } else {
            eval_done.drain(0)?;
        }
    }
    while !rt.stopping() {
        let deadline = rt.wait_deadline(0);
        rt.wait(&[eval_done.waitable()], deadline)?;
        eval_done.drain(u64::MAX)?;
    }
    if realtime {
        let cpu_ns = clock::process_cpu_ns() - cpu_start;
        let per_tick = |ns: u64| ns as f64 / 1e3 / rt.stats.ticks.max(1) as f64;
        eprintln!(
            "world: CPU time over {} ticks: {:.1} ms ({:.1} us per tick, user + system), of which waiting in the waiter {:.1} us and in the precise sleep {:.1} us per tick (spin {} us)",
            rt.stats.ticks,
            cpu_ns as f64 / 1e6,
            per_tick(cpu_ns),
            per_tick(cpu_coarse),
            per_tick(cpu_precise),
            spin_ns / 1000
        );
        let q = |p: f64| wake_late.value_at_quantile(p) as f64 / 1e3;
        eprintln!(
            "world: precise sleep woke late by p50 {:.1} / p90 {:.1} / p99 {:.1} / max {:.1} us; waiter past the tick {} times",
            q(0.5),
            q(0.9),
            q(0.99),
            wake_late.max() as f64 / 1e3,
            coarse_overshoots
        );
        let q = |p: f64| publish_cost.value_at_quantile(p) as f64 / 1e3;
        eprintln!(
            "world: wake-up to published (stamping, publish_copy) p50 {:.1} / p90 {:.1} / p99 {:.1} / max {:.1} us",
            q(0.5),
            q(0.9),
            q(0.99),
            publish_cost.max() as f64 / 1e3
        );
    }
    rt.write_reports(vec![InputStats::of(eval_done.subscriber())])?;
    Ok(())
}
