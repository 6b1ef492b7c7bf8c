//! Configuration of the fusion stage (TOML section `[fusion]`, docs/model.md §5).

use serde::{Deserialize, Serialize};

use crate::error::FusionError;

/// Chi-square quantile for 2 degrees of freedom (the position difference)
/// at probability 0.99: -2 ln(1 - 0.99).
pub const CHI2_2DF_P99: f64 = 9.210_340_371_976_184;

/// Chi-square quantile for 4 degrees of freedom (the full-state difference)
/// at upper-tail probability 1e-4, the x with exp(-x/2) (1 + x/2) = 1e-4,
/// to four decimals (23.51274...; a short decimal, so that it survives a
/// round trip through every JSON parser, e.g. the study's checkpoint).
pub const CHI2_4DF_P1EM4: f64 = 23.5127;

/// Fusion configuration; defaults are docs/model.md §5's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Fusion frame (docs/model.md §5.1): `absolute` (road frame, default) or
    /// `ego-relative` (relative to the ego's GNSS fix).
    pub frame: FrameKind,
    /// Association algorithm (docs/model.md §5.2): `greedy` (default),
    /// `hungarian`, `auction`, `greedy-consistent`.
    pub association: Association,
    /// Gate kind: `euclidean` (distance under `gate_m`, default),
    /// `mahalanobis` (squared Mahalanobis distance of the position
    /// difference under the pair's summed position covariance below
    /// `mahalanobis_threshold`) or `mahalanobis4` (the full-state
    /// difference, position and velocity, under the summed covariances plus
    /// the GNSS term of `gate_gnss`, below `mahalanobis4_threshold`; see
    /// docs/fusion.md, "The 4-D gate").
    pub gate: GateKind,
    /// Euclidean gate G, metres (docs/model.md §5.2: 5 m).
    pub gate_m: f64,
    /// Mahalanobis gate threshold on d^2: chi-square with 2 degrees of
    /// freedom; default 9.2103 = probability 0.99.
    pub mahalanobis_threshold: f64,
    /// `mahalanobis4` gate threshold on d^2: chi-square with 4 degrees of
    /// freedom; default 23.51 = upper-tail probability 1e-4.
    pub mahalanobis4_threshold: f64,
    /// `mahalanobis4`: GNSS variance added to the position block of a
    /// pair's covariance sum, 2 sigma^2 (one GNSS variance per fix):
    /// `none`, `cross-reference` (default: only when the two tracks were
    /// placed with different reference positions) or `all` (every pair).
    pub gate_gnss: GnssTerm,
    /// `mahalanobis4`: only pairs closer than this (Euclidean, m) are
    /// candidates.
    pub candidate_radius_m: f64,
    /// `mahalanobis4`: floor on each track's position variances inside the
    /// gate, m^2 (the ego track enters with `covariance_floor`, raised to
    /// this floor).
    pub gate_position_variance_floor: f64,
    /// `mahalanobis4`: Euclidean floor under the gate, m: a pair closer
    /// than this passes whatever its covariances say (robustness against
    /// overconfident covariances); 0 = off (default).
    pub gate_floor_m: f64,
    /// Self-report radius, m (docs/model.md §5.1): the ego's own track may
    /// share a cluster with a CPM track only closer than this to the ego's
    /// position, whatever the gate. A self-report lies within the two GNSS
    /// errors and the sender's sensing error of the ego's fix (per axis
    /// about sqrt(2 * 2^2 + 1) = 3 m at the defaults; 15 m is 5 of those);
    /// without the bound a wide gate (the sequential assignments with no
    /// gate in effect) lets the ego's track absorb, and drop, a real
    /// object far away. Default 15 m: no pair of the default 5 m gate
    /// reaches it.
    pub self_report_radius_m: f64,
    /// Track-to-track fusion (docs/model.md §5.3): `ci` (covariance intersection
    /// minimising the trace of the position block, default), `ci-full-trace`
    /// (minimising the full-state trace), `ci-det` (minimising the
    /// determinant), `fast-ci` (weights from inverse position traces),
    /// `weighted-average` (information form, independent errors assumed),
    /// `split-ci` (CI within each reference position, split CI across
    /// them with the GNSS error independent; docs/fusion.md).
    pub fusion: FuserKind,
    /// Inflate aligned covariances by the GNSS variance of the fixes used to
    /// place them (docs/model.md §5.1: off by default).
    pub gnss_inflation: bool,
    /// Each received CPM also yields its transmitter's reference position as
    /// a one-track source, as its CAM would (docs/model.md §5.1: off by default).
    pub cam: bool,
    /// Velocity variance of a CAM track, (m/s)^2: a CPM carries no
    /// transmitter velocity, so the CAM track's velocity (0) is made
    /// uninformative.
    pub cam_velocity_variance: f64,
    /// Temporal alignment (docs/model.md §5.1): `ideal` (default: every input of
    /// tick k describes tick k, timestamps ignored) or `timestamp` (an input
    /// older than the tick by more than `late_tolerance_s` is late and
    /// handled by `late_policy`).
    pub temporal: Temporal,
    /// What to do with a late input under `temporal = "timestamp"`: `drop`
    /// or `predict` (default: constant-velocity prediction to the tick).
    pub late_policy: LatePolicy,
    /// Tolerance of the lateness check, seconds.
    pub late_tolerance_s: f64,
    /// Process pipeline, `temporal = "timestamp"` with `late_policy =
    /// "predict"`: a list or CPM that arrives after its tick was fused is
    /// kept and used (predicted) at the next tick without a fresh input
    /// from its source, if at most this old (s). Elsewhere unused.
    pub late_max_age_s: f64,
    /// White-noise acceleration spectral density of the late-input
    /// prediction, m^2/s^3 (docs/model.md §3's q).
    pub predict_q: f64,
    /// Covariance floor, used for the ego track's position when GNSS error
    /// is off and for its velocity always (docs/model.md §3: 1e-4).
    pub covariance_floor: f64,
    /// Non-positive-definite input covariance: `repair` (default: eigenvalues
    /// clamped to `repair_min_eigenvalue`, counted) or `reject` (track
    /// dropped, counted).
    pub non_pd: NonPdPolicy,
    /// Smallest eigenvalue after repair.
    pub repair_min_eigenvalue: f64,
    /// Largest accepted variance (diagonal entry) of an input covariance;
    /// larger ones are rejected (numerically useless, and their inverses
    /// underflow).
    pub max_variance: f64,
    /// Largest accepted |position| or |velocity| component of an input.
    pub max_abs_state: f64,
    /// CI optimiser tolerance: on the weights (max-norm of a step) and, for
    /// the trace criteria, on the relative decrease of the objective.
    pub ci_tolerance: f64,
    /// CI optimiser iteration limit.
    pub ci_max_iterations: u32,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            frame: FrameKind::Absolute,
            association: Association::Greedy,
            gate: GateKind::Euclidean,
            gate_m: 5.0,
            mahalanobis_threshold: CHI2_2DF_P99,
            mahalanobis4_threshold: CHI2_4DF_P1EM4,
            gate_gnss: GnssTerm::CrossReference,
            candidate_radius_m: 30.0,
            gate_position_variance_floor: 1.0,
            gate_floor_m: 0.0,
            self_report_radius_m: DEFAULT_SELF_REPORT_RADIUS_M,
            fusion: FuserKind::Ci,
            gnss_inflation: false,
            cam: false,
            cam_velocity_variance: 1e4,
            temporal: Temporal::Ideal,
            late_policy: LatePolicy::Predict,
            late_tolerance_s: 1e-6,
            late_max_age_s: 0.5,
            predict_q: 1.0,
            covariance_floor: 1e-4,
            non_pd: NonPdPolicy::Repair,
            repair_min_eigenvalue: 1e-6,
            max_variance: 1e10,
            max_abs_state: 1e7,
            ci_tolerance: 1e-9,
            ci_max_iterations: 100,
        }
    }
}

/// A configuration enum whose TOML names are its serde names (kebab-case
/// of the variants): `NAMES` in variant order (test `names_are_the_serde_names`),
/// `as_str`, `Display` and `FromStr` (the error names the key and lists the
/// valid names).
macro_rules! named_enum {
    ($(#[$m:meta])* $name:ident, $key:literal, { $($(#[$vm:meta])* $var:ident = $text:literal,)+ }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "kebab-case")]
        pub enum $name {
            $($(#[$vm])* $var,)+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$var,)+];
            /// The configuration names, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($text,)+];
            /// The configuration key this enum is the value of.
            pub const KEY: &'static str = $key;

            /// The configuration name.
            pub fn as_str(self) -> &'static str {
                Self::NAMES[self as usize]
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $name {
            type Err = FusionError;
            fn from_str(s: &str) -> Result<Self, FusionError> {
                use serde::de::IntoDeserializer;
                let de: serde::de::value::StrDeserializer<'_, serde::de::value::Error> =
                    s.into_deserializer();
                Self::deserialize(de).map_err(|_| FusionError::UnknownName {
                    key: $key,
                    value: s.to_string(),
                    valid: Self::NAMES.join(", "),
                })
            }
        }
    };
}

named_enum!(
    /// Fusion frame (docs/model.md §5.1), `fusion.frame`.
    FrameKind, "fusion.frame", {
        /// Road frame.
        Absolute = "absolute",
        /// Relative to the ego's GNSS fix.
        EgoRelative = "ego-relative",
    }
);

named_enum!(
    /// Association algorithm (docs/model.md §5.2), `fusion.association`.
    Association, "fusion.association", {
        /// Greedy with merging (docs/model.md §5.2).
        Greedy = "greedy",
        /// Source-by-source optimal assignment, Kuhn-Munkres.
        Hungarian = "hungarian",
        /// Source-by-source optimal assignment, auction.
        Auction = "auction",
        /// Greedy with representative consistency.
        GreedyConsistent = "greedy-consistent",
    }
);

impl Association {
    /// Works on track pairs alone, so with any gate (the sequential
    /// assignments compare tracks with cluster centroids, which have no
    /// velocity for the `mahalanobis4` gate).
    pub fn pairwise(self) -> bool {
        matches!(self, Association::Greedy | Association::GreedyConsistent)
    }
}

named_enum!(
    /// Gate kind (docs/model.md §5.2), `fusion.gate`.
    GateKind, "fusion.gate", {
        /// Euclidean distance.
        Euclidean = "euclidean",
        /// Squared Mahalanobis distance (chi-square, 2 df).
        Mahalanobis = "mahalanobis",
        /// Squared Mahalanobis distance of the full state (chi-square, 4 df).
        Mahalanobis4 = "mahalanobis4",
    }
);

named_enum!(
    /// GNSS term of the `mahalanobis4` gate, `fusion.gate_gnss`.
    GnssTerm, "fusion.gate_gnss", {
        /// No GNSS term.
        None = "none",
        /// 2 sigma^2 when the tracks have different reference positions.
        CrossReference = "cross-reference",
        /// 2 sigma^2 for every pair.
        All = "all",
    }
);

named_enum!(
    /// Track-to-track fusion rule (docs/model.md §5.3), `fusion.fusion`.
    FuserKind, "fusion.fusion", {
        /// CI minimising the trace of the position block.
        Ci = "ci",
        /// CI minimising the full-state trace.
        CiFullTrace = "ci-full-trace",
        /// CI minimising the determinant.
        CiDet = "ci-det",
        /// Weights from inverse position traces.
        FastCi = "fast-ci",
        /// Information form, independent errors assumed.
        WeightedAverage = "weighted-average",
        /// CI within each reference position, split CI across them.
        SplitCi = "split-ci",
    }
);

named_enum!(
    /// Temporal alignment (docs/model.md §5.1), `fusion.temporal`.
    Temporal, "fusion.temporal", {
        /// Ideal: timestamps ignored.
        Ideal = "ideal",
        /// Timestamps checked against the tick.
        Timestamp = "timestamp",
    }
);

named_enum!(
    /// Late-input policy, `fusion.late_policy`.
    LatePolicy, "fusion.late_policy", {
        /// Drop the late input.
        Drop = "drop",
        /// Predict it to the tick (constant velocity).
        Predict = "predict",
    }
);

named_enum!(
    /// Non-positive-definite covariance policy, `fusion.non_pd`.
    NonPdPolicy, "fusion.non_pd", {
        /// Clamp eigenvalues.
        Repair = "repair",
        /// Drop the track.
        Reject = "reject",
    }
);

fn positive(key: &'static str, v: f64) -> Result<(), FusionError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(FusionError::InvalidValue {
            key,
            value: v.to_string(),
            expected: "finite and > 0",
        })
    }
}

fn non_negative(key: &'static str, v: f64) -> Result<(), FusionError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(FusionError::InvalidValue {
            key,
            value: v.to_string(),
            expected: "finite and >= 0",
        })
    }
}

/// Largest gate distance accepted, m (`gate_m`, `candidate_radius_m`,
/// `gate_floor_m`, `self_report_radius_m`).
pub const MAX_GATE_M: f64 = 100_000.0;

/// Default of `fusion.self_report_radius_m`, m.
pub const DEFAULT_SELF_REPORT_RADIUS_M: f64 = 15.0;

impl FusionConfig {
    /// Checks every key; the error names the key, the value and the limit.
    pub fn validate(&self) -> Result<(), FusionError> {
        if self.gate == GateKind::Mahalanobis4 && !self.association.pairwise() {
            return Err(FusionError::InvalidValue {
                key: "fusion.association",
                value: self.association.to_string(),
                expected: "greedy or greedy-consistent with gate = \"mahalanobis4\" (the sequential assignments compare tracks with cluster centroids, which have no velocity)",
            });
        }
        positive("fusion.gate_m", self.gate_m)?;
        // Distances beyond 100 km (the longest road) gate nothing more.
        for (key, v) in [
            ("fusion.gate_m", self.gate_m),
            ("fusion.candidate_radius_m", self.candidate_radius_m),
            ("fusion.gate_floor_m", self.gate_floor_m),
            ("fusion.self_report_radius_m", self.self_report_radius_m),
        ] {
            if v > MAX_GATE_M {
                return Err(FusionError::InvalidValue {
                    key,
                    value: v.to_string(),
                    expected: "at most 100000 m",
                });
            }
        }
        positive("fusion.mahalanobis_threshold", self.mahalanobis_threshold)?;
        positive("fusion.mahalanobis4_threshold", self.mahalanobis4_threshold)?;
        positive("fusion.candidate_radius_m", self.candidate_radius_m)?;
        positive("fusion.self_report_radius_m", self.self_report_radius_m)?;
        non_negative(
            "fusion.gate_position_variance_floor",
            self.gate_position_variance_floor,
        )?;
        non_negative("fusion.gate_floor_m", self.gate_floor_m)?;
        positive("fusion.cam_velocity_variance", self.cam_velocity_variance)?;
        non_negative("fusion.late_tolerance_s", self.late_tolerance_s)?;
        non_negative("fusion.late_max_age_s", self.late_max_age_s)?;
        non_negative("fusion.predict_q", self.predict_q)?;
        positive("fusion.covariance_floor", self.covariance_floor)?;
        positive("fusion.repair_min_eigenvalue", self.repair_min_eigenvalue)?;
        positive("fusion.max_variance", self.max_variance)?;
        positive("fusion.max_abs_state", self.max_abs_state)?;
        positive("fusion.ci_tolerance", self.ci_tolerance)?;
        if self.ci_tolerance >= 0.1 {
            return Err(FusionError::InvalidValue {
                key: "fusion.ci_tolerance",
                value: self.ci_tolerance.to_string(),
                expected: "< 0.1",
            });
        }
        if self.ci_max_iterations == 0 {
            return Err(FusionError::InvalidValue {
                key: "fusion.ci_max_iterations",
                value: "0".into(),
                expected: ">= 1",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_roundtrip_toml() {
        let c = FusionConfig::default();
        c.validate().unwrap();
        let s = toml::to_string(&c).unwrap();
        assert!(s.contains("association = \"greedy\""), "{s}");
        assert!(s.contains("gate_gnss = \"cross-reference\""), "{s}");
        let back: FusionConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, c);
        let partial: FusionConfig = toml::from_str("association = \"auction\"").unwrap();
        assert_eq!(partial.association, Association::Auction);
        assert_eq!(partial.gate_m, 5.0);
        assert!(toml::from_str::<FusionConfig>("gate_metres = 3").is_err());
        // the benchmark baseline's search is not a user key
        assert!(toml::from_str::<FusionConfig>("candidates = \"all-pairs\"").is_err());
    }

    /// Every name is the serde name of its variant (both ways), and each
    /// enum's `FromStr` agrees.
    #[test]
    fn names_are_the_serde_names() {
        fn check<T>(all: &[T], names: &[&str])
        where
            T: Copy + PartialEq + std::fmt::Debug + Serialize + serde::de::DeserializeOwned,
            T: std::str::FromStr<Err = FusionError> + std::fmt::Display,
        {
            assert_eq!(all.len(), names.len());
            for (v, n) in all.iter().zip(names) {
                let json = serde_json::to_string(v).unwrap();
                assert_eq!(json, format!("\"{n}\""));
                let back: T = serde_json::from_str(&json).unwrap();
                assert_eq!(back, *v);
                assert_eq!(n.parse::<T>().unwrap(), *v);
                assert_eq!(v.to_string(), *n);
            }
        }
        check(FrameKind::ALL, FrameKind::NAMES);
        check(Association::ALL, Association::NAMES);
        check(GateKind::ALL, GateKind::NAMES);
        check(GnssTerm::ALL, GnssTerm::NAMES);
        check(FuserKind::ALL, FuserKind::NAMES);
        check(Temporal::ALL, Temporal::NAMES);
        check(LatePolicy::ALL, LatePolicy::NAMES);
        check(NonPdPolicy::ALL, NonPdPolicy::NAMES);
    }

    /// A bad name is refused with the value and every valid name, from a
    /// TOML file (serde) and from a string (`FromStr`, the command line).
    #[test]
    fn bad_names_list_the_valid_names() {
        let e = toml::from_str::<FusionConfig>("association = \"nearest\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("association") && e.contains("nearest"), "{e}");
        for n in Association::NAMES {
            assert!(e.contains(n), "{e}");
        }
        let e = toml::from_str::<FusionConfig>("fusion = \"kalman\"")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("kalman") && e.contains("ci-det") && e.contains("split-ci"),
            "{e}"
        );
        let e = toml::from_str::<FusionConfig>("gate_gnss = \"some\"")
            .unwrap_err()
            .to_string();
        assert!(e.contains("some") && e.contains("cross-reference"), "{e}");
        let e = "kalman".parse::<FuserKind>().unwrap_err().to_string();
        assert!(e.contains("fusion.fusion") && e.contains("kalman"), "{e}");
        for n in FuserKind::NAMES {
            assert!(e.contains(n), "{e}");
        }
        let e = "sideways".parse::<GateKind>().unwrap_err().to_string();
        assert!(
            e.contains("fusion.gate") && e.contains("euclidean, mahalanobis, mahalanobis4"),
            "{e}"
        );
    }

    #[test]
    fn bad_values_name_key() {
        let c = FusionConfig {
            gate_m: -1.0,
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("fusion.gate_m")
        );
    }

    #[test]
    fn chi2_constant() {
        assert!((CHI2_2DF_P99 + 2.0 * (0.01f64).ln()).abs() < 1e-12);
        // chi-square(4) survival function: exp(-x/2) (1 + x/2), 1e-4 at
        // the quantile; the constant is it to four decimals
        let sf = |x: f64| (-x / 2.0).exp() * (1.0 + x / 2.0);
        assert!((sf(CHI2_4DF_P1EM4) - 1e-4).abs() < 1e-8);
        assert!(sf(CHI2_4DF_P1EM4 - 5e-5) > 1e-4 && sf(CHI2_4DF_P1EM4 + 5e-5) < 1e-4);
        let back: f64 =
            serde_json::from_str(&serde_json::to_string(&CHI2_4DF_P1EM4).unwrap()).unwrap();
        assert_eq!(back, CHI2_4DF_P1EM4);
    }

    #[test]
    fn robust_keys_validate() {
        let c = FusionConfig {
            gate: GateKind::Mahalanobis4,
            association: Association::Hungarian,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("fusion.association") && e.contains("hungarian"),
            "{e}"
        );
        let c = FusionConfig {
            gate: GateKind::Mahalanobis4,
            association: Association::GreedyConsistent,
            fusion: FuserKind::SplitCi,
            ..Default::default()
        };
        c.validate().unwrap();
        let c = FusionConfig {
            gate_floor_m: -1.0,
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("fusion.gate_floor_m")
        );
    }
}
