//! The straightforward implementation [`super::SensingShard`] replaced (a
//! `BTreeMap` of nalgebra 4x4 filters per sensor, binary searches in the
//! frame, one ChaCha8 refill per draw), kept as the baseline the
//! benchmark times and the tests compare against. Compiled for the tests
//! and with the `testing` feature only.

use std::collections::BTreeMap;

use ipc_types::{GroundTruthFrame, MAX_TRACKS, Track, VehicleState};

use super::output::output_buffers;
use super::{SensorOutput, ShardSpec};
use crate::config::{NoiseModel, SensingConfig};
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
        shard.check()?;
        Ok(ReferenceShard {
            noise: cfg.noise,
            prm: FilterParams::of(cfg),
            cfg: cfg.clone(),
            run_seed,
            shard,
            hosts: BTreeMap::new(),
        })
    }

    /// Number of live filters over all perceivers and sensors.
    pub fn live_filters(&self) -> usize {
        self.hosts
            .values()
            .flat_map(|h| h.sensors.iter())
            .map(|s| s.filters.len())
            .sum()
    }

    /// One tick into `out` (its buffers reused): the same contract as
    /// [`super::SensingShard::step_into`].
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
            .shard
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
                    let (z, sp, sv) = super::measure::measure_with(
                        self.noise,
                        rng.normals(s as u32, oid),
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
