//! `v2xfuse slurm study|sweep`: a campaign submitted to Slurm as a job
//! array of shards plus a merge job (see `crate::slurm`, docs/cluster.md).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::config::Config;
use crate::shard::PartKind;
use crate::slurm::{Job, commands, submit};

/// Arguments of `v2xfuse slurm`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// What to submit.
    #[command(subcommand)]
    pub what: What,
}

/// `v2xfuse slurm study` or `v2xfuse slurm sweep`.
#[derive(clap::Subcommand, Debug)]
pub enum What {
    /// A study (the flags of `v2xfuse study`) as a job array.
    Study(StudyArgs),
    /// A sweep (the flags of `v2xfuse sweep`) as a job array.
    Sweep(SweepArgs),
}

/// The Slurm options.
#[derive(clap::Args, Debug)]
pub struct SlurmOpts {
    /// Number of shards: array tasks 0..N, task I runs `--shard I/N`.
    #[arg(long, value_name = "N")]
    pub shards: u64,
    /// Slurm partition of the jobs (`#SBATCH --partition`).
    #[arg(long)]
    pub partition: Option<String>,
    /// Time limit of each job (`#SBATCH --time`, e.g. 01:00:00).
    #[arg(long)]
    pub time: Option<String>,
    /// A further sbatch option for both jobs, e.g. `--sbatch-arg=--mem=2G`
    /// or `--sbatch-arg --cpus-per-task=4` (repeatable).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    pub sbatch_args: Vec<String>,
    /// Write and print the scripts and the sbatch commands; submit nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// The v2xfuse executable as the compute nodes see it (default: this
    /// one's absolute path).
    #[arg(long, value_name = "PATH")]
    pub v2xfuse: Option<PathBuf>,
}

/// `v2xfuse slurm study`.
#[derive(clap::Args, Debug)]
pub struct StudyArgs {
    /// The study's flags.
    #[command(flatten)]
    pub study: super::study::Args,
    /// Slurm options.
    #[command(flatten)]
    pub slurm: SlurmOpts,
}

/// `v2xfuse slurm sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// The sweep's flags.
    #[command(flatten)]
    pub sweep: super::sweep::Args,
    /// Slurm options.
    #[command(flatten)]
    pub slurm: SlurmOpts,
}

fn absolute(cwd: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        cwd.join(p)
    }
}

/// The study flags as the array tasks get them (paths made absolute;
/// `--out`, `--quiet` and `--shard` are the script's).
fn study_argv(a: &super::study::Args, cwd: &Path) -> Result<Vec<String>> {
    if a.shard.is_some() {
        bail!("--shard is set per array task by `v2xfuse slurm`; give --shards N instead");
    }
    if a.resume {
        bail!(
            "--resume does not apply to a Slurm submission: rerun a failed shard with \
             `sbatch --array=I <out>/slurm/shards.sbatch` (docs/cluster.md)"
        );
    }
    let mut v: Vec<String> = Vec::new();
    let mut push = |k: &str, val: String| {
        v.push(k.to_string());
        v.push(val);
    };
    if let Some(c) = &a.config {
        push("--config", absolute(cwd, c).to_string_lossy().into_owned());
    }
    for s in &a.sets {
        push("--set", s.clone());
    }
    if let Some(r) = a.runs {
        push("--runs", r.to_string());
    }
    if let Some(s) = a.seed {
        push("--seed", s.to_string());
    }
    if let Some(s) = &a.scenarios {
        push("--scenarios", s.join(","));
    }
    if let Some(n) = &a.noise {
        push("--noise", n.join(","));
    }
    if let Some(m) = &a.mobility {
        push("--mobility", m.clone());
    }
    if let Some(j) = a.jobs {
        push("--jobs", j.to_string());
    }
    Ok(v)
}

fn job(
    kind: PartKind,
    opts: &SlurmOpts,
    args: Vec<String>,
    jobs_given: bool,
    out: &Path,
    cwd: &Path,
) -> Result<Job> {
    let exe = match &opts.v2xfuse {
        Some(p) => absolute(cwd, p),
        None => std::env::current_exe().context("locating the v2xfuse executable")?,
    };
    Ok(Job {
        kind,
        shards: opts.shards,
        out: absolute(cwd, out),
        workdir: cwd.to_path_buf(),
        exe,
        args,
        jobs_given,
        partition: opts.partition.clone(),
        time: opts.time.clone(),
        sbatch_args: opts.sbatch_args.clone(),
    })
}

/// Runs `v2xfuse slurm`.
pub fn run(args: Args) -> Result<()> {
    let cwd = std::env::current_dir().context("the current directory")?;
    let (job, runs, opts) = match &args.what {
        What::Study(a) => {
            let argv = study_argv(&a.study, &cwd)?;
            // The configuration is checked here, before anything is
            // submitted.
            let mut all = a.study.sets.clone();
            all.extend(a.study.flag_sets());
            let cfg = Config::load(a.study.config.as_deref(), &all)?;
            let j = job(
                PartKind::Study,
                &a.slurm,
                argv,
                a.study.jobs.is_some(),
                &cfg.study.out,
                &cwd,
            )?;
            (j, cfg.study.runs, &a.slurm)
        }
        What::Sweep(a) => {
            let s = &a.sweep;
            let mut argv = study_argv(&s.study, &cwd)?;
            for v in &s.vary {
                argv.push("--vary".into());
                argv.push(v.clone());
            }
            if let Some(f) = &s.variants {
                argv.push("--variants".into());
                argv.push(absolute(&cwd, f).to_string_lossy().into_owned());
            }
            argv.extend([
                "--plot-scenario".into(),
                s.plot_scenario.clone(),
                "--plot-noise".into(),
                s.plot_noise.clone(),
            ]);
            let variants = match &s.variants {
                Some(p) => super::sweep::variants_file(p)?,
                None => super::sweep::grid(&s.vary)?,
            };
            let out = s
                .study
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("sweep"));
            let spec = super::sweep::SweepSpec {
                config: s.study.config.clone(),
                sets: s.study.sets.clone(),
                flags: s.study.flag_sets(),
                out: out.clone(),
                resume: false,
            };
            let cfgs = super::sweep::configs(&spec, &variants)?;
            // The merge writes `<out>/<variant>/` beside `<out>/parts` and
            // `<out>/slurm`.
            if let Some(v) = variants
                .iter()
                .find(|v| v.name == "parts" || v.name == "slurm")
            {
                bail!(
                    "variant `{}`: under Slurm `<out>/{}` holds the job files; rename the variant",
                    v.name,
                    v.name
                );
            }
            let j = job(
                PartKind::Sweep,
                &a.slurm,
                argv,
                s.study.jobs.is_some(),
                &out,
                &cwd,
            )?;
            (j, cfgs[0].study.runs, &a.slurm)
        }
    };
    if job.shards > runs {
        eprintln!(
            "note: {} shards for {runs} runs: shards {runs}..{} hold no run",
            job.shards,
            job.shards - 1
        );
    }
    let files = job.write()?;
    let kind = job.kind.name();
    if opts.dry_run {
        for (name, path) in [
            ("job array", &files.shards_script),
            ("merge job", &files.merge_script),
        ] {
            println!("# {name}: {}", path.display());
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            println!("{text}");
        }
        let [a, m] = commands(&files, "<array job id>");
        println!("# would run:\n{}\n{}", a.join(" "), m.join(" "));
        return Ok(());
    }
    let s = submit(&job, &files)?;
    println!("array_job_id={}", s.array_job_id);
    println!("merge_job_id={}", s.merge_job_id);
    eprintln!(
        "submitted {kind} of {runs} runs: job array {} ({} tasks, shard I/{} each, logs in {}), \
         merge job {} after all tasks succeed (results in {}).",
        s.array_job_id,
        job.shards,
        job.shards,
        files.logs.display(),
        s.merge_job_id,
        job.out.display()
    );
    eprintln!(
        "If a task fails, the merge job is cancelled: `v2xfuse merge {} --out {}` names the \
         missing shards; rerun shard I alone with `sbatch --array=I {}`, then merge again.",
        files.parts.display(),
        job.out.display(),
        files.shards_script.display()
    );
    Ok(())
}
