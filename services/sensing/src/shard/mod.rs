//! Fleet sensing (docs/model.md §2-§3): a [`SensingShard`] owns the filters of
//! the perceiving vehicles (ego and CAVs) whose id falls in its shard, and
//! turns one ground-truth frame plus its [`Visibility`] into one
//! `TrackList` per perceiver and sensor.
//!
//! Per tick the frame is indexed by vehicle id once; each sensor keeps its
//! filters sorted by truth id (a range of the shard's filter arena, read
//! and rewritten sequentially each tick) and merges them with the (sorted)
//! visible list, so predict, update, start and expiry are one linear pass
//! with no map lookups; the noise of a sensor's detections is drawn in one
//! batch ([`crate::noise::NoiseStream::fill_normals`]); scratch buffers
//! live in the shard. Hosts whose sensors all see the same (one mount, the
//! default) step in lockstep: one covariance per object for all sensors.
//!
//! - this module: the shard's interface and the start of a tick;
//! - [`state`]: host states, filter arenas and scratch buffers;
//! - [`host`]: one host's step, sensor by sensor, in named steps;
//! - [`lockstep`]: the step of a host in lockstep;
//! - [`measure`]: one noisy measurement;
//! - [`output`]: the track lists and labels written;
//! - `reference` (tests and the `testing` feature): the straightforward
//!   implementation this replaced (same model, outputs equal up to
//!   rounding, tested), kept as the baseline of the benchmark.

mod host;
mod lockstep;
pub mod measure;
mod output;
#[cfg(any(test, feature = "testing"))]
pub mod reference;
mod state;
#[cfg(test)]
mod tests;

use ipc_types::{GroundTruthFrame, TrackList, TruthLabels, VehicleState};

pub use measure::{measure, measure_at, measure_with};

use crate::config::{NoiseModel, SensingConfig};
use crate::error::SensingError;
use crate::noise::TickDraws;
use crate::tracking::FilterParams;
use crate::visibility::Visibility;
use state::{Arena, FrameIndex, HOST_GROUPS, HostMap, HostState, Scratch};

/// A shard: the perceivers with `id % count == index`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSpec {
    /// This shard's index, `< count`.
    pub index: u32,
    /// Number of shards, `>= 1`.
    pub count: u32,
}

impl ShardSpec {
    /// The ego and the CAVs of `gt` that belong to this shard, ascending.
    pub fn perceivers(&self, gt: &GroundTruthFrame) -> Vec<u32> {
        let mut ids: Vec<u32> = gt
            .vehicles()
            .iter()
            .filter(|v| (v.is_cav() || v.is_ego()) && self.contains(v.id))
            .map(|v| v.id)
            .collect();
        ids.sort_unstable();
        ids
    }

    /// The single shard that holds every perceiver.
    pub const ALL: ShardSpec = ShardSpec { index: 0, count: 1 };

    /// An error unless `count >= 1` and `index < count`.
    pub fn check(&self) -> Result<(), SensingError> {
        if self.count == 0 || self.index >= self.count {
            return Err(SensingError::BadShard {
                index: self.index,
                count: self.count,
            });
        }
        Ok(())
    }

    /// True if vehicle `id` belongs to this shard.
    pub fn contains(&self, id: u32) -> bool {
        id % self.count == self.index
    }
}

/// One sensor's output for one tick.
#[derive(Debug, Clone)]
pub struct SensorOutput {
    /// The perceiving vehicle.
    pub host_id: u32,
    /// The sensor index on it.
    pub sensor: u32,
    /// The track list (host-relative positions, docs/model.md §3).
    pub list: Box<TrackList>,
    /// Ground-truth id of each track (evaluation side channel only).
    pub labels: Box<TruthLabels>,
}

/// The sensing stage for one shard of perceivers; no global state.
#[derive(Debug, Clone)]
pub struct SensingShard {
    cfg: SensingConfig,
    noise: NoiseModel,
    prm: FilterParams,
    run_seed: u64,
    shard: ShardSpec,
    hosts: HostMap,
    arena: Arena,
    /// This tick's frame by vehicle id.
    index: FrameIndex,
    scratch: Scratch,
    /// New hosts start in lockstep (tests switch it off to compare).
    lockstep: bool,
}

impl SensingShard {
    /// A shard with no filters yet.
    pub fn new(
        cfg: &SensingConfig,
        run_seed: u64,
        shard: ShardSpec,
    ) -> Result<SensingShard, SensingError> {
        cfg.validate()?;
        shard.check()?;
        Ok(SensingShard {
            noise: cfg.noise,
            prm: FilterParams::of(cfg),
            cfg: cfg.clone(),
            run_seed,
            shard,
            hosts: HostMap::default(),
            arena: Arena::default(),
            index: FrameIndex::default(),
            scratch: Scratch::default(),
            lockstep: true,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SensingConfig {
        &self.cfg
    }

    /// The ego and the CAVs of `gt` that belong to this shard, ascending.
    pub fn perceivers(&self, gt: &GroundTruthFrame) -> Vec<u32> {
        self.shard.perceivers(gt)
    }

    /// Number of live filters over all perceivers and sensors.
    pub fn live_filters(&self) -> usize {
        self.hosts
            .values()
            .map(|h| match h.lockstep {
                true => h.groups.len() * h.sensors.len(),
                false => h.sensors.iter().map(|s| s.len as usize).sum(),
            })
            .sum()
    }

    /// Whether hosts appearing from now on keep their sensors' filters in
    /// lockstep (the default; outputs are the same either way, tested).
    #[cfg(test)]
    pub(crate) fn set_lockstep(&mut self, on: bool) {
        self.lockstep = on;
    }

    /// One tick: predicts every filter, updates it with this tick's noisy
    /// detections, starts and ends filters, and returns one output per
    /// (perceiver in `vis` and this shard, sensor), sorted by (host, sensor).
    /// Perceivers absent from this tick lose their filters.
    pub fn step(&mut self, gt: &GroundTruthFrame, vis: &Visibility) -> Vec<SensorOutput> {
        let mut out = Vec::new();
        self.step_into(gt, vis, &mut out);
        out
    }

    /// [`SensingShard::step`] into `out`, reusing its message buffers: the
    /// campaign and the processes call this every tick, so the 45 KiB lists
    /// are allocated once, not per tick. Entries of a reused list past its
    /// `count` keep stale data, which no reader looks at (validation and
    /// `tracks()` stop at `count`).
    pub fn step_into(
        &mut self,
        gt: &GroundTruthFrame,
        vis: &Visibility,
        out: &mut Vec<SensorOutput>,
    ) {
        self.step_into_with(gt, vis, None, out);
    }

    /// [`SensingShard::step_into`] with the tick's normals drawn in advance
    /// ([`TickDraws::fill`] on the same `vis`), so that several shards of
    /// one run with different noise levels share one set of draws. Draws of
    /// another run or tick, or that do not cover a sensor, are ignored for
    /// it (the shard draws its own); the outputs are the same as
    /// [`SensingShard::step_into`]'s either way. With noise `none` no
    /// normals are drawn at all (they would be scaled by zero).
    pub fn step_into_with(
        &mut self,
        gt: &GroundTruthFrame,
        vis: &Visibility,
        draws: Option<&TickDraws>,
        out: &mut Vec<SensorOutput>,
    ) {
        let mut spare: Vec<SensorOutput> = std::mem::take(out);
        let n = self.begin_tick(gt, vis);
        for k in 0..n {
            let host = self.scratch.hosts[k];
            self.step_host(gt, vis, draws, host, &mut spare, Some(out));
        }
    }

    /// Starts a tick: indexes the frame, lists this tick's perceivers of
    /// the shard (ascending, in `scratch.hosts`) and drops the filters of
    /// absent ones. Returns the number of perceivers; then
    /// [`SensingShard::step_host`] runs each of them, in that order (the
    /// in-crate pipeline consumes one host's lists before the next is
    /// computed, so they stay in cache and their buffers are reused).
    pub(crate) fn begin_tick(&mut self, gt: &GroundTruthFrame, vis: &Visibility) -> usize {
        let vs = gt.vehicles();
        self.index.index(vs);
        self.presize(vs);
        let mut hosts = std::mem::take(&mut self.scratch.hosts);
        hosts.clear();
        hosts.extend(
            vs.iter()
                .filter(|v| (v.is_cav() || v.is_ego()) && self.shard.contains(v.id))
                .map(|v| v.id)
                .filter(|&h| vis.perceiver(h).is_some()),
        );
        hosts.sort_unstable();
        self.hosts.retain_sorted(&hosts);
        self.arena.next_generation(&mut self.hosts);
        self.scratch.hosts = hosts;
        self.scratch.hosts.len()
    }

    /// Sizes every container of a tick for the frame `vs` (allocating
    /// only when the frame is larger than every one before): the host
    /// states of every perceiving vehicle of the shard, with room for a
    /// filter of every vehicle, and the scratch buffers for a sensor that
    /// detects every vehicle. A vehicle appearing, or the traffic around a
    /// sensor growing denser, then allocates nothing.
    fn presize(&mut self, vs: &[VehicleState]) {
        let n = vs.len();
        let nsens = self.cfg.sensors as usize;
        let bound = vs
            .iter()
            .filter(|v| (v.is_cav() || v.is_ego()) && self.shard.contains(v.id))
            .count();
        if self.hosts.entries.len() + self.hosts.free.len() < bound {
            // room for a busy host's filters; a busier one grows its own
            // (with headroom, see the lockstep step)
            let g = HOST_GROUPS.min(n);
            self.hosts.reserve(bound, || HostState {
                prev_time_s: 0.0,
                prev_v: [0.0; 2],
                gen_: 0,
                sensors: Vec::with_capacity(nsens),
                lockstep: true,
                groups: Vec::with_capacity(g),
                states: Vec::with_capacity(g * nsens),
            });
        }
        // (every one of these is cleared before its use in a tick; the
        // lockstep groups and states reserve their own room)
        let sc = &mut self.scratch;
        sc.hosts.reserve(bound);
        sc.emitted.clear();
        sc.emitted.reserve(n);
        for v in [&mut sc.normals, &mut sc.z] {
            v.clear();
            v.reserve(n.max(nsens));
        }
        sc.member_normals.clear();
        sc.member_normals.reserve(n * nsens);
        for v in [&mut sc.visible, &mut sc.dist.ids] {
            v.clear();
            v.reserve(n);
        }
        sc.dist.dists.clear();
        sc.dist.dists.reserve(n);
        if sc.new_groups.capacity() < HOST_GROUPS {
            sc.new_groups.reserve(HOST_GROUPS - sc.new_groups.len());
            sc.new_states
                .reserve(HOST_GROUPS * nsens - sc.new_states.len());
        }
    }

    /// The shard.
    pub fn spec(&self) -> ShardSpec {
        self.shard
    }

    /// Perceiver `k` of the tick started by [`SensingShard::begin_tick`].
    pub(crate) fn tick_host(&self, k: usize) -> u32 {
        self.scratch.hosts[k]
    }
}

/// Every perceiving vehicle (ego and CAVs) of `gt`, ascending.
pub fn all_perceivers(gt: &GroundTruthFrame) -> Vec<u32> {
    let mut ids: Vec<u32> = gt
        .vehicles()
        .iter()
        .filter(|v| v.is_cav() || v.is_ego())
        .map(|v| v.id)
        .collect();
    ids.sort_unstable();
    ids
}
