//! The baselines the benchmark and the tests compare the production paths
//! against (feature `testing`; always in the crate's own tests). None of
//! them is reachable from the configuration.

pub use crate::shard::reference::ReferenceShard;
pub use crate::tracking::reference::CvFilter4;

use crate::{SensingConfig, SensingError, VisibilityEngine};

/// The visibility engine of `cfg` with the brute-force occluder lookup:
/// every vehicle is a candidate of every line of sight and of every
/// sensor's range (the same results as [`VisibilityEngine::new`]'s sorted
/// index, tested).
pub fn brute_force_engine(cfg: &SensingConfig) -> Result<VisibilityEngine, SensingError> {
    Ok(VisibilityEngine::new(cfg)?.brute_force())
}
