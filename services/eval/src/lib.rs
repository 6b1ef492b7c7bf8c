//! Evaluation stage of v2xfuse: the metrics of docs/model.md §7.
//!
//! The crate depends on the messages (`ipc-types`) only, never on another
//! stage. Callers (the in-process pipeline, the campaign, a process) feed
//! it one tick at a time and merge the accumulators of runs in any order.
//!
//! Module map:
//! - [`config`]: [`EvalConfig`] (TOML section `[eval]`), bins;
//! - [`assign`]: the exact optimal assignments (the OAR assignment split
//!   into connected components, the unconstrained one, GOSPA's own);
//! - [`hist`]: the mergeable distance histogram behind the localisation
//!   error percentiles;
//! - [`scenario`]: [`TickInput`] -> [`ScenarioAccumulator`] ->
//!   [`ScenarioMetrics`] (OAR, localisation error, clusters per bin, ghosts,
//!   misses, GOSPA, ANEES);
//! - [`v2x`]: [`V2xTickInput`] -> [`V2xAccumulator`] -> [`V2xMetrics`]
//!   (CAVs and CPMs per object, measured PDR);
//! - [`synthetic`]: synthetic ticks of realistic size for benchmarks.
//!
//! Every position is compared in the evaluation frame: relative to the
//! ego's TRUE centre (docs/model.md §5.1, §7), whatever the fusion frame.
//! Accumulators hold integer counts, an exact histogram and fixed-point
//! sums, so merging is exact and order-independent. `docs/eval.md` gives
//! the definitions and choices.

pub mod assign;
pub mod config;
pub mod hist;
pub mod pipeline;
pub mod scenario;
pub mod synthetic;
pub mod v2x;

pub use config::{ConfigError, EvalConfig};
pub use hist::{DistanceHistogram, Percentiles};
pub use scenario::{
    AlignedTrack, ClusterBin, EvalScratch, GospaMetrics, OarBin, ScenarioAccumulator,
    ScenarioMetrics, TickError, TickEval, TickInput, evaluate_tick, evaluate_tick_with,
};
pub use v2x::{LinkSample, PdrBin, V2xAccumulator, V2xMetrics, V2xScratch, V2xTickInput};

/// Test inputs shared by the rounding tests of `hist` and `assign`.
#[cfg(test)]
pub(crate) mod test_values {
    /// Distances in metres for rounding tests: the `special` values, then
    /// 20 000 pseudo-random ones in [0, 2000) m and as many exact halves of
    /// a micrometre.
    pub fn rounding_cases(special: &[f64]) -> Vec<f64> {
        let mut vals = special.to_vec();
        let mut x = 0x1234_5678_9abc_def1u64;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let f = (x >> 11) as f64 / (1u64 << 53) as f64;
            vals.push(f * 2000.0);
            vals.push((f * 2e9).round() * 1e-6 + 0.5e-6); // exact halves
        }
        vals
    }
}
