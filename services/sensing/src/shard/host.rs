//! One perceiver's step (docs/model.md §2-§3), sensor by sensor: the
//! sensor's detections in id order, their normals (shared draws or the
//! host's own stream), their distances, the merge of the live filters
//! with the detections (predict, update, start, expire) and the list
//! written. Hosts in lockstep take [`HostTick::step_lockstep`] instead.

use ipc_types::{GroundTruthFrame, MAX_TRACKS, Track, VehicleState};

use super::lockstep::uniform_view;
use super::measure::measure_at;
use super::output::{finish_output, output_buffers};
use super::state::{Arena, Distances, FrameIndex, HostState, Scratch, SensorState};
use super::{SensingShard, SensorOutput};
use crate::config::NoiseModel;
use crate::noise::{NoiseStream, TickDraws};
use crate::tracking::{CvFilter, FilterParams};
use crate::visibility::{PerceiverView, Visibility};

/// One host's tick: everything its step reads besides its own state.
pub(super) struct HostTick<'a> {
    pub(super) noise: NoiseModel,
    pub(super) prm: &'a FilterParams,
    pub(super) run_seed: u64,
    /// `sensing.coast_limit_s`.
    pub(super) limit: f64,
    pub(super) gt: &'a GroundTruthFrame,
    /// `gt` indexed by vehicle id.
    pub(super) index: &'a FrameIndex,
    /// The host's state in `gt` and what its sensors detect.
    pub(super) hv: &'a VehicleState,
    pub(super) view: &'a PerceiverView,
    pub(super) draws: Option<&'a TickDraws>,
    /// Time since the host's previous step, s.
    pub(super) dt: f64,
    /// The host velocity the prediction subtracts (docs/model.md §3: the
    /// host's own at its previous step for `relative`, zero for
    /// `ground-velocity`).
    pub(super) host_v: [f64; 2],
}

/// One sensor's detections, aligned: ids ascending, their standard
/// normals and their sensor-to-object distances (unused, and not
/// computed, with noise `none`).
struct Detections<'a> {
    ids: &'a [u32],
    normals: &'a [[f64; 4]],
    dists: &'a [f64],
}

impl SensingShard {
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
        out: Option<&mut Vec<SensorOutput>>,
    ) {
        let (Some(hv), Some(view)) = (self.index.find(gt.vehicles(), host), vis.perceiver(host))
        else {
            return;
        };
        let nsens = self.cfg.sensors as usize;
        let (t, gen_, lockstep) = (gt.header.sim_time_s, self.arena.gen_, self.lockstep);
        let st = self.hosts.get_or_insert_with(host, |free| {
            HostState::appearing(free, nsens, t, [hv.vx, hv.vy], gen_, lockstep)
        });
        let tick = HostTick {
            noise: self.noise,
            prm: &self.prm,
            run_seed: self.run_seed,
            limit: self.cfg.coast_limit_s,
            gt,
            index: &self.index,
            hv,
            view,
            draws,
            dt: t - st.prev_time_s,
            host_v: self.prm.motion.host_term(st.prev_v),
        };
        if st.lockstep && uniform_view(view, nsens) {
            tick.step_lockstep(st, &mut self.scratch, spare, out);
        } else {
            tick.step_sensors(st, &mut self.arena, &mut self.scratch, spare, out);
        }
        st.prev_time_s = t;
        st.prev_v = [hv.vx, hv.vy];
    }
}

impl<'a> HostTick<'a> {
    /// Simulated time of the tick, s.
    pub(super) fn t(&self) -> f64 {
        self.gt.header.sim_time_s
    }

    /// A filter last detected at `last_detection_s` is still alive
    /// (docs/model.md §3: undetected for at most the coast limit).
    #[inline]
    pub(super) fn alive(&self, last_detection_s: f64) -> bool {
        self.t() - last_detection_s <= self.limit + 1e-9
    }

    /// The shared draws of sensor `s`, if they are this run's and tick's
    /// and cover its `n` detections.
    pub(super) fn shared_normals(&self, s: usize, n: usize) -> Option<&'a [[f64; 4]]> {
        self.draws
            .and_then(|d| d.get(self.run_seed, self.gt.header.tick, self.hv.id, s as u32))
            .filter(|d| d.len() == n)
    }

    /// The host's noise stream of this tick, made on first use.
    pub(super) fn stream<'r>(&self, rng: &'r mut Option<NoiseStream>) -> &'r mut NoiseStream {
        rng.get_or_insert_with(|| NoiseStream::new(self.run_seed, self.hv.id, self.gt.header.tick))
    }

    /// The step of a host not in lockstep: each sensor's filters, read
    /// from the arena the host's filters are in, written to the new one.
    fn step_sensors(
        &self,
        st: &mut HostState,
        arena: &mut Arena,
        sc: &mut Scratch,
        spare: &mut Vec<SensorOutput>,
        mut out: Option<&mut Vec<SensorOutput>>,
    ) {
        let in_again = arena.prepare(st);
        let src: &[(u32, CvFilter)] = if in_again { &arena.again } else { &arena.old };
        let dst = &mut arena.new;
        let mut rng: Option<NoiseStream> = None;
        sc.dist.ids.clear();
        sc.dist.dists.clear();
        for (s, ss) in st.sensors.iter_mut().enumerate() {
            let sensor_view = self.view.sensors.get(s);
            let ids = sorted_ids(
                sensor_view.map(|v| v.visible.as_slice()).unwrap_or(&[]),
                &mut sc.visible,
            );
            let pos = sensor_view
                .map(|v| v.position)
                .unwrap_or([self.hv.x, self.hv.y]);
            let normals = self.sensor_normals(s, ids, &mut rng, &mut sc.normals);
            // Distances (docs/model.md §2: sigma at the sensor-to-object
            // distance); noise `none` needs none (its sigmas are 0 at any
            // distance).
            if self.noise != NoiseModel::None {
                self.update_distances(s, pos, ids, &mut sc.dist);
            }
            let det = Detections {
                ids,
                normals,
                dists: &sc.dist.dists,
            };
            let base = dst.len();
            self.merge(ss, &det, src, dst, &mut sc.emitted);
            if let Some(out) = out.as_deref_mut() {
                self.write_sensor(s, &dst[base..], &mut sc.emitted, spare, out);
            }
        }
    }

    /// The standard normals of sensor `s`'s detections `ids`: zeros with
    /// noise `none` (every draw would be scaled by zero, exactly), else
    /// the shared draws if they hold the sensor, else the host's own
    /// stream's (the same numbers), drawn into `buf`.
    fn sensor_normals<'b>(
        &self,
        s: usize,
        ids: &[u32],
        rng: &mut Option<NoiseStream>,
        buf: &'b mut Vec<[f64; 4]>,
    ) -> &'b [[f64; 4]]
    where
        'a: 'b,
    {
        if self.noise == NoiseModel::None {
            buf.clear();
            buf.resize(ids.len(), [0.0; 4]);
            return buf;
        }
        if let Some(n) = self.shared_normals(s, ids.len()) {
            return n;
        }
        self.stream(rng).fill_normals(s as u32, ids, buf);
        buf
    }

    /// The distances of sensor `s` at `pos` to `ids` into `dist`, unless
    /// it holds them already (an earlier sensor at the same mount with the
    /// same detections).
    fn update_distances(&self, s: usize, pos: [f64; 2], ids: &[u32], dist: &mut Distances) {
        if s > 0 && dist.pos == pos && dist.ids.as_slice() == ids {
            return;
        }
        self.index
            .distances_into(self.gt.vehicles(), ids, pos, &mut dist.dists);
        dist.ids.clear();
        dist.ids.extend_from_slice(ids);
        dist.pos = pos;
    }

    /// Merges the sensor's live filters (`ss`'s range of `src`, sorted by
    /// truth id) with its detections (sorted) into `dst`: predicts all,
    /// updates the detected ones, starts new ones, drops the expired
    /// (docs/model.md §3). `emitted` gets the updated filters (track id,
    /// position among the sensor's new filters, truth id); `ss` the new
    /// range.
    fn merge(
        &self,
        ss: &mut SensorState,
        det: &Detections<'_>,
        src: &[(u32, CvFilter)],
        dst: &mut Vec<(u32, CvFilter)>,
        emitted: &mut Vec<(u32, u32, u32)>,
    ) {
        let (t, q) = (self.t(), self.prm.q);
        let alive = |f: &CvFilter| self.alive(f.last_detection_s);
        emitted.clear();
        let base = dst.len();
        let r = ss.start as usize..(ss.start + ss.len) as usize;
        let mut old = src[r].iter().copied().peekable();
        for (k, &oid) in det.ids.iter().enumerate() {
            while let Some(&(id, mut f)) = old.peek() {
                if id >= oid {
                    break;
                }
                old.next();
                f.predict(self.dt, self.host_v, q);
                if alive(&f) {
                    dst.push((id, f));
                }
            }
            let existing = match old.peek() {
                Some(&(id, mut f)) if id == oid => {
                    old.next();
                    f.predict(self.dt, self.host_v, q);
                    Some(f)
                }
                _ => None,
            };
            let Some(ov) = self.index.find(self.gt.vehicles(), oid) else {
                if let Some(f) = existing.filter(|f| alive(f)) {
                    dst.push((oid, f));
                }
                continue;
            };
            let d = if self.noise == NoiseModel::None {
                0.0
            } else {
                det.dists[k]
            };
            let (z, sp, sv) = measure_at(self.noise, det.normals[k], d, self.hv, ov);
            match existing {
                Some(mut f) => {
                    f.update(z, sp, sv, self.prm);
                    f.last_detection_s = t;
                    // emitted: written to the list from the kept filter
                    // once the order is known
                    emitted.push((f.track_id, (dst.len() - base) as u32, oid));
                    dst.push((oid, f));
                }
                None => {
                    let id = ss.next_track_id;
                    ss.next_track_id = ss.next_track_id.wrapping_add(1);
                    let f = CvFilter::init(z, sp, sv, self.prm, t, id);
                    if alive(&f) {
                        dst.push((oid, f));
                    }
                }
            }
        }
        for (id, mut f) in old {
            f.predict(self.dt, self.host_v, q);
            if alive(&f) {
                dst.push((id, f));
            }
        }
        ss.start = base as u32;
        ss.len = (dst.len() - base) as u32;
    }

    /// Sensor `s`'s list: the `emitted` filters of `filters` (the sensor's
    /// new ones), in track id order, appended to `out`.
    fn write_sensor(
        &self,
        s: usize,
        filters: &[(u32, CvFilter)],
        emitted: &mut [(u32, u32, u32)],
        spare: &mut Vec<SensorOutput>,
        out: &mut Vec<SensorOutput>,
    ) {
        let host = self.hv.id;
        let (mut list, mut labels) = output_buffers(spare, self.gt, host, s as u32);
        // Opaque order: by sensor-local track id, never by truth id.
        emitted.sort_unstable_by_key(|e| e.0);
        let kept = emitted.len().min(MAX_TRACKS);
        for (i, &(_, fi, oid)) in emitted.iter().take(kept).enumerate() {
            let f = &filters[fi as usize].1;
            list.tracks[i] = Track {
                track_id: f.track_id,
                sub_source: 0,
                state: f.state(),
                cov: f.cov(),
                time_s: self.t(),
            };
            labels.truth_ids[i] = oid;
        }
        finish_output(out, host, s as u32, list, labels, kept, emitted.len());
    }
}

/// `ids` if strictly ascending ([`Visibility::compute`] sorts), else a
/// sorted, deduplicated copy in `buf` (hand-built views).
fn sorted_ids<'b>(ids: &'b [u32], buf: &'b mut Vec<u32>) -> &'b [u32] {
    if ids.windows(2).all(|w| w[0] < w[1]) {
        return ids;
    }
    buf.clear();
    buf.extend_from_slice(ids);
    buf.sort_unstable();
    buf.dedup();
    buf
}
