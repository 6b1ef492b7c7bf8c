//! Precise absolute sleeps on `CLOCK_MONOTONIC`, for the real-time clock
//! (docs/pipeline.md, "Clocks").
//!
//! An iceoryx2 WaitSet sleeps in `epoll_wait`, whose timeout has
//! millisecond granularity: a tick published after a WaitSet timeout comes
//! 1-2 ms late. [`sleep_until_ns`] instead sleeps with
//! `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` (an absolute deadline,
//! so a wake-up never accumulates error), optionally until
//! `spin_ns` before the deadline and then spins on the clock for the rest.
//! The kernel adds the thread's *timer slack* (default 50 us) to every
//! such sleep; [`set_timer_slack_ns`] sets it to 1 ns.
//!
//! A stage that must stay responsive to stop requests sleeps in its
//! waiter until [`COARSE_GUARD_NS`] before the deadline and only then
//! here ([`precise_wait_plan`]).

use std::num::NonZeroU64;

use rustix::thread::{ClockId, clock_nanosleep_absolute};
use rustix::time::Timespec;
use transport::now_ns;

/// Default final spin of [`sleep_until_ns`], ns. Measured on the 2-core
/// development machine (docs/pipeline.md, "Clocks"): with a 1 ns timer
/// slack `clock_nanosleep` alone wakes about 60-80 us late at p50 on this
/// (virtualised) machine; a 50 us spin removes most of that for 0.05 % of
/// a core at 10 Hz.
pub const DEFAULT_SPIN_NS: u64 = 50_000;

/// Longest spin accepted (the spin burns a core; a longer one is a
/// configuration mistake).
pub const MAX_SPIN_NS: u64 = 1_000_000;

/// How long before a deadline a stage leaves its (millisecond-granular)
/// waiter for [`sleep_until_ns`]. The WaitSet's timeout overshoots by up
/// to about 1.3 ms on an idle machine, so 3 ms leaves a margin; a stop
/// request arriving in this window waits at most this long.
pub const COARSE_GUARD_NS: u64 = 3_000_000;

/// Sets this thread's timer slack (`PR_SET_TIMERSLACK`) to `ns`
/// nanoseconds (inherited by threads created afterwards) and returns
/// `(previous, now)` as read back with `PR_GET_TIMERSLACK`.
pub fn set_timer_slack_ns(ns: u64) -> Result<(u64, u64), rustix::io::Errno> {
    let before = rustix::thread::current_timer_slack()?;
    // 0 would mean "back to the default slack", never what we want.
    rustix::thread::set_current_timer_slack(NonZeroU64::new(ns.max(1)))?;
    let after = rustix::thread::current_timer_slack()?;
    Ok((before, after))
}

/// Sleeps until `deadline_ns` (a [`now_ns`] value, `CLOCK_MONOTONIC`):
/// `clock_nanosleep(TIMER_ABSTIME)` until `deadline_ns - spin_ns`, then a
/// spin on the clock until the deadline. Returns at once for a past
/// deadline; restarts after `EINTR` (a signal: the caller's waiter sees a
/// termination request at its next wait). Returns how late it woke, ns
/// (`now - deadline` when it returns, 0 if it returned at once).
pub fn sleep_until_ns(deadline_ns: u64, spin_ns: u64) -> u64 {
    let spin_ns = spin_ns.min(MAX_SPIN_NS);
    let sleep_to = deadline_ns.saturating_sub(spin_ns);
    if now_ns() < sleep_to {
        let ts = Timespec {
            tv_sec: (sleep_to / 1_000_000_000) as i64,
            tv_nsec: (sleep_to % 1_000_000_000) as _,
        };
        // Ok, or an error that cannot happen with a valid timespec: fall
        // through to the spin, which still ends at the deadline.
        while let Err(rustix::io::Errno::INTR) = clock_nanosleep_absolute(ClockId::Monotonic, &ts) {
        }
    }
    let mut now = now_ns();
    while now < deadline_ns {
        std::hint::spin_loop();
        now = now_ns();
    }
    now - deadline_ns
}

/// Where a responsive wait for `deadline_ns` stands at `now`: still
/// `Coarse(until)` (wait in the waiter, which a stop request wakes, until
/// `until`), or `Precise` (close enough: [`sleep_until_ns`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitPlan {
    /// Wait in the stage's waiter until this time (ns).
    Coarse(u64),
    /// Sleep precisely for the rest.
    Precise,
}

/// The plan for a deadline: coarse until `guard_ns` before it, then
/// precise.
pub fn precise_wait_plan(now: u64, deadline_ns: u64, guard_ns: u64) -> WaitPlan {
    let coarse_until = deadline_ns.saturating_sub(guard_ns);
    if now < coarse_until {
        WaitPlan::Coarse(coarse_until)
    } else {
        WaitPlan::Precise
    }
}

/// CPU time of this process so far (user + system, every thread:
/// `CLOCK_PROCESS_CPUTIME_ID`), ns.
pub fn process_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(ClockId::ProcessCPUTime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// CPU time of the calling thread so far (`CLOCK_THREAD_CPUTIME_ID`), ns.
pub fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(ClockId::ThreadCPUTime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// The real-time clock's wait for each tick, with its own accounting:
/// [`TickSleeper::sleep_until`] waits in the caller's waiter until
/// `guard_ns` before the deadline (so a stop request still wakes it),
/// then with [`sleep_until_ns`]; it records how late each precise sleep
/// woke, how often the waiter itself overshot the deadline, the thread CPU
/// time of both phases and (through [`TickSleeper::published`]) the time
/// from the wake-up to the end of the publish. [`TickSleeper::report`]
/// gives the lines the world logs at its end.
#[derive(Debug)]
pub struct TickSleeper {
    /// Final spin of each precise sleep, ns.
    pub spin_ns: u64,
    /// How long before the deadline the waiter hands over, ns.
    pub guard_ns: u64,
    wake_late: hdrhistogram::Histogram<u64>,
    to_published: hdrhistogram::Histogram<u64>,
    waiter_overshoots: u64,
    cpu_waiter_ns: u64,
    cpu_precise_ns: u64,
    cpu_start_ns: u64,
    woke_ns: u64,
}

impl TickSleeper {
    /// A sleeper with `spin_ns` of final spin and [`COARSE_GUARD_NS`].
    pub fn new(spin_ns: u64) -> TickSleeper {
        TickSleeper {
            spin_ns: spin_ns.min(MAX_SPIN_NS),
            guard_ns: COARSE_GUARD_NS,
            wake_late: crate::latency::new_histogram(),
            to_published: crate::latency::new_histogram(),
            waiter_overshoots: 0,
            cpu_waiter_ns: 0,
            cpu_precise_ns: 0,
            cpu_start_ns: process_cpu_ns(),
            woke_ns: 0,
        }
    }

    /// Sleeps until `deadline_ns`: `waiter(until)` (which returns false,
    /// or an error, to stop) until the guard, then precisely. Returns
    /// false if the waiter said stop.
    pub fn sleep_until<E>(
        &mut self,
        deadline_ns: u64,
        mut waiter: impl FnMut(u64) -> Result<bool, E>,
    ) -> Result<bool, E> {
        let c0 = thread_cpu_ns();
        while let WaitPlan::Coarse(until) = precise_wait_plan(now_ns(), deadline_ns, self.guard_ns)
        {
            if !waiter(until)? {
                return Ok(false);
            }
        }
        if now_ns() > deadline_ns {
            self.waiter_overshoots += 1;
        }
        let c1 = thread_cpu_ns();
        let late = sleep_until_ns(deadline_ns, self.spin_ns);
        self.woke_ns = now_ns();
        self.wake_late.saturating_record(late.max(1));
        self.cpu_precise_ns += thread_cpu_ns() - c1;
        self.cpu_waiter_ns += c1 - c0;
        Ok(true)
    }

    /// The output of the tick was published at `published_ns` (after the
    /// last [`TickSleeper::sleep_until`]).
    pub fn published(&mut self, published_ns: u64) {
        self.to_published
            .saturating_record(published_ns.saturating_sub(self.woke_ns).max(1));
    }

    /// Log lines: CPU time (process total since [`TickSleeper::new`], and
    /// per wait phase), the precise sleep's lateness, the wake-up to
    /// publish time; `ticks` for the per-tick figures.
    pub fn report(&self, ticks: u64) -> Vec<String> {
        let cpu = process_cpu_ns() - self.cpu_start_ns;
        let per_tick = |ns: u64| ns as f64 / 1e3 / ticks.max(1) as f64;
        let q = |h: &hdrhistogram::Histogram<u64>| {
            let us = |v: u64| v as f64 / 1e3;
            format!(
                "p50 {:.1} / p90 {:.1} / p99 {:.1} / max {:.1} us",
                us(h.value_at_quantile(0.5)),
                us(h.value_at_quantile(0.9)),
                us(h.value_at_quantile(0.99)),
                us(h.max())
            )
        };
        vec![
            format!(
                "CPU time over {ticks} ticks: {:.1} ms ({:.1} us per tick, user + system), of which waiting in the waiter {:.1} us and in the precise sleep {:.1} us per tick (spin {} us)",
                cpu as f64 / 1e6,
                per_tick(cpu),
                per_tick(self.cpu_waiter_ns),
                per_tick(self.cpu_precise_ns),
                self.spin_ns / 1000
            ),
            format!(
                "precise sleep woke late by {}; waiter past the tick {} times",
                q(&self.wake_late),
                self.waiter_overshoots
            ),
            format!(
                "wake-up to published (stamping, publish_copy) {}",
                q(&self.to_published)
            ),
        ]
    }
}

/// The timer slack set to 1 ns ([`set_timer_slack_ns`]) as a deployment
/// report: applied if the kernel reads back at most 1 ns (a `SCHED_FIFO`
/// thread has no slack at all: 0).
pub fn timer_slack_1ns() -> crate::deploy::KnobReport {
    let (applied, detail) = match set_timer_slack_ns(1) {
        Ok((before, after)) => (
            after <= 1,
            format!("PR_SET_TIMERSLACK: was {before} ns, now {after} ns"),
        ),
        Err(e) => (false, format!("PR_SET_TIMERSLACK: {e}")),
    };
    crate::deploy::KnobReport {
        knob: "timer_slack_ns".into(),
        requested: "1".into(),
        applied,
        detail,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timer_slack_is_set_and_read_back() {
        // A thread of its own: the slack is per thread.
        std::thread::spawn(|| {
            let (_, after) = set_timer_slack_ns(1).unwrap();
            assert_eq!(after, 1);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn sleeps_until_the_deadline_never_before() {
        std::thread::spawn(|| {
            set_timer_slack_ns(1).unwrap();
            for spin in [0, DEFAULT_SPIN_NS] {
                let deadline = now_ns() + 3_000_000;
                let late = sleep_until_ns(deadline, spin);
                let now = now_ns();
                assert!(now >= deadline, "woke before the deadline");
                assert!(late <= now - deadline);
                // Generous: the machine is shared; the point is "not a
                // millisecond-granular timeout".
                assert!(late < 20_000_000, "{late} ns late");
            }
            // A past deadline returns at once.
            let t = now_ns();
            sleep_until_ns(t.saturating_sub(1_000_000), DEFAULT_SPIN_NS);
            assert!(now_ns() - t < 5_000_000);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn plan_switches_to_precise_within_the_guard() {
        let d = 10_000_000_000;
        assert_eq!(
            precise_wait_plan(d - 50_000_000, d, COARSE_GUARD_NS),
            WaitPlan::Coarse(d - COARSE_GUARD_NS)
        );
        assert_eq!(
            precise_wait_plan(d - COARSE_GUARD_NS, d, COARSE_GUARD_NS),
            WaitPlan::Precise
        );
        assert_eq!(
            precise_wait_plan(d + 1, d, COARSE_GUARD_NS),
            WaitPlan::Precise
        );
    }

    #[test]
    fn tick_sleeper_waits_in_the_waiter_then_precisely() {
        std::thread::spawn(|| {
            assert!(timer_slack_1ns().applied);
            let mut s = TickSleeper::new(DEFAULT_SPIN_NS);
            let deadline = now_ns() + 20_000_000;
            let mut handed = Vec::new();
            let go = s
                .sleep_until(deadline, |until| {
                    handed.push(until);
                    // A waiter that returns early a few times, then on time.
                    let to = if handed.len() < 3 {
                        now_ns() + 1_000_000
                    } else {
                        until
                    };
                    sleep_until_ns(to.min(until), 0);
                    Ok::<bool, ()>(true)
                })
                .unwrap();
            assert!(go);
            assert!(now_ns() >= deadline);
            assert!(handed.iter().all(|u| *u == deadline - COARSE_GUARD_NS));
            assert!(handed.len() >= 3);
            s.published(now_ns());
            let r = s.report(1);
            assert_eq!(r.len(), 3);
            // (0 times on an idle machine; under load the waiter's last
            // sleep may itself end more than the guard late.)
            assert!(r[1].contains("waiter past the tick"), "{}", r[1]);
            // A stop request ends the wait at once.
            let stopped = s
                .sleep_until(now_ns() + 50_000_000, |_| Ok::<bool, ()>(false))
                .unwrap();
            assert!(!stopped);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn cpu_time_grows() {
        let c0 = process_cpu_ns();
        let t = now_ns();
        while now_ns() - t < 20_000_000 {
            std::hint::spin_loop();
        }
        assert!(process_cpu_ns() > c0 + 1_000_000);
    }
}
