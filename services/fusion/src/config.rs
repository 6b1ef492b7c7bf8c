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
    pub frame: String,
    /// Association algorithm (docs/model.md §5.2): `greedy` (default),
    /// `hungarian`, `auction`.
    pub association: String,
    /// Gate kind: `euclidean` (distance under `gate_m`, default),
    /// `mahalanobis` (squared Mahalanobis distance of the position
    /// difference under the pair's summed position covariance below
    /// `mahalanobis_threshold`) or `mahalanobis4` (the full-state
    /// difference, position and velocity, under the summed covariances plus
    /// the GNSS term of `gate_gnss`, below `mahalanobis4_threshold`; see
    /// docs/fusion.md, "The 4-D gate").
    pub gate: String,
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
    pub gate_gnss: String,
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
    /// Candidate-pair search: `sweep` (sort along x, default) or
    /// `all-pairs` (every pair; benchmark baseline and test oracle only).
    pub candidates: String,
    /// Track-to-track fusion (docs/model.md §5.3): `ci` (covariance intersection
    /// minimising the trace of the position block, default), `ci-full-trace`
    /// (minimising the full-state trace), `ci-det` (minimising the
    /// determinant), `fast-ci` (weights from inverse position traces),
    /// `weighted-average` (information form, independent errors assumed),
    /// `split-ci` (CI within each reference position, split CI across
    /// them with the GNSS error independent; docs/fusion.md).
    pub fusion: String,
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
    pub temporal: String,
    /// What to do with a late input under `temporal = "timestamp"`: `drop`
    /// or `predict` (default: constant-velocity prediction to the tick).
    pub late_policy: String,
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
    pub non_pd: String,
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
            frame: "absolute".into(),
            association: "greedy".into(),
            gate: "euclidean".into(),
            gate_m: 5.0,
            mahalanobis_threshold: CHI2_2DF_P99,
            mahalanobis4_threshold: CHI2_4DF_P1EM4,
            gate_gnss: "cross-reference".into(),
            candidate_radius_m: 30.0,
            gate_position_variance_floor: 1.0,
            gate_floor_m: 0.0,
            candidates: "sweep".into(),
            fusion: "ci".into(),
            gnss_inflation: false,
            cam: false,
            cam_velocity_variance: 1e4,
            temporal: "ideal".into(),
            late_policy: "predict".into(),
            late_tolerance_s: 1e-6,
            late_max_age_s: 0.5,
            predict_q: 1.0,
            covariance_floor: 1e-4,
            non_pd: "repair".into(),
            repair_min_eigenvalue: 1e-6,
            max_variance: 1e10,
            max_abs_state: 1e7,
            ci_tolerance: 1e-9,
            ci_max_iterations: 100,
        }
    }
}

/// Fusion frame (docs/model.md §5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameKind {
    /// Road frame.
    Absolute,
    /// Relative to the ego's GNSS fix.
    EgoRelative,
}

/// Gate kind (docs/model.md §5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateKind {
    /// Euclidean distance.
    Euclidean,
    /// Squared Mahalanobis distance (chi-square, 2 df).
    Mahalanobis,
    /// Squared Mahalanobis distance of the full state (chi-square, 4 df).
    Mahalanobis4,
}

/// GNSS term of the `mahalanobis4` gate (`fusion.gate_gnss`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GnssTerm {
    /// No GNSS term.
    None,
    /// 2 sigma^2 when the tracks have different reference positions.
    CrossReference,
    /// 2 sigma^2 for every pair.
    All,
}

impl GnssTerm {
    /// Parses a `gate_gnss` name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.gate_gnss",
            s,
            &[
                ("none", GnssTerm::None),
                ("cross-reference", GnssTerm::CrossReference),
                ("all", GnssTerm::All),
            ],
        )
    }
}

/// Candidate pair search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CandidateSearch {
    /// Sort along x and sweep a window.
    Sweep,
    /// Every pair (baseline, oracle).
    AllPairs,
}

/// Temporal alignment (docs/model.md §5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Temporal {
    /// Ideal: timestamps ignored.
    Ideal,
    /// Timestamps checked against the tick.
    Timestamp,
}

/// Late-input policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LatePolicy {
    /// Drop the late input.
    Drop,
    /// Predict it to the tick (constant velocity).
    Predict,
}

/// Non-positive-definite covariance policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NonPdPolicy {
    /// Clamp eigenvalues.
    Repair,
    /// Drop the track.
    Reject,
}

fn pick<T: Copy>(
    key: &'static str,
    value: &str,
    table: &[(&'static str, T)],
) -> Result<T, FusionError> {
    table
        .iter()
        .find(|(n, _)| *n == value)
        .map(|(_, v)| *v)
        .ok_or_else(|| FusionError::UnknownName {
            key,
            value: value.to_string(),
            valid: table.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", "),
        })
}

impl FrameKind {
    /// Parses a frame name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.frame",
            s,
            &[
                ("absolute", FrameKind::Absolute),
                ("ego-relative", FrameKind::EgoRelative),
            ],
        )
    }
}
impl GateKind {
    /// Parses a gate name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.gate",
            s,
            &[
                ("euclidean", GateKind::Euclidean),
                ("mahalanobis", GateKind::Mahalanobis),
                ("mahalanobis4", GateKind::Mahalanobis4),
            ],
        )
    }
}
impl CandidateSearch {
    /// Parses a candidate search name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.candidates",
            s,
            &[
                ("sweep", CandidateSearch::Sweep),
                ("all-pairs", CandidateSearch::AllPairs),
            ],
        )
    }
}
impl Temporal {
    /// Parses a temporal alignment name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.temporal",
            s,
            &[
                ("ideal", Temporal::Ideal),
                ("timestamp", Temporal::Timestamp),
            ],
        )
    }
}
impl LatePolicy {
    /// Parses a late policy name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.late_policy",
            s,
            &[("drop", LatePolicy::Drop), ("predict", LatePolicy::Predict)],
        )
    }
}
impl NonPdPolicy {
    /// Parses a non-PD policy name.
    pub fn from_name(s: &str) -> Result<Self, FusionError> {
        pick(
            "fusion.non_pd",
            s,
            &[
                ("repair", NonPdPolicy::Repair),
                ("reject", NonPdPolicy::Reject),
            ],
        )
    }
}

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

impl FusionConfig {
    /// Checks every key; the error names the key, the value and the limit.
    pub fn validate(&self) -> Result<(), FusionError> {
        FrameKind::from_name(&self.frame)?;
        crate::assoc::from_name(&self.association)?;
        let gate = GateKind::from_name(&self.gate)?;
        GnssTerm::from_name(&self.gate_gnss)?;
        if gate == GateKind::Mahalanobis4
            && !crate::assoc::PAIR_NAMES.contains(&self.association.as_str())
        {
            return Err(FusionError::InvalidValue {
                key: "fusion.association",
                value: self.association.clone(),
                expected: "greedy or greedy-consistent with gate = \"mahalanobis4\" (the sequential assignments compare tracks with cluster centroids, which have no velocity)",
            });
        }
        CandidateSearch::from_name(&self.candidates)?;
        crate::fuser::from_name(&self.fusion, self)?;
        Temporal::from_name(&self.temporal)?;
        LatePolicy::from_name(&self.late_policy)?;
        NonPdPolicy::from_name(&self.non_pd)?;
        positive("fusion.gate_m", self.gate_m)?;
        positive("fusion.mahalanobis_threshold", self.mahalanobis_threshold)?;
        positive("fusion.mahalanobis4_threshold", self.mahalanobis4_threshold)?;
        positive("fusion.candidate_radius_m", self.candidate_radius_m)?;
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
        let back: FusionConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, c);
        let partial: FusionConfig = toml::from_str("association = \"auction\"").unwrap();
        assert_eq!(partial.association, "auction");
        assert_eq!(partial.gate_m, 5.0);
        assert!(toml::from_str::<FusionConfig>("gate_metres = 3").is_err());
    }

    #[test]
    fn bad_values_name_key() {
        let c = FusionConfig {
            association: "nearest".into(),
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("fusion.association") && e.contains("greedy") && e.contains("nearest"));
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
        let c = FusionConfig {
            fusion: "kalman".into(),
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("ci-det"));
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
            gate_gnss: "some".into(),
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("fusion.gate_gnss") && e.contains("cross-reference") && e.contains("some")
        );
        let c = FusionConfig {
            gate: "mahalanobis4".into(),
            association: "hungarian".into(),
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("fusion.association")
        );
        let c = FusionConfig {
            gate: "mahalanobis4".into(),
            association: "greedy-consistent".into(),
            fusion: "split-ci".into(),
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
