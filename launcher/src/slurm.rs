//! Slurm job arrays of a sharded campaign (issue 20): the sbatch scripts
//! that `v2xfuse slurm study|sweep` writes and submits.
//!
//! Layout under the campaign's output directory `OUT`:
//! - `OUT/slurm/shards.sbatch`: a job array, task `I` of `0..N` runs
//!   `v2xfuse <study|sweep> ... --shard I/N --out OUT/parts/shard-I`
//!   (`SLURM_ARRAY_TASK_ID` gives `I`); `--jobs` is the task's
//!   `SLURM_CPUS_PER_TASK` (1 if unset) unless the command gave `--jobs`;
//! - `OUT/slurm/merge.sbatch`: `v2xfuse merge OUT/parts --out OUT`,
//!   submitted with `--dependency=afterok:<array job id>` (it starts when
//!   every task has succeeded) and `--kill-on-invalid-dep=yes` (it is
//!   cancelled, not left pending, when a task fails);
//! - `OUT/slurm/logs/shard-<I>.out`, `OUT/slurm/logs/merge.out`: the jobs'
//!   output;
//! - `OUT/slurm/jobs.json`: the job ids of the submission.
//!
//! A failed task leaves no part (parts are written atomically at the end of
//! a shard); `v2xfuse merge OUT/parts --out OUT` names the missing shards,
//! `sbatch --array=I OUT/slurm/shards.sbatch` reruns shard `I` alone (the
//! command-line `--array` replaces the script's), and a merge after it
//! gives the full result.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;

use crate::shard::PartKind;

/// One submission: what runs and where.
#[derive(Debug, Clone)]
pub struct Job {
    /// Study or sweep.
    pub kind: PartKind,
    /// Number of shards (array tasks).
    pub shards: u64,
    /// The campaign's output directory (absolute).
    pub out: PathBuf,
    /// Working directory of the jobs (absolute; relative paths in the
    /// flags are relative to it).
    pub workdir: PathBuf,
    /// The v2xfuse executable the jobs run.
    pub exe: PathBuf,
    /// The subcommand's flags (without `--out`, `--shard`, `--quiet`).
    pub args: Vec<String>,
    /// Whether `args` hold `--jobs` (else the task's CPUs).
    pub jobs_given: bool,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time`.
    pub time: Option<String>,
    /// Further sbatch options, one `#SBATCH` line each.
    pub sbatch_args: Vec<String>,
}

/// The files of a submission under `OUT`.
#[derive(Debug, Clone, Serialize)]
pub struct Files {
    /// `OUT/slurm/shards.sbatch`.
    pub shards_script: PathBuf,
    /// `OUT/slurm/merge.sbatch`.
    pub merge_script: PathBuf,
    /// `OUT/slurm/logs/`.
    pub logs: PathBuf,
    /// `OUT/parts/`: one `shard-<I>/` per task.
    pub parts: PathBuf,
}

impl Files {
    /// The files of a campaign writing to `out`.
    pub fn of(out: &Path) -> Files {
        let dir = out.join("slurm");
        Files {
            shards_script: dir.join("shards.sbatch"),
            merge_script: dir.join("merge.sbatch"),
            logs: dir.join("logs"),
            parts: out.join("parts"),
        }
    }
}

/// The job ids of a submission (`OUT/slurm/jobs.json`).
#[derive(Debug, Clone, Serialize)]
pub struct Submitted {
    /// Job id of the array.
    pub array_job_id: String,
    /// Job id of the merge job.
    pub merge_job_id: String,
    /// Number of array tasks.
    pub shards: u64,
    /// The campaign's output directory.
    pub out: PathBuf,
}

/// A value that goes on an `#SBATCH` line: no line breaks, and no
/// whitespace (sbatch splits such lines at white space).
fn sbatch_value(what: &str, v: &str) -> Result<()> {
    if v.is_empty() || v.chars().any(char::is_whitespace) {
        bail!(
            "{what} `{v}`: must be non-empty and hold no white space (it goes on an #SBATCH \
             line)"
        );
    }
    Ok(())
}

/// Shell-quotes `s`.
fn q(s: &str) -> Result<String> {
    shlex::try_quote(s)
        .map(|c| c.into_owned())
        .map_err(|_| anyhow!("`{s}` holds a NUL byte and cannot be passed to a shell"))
}

fn path_str(what: &str, p: &Path) -> Result<String> {
    let s = p
        .to_str()
        .ok_or_else(|| anyhow!("{what} {}: not valid UTF-8", p.display()))?;
    sbatch_value(what, s)?;
    Ok(s.to_string())
}

impl Job {
    /// Checks the values that go into the scripts.
    pub fn check(&self) -> Result<()> {
        if self.shards == 0 {
            bail!("--shards 0: a job array needs at least one shard");
        }
        path_str("the output directory", &self.out)?;
        path_str("the working directory", &self.workdir)?;
        if let Some(p) = &self.partition {
            sbatch_value("--partition", p)?;
        }
        if let Some(t) = &self.time {
            sbatch_value("--time", t)?;
        }
        for a in &self.sbatch_args {
            sbatch_value("--sbatch-arg", a)?;
            if !a.starts_with('-') {
                bail!("--sbatch-arg `{a}`: an sbatch option starts with - (e.g. --mem=2G)");
            }
            let name = a.split('=').next().unwrap_or(a);
            if ["--array", "-a", "--dependency", "-d", "--output", "-o"].contains(&name) {
                bail!(
                    "--sbatch-arg `{a}`: `v2xfuse slurm` sets {name} itself (see docs/cluster.md)"
                );
            }
        }
        Ok(())
    }

    /// The `#SBATCH` lines both scripts share.
    fn common_lines(&self) -> Result<String> {
        let mut s = format!("#SBATCH --chdir={}\n", path_str("", &self.workdir)?);
        s.push_str("#SBATCH --ntasks=1\n");
        if let Some(p) = &self.partition {
            s.push_str(&format!("#SBATCH --partition={p}\n"));
        }
        if let Some(t) = &self.time {
            s.push_str(&format!("#SBATCH --time={t}\n"));
        }
        for a in &self.sbatch_args {
            s.push_str(&format!("#SBATCH {a}\n"));
        }
        Ok(s)
    }

    /// The job array script: task `I` runs shard `I/N`.
    pub fn shards_script(&self) -> Result<String> {
        let files = Files::of(&self.out);
        let kind = self.kind.name();
        let n = self.shards;
        let mut s = String::from("#!/bin/bash\n");
        s.push_str(&format!(
            "# v2xfuse {kind} in {n} shards, written by `v2xfuse slurm {kind}` (docs/cluster.md).\n\
             # Task I runs shard I/{n} and writes {}/shard-I/part.json.\n\
             # Rerun one failed shard: sbatch --array=I {}\n",
            files.parts.display(),
            files.shards_script.display()
        ));
        s.push_str(&format!("#SBATCH --job-name=v2xfuse-{kind}\n"));
        s.push_str(&format!("#SBATCH --array=0-{}\n", n - 1));
        s.push_str(&format!(
            "#SBATCH --output={}/shard-%a.out\n",
            path_str("the log directory", &files.logs)?
        ));
        s.push_str(&self.common_lines()?);
        s.push_str("set -euo pipefail\n");
        s.push_str("i=\"${SLURM_ARRAY_TASK_ID:?not started as a Slurm array task}\"\n");
        let mut cmd = vec![q(&self.exe.to_string_lossy())?, kind.to_string()];
        for a in &self.args {
            cmd.push(q(a)?);
        }
        if !self.jobs_given {
            cmd.push("--jobs".into());
            cmd.push("\"${SLURM_CPUS_PER_TASK:-1}\"".into());
        }
        cmd.push("--quiet".into());
        cmd.push("--shard".into());
        cmd.push(format!("\"$i/{n}\""));
        cmd.push("--out".into());
        cmd.push(format!(
            "{}/shard-\"$i\"",
            q(&files.parts.to_string_lossy())?
        ));
        s.push_str(&format!("exec {}\n", cmd.join(" ")));
        Ok(s)
    }

    /// The merge job's script.
    pub fn merge_script(&self) -> Result<String> {
        let files = Files::of(&self.out);
        let kind = self.kind.name();
        let mut s = String::from("#!/bin/bash\n");
        s.push_str(&format!(
            "# Merges the {} shards of v2xfuse {kind} into {} (docs/cluster.md).\n",
            self.shards,
            self.out.display()
        ));
        s.push_str(&format!("#SBATCH --job-name=v2xfuse-{kind}-merge\n"));
        s.push_str(&format!(
            "#SBATCH --output={}/merge.out\n",
            path_str("the log directory", &files.logs)?
        ));
        s.push_str(&self.common_lines()?);
        s.push_str("set -euo pipefail\n");
        s.push_str(&format!(
            "exec {} merge {} --out {}\n",
            q(&self.exe.to_string_lossy())?,
            q(&files.parts.to_string_lossy())?,
            q(&self.out.to_string_lossy())?
        ));
        Ok(s)
    }

    /// Writes both scripts (and creates the log directory, which Slurm
    /// does not create). Refuses an `OUT/parts` that already holds parts:
    /// they would be merged with the new ones.
    pub fn write(&self) -> Result<Files> {
        self.check()?;
        let files = Files::of(&self.out);
        if files.parts.is_dir() {
            let stale = crate::merge::part_files(std::slice::from_ref(&files.parts)).is_ok();
            if stale {
                bail!(
                    "{} already holds parts of an earlier submission; remove it (or choose \
                     another --out) before submitting again",
                    files.parts.display()
                );
            }
        }
        for d in [&files.logs, &files.parts] {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
        }
        let dir = files.logs.parent().unwrap_or(&self.out);
        crate::outputs::write(dir, "shards.sbatch", self.shards_script()?.as_bytes())?;
        crate::outputs::write(dir, "merge.sbatch", self.merge_script()?.as_bytes())?;
        Ok(files)
    }
}

/// The sbatch commands of a submission (the merge's with the array's id).
pub fn commands(files: &Files, array_id: &str) -> [Vec<String>; 2] {
    [
        vec![
            "sbatch".into(),
            "--parsable".into(),
            files.shards_script.to_string_lossy().into_owned(),
        ],
        vec![
            "sbatch".into(),
            "--parsable".into(),
            format!("--dependency=afterok:{array_id}"),
            "--kill-on-invalid-dep=yes".into(),
            files.merge_script.to_string_lossy().into_owned(),
        ],
    ]
}

/// The job id in the output of `sbatch --parsable` (`ID` or `ID;CLUSTER`).
pub fn parse_job_id(stdout: &str) -> Result<String> {
    let line = stdout.lines().map(str::trim).rfind(|l| !l.is_empty());
    let id = line.and_then(|l| l.split(';').next()).unwrap_or("").trim();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!(
            "sbatch --parsable printed `{}`, not a job id",
            stdout.trim()
        );
    }
    Ok(id.to_string())
}

/// Runs one sbatch command and returns the job id.
fn sbatch(cmd: &[String]) -> Result<String> {
    let out = Command::new(&cmd[0])
        .args(&cmd[1..])
        .output()
        .with_context(|| {
            format!(
                "running `{}` (is Slurm installed and `sbatch` on PATH?)",
                cmd.join(" ")
            )
        })?;
    if !out.status.success() {
        bail!(
            "`{}` failed ({}): {}",
            cmd.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    parse_job_id(&String::from_utf8_lossy(&out.stdout))
}

/// Submits the array, then the merge job depending on it; writes
/// `OUT/slurm/jobs.json`.
pub fn submit(job: &Job, files: &Files) -> Result<Submitted> {
    let [array_cmd, _] = commands(files, "");
    let array_job_id = sbatch(&array_cmd).context("submitting the job array")?;
    let [_, merge_cmd] = commands(files, &array_job_id);
    let merge_job_id = sbatch(&merge_cmd).with_context(|| {
        format!(
            "submitting the merge job (the array is job {array_job_id}; submit the merge \
             yourself: {})",
            merge_cmd.join(" ")
        )
    })?;
    let s = Submitted {
        array_job_id,
        merge_job_id,
        shards: job.shards,
        out: job.out.clone(),
    };
    let json = serde_json::to_vec_pretty(&s).context("serialising jobs.json")?;
    let dir = files.logs.parent().unwrap_or(&job.out);
    crate::outputs::write(dir, "jobs.json", &json)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(out: &Path) -> Job {
        Job {
            kind: PartKind::Study,
            shards: 4,
            out: out.to_path_buf(),
            workdir: PathBuf::from("/w"),
            exe: PathBuf::from("/opt/bin/v2xfuse"),
            args: vec![
                "--runs".into(),
                "8".into(),
                "--set".into(),
                "study.scenarios=[\"O2\", \"V2\"]".into(),
            ],
            jobs_given: false,
            partition: Some("short".into()),
            time: Some("00:10:00".into()),
            sbatch_args: vec!["--mem=1G".into()],
        }
    }

    #[test]
    fn scripts_map_the_task_id_to_the_shard() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("res");
        let j = job(&out);
        let s = j.shards_script().unwrap();
        assert!(s.contains("#SBATCH --array=0-3\n"), "{s}");
        assert!(s.contains("#SBATCH --partition=short\n#SBATCH --time=00:10:00\n"));
        assert!(s.contains("#SBATCH --mem=1G\n") && s.contains("#SBATCH --chdir=/w\n"));
        assert!(s.contains(&format!(
            "#SBATCH --output={}/slurm/logs/shard-%a.out",
            out.display()
        )));
        assert!(
            s.contains(
                "exec /opt/bin/v2xfuse study --runs 8 --set 'study.scenarios=[\"O2\", \"V2\"]' \
                 --jobs \"${SLURM_CPUS_PER_TASK:-1}\" --quiet --shard \"$i/4\" --out "
            ),
            "{s}"
        );
        assert!(s.contains("/parts/shard-\"$i\"\n"), "{s}");
        let m = j.merge_script().unwrap();
        assert!(m.contains(&format!(
            "exec /opt/bin/v2xfuse merge {}/parts --out {}\n",
            out.display(),
            out.display()
        )));
        assert!(!m.contains("--array"));
        // Run through bash as a task would (with an `exec` that prints).
        let probe = s.replace("exec /opt/bin/v2xfuse", "printf '%s\\n'");
        let o = Command::new("bash")
            .arg("-c")
            .arg(&probe)
            .env("SLURM_ARRAY_TASK_ID", "2")
            .env_remove("SLURM_CPUS_PER_TASK")
            .output()
            .unwrap();
        let argv: Vec<String> = String::from_utf8(o.stdout)
            .unwrap()
            .lines()
            .map(String::from)
            .collect();
        let tail: Vec<&str> = argv.iter().map(String::as_str).collect();
        assert_eq!(
            &tail[..5],
            [
                "study",
                "--runs",
                "8",
                "--set",
                "study.scenarios=[\"O2\", \"V2\"]"
            ]
        );
        assert_eq!(&tail[5..10], ["--jobs", "1", "--quiet", "--shard", "2/4"]);
        assert_eq!(tail[11], format!("{}/parts/shard-2", out.display()));
        let files = j.write().unwrap();
        assert!(files.shards_script.is_file() && files.logs.is_dir());
        // A part from an earlier submission is refused.
        std::fs::create_dir_all(files.parts.join("shard-0")).unwrap();
        std::fs::write(files.parts.join("shard-0/part.json"), "{}").unwrap();
        let e = format!("{:#}", j.write().unwrap_err());
        assert!(e.contains("earlier submission"), "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        let d = tempfile::tempdir().unwrap();
        let mut j = job(d.path());
        j.time = Some("1 00:00".into());
        assert!(format!("{:#}", j.check().unwrap_err()).contains("--time `1 00:00`"));
        let mut j = job(d.path());
        j.sbatch_args = vec!["--array=1-3".into()];
        assert!(format!("{:#}", j.check().unwrap_err()).contains("--array"));
        let mut j = job(d.path());
        j.sbatch_args = vec!["mem=1G".into()];
        assert!(format!("{:#}", j.check().unwrap_err()).contains("`mem=1G`"));
        let mut j = job(d.path());
        j.shards = 0;
        assert!(format!("{:#}", j.check().unwrap_err()).contains("--shards 0"));
        let mut j = job(&d.path().join("a b"));
        j.shards = 2;
        assert!(format!("{:#}", j.check().unwrap_err()).contains("white space"));
    }

    #[test]
    fn job_ids_of_sbatch_parsable() {
        assert_eq!(parse_job_id("1234\n").unwrap(), "1234");
        assert_eq!(parse_job_id("77;cluster\n").unwrap(), "77");
        assert!(parse_job_id("Submitted batch job 5").is_err());
        assert!(parse_job_id("").is_err());
        let f = Files::of(Path::new("/r"));
        let [a, m] = commands(&f, "42");
        assert_eq!(a, ["sbatch", "--parsable", "/r/slurm/shards.sbatch"]);
        assert_eq!(
            m,
            [
                "sbatch",
                "--parsable",
                "--dependency=afterok:42",
                "--kill-on-invalid-dep=yes",
                "/r/slurm/merge.sbatch"
            ]
        );
    }
}
