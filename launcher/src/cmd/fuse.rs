//! `v2xfuse fuse`: fuses one frame of track lists read as JSON on stdin and
//! prints the fused clusters as JSON on stdout (format: `fusion::json`), so
//! a frame can be replayed through several algorithms and compared.
//!
//! No track is dropped without a word: the frame is refused, naming the
//! source, the track and the field, when a track is one the fusion stage
//! would reject (|state| above `fusion.max_abs_state` = 1e7 or a variance
//! above `fusion.max_variance` = 1e10, besides the reader's own checks:
//! finite numbers, a symmetric positive-definite covariance); a track the
//! stage still rejects fails the command with the stage's reasons. Every
//! input track is then either a member of an output cluster or of the
//! ego's self-report cluster (counted in `counters.self_reports_removed`).
//!
//! Input limits, checked with an error naming the limit (memory stays
//! linear in the input): [`MAX_INPUT_BYTES`] bytes, [`MAX_FRAME_TRACKS`]
//! tracks, and at most [`PAIRS_PER_TRACK`] candidate pairs per track (but
//! never less than [`MIN_PAIR_LIMIT`] in all) — pairs of tracks of
//! different sources inside the gate, which association holds in memory
//! all at once (thousands of tracks at one spot would otherwise need
//! memory quadratic in their number). The pairs are counted before
//! association in O(tracks) memory.

use std::io::{Read, Write};

use anyhow::{Context, Result, bail};
use fusion::json::{Frame, JsonOutput};

/// Arguments of `v2xfuse fuse`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct Args {
    /// Association algorithm (greedy, hungarian, auction).
    #[arg(long, default_value = "greedy")]
    pub association: String,
    /// Fusion rule (ci, ci-full-trace, ci-det, fast-ci, weighted-average).
    #[arg(long, default_value = "ci")]
    pub fusion: String,
    /// Euclidean gate, metres (default 5; only with --gate-kind euclidean).
    #[arg(long)]
    pub gate: Option<f64>,
    /// Gate kind (euclidean, mahalanobis).
    #[arg(long, default_value = "euclidean")]
    pub gate_kind: String,
    /// Mahalanobis gate threshold on d^2 (default 9.2103; only with
    /// --gate-kind mahalanobis).
    #[arg(long)]
    pub gate_d2: Option<f64>,
}

/// Largest frame read from stdin, bytes (64 MiB: about 200 000 tracks).
pub const MAX_INPUT_BYTES: u64 = 64 << 20;

/// Most tracks in one frame (all sources together).
pub const MAX_FRAME_TRACKS: usize = 200_000;

/// Candidate pairs allowed per input track (on average over the frame).
pub const PAIRS_PER_TRACK: u64 = 128;

/// Candidate pairs always allowed, whatever the track count (4 Mi pairs,
/// 64 MiB of pair records).
pub const MIN_PAIR_LIMIT: u64 = 1 << 22;

/// Runs `v2xfuse fuse`.
pub fn run(args: Args) -> Result<()> {
    let mut text = String::new();
    std::io::stdin()
        .take(MAX_INPUT_BYTES + 1)
        .read_to_string(&mut text)
        .context("reading stdin")?;
    let out = fuse_text(&args, &text)?;
    let mut stdout = std::io::stdout().lock();
    serde_json::to_writer(&mut stdout, &out).context("writing stdout")?;
    writeln!(stdout).context("writing stdout")?;
    stdout.flush().context("writing stdout")?;
    Ok(())
}

/// The fusion configuration of `args`.
fn config(args: &Args) -> Result<fusion::FusionConfig> {
    let bad = "invalid fusion options";
    let mut cfg = fusion::FusionConfig {
        association: args.association.parse().context(bad)?,
        fusion: args.fusion.parse().context(bad)?,
        gate: args.gate_kind.parse().context(bad)?,
        ..Default::default()
    };
    // Each gate option belongs to one gate kind: refused with the other,
    // not ignored.
    match (cfg.gate.as_str(), args.gate, args.gate_d2) {
        ("euclidean", _, Some(d)) => bail!(
            "--gate-d2 {d}: the Mahalanobis threshold does not apply with --gate-kind euclidean; use --gate"
        ),
        (kind, Some(g), _) if kind != "euclidean" => bail!(
            "--gate {g}: the Euclidean gate in metres does not apply with --gate-kind {kind}; use --gate-d2"
        ),
        _ => {}
    }
    if let Some(g) = args.gate {
        cfg.gate_m = g;
    }
    if let Some(d) = args.gate_d2 {
        cfg.mahalanobis_threshold = d;
    }
    Ok(cfg)
}

/// Parses, checks and fuses one frame given as JSON text (the command
/// without its stdin and stdout).
pub fn fuse_text(args: &Args, text: &str) -> Result<JsonOutput> {
    let cfg = config(args)?;
    let mut stage = fusion::Fusion::new(&cfg).context("invalid fusion options")?;
    if text.len() as u64 > MAX_INPUT_BYTES {
        bail!(
            "the frame on stdin is larger than {MAX_INPUT_BYTES} bytes (the input limit of v2xfuse fuse)"
        );
    }
    let frame = fusion::json::parse_frame(text).context("reading the frame on stdin")?;
    check_frame(&cfg, &frame)?;
    let result = stage.fuse_sources(&frame.sources, frame.ego);
    let r = &result.reasons;
    if result.counters.rejected_tracks > 0 {
        bail!(
            "the fusion stage rejected {} of {} tracks ({} not finite, {} out of range, {} not positive definite): \
             no result is printed rather than one missing them",
            result.counters.rejected_tracks,
            result.counters.input_tracks,
            r.non_finite,
            r.out_of_range,
            r.not_pd_rejected
        );
    }
    Ok(fusion::json::to_output(&result))
}

/// The limits of the module documentation: track count, the plausibility
/// ranges of the fusion stage, candidate pairs.
fn check_frame(cfg: &fusion::FusionConfig, frame: &Frame) -> Result<()> {
    let tracks: usize = frame.sources.iter().map(|s| s.tracks.len()).sum();
    if tracks > MAX_FRAME_TRACKS {
        bail!(
            "the frame holds {tracks} tracks, more than {MAX_FRAME_TRACKS} (the input limit of v2xfuse fuse)"
        );
    }
    for (si, s) in frame.sources.iter().enumerate() {
        for (ti, t) in s.tracks.iter().enumerate() {
            let at = || format!("sources[{si}] (id {}), tracks[{ti}] (id {})", s.id, t.id);
            for (k, name) in ["x", "y", "vx", "vy"].iter().enumerate() {
                let v = t.state[k];
                if v.abs() > cfg.max_abs_state {
                    bail!(
                        "{}: field `{name}`: {v} is outside ±{} (fusion.max_abs_state; the fusion stage \
                         would drop this track)",
                        at(),
                        cfg.max_abs_state
                    );
                }
            }
            for (k, name) in ["xx", "yy", "vxvx", "vyvy"].iter().enumerate() {
                let v = t.cov[k * 5];
                if v > cfg.max_variance {
                    bail!(
                        "{}: field `cov[{}]` (variance {name}): {v} is above {} (fusion.max_variance; \
                         the fusion stage would drop this track)",
                        at(),
                        k * 5,
                        cfg.max_variance
                    );
                }
            }
        }
    }
    let limit = pair_limit(tracks);
    let pairs = count_pairs(cfg, frame, limit);
    if pairs > limit {
        bail!(
            "the frame's {tracks} tracks form more than {limit} candidate pairs (tracks of different \
             sources inside the gate; the limit is {PAIRS_PER_TRACK} per track, at least \
             {MIN_PAIR_LIMIT}): too many tracks at one spot to associate in memory linear in the input"
        );
    }
    Ok(())
}

/// The candidate-pair limit of a frame of `tracks` tracks.
pub fn pair_limit(tracks: usize) -> u64 {
    (tracks as u64 * PAIRS_PER_TRACK).max(MIN_PAIR_LIMIT)
}

/// Pairs of tracks of different sources inside the gate (for the
/// `mahalanobis4` gate, inside its candidate radius or Euclidean floor),
/// counted by a sweep along x in O(tracks) memory; the count stops once
/// it exceeds `stop`. An upper bound of the pairs association holds: the
/// ego track's pairs count too.
pub fn count_pairs(cfg: &fusion::FusionConfig, frame: &Frame, stop: u64) -> u64 {
    // (x, y, position covariance xx xy yy, source)
    let mut items: Vec<([f64; 2], [f64; 3], u32)> = Vec::new();
    for (si, s) in frame.sources.iter().enumerate() {
        for t in &s.tracks {
            items.push((
                [t.state[0], t.state[1]],
                [t.cov[0], t.cov[1], t.cov[5]],
                si as u32,
            ));
        }
    }
    if let Some(e) = &frame.ego {
        items.push((
            [e.state[0], e.state[1]],
            [e.cov[0], e.cov[1], e.cov[5]],
            u32::MAX,
        ));
    }
    items.sort_unstable_by(|a, b| a.0[0].total_cmp(&b.0[0]));
    let max_pxx = items.iter().fold(0.0f64, |m, it| m.max(it.1[0]));
    let (mahalanobis, radius) = match cfg.gate.as_str() {
        "mahalanobis" => (true, 0.0),
        "mahalanobis4" => (false, cfg.candidate_radius_m.max(cfg.gate_floor_m)),
        _ => (false, cfg.gate_m),
    };
    let mut pairs = 0u64;
    for i in 0..items.len() {
        let (a, ac, asrc) = items[i];
        let reach = if mahalanobis {
            (cfg.mahalanobis_threshold * (ac[0] + max_pxx)).sqrt()
        } else {
            radius
        };
        for &(b, bc, bsrc) in &items[i + 1..] {
            let dx = b[0] - a[0];
            if dx >= reach {
                break;
            }
            if asrc == bsrc {
                continue;
            }
            let dy = b[1] - a[1];
            let inside = if mahalanobis {
                let (sxx, sxy, syy) = (ac[0] + bc[0], ac[1] + bc[1], ac[2] + bc[2]);
                let det = sxx * syy - sxy * sxy;
                det > 0.0
                    && (dx * dx * syy - 2.0 * dx * dy * sxy + dy * dy * sxx) / det
                        < cfg.mahalanobis_threshold
            } else {
                dx * dx + dy * dy < radius * radius
            };
            if inside {
                pairs += 1;
                if pairs > stop {
                    return pairs;
                }
            }
        }
    }
    pairs
}

#[cfg(test)]
mod tests {
    use super::*;

    const COV: &str = "[1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]";

    fn args() -> Args {
        Args {
            association: "greedy".into(),
            fusion: "ci".into(),
            gate_kind: "euclidean".into(),
            ..Default::default()
        }
    }

    /// `n` CPM sources of one track each, all at x0 + spacing * k.
    fn frame(n: usize, spacing: f64) -> String {
        let srcs: Vec<String> = (0..n)
            .map(|k| {
                format!(
                    r#"{{"id": {k}, "kind": "cpm", "tracks": [{{"id": 0, "x": {}, "y": 0, "vx": 30, "vy": 0, "cov": {COV}}}]}}"#,
                    100.0 + spacing * k as f64
                )
            })
            .collect();
        format!(r#"{{"sources": [{}]}}"#, srcs.join(","))
    }

    /// Issue 17: a track with |x| > 1e7 or a variance > 1e10 was dropped
    /// with exit 0 and no counter; now the frame is refused naming it.
    #[test]
    fn implausible_tracks_are_refused_by_name() {
        let doc = |x: &str, var: &str| {
            format!(
                r#"{{"sources": [{{"id": 0, "kind": "onboard", "tracks": [{{"id": 1, "x": 1, "y": 0, "vx": 0, "vy": 0, "cov": {COV}}}]}},
                {{"id": 7, "kind": "cpm", "tracks": [{{"id": 4, "x": {x}, "y": 0, "vx": 0, "vy": 0, "cov": [{var},0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}}]}}]}}"#
            )
        };
        let ok = fuse_text(&args(), &doc("2", "1")).unwrap();
        assert_eq!(ok.counters.input_tracks, 2);
        let e = format!("{:#}", fuse_text(&args(), &doc("2e7", "1")).unwrap_err());
        assert!(
            e.contains("sources[1] (id 7), tracks[0] (id 4)")
                && e.contains("`x`")
                && e.contains("20000000")
                && e.contains("fusion.max_abs_state"),
            "{e}"
        );
        let e = format!("{:#}", fuse_text(&args(), &doc("2", "2e10")).unwrap_err());
        assert!(
            e.contains("tracks[0] (id 4)")
                && e.contains("cov[0]")
                && e.contains("fusion.max_variance"),
            "{e}"
        );
    }

    /// Issue 17: 20 000 tracks at one spot took 3.2 GB (all-pairs
    /// candidate list) and then aborted. Now refused before association,
    /// quickly and naming the limit; the pair count stops at the limit.
    #[test]
    fn many_tracks_at_one_spot_are_refused_with_the_limit() {
        let text = frame(20_000, 0.0);
        let e = format!("{:#}", fuse_text(&args(), &text).unwrap_err());
        assert!(
            e.contains("20000 tracks") && e.contains("candidate pairs") && e.contains("per track"),
            "{e}"
        );
        let f = fusion::json::parse_frame(&text).unwrap();
        let cfg = config(&args()).unwrap();
        assert_eq!(count_pairs(&cfg, &f, 1000), 1001);
        // The same count spread 10 m apart (outside the 5 m gate): no pair,
        // fused, every track its own cluster.
        let spread = fuse_text(&args(), &frame(20_000, 10.0)).unwrap();
        assert_eq!(spread.clusters.len(), 20_000);
        // At one spot but few enough: one cluster of all of them.
        let few = fuse_text(&args(), &frame(200, 0.0)).unwrap();
        assert_eq!(few.clusters.len(), 1);
        assert_eq!(few.clusters[0].members.len(), 200);
    }

    /// The pair count equals the pairs of the definition (brute force).
    #[test]
    fn pair_count_matches_brute_force() {
        let text = frame(300, 0.7);
        let f = fusion::json::parse_frame(&text).unwrap();
        for gate_kind in ["euclidean", "mahalanobis"] {
            let a = Args {
                gate_kind: gate_kind.into(),
                ..args()
            };
            let cfg = config(&a).unwrap();
            let xs: Vec<f64> = f.sources.iter().map(|s| s.tracks[0].state[0]).collect();
            let mut want = 0u64;
            for i in 0..xs.len() {
                for j in i + 1..xs.len() {
                    let d2 = (xs[i] - xs[j]).powi(2);
                    let inside = if gate_kind == "euclidean" {
                        d2 < 25.0
                    } else {
                        d2 / 2.0 < cfg.mahalanobis_threshold
                    };
                    want += inside as u64;
                }
            }
            assert!(want > 300, "{gate_kind}: {want}");
            assert_eq!(count_pairs(&cfg, &f, u64::MAX), want, "{gate_kind}");
        }
    }

    use proptest::prelude::*;

    /// One track of a generated frame: ids from a small range (duplicates
    /// happen), positions near each other (clusters form) or extreme.
    fn track_value() -> impl Strategy<Value = serde_json::Value> {
        let coord = prop_oneof![
            200 => -20.0f64..20.0,
            1 => Just(2e7),
            1 => Just(f64::MAX),
        ];
        let var = prop_oneof![
            200 => 0.01f64..4.0,
            1 => Just(-1.0),
            1 => Just(3e10),
        ];
        (
            0u32..40,
            coord.clone(),
            coord,
            -40.0f64..40.0,
            var,
            -0.5f64..0.5,
            proptest::bool::weighted(0.99),
        )
            .prop_map(|(id, x, y, vx, v, rho, symmetric)| {
                let c = rho * v;
                let cov = [
                    v,
                    c,
                    0.0,
                    0.0,
                    if symmetric { c } else { c + 0.3 },
                    v,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                ];
                serde_json::json!({"id": id, "x": x, "y": y, "vx": vx, "vy": 0.0, "cov": cov})
            })
    }

    fn frame_value() -> impl Strategy<Value = serde_json::Value> {
        let source = (
            0u32..12,
            prop_oneof![20 => Just("onboard"), 20 => Just("cpm"), 1 => Just("radar")],
            proptest::collection::vec(track_value(), 0..6),
        )
            .prop_map(
                |(id, kind, tracks)| serde_json::json!({"id": id, "kind": kind, "tracks": tracks}),
            );
        (
            proptest::collection::vec(source, 0..6),
            proptest::option::of((-20.0f64..20.0, -5.0f64..5.0)),
        )
            .prop_map(|(sources, ego)| match ego {
                Some((x, y)) => serde_json::json!({"sources": sources, "ego": {"x": x, "y": y}}),
                None => serde_json::json!({"sources": sources}),
            })
    }

    /// (source id, track id, is a CPM track) of every input track.
    fn input_tracks(v: &serde_json::Value) -> Vec<(u32, u32, bool)> {
        let mut out = Vec::new();
        for s in v["sources"].as_array().into_iter().flatten() {
            for t in s["tracks"].as_array().into_iter().flatten() {
                out.push((
                    s["id"].as_u64().unwrap() as u32,
                    t["id"].as_u64().unwrap() as u32,
                    s["kind"] == "cpm",
                ));
            }
        }
        out
    }

    static FUSED: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    static ERRORS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

    /// The generator exercises both outcomes (run after the property).
    #[test]
    fn fuse_reader_property_sees_results_and_errors() {
        fuse_reader_errs_or_accounts_for_every_track();
        let (f, e) = (
            FUSED.load(std::sync::atomic::Ordering::Relaxed),
            ERRORS.load(std::sync::atomic::Ordering::Relaxed),
        );
        assert!(f > 100 && e > 20, "fused {f}, errors {e}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        /// The `fuse` reader over generated frames (duplicates, unknown
        /// kinds, huge values, non-positive-definite and asymmetric
        /// covariances, with and without an ego): an error or a result,
        /// never a panic, and no silent drop: every input track is in one
        /// output cluster, except the CPM tracks of a counted self-report
        /// cluster (at most one per CPM source).
        #[test]
        fn fuse_reader_errs_or_accounts_for_every_track(
            v in frame_value(),
            association in prop_oneof![Just("greedy"), Just("hungarian"), Just("auction")],
        ) {
            let a = Args { association: association.to_string(), ..args() };
            let text = v.to_string();
            let out = match fuse_text(&a, &text) {
                Ok(out) => out,
                Err(e) => {
                    ERRORS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let text = format!("{e:#}");
                    prop_assert!(!text.is_empty());
                    return Ok(());
                }
            };
            FUSED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let input = input_tracks(&v);
            prop_assert_eq!(out.counters.input_tracks as usize, input.len());
            let mut left: Vec<(u32, u32, bool)> = input.clone();
            for c in &out.clusters {
                for m in &c.members {
                    let k = left.iter().position(|&(s, t, _)| [s, t] == *m);
                    prop_assert!(k.is_some(), "member {:?} is no input track (or twice)", m);
                    left.swap_remove(k.unwrap());
                }
            }
            if !left.is_empty() {
                prop_assert!(v.get("ego").is_some(), "dropped without an ego: {:?}", left);
                prop_assert!(out.counters.self_reports_removed == 1, "{:?}", left);
                prop_assert!(left.iter().all(|&(_, _, cpm)| cpm), "{:?}", left);
                let mut srcs: Vec<u32> = left.iter().map(|&(s, _, _)| s).collect();
                srcs.sort_unstable();
                srcs.dedup();
                prop_assert_eq!(srcs.len(), left.len(), "two tracks of one source in a self-report");
            }
        }

        /// Arbitrary JSON-ish text: an error or a result, never a panic.
        #[test]
        fn fuse_reader_never_panics_on_text(text in r#"[{}\[\]",:0-9a-z.eE+ -]{0,160}"#) {
            let _ = fuse_text(&args(), &text);
        }

        /// Generated frames with one token cut, repeated or replaced.
        #[test]
        fn fuse_reader_never_panics_on_damaged_frames(
            v in frame_value(),
            at in any::<proptest::sample::Index>(),
            len in 0usize..8,
            with in r#"[{}\[\]",:0-9a-z.-]{0,4}"#,
        ) {
            let text = v.to_string();
            let i = at.index(text.len().max(1)).min(text.len());
            let j = (i + len).min(text.len());
            let damaged = format!("{}{}{}", &text[..i], with, &text[j..]);
            let _ = fuse_text(&args(), &damaged);
        }
    }

    /// Issue 17: "found None" was printed for a missing kind.
    #[test]
    fn reader_errors_are_in_plain_words() {
        let e = format!(
            "{:#}",
            fuse_text(&args(), r#"{"sources": [{"id": 1, "tracks": []}]}"#).unwrap_err()
        );
        assert!(e.contains("found nothing") && !e.contains("None"), "{e}");
        let e = format!(
            "{:#}",
            fuse_text(
                &args(),
                r#"{"sources": [{"id": 1, "kind": "radar", "tracks": []}]}"#
            )
            .unwrap_err()
        );
        assert!(e.contains("found \"radar\"") && !e.contains("Some("), "{e}");
        let e = format!(
            "{:#}",
            fuse_text(
                &args(),
                r#"{"sources": [{"id": 1, "kind": 7, "tracks": []}]}"#
            )
            .unwrap_err()
        );
        assert!(e.contains("found 7"), "{e}");
    }

    #[test]
    fn duplicate_ids_are_refused_by_name() {
        let t = format!(r#"{{"id": 3, "x": 1, "y": 0, "vx": 0, "vy": 0, "cov": {COV}}}"#);
        let dup_track =
            format!(r#"{{"sources": [{{"id": 1, "kind": "cpm", "tracks": [{t}, {t}]}}]}}"#);
        let e = format!("{:#}", fuse_text(&args(), &dup_track).unwrap_err());
        assert!(e.contains("duplicate track id 3"), "{e}");
        let dup_source = format!(
            r#"{{"sources": [{{"id": 1, "kind": "cpm", "tracks": [{t}]}}, {{"id": 1, "kind": "cpm", "tracks": []}}]}}"#
        );
        let e = format!("{:#}", fuse_text(&args(), &dup_source).unwrap_err());
        assert!(e.contains("duplicate source id 1"), "{e}");
        // One id, two kinds: two sources.
        let two_kinds = format!(
            r#"{{"sources": [{{"id": 1, "kind": "cpm", "tracks": [{t}]}}, {{"id": 1, "kind": "onboard", "tracks": [{t}]}}]}}"#
        );
        assert_eq!(fuse_text(&args(), &two_kinds).unwrap().clusters.len(), 1);
    }

    #[test]
    fn gate_options_of_the_other_kind_are_refused() {
        let e = config(&Args {
            gate_kind: "mahalanobis".into(),
            gate: Some(3.0),
            ..args()
        })
        .unwrap_err();
        assert!(format!("{e}").contains("--gate 3"), "{e}");
        let e = config(&Args {
            gate_d2: Some(3.0),
            ..args()
        })
        .unwrap_err();
        assert!(format!("{e}").contains("--gate-d2 3"), "{e}");
    }
}
