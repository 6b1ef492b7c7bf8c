//! End-to-end tests of `v2xfuse study` (issue 6): determinism across
//! `--jobs`, and invariants of a small study that hold whatever the tuning.

use e2e_tests::{read_json, v2xfuse_ok};
use serde_json::Value;

fn study(dir: &std::path::Path, extra: &[&str]) -> Value {
    let out = dir.to_str().unwrap();
    let mut args = vec!["study", "--quiet", "--out", out];
    args.extend_from_slice(extra);
    v2xfuse_ok(&args);
    read_json(&dir.join("summary.json"))
}

fn row<'a>(s: &'a Value, scenario: &str, noise: &str) -> &'a Value {
    s["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["scenario"] == scenario && r["noise"] == noise)
        .unwrap_or_else(|| panic!("no row {scenario}/{noise}"))
}

fn oar(r: &Value) -> Vec<(f64, f64)> {
    r["oar"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| (b["bin_m"][0].as_f64().unwrap(), b["oar"].as_f64().unwrap()))
        .collect()
}

#[test]
fn same_numbers_for_any_jobs() {
    let d = tempfile::tempdir().unwrap();
    let args = [
        "--runs",
        "3",
        "--seed",
        "11",
        "--scenarios",
        "O2,V2,V4",
        "--noise",
        "high",
    ];
    let mut a1 = args.to_vec();
    a1.extend(["--jobs", "1"]);
    let mut a2 = args.to_vec();
    a2.extend(["--jobs", "2"]);
    let s1 = study(&d.path().join("j1"), &a1);
    let s2 = study(&d.path().join("j2"), &a2);
    assert_eq!(s1["runs"], 3);
    assert_eq!(
        s1["results"], s2["results"],
        "results differ between --jobs 1 and 2"
    );
    assert_eq!(s1["v2x"], s2["v2x"]);
    // And a different seed gives different numbers (the test can fail).
    let mut a3 = a1.clone();
    a3[3] = "12";
    let s3 = study(&d.path().join("j3"), &a3);
    assert_ne!(s1["results"], s3["results"]);
}

#[test]
fn small_study_invariants() {
    let d = tempfile::tempdir().unwrap();
    let s = study(d.path(), &["--runs", "3", "--seed", "5"]);
    assert_eq!(s["results"].as_array().unwrap().len(), 12);
    for noise in ["low", "high"] {
        let o1 = oar(row(&s, "O1", noise));
        let o2 = oar(row(&s, "O2", noise));
        let v1 = oar(row(&s, "V1", noise));
        // Onboard sensors see 200 m: without noise nothing is matched beyond.
        for &(lo, v) in &o1 {
            if lo >= 200.0 {
                assert_eq!(v, 0.0, "O1 {noise} OAR {v} at {lo} m");
            }
        }
        // With noise a track of a vehicle just inside 200 m may be matched to
        // a neighbour just outside (one-to-one assignment, docs/eval.md), but
        // never far beyond.
        for &(lo, v) in &o2 {
            if lo >= 300.0 {
                assert_eq!(v, 0.0, "O2 {noise} OAR {v} at {lo} m");
            }
        }
        for (b1, bo) in v1.iter().zip(&o1) {
            assert!(
                b1.1 >= bo.1,
                "V1 OAR {} < O1 OAR {} at {} m",
                b1.1,
                bo.1,
                b1.0
            );
        }
        // V3 (packet loss) never beats V2 (no loss) at the far bin.
        let v2 = oar(row(&s, "V2", noise));
        let v3 = oar(row(&s, "V3", noise));
        assert!(
            v3[9].1 <= v2[9].1 + 1e-12,
            "V3 {} > V2 {} at 450-500 m",
            v3[9].1,
            v2[9].1
        );
        // V1: no errors at all, so (almost) no ghosts.
        let g = row(&s, "V1", noise)["ghosts_per_tick"].as_f64().unwrap();
        assert!(g < 0.05, "V1 ghosts per tick {g}");
    }
    // V2 at low noise is within 0.01 of V1 in every bin.
    let v1 = oar(row(&s, "V1", "low"));
    let v2 = oar(row(&s, "V2", "low"));
    for (a, b) in v1.iter().zip(&v2) {
        assert!(
            (a.1 - b.1).abs() <= 0.01,
            "V2 low {} vs V1 {} at {} m",
            b.1,
            a.1,
            a.0
        );
    }
    // Outputs exist.
    for f in [
        "summary.json",
        "oar.csv",
        "oar_low.svg",
        "oar_high.png",
        "loc_error.svg",
        "clusters_high.png",
    ] {
        assert!(d.path().join(f).exists(), "{f} missing");
    }
    // The effective config is recorded.
    assert_eq!(s["config"]["fusion"]["gate_m"], 5.0);
}

#[test]
fn bad_command_line_values_are_errors_naming_them() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().to_str().unwrap();
    for (args, needle) in [
        (
            vec!["study", "--out", out, "--set", "fusion.gate_mm=3"],
            "gate_mm",
        ),
        (vec!["study", "--out", out, "--scenarios", "V9"], "V9"),
        (vec!["study", "--out", out, "--set", "sensing.q=-1"], "q"),
        (vec!["study", "--out", out, "--runs", "0"], "runs"),
    ] {
        let o = e2e_tests::v2xfuse(&args);
        assert!(!o.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(needle),
            "{args:?}: error does not name {needle}: {err}"
        );
    }
    assert!(!d.path().join("summary.json").exists());
}

#[test]
fn interrupted_study_resumes_to_the_same_numbers() {
    // A study killed with SIGKILL mid-way (checkpoint after every run),
    // resumed with --resume, gives exactly the numbers of an uninterrupted
    // study; a resume with another configuration is refused naming the key.
    let d = tempfile::tempdir().unwrap();
    let args = [
        "--runs",
        "10",
        "--seed",
        "11",
        "--scenarios",
        "O2,V4",
        "--noise",
        "high",
        "--jobs",
        "2",
    ];
    let whole = study(&d.path().join("whole"), &args);
    let out = d.path().join("resumed");
    let cp_path = out.join("checkpoint.json");
    let mut first: Vec<&str> = vec!["study", "--quiet", "--out", out.to_str().unwrap()];
    first.extend_from_slice(&args);
    first.extend(["--set", "study.checkpoint_s=0"]);
    let child = std::process::Command::new(e2e_tests::bin("v2xfuse"))
        .args(&first)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id();
    let mut guard = e2e_tests::ChildGuard::new(child);
    let t0 = std::time::Instant::now();
    let merged_at_kill = loop {
        let merged = std::fs::read_to_string(&cp_path)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .and_then(|v| v["merged"].as_u64());
        if let Some(m) = merged.filter(|&m| m >= 2) {
            let st = std::process::Command::new("sh")
                .args(["-c", &format!("kill -9 {pid}")])
                .status()
                .unwrap();
            assert!(st.success());
            break m;
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(120),
            "no checkpoint with 2 runs appeared"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    let status = guard.0.take().unwrap().wait().unwrap();
    assert!(!status.success(), "the study should have been killed");
    assert!(merged_at_kill < 10, "killed after the end");
    assert!(
        !out.join("summary.json").exists(),
        "a killed study wrote a summary"
    );
    // Another seed: refused, naming the key; the checkpoint stays.
    let o = out.to_str().unwrap();
    let mut wrong = vec!["study", "--quiet", "--resume", "--out", o];
    wrong.extend_from_slice(&args);
    assert_eq!(wrong[8], "11");
    wrong[8] = "12";
    let res = e2e_tests::v2xfuse(&wrong);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success());
    assert!(err.contains("study.seed"), "{err}");
    assert!(cp_path.exists());
    // A copy whose accumulators are kept but whose run count says 0 (a
    // well-formed but edited checkpoint: resuming from it would count those
    // runs twice): refused by its digest, naming the file (issue 17; the
    // unit test `edited_checkpoint_is_refused_and_config_change_named`
    // shows that the same edit sealed again does change the numbers).
    let tampered = d.path().join("tampered");
    std::fs::create_dir_all(&tampered).unwrap();
    let mut cp: Value = read_json(&cp_path);
    cp["merged"] = Value::from(0u64);
    std::fs::write(tampered.join("checkpoint.json"), cp.to_string()).unwrap();
    // The same configuration: resumed, the same numbers as the whole run.
    let mut again = vec!["study", "--quiet", "--resume", "--out", o];
    again.extend_from_slice(&args);
    let res = e2e_tests::v2xfuse_ok(&again);
    let err = String::from_utf8_lossy(&res.stderr);
    let merged: u64 = err
        .split("resuming from ")
        .nth(1)
        .and_then(|r| r.split(": ").nth(1))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resume line in {err}"));
    assert!(merged >= merged_at_kill && merged < 10, "{err}");
    let resumed = read_json(&out.join("summary.json"));
    assert_eq!(resumed["runs"], 10);
    assert_eq!(resumed["results"], whole["results"]);
    assert_eq!(resumed["v2x"], whole["v2x"]);
    assert!(!cp_path.exists(), "checkpoint left after a finished study");
    let t = tampered.to_str().unwrap();
    let mut tam = vec!["study", "--quiet", "--resume", "--out", t];
    tam.extend_from_slice(&args);
    let res = e2e_tests::v2xfuse(&tam);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        !res.status.success(),
        "an edited checkpoint was resumed: {err}"
    );
    assert!(
        err.contains("checkpoint.json") && err.contains("edited or damaged"),
        "{err}"
    );
    assert!(!tampered.join("summary.json").exists());
}

/// Every number of `value`, with its path (for the comparisons below).
fn numbers(v: &Value, path: String, out: &mut Vec<(String, f64)>) {
    match v {
        Value::Number(n) => out.push((path, n.as_f64().unwrap())),
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numbers(x, format!("{path}[{i}]"), out);
            }
        }
        Value::Object(o) => {
            for (k, x) in o {
                numbers(x, format!("{path}.{k}"), out);
            }
        }
        _ => {}
    }
}

/// Issue 18: the default perceiver selection (`study.perceiver_radius_m`
/// absent: the CAVs that come within `Config::perceiver_reach_m` of the
/// ego at a recorded tick, and the ego's fusion of the CPM objects within
/// `Config::cpm_window_m` only) changes no region metric against
/// simulating and fusing everything (radius 0): every number of `results`
/// and `v2x` within 1e-6, the localisation error included (its population
/// is the evaluated region).
#[test]
fn default_perceiver_selection_changes_no_metric() {
    let d = tempfile::tempdir().unwrap();
    let args = ["--runs", "3", "--seed", "5"];
    let derived = study(&d.path().join("derived"), &args);
    let mut all = args.to_vec();
    all.extend(["--set", "study.perceiver_radius_m=0"]);
    let every = study(&d.path().join("every"), &all);
    assert!(
        derived["config"]["study"]
            .get("perceiver_radius_m")
            .is_none()
    );
    for (key, at_least) in [("results", 1000), ("v2x", 40)] {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        numbers(&derived[key], key.into(), &mut a);
        numbers(&every[key], key.into(), &mut b);
        assert_eq!(a.len(), b.len(), "{key}: different shapes");
        assert!(a.len() >= at_least, "{key}: {} numbers compared", a.len());
        for ((pa, x), (pb, y)) in a.iter().zip(&b) {
            assert_eq!(pa, pb);
            assert!(
                (x - y).abs() <= 1e-6 * x.abs().max(1.0),
                "{pa}: {x} with the default selection, {y} with every CAV"
            );
        }
    }
}
