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
//! batch ([`NoiseStream::fill_normals`]); scratch buffers live in the shard.
//! [`reference::ReferenceShard`] is the implementation this replaced (same
//! model, outputs equal up to rounding, tested), kept as the baseline.

use ipc_types::{
    FrameHeader, GroundTruthFrame, MAX_TRACKS, PositionFrame, SourceKind, Track, TrackList,
    TruthLabels, VehicleState,
};

use crate::config::{FilterMotion, NoiseModel, SensingConfig};
use crate::error::SensingError;
use crate::noise::{NoiseStream, TickDraws};
use crate::tracking::{CvFilter, FilterParams, GroupFilter};
use crate::visibility::{PerceiverView, Visibility};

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

#[derive(Debug, Clone, Default)]
struct SensorState {
    next_track_id: u32,
    /// Live filters by truth id, ascending (internal association is ideal,
    /// docs/model.md §3): `start..start + len` of the host's generation's arena.
    start: u32,
    len: u32,
}

#[derive(Debug, Clone)]
struct HostState {
    /// Simulated time and host velocity of the previous step.
    prev_time_s: f64,
    prev_v: [f64; 2],
    /// The generation whose arena holds this host's filters.
    gen_: u64,
    sensors: Vec<SensorState>,
    /// Lockstep: every sensor has seen the same detections from the same
    /// position since the host appeared (one mount, the default), so the
    /// sensors' filters of one object share their covariance, gain, track
    /// id and times; they are kept once in `groups` (ascending truth id)
    /// with the member states in `states` (`members` per group, sensor
    /// order), not in the arena. The first tick that breaks this expands
    /// them into per-sensor filters for good.
    lockstep: bool,
    groups: Vec<(u32, GroupFilter)>,
    states: Vec<[f64; 4]>,
}

/// The perceivers' states by host id, ascending: a sorted vector (a tick
/// visits its hosts in that order) whose removed states are kept in `free`
/// and reused, with their vectors, by the hosts that appear later, so that
/// hosts coming and going allocate nothing once warm.
#[derive(Debug, Clone, Default)]
struct HostMap {
    entries: Vec<(u32, HostState)>,
    free: Vec<HostState>,
}

impl HostMap {
    #[cfg(test)]
    fn len(&self) -> usize {
        self.entries.len()
    }

    fn values(&self) -> impl Iterator<Item = &HostState> {
        self.entries.iter().map(|e| &e.1)
    }

    fn values_mut(&mut self) -> impl Iterator<Item = &mut HostState> {
        self.entries.iter_mut().map(|e| &mut e.1)
    }

    /// Keeps the hosts in `keep` (ascending); the others go to `free`.
    fn retain_sorted(&mut self, keep: &[u32]) {
        let mut w = 0;
        for r in 0..self.entries.len() {
            if keep.binary_search(&self.entries[r].0).is_ok() {
                self.entries.swap(w, r);
                w += 1;
            }
        }
        self.free.extend(self.entries.drain(w..).map(|e| e.1));
    }

    /// Room for `bound` hosts (the frame's perceivers of the shard), the
    /// missing ones made by `fresh` into `free`.
    fn reserve(&mut self, bound: usize, fresh: impl Fn() -> HostState) {
        self.entries.reserve(bound);
        self.free.reserve(bound);
        while self.entries.len() + self.free.len() < bound {
            self.free.push(fresh());
        }
    }

    /// The state of `host`, made by `init` (from a free state, if any)
    /// when it has none.
    fn get_or_insert_with(
        &mut self,
        host: u32,
        init: impl FnOnce(Option<HostState>) -> HostState,
    ) -> &mut HostState {
        let at = match self.entries.binary_search_by_key(&host, |e| e.0) {
            Ok(at) => at,
            Err(at) => {
                let st = init(self.free.pop());
                self.entries.insert(at, (host, st));
                at
            }
        };
        &mut self.entries[at].1
    }
}

/// Every live filter of the shard in two arenas: `old`, written in the
/// previous generation (tick) and read in this one, and `new`, written in
/// this one, each in (host, sensor, truth id) order. A tick streams through
/// both in order, so the filters, which do not fit in cache with every
/// host's, are read and written sequentially instead of in one small heap
/// block per sensor.
#[derive(Debug, Clone, Default)]
struct Arena {
    /// This generation (incremented by [`SensingShard::begin_tick`]).
    gen_: u64,
    old: Vec<(u32, CvFilter)>,
    new: Vec<(u32, CvFilter)>,
    /// A host stepped twice in one generation: its filters, copied.
    again: Vec<(u32, CvFilter)>,
}

/// Per-tick working buffers, kept to avoid reallocation (no state).
#[derive(Debug, Clone, Default)]
struct Scratch {
    /// Frame index: vehicle id -> position in `gt.vehicles()` (dense).
    dense: Vec<u32>,
    /// Frame index fallback for sparse ids: (id, position), sorted.
    sparse: Vec<(u32, u32)>,
    /// Tracks output this tick: (track id, index of its filter in the
    /// new filter list, truth id).
    emitted: Vec<(u32, u32, u32)>,
    normals: Vec<[f64; 4]>,
    visible: Vec<u32>,
    /// Sensor-to-object distances of the last sensor measured, aligned
    /// with its visible ids; sensors at the same mount with the same
    /// detections (the default: every sensor at the centre) reuse them.
    dists: Vec<f64>,
    dists_ids: Vec<u32>,
    dists_pos: [f64; 2],
    /// This tick's perceivers ([`SensingShard::begin_tick`]).
    hosts: Vec<u32>,
    /// Lockstep hosts: the groups and states being written (see
    /// `Lockstep::step`), the normals of every member (member-major) and
    /// one object's measurements.
    new_groups: Vec<(u32, GroupFilter)>,
    new_states: Vec<[f64; 4]>,
    member_normals: Vec<[f64; 4]>,
    z: Vec<[f64; 4]>,
}

const NO_INDEX: u32 = u32::MAX;

/// Filters (objects) a new host's lockstep buffers have room for.
const HOST_GROUPS: usize = 64;

impl Scratch {
    /// Indexes `vs` by id: a dense table when ids are small (the world and
    /// SUMO numbering), else a sorted list.
    fn index(&mut self, vs: &[VehicleState]) {
        self.dense.clear();
        self.sparse.clear();
        let max = vs.iter().map(|v| v.id).max().unwrap_or(0) as usize;
        if max < 4 * vs.len() + 1024 {
            self.dense.resize(max + 1, NO_INDEX);
            for (i, v) in vs.iter().enumerate() {
                // first occurrence wins, as the sorted lookup would find one
                if self.dense[v.id as usize] == NO_INDEX {
                    self.dense[v.id as usize] = i as u32;
                }
            }
        } else {
            self.sparse
                .extend(vs.iter().enumerate().map(|(i, v)| (v.id, i as u32)));
            self.sparse.sort_unstable();
        }
    }

    #[inline]
    fn find<'a>(&self, vs: &'a [VehicleState], id: u32) -> Option<&'a VehicleState> {
        let i = if self.sparse.is_empty() {
            *self.dense.get(id as usize)?
        } else {
            let k = self.sparse.partition_point(|e| e.0 < id);
            match self.sparse.get(k) {
                Some(&(eid, i)) if eid == id => i,
                _ => return None,
            }
        };
        vs.get(i as usize)
    }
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
        if shard.count == 0 || shard.index >= shard.count {
            return Err(SensingError::BadShard {
                index: shard.index,
                count: shard.count,
            });
        }
        Ok(SensingShard {
            noise: NoiseModel::from_name(&cfg.noise)?,
            prm: FilterParams {
                motion: FilterMotion::from_name(&cfg.filter_motion)?,
                q: cfg.q,
                cov_floor: cfg.cov_floor,
                measure_velocity: cfg.measure_velocity,
                init_velocity_sigma: cfg.init_velocity_sigma,
                noise_scale: cfg.filter_noise_scale,
            },
            cfg: cfg.clone(),
            run_seed,
            shard,
            hosts: HostMap::default(),
            arena: Arena::default(),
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
        self.scratch.index(vs);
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
        // New generation: last tick's arena is read, a fresh one written.
        // A kept host not stepped last tick has its filters in the old
        // arena: they are carried over first, so every host's filters sit
        // in the arena read this tick.
        let a = &mut self.arena;
        for st in self.hosts.values_mut() {
            if !st.lockstep && st.gen_ + 1 == a.gen_ {
                for ss in &mut st.sensors {
                    let r = ss.start as usize..(ss.start + ss.len) as usize;
                    ss.start = a.new.len() as u32;
                    a.new.extend_from_slice(&a.old[r]);
                }
                st.gen_ = a.gen_;
            }
        }
        std::mem::swap(&mut a.old, &mut a.new);
        a.new.clear();
        // headroom: the fleet's filter count grows without reallocation
        a.new.reserve(2 * a.old.len());
        a.gen_ += 1;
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
        for v in [&mut sc.visible, &mut sc.dists_ids] {
            v.clear();
            v.reserve(n);
        }
        sc.dists.clear();
        sc.dists.reserve(n);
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

    /// One perceiver of the tick started by [`SensingShard::begin_tick`]
    /// (same `gt` and `vis`): appends its sensors' outputs to `out`, taking
    /// message buffers from `spare` when it has any. With `out` `None` the
    /// filters advance exactly the same but no list is written (a warm-up
    /// tick nobody reads).
    pub(crate) fn step_host(
        &mut self,
        gt: &GroundTruthFrame,
        vis: &Visibility,
        draws: Option<&TickDraws>,
        host: u32,
        spare: &mut Vec<SensorOutput>,
        mut out: Option<&mut Vec<SensorOutput>>,
    ) {
        let vs = gt.vehicles();
        let sc = &mut self.scratch;
        let tick = gt.header.tick;
        let t = gt.header.sim_time_s;
        let nsens = self.cfg.sensors as usize;
        let limit = self.cfg.coast_limit_s;
        let (Some(hv), Some(view)) = (sc.find(vs, host), vis.perceiver(host)) else {
            return;
        };
        let arena = &mut self.arena;
        let lockstep_new = self.lockstep;
        let st = self.hosts.get_or_insert_with(host, |free| {
            let (mut sensors, mut groups, mut states) = match free {
                Some(f) => (f.sensors, f.groups, f.states),
                None => (
                    Vec::new(),
                    Vec::with_capacity(HOST_GROUPS),
                    Vec::with_capacity(HOST_GROUPS * nsens),
                ),
            };
            sensors.clear();
            sensors.resize(nsens, SensorState::default());
            groups.clear();
            states.clear();
            HostState {
                prev_time_s: t,
                prev_v: [hv.vx, hv.vy],
                gen_: arena.gen_.wrapping_sub(1),
                sensors,
                lockstep: lockstep_new,
                groups,
                states,
            }
        });
        let lockstep = Lockstep {
            noise: self.noise,
            prm: &self.prm,
            run_seed: self.run_seed,
            limit,
        };
        if st.lockstep && uniform_view(view, nsens) {
            lockstep.step(st, sc, gt, hv, view, draws, spare, out);
            return;
        }
        // Where this host's filters are: the old arena, or (stepped again
        // in this generation, or leaving lockstep now) a copy in `again`.
        let expanded = st.lockstep;
        if expanded {
            let members = st.states.len() / st.groups.len().max(1);
            arena.again.clear();
            for (s, ss) in st.sensors.iter_mut().enumerate() {
                ss.start = arena.again.len() as u32;
                ss.len = st.groups.len() as u32;
                let m = s.min(members.max(1) - 1);
                for (g, &(id, f)) in st.groups.iter().enumerate() {
                    arena.again.push((id, f.member(st.states[g * members + m])));
                }
            }
            st.groups.clear();
            st.states.clear();
            st.lockstep = false;
        }
        let twice = !expanded && st.gen_ == arena.gen_;
        if twice {
            arena.again.clear();
            for ss in &st.sensors {
                let r = ss.start as usize..(ss.start + ss.len) as usize;
                arena.again.extend_from_slice(&arena.new[r]);
            }
            let mut at = 0u32;
            for ss in &mut st.sensors {
                ss.start = at;
                at += ss.len;
            }
        }
        st.gen_ = arena.gen_;
        let src: &[(u32, CvFilter)] = if twice || expanded {
            &arena.again
        } else {
            &arena.old
        };
        let dst = &mut arena.new;
        let dt = t - st.prev_time_s;
        // docs/model.md §3: the host velocity the prediction subtracts (the
        // host's own for `relative`, zero for `ground-velocity`).
        let prev_v = self.prm.motion.host_term(st.prev_v);
        let mut rng: Option<NoiseStream> = None;
        sc.dists_ids.clear();
        sc.dists.clear();
        for (s, sstate) in st.sensors.iter_mut().enumerate() {
            let sensor_view = view.sensors.get(s);
            let mut visible = sensor_view.map(|v| v.visible.as_slice()).unwrap_or(&[]);
            let spos = sensor_view.map(|v| v.position).unwrap_or([hv.x, hv.y]);
            if !visible.windows(2).all(|w| w[0] < w[1]) {
                // Visibility::compute sorts; guard hand-built views
                sc.visible.clear();
                sc.visible.extend_from_slice(visible);
                sc.visible.sort_unstable();
                sc.visible.dedup();
                visible = &sc.visible;
            }
            let shared = draws
                .and_then(|d| d.get(self.run_seed, tick, host, s as u32))
                .filter(|n| n.len() == visible.len());
            let normals: &[[f64; 4]] = if self.noise == NoiseModel::None {
                // sigma 0: every draw is scaled by zero (exactly)
                sc.normals.clear();
                sc.normals.resize(visible.len(), [0.0; 4]);
                &sc.normals
            } else if let Some(n) = shared {
                n
            } else {
                rng.get_or_insert_with(|| NoiseStream::new(self.run_seed, host, tick))
                    .fill_normals(s as u32, visible, &mut sc.normals);
                &sc.normals
            };
            // Distances (docs/model.md §2: sigma at the sensor-to-object
            // distance), the same numbers for every sensor at one mount;
            // noise `none` needs none (its sigmas are 0 at any distance).
            let same = s > 0 && sc.dists_pos == spos && sc.dists_ids.as_slice() == visible;
            if self.noise != NoiseModel::None && !same {
                let mut dists = std::mem::take(&mut sc.dists);
                dists.clear();
                dists.extend(visible.iter().map(|&oid| match sc.find(vs, oid) {
                    Some(ov) => (ov.x - spos[0]).hypot(ov.y - spos[1]),
                    None => f64::NAN,
                }));
                sc.dists = dists;
                sc.dists_ids.clear();
                sc.dists_ids.extend_from_slice(visible);
                sc.dists_pos = spos;
            }
            // Merge the live filters (sorted by truth id) with the
            // visible ids (sorted): predict all, update the detected
            // ones, start new ones, drop the expired (docs/model.md §3).
            let alive = |f: &CvFilter| t - f.last_detection_s <= limit + 1e-9;
            sc.emitted.clear();
            let base = dst.len();
            let r = sstate.start as usize..(sstate.start + sstate.len) as usize;
            let mut old = src[r].iter().copied().peekable();
            for (k, &oid) in visible.iter().enumerate() {
                while let Some(&(id, mut f)) = old.peek() {
                    if id >= oid {
                        break;
                    }
                    old.next();
                    f.predict(dt, prev_v, self.prm.q);
                    if alive(&f) {
                        dst.push((id, f));
                    }
                }
                let existing = match old.peek() {
                    Some(&(id, mut f)) if id == oid => {
                        old.next();
                        f.predict(dt, prev_v, self.prm.q);
                        Some(f)
                    }
                    _ => None,
                };
                let Some(ov) = sc.find(vs, oid) else {
                    if let Some(f) = existing.filter(|f| alive(f)) {
                        dst.push((oid, f));
                    }
                    continue;
                };
                let d = if self.noise == NoiseModel::None {
                    0.0
                } else {
                    sc.dists[k]
                };
                let (z, sp, sv) = measure_at(self.noise, normals[k], d, hv, ov);
                match existing {
                    Some(mut f) => {
                        f.update(z, sp, sv, &self.prm);
                        f.last_detection_s = t;
                        // emitted: written to the list from the kept
                        // filter once the order is known
                        sc.emitted
                            .push((f.track_id, (dst.len() - base) as u32, oid));
                        dst.push((oid, f));
                    }
                    None => {
                        let id = sstate.next_track_id;
                        sstate.next_track_id = sstate.next_track_id.wrapping_add(1);
                        let f = CvFilter::init(z, sp, sv, &self.prm, t, id);
                        if alive(&f) {
                            dst.push((oid, f));
                        }
                    }
                }
            }
            for (id, mut f) in old {
                f.predict(dt, prev_v, self.prm.q);
                if alive(&f) {
                    dst.push((id, f));
                }
            }
            sstate.start = base as u32;
            sstate.len = (dst.len() - base) as u32;
            let Some(out) = out.as_deref_mut() else {
                continue;
            };
            let (mut list, mut labels) = output_buffers(spare, gt, host, s as u32);
            // Opaque order: by sensor-local track id, never by truth id.
            sc.emitted.sort_unstable_by_key(|e| e.0);
            let kept = sc.emitted.len().min(MAX_TRACKS);
            for (i, &(_, fi, oid)) in sc.emitted.iter().take(kept).enumerate() {
                let f = &dst[base + fi as usize].1;
                list.tracks[i] = Track {
                    track_id: f.track_id,
                    sub_source: 0,
                    state: f.state(),
                    cov: f.cov(),
                    time_s: t,
                };
                labels.truth_ids[i] = oid;
            }
            finish_output(out, host, s as u32, list, labels, kept, sc.emitted.len());
        }
        st.prev_time_s = t;
        st.prev_v = [hv.vx, hv.vy];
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

/// One noisy measurement of `ov` by sensor `sensor` at `spos` on `hv`
/// (docs/model.md §2): z = [x, y, vx, vy] with the position relative to the
/// host's centre, and the (sigma_pos, sigma_vel) used, taken at the
/// sensor-to-object distance. Measured relative to the sensor and reported
/// relative to the host centre (the mount offset is known exactly), which
/// is the same as measuring the centre-relative position.
pub fn measure(
    noise: NoiseModel,
    rng: &mut NoiseStream,
    sensor: u32,
    spos: [f64; 2],
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    measure_with(noise, rng.normals(sensor, ov.id), spos, hv, ov)
}

/// [`measure`] with the four standard normals `n` of (sensor, object)
/// already drawn.
#[inline]
pub fn measure_with(
    noise: NoiseModel,
    n: [f64; 4],
    spos: [f64; 2],
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    let d = (ov.x - spos[0]).hypot(ov.y - spos[1]);
    measure_at(noise, n, d, hv, ov)
}

/// [`measure_with`] with the sensor-to-object distance `d` already
/// computed (`hypot` of the sensor-to-object offset).
#[inline]
pub fn measure_at(
    noise: NoiseModel,
    n: [f64; 4],
    d: f64,
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    let (sp, sv) = noise.sigmas(d);
    (measure_z(sp, sv, n, hv, ov), sp, sv)
}

/// The measurement of [`measure_at`] at sigmas (sp, sv).
#[inline]
fn measure_z(sp: f64, sv: f64, n: [f64; 4], hv: &VehicleState, ov: &VehicleState) -> [f64; 4] {
    [
        ov.x - hv.x + sp * n[0],
        ov.y - hv.y + sp * n[1],
        ov.vx + sv * n[2],
        ov.vy + sv * n[3],
    ]
}

/// True if the first `nsens` sensors of `view` see the same (strictly
/// ascending) ids from the same position: a lockstep host stays in
/// lockstep.
fn uniform_view(view: &PerceiverView, nsens: usize) -> bool {
    let Some(first) = view.sensors.first() else {
        return false;
    };
    view.sensors.len() >= nsens
        && first.visible.windows(2).all(|w| w[0] < w[1])
        && view.sensors[1..nsens]
            .iter()
            .all(|v| v.position == first.position && v.visible == first.visible)
}

/// The step of a host in lockstep (see `HostState::lockstep`): the
/// per-sensor step's arithmetic, with each object's covariance and gain
/// computed once for all sensors, and with noise `none` (every sensor
/// measures the truth, so every state is the same) one state for all.
struct Lockstep<'a> {
    noise: NoiseModel,
    prm: &'a FilterParams,
    run_seed: u64,
    limit: f64,
}

impl Lockstep<'_> {
    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        st: &mut HostState,
        sc: &mut Scratch,
        gt: &GroundTruthFrame,
        hv: &VehicleState,
        view: &PerceiverView,
        draws: Option<&TickDraws>,
        spare: &mut Vec<SensorOutput>,
        out: Option<&mut Vec<SensorOutput>>,
    ) {
        let vs = gt.vehicles();
        let (tick, t, host) = (gt.header.tick, gt.header.sim_time_s, hv.id);
        let nsens = st.sensors.len();
        let none = self.noise == NoiseModel::None;
        let members = if none { 1 } else { nsens };
        let visible: &[u32] = &view.sensors[0].visible;
        let spos = view.sensors[0].position;
        let n = visible.len();
        // Normals, member-major: the shared draws if they hold the
        // sensor, else the sensor's own (same numbers); `none`: zeros.
        sc.member_normals.clear();
        if none {
            sc.member_normals.resize(n, [0.0; 4]);
        } else {
            let mut rng: Option<NoiseStream> = None;
            for s in 0..nsens {
                match draws
                    .and_then(|d| d.get(self.run_seed, tick, host, s as u32))
                    .filter(|d| d.len() == n)
                {
                    Some(d) => sc.member_normals.extend_from_slice(d),
                    None => {
                        rng.get_or_insert_with(|| NoiseStream::new(self.run_seed, host, tick))
                            .fill_normals(s as u32, visible, &mut sc.normals);
                        sc.member_normals.extend_from_slice(&sc.normals);
                    }
                }
            }
            sc.dists.clear();
            for &oid in visible {
                let d = match sc.find(vs, oid) {
                    Some(ov) => (ov.x - spos[0]).hypot(ov.y - spos[1]),
                    None => f64::NAN,
                };
                sc.dists.push(d);
            }
        }
        // The per-sensor path caches distances by (position, ids): this
        // path computed them for other ids, so that cache is void.
        sc.dists_ids.clear();
        let dt = t - st.prev_time_s;
        let prev_v = self.prm.motion.host_term(st.prev_v);
        let q = self.prm.q;
        let alive = |f: &GroupFilter| t - f.last_detection_s <= self.limit + 1e-9;
        let old_g = std::mem::take(&mut st.groups);
        let mut old_x = std::mem::take(&mut st.states);
        // Written into the scratch's buffers (the last host's, hot in
        // cache), whose old ones become the scratch's: the buffers pass
        // from host to host, every one made with room for HOST_GROUPS
        // filters, so that none grows in a steady state.
        let mut new_g = std::mem::take(&mut sc.new_groups);
        let mut new_x = std::mem::take(&mut sc.new_states);
        new_g.clear();
        new_x.clear();
        sc.emitted.clear();
        let mut i = 0usize;
        // predicts group `i` and keeps it if alive
        let carry = |i: usize,
                     old_x: &mut [[f64; 4]],
                     new_g: &mut Vec<(u32, GroupFilter)>,
                     new_x: &mut Vec<[f64; 4]>| {
            let (id, mut f) = old_g[i];
            let xs = &mut old_x[i * members..(i + 1) * members];
            f.predict(xs, dt, prev_v, q);
            if alive(&f) {
                new_g.push((id, f));
                new_x.extend_from_slice(xs);
            }
        };
        for (k, &oid) in visible.iter().enumerate() {
            while i < old_g.len() && old_g[i].0 < oid {
                carry(i, &mut old_x, &mut new_g, &mut new_x);
                i += 1;
            }
            let existing = (i < old_g.len() && old_g[i].0 == oid).then(|| {
                i += 1;
                i - 1
            });
            let Some(ov) = sc.find(vs, oid) else {
                if let Some(j) = existing {
                    carry(j, &mut old_x, &mut new_g, &mut new_x);
                }
                continue;
            };
            let d = if none { 0.0 } else { sc.dists[k] };
            let (sp, sv) = self.noise.sigmas(d);
            sc.z.clear();
            for m in 0..members {
                sc.z.push(measure_z(sp, sv, sc.member_normals[m * n + k], hv, ov));
            }
            match existing {
                Some(j) => {
                    let mut f = old_g[j].1;
                    let xs = &mut old_x[j * members..(j + 1) * members];
                    f.predict(xs, dt, prev_v, q);
                    f.update(&sc.z, xs, sp, sv, self.prm);
                    f.last_detection_s = t;
                    sc.emitted.push((f.track_id, new_g.len() as u32, oid));
                    new_g.push((oid, f));
                    new_x.extend_from_slice(xs);
                }
                None => {
                    let id = st.sensors[0].next_track_id;
                    for ss in &mut st.sensors {
                        ss.next_track_id = ss.next_track_id.wrapping_add(1);
                    }
                    let at = new_x.len();
                    new_x.resize(at + members, [0.0; 4]);
                    let f = GroupFilter::init(&sc.z, &mut new_x[at..], sp, sv, self.prm, t, id);
                    if alive(&f) {
                        new_g.push((oid, f));
                    } else {
                        new_x.truncate(at);
                    }
                }
            }
        }
        while i < old_g.len() {
            carry(i, &mut old_x, &mut new_g, &mut new_x);
            i += 1;
        }
        st.groups = new_g;
        st.states = new_x;
        sc.new_groups = old_g;
        sc.new_states = old_x;
        st.prev_time_s = t;
        st.prev_v = [hv.vx, hv.vy];
        let Some(out) = out else {
            return;
        };
        // Opaque order: by sensor-local track id, never by truth id.
        sc.emitted.sort_unstable_by_key(|e| e.0);
        let kept = sc.emitted.len().min(MAX_TRACKS);
        let first = out.len();
        for s in 0..nsens {
            let (mut list, mut labels) = output_buffers(spare, gt, host, s as u32);
            if s >= members {
                // `none`: every sensor's list is the first one's
                list.tracks[..kept].copy_from_slice(&out[first].list.tracks[..kept]);
                labels.truth_ids[..kept].copy_from_slice(&out[first].labels.truth_ids[..kept]);
            } else {
                for (i, &(_, gi, oid)) in sc.emitted.iter().take(kept).enumerate() {
                    let f = &st.groups[gi as usize].1;
                    list.tracks[i] = Track {
                        track_id: f.track_id,
                        sub_source: 0,
                        state: st.states[gi as usize * members + s],
                        cov: f.cov(),
                        time_s: t,
                    };
                    labels.truth_ids[i] = oid;
                }
            }
            finish_output(out, host, s as u32, list, labels, kept, sc.emitted.len());
        }
    }
}

/// The straightforward implementation [`SensingShard`] replaced (a
/// `BTreeMap` of nalgebra 4x4 filters per sensor, binary searches in the
/// frame, one ChaCha8 refill per draw), kept as the baseline the
/// benchmark times and the tests compare against.
pub mod reference {
    use std::collections::BTreeMap;

    use ipc_types::{GroundTruthFrame, MAX_TRACKS, Track, VehicleState};

    use super::{SensorOutput, ShardSpec, output_buffers};
    use crate::config::{FilterMotion, NoiseModel, SensingConfig};
    use crate::error::SensingError;
    use crate::noise::NoiseStream;
    use crate::tracking::FilterParams;
    use crate::tracking::reference::CvFilter4;
    use crate::visibility::Visibility;

    #[derive(Debug, Clone, Default)]
    struct SensorState {
        next_track_id: u32,
        /// Live filters by truth id (internal association is ideal, docs/model.md §3).
        filters: BTreeMap<u32, CvFilter4>,
    }

    #[derive(Debug, Clone)]
    struct HostState {
        /// Simulated time and host velocity of the previous step.
        prev_time_s: f64,
        prev_v: [f64; 2],
        sensors: Vec<SensorState>,
    }

    /// The pre-optimisation sensing stage (same model, same outputs up to
    /// rounding): the baseline of the benchmark and of the equivalence test.
    #[derive(Debug, Clone)]
    pub struct ReferenceShard {
        cfg: SensingConfig,
        noise: NoiseModel,
        prm: FilterParams,
        run_seed: u64,
        shard: ShardSpec,
        hosts: BTreeMap<u32, HostState>,
    }

    impl ReferenceShard {
        /// A shard with no filters yet.
        pub fn new(
            cfg: &SensingConfig,
            run_seed: u64,
            shard: ShardSpec,
        ) -> Result<ReferenceShard, SensingError> {
            cfg.validate()?;
            if shard.count == 0 || shard.index >= shard.count {
                return Err(SensingError::BadShard {
                    index: shard.index,
                    count: shard.count,
                });
            }
            Ok(ReferenceShard {
                noise: NoiseModel::from_name(&cfg.noise)?,
                prm: FilterParams {
                    motion: FilterMotion::from_name(&cfg.filter_motion)?,
                    q: cfg.q,
                    cov_floor: cfg.cov_floor,
                    measure_velocity: cfg.measure_velocity,
                    init_velocity_sigma: cfg.init_velocity_sigma,
                    noise_scale: cfg.filter_noise_scale,
                },
                cfg: cfg.clone(),
                run_seed,
                shard,
                hosts: BTreeMap::new(),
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
                .flat_map(|h| h.sensors.iter())
                .map(|s| s.filters.len())
                .sum()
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

        /// [`ReferenceShard::step`] into `out`, reusing its message buffers: the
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
            let mut spare: Vec<SensorOutput> = std::mem::take(out);
            let mut by_id: Vec<&VehicleState> = gt.vehicles().iter().collect();
            by_id.sort_unstable_by_key(|v| v.id);
            let find = |id: u32| {
                by_id
                    .binary_search_by_key(&id, |v| v.id)
                    .ok()
                    .map(|i| by_id[i])
            };
            let tick = gt.header.tick;
            let t = gt.header.sim_time_s;
            let nsens = self.cfg.sensors as usize;
            let hosts: Vec<u32> = self
                .perceivers(gt)
                .into_iter()
                .filter(|&h| vis.perceiver(h).is_some())
                .collect();
            self.hosts.retain(|h, _| hosts.binary_search(h).is_ok());
            for &host in &hosts {
                let (Some(hv), Some(view)) = (find(host), vis.perceiver(host)) else {
                    continue;
                };
                let st = self.hosts.entry(host).or_insert_with(|| HostState {
                    prev_time_s: t,
                    prev_v: [hv.vx, hv.vy],
                    sensors: vec![SensorState::default(); nsens],
                });
                let dt = t - st.prev_time_s;
                let mut rng = NoiseStream::new(self.run_seed, host, tick);
                for (s, sstate) in st.sensors.iter_mut().enumerate() {
                    let sensor_view = view.sensors.get(s);
                    let visible = sensor_view.map(|v| v.visible.as_slice()).unwrap_or(&[]);
                    let spos = sensor_view.map(|v| v.position).unwrap_or([hv.x, hv.y]);
                    for f in sstate.filters.values_mut() {
                        f.predict(dt, self.prm.motion.host_term(st.prev_v), self.prm.q);
                    }
                    let (mut list, mut labels) = output_buffers(&mut spare, gt, host, s as u32);
                    let mut emitted: Vec<(u32, Track, u32)> = Vec::with_capacity(visible.len());
                    for &oid in visible {
                        let Some(ov) = find(oid) else { continue };
                        let (z, sp, sv) = super::measure_with(
                            self.noise,
                            rng.normals_reference(s as u32, oid),
                            spos,
                            hv,
                            ov,
                        );
                        match sstate.filters.get_mut(&oid) {
                            Some(f) => {
                                f.update(z, sp, sv, &self.prm);
                                f.last_detection_s = t;
                                emitted.push((
                                    f.track_id,
                                    Track {
                                        track_id: f.track_id,
                                        sub_source: 0,
                                        state: f.state(),
                                        cov: f.cov(),
                                        time_s: t,
                                    },
                                    oid,
                                ));
                            }
                            None => {
                                let id = sstate.next_track_id;
                                sstate.next_track_id = sstate.next_track_id.wrapping_add(1);
                                sstate
                                    .filters
                                    .insert(oid, CvFilter4::init(z, sp, sv, &self.prm, t, id));
                            }
                        }
                    }
                    let limit = self.cfg.coast_limit_s;
                    sstate
                        .filters
                        .retain(|_, f| t - f.last_detection_s <= limit + 1e-9);
                    // Opaque order: by sensor-local track id, never by truth id.
                    emitted.sort_unstable_by_key(|e| e.0);
                    let kept = emitted.len().min(MAX_TRACKS);
                    for (i, (_, tr, oid)) in emitted.iter().take(kept).enumerate() {
                        list.tracks[i] = *tr;
                        labels.truth_ids[i] = *oid;
                    }
                    list.count = kept as u32;
                    list.overflow = (emitted.len() - kept) as u32;
                    labels.count = kept as u32;
                    out.push(SensorOutput {
                        host_id: host,
                        sensor: s as u32,
                        list,
                        labels,
                    });
                }
                st.prev_time_s = t;
                st.prev_v = [hv.vx, hv.vy];
            }
        }
    }
}

/// Completes one sensor's list and labels (`kept` of `emitted` tracks
/// written) and appends them to `out`.
fn finish_output(
    out: &mut Vec<SensorOutput>,
    host: u32,
    sensor: u32,
    mut list: Box<TrackList>,
    mut labels: Box<TruthLabels>,
    kept: usize,
    emitted: usize,
) {
    list.count = kept as u32;
    list.overflow = (emitted - kept) as u32;
    labels.count = kept as u32;
    out.push(SensorOutput {
        host_id: host,
        sensor,
        list,
        labels,
    });
}

/// The track list and labels of `host`'s sensor `sensor` at `gt`'s tick,
/// headers and frame set, reusing a buffer of `spare` when it has one
/// (contents beyond the new count are the caller's to overwrite or clear).
fn output_buffers(
    spare: &mut Vec<SensorOutput>,
    gt: &GroundTruthFrame,
    host: u32,
    sensor: u32,
) -> (Box<TrackList>, Box<TruthLabels>) {
    let mut header = FrameHeader::new(
        SourceKind::OnboardSensor,
        host,
        gt.header.tick,
        gt.header.sim_time_s,
    );
    header.sensor_index = sensor;
    header.run = gt.header.run;
    let (mut list, mut labels) = match spare.pop() {
        Some(o) => (o.list, o.labels),
        None => (
            bytemuck::zeroed_box::<TrackList>(),
            bytemuck::zeroed_box::<TruthLabels>(),
        ),
    };
    list.header = header;
    list.host_id = host;
    list.frame = PositionFrame::HostRelative as u32;
    labels.header = header;
    (list, labels)
}

#[cfg(test)]
mod tests {
    use super::reference::ReferenceShard;
    use super::*;
    use ipc_types::{FLAG_CAV, FLAG_EGO, FLAG_TRUCK};
    use rand::Rng;
    use v2x_common::rng::{Stream, stream_rng};

    /// 160 vehicles on 4 lanes of 2 km, moving at per-vehicle speeds with
    /// lateral jitter, so objects enter and leave range and occlusion and
    /// filters start, coast, die and restart; ids are shuffled so they are
    /// not ordered along the road.
    fn frames(n: u64) -> Vec<Box<GroundTruthFrame>> {
        let mut rng = stream_rng(9, Stream::Test, 0, 0);
        let mut ids: Vec<u32> = (0..160).collect();
        for i in (1..ids.len()).rev() {
            ids.swap(i, rng.random_range(0..=i));
        }
        let base: Vec<(f64, f64, f64, bool, bool)> = (0..160)
            .map(|k| {
                let lane = k % 4;
                let y = [-5.25, -1.75, 1.75, 5.25][lane];
                let dir = if y < 0.0 { 1.0 } else { -1.0 };
                (
                    rng.random_range(0.0..2000.0),
                    y,
                    dir * rng.random_range(20.0..34.0),
                    rng.random::<f64>() < 0.1,
                    rng.random::<f64>() < 0.5,
                )
            })
            .collect();
        (0..n)
            .map(|tick| {
                let t = tick as f64 * 0.1;
                let vs: Vec<VehicleState> = base
                    .iter()
                    .enumerate()
                    .map(|(k, &(x0, y, v, truck, cav))| VehicleState {
                        id: ids[k],
                        flags: if cav || k == 0 { FLAG_CAV } else { 0 }
                            | if truck { FLAG_TRUCK } else { 0 }
                            | if k == 0 { FLAG_EGO } else { 0 },
                        lane: 0,
                        _pad: 0,
                        x: (x0 + v * t).rem_euclid(2000.0),
                        y: y + 0.3 * (t + k as f64).sin(),
                        vx: v,
                        vy: 0.03 * (t + k as f64).cos(),
                        heading: 0.0,
                        length: if truck { 12.0 } else { 4.5 },
                        width: if truck { 2.5 } else { 1.8 },
                    })
                    .collect();
                crate::synth::frame(&vs, tick, ids[0])
            })
            .collect()
    }

    /// Shared draws change nothing: shards of the three noise levels fed
    /// one `TickDraws` per tick give bit-identical outputs to shards that
    /// draw their own, including ticks where the draws are stale (another
    /// tick or run seed: ignored) and hand-built unsorted visible lists.
    /// Lockstep hosts (one covariance per object for all sensors, one
    /// state for all with noise `none`) give bit-identical outputs to
    /// per-sensor filters: three noise levels, both measurement models,
    /// with and without shared draws, ticks with no output (warm-up), and
    /// hosts leaving lockstep mid-run (a sensor seeing other ids, a sensor
    /// at another position).
    #[test]
    fn lockstep_hosts_equal_per_sensor_filters() {
        let fr = frames(36);
        let bits = |o: &SensorOutput| {
            // every field of every track, as bits
            let tr: Vec<Vec<u64>> = o
                .list
                .tracks()
                .iter()
                .map(|t| {
                    let mut v = vec![t.track_id as u64, t.sub_source as u64, t.time_s.to_bits()];
                    v.extend(t.state.map(f64::to_bits));
                    v.extend(t.cov.map(f64::to_bits));
                    v
                })
                .collect();
            (
                o.host_id,
                o.sensor,
                o.list.header,
                o.list.count,
                o.list.overflow,
                tr,
                o.labels.labels().to_vec(),
            )
        };
        let mut tracks = 0usize;
        for noise in ["none", "low", "high"] {
            for measure_velocity in [true, false] {
                let cfg = SensingConfig {
                    noise: noise.into(),
                    measure_velocity,
                    ..SensingConfig::default()
                };
                let mut a = SensingShard::new(&cfg, 4, ShardSpec::ALL).unwrap();
                let mut b = SensingShard::new(&cfg, 4, ShardSpec::ALL).unwrap();
                b.set_lockstep(false);
                let mut draws = TickDraws::new();
                for gt in &fr {
                    let tick = gt.header.tick;
                    let mut vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
                    if tick == 9 {
                        vis.perceivers[1].sensors[3].visible.pop();
                    }
                    if tick == 15 {
                        vis.perceivers[2].sensors[0].position[0] += 1.0;
                    }
                    draws.fill(4, &vis);
                    let d = (tick % 3 != 0).then_some(&draws);
                    if matches!(tick, 4 | 5) {
                        for sh in [&mut a, &mut b] {
                            let n = sh.begin_tick(gt, &vis);
                            for k in 0..n {
                                let h = sh.tick_host(k);
                                sh.step_host(gt, &vis, d, h, &mut Vec::new(), None);
                            }
                        }
                        continue;
                    }
                    let (mut x, mut y) = (Vec::new(), Vec::new());
                    a.step_into_with(gt, &vis, d, &mut x);
                    b.step_into_with(gt, &vis, d, &mut y);
                    assert_eq!(x.len(), y.len());
                    for (x, y) in x.iter().zip(&y) {
                        assert_eq!(bits(x), bits(y), "{noise} tick {tick}");
                        tracks += x.list.count as usize;
                    }
                    assert_eq!(a.live_filters(), b.live_filters());
                }
                let lockstep = a.hosts.values().filter(|h| h.lockstep).count();
                assert!(lockstep > 10 && lockstep < a.hosts.len(), "{lockstep}");
            }
        }
        assert!(tracks > 50_000, "{tracks} tracks");
    }

    #[test]
    fn shared_draws_are_bit_identical() {
        let fr = frames(30);
        let bits = |o: &SensorOutput| {
            let tr: Vec<(u32, [u64; 4], Vec<u64>)> = o
                .list
                .tracks()
                .iter()
                .map(|t| {
                    (
                        t.track_id,
                        t.state.map(f64::to_bits),
                        t.cov.iter().map(|c| c.to_bits()).collect(),
                    )
                })
                .collect();
            (
                o.host_id,
                o.sensor,
                o.list.count,
                tr,
                o.labels.labels().to_vec(),
            )
        };
        let mk = |noise: &str| {
            let cfg = SensingConfig {
                noise: noise.into(),
                ..SensingConfig::default()
            };
            (
                SensingShard::new(&cfg, 11, ShardSpec::ALL).unwrap(),
                SensingShard::new(&cfg, 11, ShardSpec::ALL).unwrap(),
            )
        };
        let mut pairs = [mk("none"), mk("low"), mk("high")];
        let mut draws = TickDraws::new();
        let (mut shared_used, mut tracks) = (0usize, 0usize);
        for gt in &fr {
            let cfg = SensingConfig::default();
            let mut vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
            if gt.header.tick == 7 {
                // a hand-built, unsorted view (the shard sorts it)
                if let Some(v) = vis.perceivers[0].sensors[1].visible.get_mut(..2) {
                    v.reverse();
                }
            }
            match gt.header.tick {
                12 => draws.fill(12, &vis), // another run: ignored
                13 => {}                    // last tick's draws: ignored
                _ => draws.fill(11, &vis),
            }
            if !matches!(gt.header.tick, 12 | 13) {
                shared_used += 1;
            }
            for (own, with) in pairs.iter_mut() {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                own.step_into(gt, &vis, &mut a);
                with.step_into_with(gt, &vis, Some(&draws), &mut b);
                assert_eq!(a.len(), b.len());
                for (x, y) in a.iter().zip(&b) {
                    assert_eq!(bits(x), bits(y));
                    tracks += x.list.count as usize;
                }
            }
        }
        assert!(shared_used > 20 && tracks > 10_000, "{tracks} tracks");
    }

    /// The shared draws are the shard's own draws: `TickDraws::get` returns
    /// exactly `NoiseStream::fill_normals` of the sorted detected ids, and
    /// nothing for another run, tick, host or sensor.
    #[test]
    fn tick_draws_match_noise_stream() {
        let fr = frames(2);
        let cfg = SensingConfig::default();
        let gt = &fr[1];
        let vis = Visibility::compute(&cfg, gt, &all_perceivers(gt)).unwrap();
        let mut draws = TickDraws::new();
        assert!(draws.get(4, 1, vis.perceivers[0].host_id, 0).is_none());
        draws.fill(4, &vis);
        let mut n = Vec::new();
        let mut seen = 0;
        for p in &vis.perceivers {
            let mut rng = NoiseStream::new(4, p.host_id, 1);
            for (s, v) in p.sensors.iter().enumerate() {
                rng.fill_normals(s as u32, &v.visible, &mut n);
                let got = draws.get(4, 1, p.host_id, s as u32).unwrap();
                assert_eq!(got.len(), n.len());
                for (a, b) in got.iter().zip(&n) {
                    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
                }
                seen += got.len();
            }
            assert!(draws.get(4, 1, p.host_id, p.sensors.len() as u32).is_none());
            assert!(draws.get(5, 1, p.host_id, 0).is_none());
            assert!(draws.get(4, 2, p.host_id, 0).is_none());
        }
        assert!(draws.get(4, 1, u32::MAX, 0).is_none());
        assert!(seen > 1000, "{seen} draws");
    }

    /// The optimised shard against the original implementation: same
    /// outputs (hosts, sensors, counts, track ids, truth labels, times,
    /// headers) and states and covariances equal to 1e-9 relative, for the
    /// three noise models and both measurement models, with a perceiver
    /// missing for a few ticks (its filters dropped) and `step_into`
    /// buffer reuse; and with sensors at different mounts (each sensor's
    /// own distances, shared only by sensors at the same mount).
    #[test]
    fn optimised_shard_matches_reference() {
        let fr = frames(40);
        let mounts = vec![[0.0, 0.0], [0.0, 0.0], [2.0, 0.5], [2.0, 0.5], [0.0, 0.0]];
        for (noise, mv, mount_offsets) in [
            ("none", true, vec![]),
            ("low", true, vec![]),
            ("high", true, vec![]),
            ("high", false, vec![]),
            ("high", true, mounts.clone()),
            ("low", true, mounts),
        ] {
            let cfg = SensingConfig {
                noise: noise.into(),
                measure_velocity: mv,
                mount_offsets,
                ..SensingConfig::default()
            };
            let mut a = SensingShard::new(&cfg, 3, ShardSpec::ALL).unwrap();
            let mut b = ReferenceShard::new(&cfg, 3, ShardSpec::ALL).unwrap();
            let mut out = Vec::new();
            let (mut tracks, mut worst) = (0usize, 0.0f64);
            for gt in &fr {
                let mut p = all_perceivers(gt);
                if (10..14).contains(&gt.header.tick) {
                    p.retain(|&h| h % 7 != 0);
                }
                let vis = Visibility::compute(&cfg, gt, &p).unwrap();
                a.step_into(gt, &vis, &mut out);
                let rb = b.step(gt, &vis);
                assert_eq!(out.len(), rb.len());
                assert_eq!(a.live_filters(), b.live_filters());
                for (x, y) in out.iter().zip(&rb) {
                    assert_eq!((x.host_id, x.sensor), (y.host_id, y.sensor));
                    assert_eq!(x.list.header, y.list.header);
                    assert_eq!(x.labels.header, y.labels.header);
                    assert_eq!(
                        (x.list.count, x.list.overflow, x.list.host_id, x.list.frame),
                        (y.list.count, y.list.overflow, y.list.host_id, y.list.frame)
                    );
                    let n = x.labels.count as usize;
                    assert_eq!(x.labels.count, y.labels.count);
                    assert_eq!(x.labels.truth_ids[..n], y.labels.truth_ids[..n]);
                    for (s, r) in x.list.tracks().iter().zip(y.list.tracks()) {
                        assert_eq!(
                            (s.track_id, s.sub_source, s.time_s),
                            (r.track_id, r.sub_source, r.time_s)
                        );
                        for i in 0..4 {
                            let e = (s.state[i] - r.state[i]).abs()
                                / (r.state[i].abs() + r.cov[i * 5].sqrt());
                            assert!(e <= 1e-9, "{s:?} vs {r:?}");
                            worst = worst.max(e);
                            for j in 0..4 {
                                let (u, v) = (s.cov[i * 4 + j], r.cov[i * 4 + j]);
                                let e = (u - v).abs() / (r.cov[i * 5] * r.cov[j * 5]).sqrt();
                                assert!(e <= 1e-9, "{s:?} vs {r:?}");
                                worst = worst.max(e);
                            }
                        }
                    }
                    tracks += x.list.count as usize;
                }
            }
            eprintln!(
                "noise {noise} measure_velocity {mv}: {tracks} tracks, worst relative difference {worst:.2e}"
            );
            assert!(
                tracks > 10_000,
                "the scene exercises the filters ({tracks} tracks)"
            );
        }
    }
}
