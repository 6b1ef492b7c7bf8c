//! The baseline the world benchmark compares the built-in mobility
//! against (feature `testing`): the naive leader search, every vehicle of
//! a lane scanned per query, O(n^2) per step, with the same results as the
//! sorted per-lane search (tested). Not reachable from the configuration.

use crate::builtin::Traffic;
use crate::{World, WorldConfig, WorldError};

/// [`Traffic::new`] with the naive leader search.
pub fn naive_traffic(cfg: &WorldConfig, run_seed: u64) -> Result<Traffic, WorldError> {
    Ok(Traffic::new(cfg, run_seed)?.naive())
}

/// [`World::new`] whose built-in traffic uses the naive leader search.
pub fn naive_world(cfg: &WorldConfig, run_seed: u64) -> Result<World, WorldError> {
    World::new_with(cfg, run_seed, Traffic::naive)
}
