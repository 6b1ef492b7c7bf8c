//! End-to-end tests of the multi-process pipeline (`v2xfuse run`, issue 7):
//! real stage processes over iceoryx2, each run under its own prefix (the
//! launcher draws a unique one), so the tests run in parallel.

use std::path::Path;

use e2e_tests::{read_json, v2xfuse, v2xfuse_ok};

/// The run's iceoryx2 prefix, printed by `v2xfuse run`.
fn prefix_of(stdout: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("iceoryx2 prefix "))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("no prefix line in {stdout}"))
        .to_string()
}

/// No file of the run remains in /dev/shm or under its root.
fn assert_clean(prefix: &str) {
    let run = transport::RunConfig::new(prefix.to_string()).unwrap();
    let left = transport::remaining_files(&run).unwrap();
    assert!(left.is_empty(), "files of {prefix} remain: {left:?}");
}

fn run(out: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let o = out.to_str().unwrap();
    let mut args = vec!["run", "--out", o];
    args.extend_from_slice(extra);
    let res = v2xfuse_ok(&args);
    let stdout = String::from_utf8_lossy(&res.stdout).into_owned();
    (read_json(&out.join("summary.json")), stdout)
}

/// The in-process run of `v2xfuse run`'s default fleet (V4, high noise)
/// through the launcher library, with the configuration `--ticks` and
/// `--seed` give; `threaded`: a thread per stage.
fn in_process(ticks: u64, seed: u64, threaded: bool) -> serde_json::Value {
    let sets = [
        format!("study.seed={seed}"),
        format!("world.record_s={:?}", ticks as f64 / 10.0),
    ];
    let cfg = launcher::config::Config::load(None, &sets).unwrap();
    let fleet = launcher::fleet::Fleet::default();
    let s =
        launcher::pipeline::run_in_process(&cfg, fleet.scenario, fleet.noise, threaded).unwrap();
    assert_eq!(s.runs, 1);
    serde_json::to_value(&s).unwrap()
}

/// Results and V2X statistics (the numbers; config and provenance differ).
fn numbers(s: &serde_json::Value) -> (serde_json::Value, serde_json::Value) {
    (s["results"].clone(), s["v2x"].clone())
}

#[test]
fn lockstep_processes_equal_in_process_and_leave_nothing() {
    let d = tempfile::tempdir().unwrap();
    let common = ["--ticks", "150", "--seed", "11"];
    let (multi, stdout) = run(&d.path().join("multi"), &common);
    let single = in_process(150, 11, false);
    assert_eq!(multi["runs"], 1);
    assert_eq!(numbers(&multi), numbers(&single));
    // A thread per stage (`--in-process --threads`): the same numbers.
    let threaded = in_process(150, 11, true);
    assert_eq!(threaded["provenance"]["mode"], "threads");
    assert_eq!(numbers(&threaded), numbers(&single));
    assert_eq!(multi["provenance"]["mode"], "processes");
    assert_clean(&prefix_of(&stdout));
    // Two shards give the same numbers too (order-independent merge).
    let mut sharded = common.to_vec();
    sharded.extend(["--shards", "2"]);
    let (two, stdout) = run(&d.path().join("two"), &sharded);
    assert_eq!(numbers(&two), numbers(&single));
    assert_clean(&prefix_of(&stdout));
    let lat = read_json(&d.path().join("two/latency.json"));
    assert_eq!(lat["processes"]["sensing-1"]["ticks"], 160);
    assert_eq!(lat["processes"]["eval"]["rejected"], 0);
    assert_eq!(lat["processes"]["eval"]["gaps"], 0);
    // Lockstep: no input ever arrives after its tick was worked on.
    for p in ["sensing-0", "sensing-1", "channel", "fusion", "eval"] {
        assert_eq!(lat["processes"][p]["late_inputs"], 0, "{p}");
        assert_eq!(lat["processes"][p]["incomplete_ticks"], 0, "{p}");
    }
}

#[test]
fn realtime_ten_seconds_completes_every_tick_with_latency_of_every_stage() {
    let d = tempfile::tempdir().unwrap();
    // 10 warm-up ticks + 90 recorded = 100 ticks = 10 s at 10 Hz.
    let (summary, stdout) = run(
        d.path(),
        &["--clock", "realtime", "--ticks", "90", "--seed", "5"],
    );
    assert_eq!(summary["runs"], 1);
    let lat = read_json(&d.path().join("latency.json"));
    assert_eq!(lat["clock"], "realtime");
    for stage in ["world", "sensing", "channel", "fusion", "eval"] {
        let s = &lat["stages"][stage];
        assert_eq!(s["processing"]["count"], 100, "{stage}: {s}");
        for q in ["p50_us", "p90_us", "p99_us", "p99_9_us", "max_us"] {
            assert!(s["processing"][q].as_f64().unwrap() > 0.0, "{stage} {q}");
        }
        assert!(
            d.path()
                .join("latency")
                .join(format!("{stage}.hlog"))
                .exists()
        );
    }
    assert_eq!(lat["stages"]["eval"]["end_to_end"]["count"], 100);
    for p in ["world", "sensing-0", "channel", "fusion", "eval"] {
        let c = &lat["processes"][p];
        assert_eq!(c["ticks"], 100, "{p}: {c}");
        // Deadline misses depend on the machine's load: reported, and
        // checked by the benchmark, never asserted here (no wall-clock
        // assertions in tests).
        assert!(c["deadline_misses"].is_u64());
    }
    assert_clean(&prefix_of(&stdout));
}

#[test]
fn fusion_swaps_by_argument_and_by_binary() {
    let d = tempfile::tempdir().unwrap();
    let ticks = ["--ticks", "60", "--seed", "2"];
    // 1. The same binary with another association, by argument.
    let fleet = d.path().join("hungarian.toml");
    std::fs::write(
        &fleet,
        "[stages.fusion]\nargs = [\"--association\", \"hungarian\"]\n",
    )
    .unwrap();
    let mut a = ticks.to_vec();
    a.extend(["--fleet", fleet.to_str().unwrap()]);
    let (hung, stdout) = run(&d.path().join("hung"), &a);
    assert_clean(&prefix_of(&stdout));
    let mut e = ticks.to_vec();
    e.push("--in-process");
    let (normal, _) = run(&d.path().join("normal"), &e);
    // Only the ego's fusion changed (the CAVs' own fusion in the sensing
    // shards keeps `greedy`), so the numbers differ from the default run.
    assert_ne!(numbers(&hung), numbers(&normal));
    assert_eq!(hung["results"][0]["scenario"], "V4");
    // 2. Another binary: pass-through fusion (every track its own object).
    let pass = e2e_tests::bin("v2xfuse-fusion-passthrough");
    let fleet = d.path().join("pass.toml");
    std::fs::write(
        &fleet,
        format!("[stages.fusion]\nexe = {:?}\n", pass.to_str().unwrap()),
    )
    .unwrap();
    let mut c = ticks.to_vec();
    c.extend(["--fleet", fleet.to_str().unwrap()]);
    let (passed, stdout) = run(&d.path().join("pass"), &c);
    assert_clean(&prefix_of(&stdout));
    let clusters = |s: &serde_json::Value| s["results"][0]["clusters_per_bin"].as_f64().unwrap();
    // Without association every object is reported once per source that
    // sees it: more clusters than fused objects.
    assert!(
        clusters(&passed) > 1.5 * clusters(&normal),
        "{} vs {}",
        clusters(&passed),
        clusters(&normal)
    );
}

#[test]
fn failed_runs_report_the_stage_and_leave_no_files() {
    let d = tempfile::tempdir().unwrap();
    for (name, body) in [
        // A stage that rejects its arguments (exits before readiness).
        (
            "badarg",
            "[stages.fusion]\nargs = [\"--association\", \"nonesuch\"]\n".to_string(),
        ),
        // A stage executable that exits with an error at once.
        (
            "false",
            "[stages.channel]\nexe = \"/bin/false\"\n".to_string(),
        ),
    ] {
        let fleet = d.path().join(format!("{name}.toml"));
        std::fs::write(&fleet, body).unwrap();
        let out = d.path().join(name);
        let res = v2xfuse(&[
            "run",
            "--ticks",
            "5",
            "--fleet",
            fleet.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(!res.status.success(), "{name} should fail");
        let err = String::from_utf8_lossy(&res.stderr);
        assert!(err.contains("exited early"), "{name}: {err}");
        let prefix = err
            .lines()
            .find_map(|l| l.split("prefix ").nth(1))
            .map(|p| p.split_whitespace().next().unwrap_or("").to_string());
        let prefix = prefix.unwrap_or_else(|| panic!("{name}: no prefix in {err}"));
        assert_clean(&prefix);
    }
}

/// Issue 16: after warm-up the tick loops of the sensing, channel, fusion
/// and eval processes allocate nothing. Each stage binary counts its heap
/// allocations (a counting global allocator, `stage_runtime::alloc`) from
/// the end of tick `ALLOC_WARMUP_TICKS` to its last tick and reports them in
/// `stats/<process>.json`. The count is of the whole process, so it covers
/// the runtime, the transport and the stage step alike, except what
/// iceoryx2 0.10 allocates inside its loan call (one small shared state
/// per loaned sample, no way to pool it): that is counted apart and must
/// not exceed one per loan.
///
/// Shown to fail: while a fusion cluster's member list could still grow
/// (`Cluster::add` reserving 16 more when full) it failed with "fusion: 1
/// allocations in 29 steady-state ticks"; before the loans were counted
/// apart and the eval process's buffers sized, seed 3 gave sensing 4141,
/// channel 1723, fusion 59 and eval 1038. Now (seed 3, 29 ticks): none,
/// with 3921, 1723, 58 and 29 loans and as many allocations inside them.
#[test]
fn steady_state_tick_loops_allocate_nothing() {
    let d = tempfile::tempdir().unwrap();
    // 10 warm-up + 40 recorded ticks: 29 ticks after tick 20.
    let (_, stdout) = run(&d.path().join("a"), &["--ticks", "40", "--seed", "3"]);
    assert_clean(&prefix_of(&stdout));
    for p in ["sensing-0", "channel", "fusion", "eval"] {
        let s = read_json(&d.path().join(format!("a/stats/{p}.json")));
        assert_eq!(s["allocations_counted"], true, "{p} counts allocations");
        let ticks = s["steady_ticks"].as_u64().unwrap();
        assert!(ticks >= 25, "{p}: {ticks} steady-state ticks");
        let n = s["steady_allocations"].as_u64().unwrap();
        assert_eq!(n, 0, "{p}: {n} allocations in {ticks} steady-state ticks");
        let loans = s["steady_loans"].as_u64().unwrap();
        let in_loans = s["steady_loan_allocations"].as_u64().unwrap();
        assert!(loans >= ticks, "{p}: {loans} loans in {ticks} ticks");
        assert!(
            in_loans <= loans,
            "{p}: {in_loans} allocations inside {loans} iceoryx2 loans"
        );
    }
}

/// Eight sensing shards (the documented maximum) run and give the
/// in-process numbers: every marker topic admits all twelve processes.
#[test]
fn eight_shards_equal_in_process() {
    let d = tempfile::tempdir().unwrap();
    let common = ["--ticks", "20", "--seed", "4"];
    let mut eight = common.to_vec();
    eight.extend(["--shards", "8"]);
    let (multi, stdout) = run(&d.path().join("eight"), &eight);
    assert_clean(&prefix_of(&stdout));
    assert_eq!(numbers(&multi), numbers(&in_process(20, 4, false)));
}
