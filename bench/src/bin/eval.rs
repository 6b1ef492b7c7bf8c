//! Time per tick evaluation of the eval stage (docs/model.md §7) on synthetic
//! ticks of the study's size, and the component split of the OAR
//! assignment against one dense problem (the baseline, same run).
//!
//! `cargo run --release -p bench --bin eval [ticks]`

use std::time::Instant;

use eval::assign::{self, Point};
use eval::synthetic::{SceneParams, synthetic_tick};
use eval::{EvalConfig, ScenarioAccumulator, TickInput, evaluate_tick};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let r = ((q / 100.0 * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[r - 1]
}

fn report(name: &str, mut us: Vec<f64>) -> f64 {
    us.sort_by(f64::total_cmp);
    let mean = us.iter().sum::<f64>() / us.len() as f64;
    println!(
        "{name:<34} mean {mean:8.1} us  p50 {:8.1}  p99 {:8.1}  max {:8.1}",
        percentile(&us, 50.0),
        percentile(&us, 99.0),
        us[us.len() - 1]
    );
    mean
}

fn main() {
    let ticks: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let cfg = EvalConfig::default();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "eval bench: {ticks} synthetic ticks per case, release build, 1 thread ({cores} cores available)"
    );
    for (case, params, v2x) in [
        ("V2X (700 m view, 10 ghosts)", SceneParams::default(), true),
        (
            "onboard (200 m view, 2 ghosts)",
            SceneParams {
                detect_range_m: 200.0,
                ghosts: 2,
                inputs_per_object: 5,
                ..SceneParams::default()
            },
            false,
        ),
        (
            "V2X high noise (50 ghosts)",
            SceneParams {
                fused_error_m: 4.0,
                input_error_m: 10.0,
                ghosts: 50,
                ..SceneParams::default()
            },
            true,
        ),
    ] {
        let scenes: Vec<_> = (0..ticks).map(|s| synthetic_tick(&params, s)).collect();
        let n_fused: usize = scenes.iter().map(|s| s.fused.count as usize).sum();
        let n_in: usize = scenes.iter().map(|s| s.aligned.len()).sum();
        println!(
            "\n{case}: {:.0} fused objects, {:.0} aligned inputs, {} vehicles per tick",
            n_fused as f64 / ticks as f64,
            n_in as f64 / ticks as f64,
            scenes[0].gt.count
        );
        let mut full = Vec::new();
        let mut acc = ScenarioAccumulator::default();
        for s in &scenes {
            let t = TickInput {
                gt: &s.gt,
                ego_id: s.ego_id,
                fused: &s.fused,
                aligned_inputs: &s.aligned,
                uses_v2x: v2x,
            };
            let t0 = Instant::now();
            let e = evaluate_tick(&cfg, &t);
            acc.add_eval(&e.expect("synthetic ticks are valid"));
            full.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        let mean_full = report("evaluate_tick + add (all metrics)", full);
        // The pieces, on the same inputs in the evaluation frame.
        let mut split = Vec::new();
        let mut dense = Vec::new();
        let mut unc = Vec::new();
        let mut gospa = Vec::new();
        for s in &scenes {
            let ego = [s.gt.vehicles[0].x, s.gt.vehicles[0].y];
            let truth: Vec<Point> = s.gt.vehicles()[1..]
                .iter()
                .map(|v| [v.x - ego[0], v.y - ego[1]])
                .filter(|p| p[0].hypot(p[1]) < cfg.truth_range_m)
                .collect();
            let fused: Vec<Point> = s
                .fused
                .objects()
                .iter()
                .map(|o| [o.state[0] - ego[0], o.state[1] - ego[1]])
                .collect();
            let t0 = Instant::now();
            let a = assign::constrained(&truth, &fused, cfg.match_threshold_m);
            split.push(t0.elapsed().as_secs_f64() * 1e6);
            let t0 = Instant::now();
            let b = assign::constrained_dense(&truth, &fused, cfg.match_threshold_m);
            dense.push(t0.elapsed().as_secs_f64() * 1e6);
            assert_eq!(
                a.iter().flatten().count(),
                b.iter().flatten().count(),
                "split and dense disagree"
            );
            let t0 = Instant::now();
            let u = std::hint::black_box(assign::unconstrained(&truth, &fused));
            unc.push(t0.elapsed().as_secs_f64() * 1e6);
            assert_eq!(u.len(), truth.len());
            let t0 = Instant::now();
            std::hint::black_box(assign::gospa(&truth, &fused, cfg.gospa_c_m, cfg.gospa_p));
            gospa.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        let m_split = report("constrained, component split", split);
        let m_dense = report("constrained, one dense (baseline)", dense);
        let m_unc = report("unconstrained (opt-in, dense)", unc);
        report("gospa (component split)", gospa);
        println!(
            "split / dense time ratio {:.3} (x{:.1} faster); full study 1e6 tick evaluations: {:.0} s of one core",
            m_split / m_dense,
            m_dense / m_split,
            mean_full * 1e6 / 1e6
        );
        println!(
            "unconstrained (eval.unconstrained = true) / constrained time ratio {:.1}",
            m_unc / m_split
        );
        let m = acc.finish(&cfg);
        println!(
            "sanity: OAR 0-50 m {:.3}, ghosts/tick {:.1}, GOSPA {:.2} m, loc p50 {:.2} m",
            m.oar[0].oar, m.ghosts_per_tick, m.gospa.total, m.loc_error_m.p50
        );
    }
}
