//! The ego's fusion step as the pipeline runs it (docs/model.md §8).

use ipc_types::{Cpm, FusedList, GnssFix, TrackList};

use crate::{EgoInput, Fusion, FusionConfig, FusionError};

/// The ego's fusion.
pub struct FusionStage {
    fusion: Fusion,
}

impl FusionStage {
    /// From the fusion configuration.
    pub fn new(cfg: &FusionConfig) -> Result<FusionStage, FusionError> {
        Ok(FusionStage {
            fusion: Fusion::new(cfg)?,
        })
    }

    /// [`Fusion::set_cpm_window`].
    pub fn set_cpm_window(&mut self, radius_m: Option<f64>) {
        self.fusion.set_cpm_window(radius_m);
    }

    #[allow(clippy::too_many_arguments)]
    /// One tick: the ego's onboard lists and received CPMs (none without
    /// V2X) with the ego's GNSS fix, into `out`.
    pub fn step(
        &mut self,
        tick: u64,
        sim_time_s: f64,
        ego_id: u32,
        ego_fix: &GnssFix,
        onboard: &[&TrackList],
        cpms: &[&Cpm],
        out: &mut FusedList,
    ) {
        let input = EgoInput {
            tick,
            sim_time_s,
            ego_id,
            ego_fix: [ego_fix.x, ego_fix.y],
            // The ego track's velocity enters no gate (gates are on
            // position) and its cluster is dropped: zero is enough.
            ego_velocity: [0.0, 0.0],
            gnss_sigma_m: ego_fix.sigma,
            onboard,
            cpms,
        };
        self.fusion.fuse_ego(&input, out);
    }
}
