//! The world stage (docs/model.md §1): highway mobility and the ground-truth
//! frames every other stage consumes.
//!
//! - [`config`]: [`WorldConfig`] (TOML section `[world]`) with docs/model.md's
//!   defaults and its validation.
//! - [`builtin`]: the built-in ring road, IDM car following with MOBIL lane
//!   changes.
//! - [`fcd`]: SUMO FCD and vType readers.
//! - [`sumo`]: generation of a highway window by running SUMO.
//! - [`report`]: the `v2xfuse world` statistics and the CSV trace.
//! - `testing` (feature `testing`): the benchmark's baseline, the naive
//!   leader search.
//!
//! [`World`] ties them together: it produces the frames of one run, tick 0
//! being the start of the sensing warm-up, with the CAV and ego flags set
//! from the run seed (`Stream::Selection`).

pub mod builtin;
pub mod config;
pub mod fcd;
pub mod report;
pub mod sumo;
#[cfg(any(test, feature = "testing"))]
pub mod testing;

use ipc_types::{
    FLAG_CAV, FLAG_EGO, FrameHeader, GroundTruthFrame, MAX_VEHICLES, SourceKind, VehicleState,
};
use rand::Rng;
use v2x_common::rng::{Stream, stream_rng};

pub use config::{Mobility, Size, WorldConfig};

/// Errors of building a world.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A configuration value is out of range.
    #[error("world config: `{key}` = {value}: expected {expected}")]
    Config {
        /// The key (dotted for nested sections).
        key: String,
        /// The rejected value.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// No vehicle qualifies as the ego at the first recorded tick.
    #[error(
        "no ego candidate at tick {tick}: no vehicle on a central lane with {x_min} <= x <= {x_max} m (out of {vehicles} vehicles)"
    )]
    NoEgoCandidate {
        /// The first recorded tick.
        tick: u64,
        /// `ego_x_min_m`.
        x_min: f64,
        /// `ego_x_max_m`.
        x_max: f64,
        /// Vehicles in that frame.
        vehicles: usize,
    },
    /// A frame would hold more vehicles than a [`GroundTruthFrame`] can.
    #[error("tick {tick}: {count} vehicles, more than the frame capacity {max}")]
    TooManyVehicles {
        /// Tick.
        tick: u64,
        /// Vehicles.
        count: usize,
        /// [`MAX_VEHICLES`].
        max: usize,
    },
    /// An FCD or vType file could not be read or parsed.
    #[error("{path}: {source}")]
    Fcd {
        /// The file.
        path: String,
        /// What is wrong, with the line.
        source: fcd::FcdError,
    },
    /// An FCD file holds too few timesteps for the run.
    #[error(
        "{path}: {steps} timesteps, but a run needs {needed} (sensing_warmup_s + record_s at 10 Hz)"
    )]
    ShortFcd {
        /// The file.
        path: String,
        /// Timesteps in the file.
        steps: usize,
        /// `total_ticks`.
        needed: u64,
    },
    /// I/O on a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Running SUMO failed.
    #[error(transparent)]
    Sumo(#[from] sumo::SumoError),
}

/// Where the frames come from.
#[derive(Debug)]
enum Source {
    /// Built-in traffic, advanced tick by tick; the states of the ticks
    /// `0..early.len()` already computed (the pre-roll to the first
    /// recorded tick), the traffic standing at the last of them.
    Builtin {
        /// The traffic at tick `early.len() - 1` (or at tick 0 if empty).
        traffic: Box<builtin::Traffic>,
        /// States of the first ticks, taken by `next_frame`.
        early: Vec<Vec<VehicleState>>,
    },
    /// Pre-parsed frames (SUMO / FCD), one vector per tick.
    Recorded(Vec<Vec<VehicleState>>),
}

/// The ground truth of one run.
#[derive(Debug)]
pub struct World {
    source: Source,
    /// CAV flag per vehicle id (index = id).
    cav: Vec<bool>,
    ego_id: u32,
    next_tick: u64,
    total_ticks: u64,
    first_recorded: u64,
    lanes: u32,
    lane_y: Vec<f64>,
    road_m: f64,
}

impl World {
    /// Builds the world of run `run_seed`: validates `cfg`, prepares the
    /// mobility (built-in warm-up, SUMO run or FCD file), chooses the ego at
    /// the first recorded tick and the CAVs (docs/model.md §1).
    pub fn new(cfg: &WorldConfig, run_seed: u64) -> Result<World, WorldError> {
        World::new_with(cfg, run_seed, |t| t)
    }

    /// [`World::new`] with the built-in traffic passed through `adapt`
    /// before its warm-up (the `testing` API swaps in a baseline).
    fn new_with(
        cfg: &WorldConfig,
        run_seed: u64,
        adapt: impl FnOnce(builtin::Traffic) -> builtin::Traffic,
    ) -> Result<World, WorldError> {
        cfg.validate()?;
        let total_ticks = cfg.total_ticks();
        let first_recorded = cfg.first_recorded_tick();
        let lane_y = (0..cfg.lanes).map(|l| cfg.lane_y(l)).collect();
        let mut w = World {
            source: Source::Recorded(Vec::new()),
            cav: Vec::new(),
            ego_id: 0,
            next_tick: 0,
            total_ticks,
            first_recorded,
            lanes: cfg.lanes,
            lane_y,
            road_m: cfg.road_length_m,
        };
        // The vehicles at the first recorded tick and the largest id.
        let (at_first, max_id) = match &cfg.mobility {
            Mobility::Builtin => {
                let mut t = adapt(builtin::Traffic::new(cfg, run_seed)?);
                t.advance(cfg.mobility_warmup_s);
                // Roll over the sensing warm-up to know the ego, keeping
                // the states of those ticks for the frames (the same
                // states a second pass from tick 0 would compute).
                let mut early = Vec::with_capacity(first_recorded as usize + 1);
                early.push(w.states(&t));
                for _ in 0..first_recorded {
                    t.tick();
                    early.push(w.states(&t));
                }
                let at_first = early[first_recorded as usize].clone();
                let max_id = t.vehicles.len() as u32;
                w.source = Source::Builtin {
                    traffic: Box::new(t),
                    early,
                };
                (at_first, max_id)
            }
            Mobility::Sumo => {
                let fcd = sumo::generate(cfg, run_seed)?;
                w.recorded_from(fcd, cfg, "<sumo>")?
            }
            Mobility::Fcd(path) => {
                let fcd = sumo::read_fcd_file(cfg, path)?;
                w.recorded_from(fcd, cfg, path)?
            }
        };
        w.select(cfg, run_seed, &at_first, max_id)?;
        Ok(w)
    }

    fn recorded_from(
        &mut self,
        fcd: fcd::Fcd,
        cfg: &WorldConfig,
        path: &str,
    ) -> Result<(Vec<VehicleState>, u32), WorldError> {
        if (fcd.steps.len() as u64) < self.total_ticks {
            return Err(WorldError::ShortFcd {
                path: path.into(),
                steps: fcd.steps.len(),
                needed: self.total_ticks,
            });
        }
        let _ = cfg;
        let frames: Vec<Vec<VehicleState>> = fcd
            .steps
            .into_iter()
            .take(self.total_ticks as usize)
            .map(|s| s.vehicles)
            .collect();
        for (t, f) in frames.iter().enumerate() {
            if f.len() > MAX_VEHICLES {
                return Err(WorldError::TooManyVehicles {
                    tick: t as u64,
                    count: f.len(),
                    max: MAX_VEHICLES,
                });
            }
        }
        let at_first = frames[self.first_recorded as usize].clone();
        let max_id = fcd.sumo_ids.len() as u32;
        self.source = Source::Recorded(frames);
        Ok((at_first, max_id))
    }

    /// Ego and CAV selection (docs/model.md §1), from `Stream::Selection`:
    /// the ego uniformly among the vehicles on a central lane with
    /// `ego_x_min_m <= x <= ego_x_max_m` at the first recorded tick; then
    /// `round(cav_fraction * n) - 1` further CAVs drawn without
    /// replacement among the other vehicles of the run (ids 1..=n).
    fn select(
        &mut self,
        cfg: &WorldConfig,
        run_seed: u64,
        at_first: &[VehicleState],
        max_id: u32,
    ) -> Result<(), WorldError> {
        let central = [self.lanes / 2 - 1, self.lanes / 2];
        let mut cands: Vec<u32> = at_first
            .iter()
            .filter(|v| {
                central.contains(&v.lane) && v.x >= cfg.ego_x_min_m && v.x <= cfg.ego_x_max_m
            })
            .map(|v| v.id)
            .collect();
        cands.sort_unstable();
        if cands.is_empty() {
            return Err(WorldError::NoEgoCandidate {
                tick: self.first_recorded,
                x_min: cfg.ego_x_min_m,
                x_max: cfg.ego_x_max_m,
                vehicles: at_first.len(),
            });
        }
        let mut rng = stream_rng(run_seed, Stream::Selection, 0, 0);
        self.ego_id = cands[rng.random_range(0..cands.len())];
        let n = max_id as usize;
        let k = ((cfg.cav_fraction * n as f64).round() as usize).clamp(1, n);
        let mut others: Vec<u32> = (1..=max_id).filter(|&id| id != self.ego_id).collect();
        let mut rng = stream_rng(run_seed, Stream::Selection, 1, 0);
        // Partial Fisher-Yates: the first k - 1 entries are the sample.
        for i in 0..(k - 1).min(others.len()) {
            let j = rng.random_range(i..others.len());
            others.swap(i, j);
        }
        self.cav = vec![false; n + 1];
        self.cav[self.ego_id as usize] = true;
        for &id in &others[..(k - 1).min(others.len())] {
            self.cav[id as usize] = true;
        }
        Ok(())
    }

    fn states(&self, t: &builtin::Traffic) -> Vec<VehicleState> {
        states_of(t, self.road_m, &self.lane_y)
    }
}

/// The road-frame states of the built-in traffic, in id order.
fn states_of(t: &builtin::Traffic, road_m: f64, lane_y: &[f64]) -> Vec<VehicleState> {
    {
        let lpd = t.lanes_per_dir() as u32;
        t.vehicles
            .iter()
            .map(|v| {
                let lane = if v.dir == 0 {
                    v.r as u32
                } else {
                    2 * lpd - 1 - v.r as u32
                };
                let (x, heading, vx) = if v.dir == 0 {
                    (v.s, 0.0, v.v)
                } else {
                    let x = road_m - v.s;
                    (
                        if x >= road_m { 0.0 } else { x },
                        std::f64::consts::PI,
                        -v.v,
                    )
                };
                VehicleState {
                    id: v.id,
                    flags: if v.truck { ipc_types::FLAG_TRUCK } else { 0 },
                    lane,
                    x,
                    y: lane_y[lane as usize],
                    vx,
                    vy: 0.0,
                    heading,
                    length: v.length,
                    width: v.width,
                    ..bytemuck::Zeroable::zeroed()
                }
            })
            .collect()
    }
}

impl World {
    /// Id of the ego vehicle of this run.
    pub fn ego_id(&self) -> u32 {
        self.ego_id
    }

    /// Ticks of the run: sensing warm-up plus recorded window (110).
    pub fn total_ticks(&self) -> u64 {
        self.total_ticks
    }

    /// The first tick of the recorded window (10).
    pub fn first_recorded_tick(&self) -> u64 {
        self.first_recorded
    }

    /// The frame of the next tick (0, 1, ..., total_ticks - 1), then `None`.
    pub fn next_frame(&mut self) -> Option<Box<GroundTruthFrame>> {
        let mut frame = bytemuck::zeroed_box::<GroundTruthFrame>();
        self.next_frame_into(&mut frame).then_some(frame)
    }

    /// Writes the frame of the next tick into `frame` (e.g. a loaned
    /// sample in shared memory): header, ego id, count and the `count`
    /// vehicles; entries above the count are left as they are. Returns
    /// false, leaving `frame` unchanged, after the last tick.
    pub fn next_frame_into(&mut self, frame: &mut GroundTruthFrame) -> bool {
        let tick = self.next_tick;
        if tick >= self.total_ticks {
            return false;
        }
        let mut states = match &mut self.source {
            Source::Builtin { traffic, early } => match early.get_mut(tick as usize) {
                Some(s) => std::mem::take(s),
                None => {
                    traffic.tick();
                    states_of(traffic, self.road_m, &self.lane_y)
                }
            },
            Source::Recorded(frames) => std::mem::take(&mut frames[tick as usize]),
        };
        self.next_tick += 1;
        frame.header =
            FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * ipc_types::TICK_S);
        frame.ego_id = self.ego_id;
        states.truncate(MAX_VEHICLES);
        frame.count = states.len() as u32;
        for (slot, mut v) in frame.vehicles.iter_mut().zip(states) {
            if self.cav.get(v.id as usize).copied().unwrap_or(false) {
                v.flags |= FLAG_CAV;
            }
            if v.id == self.ego_id {
                v.flags |= FLAG_EGO;
            }
            *slot = v;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The frames of the pre-rolled ticks (kept from the ego pre-roll)
    /// and of the later ones equal the traffic stepped once per tick from
    /// the warmed-up state, as the world did before it kept them.
    #[test]
    fn kept_pre_roll_frames_equal_stepping_again() {
        let cfg = WorldConfig::default();
        let mut w = World::new(&cfg, 5).unwrap();
        let lane_y: Vec<f64> = (0..cfg.lanes).map(|l| cfg.lane_y(l)).collect();
        let mut t = builtin::Traffic::new(&cfg, 5).unwrap();
        t.advance(cfg.mobility_warmup_s);
        let mut n = 0;
        while let Some(f) = w.next_frame() {
            if n > 0 {
                t.tick();
            }
            let want = states_of(&t, cfg.road_length_m, &lane_y);
            assert_eq!(f.vehicles().len(), want.len());
            for (got, want) in f.vehicles().iter().zip(&want) {
                let mut got = *got;
                got.flags &= !(FLAG_CAV | FLAG_EGO);
                assert_eq!(
                    bytemuck::bytes_of(&got),
                    bytemuck::bytes_of(want),
                    "tick {n}"
                );
            }
            n += 1;
        }
        assert_eq!(n, w.total_ticks());
    }
}
