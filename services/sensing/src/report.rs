//! Ego visibility statistics (`v2xfuse sense`): per 50 m distance bin out
//! to the sensor range, the fraction of ground-truth vehicles the ego's
//! sensors detect, and the mean number of perceiving vehicles (ego or CAV)
//! that detect each vehicle within 500 m of the ego.

use ipc_types::GroundTruthFrame;
use serde::Serialize;

use crate::config::SensingConfig;
use crate::error::SensingError;
use crate::shard::all_perceivers;
use crate::visibility::Visibility;

/// Width of a distance bin, m.
pub const BIN_M: f64 = 50.0;
/// Radius around the ego of the objects counted in `perceivers_per_object`, m.
pub const REGION_M: f64 = 500.0;

/// One distance bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BinFraction {
    /// [lo, hi) distance from the ego's centre, m (the last bin is closed).
    pub bin_m: [f64; 2],
    /// Detected / present over the recorded ticks; `null` if none present.
    pub fraction: Option<f64>,
    /// Vehicle-ticks present in the bin.
    pub objects: u64,
}

/// The report of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Run seed.
    pub seed: u64,
    /// Recorded ticks evaluated.
    pub ticks: u64,
    /// The ego's id.
    pub ego_id: u32,
    /// The visibility rule used.
    pub visibility: String,
    /// Fraction of vehicles detected by at least one ego sensor, per bin.
    pub visible_fraction_by_bin: Vec<BinFraction>,
    /// Mean over vehicle-ticks (vehicles other than the ego within 500 m of
    /// it) of the number of perceiving vehicles other than itself that
    /// detect it with at least one sensor.
    pub perceivers_per_object: f64,
    /// Mean number of perceiving vehicles per tick.
    pub perceivers_per_tick: f64,
}

/// Accumulates the report over frames.
#[derive(Debug, Clone)]
pub struct ReportBuilder {
    cfg: SensingConfig,
    seed: u64,
    ego_id: Option<u32>,
    ticks: u64,
    present: Vec<u64>,
    seen: Vec<u64>,
    region_objects: u64,
    region_perceptions: u64,
    perceivers: u64,
}

impl ReportBuilder {
    /// An empty report for `cfg` (validated) and run `seed`.
    pub fn new(cfg: &SensingConfig, seed: u64) -> Result<ReportBuilder, SensingError> {
        cfg.validate()?;
        let bins = (cfg.range_m / BIN_M).ceil() as usize;
        Ok(ReportBuilder {
            cfg: cfg.clone(),
            seed,
            ego_id: None,
            ticks: 0,
            present: vec![0; bins],
            seen: vec![0; bins],
            region_objects: 0,
            region_perceptions: 0,
            perceivers: 0,
        })
    }

    /// Adds one recorded frame.
    pub fn add(&mut self, gt: &GroundTruthFrame) -> Result<(), SensingError> {
        let ego = gt.ego_id;
        self.ego_id = Some(ego);
        let perceivers = all_perceivers(gt);
        let vis = Visibility::compute(&self.cfg, gt, &perceivers)?;
        let ev =
            gt.vehicles()
                .iter()
                .find(|v| v.id == ego)
                .ok_or(SensingError::UnknownPerceiver {
                    id: ego,
                    tick: gt.header.tick,
                })?;
        let seen_by = |host: u32, id: u32| {
            vis.perceiver(host).is_some_and(|p| {
                p.sensors
                    .iter()
                    .any(|s| s.visible.binary_search(&id).is_ok())
            })
        };
        for v in gt.vehicles().iter().filter(|v| v.id != ego) {
            let d = (v.x - ev.x).hypot(v.y - ev.y);
            if d <= self.cfg.range_m {
                let b = ((d / BIN_M) as usize).min(self.present.len() - 1);
                self.present[b] += 1;
                if seen_by(ego, v.id) {
                    self.seen[b] += 1;
                }
            }
            if d <= REGION_M {
                self.region_objects += 1;
                self.region_perceptions += perceivers
                    .iter()
                    .filter(|&&h| h != v.id && seen_by(h, v.id))
                    .count() as u64;
            }
        }
        self.perceivers += perceivers.len() as u64;
        self.ticks += 1;
        Ok(())
    }

    /// The report.
    pub fn finish(self) -> Report {
        let n = self.present.len();
        Report {
            seed: self.seed,
            ticks: self.ticks,
            ego_id: self.ego_id.unwrap_or(0),
            visibility: self.cfg.visibility.to_string(),
            visible_fraction_by_bin: (0..n)
                .map(|b| BinFraction {
                    bin_m: [
                        b as f64 * BIN_M,
                        ((b + 1) as f64 * BIN_M).min(self.cfg.range_m),
                    ],
                    fraction: (self.present[b] > 0)
                        .then(|| self.seen[b] as f64 / self.present[b] as f64),
                    objects: self.present[b],
                })
                .collect(),
            perceivers_per_object: if self.region_objects > 0 {
                self.region_perceptions as f64 / self.region_objects as f64
            } else {
                0.0
            },
            perceivers_per_tick: if self.ticks > 0 {
                self.perceivers as f64 / self.ticks as f64
            } else {
                0.0
            },
        }
    }
}

/// Why the report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The world could not be built.
    #[error("world: {0}")]
    World(#[from] world::WorldError),
    /// Sensing rejected its configuration or a frame.
    #[error("sensing: {0}")]
    Sensing(#[from] SensingError),
}

/// The report over the recorded window (docs/model.md §1: 10 s after the
/// warm-up) of the `world::World` run `seed`.
pub fn ego_visibility_report(
    world_cfg: &world::WorldConfig,
    sensing_cfg: &SensingConfig,
    seed: u64,
) -> Result<Report, ReportError> {
    let mut w = world::World::new(world_cfg, seed)?;
    let first = w.first_recorded_tick();
    let mut b = ReportBuilder::new(sensing_cfg, seed)?;
    while let Some(gt) = w.next_frame() {
        if gt.header.tick >= first {
            b.add(&gt)?;
        }
    }
    Ok(b.finish())
}
