//! Deployment-rehearsal knobs of a stage process (docs/pipeline.md,
//! "Fleet file"): CPU affinity, `SCHED_FIFO` priority, `mlockall`, set per
//! process in the fleet file and passed as common arguments
//! ([`crate::StageArgs`]: `--cpu-affinity`, `--sched-fifo-priority`,
//! `--mlockall`). [`apply_args`] applies them once, first thing in
//! [`crate::StageRuntime::start`] (so every thread created later inherits
//! affinity, policy and timer slack), and reports each one as applied (with
//! the value read back from the kernel) or refused (with the OS error):
//! in the stage's log, in `stats/<process>.json` (`deployment`) and, for
//! refusals, in the launcher's output. A refused knob never stops the
//! stage: a rehearsal on a machine without the privilege still runs, and
//! says so.

use serde::{Deserialize, Serialize};

use crate::args::StageArgs;

/// Highest `SCHED_FIFO` priority on Linux (`sched_get_priority_max`).
pub const FIFO_MAX: u32 = 99;
/// Lowest `SCHED_FIFO` priority on Linux.
pub const FIFO_MIN: u32 = 1;

/// What the fleet asked of one process.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeployRequest {
    /// Cores the process may run on (empty: no change).
    pub cpu_affinity: Vec<usize>,
    /// `SCHED_FIFO` at this priority (1..=99).
    pub sched_fifo_priority: Option<u32>,
    /// Lock all current and future pages (`mlockall(MCL_CURRENT |
    /// MCL_FUTURE)`).
    pub mlockall: bool,
}

impl DeployRequest {
    /// The request of a stage's command line.
    pub fn of(args: &StageArgs) -> DeployRequest {
        DeployRequest {
            cpu_affinity: args.cpu_affinity.clone(),
            sched_fifo_priority: args.sched_fifo_priority,
            mlockall: args.mlockall,
        }
    }

    /// True if nothing is requested.
    pub fn is_empty(&self) -> bool {
        self.cpu_affinity.is_empty() && self.sched_fifo_priority.is_none() && !self.mlockall
    }
}

/// One knob's outcome.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KnobReport {
    /// `cpu_affinity`, `sched_fifo_priority`, `mlockall` or
    /// `timer_slack_ns`.
    pub knob: String,
    /// The requested value, as text (`[0, 1]`, `50`, `true`).
    pub requested: String,
    /// True if the kernel accepted it.
    pub applied: bool,
    /// Applied: the value read back; refused: the OS error.
    pub detail: String,
}

impl KnobReport {
    fn applied(knob: &str, requested: String, detail: String) -> KnobReport {
        KnobReport {
            knob: knob.into(),
            requested,
            applied: true,
            detail,
        }
    }

    fn refused(knob: &str, requested: String, detail: String) -> KnobReport {
        KnobReport {
            knob: knob.into(),
            requested,
            applied: false,
            detail,
        }
    }

    /// One line for logs: `cpu_affinity = [0]: applied (...)`.
    pub fn line(&self) -> String {
        format!(
            "{} = {}: {} ({})",
            self.knob,
            self.requested,
            if self.applied { "applied" } else { "refused" },
            self.detail
        )
    }
}

/// Every knob of a process (`stats/<process>.json`, field `deployment`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Deployment {
    /// One entry per requested knob (none requested: empty), plus the
    /// world's `timer_slack_ns`.
    pub knobs: Vec<KnobReport>,
}

impl Deployment {
    /// The refused knobs.
    pub fn refused(&self) -> impl Iterator<Item = &KnobReport> {
        self.knobs.iter().filter(|k| !k.applied)
    }

    /// Adds a report and logs it (stderr: the stage's log).
    pub fn push(&mut self, k: KnobReport) {
        eprintln!("deployment: {}", k.line());
        self.knobs.push(k);
    }
}

/// Applies the knobs of a stage's command line; see [`apply`].
pub fn apply_args(args: &StageArgs) -> Deployment {
    apply(&DeployRequest::of(args))
}

/// Applies every requested knob to this process (its calling thread, the
/// main one, and so every thread created afterwards), logging each
/// outcome.
pub fn apply(req: &DeployRequest) -> Deployment {
    let mut d = Deployment::default();
    if !req.cpu_affinity.is_empty() {
        d.push(apply_cpu_affinity(&req.cpu_affinity));
    }
    if let Some(p) = req.sched_fifo_priority {
        d.push(apply_sched_fifo(p));
    }
    if req.mlockall {
        d.push(apply_mlockall());
    }
    d
}

/// Pins the calling thread (and threads it creates later) to `cores`
/// (`sched_setaffinity`), then reads the mask back.
pub fn apply_cpu_affinity(cores: &[usize]) -> KnobReport {
    use rustix::thread::{CpuSet, sched_getaffinity, sched_setaffinity};
    const KNOB: &str = "cpu_affinity";
    let requested = format!("{cores:?}");
    let mut set = CpuSet::new();
    for &c in cores {
        if c >= CpuSet::MAX_CPU {
            return KnobReport::refused(
                KNOB,
                requested,
                format!(
                    "core {c} beyond the kernel's CPU set size {}",
                    CpuSet::MAX_CPU
                ),
            );
        }
        set.set(c);
    }
    if let Err(e) = sched_setaffinity(None, &set) {
        return KnobReport::refused(KNOB, requested, format!("sched_setaffinity: {e}"));
    }
    match sched_getaffinity(None) {
        Ok(now) => {
            let on: Vec<usize> = (0..CpuSet::MAX_CPU).filter(|c| now.is_set(*c)).collect();
            KnobReport::applied(KNOB, requested, format!("mask now {on:?}"))
        }
        Err(e) => KnobReport::applied(KNOB, requested, format!("mask not read back: {e}")),
    }
}

/// Switches the process's main thread to `SCHED_FIFO` at `priority`
/// (1..=99; iceoryx2-bb-posix's scheduler calls), then reads the policy
/// and priority back from `/proc/self/stat` (the main thread's: the
/// thread `sched_setscheduler(getpid())` changes).
pub fn apply_sched_fifo(priority: u32) -> KnobReport {
    use iceoryx2_bb_posix::process::Process;
    use iceoryx2_bb_posix::scheduler::Scheduler;
    const KNOB: &str = "sched_fifo_priority";
    let requested = priority.to_string();
    if !(FIFO_MIN..=FIFO_MAX).contains(&priority) {
        return KnobReport::refused(
            KNOB,
            requested,
            format!("priority {priority} outside {FIFO_MIN}..={FIFO_MAX}"),
        );
    }
    let mut me = Process::from_self();
    if let Err(e) = me.set_scheduler(Scheduler::Fifo) {
        return KnobReport::refused(KNOB, requested, format!("sched_setscheduler: {e}"));
    }
    if let Err(e) = me.set_priority(fifo_level(priority)) {
        return KnobReport::refused(KNOB, requested, format!("sched_setparam: {e}"));
    }
    match sched_of_self() {
        Some((1, p)) if p == priority => {
            KnobReport::applied(KNOB, requested, format!("SCHED_FIFO, rt_priority {p}"))
        }
        Some((policy, p)) => KnobReport::refused(
            KNOB,
            requested,
            format!("read back policy {policy}, rt_priority {p}: not what was asked"),
        ),
        None => KnobReport::applied(
            KNOB,
            requested,
            "SCHED_FIFO set, /proc/self/stat not readable".into(),
        ),
    }
}

/// The 0..=255 level of iceoryx2-bb-posix's `Process::set_priority` that
/// maps to `priority` for `SCHED_FIFO` (its formula: `(98 * level / 255)
/// as i32 + 1`, in f32).
fn fifo_level(priority: u32) -> u8 {
    let range = (FIFO_MAX - FIFO_MIN) as f32;
    (0..=255u8)
        .find(|&l| {
            let rel = (f32::from(l) / 255.0).clamp(0.0, 1.0);
            (range * rel) as u32 + FIFO_MIN == priority
        })
        .unwrap_or(255)
}

/// `(policy, rt_priority)` of the process's main thread, from
/// `/proc/self/stat` (fields 41 and 40; policy 1 is `SCHED_FIFO`).
pub fn sched_of_self() -> Option<(u32, u32)> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which may contain spaces: field 3 on.
    let rest = &text[text.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let rt = f.get(40 - 3)?.parse().ok()?;
    let policy = f.get(41 - 3)?.parse().ok()?;
    Some((policy, rt))
}

/// Locks every current and future page of the process in memory
/// (`mlockall(MCL_CURRENT | MCL_FUTURE)`), then reads `VmLck` back.
pub fn apply_mlockall() -> KnobReport {
    use rustix::mm::{MlockAllFlags, mlockall};
    const KNOB: &str = "mlockall";
    if let Err(e) = mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE) {
        return KnobReport::refused(KNOB, "true".into(), format!("mlockall: {e}"));
    }
    let locked = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmLck:"))
                .map(|l| l["VmLck:".len()..].trim().to_string())
        })
        .unwrap_or_else(|| "?".into());
    KnobReport::applied(
        KNOB,
        "true".into(),
        format!("MCL_CURRENT | MCL_FUTURE, VmLck {locked}"),
    )
}

/// The number of CPUs of the machine: one more than the highest index in
/// `/sys/devices/system/cpu/online` (`0-1`, `0,2-3`), else the available
/// parallelism.
pub fn machine_cpus() -> usize {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .ok()
        .and_then(|s| parse_cpu_list_max(&s))
        .map(|m| m + 1)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// The highest CPU index of a kernel CPU list (`0-3,8`).
fn parse_cpu_list_max(s: &str) -> Option<usize> {
    s.trim()
        .split(',')
        .filter_map(|part| part.rsplit('-').next()?.trim().parse::<usize>().ok())
        .max()
}

/// Checks a request's values before any process starts: priority within
/// 1..=99, every core below the machine's CPU count. `field` prefixes the
/// messages (`stages.world`).
pub fn validate(req: &DeployRequest, field: &str, cpus: usize) -> Result<(), String> {
    if let Some(p) = req.sched_fifo_priority
        && !(FIFO_MIN..=FIFO_MAX).contains(&p)
    {
        return Err(format!(
            "{field}.sched_fifo_priority = {p}: expected {FIFO_MIN}..={FIFO_MAX}"
        ));
    }
    if let Some(c) = req.cpu_affinity.iter().find(|c| **c >= cpus) {
        return Err(format!(
            "{field}.cpu_affinity: core {c} beyond the machine (cores 0..={})",
            cpus.saturating_sub(1)
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn affinity_to_core_0_is_applied() {
        // A thread of its own: affinity is per thread.
        std::thread::spawn(|| {
            let r = apply_cpu_affinity(&[0]);
            assert!(r.applied, "{}", r.line());
            assert_eq!(r.detail, "mask now [0]");
            assert_eq!(rustix::thread::sched_getcpu(), 0);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn impossible_affinity_is_refused_with_the_os_error() {
        std::thread::spawn(|| {
            // A core the machine does not have: the kernel refuses an
            // empty effective mask with EINVAL.
            let r = apply_cpu_affinity(&[1000]);
            assert!(!r.applied, "{}", r.line());
            assert!(r.detail.contains("sched_setaffinity"), "{}", r.detail);
            assert!(r.detail.contains("os error 22"), "{}", r.detail);
            let r = apply_cpu_affinity(&[5000]);
            assert!(!r.applied);
            assert!(r.detail.contains("CPU set size"), "{}", r.detail);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn fifo_priority_is_applied_or_refused_never_silent() {
        use iceoryx2_bb_posix::process::Process;
        use iceoryx2_bb_posix::scheduler::Scheduler;
        // This changes the test binary's main thread (as in a stage
        // process); back to SCHED_OTHER at once afterwards.
        let r = apply_sched_fifo(10);
        let seen = sched_of_self();
        let _ = Process::from_self().set_scheduler(Scheduler::Other);
        // Depends on the sandbox: either way it says so.
        if r.applied {
            assert_eq!(seen, Some((1, 10)), "{}", r.line());
        } else {
            assert!(r.detail.starts_with("sched_set"), "{}", r.line());
        }
        assert_eq!(sched_of_self().map(|s| s.0), Some(0));
        let r = apply_sched_fifo(0);
        assert!(!r.applied);
        assert!(r.detail.contains("1..=99"), "{}", r.detail);
    }

    #[test]
    fn fifo_levels_map_exactly() {
        for p in FIFO_MIN..=FIFO_MAX {
            let l = fifo_level(p);
            let rel = f32::from(l) / 255.0;
            assert_eq!((98.0 * rel) as u32 + 1, p, "priority {p} level {l}");
        }
    }

    #[test]
    fn validation_names_the_field() {
        let mut r = DeployRequest {
            sched_fifo_priority: Some(100),
            ..Default::default()
        };
        let e = validate(&r, "stages.world", 2).unwrap_err();
        assert!(e.contains("stages.world.sched_fifo_priority = 100"), "{e}");
        r.sched_fifo_priority = Some(99);
        assert!(validate(&r, "stages.world", 2).is_ok());
        r.cpu_affinity = vec![0, 2];
        let e = validate(&r, "stages.eval", 2).unwrap_err();
        assert!(e.contains("stages.eval.cpu_affinity: core 2"), "{e}");
        assert!(e.contains("0..=1"), "{e}");
    }

    #[test]
    fn cpu_lists_parse() {
        assert_eq!(parse_cpu_list_max("0-1\n"), Some(1));
        assert_eq!(parse_cpu_list_max("0,2-3,8"), Some(8));
        assert_eq!(parse_cpu_list_max("0"), Some(0));
        assert!(machine_cpus() >= 1);
    }
}
