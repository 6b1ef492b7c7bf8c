//! The Slurm end-to-end test (issue 20): `v2xfuse slurm study` submits a
//! 4-shard job array of a small study and its merge job to a real Slurm
//! controller; the merged `summary.json` equals the same study run
//! locally, value for value. A task that fails cancels the merge job;
//! `v2xfuse merge` names the missing shard, and the shard rerun alone
//! through the array script completes the campaign with the same numbers.
//!
//! Needs a Slurm controller (`.ci/slurm-up` starts a one-node one). Where
//! none answers the test says so and passes without running; with
//! `CI=true` it fails instead.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use e2e_tests::{read_json, v2xfuse, v2xfuse_ok};

/// Whether a Slurm controller answers (`sinfo` lists a node within 20 s;
/// sinfo itself retries for a minute when it finds no configuration).
fn controller() -> Result<(), String> {
    use std::process::Stdio;
    let child = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("sinfo: {e}"))?;
    let mut child = e2e_tests::ChildGuard::new(child);
    let started = Instant::now();
    loop {
        let c = child.0.as_mut().expect("child");
        if c.try_wait().map_err(|e| format!("sinfo: {e}"))?.is_some() {
            break;
        }
        if started.elapsed() > Duration::from_secs(20) {
            return Err("sinfo did not answer within 20 s".into());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = child
        .0
        .take()
        .expect("child")
        .wait_with_output()
        .map_err(|e| format!("sinfo: {e}"))?;
    if !o.status.success() {
        return Err(format!(
            "sinfo failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ));
    }
    if String::from_utf8_lossy(&o.stdout).trim().is_empty() {
        return Err("sinfo lists no node".into());
    }
    Ok(())
}

/// Whether the Slurm tests can run: a controller answers. Without one the
/// test says so and is skipped, unless `CI=true`, where it fails.
fn slurm_or_skip() -> bool {
    match controller() {
        Ok(()) => true,
        Err(why) if std::env::var("CI").as_deref() == Ok("true") => {
            panic!("CI=true but no Slurm controller answers ({why}); .ci/slurm-up starts one")
        }
        Err(why) => {
            eprintln!(
                "skipped: no Slurm controller answers ({why}); run .ci/slurm-up to start one"
            );
            false
        }
    }
}

/// Cancels the test's jobs when the test ends, even when it fails.
struct Jobs(Vec<String>);

impl Drop for Jobs {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            let _ = Command::new("scancel").args(&self.0).output();
        }
    }
}

/// Waits until none of `ids` is queued or running (at most `limit`).
fn wait_for(ids: &[String], limit: Duration, logs: &Path) {
    let started = Instant::now();
    loop {
        let o = Command::new("squeue")
            .args(["-h", "-o", "%i %T", "-j", &ids.join(",")])
            .output()
            .expect("squeue");
        let text = String::from_utf8_lossy(&o.stdout).to_string();
        // squeue fails for ids it no longer knows: the jobs are gone.
        if !o.status.success() || text.trim().is_empty() {
            return;
        }
        if started.elapsed() > limit {
            panic!(
                "jobs {ids:?} still queued after {limit:?}:\n{text}\nlogs:\n{}",
                read_logs(logs)
            );
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn read_logs(dir: &Path) -> String {
    let mut s = String::new();
    if let Ok(rd) = std::fs::read_dir(dir) {
        for e in rd.flatten() {
            s.push_str(&format!(
                "== {}\n{}\n",
                e.path().display(),
                std::fs::read_to_string(e.path()).unwrap_or_default()
            ));
        }
    }
    s
}

fn job_id(stdout: &str, key: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no {key}= in the output of v2xfuse slurm:\n{stdout}"))
        .trim()
        .to_string()
}

#[test]
fn slurm_job_array_merges_to_the_local_study() {
    if !slurm_or_skip() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let flags = [
        "--runs",
        "6",
        "--seed",
        "21",
        "--scenarios",
        "O2,V2,V4",
        "--noise",
        "high",
        "--set",
        "world.record_s=1.0",
    ];
    let out = d.path().join("cluster");
    let out_s = out.to_str().unwrap();
    let mut args = vec!["slurm", "study"];
    args.extend(flags);
    args.extend(["--out", out_s, "--shards", "4", "--time", "00:10:00"]);
    let o = v2xfuse_ok(&args);
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let array = job_id(&stdout, "array_job_id");
    let merge = job_id(&stdout, "merge_job_id");
    let jobs = Jobs(vec![array, merge]);
    let logs = out.join("slurm/logs");
    wait_for(&jobs.0, Duration::from_secs(300), &logs);
    let summary = out.join("summary.json");
    assert!(
        summary.exists(),
        "the merge job wrote no summary.json; logs:\n{}",
        read_logs(&logs)
    );
    // Every task wrote its part and log; the merge read all four.
    for i in 0..4 {
        assert!(out.join(format!("parts/shard-{i}/part.json")).exists());
        assert!(logs.join(format!("shard-{i}.out")).exists());
    }
    let merged = read_json(&summary);

    let local = d.path().join("local");
    let mut args = vec!["study", "--quiet", "--out", local.to_str().unwrap()];
    args.extend(flags);
    v2xfuse_ok(&args);
    let alone = read_json(&local.join("summary.json"));
    assert_eq!(merged["runs"], 6);
    assert_eq!(merged["results"], alone["results"]);
    assert_eq!(merged["v2x"], alone["v2x"]);
    for f in ["oar.csv", "oar_high.png", "loc_error.svg"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
}

/// A task that fails (its output directory is taken by a file): the merge
/// job is cancelled, `v2xfuse merge` names the missing shard, and the shard
/// rerun alone with the array script completes the campaign.
#[test]
fn slurm_failed_task_rerun_alone_completes_the_campaign() {
    if !slurm_or_skip() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let flags = [
        "--runs",
        "5",
        "--seed",
        "8",
        "--scenarios",
        "O2,V4",
        "--noise",
        "low",
        "--set",
        "world.record_s=1.0",
    ];
    let out = d.path().join("cluster");
    let parts = out.join("parts");
    std::fs::create_dir_all(&parts).unwrap();
    // Task 2 cannot create its output directory: it fails.
    std::fs::write(parts.join("shard-2"), "in the way").unwrap();
    let mut args = vec!["slurm", "study"];
    args.extend(flags);
    args.extend(["--out", out.to_str().unwrap(), "--shards", "3"]);
    let o = v2xfuse_ok(&args);
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    let array = job_id(&stdout, "array_job_id");
    let merge = job_id(&stdout, "merge_job_id");
    let mut jobs = Jobs(vec![array, merge.clone()]);
    let logs = out.join("slurm/logs");
    wait_for(&jobs.0, Duration::from_secs(300), &logs);
    assert!(
        !out.join("summary.json").exists(),
        "merged despite a failed task"
    );
    let state = Command::new("scontrol")
        .args(["show", "job", &merge])
        .output()
        .unwrap();
    let state = String::from_utf8_lossy(&state.stdout);
    assert!(state.contains("JobState=CANCELLED"), "{state}");
    let log = std::fs::read_to_string(logs.join("shard-2.out")).unwrap();
    assert!(log.contains("shard-2"), "{log}");
    // The merge names the failed shard and its runs.
    let parts_s = parts.to_str().unwrap();
    let out_s = out.to_str().unwrap();
    let o = v2xfuse(&["merge", parts_s, "--out", out_s]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("shard 2/3 is missing (runs 2)"), "{err}");
    // Rerun shard 2 alone with the array script, then merge again.
    std::fs::remove_file(parts.join("shard-2")).unwrap();
    let script = out.join("slurm/shards.sbatch");
    let o = Command::new("sbatch")
        .args(["--parsable", "--array=2", script.to_str().unwrap()])
        .output()
        .expect("sbatch");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rerun = String::from_utf8_lossy(&o.stdout)
        .trim()
        .split(';')
        .next()
        .unwrap()
        .to_string();
    jobs.0.push(rerun.clone());
    wait_for(&[rerun], Duration::from_secs(300), &logs);
    v2xfuse_ok(&["merge", parts_s, "--out", out_s, "--quiet"]);
    let merged = read_json(&out.join("summary.json"));
    let local = d.path().join("local");
    let mut args = vec!["study", "--quiet", "--out", local.to_str().unwrap()];
    args.extend(flags);
    v2xfuse_ok(&args);
    let alone = read_json(&local.join("summary.json"));
    assert_eq!(merged["runs"], 5);
    assert_eq!(merged["results"], alone["results"]);
    assert_eq!(merged["v2x"], alone["v2x"]);
}

/// `v2xfuse slurm sweep --dry-run` writes scripts that, run as the array
/// tasks would be (here by bash, with `SLURM_ARRAY_TASK_ID` set; no Slurm
/// needed), give parts whose merge equals the unsharded sweep.
#[test]
fn slurm_sweep_scripts_run_as_tasks_equal_the_sweep() {
    let d = tempfile::tempdir().unwrap();
    let flags = [
        "--runs",
        "3",
        "--seed",
        "4",
        "--scenarios",
        "O2,V2",
        "--noise",
        "high",
        "--set",
        "world.record_s=1.0",
        "--vary",
        "sensing.filter_motion=relative,ground-velocity",
    ];
    let out = d.path().join("cluster");
    let mut args = vec!["slurm", "sweep"];
    args.extend(flags);
    args.extend(["--out", out.to_str().unwrap(), "--shards", "5", "--dry-run"]);
    let o = v2xfuse_ok(&args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("--dependency=afterok:<array job id>"),
        "{stdout}"
    );
    assert!(
        !out.join("slurm/jobs.json").exists(),
        "a dry run submits nothing"
    );
    let script = out.join("slurm/shards.sbatch");
    for i in 0..5 {
        let o = Command::new("bash")
            .arg(&script)
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "task {i}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let o = Command::new("bash")
        .arg(out.join("slurm/merge.sbatch"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let local = d.path().join("local");
    let mut args = vec!["sweep", "--quiet", "--out", local.to_str().unwrap()];
    args.extend(flags);
    v2xfuse_ok(&args);
    for v in ["relative", "ground-velocity"] {
        let a = read_json(&out.join(v).join("summary.json"));
        let b = read_json(&local.join(v).join("summary.json"));
        assert_eq!(a["runs"], 3);
        assert_eq!(a["results"], b["results"], "{v}");
        assert_eq!(a["v2x"], b["v2x"], "{v}");
    }
    let csv = |p: &Path| std::fs::read_to_string(p.join("sweep.csv")).unwrap();
    assert_eq!(csv(&out), csv(&local));
}
