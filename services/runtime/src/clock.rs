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
    fn cpu_time_grows() {
        let c0 = process_cpu_ns();
        let t = now_ns();
        while now_ns() - t < 20_000_000 {
            std::hint::spin_loop();
        }
        assert!(process_cpu_ns() > c0 + 1_000_000);
    }
}
