//! Fault injection across processes (`--fault` of every stage process,
//! docs/pipeline.md "fault injection"): a stage that crashes or hangs mid-run
//! fails the run with an error naming it, and the launcher leaves no stage
//! process and no shared-memory file behind; a garbage message is rejected
//! at the receiving boundary, counted, and changes no result. Each run has
//! its own prefix, so these tests run in parallel with the others.

use std::path::Path;
use std::time::{Duration, Instant};

use e2e_tests::{child_named, processes_with, read_json, v2xfuse, v2xfuse_ok};

/// The run's iceoryx2 prefix, from the launcher's output.
fn prefix_in(text: &str) -> String {
    text.lines()
        .find_map(|l| l.split("prefix ").nth(1))
        .and_then(|p| p.split_whitespace().next())
        .map(|p| p.trim_end_matches([',', ';', ')']).to_string())
        .unwrap_or_else(|| panic!("no prefix in {text}"))
}

/// No process of the run is left (allowing the kernel a moment to finish
/// killed ones), and no file of the run remains.
fn assert_nothing_left(prefix: &str) {
    let t0 = Instant::now();
    let mut left = processes_with(prefix);
    while !left.is_empty() && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(50));
        left = processes_with(prefix);
    }
    assert!(
        left.is_empty(),
        "processes of {prefix} still running: {left:?}"
    );
    let run = transport::RunConfig::new(prefix.to_string()).unwrap();
    let files = transport::remaining_files(&run).unwrap();
    assert!(files.is_empty(), "files of {prefix} remain: {files:?}");
}

fn fleet(dir: &Path, name: &str, body: &str) -> String {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, body).unwrap();
    p.to_string_lossy().into_owned()
}

/// Runs `v2xfuse run` expecting failure; returns stderr.
fn run_failing(out: &Path, fleet: &str) -> String {
    let res = v2xfuse(&[
        "run",
        "--ticks",
        "60",
        "--seed",
        "4",
        "--fleet",
        fleet,
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success(), "the run should fail: {err}");
    err
}

#[test]
fn crash_mid_run_fails_naming_the_stage_and_leaves_nothing() {
    let d = tempfile::tempdir().unwrap();
    for stage in ["fusion", "sensing"] {
        let f = fleet(
            d.path(),
            stage,
            &format!("[stages.{stage}]\nargs = [\"--fault\", \"crash@30\"]\n"),
        );
        let err = run_failing(&d.path().join(stage), &f);
        let name = if stage == "sensing" {
            "sensing-0"
        } else {
            stage
        };
        assert!(
            err.contains(&format!("stage {name} exited early")),
            "{stage}: {err}"
        );
        // The stage's own log says why (the injected crash at tick 30).
        assert!(err.contains("injected fault: crash at tick 30"), "{err}");
        assert_nothing_left(&prefix_in(&err));
    }
}

#[test]
fn hung_stage_is_detected_killed_and_named() {
    let d = tempfile::tempdir().unwrap();
    let f = fleet(
        d.path(),
        "hang",
        "timeout_ms = 3000\ngrace_ms = 500\n[stages.channel]\nargs = [\"--fault\", \"hang@30\"]\n",
    );
    let t0 = Instant::now();
    let err = run_failing(&d.path().join("hang"), &f);
    assert!(err.contains("no progress for 3000 ms"), "{err}");
    // The channel finished tick 29 and never 30; what waits on it (fusion,
    // eval) stops at 29 too, while sensing got to 30.
    assert!(err.contains("channel 29"), "{err}");
    assert!(err.contains("sensing-0 30"), "{err}");
    // Detected by the timeout, not after the whole run's worth of waiting.
    assert!(t0.elapsed() < Duration::from_secs(60), "{:?}", t0.elapsed());
    assert_nothing_left(&prefix_in(&err));
}

#[test]
fn garbage_marker_is_rejected_counted_and_changes_nothing() {
    let d = tempfile::tempdir().unwrap();
    let f = fleet(
        d.path(),
        "garbage",
        "[stages.sensing]\nargs = [\"--fault\", \"garbage@30\"]\n",
    );
    let common = ["run", "--ticks", "60", "--seed", "4"];
    let bad = d.path().join("bad");
    let mut a = common.to_vec();
    a.extend(["--fleet", &f, "--out", bad.to_str().unwrap()]);
    let res = v2xfuse_ok(&a);
    let stdout = String::from_utf8_lossy(&res.stdout).into_owned();
    let clean = d.path().join("clean");
    let mut b = common.to_vec();
    b.extend(["--in-process", "--out", clean.to_str().unwrap()]);
    v2xfuse_ok(&b);
    let (x, y) = (
        read_json(&bad.join("summary.json")),
        read_json(&clean.join("summary.json")),
    );
    assert_eq!(x["results"], y["results"]);
    assert_eq!(x["v2x"], y["v2x"]);
    // Every subscriber of sensing's markers (channel, fusion, eval)
    // rejected the one bad sample; nothing else was rejected.
    let lat = read_json(&bad.join("latency.json"));
    for p in ["channel", "fusion", "eval"] {
        assert_eq!(lat["processes"][p]["rejected"], 1, "{p}: {lat}");
    }
    assert_eq!(lat["processes"]["sensing-0"]["rejected"], 0, "{lat}");
    assert_nothing_left(&prefix_in(&stdout));
}

#[test]
fn stage_killed_with_sigkill_fails_the_run_and_its_files_are_removed() {
    // A real-time run (10 s of ticks) whose fusion process is killed with
    // SIGKILL from outside once it runs: no clean-up in the victim, so its
    // node and shared memory stay behind until the launcher's dead-node
    // clean-up removes them.
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("killed");
    let child = std::process::Command::new(e2e_tests::bin("v2xfuse"))
        .args([
            "run", "--clock", "realtime", "--ticks", "100", "--seed", "6",
        ])
        .args(["--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let launcher = child.id();
    let mut guard = e2e_tests::ChildGuard::new(child);
    let t0 = Instant::now();
    let victim = loop {
        if let Some(p) = child_named(launcher, "v2xfuse-fusion") {
            // Let it get going (the world starts after every stage is ready).
            std::thread::sleep(Duration::from_millis(1500));
            break p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "fusion never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    // The shell's built-in kill (no procps needed).
    let status = std::process::Command::new("sh")
        .args(["-c", &format!("kill -9 {victim}")])
        .status()
        .unwrap();
    assert!(status.success());
    let res = guard.0.take().unwrap().wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success(), "the run should fail: {err}");
    assert!(err.contains("stage fusion exited early"), "{err}");
    assert!(err.contains("SIGKILL"), "{err}");
    assert_nothing_left(&prefix_in(&err));
}

/// Mean OAR over the bins from 250 m on (only V2X objects reach there).
fn far_oar(summary: &serde_json::Value) -> f64 {
    let bins = summary["results"][0]["oar"].as_array().unwrap();
    let far: Vec<f64> = bins
        .iter()
        .filter(|b| b["bin_m"][0].as_f64().unwrap() >= 250.0)
        .map(|b| b["oar"].as_f64().unwrap())
        .collect();
    far.iter().sum::<f64>() / far.len() as f64
}

#[test]
fn lagging_cpms_are_predicted_or_dropped_as_configured() {
    // From tick 10 (the first recorded one) the channel delivers every CPM
    // one tick late. Fusion with temporal alignment by timestamp: with
    // `late_policy = predict` it keeps each late CPM and predicts it to the
    // next tick (docs/model.md §5.1); with `drop` the ego has its own sensors
    // only, so nothing beyond their 200 m is known.
    let d = tempfile::tempdir().unwrap();
    let f = fleet(
        d.path(),
        "lag",
        "[stages.channel]\nargs = [\"--fault\", \"lag@10\"]\n",
    );
    let run = |name: &str, extra: &[&str]| {
        let out = d.path().join(name);
        let mut a = vec![
            "run",
            "--ticks",
            "40",
            "--seed",
            "4",
            "--set",
            "fusion.temporal=\"timestamp\"",
        ];
        a.extend_from_slice(extra);
        a.extend(["--out", out.to_str().unwrap()]);
        let res = v2xfuse_ok(&a);
        assert_nothing_left(&prefix_in(&String::from_utf8_lossy(&res.stdout)));
        (
            read_json(&out.join("summary.json")),
            read_json(&out.join("latency.json")),
        )
    };
    let (clean, _) = run("clean", &[]);
    let (pred, lat_p) = run(
        "predict",
        &["--fleet", &f, "--set", "fusion.late_policy=\"predict\""],
    );
    let (drop, lat_d) = run(
        "drop",
        &["--fleet", &f, "--set", "fusion.late_policy=\"drop\""],
    );
    let used = |l: &serde_json::Value| l["processes"]["fusion"]["late_used"].as_u64().unwrap();
    let late = |l: &serde_json::Value| l["processes"]["fusion"]["late_inputs"].as_u64().unwrap();
    // Every recorded tick after the first used the previous tick's CPMs
    // (tens per tick); with drop none was used, all were counted late.
    assert!(used(&lat_p) > 39 * 10, "{}", lat_p["processes"]["fusion"]);
    assert_eq!(used(&lat_d), 0);
    assert!(late(&lat_d) > 39 * 10 && late(&lat_p) >= used(&lat_p));
    let (c, p, dr) = (far_oar(&clean), far_oar(&pred), far_oar(&drop));
    assert_eq!(dr, 0.0, "dropped: no V2X object at all");
    assert!(c > 0.5, "clean far OAR {c}");
    // Predicted one tick (0.1 s) forward, the late CPMs keep nearly all of
    // the awareness (the first recorded tick has none: 1 of 40).
    assert!(p > c - 0.1, "predicted {p} vs clean {c}");
}
