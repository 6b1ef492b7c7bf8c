//! The JSON frame format of `v2xfuse fuse` (issue 5): one frame of track
//! lists already in the fusion frame, in; the fused clusters, out.
//!
//! Input: `{"sources": [{"id": n, "kind": "onboard"|"cpm", "tracks": [{"id":
//! n, "x": f, "y": f, "vx": f, "vy": f, "cov": [16 floats, row-major]}]}],
//! "ego": {"x": f, "y": f}}` (`ego` optional: it enables self-report
//! removal; optional `"vx"`, `"vy"`, `"sigma"` give its velocity and GNSS
//! sigma). Output: `{"clusters": [{"x", "y", "vx", "vy", "cov", "members":
//! [[source_id, track_id], ...]}], "counters": {...}}`.
//!
//! Parsing is strict: unknown fields, a covariance that is not 16 finite
//! values, not symmetric or not positive definite, duplicate source or track
//! ids all give a [`JsonError`] naming the source, the track and the field.

use serde::{Deserialize, Serialize};
use serde_json::Value;

use ipc_types::SourceKind;

use crate::linalg;
use crate::stage::{EgoTrack, FuseResult, Source, SourceTrack};

/// Why a JSON frame was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JsonError {
    /// Not JSON at all.
    #[error("input is not valid JSON: {0}")]
    Syntax(String),
    /// A field is missing, of the wrong type, or has a bad value.
    #[error("{location}: field `{field}`: {problem}")]
    Field {
        /// Where: `sources[i] (id n), tracks[j] (id m)` or `ego` or `top level`.
        location: String,
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
}

fn field_err(location: &str, field: &str, problem: impl Into<String>) -> JsonError {
    JsonError::Field {
        location: location.to_string(),
        field: field.to_string(),
        problem: problem.into(),
    }
}

fn get_f64(obj: &serde_json::Map<String, Value>, loc: &str, key: &str) -> Result<f64, JsonError> {
    let v = obj.get(key).ok_or_else(|| field_err(loc, key, "missing"))?;
    let f = v
        .as_f64()
        .ok_or_else(|| field_err(loc, key, format!("expected a number, found {v}")))?;
    if !f.is_finite() {
        return Err(field_err(loc, key, format!("{f} is not finite")));
    }
    Ok(f)
}

fn get_u32(obj: &serde_json::Map<String, Value>, loc: &str, key: &str) -> Result<u32, JsonError> {
    let v = obj.get(key).ok_or_else(|| field_err(loc, key, "missing"))?;
    v.as_u64()
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| {
            field_err(
                loc,
                key,
                format!("expected an integer 0..=4294967295, found {v}"),
            )
        })
}

fn check_keys(
    obj: &serde_json::Map<String, Value>,
    loc: &str,
    allowed: &[&str],
) -> Result<(), JsonError> {
    for k in obj.keys() {
        if !allowed.contains(&k.as_str()) {
            return Err(field_err(
                loc,
                k,
                format!("unknown field (expected one of {})", allowed.join(", ")),
            ));
        }
    }
    Ok(())
}

/// A parsed frame: sources and the optional ego track.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Sources in input order.
    pub sources: Vec<Source>,
    /// The ego track, if given.
    pub ego: Option<EgoTrack>,
}

/// Covariance floor of the JSON ego track (docs/model.md §3).
const EGO_FLOOR: f64 = 1e-4;

/// Parses and checks one frame.
pub fn parse_frame(text: &str) -> Result<Frame, JsonError> {
    let root: Value = serde_json::from_str(text).map_err(|e| JsonError::Syntax(e.to_string()))?;
    let top = root
        .as_object()
        .ok_or_else(|| field_err("top level", "(root)", "expected an object"))?;
    check_keys(top, "top level", &["sources", "ego"])?;
    let srcs = top
        .get("sources")
        .ok_or_else(|| field_err("top level", "sources", "missing"))?
        .as_array()
        .ok_or_else(|| field_err("top level", "sources", "expected an array"))?;
    let mut sources = Vec::with_capacity(srcs.len());
    // Duplicate checks in O(1) per id (a frame may hold 10^5 tracks).
    let mut source_ids = std::collections::HashSet::new();
    for (si, sv) in srcs.iter().enumerate() {
        let loc0 = format!("sources[{si}]");
        let so = sv
            .as_object()
            .ok_or_else(|| field_err(&loc0, "(source)", "expected an object"))?;
        check_keys(so, &loc0, &["id", "kind", "tracks"])?;
        let id = get_u32(so, &loc0, "id")?;
        let loc = format!("sources[{si}] (id {id})");
        let kind = match so.get("kind").and_then(Value::as_str) {
            Some("onboard") => SourceKind::OnboardSensor,
            Some("cpm") => SourceKind::Cpm,
            other => {
                let found = match (other, so.get("kind")) {
                    (Some(k), _) => format!("\"{k}\""),
                    (None, Some(v)) => v.to_string(),
                    (None, None) => "nothing (the field is missing)".to_string(),
                };
                return Err(field_err(
                    &loc,
                    "kind",
                    format!("expected \"onboard\" or \"cpm\", found {found}"),
                ));
            }
        };
        if !source_ids.insert((kind as u32, id)) {
            return Err(field_err(
                &loc,
                "id",
                format!("duplicate source id {id} of this kind"),
            ));
        }
        let tv = so
            .get("tracks")
            .ok_or_else(|| field_err(&loc, "tracks", "missing"))?
            .as_array()
            .ok_or_else(|| field_err(&loc, "tracks", "expected an array"))?;
        let mut tracks: Vec<SourceTrack> = Vec::with_capacity(tv.len());
        let mut track_ids = std::collections::HashSet::with_capacity(tv.len());
        for (ti, t) in tv.iter().enumerate() {
            let tloc0 = format!("{loc}, tracks[{ti}]");
            let to = t
                .as_object()
                .ok_or_else(|| field_err(&tloc0, "(track)", "expected an object"))?;
            check_keys(to, &tloc0, &["id", "x", "y", "vx", "vy", "cov"])?;
            let tid = get_u32(to, &tloc0, "id")?;
            let tloc = format!("{loc}, tracks[{ti}] (id {tid})");
            if !track_ids.insert(tid) {
                return Err(field_err(
                    &tloc,
                    "id",
                    format!("duplicate track id {tid} in this source"),
                ));
            }
            let state = [
                get_f64(to, &tloc, "x")?,
                get_f64(to, &tloc, "y")?,
                get_f64(to, &tloc, "vx")?,
                get_f64(to, &tloc, "vy")?,
            ];
            let cv = to
                .get("cov")
                .ok_or_else(|| field_err(&tloc, "cov", "missing"))?
                .as_array()
                .ok_or_else(|| field_err(&tloc, "cov", "expected an array of 16 numbers"))?;
            if cv.len() != 16 {
                return Err(field_err(
                    &tloc,
                    "cov",
                    format!("expected 16 numbers (row-major 4x4), found {}", cv.len()),
                ));
            }
            let mut cov = [0.0; 16];
            for (k, v) in cv.iter().enumerate() {
                cov[k] = v.as_f64().filter(|f| f.is_finite()).ok_or_else(|| {
                    field_err(
                        &tloc,
                        &format!("cov[{k}]"),
                        format!("expected a finite number, found {v}"),
                    )
                })?;
            }
            if linalg::asymmetry(&cov) > ipc_types::validate::SYMMETRY_TOLERANCE {
                return Err(field_err(&tloc, "cov", "not symmetric"));
            }
            if linalg::cholesky(&cov).is_none() {
                return Err(field_err(&tloc, "cov", "not positive definite"));
            }
            tracks.push(SourceTrack {
                id: tid,
                state,
                cov,
            });
        }
        sources.push(Source {
            kind,
            id,
            sub_source: 0,
            tracks,
        });
    }
    let ego = match top.get("ego") {
        None | Some(Value::Null) => None,
        Some(v) => {
            let eo = v
                .as_object()
                .ok_or_else(|| field_err("ego", "(ego)", "expected an object"))?;
            check_keys(eo, "ego", &["x", "y", "vx", "vy", "sigma"])?;
            let opt = |k: &str| -> Result<f64, JsonError> {
                if eo.contains_key(k) {
                    get_f64(eo, "ego", k)
                } else {
                    Ok(0.0)
                }
            };
            let sigma = opt("sigma")?;
            if sigma < 0.0 {
                return Err(field_err("ego", "sigma", format!("{sigma} is negative")));
            }
            Some(EgoTrack::new(
                [get_f64(eo, "ego", "x")?, get_f64(eo, "ego", "y")?],
                [opt("vx")?, opt("vy")?],
                sigma,
                EGO_FLOOR,
            ))
        }
    };
    Ok(Frame { sources, ego })
}

/// One output cluster.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonCluster {
    /// Fused x.
    pub x: f64,
    /// Fused y.
    pub y: f64,
    /// Fused vx.
    pub vx: f64,
    /// Fused vy.
    pub vy: f64,
    /// Fused covariance, row-major.
    pub cov: Vec<f64>,
    /// Members as [source_id, track_id].
    pub members: Vec<[u32; 2]>,
}

/// Output counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonCounters {
    /// Sources given.
    pub input_sources: u32,
    /// Tracks given.
    pub input_tracks: u32,
    /// Clusters formed before self-report removal.
    pub clusters: u32,
    /// Clusters dropped as self-reports.
    pub self_reports_removed: u32,
}

/// The output document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonOutput {
    /// Fused clusters.
    pub clusters: Vec<JsonCluster>,
    /// Counters.
    pub counters: JsonCounters,
}

/// Converts a fusion result to the output document.
pub fn to_output(r: &FuseResult) -> JsonOutput {
    JsonOutput {
        clusters: r
            .clusters
            .iter()
            .map(|c| JsonCluster {
                x: c.state[0],
                y: c.state[1],
                vx: c.state[2],
                vy: c.state[3],
                cov: c.cov.to_vec(),
                members: c
                    .members
                    .iter()
                    .map(|m| [m.source_id, m.track_id])
                    .collect(),
            })
            .collect(),
        counters: JsonCounters {
            input_sources: r.counters.input_sources,
            input_tracks: r.counters.input_tracks,
            clusters: r.counters.clusters,
            self_reports_removed: r.counters.self_reports_removed,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Fusion, FusionConfig};

    const COV: &str = "[1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]";

    fn doc(tracks_b: &str, ego: &str) -> String {
        format!(
            r#"{{"sources": [
                {{"id": 0, "kind": "onboard", "tracks": [{{"id": 1, "x": 10, "y": 0, "vx": 30, "vy": 0, "cov": {COV}}}]}},
                {{"id": 5, "kind": "cpm", "tracks": [{tracks_b}]}}
            ]{ego}}}"#
        )
    }

    #[test]
    fn round_trip_fuses_and_removes_self_report() {
        let b = format!(
            r#"{{"id": 3, "x": 10.5, "y": 0, "vx": 30, "vy": 0, "cov": {COV}}}, {{"id": 4, "x": 100.2, "y": 0, "vx": 30, "vy": 0, "cov": {COV}}}"#
        );
        let frame = parse_frame(&doc(&b, r#", "ego": {"x": 100, "y": 0}"#)).unwrap();
        let mut f = Fusion::new(&FusionConfig::default()).unwrap();
        let out = to_output(&f.fuse_sources(&frame.sources, frame.ego));
        assert_eq!(out.clusters.len(), 1);
        assert_eq!(out.clusters[0].members, vec![[0, 1], [5, 3]]);
        assert!((out.clusters[0].x - 10.25).abs() < 1e-9);
        assert_eq!(out.counters.self_reports_removed, 1);
        let text = serde_json::to_string(&out).unwrap();
        assert!(text.contains("\"members\":[[0,1],[5,3]]"));
    }

    #[test]
    fn errors_name_source_track_and_field() {
        let bad_cov = r#"{"id": 3, "x": 1, "y": 0, "vx": 0, "vy": 0, "cov": [1,0,0]}"#;
        let e = parse_frame(&doc(bad_cov, "")).unwrap_err().to_string();
        assert!(
            e.contains("sources[1] (id 5)") && e.contains("tracks[0] (id 3)") && e.contains("cov"),
            "{e}"
        );
        let missing = format!(r#"{{"id": 3, "x": 1, "y": 0, "vx": 0, "cov": {COV}}}"#);
        let e = parse_frame(&doc(&missing, "")).unwrap_err().to_string();
        assert!(
            e.contains("tracks[0] (id 3)") && e.contains("`vy`") && e.contains("missing"),
            "{e}"
        );
        let not_pd = r#"{"id": 3, "x": 1, "y": 0, "vx": 0, "vy": 0, "cov": [1,0,0,0, 0,-1,0,0, 0,0,1,0, 0,0,0,1]}"#;
        let e = parse_frame(&doc(not_pd, "")).unwrap_err().to_string();
        assert!(e.contains("positive definite"), "{e}");
        let e = parse_frame("{\"sources\": [{\"id\": 1, \"kind\": \"radar\", \"tracks\": []}]}")
            .unwrap_err()
            .to_string();
        assert!(e.contains("sources[0] (id 1)") && e.contains("kind"), "{e}");
        assert!(matches!(parse_frame("{oops"), Err(JsonError::Syntax(_))));
        let e = parse_frame("{\"sources\": [], \"extra\": 1}")
            .unwrap_err()
            .to_string();
        assert!(e.contains("extra"), "{e}");
    }
}
