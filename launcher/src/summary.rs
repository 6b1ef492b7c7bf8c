//! The study's result schema: what `summary.json` holds and what the CSV
//! tables and figures are drawn from. Kept in the launcher (not in `eval`)
//! so the file format is one documented place, independent of how the
//! metrics are accumulated.

use serde::{Deserialize, Serialize};

/// Version of the `summary.json` schema.
pub const SUMMARY_SCHEMA: u32 = 1;

/// Contents of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Schema version ([`SUMMARY_SCHEMA`]).
    pub schema: u32,
    /// Number of runs evaluated.
    pub runs: u64,
    /// Campaign seed (run `r` uses `v2x_common::rng::run_seed(seed, r)`).
    pub seed: u64,
    /// The full effective configuration.
    pub config: serde_json::Value,
    /// One entry per (scenario, noise level).
    pub results: Vec<ScenarioResult>,
    /// V2X statistics, one entry per noise level.
    pub v2x: Vec<V2xResult>,
    /// How the numbers were produced (not part of the results: timing
    /// differs between machines).
    #[serde(default)]
    pub provenance: Provenance,
}

/// Run conditions recorded next to the results.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// v2xfuse version.
    pub version: String,
    /// Worker threads used.
    pub jobs: u32,
    /// Wall-clock seconds of the campaign.
    pub elapsed_s: f64,
    /// How the stages ran: "campaign", "in-process", "threads" or "processes".
    pub mode: String,
    /// Stage restarts of a multi-process run (absent if none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supervision: Option<Supervision>,
}

/// Restarts of a multi-process run (restart policies, docs/pipeline.md).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Supervision {
    /// Per process: restarts.
    pub restarts: std::collections::BTreeMap<String, u32>,
    /// Per process: ticks it finished none of because of its restarts
    /// (the run's results lack its outputs of those ticks).
    pub lost_ticks: std::collections::BTreeMap<String, u64>,
}

/// OAR of one distance bin (docs/model.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OarBin {
    /// Bin edges, m from the ego's true centre.
    pub bin_m: [f64; 2],
    /// Matches / truth with the constrained assignment (pairs >= 5 m forbidden).
    pub oar: f64,
    /// The literal reading: assignment over all pairs, then count pairs
    /// < 5 m; only with `eval.unconstrained = true`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oar_unconstrained: Option<f64>,
    /// Matched ground-truth vehicles in the bin, summed over ticks and runs.
    pub matched: u64,
    /// Ground-truth vehicles in the bin, summed over ticks and runs.
    pub truth: u64,
}

/// Percentiles of the localisation error before fusion, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    /// 5th percentile.
    pub p5: f64,
    /// 25th percentile.
    pub p25: f64,
    /// Median.
    pub p50: f64,
    /// 75th percentile.
    pub p75: f64,
    /// 95th percentile.
    pub p95: f64,
}

/// GOSPA per tick (c = 5 m, p = 2, alpha = 2) and its parts, averaged over ticks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Gospa {
    /// Total GOSPA distance.
    pub total: f64,
    /// Localisation part.
    pub localisation: f64,
    /// Missed-target part.
    pub missed: f64,
    /// False-target part.
    #[serde(rename = "false")]
    pub false_: f64,
}

/// Fused objects in one distance bin, averaged over ticks and runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClustersBin {
    /// Bin edges, m.
    pub bin_m: [f64; 2],
    /// Mean number of fused objects whose position lies in the bin.
    pub clusters: f64,
}

/// Results of one scenario at one noise level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioResult {
    /// Scenario id: O1, O2, V1, V2, V3, V4 (docs/model.md §6).
    pub scenario: String,
    /// Noise label: `low` or `high`. O1 and V1 have no sensing noise; they
    /// are reported under both labels (identical numbers) so every figure
    /// per noise level shows all six scenarios.
    pub noise: String,
    /// OAR per 50 m bin.
    pub oar: Vec<OarBin>,
    /// Localisation error percentiles before fusion.
    pub loc_error_m: Percentiles,
    /// Mean clusters per bin over the bins considered (0-200 m onboard only,
    /// 0-500 m with V2X).
    pub clusters_per_bin: f64,
    /// Mean clusters in each 50 m bin (0-500 m).
    pub clusters_by_bin: Vec<ClustersBin>,
    /// Fused objects within 500 m matched to no truth, per tick.
    pub ghosts_per_tick: f64,
    /// Ground truth within 500 m matched to no fused object, per tick.
    pub misses_per_tick: f64,
    /// GOSPA per tick.
    pub gospa: Gospa,
    /// Average NEES of matched fused objects (4-D state; consistent = 4).
    pub anees: f64,
}

/// Measured PDR of one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PdrBin {
    /// Bin edges, m.
    pub bin_m: [f64; 2],
    /// Received / sent CPMs towards the ego in the bin.
    pub pdr: f64,
}

/// V2X statistics at one noise level (docs/model.md §7, last bullet).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct V2xResult {
    /// Noise label.
    pub noise: String,
    /// Mean number of CAVs other than the ego whose output contains each
    /// ground-truth vehicle within 500 m of the ego (zeros included).
    pub cavs_per_object: f64,
    /// Mean number of CPMs received by the ego that contain it.
    pub cpms_per_object: f64,
    /// Measured PDR per 50 m bin.
    pub pdr: Vec<PdrBin>,
}
