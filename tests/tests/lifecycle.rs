//! The launcher owns its fleet (docs/pipeline.md, "supervision" and "the
//! launcher's signals"): SIGTERM and SIGINT to the launcher stop the stages
//! in order and remove the run's files, with a one-line message and exit
//! code 130/143; SIGKILL of the launcher leaves no stage running (each
//! stage has a parent-death signal) and no file (the last stage removes
//! them); a later run removes the files of a dead earlier one; a stage that
//! stops finishing ticks in real time is reported by name and tick within
//! its health timeout; an output directory belongs to one run. Every run
//! has its own iceoryx2 prefix, so these tests run in parallel.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use e2e_tests::{ChildGuard, bin, child_named, processes_with, read_json, v2xfuse, v2xfuse_ok};

/// Waits up to `within` for no process and no file of the run to remain,
/// then asserts it.
fn assert_nothing_left_within(prefix: &str, within: Duration) {
    let run = transport::RunConfig::new(prefix.to_string()).unwrap();
    let t0 = Instant::now();
    loop {
        let procs = processes_with(prefix);
        let files = transport::remaining_files(&run).unwrap();
        if procs.is_empty() && files.is_empty() {
            return;
        }
        assert!(
            t0.elapsed() < within,
            "after {within:?}: processes of {prefix} still running: {procs:?}; files remain: {files:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The `--prefix` argument of process `pid`.
fn prefix_of(pid: u32) -> String {
    let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap();
    let args: Vec<String> = cmd
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let i = args.iter().position(|a| a == "--prefix").unwrap();
    args[i + 1].clone()
}

/// Sends `signal` (a `kill` name: TERM, INT, KILL, STOP) to `pid` with the
/// shell's built-in kill.
fn signal(pid: u32, signal: &str) {
    let status = Command::new("sh")
        .args(["-c", &format!("kill -{signal} {pid}")])
        .status()
        .unwrap();
    assert!(status.success(), "kill -{signal} {pid}");
}

/// Starts `v2xfuse run` in real time for 300 ticks (30 s) into `out` with
/// `extra` arguments, and waits until the world runs (every stage started
/// and ready) plus `settle`. Returns the guard, the launcher's pid and the
/// run's prefix.
fn start_realtime(out: &Path, extra: &[&str], settle: Duration) -> (ChildGuard, u32, String) {
    let child = Command::new(bin("v2xfuse"))
        .args([
            "run", "--clock", "realtime", "--ticks", "300", "--seed", "3",
        ])
        .args(["--out", out.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let guard = ChildGuard::new(child);
    let t0 = Instant::now();
    let world = loop {
        if let Some(p) = child_named(launcher, "v2xfuse-world") {
            break p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "world never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let prefix = prefix_of(world);
    std::thread::sleep(settle);
    (guard, launcher, prefix)
}

#[test]
fn sigterm_and_sigint_to_the_launcher_stop_the_fleet_in_order() {
    let d = tempfile::tempdir().unwrap();
    for (sig, name, code) in [("TERM", "SIGTERM", 143), ("INT", "SIGINT", 130)] {
        let out = d.path().join(name);
        let (mut guard, launcher, prefix) = start_realtime(&out, &[], Duration::from_secs(1));
        assert_eq!(processes_with(&prefix).len(), 5, "five stages running");
        signal(launcher, sig);
        let res = guard.0.take().unwrap().wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&res.stderr).into_owned();
        assert_eq!(res.status.code(), Some(code), "{name}: {err}");
        // One line naming the signal and every stage it stopped.
        let last: Vec<&str> = err.lines().filter(|l| l.starts_with("v2xfuse:")).collect();
        assert_eq!(last.len(), 1, "{err}");
        assert!(
            last[0].contains(&format!(
                "{name} received: stopped world, sensing-0, channel, fusion, eval; files of run {prefix} removed"
            )),
            "{err}"
        );
        assert!(!err.contains("error:"), "{err}");
        // Nothing left right away: the launcher removed it before exiting.
        assert_nothing_left_within(&prefix, Duration::ZERO);
        // The stopped run left no result, only the failure.
        assert!(!out.join("summary.json").exists());
        let failed = std::fs::read_to_string(out.join("FAILED")).unwrap();
        assert!(failed.contains(name), "{failed}");
    }
}

#[test]
fn sigkill_of_the_launcher_leaves_no_stage_and_no_file() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("killed");
    let (mut guard, launcher, prefix) = start_realtime(&out, &[], Duration::from_secs(1));
    assert_eq!(processes_with(&prefix).len(), 5);
    signal(launcher, "KILL");
    let _ = guard.0.take().unwrap().wait();
    // Each stage gets SIGTERM from the kernel (parent-death signal), stops
    // within its wait (at most half a second), and the last one removes
    // the run's files.
    assert_nothing_left_within(&prefix, Duration::from_secs(10));
    let log = std::fs::read_to_string(out.join("logs/world.log")).unwrap_or_default()
        + &std::fs::read_to_string(out.join("logs/eval.log")).unwrap_or_default();
    assert!(log.contains("launcher gone"), "{log}");
}

#[test]
fn a_later_run_removes_the_files_of_a_dead_earlier_run() {
    let d = tempfile::tempdir().unwrap();
    // A stage process of a "run" whose launcher is gone, killed with -9:
    // its node, services and shared memory stay behind.
    let cfg = d.path().join("config.toml");
    let text = v2xfuse_ok(&["config"]).stdout;
    std::fs::write(&cfg, text).unwrap();
    let stale = transport::RunConfig::unique("run");
    let child = Command::new(bin("v2xfuse-eval"))
        .args(["--prefix", &stale.prefix, "--config", cfg.to_str().unwrap()])
        .args(["--out", d.path().join("stale").to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut guard = ChildGuard::new(child);
    let t0 = Instant::now();
    while transport::remaining_files(&stale).unwrap().len() < 10 {
        assert!(t0.elapsed() < Duration::from_secs(30), "no files appeared");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    signal(guard.0.as_ref().unwrap().id(), "KILL");
    let _ = guard.0.take().unwrap().wait();
    assert!(!transport::remaining_files(&stale).unwrap().is_empty());
    let res = v2xfuse_ok(&[
        "run",
        "--ticks",
        "2",
        "--out",
        d.path().join("next").to_str().unwrap(),
    ]);
    // This run removed them (or another test's run, started meanwhile,
    // did: the runs of parallel tests clean up the same way).
    let stdout = String::from_utf8_lossy(&res.stdout);
    let _ = stdout.contains(&stale.prefix);
    let left = transport::remaining_files(&stale).unwrap();
    assert!(left.is_empty(), "{left:?}");
}

/// Runs a real-time fleet that hangs somewhere and returns (stderr, time
/// from `t_hang` to the launcher's exit).
fn hung_realtime(fleet: &str, sigstop: Option<&str>) -> (String, Duration, String) {
    let d = tempfile::tempdir().unwrap();
    let f = d.path().join("fleet.toml");
    std::fs::write(&f, fleet).unwrap();
    let out = d.path().join("out");
    let (mut guard, launcher, prefix) = start_realtime(
        &out,
        &["--fleet", f.to_str().unwrap()],
        Duration::from_millis(1500),
    );
    let t_hang = Instant::now();
    if let Some(stage) = sigstop {
        let pid = child_named(launcher, stage).unwrap();
        signal(pid, "STOP");
    }
    let res = guard.0.take().unwrap().wait_with_output().unwrap();
    let took = t_hang.elapsed();
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success(), "the run should fail: {err}");
    assert_nothing_left_within(&prefix, Duration::from_secs(5));
    (err, took, prefix)
}

#[test]
fn sigstop_of_a_middle_stage_in_real_time_is_reported_within_its_health_timeout() {
    // The channel stops; sensing goes on with the clock, fusion and eval go
    // on with incomplete ticks. Reported by name within the health
    // timeout (1 s) plus the tick and the launcher's poll, not when the
    // 30 s run would end.
    let (err, took, _) = hung_realtime("health_timeout_ms = 1000\n", Some("v2xfuse-channel"));
    assert!(err.contains("stage channel hung at tick"), "{err}");
    assert!(
        err.contains("no tick finished for 1000 ms (health_timeout_ms)"),
        "{err}"
    );
    assert!(took < Duration::from_millis(1000 + 1500), "{took:?}: {err}");
}

#[test]
fn sigstop_of_the_world_in_real_time_is_reported_within_its_health_timeout() {
    // The world stops: no stage gets a frame, so none is blamed; the
    // launcher names the world once no stage finished a tick for the
    // world's health timeout, not when the 30 s run would end (nor after
    // `timeout_ms`, 60 s).
    let (err, took, _) = hung_realtime("health_timeout_ms = 1000\n", Some("v2xfuse-world"));
    assert!(err.contains("stage world hung after tick"), "{err}");
    assert!(
        err.contains("no stage finished a tick for 1000 ms (health_timeout_ms of the world)"),
        "{err}"
    );
    assert!(!err.contains("stage sensing-0 hung"), "{err}");
    assert!(took < Duration::from_millis(1000 + 1500), "{took:?}: {err}");
}

#[test]
fn injected_hang_in_real_time_is_reported_naming_stage_and_tick() {
    let (err, took, _) = hung_realtime(
        "[stages.fusion]\nhealth_timeout_ms = 800\nargs = [\"--fault\", \"hang@40\"]\n",
        None,
    );
    assert!(
        err.contains("stage fusion hung at tick 40: no tick finished for 800 ms"),
        "{err}"
    );
    assert!(err.contains("fusion 39"), "{err}");
    // Tick 40 is 4 s into the run; the run would last 30 s.
    assert!(took < Duration::from_secs(10), "{took:?}");
}

#[test]
fn an_output_directory_belongs_to_one_run() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("shared");
    let o = out.to_str().unwrap();
    // A first run into `out` with its results.
    v2xfuse_ok(&["run", "--ticks", "5", "--seed", "11", "--out", o]);
    assert!(out.join("summary.json").exists() && out.join("latency.json").exists());
    // A second run while a third one writes there is refused, naming the
    // holder; the writing run is not disturbed.
    let (mut guard, launcher, _) = start_realtime(&out, &[], Duration::from_millis(200));
    let res = v2xfuse(&["run", "--ticks", "5", "--seed", "12", "--out", o]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains(&format!("another v2xfuse run (pid {launcher})")),
        "{err}"
    );
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(cfg.contains("seed = 3"), "the writer's config: {cfg}");
    signal(launcher, "TERM");
    let res = guard.0.take().unwrap().wait_with_output().unwrap();
    assert_eq!(res.status.code(), Some(143));
    // A failed run leaves no result of an earlier run beside its config.
    v2xfuse_ok(&["run", "--ticks", "5", "--seed", "13", "--out", o]);
    assert!(!out.join("FAILED").exists());
    let f = d.path().join("crash.toml");
    std::fs::write(&f, "[stages.eval]\nargs = [\"--fault\", \"crash@12\"]\n").unwrap();
    let res = v2xfuse(&[
        "run",
        "--ticks",
        "5",
        "--seed",
        "14",
        "--fleet",
        f.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(!res.status.success());
    assert!(!out.join("summary.json").exists());
    assert!(!out.join("latency.json").exists());
    let failed = std::fs::read_to_string(out.join("FAILED")).unwrap();
    assert!(failed.contains("stage eval exited early"), "{failed}");
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(cfg.contains("seed = 14"), "{cfg}");
    // A directory that holds something else is not taken without --force.
    let other = d.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    std::fs::write(other.join("notes.txt"), "mine").unwrap();
    let p = other.to_str().unwrap();
    let res = v2xfuse(&["run", "--ticks", "2", "--out", p]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains("is not empty") && err.contains("--force"),
        "{err}"
    );
    v2xfuse_ok(&["run", "--ticks", "2", "--force", "--out", p]);
    assert!(other.join("summary.json").exists() && other.join("notes.txt").exists());
    let summary = read_json(&other.join("summary.json"));
    assert!(summary.get("results").is_some());
}

/// Runs a real-time fleet of 60 ticks (6 s) to its end; returns the output
/// of `v2xfuse` and the output directory (in `d`).
fn realtime_run(d: &Path, name: &str, fleet: &str) -> (std::process::Output, std::path::PathBuf) {
    let f = d.join(format!("{name}.toml"));
    std::fs::write(&f, fleet).unwrap();
    let out = d.join(name);
    let res = v2xfuse(&[
        "run",
        "--clock",
        "realtime",
        "--ticks",
        "60",
        "--seed",
        "8",
        "--fleet",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    (res, out)
}

#[test]
fn on_failure_restarts_a_crashed_stage_and_the_run_completes_with_it_counted() {
    let d = tempfile::tempdir().unwrap();
    let (res, out) = realtime_run(
        d.path(),
        "crash",
        "[stages.fusion]\nrestart = \"on-failure\"\nmax_restarts = 1\nbackoff_ms = 100\n\
         args = [\"--fault\", \"crash@30\"]\n",
    );
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(res.status.success(), "{err}");
    assert!(
        err.contains("stage fusion exited (signal: 6") && err.contains("restart 1 of at most 1"),
        "{err}"
    );
    let s = read_json(&out.join("summary.json"));
    let sup = &s["provenance"]["supervision"];
    assert_eq!(sup["restarts"]["fusion"], 1, "{sup}");
    // Tick 30 at least is lost (it crashed finishing it), and the restart
    // takes more than a tick.
    let lost = sup["lost_ticks"]["fusion"].as_u64().unwrap();
    assert!((1..30).contains(&lost), "{sup}");
    let stats = read_json(&out.join("stats/fusion.json"));
    assert_eq!(stats["restarts"], 1);
    assert_eq!(stats["lost_ticks"], lost);
    // The restarted fusion finished the rest of the run (fresh process).
    let ticks = stats["ticks"].as_u64().unwrap();
    assert!(ticks + lost + 30 >= 70 && ticks < 70 - 30, "{stats}");
    // Both processes' output is in the one log.
    let log = std::fs::read_to_string(out.join("logs/fusion.log")).unwrap();
    assert!(log.contains("injected fault: crash at tick 30"), "{log}");
}

#[test]
fn on_failure_restarts_a_hung_stage() {
    let d = tempfile::tempdir().unwrap();
    let (res, out) = realtime_run(
        d.path(),
        "hang",
        "[stages.channel]\nrestart = \"on-failure\"\nhealth_timeout_ms = 800\n\
         args = [\"--fault\", \"hang@30\"]\n",
    );
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(res.status.success(), "{err}");
    assert!(
        err.contains("stage channel hung at tick 30") && err.contains("restart 1 of at most 3"),
        "{err}"
    );
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["provenance"]["supervision"]["restarts"]["channel"], 1);
}

#[test]
fn never_fails_the_run_naming_the_stage_and_the_policy() {
    let d = tempfile::tempdir().unwrap();
    let (res, out) = realtime_run(
        d.path(),
        "never",
        "[stages.sensing]\nargs = [\"--fault\", \"crash@30\"]\n",
    );
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains("stage sensing-0 exited early") && err.contains("restart policy never"),
        "{err}"
    );
    assert!(!out.join("summary.json").exists());
    // And a policy that needs the real-time clock is refused in lockstep.
    let f = d.path().join("lockstep.toml");
    std::fs::write(&f, "[stages.fusion]\nrestart = \"always\"\n").unwrap();
    let res = v2xfuse(&[
        "run",
        "--ticks",
        "2",
        "--fleet",
        f.to_str().unwrap(),
        "--out",
        d.path().join("ls").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains("stages.fusion.restart = \"always\" needs clock = \"realtime\""),
        "{err}"
    );
}

#[test]
fn inputs_the_fleet_cannot_honour_are_refused_in_plain_words() {
    let d = tempfile::tempdir().unwrap();
    // The world cannot inject a fault: refused, not ignored.
    let f = d.path().join("world.toml");
    std::fs::write(&f, "[stages.world]\nargs = [\"--fault\", \"hang@12\"]\n").unwrap();
    let res = v2xfuse(&[
        "run",
        "--ticks",
        "5",
        "--fleet",
        f.to_str().unwrap(),
        "--out",
        d.path().join("w").to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains("--fault hang@12: the world stage cannot inject faults"),
        "{err}"
    );
    // `fuse`: a gate option of the other gate kind is refused, not ignored.
    let res = v2xfuse(&["fuse", "--gate-kind", "mahalanobis", "--gate", "3"]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(err.contains("--gate 3: the Euclidean gate"), "{err}");
    // Config values that panicked, aborted or ran without end are refused
    // naming the key.
    for (set, key) in [
        ("study.checkpoint_s=1e20", "study.checkpoint_s"),
        ("world.road_length_m=1e12", "road_length_m"),
        ("world.sensing_warmup_s=1e12", "sensing_warmup_s"),
        ("world.record_s=1e12", "record_s"),
    ] {
        let o = d.path().join("bad");
        let res = v2xfuse(&["run", "--set", set, "--force", "--out", o.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&res.stderr).into_owned();
        assert!(!res.status.success(), "{set}");
        assert!(
            err.contains(key) && (err.contains("at most") || err.contains("expected 0..=")),
            "{set}: {err}"
        );
    }
    // A seed above 2^63 - 1 runs end to end (the stages read it back).
    let o = d.path().join("seed");
    v2xfuse_ok(&[
        "run",
        "--ticks",
        "2",
        "--seed",
        "18446744073709551615",
        "--out",
        o.to_str().unwrap(),
    ]);
    let s = read_json(&o.join("summary.json"));
    assert_eq!(s["seed"].as_u64(), Some(u64::MAX), "{}", s["seed"]);
}

/// Issue 17: a command refused at configuration leaves no `--out` behind
/// (`run` created it, with a lock and a FAILED marker, before reading its
/// configuration), and an existing run directory is not touched.
#[test]
fn a_refused_configuration_creates_no_output_directory() {
    let d = tempfile::tempdir().unwrap();
    for (cmd, extra) in [
        ("run", vec!["--set", "world.lanes=3"]),
        ("run", vec!["--set", "fusion.gate_m=0"]),
        ("study", vec!["--set", "world.lanes=3"]),
        ("study", vec!["--scenarios", "V9"]),
        ("sweep", vec!["--vary", "world.lanes=3,5"]),
    ] {
        let out = d.path().join(format!("{cmd}-{}", extra.join("-")));
        let o = out.to_str().unwrap();
        let mut args = vec![cmd, "--out", o];
        args.extend(extra.iter().copied());
        let res = v2xfuse(&args);
        let err = String::from_utf8_lossy(&res.stderr).into_owned();
        assert!(!res.status.success(), "{args:?} succeeded");
        assert!(!err.is_empty(), "{args:?}: no message");
        assert!(!out.exists(), "{args:?} left {}", out.display());
    }
    // An earlier run's directory: a refused run leaves it as it was.
    let out = d.path().join("earlier");
    let o = out.to_str().unwrap();
    v2xfuse_ok(&["run", "--ticks", "2", "--out", o]);
    let before = std::fs::read_to_string(out.join("summary.json")).unwrap();
    let res = v2xfuse(&["run", "--ticks", "2", "--out", o, "--set", "world.lanes=3"]);
    assert!(!res.status.success());
    assert_eq!(
        std::fs::read_to_string(out.join("summary.json")).unwrap(),
        before
    );
    assert!(!out.join("FAILED").exists());
}
