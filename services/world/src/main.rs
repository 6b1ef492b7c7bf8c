//! `v2xfuse-world`: the world stage process (docs/model.md §1, §8). Publishes one
//! ground-truth frame per tick on `ground_truth`: in lockstep once the eval
//! stage has finished the previous tick (`done/eval`), in real time at 10 Hz
//! on absolute `CLOCK_MONOTONIC` deadlines (tick k at t0 + k x 100 ms,
//! stamped in `header.scheduled_ns`). In real time it waits in its waiter
//! (a stop request wakes it) until `COARSE_GUARD_NS` before the tick, then
//! sleeps precisely (`clock_nanosleep(TIMER_ABSTIME)`, 1 ns timer slack,
//! `--spin-us` of final spin; `stage_runtime::clock`). See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::{Context, Result};
use ipc_types::{GroundTruthFrame, Stage, TICK_NS};
use stage_runtime::clock::{self, DEFAULT_SPIN_NS};
use stage_runtime::latency::Metric;
use stage_runtime::{Clock, DoneInbox, StageArgs, StageRuntime, topics};
use transport::now_ns;

/// The world process's own arguments.
#[derive(clap::Args, Debug)]
struct WorldArgs {
    /// Real time: spin on the clock for this long at the end of each
    /// precise sleep, microseconds (0: `clock_nanosleep` alone).
    #[arg(long, default_value_t = DEFAULT_SPIN_NS / 1000,
          value_parser = clap::value_parser!(u64).range(0..=clock::MAX_SPIN_NS / 1000))]
    spin_us: u64,
}

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_runtime::stage_main("v2xfuse-world", "v2xfuse world stage process", run)
}

fn run(common: StageArgs, args: WorldArgs) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::World, common)?;
    let wcfg: world::WorldConfig = rt.cfg.section("world")?;
    let seed = rt.cfg.seed()?;
    let mut world = world::World::new(&wcfg, seed).context("building the world")?;
    // Quiet: the frame's consumers are woken by `wake_consumers` below.
    let mut gt_pub = topics::open::<GroundTruthFrame>(&rt.ep, &rt.topics.ground_truth())?
        .quiet_publisher(Some(Stage::World))?;
    let mut eval_done = DoneInbox::open(&rt.ep, &rt.topics.done(Stage::Eval, 0))?;
    let realtime = rt.clock() == Clock::Realtime;
    let mut sleeper = clock::TickSleeper::new(args.spin_us * 1000);
    if realtime {
        // The kernel adds the timer slack (default 50 us) to every sleep.
        rt.stats.deployment.push(clock::timer_slack_1ns());
        eprintln!(
            "world: precise sleep: clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME), waiter until {} us before each tick, final spin {} us",
            sleeper.guard_ns / 1000,
            sleeper.spin_ns / 1000
        );
    }
    // Real time: the first tick is scheduled one period after start-up.
    let t0 = now_ns() + TICK_NS;
    let mut index = 0u64;
    'ticks: loop {
        let start = now_ns();
        // The frame is written in place into its loan, ahead of its
        // scheduled time in real time.
        let mut gt = gt_pub.loan()?;
        if !world.next_frame_into(&mut gt) {
            break;
        }
        let end = now_ns();
        let tick = gt.header.tick;
        gt.header.run = rt.args.run;
        if realtime {
            let scheduled = t0 + index * TICK_NS;
            // On the wake-up listener (a stop request wakes it, and so do
            // eval's markers, which are read as they come) until shortly
            // before the tick, then precisely.
            let waiter = |until| -> Result<bool> {
                let go_on = rt.wait(until)?;
                eval_done.drain(0)?;
                eval_done.consume(u64::MAX);
                Ok(go_on)
            };
            if !sleeper.sleep_until(scheduled, waiter)? {
                break 'ticks;
            }
            gt.header.scheduled_ns = scheduled;
        }
        let s = gt.header.stamp_mut(Stage::World);
        s.start_ns = start;
        s.end_ns = end;
        let scheduled_ns = gt.header.scheduled_ns;
        gt.send()?;
        rt.wake_consumers();
        let published = now_ns();
        rt.latency.record(Metric::Processing, tick, start, end);
        if realtime {
            sleeper.published(published);
            rt.latency
                .record(Metric::SinceTick, tick, scheduled_ns, published);
            if published > scheduled_ns + rt.deadline_ns {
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
                if !rt.wait(deadline)? {
                    break 'ticks;
                }
            }
        } else {
            // Real time: the markers only count (late inputs); release them.
            eval_done.drain(0)?;
            eval_done.consume(u64::MAX);
        }
    }
    while !rt.stopping() {
        let deadline = rt.wait_deadline(0);
        rt.wait(deadline)?;
        eval_done.drain(u64::MAX)?;
    }
    if realtime {
        for line in sleeper.report(rt.stats.ticks) {
            eprintln!("world: {line}");
        }
    }
    rt.write_reports(&[&eval_done])?;
    Ok(())
}
