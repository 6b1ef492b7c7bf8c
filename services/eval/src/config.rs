//! The evaluation's configuration (TOML section `[eval]`), docs/model.md §7.

use serde::{Deserialize, Serialize};

/// Configuration of the metrics. Every default is the docs/model.md §7 value.
///
/// "Within R of the ego" means a distance `d < R` from the ego's TRUE centre
/// everywhere (half-open, like the bins `[lo, hi)`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Match threshold of the OAR assignments, m: a fused object and a
    /// ground-truth vehicle `match_threshold_m` or more apart never match
    /// (docs/model.md §7: 5 m).
    pub match_threshold_m: f64,
    /// Width of a distance bin, m (docs/model.md §7: 50 m).
    pub bin_width_m: f64,
    /// Upper edge of the last bin, m; a multiple of `bin_width_m`
    /// (docs/model.md §7: bins 0-50 m up to 450-500 m).
    pub max_distance_m: f64,
    /// Radius of the region in which ghosts, misses, GOSPA and NEES are
    /// counted, m (docs/model.md §7: 500 m); also the region of the V2X
    /// per-object statistics.
    pub region_m: f64,
    /// Ground truth within this distance of the ego enters the OAR
    /// assignments, m (docs/model.md §7: 1000 m); at least `max_distance_m` and
    /// `region_m`.
    pub truth_range_m: f64,
    /// GOSPA cut-off c, m (docs/model.md §7: 5 m).
    pub gospa_c_m: f64,
    /// GOSPA order p, >= 1 (docs/model.md §7: 2).
    pub gospa_p: f64,
    /// GOSPA alpha (docs/model.md §7: 2). Only 2 is accepted: it is the value for
    /// which GOSPA splits into localisation, missed and false parts.
    pub gospa_alpha: f64,
    /// Clusters per bin are averaged over the bins up to this distance when
    /// the ego fuses onboard sensors only, m (docs/model.md §7: 200 m).
    pub clusters_range_onboard_m: f64,
    /// Clusters per bin are averaged over the bins up to this distance when
    /// the ego fuses V2X too, m (docs/model.md §7: 500 m).
    pub clusters_range_v2x_m: f64,
    /// Also compute the unconstrained OAR (`oar_unconstrained`, the literal
    /// reading of docs/model.md §7: minimise the total distance over all pairs,
    /// then count those under the threshold). Off by default: on a road the
    /// reading is degenerate (docs/eval.md) and it costs one dense
    /// assignment per tick.
    pub unconstrained: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            match_threshold_m: 5.0,
            bin_width_m: 50.0,
            max_distance_m: 500.0,
            region_m: 500.0,
            truth_range_m: 1000.0,
            gospa_c_m: 5.0,
            gospa_p: 2.0,
            gospa_alpha: 2.0,
            clusters_range_onboard_m: 200.0,
            clusters_range_v2x_m: 500.0,
            unconstrained: false,
        }
    }
}

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The value of `key` breaks the stated limit.
    #[error("eval.{key} = {value}: {limit}")]
    Invalid {
        /// The key (without the `eval.` prefix).
        key: &'static str,
        /// The offending value.
        value: f64,
        /// What the value must satisfy.
        limit: String,
    },
}

fn invalid(key: &'static str, value: f64, limit: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key,
        value,
        limit: limit.into(),
    }
}

/// Tolerance when checking that one length is a multiple of another.
const MULTIPLE_TOL: f64 = 1e-9;

impl EvalConfig {
    /// Checks every value; the error names the key, the value and the limit.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("match_threshold_m", self.match_threshold_m),
            ("bin_width_m", self.bin_width_m),
            ("max_distance_m", self.max_distance_m),
            ("region_m", self.region_m),
            ("truth_range_m", self.truth_range_m),
            ("gospa_c_m", self.gospa_c_m),
            ("clusters_range_onboard_m", self.clusters_range_onboard_m),
            ("clusters_range_v2x_m", self.clusters_range_v2x_m),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(key, v, "must be finite and > 0"));
            }
        }
        // Match distances are stored in micrometres (i64); keep far from overflow.
        if self.match_threshold_m > 1000.0 {
            return Err(invalid(
                "match_threshold_m",
                self.match_threshold_m,
                "must be <= 1000 m",
            ));
        }
        if self.gospa_c_m > 1000.0 {
            return Err(invalid("gospa_c_m", self.gospa_c_m, "must be <= 1000 m"));
        }
        let n = self.max_distance_m / self.bin_width_m;
        if (n - n.round()).abs() > MULTIPLE_TOL * n.max(1.0) || n.round() < 1.0 {
            return Err(invalid(
                "max_distance_m",
                self.max_distance_m,
                format!(
                    "must be a positive multiple of bin_width_m = {}",
                    self.bin_width_m
                ),
            ));
        }
        if n.round() > 100_000.0 {
            return Err(invalid(
                "max_distance_m",
                self.max_distance_m,
                "gives more than 100000 bins",
            ));
        }
        if self.truth_range_m < self.max_distance_m {
            return Err(invalid(
                "truth_range_m",
                self.truth_range_m,
                format!(
                    "must be >= max_distance_m = {} (else the outer bins lose truth)",
                    self.max_distance_m
                ),
            ));
        }
        if self.truth_range_m < self.region_m {
            return Err(invalid(
                "truth_range_m",
                self.truth_range_m,
                format!("must be >= region_m = {}", self.region_m),
            ));
        }
        if !(self.gospa_p.is_finite() && (1.0..=16.0).contains(&self.gospa_p)) {
            return Err(invalid("gospa_p", self.gospa_p, "must be in [1, 16]"));
        }
        if self.gospa_alpha != 2.0 {
            return Err(invalid(
                "gospa_alpha",
                self.gospa_alpha,
                "only 2 is supported (the GOSPA that splits into localisation, missed and false parts)",
            ));
        }
        for (key, v) in [
            ("clusters_range_onboard_m", self.clusters_range_onboard_m),
            ("clusters_range_v2x_m", self.clusters_range_v2x_m),
        ] {
            if v < self.bin_width_m || v > self.max_distance_m {
                return Err(invalid(
                    key,
                    v,
                    format!(
                        "must be in [bin_width_m, max_distance_m] = [{}, {}]",
                        self.bin_width_m, self.max_distance_m
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Number of distance bins (`max_distance_m / bin_width_m`).
    pub fn n_bins(&self) -> usize {
        let n = (self.max_distance_m / self.bin_width_m).round();
        if n.is_finite() && n >= 1.0 {
            n as usize
        } else {
            1
        }
    }

    /// Bin of a distance `d` (m) from the ego, `None` past the last bin.
    /// Bins are half-open: `[k w, (k + 1) w)`.
    pub fn bin_of(&self, d: f64) -> Option<usize> {
        self.bins().bin_of(d)
    }

    /// [`Self::bin_of`] with the bin count computed once (the evaluation
    /// bins hundreds of distances a tick).
    pub(crate) fn bins(&self) -> Bins {
        Bins {
            width: self.bin_width_m,
            max: self.max_distance_m,
            last: self.n_bins() - 1,
        }
    }

    /// Edges `[lo, hi]` of bin `k`, m.
    pub fn bin_edges(&self, k: usize) -> [f64; 2] {
        [
            k as f64 * self.bin_width_m,
            (k + 1) as f64 * self.bin_width_m,
        ]
    }

    /// Number of bins the clusters-per-bin average covers: the bins whose
    /// upper edge is at most the onboard (or V2X) range.
    pub fn cluster_bins(&self, uses_v2x: bool) -> usize {
        let range = if uses_v2x {
            self.clusters_range_v2x_m
        } else {
            self.clusters_range_onboard_m
        };
        let k = (range / self.bin_width_m + MULTIPLE_TOL).floor();
        (k.max(1.0) as usize).min(self.n_bins())
    }
}

/// The distance bins of an [`EvalConfig`] ([`EvalConfig::bins`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Bins {
    width: f64,
    max: f64,
    last: usize,
}

impl Bins {
    /// [`EvalConfig::bin_of`]: the bin of distance `d`, m (`None` if NaN,
    /// negative or beyond the last bin).
    #[inline]
    pub(crate) fn bin_of(&self, d: f64) -> Option<usize> {
        if d.is_nan() || d < 0.0 || d >= self.max {
            return None;
        }
        // `floor` of a non-negative quotient is its truncation, which the
        // saturating cast does (no libm call; NaN and negative quotients
        // give 0 either way, infinite ones saturate either way).
        let k = (d / self.width) as usize;
        // `d < max` guarantees k < n_bins except for rounding right at the edge.
        Some(k.min(self.last))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_model_values_and_valid() {
        let c = EvalConfig::default();
        c.validate().unwrap();
        assert_eq!(c.n_bins(), 10);
        assert_eq!(c.cluster_bins(false), 4);
        assert_eq!(c.cluster_bins(true), 10);
        assert_eq!(c.bin_edges(9), [450.0, 500.0]);
    }

    #[test]
    fn bin_edges_are_half_open() {
        let c = EvalConfig::default();
        assert_eq!(c.bin_of(0.0), Some(0));
        assert_eq!(c.bin_of(49.999_999), Some(0));
        assert_eq!(c.bin_of(50.0), Some(1));
        assert_eq!(c.bin_of(449.99), Some(8));
        assert_eq!(c.bin_of(450.0), Some(9));
        assert_eq!(c.bin_of(499.999_999), Some(9));
        assert_eq!(c.bin_of(500.0), None);
        assert_eq!(c.bin_of(f64::NAN), None);
    }

    /// The cast-based bin index equals the `floor` formula it replaced on
    /// the default and odd bin widths, at and around every edge.
    #[test]
    fn bins_equal_floor_formula() {
        let reference = |c: &EvalConfig, d: f64| {
            if d.is_nan() || d < 0.0 || d >= c.max_distance_m {
                return None;
            }
            let k = (d / c.bin_width_m).floor() as usize;
            Some(k.min(c.n_bins() - 1))
        };
        for (w, max) in [
            (50.0, 500.0),
            (0.1, 0.3),
            (7.0, 700.0),
            (1e-3, 1.0),
            (100.0, 100.0),
        ] {
            let c = EvalConfig {
                bin_width_m: w,
                max_distance_m: max,
                ..EvalConfig::default()
            };
            let mut ds = vec![0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, max, 5e-324];
            for k in 0..=c.n_bins() + 1 {
                let e = k as f64 * w;
                ds.extend([e, e.next_up(), e.next_down(), e + 0.37 * w]);
            }
            for d in ds {
                assert_eq!(c.bin_of(d), reference(&c, d), "{w} {max} {d:e}");
            }
        }
    }

    #[test]
    fn bad_values_name_the_key() {
        let mut c = EvalConfig {
            max_distance_m: 475.0,
            ..EvalConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("eval.max_distance_m = 475"), "{e}");
        c = EvalConfig {
            gospa_alpha: 1.0,
            ..EvalConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("gospa_alpha")
        );
        c = EvalConfig {
            truth_range_m: 400.0,
            ..EvalConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("truth_range_m")
        );
        c = EvalConfig {
            match_threshold_m: f64::NAN,
            ..EvalConfig::default()
        };
        assert!(c.validate().is_err());
    }

    #[test]
    fn toml_section_parses_and_rejects_unknown_keys() {
        let c: EvalConfig = toml::from_str("match_threshold_m = 4\nregion_m = 400.0").unwrap();
        assert_eq!(c.match_threshold_m, 4.0);
        assert_eq!(c.region_m, 400.0);
        assert_eq!(c.bin_width_m, 50.0);
        assert!(toml::from_str::<EvalConfig>("bogus = 1").is_err());
    }
}
