//! The step of a host in lockstep (see `HostState::lockstep`): the
//! per-sensor step's arithmetic, with each object's covariance and gain
//! computed once for all sensors ([`GroupFilter`]), and with noise `none`
//! (every sensor measures the truth, so every state is the same) one state
//! for all. Outputs are bit-identical to per-sensor filters (tested).

use ipc_types::{MAX_TRACKS, Track};

use super::SensorOutput;
use super::host::HostTick;
use super::measure::measure_z;
use super::output::{finish_output, output_buffers};
use super::state::{HostState, Scratch};
use crate::config::NoiseModel;
use crate::noise::NoiseStream;
use crate::tracking::GroupFilter;
use crate::visibility::PerceiverView;

/// True if the first `nsens` sensors of `view` see the same (strictly
/// ascending) ids from the same position: a lockstep host stays in
/// lockstep.
pub(super) fn uniform_view(view: &PerceiverView, nsens: usize) -> bool {
    let Some(first) = view.sensors.first() else {
        return false;
    };
    view.sensors.len() >= nsens
        && first.visible.windows(2).all(|w| w[0] < w[1])
        && view.sensors[1..nsens]
            .iter()
            .all(|v| v.position == first.position && v.visible == first.visible)
}

impl HostTick<'_> {
    /// The step of a host in lockstep (its view is uniform): the groups
    /// advance, and with `out` every sensor's list is written.
    pub(super) fn step_lockstep(
        &self,
        st: &mut HostState,
        sc: &mut Scratch,
        spare: &mut Vec<SensorOutput>,
        out: Option<&mut Vec<SensorOutput>>,
    ) {
        let nsens = st.sensors.len();
        let members = if self.noise == NoiseModel::None {
            1
        } else {
            nsens
        };
        self.member_normals(nsens, sc);
        // The per-sensor path caches distances by (position, ids): this
        // path computed them for other ids, so that cache is void.
        sc.dist.ids.clear();
        self.merge_groups(st, members, sc);
        if let Some(out) = out {
            self.write_lockstep(st, members, sc, spare, out);
        }
    }

    /// The normals of every member, member-major, into
    /// `sc.member_normals` (the shared draws if they hold the sensor, else
    /// the sensor's own, the same numbers; zeros for noise `none`), and
    /// the detections' distances into `sc.dist.dists`.
    fn member_normals(&self, nsens: usize, sc: &mut Scratch) {
        let visible: &[u32] = &self.view.sensors[0].visible;
        let n = visible.len();
        sc.member_normals.clear();
        if self.noise == NoiseModel::None {
            sc.member_normals.resize(n, [0.0; 4]);
            return;
        }
        let mut rng: Option<NoiseStream> = None;
        for s in 0..nsens {
            match self.shared_normals(s, n) {
                Some(d) => sc.member_normals.extend_from_slice(d),
                None => {
                    self.stream(&mut rng)
                        .fill_normals(s as u32, visible, &mut sc.normals);
                    sc.member_normals.extend_from_slice(&sc.normals);
                }
            }
        }
        self.index.distances_into(
            self.gt.vehicles(),
            visible,
            self.view.sensors[0].position,
            &mut sc.dist.dists,
        );
    }

    /// Merges the host's groups (sorted by truth id) with the detections
    /// (sorted): predicts all, updates the detected ones with every
    /// member's measurement, starts new ones, drops the expired
    /// (docs/model.md §3). `sc.emitted` gets the updated groups (track id,
    /// position among the new groups, truth id).
    fn merge_groups(&self, st: &mut HostState, members: usize, sc: &mut Scratch) {
        let vs = self.gt.vehicles();
        let t = self.t();
        let visible: &[u32] = &self.view.sensors[0].visible;
        let n = visible.len();
        let (dt, prev_v, q) = (self.dt, self.host_v, self.prm.q);
        let alive = |f: &GroupFilter| self.alive(f.last_detection_s);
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
            let Some(ov) = self.index.find(vs, oid) else {
                if let Some(j) = existing {
                    carry(j, &mut old_x, &mut new_g, &mut new_x);
                }
                continue;
            };
            let d = if self.noise == NoiseModel::None {
                0.0
            } else {
                sc.dist.dists[k]
            };
            let (sp, sv) = self.noise.sigmas(d);
            sc.z.clear();
            for m in 0..members {
                sc.z.push(measure_z(sp, sv, sc.member_normals[m * n + k], self.hv, ov));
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
    }

    /// Every sensor's list from the `sc.emitted` groups, in track id
    /// order, appended to `out` (with noise `none`, one state for all:
    /// every sensor's list is the first one's).
    fn write_lockstep(
        &self,
        st: &HostState,
        members: usize,
        sc: &mut Scratch,
        spare: &mut Vec<SensorOutput>,
        out: &mut Vec<SensorOutput>,
    ) {
        let host = self.hv.id;
        // Opaque order: by sensor-local track id, never by truth id.
        sc.emitted.sort_unstable_by_key(|e| e.0);
        let kept = sc.emitted.len().min(MAX_TRACKS);
        let first = out.len();
        for s in 0..st.sensors.len() {
            let (mut list, mut labels) = output_buffers(spare, self.gt, host, s as u32);
            if s >= members {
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
                        time_s: self.t(),
                    };
                    labels.truth_ids[i] = oid;
                }
            }
            finish_output(out, host, s as u32, list, labels, kept, sc.emitted.len());
        }
    }
}
