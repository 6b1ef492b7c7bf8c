//! The sensing stage's per-tick step as the pipeline runs it (docs/model.md §8):
//! onboard sensing of a shard of perceivers plus each CAV's own fusion of
//! its sensors ("the CAVs' own fusion belongs to their sensing shard"), so a
//! shard outputs the ego's sensor lists and every other CAV's shared view.
//! The campaign, the in-process pipeline and the sensing process all call
//! [`SensingStage::step`].

use fusion::Fusion;
use ipc_types::{GroundTruthFrame, TrackList, TruthLabels};

use v2x_common::reuse::RefBuf;

use crate::noise::TickDraws;
use crate::{SensingConfig, SensingError, SensingShard, SensorOutput, ShardSpec, Visibility};

/// The perceivers a tick simulates: the ego and every CAV within `radius_m`
/// of it (all CAVs when `radius_m` is 0), ascending ids.
pub fn perceivers_near_ego(gt: &GroundTruthFrame, radius_m: f64) -> Vec<u32> {
    let mut ids = Vec::new();
    perceivers_near_ego_into(gt, radius_m, &mut ids);
    ids
}

/// [`perceivers_near_ego`] into `ids` (cleared first; its allocation is
/// kept across ticks).
pub fn perceivers_near_ego_into(gt: &GroundTruthFrame, radius_m: f64, ids: &mut Vec<u32>) {
    let ego = gt.vehicles().iter().find(|v| v.is_ego());
    ids.clear();
    ids.extend(
        gt.vehicles()
            .iter()
            .filter(|v| v.is_cav() || v.is_ego())
            .filter(|v| match ego {
                Some(e) if radius_m > 0.0 => (v.x - e.x).hypot(v.y - e.y) <= radius_m,
                _ => true,
            })
            .map(|v| v.id),
    );
    ids.sort_unstable();
}

/// What one CAV shares: its own fused view (content `fused`, one list) or
/// its sensors' lists (content `raw`), host-relative, with truth labels for
/// evaluation.
#[derive(Debug)]
pub struct CavView {
    /// The CAV.
    pub host_id: u32,
    /// The lists (one for `fused`, one per sensor for `raw`).
    pub lists: Vec<Box<TrackList>>,
    /// Truth labels aligned with `lists`.
    pub labels: Vec<TruthLabels>,
}

/// What a CAV's reports of one tick are needed for
/// ([`SensingStage::step_ref_reporting`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Report {
    /// Nothing: the filters advance, no list is written.
    Skip,
    /// Every track.
    All,
    /// With `fused` content, the own fusion takes only the tracks whose
    /// host-relative position lies within `radius_m` of `centre`; raw
    /// content is unchanged.
    Within {
        /// Centre of the window, host-relative, m.
        centre: [f64; 2],
        /// Radius of the window, m.
        radius_m: f64,
    },
}

/// Keeps the tracks of `list` (and their labels) whose position lies
/// within `radius_m` of `centre`, in order; a non-finite position is kept
/// (the fusion's intake decides about it).
fn retain_within(list: &mut TrackList, labels: &mut TruthLabels, centre: [f64; 2], radius_m: f64) {
    let n = list.tracks().len();
    let r2 = radius_m * radius_m;
    let mut kept = 0;
    for i in 0..n {
        let t = list.tracks[i];
        let (dx, dy) = (t.state[0] - centre[0], t.state[1] - centre[1]);
        let d2 = dx * dx + dy * dy;
        if d2 < r2 || d2.is_nan() {
            list.tracks[kept] = t;
            labels.truth_ids[kept] = labels.truth_ids[i];
            kept += 1;
        }
    }
    list.count = kept as u32;
    labels.count = kept as u32;
}

/// Output of one sensing step.
#[derive(Debug, Default)]
pub struct SensingOut {
    /// The ego's sensor lists (empty if the ego is not in this shard).
    pub ego: Vec<SensorOutput>,
    /// Every other perceiving CAV's shared view.
    pub cavs: Vec<CavView>,
}

/// Sensing of one shard, plus each CAV's own fusion.
pub struct SensingStage {
    shard: SensingShard,
    fusion: Fusion,
    members: fusion::ClusterMembers,
    raw: bool,
    /// The last output (reused by [`SensingStage::step_ref`]).
    out: SensingOut,
    /// Sensor outputs of CAVs, kept for reuse.
    buf: Vec<SensorOutput>,
    /// CAV views kept for reuse.
    pool: Vec<CavView>,
    /// The current host's sensor outputs.
    host_out: Vec<SensorOutput>,
    /// The allocations of a CAV's list and label references.
    list_refs: RefBuf<&'static TrackList>,
    label_refs: RefBuf<&'static TruthLabels>,
    /// Keep a view for every CAV of the frame ([`SensingStage::set_fleet_pool`]).
    fleet_pool: bool,
}

impl SensingStage {
    /// A stage for `shard` with the sensing and fusion configuration (the
    /// CAVs fuse their sensors with the same fusion as the ego, docs/model.md
    /// §4.1). `raw`: CPM content `raw` (share each sensor's list) instead of
    /// `fused`.
    pub fn new(
        sensing: &SensingConfig,
        fusion_cfg: &fusion::FusionConfig,
        raw: bool,
        run_seed: u64,
        shard: ShardSpec,
    ) -> Result<SensingStage, StageError> {
        Ok(SensingStage {
            shard: SensingShard::new(sensing, run_seed, shard)?,
            fusion: Fusion::new(fusion_cfg).map_err(StageError::Fusion)?,
            members: Default::default(),
            raw,
            out: SensingOut::default(),
            buf: Vec::new(),
            pool: Vec::new(),
            host_out: Vec::new(),
            list_refs: RefBuf::default(),
            label_refs: RefBuf::default(),
            fleet_pool: true,
        })
    }

    /// Whether the stage keeps one shared-view buffer (46 KiB a list) for
    /// every CAV of the shard in the frame, perceiving or not (default on:
    /// a CAV coming within the perceiver radius allocates nothing, as the
    /// stage process needs). Off, the buffers are as many as the most
    /// views of a tick so far (the campaign, whose onboard-only levels
    /// perceive with the ego alone, saves the memory). Outputs are the
    /// same either way.
    pub fn set_fleet_pool(&mut self, on: bool) {
        self.fleet_pool = on;
    }

    /// One tick on `gt` with the visibility `vis`, as an owned output.
    pub fn step(&mut self, gt: &GroundTruthFrame, vis: &Visibility) -> SensingOut {
        self.step_ref(gt, vis);
        std::mem::take(&mut self.out)
    }

    /// One tick, reusing the message buffers of the previous tick (the
    /// output lives in the stage until the next call). The campaign calls
    /// this: ~750 lists of 45 KiB a tick are then written in place instead of
    /// being allocated and zeroed.
    pub fn step_ref(&mut self, gt: &GroundTruthFrame, vis: &Visibility) -> &SensingOut {
        self.step_ref_with(gt, vis, None)
    }

    /// [`SensingStage::step_ref`] with the tick's noise draws made in
    /// advance (`TickDraws::fill` on the same `vis`), shared by the stages
    /// of the other noise levels of the run; same outputs
    /// ([`SensingShard::step_into_with`]).
    pub fn step_ref_with(
        &mut self,
        gt: &GroundTruthFrame,
        vis: &Visibility,
        draws: Option<&TickDraws>,
    ) -> &SensingOut {
        self.step_ref_reporting(gt, vis, draws, |_| Report::All)
    }

    /// [`SensingStage::step_ref_with`] where only the ego and the CAVs
    /// with a `reports(id)` other than [`Report::Skip`] produce output this
    /// tick: the others' filters advance exactly as in a full step (as in
    /// [`SensingStage::advance`]), but their lists are not written and
    /// their own fusion (memoryless, docs/model.md §5) is not run; with
    /// [`Report::Within`] a CAV's own fusion (`fused` content) takes only
    /// its tracks inside the window. The campaign uses it for CAVs whose
    /// reports, or parts of them, cannot reach a metric at this tick.
    pub fn step_ref_reporting(
        &mut self,
        gt: &GroundTruthFrame,
        vis: &Visibility,
        draws: Option<&TickDraws>,
        reports: impl Fn(u32) -> Report,
    ) -> &SensingOut {
        // Last tick's buffers go back to the pools.
        self.buf.append(&mut self.out.ego);
        self.pool.append(&mut self.out.cavs);
        self.presize(gt);
        let ego_id = gt.vehicles().iter().find(|v| v.is_ego()).map(|v| v.id);
        // Host by host: a CAV's sensor lists are fused (or copied) as soon
        // as they are computed and their buffers go straight back to
        // `buf` for the next CAV, so a handful of lists stay hot in cache
        // instead of hundreds being written and read back a tick later.
        // Same outputs as sensing every host first (hosts are independent).
        let mut sensors = std::mem::take(&mut self.host_out);
        let n = self.shard.begin_tick(gt, vis);
        for k in 0..n {
            let host_id = self.shard.tick_host(k);
            let report = if Some(host_id) == ego_id {
                Report::All
            } else {
                reports(host_id)
            };
            if let Report::Skip = report {
                self.shard
                    .step_host(gt, vis, draws, host_id, &mut self.buf, None);
                continue;
            }
            self.buf.append(&mut sensors);
            self.shard
                .step_host(gt, vis, draws, host_id, &mut self.buf, Some(&mut sensors));
            if Some(host_id) == ego_id {
                self.out.ego.append(&mut sensors);
                continue;
            }
            if sensors.is_empty() {
                continue;
            }
            if self.raw {
                // The sensors' list buffers become the view's (and the
                // view's go back to `buf`): no copy of the lists.
                let n = sensors.len();
                let mut view = match self.pool.pop() {
                    Some(v) if v.lists.len() == n && v.labels.len() == n => v,
                    _ => CavView {
                        host_id,
                        lists: (0..n).map(|_| bytemuck::zeroed_box()).collect(),
                        labels: vec![bytemuck::Zeroable::zeroed(); n],
                    },
                };
                view.host_id = host_id;
                for (s, (l, lab)) in sensors
                    .iter_mut()
                    .zip(view.lists.iter_mut().zip(view.labels.iter_mut()))
                {
                    std::mem::swap(&mut s.list, l);
                    *lab = *s.labels;
                }
                self.out.cavs.push(view);
            } else {
                if let Report::Within { centre, radius_m } = report {
                    for s in sensors.iter_mut() {
                        retain_within(&mut s.list, &mut s.labels, centre, radius_m);
                    }
                }
                let mut lists: Vec<&TrackList> = self.list_refs.take();
                let mut labels: Vec<&TruthLabels> = self.label_refs.take();
                lists.extend(sensors.iter().map(|s| &*s.list));
                labels.extend(sensors.iter().map(|s| &*s.labels));
                let mut view = match self.pool.pop() {
                    Some(v) if v.lists.len() == 1 && v.labels.len() == 1 => v,
                    _ => CavView {
                        host_id,
                        lists: vec![bytemuck::zeroed_box()],
                        labels: vec![bytemuck::Zeroable::zeroed()],
                    },
                };
                view.host_id = host_id;
                self.fusion.fuse_own_sensors_with_members(
                    host_id,
                    gt.header.tick,
                    gt.header.sim_time_s,
                    &lists,
                    &mut view.lists[0],
                    &mut self.members,
                );
                view.labels[0].header = view.lists[0].header;
                self.members.majority_labels(&labels, &mut view.labels[0]);
                self.list_refs.put(lists);
                self.label_refs.put(labels);
                self.out.cavs.push(view);
            }
        }
        self.buf.append(&mut sensors);
        self.host_out = sensors;
        &self.out
    }

    /// Sizes the output and its pools for every perceiving vehicle of the
    /// shard in `gt` (allocating only when the frame holds more than ever
    /// before), so that a CAV coming within the perceiver radius allocates
    /// nothing: one view per such CAV waits in the pool.
    fn presize(&mut self, gt: &GroundTruthFrame) {
        let spec = self.shard.spec();
        let bound = gt
            .vehicles()
            .iter()
            .filter(|v| (v.is_cav() || v.is_ego()) && spec.contains(v.id))
            .count();
        let nsens = self.shard.config().sensors as usize;
        let per_view = if self.raw { nsens } else { 1 };
        self.out.cavs.reserve(bound);
        self.out.ego.reserve(nsens);
        self.host_out.reserve(nsens);
        self.buf.reserve(3 * nsens);
        self.pool.reserve(bound);
        while self.fleet_pool && self.pool.len() < bound {
            self.pool.push(CavView {
                host_id: 0,
                lists: (0..per_view).map(|_| bytemuck::zeroed_box()).collect(),
                labels: vec![bytemuck::Zeroable::zeroed(); per_view],
            });
        }
    }

    /// A tick whose outputs nobody reads (the campaign's warm-up when the
    /// channel keeps no state between ticks): every filter advances exactly
    /// as in [`SensingStage::step_ref_with`], but no list is written and
    /// the CAVs' own fusion (memoryless, docs/model.md §5) is not run. The next
    /// step's outputs are the same as if this tick had been a full step.
    pub fn advance(&mut self, gt: &GroundTruthFrame, vis: &Visibility, draws: Option<&TickDraws>) {
        self.buf.append(&mut self.out.ego);
        self.pool.append(&mut self.out.cavs);
        let n = self.shard.begin_tick(gt, vis);
        for k in 0..n {
            let host_id = self.shard.tick_host(k);
            self.shard
                .step_host(gt, vis, draws, host_id, &mut self.buf, None);
        }
    }
}

/// Why a sensing stage could not be built.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The sensing configuration.
    #[error(transparent)]
    Sensing(#[from] SensingError),
    /// The CAVs' fusion configuration.
    #[error("CAV fusion: {0}")]
    Fusion(fusion::FusionError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::NoiseModel;

    fn same_lists(a: &TrackList, b: &TrackList) -> bool {
        a.header == b.header
            && a.count == b.count
            && a.overflow == b.overflow
            && a.tracks() == b.tracks()
    }

    /// The host-by-host stage with shared draws equals the plain
    /// composition it replaced: every host's lists from
    /// [`SensingShard::step`] first, then each CAV's own fusion on its
    /// group (fused content) or a copy of its lists (raw content), for the
    /// three noise levels, with the perceiver set changing between ticks.
    /// The own-fusion window keeps, in order, the tracks inside it and
    /// their labels, and drops the others.
    #[test]
    fn retain_within_keeps_tracks_and_labels_inside() {
        let mut list: Box<TrackList> = bytemuck::zeroed_box();
        let mut labels: Box<TruthLabels> = bytemuck::zeroed_box();
        for (k, x) in [-300.0, 10.0, 350.0, f64::NAN, 90.0]
            .into_iter()
            .enumerate()
        {
            list.tracks[k].track_id = k as u32;
            list.tracks[k].state = [x, 3.5, 30.0, 0.0];
            labels.truth_ids[k] = 100 + k as u32;
        }
        list.count = 5;
        labels.count = 5;
        // centre 100 m ahead, radius 200 m: 10 and 90 inside, NaN kept
        retain_within(&mut list, &mut labels, [100.0, 0.0], 200.0);
        let ids: Vec<u32> = list.tracks().iter().map(|t| t.track_id).collect();
        assert_eq!(ids, [1, 3, 4]);
        assert_eq!(labels.labels(), [101, 103, 104]);
    }

    #[test]
    fn host_by_host_equals_sense_all_then_fuse() {
        let wcfg = world::WorldConfig {
            record_s: 2.0,
            ..Default::default()
        };
        let fcfg = fusion::FusionConfig::default();
        let mut checked = 0usize;
        for (noise, raw) in [
            (NoiseModel::None, false),
            (NoiseModel::Low, false),
            (NoiseModel::High, false),
            (NoiseModel::High, true),
        ] {
            let mut w = world::World::new(&wcfg, 5).unwrap();
            let cfg = SensingConfig {
                noise,
                ..Default::default()
            };
            let mut shard = SensingShard::new(&cfg, 5, ShardSpec::ALL).unwrap();
            let mut fu = Fusion::new(&fcfg).unwrap();
            let mut members = fusion::ClusterMembers::default();
            let mut stage = SensingStage::new(&cfg, &fcfg, raw, 5, ShardSpec::ALL).unwrap();
            let mut draws = TickDraws::new();
            while let Some(gt) = w.next_frame() {
                let radius = if gt.header.tick % 3 == 0 {
                    400.0
                } else {
                    700.0
                };
                let ids = perceivers_near_ego(&gt, radius);
                let vis = Visibility::compute(&cfg, &gt, &ids).unwrap();
                draws.fill(5, &vis);
                let all = shard.step(&gt, &vis);
                let got = stage.step_ref_with(&gt, &vis, Some(&draws));
                let ego_id = gt.vehicles().iter().find(|v| v.is_ego()).map(|v| v.id);
                let ego: Vec<&SensorOutput> =
                    all.iter().filter(|o| Some(o.host_id) == ego_id).collect();
                assert_eq!(ego.len(), got.ego.len());
                for (x, y) in ego.iter().zip(&got.ego) {
                    assert_eq!((x.host_id, x.sensor), (y.host_id, y.sensor));
                    assert!(same_lists(&x.list, &y.list));
                    assert_eq!(x.labels.labels(), y.labels.labels());
                }
                let mut hosts: Vec<u32> = all
                    .iter()
                    .map(|o| o.host_id)
                    .filter(|&h| Some(h) != ego_id)
                    .collect();
                hosts.dedup();
                assert_eq!(hosts.len(), got.cavs.len());
                for (&h, view) in hosts.iter().zip(&got.cavs) {
                    assert_eq!(h, view.host_id);
                    let group: Vec<&SensorOutput> = all.iter().filter(|o| o.host_id == h).collect();
                    if raw {
                        assert_eq!(view.lists.len(), group.len());
                        for (o, (l, lab)) in group.iter().zip(view.lists.iter().zip(&view.labels)) {
                            assert!(same_lists(&o.list, l));
                            assert_eq!(o.labels.labels(), lab.labels());
                        }
                    } else {
                        let lists: Vec<&TrackList> = group.iter().map(|o| &*o.list).collect();
                        let labels: Vec<&TruthLabels> = group.iter().map(|o| &*o.labels).collect();
                        let mut fused: Box<TrackList> = bytemuck::zeroed_box();
                        let mut lab: Box<TruthLabels> = bytemuck::zeroed_box();
                        fu.fuse_own_sensors_with_members(
                            h,
                            gt.header.tick,
                            gt.header.sim_time_s,
                            &lists,
                            &mut fused,
                            &mut members,
                        );
                        lab.header = fused.header;
                        members.majority_labels(&labels, &mut lab);
                        assert!(same_lists(&fused, &view.lists[0]));
                        assert_eq!(lab.header, view.labels[0].header);
                        assert_eq!(lab.labels(), view.labels[0].labels());
                    }
                    checked += 1;
                }
            }
        }
        assert!(checked > 500, "{checked} CAV views checked");
    }

    /// Ticks skipped with `advance` (the warm-up) leave the filters exactly
    /// as full steps do: every later output is the same.
    #[test]
    fn advance_then_step_equals_stepping_throughout() {
        let wcfg = world::WorldConfig {
            record_s: 2.0,
            ..Default::default()
        };
        let mut w = world::World::new(&wcfg, 8).unwrap();
        let cfg = SensingConfig {
            noise: NoiseModel::High,
            ..Default::default()
        };
        let fcfg = fusion::FusionConfig::default();
        let mut a = SensingStage::new(&cfg, &fcfg, false, 8, ShardSpec::ALL).unwrap();
        let mut b = SensingStage::new(&cfg, &fcfg, false, 8, ShardSpec::ALL).unwrap();
        let (mut ticks, mut tracks) = (0, 0usize);
        while let Some(gt) = w.next_frame() {
            let ids = perceivers_near_ego(&gt, 600.0);
            let vis = Visibility::compute(&cfg, &gt, &ids).unwrap();
            let rb = b.step_ref(&gt, &vis);
            if ticks < 12 {
                a.advance(&gt, &vis, None);
            } else {
                let ra = a.step_ref(&gt, &vis);
                assert_eq!(ra.ego.len(), rb.ego.len());
                for (x, y) in ra.ego.iter().zip(&rb.ego) {
                    assert!(same_lists(&x.list, &y.list));
                    assert_eq!(x.labels.labels(), y.labels.labels());
                    tracks += x.list.count as usize;
                }
                assert_eq!(ra.cavs.len(), rb.cavs.len());
                for (x, y) in ra.cavs.iter().zip(&rb.cavs) {
                    assert_eq!(x.host_id, y.host_id);
                    assert!(same_lists(&x.lists[0], &y.lists[0]));
                    assert_eq!(x.labels[0].labels(), y.labels[0].labels());
                    tracks += x.lists[0].count as usize;
                }
            }
            ticks += 1;
        }
        assert!(
            ticks > 20 && tracks > 1000,
            "{ticks} ticks, {tracks} tracks"
        );
    }

    /// Reusing buffers gives exactly the outputs of fresh allocation.
    #[test]
    fn buffer_reuse_changes_nothing() {
        let wcfg = world::WorldConfig {
            record_s: 2.0,
            ..Default::default()
        };
        let mut w = world::World::new(&wcfg, 3).unwrap();
        let cfg = SensingConfig {
            noise: NoiseModel::High,
            ..Default::default()
        };
        let fcfg = fusion::FusionConfig::default();
        let mut fresh_shard = SensingShard::new(&cfg, 3, ShardSpec { index: 0, count: 1 }).unwrap();
        let mut reuse_shard = SensingShard::new(&cfg, 3, ShardSpec { index: 0, count: 1 }).unwrap();
        let mut a =
            SensingStage::new(&cfg, &fcfg, false, 3, ShardSpec { index: 0, count: 1 }).unwrap();
        let mut b =
            SensingStage::new(&cfg, &fcfg, false, 3, ShardSpec { index: 0, count: 1 }).unwrap();
        let mut buf = Vec::new();
        let mut ticks = 0;
        while let Some(gt) = w.next_frame() {
            let ids = perceivers_near_ego(&gt, 600.0);
            let vis = Visibility::compute(&cfg, &gt, &ids).unwrap();
            let fresh = fresh_shard.step(&gt, &vis);
            reuse_shard.step_into(&gt, &vis, &mut buf);
            assert_eq!(fresh.len(), buf.len());
            for (x, y) in fresh.iter().zip(&buf) {
                assert_eq!((x.host_id, x.sensor), (y.host_id, y.sensor));
                assert!(same_lists(&x.list, &y.list));
                assert_eq!(x.labels.labels(), y.labels.labels());
            }
            let ra = a.step_ref(&gt, &vis);
            let rb = b.step(&gt, &vis);
            assert_eq!(ra.ego.len(), rb.ego.len());
            assert!(
                ra.ego
                    .iter()
                    .zip(&rb.ego)
                    .all(|(x, y)| same_lists(&x.list, &y.list))
            );
            assert_eq!(ra.cavs.len(), rb.cavs.len());
            for (x, y) in ra.cavs.iter().zip(&rb.cavs) {
                assert_eq!(x.host_id, y.host_id);
                assert!(same_lists(&x.lists[0], &y.lists[0]));
                assert_eq!(x.labels[0].labels(), y.labels[0].labels());
            }
            ticks += 1;
        }
        assert!(ticks > 20);
    }
}
