//! Paired statistics of a sweep (`v2xfuse sweep`): which metrics a
//! comparison holds ([`Layout`]), their per-run values, and the standard
//! error of the difference between two variants run on the same seeds.
//!
//! Every variant of a sweep runs on the same run seeds, so run r of two
//! variants shares its mobility, ego, CAVs, noise draws, GNSS errors and
//! packet fates wherever the variants agree on them (common random
//! numbers, docs/model.md §6). A difference between two variants is then
//! estimated per run and its standard error is that of the mean of the
//! per-run differences: much smaller than the errors of the two means,
//! which carry the run-to-run variation of the traffic.
//!
//! Most metrics are ratios pooled over runs (OAR = matched / truth summed
//! over ticks and runs, ghosts per tick, objects per CAV...). For such a
//! ratio R = sum(n_r) / sum(d_r) the per-run contribution is linearised
//! (the delta method): z_r = d_r (x_r - R) / mean(d), x_r = n_r / d_r the
//! run's own ratio, so that R_b - R_a has the standard error of the mean
//! of z_b,r - z_a,r. Each per-run value is therefore stored with its
//! weight d_r ([`Layout::row`]). The localisation-error percentiles are
//! not ratios; they are weighted 1, i.e. the standard error is that of the
//! mean of per-run percentile differences (each run holds thousands of
//! errors, so a run's percentile is a good stand-in for its influence on
//! the pooled one).

use crate::campaign::{Plan, RunResult};
use crate::config::Config;
use crate::summary::Summary;

/// One compared metric.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetricKey {
    /// Scenario (O1..V4) the metric belongs to; for the V2X statistics,
    /// the scenario that accumulates them (V4 if requested).
    pub scenario: String,
    /// Noise label (`low`, `high`).
    pub noise: String,
    /// Metric name: `oar 0-50` .. `oar 450-500`, `oar all`,
    /// `clusters/bin`, `ghosts/tick`, `misses/tick`, `gospa`, `loc p5` ..
    /// `loc p95`, `cavs/object`, `cpms/object`.
    pub metric: String,
}

/// The metrics of a plan, in a fixed order (per reported row of the
/// summary, then per V2X entry).
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The metrics.
    pub keys: Vec<MetricKey>,
}

/// The percentiles compared.
const PERCENTILES: [&str; 5] = ["p5", "p25", "p50", "p75", "p95"];

fn bin_name(b: [f64; 2]) -> String {
    format!("oar {}-{}", b[0], b[1])
}

impl Layout {
    /// The layout of the metrics of `summary` (every study of one plan has
    /// the same).
    pub fn of(summary: &Summary) -> Layout {
        let mut keys = Vec::new();
        for r in &summary.results {
            let key = |m: String| MetricKey {
                scenario: r.scenario.clone(),
                noise: r.noise.clone(),
                metric: m,
            };
            for b in &r.oar {
                keys.push(key(bin_name(b.bin_m)));
            }
            keys.push(key("oar all".into()));
            for m in ["clusters/bin", "ghosts/tick", "misses/tick", "gospa"] {
                keys.push(key(m.into()));
            }
            for p in PERCENTILES {
                keys.push(key(format!("loc {p}")));
            }
        }
        for v in &summary.v2x {
            for m in ["cavs/object", "cpms/object"] {
                keys.push(MetricKey {
                    scenario: v2x_scenario(summary, &v.noise),
                    noise: v.noise.clone(),
                    metric: m.into(),
                });
            }
        }
        Layout { keys }
    }

    /// The value of every metric in `summary`, in layout order: exactly the
    /// numbers of `summary.json`.
    pub fn values(summary: &Summary) -> Vec<f64> {
        let mut out = Vec::new();
        for r in &summary.results {
            out.extend(r.oar.iter().map(|b| b.oar));
            let (m, t) = r
                .oar
                .iter()
                .fold((0u64, 0u64), |(m, t), b| (m + b.matched, t + b.truth));
            out.push(if t > 0 { m as f64 / t as f64 } else { 0.0 });
            out.extend([
                r.clusters_per_bin,
                r.ghosts_per_tick,
                r.misses_per_tick,
                r.gospa.total,
            ]);
            let p = &r.loc_error_m;
            out.extend([p.p5, p.p25, p.p50, p.p75, p.p95]);
        }
        for v in &summary.v2x {
            out.extend([v.cavs_per_object, v.cpms_per_object]);
        }
        out
    }

    /// One run's row: (value, weight) per metric, interleaved
    /// (`[x0, w0, x1, w1, ...]`). The value is the metric of the run alone;
    /// the weight is the denominator that pools it (truth count for OAR,
    /// evaluated ticks for the per-tick metrics, object-ticks for the V2X
    /// statistics, 1 for the percentiles).
    pub fn row(plan: &Plan, cfg: &Config, run: &RunResult) -> Vec<f64> {
        let s = run.summary(plan, cfg);
        let values = Layout::values(&s);
        let mut weights = Vec::with_capacity(values.len());
        for (r, &(_, _, idx)) in s.results.iter().zip(&plan.reports) {
            let ticks = run.stages[idx].ticks as f64;
            weights.extend(r.oar.iter().map(|b| b.truth as f64));
            weights.push(r.oar.iter().map(|b| b.truth).sum::<u64>() as f64);
            weights.extend([ticks; 4]);
            weights.extend([1.0; 5]);
        }
        for acc in &run.v2x {
            let m = acc.finish(&cfg.eval);
            weights.extend([m.object_ticks as f64; 2]);
        }
        debug_assert_eq!(values.len(), weights.len());
        values
            .iter()
            .zip(&weights)
            .flat_map(|(&x, &w)| [x, w])
            .collect()
    }
}

/// The scenario whose accumulators hold the V2X statistics of a noise label
/// (the most realistic V2X scenario present, as `campaign::Plan` picks).
fn v2x_scenario(summary: &Summary, noise: &str) -> String {
    for sc in ["V4", "V3", "V2", "V1"] {
        if summary
            .results
            .iter()
            .any(|r| r.scenario == sc && r.noise == noise)
        {
            return sc.to_string();
        }
    }
    "V2X".to_string()
}

/// Per-run linearised contributions of metric `j` (see the module doc):
/// z_r = w_r (x_r - R) / mean(w), R = sum(w x) / sum(w).
fn linearised(rows: &[Vec<f64>], j: usize) -> Vec<f64> {
    let obs: Vec<(f64, f64)> = rows.iter().map(|r| (r[2 * j], r[2 * j + 1])).collect();
    let sw: f64 = obs.iter().map(|o| o.1).sum();
    if sw.is_nan() || sw <= 0.0 {
        return vec![0.0; obs.len()];
    }
    let r = obs.iter().map(|o| o.0 * o.1).sum::<f64>() / sw;
    let wbar = sw / obs.len() as f64;
    obs.iter().map(|&(x, w)| w * (x - r) / wbar).collect()
}

/// Standard error of the paired difference (variant b minus variant a) of
/// metric `j`, from the two variants' per-run rows (same runs, same
/// order); NaN with fewer than two runs or a NaN value.
pub fn paired_se(a: &[Vec<f64>], b: &[Vec<f64>], j: usize) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return f64::NAN;
    }
    let (za, zb) = (linearised(&a[..n], j), linearised(&b[..n], j));
    let d: Vec<f64> = zb.iter().zip(&za).map(|(x, y)| x - y).collect();
    let mean = d.iter().sum::<f64>() / n as f64;
    let ss: f64 = d.iter().map(|v| (v - mean) * (v - mean)).sum();
    (ss / (n as f64 * (n as f64 - 1.0))).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(obs: &[(f64, f64)]) -> Vec<Vec<f64>> {
        obs.iter().map(|&(x, w)| vec![x, w]).collect()
    }

    /// Equal weights: the SE of the mean of the per-run differences,
    /// computed by hand.
    #[test]
    fn equal_weights_is_the_se_of_the_mean_difference() {
        let a = rows(&[(1.0, 1.0), (2.0, 1.0), (3.0, 1.0), (4.0, 1.0)]);
        let b = rows(&[(1.5, 1.0), (2.0, 1.0), (3.75, 1.0), (4.25, 1.0)]);
        // differences 0.5, 0, 0.75, 0.25: mean 0.375, sample variance
        // (0.015625 + 0.140625 + 0.140625 + 0.015625) / 3 = 0.1041667
        let want = (0.3125f64 / 3.0 / 4.0).sqrt();
        assert!((paired_se(&a, &b, 0) - want).abs() < 1e-12);
        // a variant against itself: 0
        assert_eq!(paired_se(&a, &a, 0), 0.0);
        assert!(paired_se(&a[..1], &b[..1], 0).is_nan());
    }

    /// Ratios: the linearisation is the delta method. A difference that is
    /// the same in every run's numerator, in proportion to its
    /// denominator, has SE 0; a shift of one run's numerator has the SE
    /// the formula gives by hand.
    #[test]
    fn ratio_metrics_are_linearised() {
        // run r: n = 0.5 d, 0.8 d, 0.6 d; b adds 0.1 d everywhere
        let d = [10.0, 30.0, 20.0];
        let a = rows(&[(0.5, d[0]), (0.8, d[1]), (0.6, d[2])]);
        let b = rows(&[(0.6, d[0]), (0.9, d[1]), (0.7, d[2])]);
        assert!(paired_se(&a, &b, 0).abs() < 1e-12);
        // b: only run 0 changes, by +0.3 (numerator +3)
        let b = rows(&[(0.8, d[0]), (0.8, d[1]), (0.6, d[2])]);
        // R_a = 41 / 60, R_b = 44 / 60, wbar = 20:
        // z_b - z_a = d_r (x_b - x_a - (R_b - R_a)) / 20
        let dr = 3.0 / 60.0;
        let diffs = [
            10.0 * (0.3 - dr) / 20.0,
            30.0 * (0.0 - dr) / 20.0,
            20.0 * (0.0 - dr) / 20.0,
        ];
        let m = diffs.iter().sum::<f64>() / 3.0;
        let want = (diffs.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / 6.0).sqrt();
        assert!((paired_se(&a, &b, 0) - want).abs() < 1e-12);
        assert!(m.abs() < 1e-12, "linearised contributions sum to 0");
    }
}
