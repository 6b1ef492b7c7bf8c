//! No capacity changes a result silently (issue 17, point 7): with
//! `channel.cpm.content = raw` (one CPM object per sensor track, the largest
//! V2X frame) the ego's fused list holds every object, so V1's OAR at
//! 450-500 m equals the `fused` content's within 0.01 (protocol v2's
//! capacities; v1 truncated it to about 0.5); a density the messages cannot
//! hold is refused before the run, naming the key and the limit; 120 veh/km
//! (documented) runs.

use e2e_tests::{read_json, v2xfuse, v2xfuse_ok};
use serde_json::Value;

fn study(dir: &std::path::Path, extra: &[&str]) -> Value {
    let out = dir.to_str().unwrap();
    let mut args = vec![
        "study",
        "--quiet",
        "--runs",
        "2",
        "--seed",
        "5",
        "--scenarios",
        "V1",
        "--noise",
        "high",
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    v2xfuse_ok(&args);
    read_json(&dir.join("summary.json"))
}

/// OAR of the bin starting at `from_m` and the mean clusters per bin.
fn far(s: &Value, from_m: f64) -> (f64, f64) {
    let r = &s["results"][0];
    let oar = r["oar"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["bin_m"][0].as_f64() == Some(from_m))
        .unwrap()["oar"]
        .as_f64()
        .unwrap();
    (oar, r["clusters_per_bin"].as_f64().unwrap())
}

#[test]
fn raw_cpm_content_is_not_truncated_far_away() {
    let d = tempfile::tempdir().unwrap();
    let fused = study(&d.path().join("fused"), &[]);
    let raw = study(
        &d.path().join("raw"),
        &["--set", "channel.cpm.content=\"raw\""],
    );
    for from in [400.0, 450.0] {
        let (f, cf) = far(&fused, from);
        let (r, cr) = far(&raw, from);
        assert!(f > 0.9, "fused OAR at {from} m: {f}");
        assert!((r - f).abs() <= 0.01, "at {from} m: raw {r} vs fused {f}");
        assert!(
            (cr - cf).abs() <= 0.1,
            "clusters per bin: raw {cr} vs fused {cf}"
        );
    }
}

#[test]
fn a_density_beyond_the_capacities_is_refused_before_the_run() {
    let d = tempfile::tempdir().unwrap();
    let o = d.path().join("dense");
    let res = v2xfuse(&[
        "run",
        "--ticks",
        "2",
        "--set",
        "world.density_veh_per_km=250",
        "--out",
        o.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&res.stderr).into_owned();
    assert!(!res.status.success());
    assert!(
        err.contains("density_veh_per_km") && err.contains("MAX_VEHICLES"),
        "{err}"
    );
    // Refused before any stage started: no log was written.
    assert!(!o.join("logs").exists(), "{err}");
}

#[test]
fn one_hundred_twenty_vehicles_per_km_run_through_the_processes() {
    let d = tempfile::tempdir().unwrap();
    let o = d.path().join("dense");
    v2xfuse_ok(&[
        "run",
        "--ticks",
        "3",
        "--set",
        "world.density_veh_per_km=120",
        "--out",
        o.to_str().unwrap(),
    ]);
    assert!(read_json(&o.join("summary.json"))["results"].is_array());
}
