//! `v2xfuse merge`: the parts of a sharded study or sweep
//! ([`crate::shard`]) made into the outputs of the whole campaign (issue 20).
//!
//! Before anything is written the parts are checked: one kind (study or
//! sweep), one split (the same N), one configuration (the same
//! [`crate::shard::config_digest`], recomputed from each part's contents),
//! each part covering exactly its shard's runs, and every shard present
//! exactly once. Every problem found is named in one error: missing shards
//! with their runs and the command that reruns them, doubled shards with
//! their files, and the first configuration key in which two parts differ.
//!
//! The merged accumulators are the unsharded study's (exact integer sums,
//! order-free), and the outputs are made by the same code as the study's
//! ([`crate::outputs::write_outputs`], for a sweep also each variant's
//! `runs.json` and the comparison), so `results` and `v2x` of `summary.json`
//! equal the unsharded study's value for value. `provenance.jobs` is the
//! largest thread count of a shard and `provenance.elapsed_s` the sum of
//! the shards' wall-clock seconds.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};

use crate::campaign::{Plan, RunResult};
use crate::cmd::sweep::{Variant, VariantResult};
use crate::config::Config;
use crate::shard::{Part, PartKind, Shard, SweepPlot, config_digest, describe_runs, read_part};
use crate::study::{fingerprint, first_difference};
use crate::summary::{Provenance, Summary};

/// The part files named by `paths`: a directory holding `part.json`, a
/// part file itself, or a directory whose subdirectories hold parts (as
/// `v2xfuse slurm` lays them out: `<out>/parts/shard-<I>/`).
pub fn part_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        let direct = crate::shard::part_path(p);
        if p.is_file() {
            out.push(p.clone());
        } else if direct.is_file() {
            out.push(direct);
        } else if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading {}", p.display()))?
                .filter_map(|e| e.ok())
                .map(|e| crate::shard::part_path(&e.path()))
                .filter(|f| f.is_file())
                .collect();
            if found.is_empty() {
                bail!(
                    "{}: no {} in it nor in its subdirectories",
                    p.display(),
                    crate::shard::PART_FILE
                );
            }
            found.sort();
            out.extend(found);
        } else {
            bail!("{}: no such part file or directory", p.display());
        }
    }
    Ok(out)
}

/// A checked set of parts.
pub struct Checked {
    /// Study or sweep.
    pub kind: PartKind,
    /// The parts with their files, by shard index.
    pub parts: Vec<(PathBuf, Part)>,
    /// The configuration of every variant (from the first part).
    pub cfgs: Vec<Config>,
}

/// The configurations in `part`, and the digest recomputed from them.
fn configs_of(path: &Path, part: &Part) -> Result<(Vec<Config>, String)> {
    let mut cfgs = Vec::new();
    let mut fps = Vec::new();
    for v in &part.variants {
        let cfg: Config = serde_json::from_value(v.config.clone()).with_context(|| {
            format!(
                "{}: the configuration of variant `{}` is not valid",
                path.display(),
                v.name
            )
        })?;
        fps.push((v.name.clone(), v.sets.clone(), fingerprint(&cfg)?));
        cfgs.push(cfg);
    }
    let digest = config_digest(part.kind, part.runs, &fps, part.plot.as_ref())?;
    Ok((cfgs, digest))
}

/// Where two parts' configurations differ (their digests differ).
fn config_difference(a: &Part, b: &Part, ca: &[Config], cb: &[Config]) -> String {
    if a.kind != b.kind {
        return format!(
            "one is a {} part, the other a {} part",
            a.kind.name(),
            b.kind.name()
        );
    }
    if a.runs != b.runs {
        return format!("study.runs: {} vs {}", a.runs, b.runs);
    }
    let names = |p: &Part| {
        p.variants
            .iter()
            .map(|v| v.name.clone())
            .collect::<Vec<_>>()
    };
    if names(a) != names(b) {
        return format!(
            "variants {} vs {}",
            plain_list(&names(a)),
            plain_list(&names(b))
        );
    }
    for ((va, vb), (x, y)) in a.variants.iter().zip(&b.variants).zip(ca.iter().zip(cb)) {
        let (fa, fb) = match (fingerprint(x), fingerprint(y)) {
            (Ok(fa), Ok(fb)) => (fa, fb),
            _ => continue,
        };
        if let Some(d) = first_difference(&fa, &fb, "") {
            return if va.name.is_empty() {
                d
            } else {
                format!("variant `{}`: {d}", va.name)
            };
        }
        if va.sets != vb.sets {
            return format!(
                "variant `{}`: keys {} vs {}",
                va.name,
                plain_list(&va.sets),
                plain_list(&vb.sets)
            );
        }
    }
    if a.plot != b.plot {
        let plot = |p: &Option<SweepPlot>| {
            p.as_ref().map_or("none".to_string(), |p| {
                format!("scenario {}, noise {}", p.scenario, p.noise)
            })
        };
        return format!(
            "the sweep's plot choice: {} vs {}",
            plot(&a.plot),
            plot(&b.plot)
        );
    }
    "the configuration digest".into()
}

/// Reads and checks the parts in `files`: one kind, one split, one
/// configuration, every shard exactly once.
pub fn check(files: &[PathBuf]) -> Result<Checked> {
    if files.is_empty() {
        bail!("no parts to merge");
    }
    let mut parts = Vec::new();
    // Plan sizes per configuration digest (a plan builds the channel
    // tables: once per configuration, not per part).
    let mut sizes: BTreeMap<String, Vec<(usize, usize)>> = BTreeMap::new();
    for f in files {
        let part = read_part(f)?;
        let (cfgs, digest) = configs_of(f, &part)?;
        if digest != part.config_digest {
            bail!(
                "{}: the configuration digest does not match the part's contents \
                 (the file was altered); rerun shard {}",
                f.display(),
                part.shard
            );
        }
        // The part's own consistency: its runs, rows and accumulators.
        let want = part.shard.runs(part.runs);
        if part.run_indices != want {
            bail!(
                "{}: shard {} of {} runs should cover runs {}, the part covers {}",
                f.display(),
                part.shard,
                part.runs,
                describe_runs(&want),
                describe_runs(&part.run_indices)
            );
        }
        if !sizes.contains_key(&digest) {
            let mut list = Vec::new();
            for cfg in &cfgs {
                let plan = Plan::new(cfg)?;
                list.push((plan.combos.len(), plan.v2x.len()));
            }
            sizes.insert(digest.clone(), list);
        }
        for (v, &(combos, v2x)) in part.variants.iter().zip(&sizes[&digest]) {
            let rows_ok = match part.kind {
                PartKind::Study => v.rows.is_empty(),
                PartKind::Sweep => v.rows.len() == part.run_indices.len(),
            };
            if v.stages.len() != combos || v.v2x.len() != v2x || !rows_ok {
                bail!(
                    "{}: variant `{}` holds {} scenario, {} V2X and {} per-run rows; its plan \
                     has {} and {} for {} runs",
                    f.display(),
                    v.name,
                    v.stages.len(),
                    v.v2x.len(),
                    v.rows.len(),
                    combos,
                    v2x,
                    part.run_indices.len()
                );
            }
        }
        if part.kind == PartKind::Study && part.variants.len() != 1 {
            bail!(
                "{}: a study part holds {} variants (one expected)",
                f.display(),
                part.variants.len()
            );
        }
        parts.push((f.clone(), part, cfgs));
    }
    let (f0, p0, c0) = &parts[0];
    let mut problems = Vec::new();
    for (f, p, c) in &parts[1..] {
        if p.config_digest != p0.config_digest {
            problems.push(format!(
                "{} and {} are parts of different campaigns ({})",
                f0.display(),
                f.display(),
                config_difference(p0, p, c0, c)
            ));
        } else if p.shard.count != p0.shard.count {
            problems.push(format!(
                "{} is shard {} and {} shard {}: parts of different splits",
                f0.display(),
                p0.shard,
                f.display(),
                p.shard
            ));
        }
    }
    if !problems.is_empty() {
        bail!("cannot merge: {}", problems.join("; "));
    }
    let n = p0.shard.count;
    let mut by_shard: BTreeMap<u64, Vec<&PathBuf>> = BTreeMap::new();
    for (f, p, _) in &parts {
        by_shard.entry(p.shard.index).or_default().push(f);
    }
    for (i, fs) in &by_shard {
        if fs.len() > 1 {
            let list: Vec<String> = fs.iter().map(|f| f.display().to_string()).collect();
            problems.push(format!(
                "shard {i}/{n} (runs {}) is given {} times: {}",
                describe_runs(
                    &Shard {
                        index: *i,
                        count: n
                    }
                    .runs(p0.runs)
                ),
                fs.len(),
                list.join(", ")
            ));
        }
    }
    let missing: Vec<u64> = (0..n).filter(|i| !by_shard.contains_key(i)).collect();
    for &i in &missing {
        problems.push(format!(
            "shard {i}/{n} is missing (runs {})",
            describe_runs(&Shard { index: i, count: n }.runs(p0.runs))
        ));
    }
    if !problems.is_empty() {
        let mut msg = format!(
            "cannot merge the {} parts of {} runs in {n} shards: {}",
            p0.kind.name(),
            p0.runs,
            problems.join("; ")
        );
        if !missing.is_empty() {
            let list: Vec<String> = missing.iter().map(|i| i.to_string()).collect();
            let _ = write!(
                msg,
                ". Rerun the missing shards (`v2xfuse {} ... --shard I/{n}` with the same \
                 flags, or `sbatch --array={} <out>/slurm/shards.sbatch` under Slurm), then \
                 merge again",
                p0.kind.name(),
                list.join(",")
            );
        }
        bail!("{msg}");
    }
    let kind = p0.kind;
    let cfgs = c0.clone();
    let mut parts: Vec<(PathBuf, Part)> = parts.into_iter().map(|(f, p, _)| (f, p)).collect();
    parts.sort_by_key(|(_, p)| p.shard.index);
    Ok(Checked { kind, parts, cfgs })
}

/// One merged variant: configuration (runs and out set for the merge),
/// plan, accumulators and per-run rows in run order.
pub struct MergedVariant {
    /// Variant name (empty for a study) and keys.
    pub variant: Variant,
    /// Effective configuration of the merged campaign.
    pub cfg: Config,
    /// Summary of all runs.
    pub summary: Summary,
    /// Per-run rows in run order (sweep only).
    pub rows: Vec<Vec<f64>>,
    /// Merged accumulators.
    pub total: RunResult,
}

/// Merges checked parts; `out(variant name)` is the output directory of
/// each variant.
pub fn merge(checked: &Checked, out: &dyn Fn(&str) -> PathBuf) -> Result<Vec<MergedVariant>> {
    let (_, p0) = &checked.parts[0];
    let jobs = checked.parts.iter().map(|(_, p)| p.jobs).max().unwrap_or(1);
    let elapsed: f64 = checked.parts.iter().map(|(_, p)| p.elapsed_s).sum();
    let mut merged = Vec::new();
    for (vi, cfg0) in checked.cfgs.iter().enumerate() {
        let mut cfg = cfg0.clone();
        let v0 = &p0.variants[vi];
        cfg.study.runs = p0.runs;
        cfg.study.out = out(&v0.name);
        let plan = Plan::new(&cfg)?;
        let mut total = RunResult::empty(&plan);
        let mut rows: Vec<(u64, Vec<f64>)> = Vec::new();
        for (_, p) in &checked.parts {
            let v = &p.variants[vi];
            total.merge(&RunResult {
                runs: p.run_indices.len() as u64,
                stages: v.stages.clone(),
                v2x: v.v2x.clone(),
            });
            for (&r, row) in p.run_indices.iter().zip(&v.rows) {
                rows.push((r, row.iter().map(|&b| f64::from_bits(b)).collect()));
            }
        }
        rows.sort_by_key(|r| r.0);
        if total.runs != p0.runs {
            bail!("internal error: merged {} of {} runs", total.runs, p0.runs);
        }
        let mut summary = total.summary(&plan, &cfg);
        summary.provenance = Provenance {
            version: env!("CARGO_PKG_VERSION").to_string(),
            jobs,
            elapsed_s: elapsed,
            mode: "campaign".into(),
            supervision: None,
        };
        merged.push(MergedVariant {
            variant: Variant {
                name: v0.name.clone(),
                sets: v0.sets.clone(),
            },
            cfg,
            summary,
            rows: rows.into_iter().map(|(_, r)| r).collect(),
            total,
        });
    }
    Ok(merged)
}

/// What [`merge_to`] wrote.
pub enum Outcome {
    /// A study: its summary.
    Study(Box<Summary>),
    /// A sweep: every variant and the comparison.
    Sweep(Vec<VariantResult>, Vec<crate::cmd::sweep::Compared>),
}

/// Checks the parts of `paths`, merges them and writes the campaign's
/// outputs into `out` (a study's `summary.json`, CSVs and figures; a
/// sweep's `<out>/<variant>/` and comparison).
pub fn merge_to(paths: &[PathBuf], out: &Path) -> Result<(Checked, Outcome)> {
    let files = part_files(paths)?;
    let checked = check(&files)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let outcome = match checked.kind {
        PartKind::Study => {
            let mut m = merge(&checked, &|_| out.to_path_buf())?;
            let v = m.pop().ok_or_else(|| anyhow!("no variant"))?;
            crate::outputs::write_outputs(&v.summary, out)?;
            Outcome::Study(Box::new(v.summary))
        }
        PartKind::Sweep => {
            let m = merge(&checked, &|name| out.join(name))?;
            let mut results = Vec::new();
            for v in m {
                crate::cmd::sweep::write_variant(&v.cfg, &v.summary, &v.rows, v.total)?;
                results.push(VariantResult {
                    variant: v.variant,
                    summary: v.summary,
                    rows: v.rows,
                });
            }
            let rows = crate::cmd::sweep::compare(&results)?;
            let plot = checked.parts[0]
                .1
                .plot
                .clone()
                .ok_or_else(|| anyhow!("a sweep part without its plot choice"))?;
            crate::cmd::sweep::write_comparison(
                out,
                &results,
                &rows,
                (&plot.scenario, &plot.noise),
            )?;
            Outcome::Sweep(results, rows)
        }
    };
    Ok((checked, outcome))
}

/// `a, b, c` in backquotes (`(none)` if empty): a list for a message.
fn plain_list(items: &[String]) -> String {
    if items.is_empty() {
        return "(none)".into();
    }
    items
        .iter()
        .map(|s| format!("`{s}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 17: plain words, not Rust debug text, where two parts differ.
    #[test]
    fn part_differences_are_in_plain_words() {
        let part = |names: &[&str], plot: Option<SweepPlot>| Part {
            format: crate::shard::PART_FORMAT.into(),
            version: crate::shard::PART_VERSION,
            kind: PartKind::Sweep,
            shard: Shard::new(0, 1).unwrap(),
            runs: 1,
            run_indices: vec![0],
            config_digest: String::new(),
            plot,
            v2xfuse_version: String::new(),
            jobs: 1,
            elapsed_s: 0.0,
            variants: names
                .iter()
                .map(|n| crate::shard::PartVariant {
                    name: n.to_string(),
                    sets: vec![],
                    config: serde_json::Value::Null,
                    stages: vec![],
                    v2x: vec![],
                    rows: vec![],
                })
                .collect(),
        };
        let d = config_difference(&part(&["a"], None), &part(&["a", "b"], None), &[], &[]);
        assert_eq!(d, "variants `a` vs `a`, `b`");
        let plot = SweepPlot {
            scenario: "V4".into(),
            noise: "high".into(),
        };
        let d = config_difference(&part(&["a"], None), &part(&["a"], Some(plot)), &[], &[]);
        assert_eq!(
            d,
            "the sweep's plot choice: none vs scenario V4, noise high"
        );
    }
    use crate::shard::{ShardVariant, SweepPlot, run_part, write_part};

    fn cfg(extra: &[&str]) -> Config {
        let mut sets: Vec<String> = [
            "world.record_s=1.0",
            "study.runs=5",
            "study.seed=7",
            "study.scenarios=[\"O2\", \"V2\", \"V4\"]",
            "study.noise=[\"high\"]",
            "study.jobs=2",
            "study.checkpoint_s=0",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        sets.extend(extra.iter().map(|s| s.to_string()));
        Config::load(None, &sets).unwrap()
    }

    fn study_parts(cfg: &Config, n: u64, dir: &Path) -> Vec<PathBuf> {
        (0..n)
            .map(|i| {
                let v = ShardVariant {
                    name: String::new(),
                    sets: Vec::new(),
                    cfg,
                };
                let part = run_part(
                    PartKind::Study,
                    Shard::new(i, n).unwrap(),
                    &[v],
                    None,
                    &|_, _, _| {},
                )
                .unwrap();
                let d = dir.join(format!("shard-{i}"));
                write_part(&part, &d).unwrap();
                d
            })
            .collect()
    }

    fn err(paths: &[PathBuf], out: &Path) -> String {
        match merge_to(paths, out) {
            Ok(_) => panic!("merge of {paths:?} succeeded"),
            Err(e) => format!("{e:#}"),
        }
    }

    /// Shards 0..N merged equal the unsharded study value for value, for N
    /// below, at and above the run count; and the merge refuses missing,
    /// doubled and foreign parts with the reason.
    #[test]
    fn merged_shards_equal_the_study_and_bad_sets_are_refused() {
        let d = tempfile::tempdir().unwrap();
        let c = cfg(&[]);
        let alone =
            crate::study::run_study_with(&c, &|_, _| {}, Default::default()).expect("study");
        for n in [1u64, 2, 3, 5, 8] {
            let parts = study_parts(&c, n, &d.path().join(format!("p{n}")));
            let out = d.path().join(format!("m{n}"));
            let (_, outcome) = merge_to(&[d.path().join(format!("p{n}"))], &out).unwrap();
            let Outcome::Study(s) = outcome else {
                panic!("not a study")
            };
            assert_eq!(s.runs, 5);
            assert_eq!(s.results, alone.results, "N = {n}");
            assert_eq!(s.v2x, alone.v2x, "N = {n}");
            // The files: the same set as the study writes.
            let on_disk = crate::outputs::read_summary(&out.join("summary.json")).unwrap();
            assert_eq!(on_disk.runs, 5);
            // The tables and figures: byte for byte the study's.
            let whole = d.path().join("whole");
            let files = crate::outputs::write_outputs(&alone, &whole).unwrap();
            for f in files {
                let name = f.file_name().unwrap();
                if name == "summary.json" {
                    continue; // config.study.out and provenance differ
                }
                let a = std::fs::read(&f).unwrap();
                let b = std::fs::read(out.join(name)).unwrap();
                assert!(a == b, "N = {n}: {name:?} differs");
            }
            assert_eq!(parts.len() as u64, n);
        }
        // N = 8 > 5 runs: shards 5..8 are empty parts.
        let empty = read_part(&d.path().join("p8/shard-6/part.json")).unwrap();
        assert!(empty.run_indices.is_empty());
        // A missing shard: named with its runs.
        let p3: Vec<PathBuf> = (0..3)
            .map(|i| d.path().join(format!("p3/shard-{i}")))
            .collect();
        let e = err(&[p3[0].clone(), p3[2].clone()], &d.path().join("x"));
        assert!(e.contains("shard 1/3 is missing (runs 1, 4)"), "{e}");
        assert!(e.contains("--array=1"), "{e}");
        // A doubled shard: named with both files.
        let e = err(
            &[p3[0].clone(), p3[1].clone(), p3[2].clone(), p3[1].clone()],
            &d.path().join("x"),
        );
        assert!(e.contains("shard 1/3 (runs 1, 4) is given 2 times"), "{e}");
        // Parts of different splits.
        let e = err(
            &[p3[0].clone(), d.path().join("p2/shard-1")],
            &d.path().join("x"),
        );
        assert!(e.contains("different splits"), "{e}");
        // Parts of another configuration: the key is named.
        let other = cfg(&["fusion.gate_m=4.0"]);
        let po = study_parts(&other, 3, &d.path().join("other"));
        let e = err(
            &[p3[0].clone(), p3[1].clone(), po[2].clone()],
            &d.path().join("x"),
        );
        assert!(
            e.contains("different campaigns") && e.contains("fusion.gate_m"),
            "{e}"
        );
        // Another run count.
        let more = cfg(&["study.runs=6"]);
        let pm = study_parts(&more, 3, &d.path().join("more"));
        let e = err(
            &[p3[0].clone(), p3[1].clone(), pm[2].clone()],
            &d.path().join("x"),
        );
        assert!(e.contains("study.runs: 5 vs 6"), "{e}");
        // An altered part.
        let f = p3[1].join("part.json");
        let mut part = read_part(&f).unwrap();
        part.run_indices = vec![1];
        write_part(&part, &p3[1]).unwrap();
        let e = err(&p3, &d.path().join("x"));
        assert!(e.contains("should cover runs 1, 4"), "{e}");
        assert!(!d.path().join("x").join("summary.json").exists());
        let mut v = part.variants[0].config.clone();
        v["fusion"]["gate_m"] = serde_json::json!(3.0);
        part.variants[0].config = v;
        part.run_indices = vec![1, 4];
        write_part(&part, &p3[1]).unwrap();
        let e = err(&p3, &d.path().join("x"));
        assert!(e.contains("digest does not match"), "{e}");
        // The part rerun alone completes the set again.
        study_parts(&c, 3, &d.path().join("p3"));
        let (_, Outcome::Study(s)) = merge_to(&p3, &d.path().join("x")).unwrap() else {
            panic!()
        };
        assert_eq!(s.results, alone.results);
    }

    /// Sweep parts merged equal the unsharded sweep: each variant's
    /// results and per-run rows, and the comparison.
    #[test]
    fn merged_sweep_shards_equal_the_sweep() {
        use crate::cmd::sweep::{SweepSpec, configs, grid, run_variants};
        let d = tempfile::tempdir().unwrap();
        let spec = SweepSpec {
            sets: vec!["world.record_s=1.0".into(), "study.checkpoint_s=0".into()],
            flags: vec![
                "study.runs=3".into(),
                "study.seed=5".into(),
                "study.scenarios=[\"O2\", \"V2\"]".into(),
                "study.noise=[\"high\"]".into(),
                "study.jobs=2".into(),
            ],
            out: d.path().join("sw"),
            ..Default::default()
        };
        let variants = grid(&["sensing.filter_motion=relative,ground-velocity".into()]).unwrap();
        let cfgs = configs(&spec, &variants).unwrap();
        let whole = run_variants(&spec, &variants, &cfgs, &|_, _, _| {}).unwrap();
        let plot = SweepPlot {
            scenario: "V2".into(),
            noise: "high".into(),
        };
        let n = 4u64; // more shards than runs
        for i in 0..n {
            let list: Vec<ShardVariant> = variants
                .iter()
                .zip(&cfgs)
                .map(|(v, c)| ShardVariant {
                    name: v.name.clone(),
                    sets: v.sets.clone(),
                    cfg: c,
                })
                .collect();
            let part = run_part(
                PartKind::Sweep,
                Shard::new(i, n).unwrap(),
                &list,
                Some(plot.clone()),
                &|_, _, _| {},
            )
            .unwrap();
            write_part(&part, &d.path().join(format!("parts/s{i}"))).unwrap();
        }
        let out = d.path().join("merged");
        let (_, outcome) = merge_to(&[d.path().join("parts")], &out).unwrap();
        let Outcome::Sweep(results, rows) = outcome else {
            panic!("not a sweep")
        };
        let bits = |r: &VariantResult| -> Vec<Vec<u64>> {
            r.rows
                .iter()
                .map(|x| x.iter().map(|v| v.to_bits()).collect())
                .collect()
        };
        for (a, b) in results.iter().zip(&whole) {
            assert_eq!(a.variant, b.variant);
            assert_eq!(a.summary.results, b.summary.results);
            assert_eq!(a.summary.v2x, b.summary.v2x);
            assert_eq!(bits(a), bits(b));
            assert!(out.join(&a.variant.name).join("runs.json").exists());
        }
        let want = crate::cmd::sweep::compare(&whole).unwrap();
        for (a, b) in rows.iter().zip(&want) {
            assert_eq!(a.key, b.key);
            let same =
                |x: &[f64], y: &[f64]| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
            assert!(
                same(&a.values, &b.values) && same(&a.ses, &b.ses),
                "{:?}",
                a.key
            );
        }
        assert!(out.join("sweep.csv").exists() && out.join("sweep.md").exists());
        // A study part among sweep parts is refused.
        let c = cfg(&[]);
        let sp = study_parts(&c, 4, &d.path().join("study"));
        let e = err(
            &[
                d.path().join("parts/s0"),
                d.path().join("parts/s1"),
                d.path().join("parts/s2"),
                sp[3].clone(),
            ],
            &d.path().join("x"),
        );
        assert!(
            e.contains("different campaigns") && e.contains("sweep part"),
            "{e}"
        );
    }
}
