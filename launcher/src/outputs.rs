//! The study's output files: `summary.json`, one CSV per table and the
//! figures of [`crate::figures`] as SVG and PNG (docs/outputs.md lists every
//! file and column).
//!
//! Every file is written atomically with [`v2x_common::atomic::write_atomic`]
//! (temporary file in the same directory, fsync, rename), so a reader never
//! sees a half-written file and a failed write leaves the previous version
//! in place. Everything is rendered in memory before the first write, so
//! a drawing error writes nothing; `summary.json` is written last, so a
//! failure part-way leaves the previous `summary.json` untouched.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::figures;
use crate::summary::{
    ClustersBin, Gospa, OarBin, PdrBin, Percentiles, Provenance, ScenarioResult, Summary, V2xResult,
};

/// Name of the summary file in an output directory.
pub const SUMMARY_FILE: &str = "summary.json";

/// Writes `summary.json`, the CSV tables and the figures into `out_dir`
/// (created if missing). Returns the paths written, `summary.json` last.
pub fn write_outputs(summary: &Summary, out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut json = serde_json::to_string_pretty(summary).context("serialising summary.json")?;
    json.push('\n');
    let mut written = write_derived(summary, out_dir)?;
    written.push(write(out_dir, SUMMARY_FILE, json.as_bytes())?);
    Ok(written)
}

/// Writes the CSV tables and the figures (everything but `summary.json`)
/// into `out_dir`. Returns the paths written.
pub fn write_derived(summary: &Summary, out_dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files: Vec<(String, Vec<u8>)> = tables(summary)
        .into_iter()
        .map(|(name, text)| (name.to_string(), text.into_bytes()))
        .collect();
    for fig in figures::render_all(summary)? {
        files.push((format!("{}.svg", fig.name), fig.svg.into_bytes()));
        files.push((format!("{}.png", fig.name), fig.png));
    }
    files
        .iter()
        .map(|(name, bytes)| write(out_dir, name, bytes))
        .collect()
}

pub(crate) fn write(dir: &Path, name: &str, bytes: &[u8]) -> anyhow::Result<PathBuf> {
    let path = dir.join(name);
    v2x_common::atomic::write_atomic(&path, bytes)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// Reads a `summary.json`. Errors name the file and, for a value of the
/// wrong shape, the JSON path of the offending value (e.g.
/// `$.results[3].oar[2].truth`).
pub fn read_summary(path: &Path) -> anyhow::Result<Summary> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    match Summary::deserialize_value(&value) {
        Ok(s) => Ok(s),
        Err(e) => {
            let (at, msg) =
                locate(Kind::Summary, &value, "$".to_string()).unwrap_or_else(|| ("$".into(), e));
            anyhow::bail!("{}: not a v2xfuse summary: at {at}: {msg}", path.display())
        }
    }
}

/// Deserialises from a borrowed [`Value`], error as text.
trait FromValue: Sized {
    fn deserialize_value(v: &Value) -> Result<Self, String>;
}

impl<T: DeserializeOwned> FromValue for T {
    fn deserialize_value(v: &Value) -> Result<Self, String> {
        T::deserialize(v).map_err(|e| e.to_string())
    }
}

/// The parts of the schema, to find where a bad value sits.
#[derive(Clone, Copy)]
enum Kind {
    Summary,
    Scenario,
    V2x,
    Oar,
    Percentiles,
    Gospa,
    Clusters,
    Pdr,
    Provenance,
}

impl Kind {
    fn check(self, v: &Value) -> Option<String> {
        match self {
            Kind::Summary => Summary::deserialize_value(v).err(),
            Kind::Scenario => ScenarioResult::deserialize_value(v).err(),
            Kind::V2x => V2xResult::deserialize_value(v).err(),
            Kind::Oar => OarBin::deserialize_value(v).err(),
            Kind::Percentiles => Percentiles::deserialize_value(v).err(),
            Kind::Gospa => Gospa::deserialize_value(v).err(),
            Kind::Clusters => ClustersBin::deserialize_value(v).err(),
            Kind::Pdr => PdrBin::deserialize_value(v).err(),
            Kind::Provenance => Provenance::deserialize_value(v).err(),
        }
    }

    /// Nested parts: (key, is an array, kind).
    fn children(self) -> &'static [(&'static str, bool, Kind)] {
        match self {
            Kind::Summary => &[
                ("results", true, Kind::Scenario),
                ("v2x", true, Kind::V2x),
                ("provenance", false, Kind::Provenance),
            ],
            Kind::Scenario => &[
                ("oar", true, Kind::Oar),
                ("loc_error_m", false, Kind::Percentiles),
                ("gospa", false, Kind::Gospa),
                ("clusters_by_bin", true, Kind::Clusters),
            ],
            Kind::V2x => &[("pdr", true, Kind::Pdr)],
            _ => &[],
        }
    }
}

/// The deepest part of `v` (of schema part `kind`) that fails to
/// deserialise, as (JSON path, message); `None` if `v` is fine. A failing
/// field of a plain struct is named by serde's message (missing field,
/// invalid type) at the struct's path.
fn locate(kind: Kind, v: &Value, path: String) -> Option<(String, String)> {
    let msg = kind.check(v)?;
    for &(key, is_array, child) in kind.children() {
        let Some(cv) = v.get(key) else { continue };
        let cpath = format!("{path}.{key}");
        if is_array {
            let Some(items) = cv.as_array() else {
                return Some((cpath, format!("expected an array, found {cv}")));
            };
            for (i, item) in items.iter().enumerate() {
                if let Some(found) = locate(child, item, format!("{cpath}[{i}]")) {
                    return Some(found);
                }
            }
        } else if let Some(found) = locate(child, cv, cpath) {
            return Some(found);
        }
    }
    Some((path, msg))
}

/// The CSV tables: (file name, contents).
fn tables(s: &Summary) -> Vec<(&'static str, String)> {
    let mut oar =
        String::from("scenario,noise,bin_lo_m,bin_hi_m,oar,oar_unconstrained,matched,truth\n");
    let mut loc = String::from("scenario,noise,p5,p25,p50,p75,p95\n");
    let mut clusters = String::from("scenario,noise,bin_lo_m,bin_hi_m,clusters\n");
    let mut metrics = String::from(
        "scenario,noise,ghosts_per_tick,misses_per_tick,gospa_total,gospa_localisation,\
         gospa_missed,gospa_false,anees,clusters_per_bin\n",
    );
    for r in &s.results {
        let key = format!("{},{}", text(&r.scenario), text(&r.noise));
        for b in &r.oar {
            row(
                &mut oar,
                &key,
                &[
                    b.bin_m[0],
                    b.bin_m[1],
                    b.oar,
                    b.oar_unconstrained.unwrap_or(f64::NAN),
                ],
                &[b.matched, b.truth],
            );
        }
        let p = &r.loc_error_m;
        row(&mut loc, &key, &[p.p5, p.p25, p.p50, p.p75, p.p95], &[]);
        for b in &r.clusters_by_bin {
            row(
                &mut clusters,
                &key,
                &[b.bin_m[0], b.bin_m[1], b.clusters],
                &[],
            );
        }
        let g = &r.gospa;
        row(
            &mut metrics,
            &key,
            &[
                r.ghosts_per_tick,
                r.misses_per_tick,
                g.total,
                g.localisation,
                g.missed,
                g.false_,
                r.anees,
                r.clusters_per_bin,
            ],
            &[],
        );
    }
    let mut pdr = String::from("noise,bin_lo_m,bin_hi_m,pdr\n");
    let mut v2x = String::from("noise,cavs_per_object,cpms_per_object\n");
    for v in &s.v2x {
        let key = text(&v.noise);
        for b in &v.pdr {
            row(&mut pdr, &key, &[b.bin_m[0], b.bin_m[1], b.pdr], &[]);
        }
        row(&mut v2x, &key, &[v.cavs_per_object, v.cpms_per_object], &[]);
    }
    vec![
        ("oar.csv", oar),
        ("loc_error.csv", loc),
        ("clusters.csv", clusters),
        ("metrics.csv", metrics),
        ("pdr.csv", pdr),
        ("v2x.csv", v2x),
    ]
}

/// Appends `key,f...,n...` and a newline.
fn row(out: &mut String, key: &str, floats: &[f64], counts: &[u64]) {
    out.push_str(key);
    for &f in floats {
        out.push(',');
        out.push_str(&number(f));
    }
    for &n in counts {
        let _ = write!(out, ",{n}");
    }
    out.push('\n');
}

/// A float as CSV: the shortest text that reads back to the same value;
/// an empty cell for NaN or infinity (e.g. OAR of a bin without truth).
pub(crate) fn number(f: f64) -> String {
    if f.is_finite() {
        format!("{f}")
    } else {
        String::new()
    }
}

/// A text cell, quoted (RFC 4180) if it needs to be.
pub(crate) fn text(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::summary::SUMMARY_SCHEMA;

    /// A synthetic summary: 6 scenarios x 2 noise levels, 10 bins of 50 m,
    /// shapes like the study's (onboard OAR falls to 0 by 200 m, V2X stays
    /// high, the channel and GNSS cost a little).
    pub(crate) fn synthetic() -> Summary {
        let scenarios = ["O1", "O2", "V1", "V2", "V3", "V4"];
        let mut results = Vec::new();
        for noise in ["low", "high"] {
            let k = if noise == "high" { 2.0 } else { 1.0 };
            for (si, sc) in scenarios.iter().enumerate() {
                let onboard = sc.starts_with('O');
                let noisy = !matches!(*sc, "O1" | "V1");
                let oar = (0..10)
                    .map(|b| {
                        let c = 25.0 + 50.0 * b as f64;
                        let v = if onboard {
                            (1.0 - c / 200.0).max(0.0)
                        } else {
                            1.0 - 0.02 * si as f64 * k * c / 500.0
                        };
                        let truth = 1000 + 10 * b as u64;
                        OarBin {
                            bin_m: [50.0 * b as f64, 50.0 * (b + 1) as f64],
                            oar: v,
                            oar_unconstrained: None,
                            matched: (v * truth as f64).round() as u64,
                            truth,
                        }
                    })
                    .collect();
                let e = if noisy {
                    0.3 * k * (1.0 + 0.2 * si as f64)
                } else {
                    0.0
                };
                let clusters_by_bin = (0..10)
                    .map(|b| ClustersBin {
                        bin_m: [50.0 * b as f64, 50.0 * (b + 1) as f64],
                        clusters: if onboard && b >= 4 {
                            0.0
                        } else {
                            6.0 + 0.3 * si as f64 * k
                        },
                    })
                    .collect();
                results.push(ScenarioResult {
                    scenario: sc.to_string(),
                    noise: noise.to_string(),
                    oar,
                    loc_error_m: Percentiles {
                        p5: 0.2 * e,
                        p25: 0.6 * e,
                        p50: e,
                        p75: 1.4 * e,
                        p95: 2.5 * e,
                    },
                    clusters_per_bin: 6.0 + 0.3 * si as f64 * k,
                    clusters_by_bin,
                    ghosts_per_tick: 0.1 * si as f64 * k,
                    misses_per_tick: 0.2 * si as f64,
                    gospa: Gospa {
                        total: 3.0,
                        localisation: 1.0,
                        missed: 1.5,
                        false_: 0.5,
                    },
                    anees: 4.0 + 0.1 * si as f64,
                });
            }
        }
        let v2x = ["low", "high"]
            .iter()
            .map(|n| V2xResult {
                noise: n.to_string(),
                cavs_per_object: 2.5,
                cpms_per_object: 2.1,
                pdr: (0..10)
                    .map(|b| PdrBin {
                        bin_m: [50.0 * b as f64, 50.0 * (b + 1) as f64],
                        pdr: 0.98 - 0.05 * b as f64,
                    })
                    .collect(),
            })
            .collect();
        Summary {
            schema: SUMMARY_SCHEMA,
            runs: 10,
            seed: 42,
            config: serde_json::json!({"eval": {"match_threshold_m": 5.0}}),
            results,
            v2x,
            provenance: Provenance {
                version: "test".into(),
                jobs: 1,
                elapsed_s: 0.5,
                mode: "campaign".into(),
                supervision: None,
            },
        }
    }

    /// Asserts two summaries are equal up to float parsing: serde_json
    /// without its `float_roundtrip` feature may read a float back one ULP
    /// off, so numbers are compared to a few ULPs and everything else exactly.
    pub(crate) fn assert_same(a: &Summary, b: &Summary) {
        fn same(a: &Value, b: &Value, path: &str) {
            match (a, b) {
                (Value::Number(x), Value::Number(y)) => {
                    let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                    let tol = 4.0 * f64::EPSILON * x.abs().max(y.abs());
                    assert!((x - y).abs() <= tol, "{path}: {x} != {y}");
                }
                (Value::Array(x), Value::Array(y)) => {
                    assert_eq!(x.len(), y.len(), "{path}: lengths");
                    for (i, (u, v)) in x.iter().zip(y).enumerate() {
                        same(u, v, &format!("{path}[{i}]"));
                    }
                }
                (Value::Object(x), Value::Object(y)) => {
                    assert_eq!(
                        x.keys().collect::<Vec<_>>(),
                        y.keys().collect::<Vec<_>>(),
                        "{path}: keys"
                    );
                    for (k, u) in x {
                        same(u, &y[k], &format!("{path}.{k}"));
                    }
                }
                _ => assert_eq!(a, b, "{path}"),
            }
        }
        same(
            &serde_json::to_value(a).unwrap(),
            &serde_json::to_value(b).unwrap(),
            "$",
        );
    }

    /// Width and height of a PNG, decoded by the `png` crate (which checks
    /// the signature, the chunk layout and every chunk's CRC); RGB, 8 bit.
    fn png_dims(bytes: &[u8]) -> (u32, u32) {
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.bit_depth, png::BitDepth::Eight, "bit depth");
        assert_eq!(info.color_type, png::ColorType::Rgb, "colour type RGB");
        (info.width, info.height)
    }

    /// Crude well-formedness: an `<svg` root, closed, and every `<tag` has
    /// a matching close (self-closing or `</tag>`).
    fn assert_xmlish(svg: &str) {
        assert!(svg.trim_start().starts_with("<svg") || svg.contains("<?xml"));
        assert!(svg.trim_end().ends_with("</svg>"));
        let mut stack: Vec<String> = Vec::new();
        let mut rest = svg;
        while let Some(i) = rest.find('<') {
            let j = rest[i..].find('>').expect("unclosed tag") + i;
            let tag = &rest[i + 1..j];
            if tag.starts_with('?') || tag.starts_with('!') || tag.ends_with('/') {
            } else if let Some(name) = tag.strip_prefix('/') {
                assert_eq!(
                    stack.pop().as_deref(),
                    Some(name.trim()),
                    "mismatched </{name}>"
                );
            } else {
                stack.push(tag.split_whitespace().next().unwrap_or("").to_string());
            }
            rest = &rest[j + 1..];
        }
        assert!(stack.is_empty(), "unclosed elements {stack:?}");
    }

    /// Every file `write_outputs` writes.
    const FILES: [&str; 17] = [
        "oar.csv",
        "loc_error.csv",
        "clusters.csv",
        "metrics.csv",
        "pdr.csv",
        "v2x.csv",
        "oar_low.svg",
        "oar_low.png",
        "oar_high.svg",
        "oar_high.png",
        "loc_error.svg",
        "loc_error.png",
        "clusters_low.svg",
        "clusters_low.png",
        "clusters_high.svg",
        "clusters_high.png",
        "summary.json",
    ];
    /// The figures, without extension.
    const FIGURES: [&str; 5] = [
        "oar_low",
        "oar_high",
        "loc_error",
        "clusters_low",
        "clusters_high",
    ];

    #[test]
    fn writes_every_file() {
        let s = synthetic();
        let dir = tempfile::tempdir().unwrap();
        let written = write_outputs(&s, dir.path()).unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
            .collect();
        for f in FILES {
            assert!(names.iter().any(|n| n == f), "{f} not written: {names:?}");
            let bytes = std::fs::read(dir.path().join(f)).unwrap();
            assert!(!bytes.is_empty(), "{f} is empty");
        }
        assert_eq!(names, FILES);
        assert_eq!(names.last().map(String::as_str), Some("summary.json"));
        // No temporary file left behind.
        let entries = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(entries, 17);

        for stem in FIGURES {
            let svg = std::fs::read_to_string(dir.path().join(format!("{stem}.svg"))).unwrap();
            assert_xmlish(&svg);
            for sc in ["O1", "O2", "V1", "V2", "V3", "V4"] {
                assert!(svg.contains(sc), "{stem}.svg lacks {sc}");
            }
            let png = std::fs::read(dir.path().join(format!("{stem}.png"))).unwrap();
            assert_eq!(
                png_dims(&png),
                (figures::WIDTH, figures::HEIGHT),
                "{stem}.png"
            );
        }
        let loc = std::fs::read_to_string(dir.path().join("loc_error.svg")).unwrap();
        assert!(loc.contains("low noise") && loc.contains("high noise"));
    }

    fn csv(dir: &Path, name: &str) -> Vec<Vec<String>> {
        std::fs::read_to_string(dir.join(name))
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    }

    #[test]
    fn csv_headers_and_rows() {
        let s = synthetic();
        let dir = tempfile::tempdir().unwrap();
        write_derived(&s, dir.path()).unwrap();
        let cases: [(&str, &str, usize); 6] = [
            (
                "oar.csv",
                "scenario,noise,bin_lo_m,bin_hi_m,oar,oar_unconstrained,matched,truth",
                120,
            ),
            ("loc_error.csv", "scenario,noise,p5,p25,p50,p75,p95", 12),
            (
                "clusters.csv",
                "scenario,noise,bin_lo_m,bin_hi_m,clusters",
                120,
            ),
            (
                "metrics.csv",
                "scenario,noise,ghosts_per_tick,misses_per_tick,gospa_total,gospa_localisation,\
                 gospa_missed,gospa_false,anees,clusters_per_bin",
                12,
            ),
            ("pdr.csv", "noise,bin_lo_m,bin_hi_m,pdr", 20),
            ("v2x.csv", "noise,cavs_per_object,cpms_per_object", 2),
        ];
        for (name, header, rows) in cases {
            let t = csv(dir.path(), name);
            assert_eq!(t[0].join(","), header, "{name} header");
            assert_eq!(t.len() - 1, rows, "{name} rows");
            for r in &t {
                assert_eq!(r.len(), t[0].len(), "{name}: ragged row {r:?}");
            }
        }
        // Values read back exactly: V3 high, bin 450-500 m.
        let oar = csv(dir.path(), "oar.csv");
        let r = s
            .results
            .iter()
            .find(|r| r.scenario == "V3" && r.noise == "high")
            .unwrap();
        let b = &r.oar[9];
        let line = oar
            .iter()
            .find(|l| l[0] == "V3" && l[1] == "high" && l[2] == "450")
            .unwrap();
        assert_eq!(line[3], "500");
        assert_eq!(line[4].parse::<f64>().unwrap(), b.oar);
        assert_eq!(line[6].parse::<u64>().unwrap(), b.matched);
        assert_eq!(line[7].parse::<u64>().unwrap(), b.truth);
    }

    #[test]
    fn non_finite_is_an_empty_cell_and_text_is_quoted() {
        assert_eq!(number(f64::NAN), "");
        assert_eq!(number(f64::INFINITY), "");
        assert_eq!(number(0.1), "0.1");
        assert_eq!(number(450.0), "450");
        assert_eq!(text("V1"), "V1");
        assert_eq!(text("a,\"b\""), "\"a,\"\"b\"\"\"");
    }

    #[test]
    fn summary_round_trips() {
        let s = synthetic();
        let dir = tempfile::tempdir().unwrap();
        write_outputs(&s, dir.path()).unwrap();
        let back = read_summary(&dir.path().join(SUMMARY_FILE)).unwrap();
        assert_same(&back, &s);
    }

    #[test]
    fn read_errors_name_file_and_json_path() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(SUMMARY_FILE);
        let mut v = serde_json::to_value(synthetic()).unwrap();
        v["results"][3]["oar"][2]["truth"] = serde_json::json!("many");
        std::fs::write(&p, v.to_string()).unwrap();
        let e = format!("{:#}", read_summary(&p).unwrap_err());
        assert!(e.contains(&p.display().to_string()), "{e}");
        assert!(e.contains("$.results[3].oar[2]"), "{e}");
        assert!(e.contains("many"), "{e}");

        let mut v = serde_json::to_value(synthetic()).unwrap();
        v["v2x"][1]
            .as_object_mut()
            .unwrap()
            .remove("cpms_per_object");
        std::fs::write(&p, v.to_string()).unwrap();
        let e = format!("{:#}", read_summary(&p).unwrap_err());
        assert!(
            e.contains("$.v2x[1]") && e.contains("cpms_per_object"),
            "{e}"
        );

        std::fs::write(&p, "{\"runs\": 1,").unwrap();
        let e = format!("{:#}", read_summary(&p).unwrap_err());
        assert!(e.contains("not valid JSON") && e.contains("line 1"), "{e}");

        let e = format!(
            "{:#}",
            read_summary(&dir.path().join("absent.json")).unwrap_err()
        );
        assert!(e.contains("absent.json"), "{e}");
    }

    #[test]
    fn failed_write_keeps_previous_summary() {
        let s = synthetic();
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(SUMMARY_FILE);
        std::fs::write(&p, b"OLD").unwrap();

        // 1. An unwritable directory (only enforceable when not root).
        use std::os::unix::fs::PermissionsExt;
        let ro = std::fs::Permissions::from_mode(0o555);
        std::fs::set_permissions(dir.path(), ro).unwrap();
        let probe = std::fs::write(dir.path().join("probe"), b"");
        if probe.is_err() {
            let e = write_outputs(&s, dir.path()).unwrap_err();
            assert!(format!("{e:#}").contains("writing"), "{e:#}");
            assert_eq!(std::fs::read(&p).unwrap(), b"OLD");
        } else {
            std::fs::remove_file(dir.path().join("probe")).unwrap();
        }
        std::fs::set_permissions(dir.path(), std::fs::Permissions::from_mode(0o755)).unwrap();

        // 2. The temporary file of summary.json cannot be created (a
        //    non-empty directory sits at its path): works as root too.
        let tmp = dir
            .path()
            .join(format!(".{SUMMARY_FILE}.{}.tmp", std::process::id()));
        std::fs::create_dir(&tmp).unwrap();
        std::fs::write(tmp.join("x"), b"").unwrap();
        let e = write_outputs(&s, dir.path()).unwrap_err();
        assert!(format!("{e:#}").contains("summary.json"), "{e:#}");
        assert_eq!(std::fs::read(&p).unwrap(), b"OLD");

        // 3. An output "directory" that is a file.
        let file = dir.path().join("oar.csv");
        let e = write_outputs(&s, &file.join("sub")).unwrap_err();
        assert!(format!("{e:#}").contains("writing"), "{e:#}");
        assert_eq!(std::fs::read(&p).unwrap(), b"OLD");
    }
}
