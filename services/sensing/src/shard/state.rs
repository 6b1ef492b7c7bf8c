//! The shard's bookkeeping: per-host filter state ([`HostState`], kept in
//! a sorted [`HostMap`]), the filter arenas of two generations ([`Arena`])
//! and the per-tick working buffers ([`Scratch`]).

use ipc_types::VehicleState;

use crate::tracking::{CvFilter, GroupFilter};

#[derive(Debug, Clone, Default)]
pub(super) struct SensorState {
    pub(super) next_track_id: u32,
    /// Live filters by truth id, ascending (internal association is ideal,
    /// docs/model.md §3): `start..start + len` of the host's generation's arena.
    pub(super) start: u32,
    pub(super) len: u32,
}

#[derive(Debug, Clone)]
pub(super) struct HostState {
    /// Simulated time and host velocity of the previous step.
    pub(super) prev_time_s: f64,
    pub(super) prev_v: [f64; 2],
    /// The generation whose arena holds this host's filters.
    pub(super) gen_: u64,
    pub(super) sensors: Vec<SensorState>,
    /// Lockstep: every sensor has seen the same detections from the same
    /// position since the host appeared (one mount, the default), so the
    /// sensors' filters of one object share their covariance, gain, track
    /// id and times; they are kept once in `groups` (ascending truth id)
    /// with the member states in `states` (`members` per group, sensor
    /// order), not in the arena. The first tick that breaks this expands
    /// them into per-sensor filters for good.
    pub(super) lockstep: bool,
    pub(super) groups: Vec<(u32, GroupFilter)>,
    pub(super) states: Vec<[f64; 4]>,
}

/// The perceivers' states by host id, ascending: a sorted vector (a tick
/// visits its hosts in that order) whose removed states are kept in `free`
/// and reused, with their vectors, by the hosts that appear later, so that
/// hosts coming and going allocate nothing once warm.
#[derive(Debug, Clone, Default)]
pub(super) struct HostMap {
    pub(super) entries: Vec<(u32, HostState)>,
    pub(super) free: Vec<HostState>,
}

impl HostMap {
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.entries.len()
    }

    pub(super) fn values(&self) -> impl Iterator<Item = &HostState> {
        self.entries.iter().map(|e| &e.1)
    }

    pub(super) fn values_mut(&mut self) -> impl Iterator<Item = &mut HostState> {
        self.entries.iter_mut().map(|e| &mut e.1)
    }

    /// Keeps the hosts in `keep` (ascending); the others go to `free`.
    pub(super) fn retain_sorted(&mut self, keep: &[u32]) {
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
    pub(super) fn reserve(&mut self, bound: usize, fresh: impl Fn() -> HostState) {
        self.entries.reserve(bound);
        self.free.reserve(bound);
        while self.entries.len() + self.free.len() < bound {
            self.free.push(fresh());
        }
    }

    /// The state of `host`, made by `init` (from a free state, if any)
    /// when it has none.
    pub(super) fn get_or_insert_with(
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
pub(super) struct Arena {
    /// This generation (incremented by [`super::SensingShard::begin_tick`]).
    pub(super) gen_: u64,
    pub(super) old: Vec<(u32, CvFilter)>,
    pub(super) new: Vec<(u32, CvFilter)>,
    /// A host stepped twice in one generation: its filters, copied.
    pub(super) again: Vec<(u32, CvFilter)>,
}

impl Arena {
    /// Starts a generation: last tick's arena is read, a fresh one
    /// written. A kept host not stepped last tick has its filters in the
    /// old arena: they are carried over first, so every host's filters sit
    /// in the arena read this tick.
    pub(super) fn next_generation(&mut self, hosts: &mut HostMap) {
        for st in hosts.values_mut() {
            if !st.lockstep && st.gen_ + 1 == self.gen_ {
                for ss in &mut st.sensors {
                    let r = ss.start as usize..(ss.start + ss.len) as usize;
                    ss.start = self.new.len() as u32;
                    self.new.extend_from_slice(&self.old[r]);
                }
                st.gen_ = self.gen_;
            }
        }
        std::mem::swap(&mut self.old, &mut self.new);
        self.new.clear();
        // headroom: the fleet's filter count grows without reallocation
        self.new.reserve(2 * self.old.len());
        self.gen_ += 1;
    }

    /// Makes `st`'s filters readable for its step in this generation:
    /// they stay in `old`, or (stepped again in this generation, or
    /// leaving lockstep now) are copied into `again`, for which this
    /// returns true. The ranges of `st.sensors` then index that vector;
    /// `st` is marked stepped in this generation.
    pub(super) fn prepare(&mut self, st: &mut HostState) -> bool {
        let expanded = st.lockstep;
        if expanded {
            let members = st.states.len() / st.groups.len().max(1);
            self.again.clear();
            for (s, ss) in st.sensors.iter_mut().enumerate() {
                ss.start = self.again.len() as u32;
                ss.len = st.groups.len() as u32;
                let m = s.min(members.max(1) - 1);
                for (g, &(id, f)) in st.groups.iter().enumerate() {
                    self.again.push((id, f.member(st.states[g * members + m])));
                }
            }
            st.groups.clear();
            st.states.clear();
            st.lockstep = false;
        }
        let twice = !expanded && st.gen_ == self.gen_;
        if twice {
            self.again.clear();
            for ss in &st.sensors {
                let r = ss.start as usize..(ss.start + ss.len) as usize;
                self.again.extend_from_slice(&self.new[r]);
            }
            let mut at = 0u32;
            for ss in &mut st.sensors {
                ss.start = at;
                at += ss.len;
            }
        }
        st.gen_ = self.gen_;
        twice || expanded
    }
}

impl HostState {
    /// The state of a host appearing at time `t` with velocity `v`, in the
    /// vectors of `free` (a state of a host gone) when there is one.
    pub(super) fn appearing(
        free: Option<HostState>,
        nsens: usize,
        t: f64,
        v: [f64; 2],
        gen_: u64,
        lockstep: bool,
    ) -> HostState {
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
            prev_v: v,
            gen_: gen_.wrapping_sub(1),
            sensors,
            lockstep,
            groups,
            states,
        }
    }
}

/// The frame of a tick indexed by vehicle id.
#[derive(Debug, Clone, Default)]
pub(super) struct FrameIndex {
    /// Vehicle id -> position in `gt.vehicles()` (dense).
    dense: Vec<u32>,
    /// Fallback for sparse ids: (id, position), sorted.
    sparse: Vec<(u32, u32)>,
}

/// Sensor-to-object distances of the last sensor measured, aligned with
/// its visible ids; sensors at the same mount with the same detections
/// (the default: every sensor at the centre) reuse them.
#[derive(Debug, Clone, Default)]
pub(super) struct Distances {
    pub(super) dists: Vec<f64>,
    pub(super) ids: Vec<u32>,
    pub(super) pos: [f64; 2],
}

/// Per-tick working buffers, kept to avoid reallocation (no state).
#[derive(Debug, Clone, Default)]
pub(super) struct Scratch {
    /// Tracks output this tick: (track id, index of its filter in the
    /// new filter list, truth id).
    pub(super) emitted: Vec<(u32, u32, u32)>,
    pub(super) normals: Vec<[f64; 4]>,
    pub(super) visible: Vec<u32>,
    pub(super) dist: Distances,
    /// This tick's perceivers ([`super::SensingShard::begin_tick`]).
    pub(super) hosts: Vec<u32>,
    /// Lockstep hosts: the groups and states being written (see
    /// `Lockstep::step`), the normals of every member (member-major) and
    /// one object's measurements.
    pub(super) new_groups: Vec<(u32, GroupFilter)>,
    pub(super) new_states: Vec<[f64; 4]>,
    pub(super) member_normals: Vec<[f64; 4]>,
    pub(super) z: Vec<[f64; 4]>,
}

const NO_INDEX: u32 = u32::MAX;

/// Filters (objects) a new host's lockstep buffers have room for.
pub(super) const HOST_GROUPS: usize = 64;

impl FrameIndex {
    /// Indexes `vs` by id: a dense table when ids are small (the world and
    /// SUMO numbering), else a sorted list.
    pub(super) fn index(&mut self, vs: &[VehicleState]) {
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

    /// The vehicle `id` of the indexed frame `vs`.
    #[inline]
    pub(super) fn find<'a>(&self, vs: &'a [VehicleState], id: u32) -> Option<&'a VehicleState> {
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

    /// Distance from `pos` to each of `ids` in the indexed frame `vs`
    /// (NaN for an id not in it), into `out`.
    #[inline]
    pub(super) fn distances_into(
        &self,
        vs: &[VehicleState],
        ids: &[u32],
        pos: [f64; 2],
        out: &mut Vec<f64>,
    ) {
        out.clear();
        out.extend(ids.iter().map(|&oid| match self.find(vs, oid) {
            Some(ov) => (ov.x - pos[0]).hypot(ov.y - pos[1]),
            None => f64::NAN,
        }));
    }
}
