//! The channel stage's per-tick step as the pipeline runs it (docs/model.md §8):
//! every vehicle's GNSS fix, then each CAV's CPM towards one receiver (the
//! ego) through the link model, with per-link records for evaluation.

use std::collections::BTreeMap;
use std::sync::Arc;

use ipc_types::{
    Cpm, FrameHeader, GnssFix, GnssFixes, GroundTruthFrame, LinkReport, LinkSample, MAX_VEHICLES,
    SourceKind, TrackList, TruthLabels,
};

use crate::config::{CpmConfig, GnssConfig, Inclusion};
use crate::{ChannelError, ChannelModel, CpmGenerator, GnssModel};

/// Position of vehicle `id` in `gt`.
fn find(gt: &GroundTruthFrame, id: u32) -> Option<&ipc_types::VehicleState> {
    gt.vehicles().iter().find(|v| v.id == id)
}

/// What one CAV shares this tick (its fused view, or its sensors' lists for
/// raw content), with the evaluation labels aligned with the lists.
#[derive(Debug, Clone)]
pub struct ViewRef<'a> {
    /// The CAV.
    pub host_id: u32,
    /// Its lists, host-relative.
    pub lists: Vec<&'a TrackList>,
    /// Labels aligned with `lists` (may be empty).
    pub labels: Vec<&'a TruthLabels>,
}

/// The CAV views of one tick in flat vectors, for
/// [`ChannelStage::step_views`]: unlike a `Vec<ViewRef>` (two vectors per
/// view), a `CavViews` kept from tick to tick allocates nothing once its
/// vectors have grown. Its references live for one tick; between ticks the
/// caller keeps it empty as a `CavViews<'static>` and changes the lifetime
/// with [`CavViews::recycle`] (no allocation):
///
/// ```
/// # use channel::pipeline::CavViews;
/// # use ipc_types::{TrackList, TruthLabels};
/// let mut kept: CavViews<'static> = CavViews::default();
/// for _tick in 0..3 {
///     let list: Box<TrackList> = bytemuck::zeroed_box();
///     let labels: Box<TruthLabels> = bytemuck::zeroed_box();
///     let mut views = std::mem::take(&mut kept).recycle();
///     views.push(7, [&*list], [&*labels]);
///     // stage.step_views(&gt, ego_id, &views);
///     assert_eq!(views.len(), 1);
///     kept = views.recycle();
/// }
/// ```
#[derive(Debug, Default)]
pub struct CavViews<'a> {
    /// (host id, end of its lists, end of its labels).
    views: Vec<(u32, u32, u32)>,
    lists: Vec<&'a TrackList>,
    labels: Vec<&'a TruthLabels>,
}

impl<'a> CavViews<'a> {
    /// Appends the view of CAV `host_id`: its lists and the labels aligned
    /// with them (may be empty).
    pub fn push(
        &mut self,
        host_id: u32,
        lists: impl IntoIterator<Item = &'a TrackList>,
        labels: impl IntoIterator<Item = &'a TruthLabels>,
    ) {
        self.lists.extend(lists);
        self.labels.extend(labels);
        self.views
            .push((host_id, self.lists.len() as u32, self.labels.len() as u32));
    }

    /// Number of views.
    pub fn len(&self) -> usize {
        self.views.len()
    }

    /// True if there is no view.
    pub fn is_empty(&self) -> bool {
        self.views.is_empty()
    }

    /// Removes every view (keeps the allocations).
    pub fn clear(&mut self) {
        self.views.clear();
        self.lists.clear();
        self.labels.clear();
    }

    /// View `i`: (host id, lists, labels).
    pub fn get(&self, i: usize) -> (u32, &[&'a TrackList], &[&'a TruthLabels]) {
        let (host, le, be) = self.views[i];
        let (ls, bs) = match i {
            0 => (0, 0),
            _ => (self.views[i - 1].1, self.views[i - 1].2),
        };
        (
            host,
            &self.lists[ls as usize..le as usize],
            &self.labels[bs as usize..be as usize],
        )
    }

    /// Emptied, with its allocations, for references of another lifetime.
    pub fn recycle<'b>(self) -> CavViews<'b> {
        use v2x_common::reuse::recycle;
        CavViews {
            views: self.views.into_iter().filter(|_| false).collect(),
            lists: recycle(self.lists),
            labels: recycle(self.labels),
        }
    }
}

/// The views a step reads: a slice of [`ViewRef`] or a [`CavViews`].
trait Views {
    fn count(&self) -> usize;
    fn view(&self, i: usize) -> (u32, &[&TrackList], &[&TruthLabels]);
}

impl Views for [ViewRef<'_>] {
    fn count(&self) -> usize {
        self.len()
    }
    fn view(&self, i: usize) -> (u32, &[&TrackList], &[&TruthLabels]) {
        let v = &self[i];
        (v.host_id, &v.lists, &v.labels)
    }
}

impl Views for CavViews<'_> {
    fn count(&self) -> usize {
        self.len()
    }
    fn view(&self, i: usize) -> (u32, &[&TrackList], &[&TruthLabels]) {
        self.get(i)
    }
}

/// A delivered CPM with its evaluation labels.
#[derive(Debug)]
pub struct DeliveredCpm {
    /// The CPM.
    pub cpm: Box<Cpm>,
    /// Truth ids of its objects.
    pub labels: Box<TruthLabels>,
}

/// Output of one channel step (towards one receiver, the ego).
#[derive(Debug)]
pub struct ChannelOut {
    /// Every vehicle's GNSS fix.
    pub fixes: Box<GnssFixes>,
    /// CPMs that reached the ego, by transmitter id.
    pub delivered: Vec<DeliveredCpm>,
    /// Every CPM sent towards the ego: distance and fate.
    pub links: Box<LinkReport>,
}

/// GNSS, CPM generation and delivery for one receiver.
pub struct ChannelStage {
    run_seed: u64,
    gnss: Option<GnssModel>,
    model: Arc<dyn ChannelModel>,
    cpm_cfg: CpmConfig,
    generators: BTreeMap<u32, CpmGenerator>,
    stateful_inclusion: bool,
    /// The last output (reused by [`ChannelStage::step_ref`]).
    out: Option<ChannelOut>,
    /// CPM buffers kept for reuse.
    pool: Vec<DeliveredCpm>,
    /// This tick's frame index: vehicle id -> position (dense ids only).
    index: Vec<u32>,
    /// Keep a CPM buffer for every CAV of the frame ([`ChannelStage::set_fleet_pool`]).
    fleet_pool: bool,
}

impl ChannelStage {
    /// `gnss`: the GNSS model, `None` for exact fixes; `model`: the link.
    pub fn new(
        run_seed: u64,
        gnss: Option<&GnssConfig>,
        model: Arc<dyn ChannelModel>,
        cpm_cfg: &CpmConfig,
    ) -> Result<ChannelStage, ChannelError> {
        let gnss = match gnss {
            Some(g) => Some(GnssModel::new(g, run_seed)?),
            None => None,
        };
        Ok(ChannelStage {
            run_seed,
            gnss,
            model,
            cpm_cfg: cpm_cfg.clone(),
            generators: BTreeMap::new(),
            stateful_inclusion: cpm_cfg.inclusion != Inclusion::All,
            out: None,
            pool: Vec::new(),
            index: Vec::new(),
            fleet_pool: true,
        })
    }

    /// Whether the stage keeps one CPM buffer (46 KiB) for every CAV of
    /// the frame, in range or not (default on: a CAV coming within range
    /// allocates nothing, as the stage process needs). Off, the buffers
    /// are as many as the most CPMs built in a tick so far (the campaign,
    /// which runs many channel stages and need not be allocation-free,
    /// saves the memory). Outputs are the same either way.
    pub fn set_fleet_pool(&mut self, on: bool) {
        self.fleet_pool = on;
    }

    /// True if this stage keeps no state from tick to tick (the stateless
    /// `all` inclusion rule and a memoryless GNSS model; the link draws are
    /// keyed by tick): a tick whose output nobody reads may then be skipped
    /// without changing later ticks.
    pub fn is_memoryless(&self) -> bool {
        !self.stateful_inclusion && self.gnss.as_ref().is_none_or(GnssModel::is_memoryless)
    }

    /// One tick: fixes for everyone, then the CPM of every CAV view towards
    /// the ego (`receiver`), as an owned output.
    pub fn step(&mut self, gt: &GroundTruthFrame, receiver: u32, views: &[ViewRef]) -> ChannelOut {
        self.step_ref(gt, receiver, views);
        match self.out.take() {
            Some(o) => o,
            None => ChannelOut::empty(gt),
        }
    }

    /// [`ChannelStage::step`], reusing the previous tick's CPM buffers (the
    /// output lives in the stage until the next call).
    pub fn step_ref(
        &mut self,
        gt: &GroundTruthFrame,
        receiver: u32,
        views: &[ViewRef],
    ) -> &ChannelOut {
        self.step_inner(gt, receiver, views, None)
    }

    /// [`ChannelStage::step_ref`] on views in a [`CavViews`]: the same
    /// output; with the caller's `CavViews` kept from tick to tick, no
    /// allocation once warm (the stage process calls this every tick).
    pub fn step_views(
        &mut self,
        gt: &GroundTruthFrame,
        receiver: u32,
        views: &CavViews,
    ) -> &ChannelOut {
        self.step_inner(gt, receiver, views, None)
    }

    /// [`ChannelStage::step_ref_like`] on views in a [`CavViews`].
    pub fn step_views_like(
        &mut self,
        gt: &GroundTruthFrame,
        receiver: u32,
        views: &CavViews,
        like: &ChannelStage,
    ) -> &ChannelOut {
        let lent = if self.shares_draws_with(like) {
            like.last_out()
        } else {
            None
        };
        self.step_inner(gt, receiver, views, lent)
    }

    /// True if `other` draws exactly what this stage draws on every tick:
    /// the same run seed, the same link model (the same shared instance)
    /// and the same memoryless GNSS model or none for both. Its output of a
    /// tick can then lend this stage the tick's fixes and link fates
    /// ([`ChannelStage::step_ref_like`]); the CPMs stay this stage's own
    /// (they carry its views).
    pub fn shares_draws_with(&self, other: &ChannelStage) -> bool {
        self.run_seed == other.run_seed
            && std::ptr::addr_eq(Arc::as_ptr(&self.model), Arc::as_ptr(&other.model))
            && match (&self.gnss, &other.gnss) {
                (None, None) => true,
                (Some(a), Some(b)) => a.is_memoryless() && a.config() == b.config(),
                _ => false,
            }
    }

    /// The output of the last step, if any.
    pub fn last_out(&self) -> Option<&ChannelOut> {
        self.out.as_ref()
    }

    /// [`ChannelStage::step_ref`] with this tick's GNSS fixes and link
    /// fates taken from the last output of `like`, a stage already stepped
    /// on the same frame towards the same receiver (in the campaign: the
    /// same scenario at another noise level, whose CAV views differ in
    /// content only): the same output as [`ChannelStage::step_ref`],
    /// without drawing them again. If `like` does not
    /// [`ChannelStage::shares_draws_with`] this stage, or its last output is
    /// of another tick or receiver, or has no fate for a transmitter, those
    /// are drawn here instead.
    pub fn step_ref_like(
        &mut self,
        gt: &GroundTruthFrame,
        receiver: u32,
        views: &[ViewRef],
        like: &ChannelStage,
    ) -> &ChannelOut {
        let lent = if self.shares_draws_with(like) {
            like.last_out()
        } else {
            None
        };
        self.step_inner(gt, receiver, views, lent)
    }

    fn step_inner<V: Views + ?Sized>(
        &mut self,
        gt: &GroundTruthFrame,
        receiver: u32,
        views: &V,
        like: Option<&ChannelOut>,
    ) -> &ChannelOut {
        let tick = gt.header.tick;
        let t = gt.header.sim_time_s;
        let like = like.filter(|l| l.links.header.tick == tick && l.links.receiver_id == receiver);
        let mut out = self.out.take().unwrap_or_else(|| ChannelOut::empty(gt));
        self.pool.append(&mut out.delivered);
        let cavs = self.presize(gt);
        let lent_fixes = like
            .map(|l| &*l.fixes)
            .filter(|f| f.header.tick == tick && f.header.run == gt.header.run);
        match (&mut self.gnss, lent_fixes) {
            // the same memoryless model's fixes of this frame (skipping the
            // model changes nothing later)
            (Some(_), Some(f)) => *out.fixes = *f,
            (Some(g), None) => g.fixes_into(gt, &mut out.fixes),
            (None, _) => exact_fixes_into(gt, &mut out.fixes),
        }
        // Frame index by id (first occurrence, as a linear search finds):
        // the views are looked up in the frame and in the fixes, which are
        // built in frame order.
        let vs = gt.vehicles();
        self.index.clear();
        let max = vs.iter().map(|v| v.id).max().unwrap_or(0) as usize;
        let dense = max < 4 * vs.len() + 1024;
        if dense {
            self.index.resize(max + 1, u32::MAX);
            for (i, v) in vs.iter().enumerate() {
                if self.index[v.id as usize] == u32::MAX {
                    self.index[v.id as usize] = i as u32;
                }
            }
        }
        let index = &self.index;
        let find = |id: u32| -> Option<&ipc_types::VehicleState> {
            if !dense {
                return find(gt, id);
            }
            let i = *index.get(id as usize)?;
            vs.get(i as usize)
        };
        let fixes = &out.fixes;
        let fix_of = |id: u32| -> [f64; 2] {
            let hinted = index
                .get(id as usize)
                .and_then(|&i| fixes.fixes().get(i as usize))
                .filter(|f| dense && f.vehicle_id == id);
            hinted
                .or_else(|| fixes.fixes().iter().find(|f| f.vehicle_id == id))
                .map(|f| [f.x, f.y])
                .unwrap_or([0.0, 0.0])
        };
        let links = &mut out.links;
        links.header = FrameHeader::new(SourceKind::Cpm, receiver, tick, t);
        links.receiver_id = receiver;
        links.count = 0;
        // (emptied into the pool above; its allocation is kept)
        let mut delivered = std::mem::take(&mut out.delivered);
        delivered.reserve(cavs.max(views.count()));
        let rx = find(receiver).copied();
        // `like`'s fates in the order its views were sent (the same views
        // of other content: one per CAV, in the same order).
        let lent: &[LinkSample] = like.map(|l| l.links.samples()).unwrap_or(&[]);
        let mut next = 0usize;
        for i in 0..views.count() {
            let Some(rx) = rx else { break };
            let (host_id, view_lists, view_labels) = views.view(i);
            let Some(tx) = find(host_id) else {
                continue;
            };
            if tx.id == rx.id {
                continue;
            }
            let ok = match lent.get(next) {
                Some(s) if s.transmitter_id == tx.id => {
                    next += 1;
                    s.received == 1
                }
                _ => crate::delivered(&*self.model, self.run_seed, tick, tx, &rx),
            };
            if (links.count as usize) < MAX_VEHICLES {
                let n = links.count as usize;
                links.samples[n] = LinkSample {
                    transmitter_id: tx.id,
                    received: ok as u32,
                    distance_m: crate::link_distance(tx, &rx),
                };
                links.count += 1;
            }
            // With the stateless `all` rule a lost CPM need not be built.
            if !ok && !self.stateful_inclusion {
                continue;
            }
            let generator = self
                .generators
                .entry(tx.id)
                .or_insert_with(|| CpmGenerator::new(&self.cpm_cfg, tx.id));
            let mut d = self.pool.pop().unwrap_or_else(DeliveredCpm::zeroed);
            generator.generate_into(
                tick,
                t,
                fix_of(tx.id),
                view_lists,
                view_labels,
                &mut d.cpm,
                &mut d.labels,
            );
            if ok {
                delivered.push(d);
            } else {
                self.pool.push(d);
            }
        }
        out.delivered = delivered;
        self.out.insert(out)
    }
}

impl ChannelStage {
    /// Sizes the stage for the frame `gt` (allocating only for a CAV never
    /// seen before, or a frame with more CAVs than any before): a CPM
    /// generator for every CAV of the frame, made before it first
    /// transmits (a generator's state starts with its first CPM, so making
    /// it early changes nothing), and one CPM buffer per CAV in the pool
    /// and the output, so that a CAV coming within range allocates nothing.
    /// Returns the number of CAVs (and ego) in the frame.
    fn presize(&mut self, gt: &GroundTruthFrame) -> usize {
        let mut cavs = 0;
        for v in gt.vehicles().iter().filter(|v| v.is_cav() || v.is_ego()) {
            cavs += 1;
            if !self.generators.contains_key(&v.id) {
                self.generators
                    .insert(v.id, CpmGenerator::new(&self.cpm_cfg, v.id));
            }
        }
        self.pool.reserve(cavs);
        while self.fleet_pool && self.pool.len() < cavs {
            self.pool.push(DeliveredCpm::zeroed());
        }
        cavs
    }
}

impl DeliveredCpm {
    /// Zeroed buffers.
    pub fn zeroed() -> DeliveredCpm {
        DeliveredCpm {
            cpm: bytemuck::zeroed_box(),
            labels: bytemuck::zeroed_box(),
        }
    }
}

impl ChannelOut {
    /// No CPMs, exact fixes, no links.
    pub fn empty(gt: &GroundTruthFrame) -> ChannelOut {
        ChannelOut {
            fixes: exact_fixes(gt),
            delivered: Vec::new(),
            links: bytemuck::zeroed_box(),
        }
    }
}

/// Exact fixes (GNSS error off, docs/model.md §4.2).
pub fn exact_fixes(gt: &GroundTruthFrame) -> Box<GnssFixes> {
    let mut f: Box<GnssFixes> = bytemuck::zeroed_box();
    exact_fixes_into(gt, &mut f);
    f
}

/// [`exact_fixes`] into a caller-owned buffer (reused from tick to tick;
/// entries past `count` keep stale data, which no reader looks at).
pub fn exact_fixes_into(gt: &GroundTruthFrame, f: &mut GnssFixes) {
    f.header = FrameHeader::new(SourceKind::Gnss, 0, gt.header.tick, gt.header.sim_time_s);
    for (i, v) in gt.vehicles().iter().enumerate() {
        f.fixes[i] = GnssFix {
            vehicle_id: v.id,
            _pad: 0,
            x: v.x,
            y: v.y,
            sigma: 0.0,
        };
    }
    f.count = gt.count.min(MAX_VEHICLES as u32);
}

/// The fix of `id`, if any.
pub fn fix_of(fixes: &GnssFixes, id: u32) -> Option<&GnssFix> {
    fixes.fixes().iter().find(|f| f.vehicle_id == id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GnssKind;

    /// Only the stateless inclusion rule with a memoryless GNSS model may
    /// have ticks skipped.
    #[test]
    fn memoryless_only_without_etsi_memory_or_gauss_markov() {
        let link: Arc<dyn ChannelModel> = Arc::new(crate::link::Ideal);
        let all = CpmConfig::default();
        let etsi = CpmConfig {
            inclusion: Inclusion::Etsi,
            ..CpmConfig::default()
        };
        let iid = GnssConfig::default();
        let gm = GnssConfig {
            model: GnssKind::GaussMarkov,
            ..GnssConfig::default()
        };
        let stage = |g: Option<&GnssConfig>, c: &CpmConfig| {
            ChannelStage::new(1, g, link.clone(), c)
                .unwrap()
                .is_memoryless()
        };
        assert!(stage(None, &all));
        assert!(stage(Some(&iid), &all));
        assert!(!stage(Some(&gm), &all));
        assert!(!stage(None, &etsi));
        assert!(!stage(Some(&iid), &etsi));
    }

    /// A frame of `n` vehicles 10 m apart, every other one a CAV.
    fn frame(tick: u64, n: u32) -> Box<GroundTruthFrame> {
        use bytemuck::Zeroable;
        let mut gt: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        gt.header = FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * 0.1);
        gt.header.run = 3;
        for i in 0..n {
            gt.vehicles[i as usize] = ipc_types::VehicleState {
                id: i,
                flags: if i % 2 == 0 { ipc_types::FLAG_CAV } else { 0 },
                x: 10.0 * i as f64 + tick as f64,
                y: 1.75,
                vx: 10.0,
                length: 4.5,
                width: 1.8,
                ..ipc_types::VehicleState::zeroed()
            };
        }
        gt.count = n;
        gt
    }

    /// A host-relative list of `k` tracks, distinct per `salt`.
    fn view_list(host: u32, k: usize, salt: f64) -> Box<TrackList> {
        let mut l: Box<TrackList> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::Fusion, host, 0, 0.0);
        l.host_id = host;
        l.frame = ipc_types::PositionFrame::HostRelative as u32;
        for i in 0..k {
            l.tracks[i].track_id = i as u32;
            l.tracks[i].state = [i as f64 + salt, salt, 10.0, 0.0];
            l.tracks[i].cov[0] = 0.1;
        }
        l.count = k as u32;
        l
    }

    /// Fixes and link fates lent by a stage that draws the same (another
    /// noise level's views: same hosts, other content) give exactly the
    /// output of drawing them, tick after tick (lossy link, noisy and exact
    /// GNSS); a stage that draws otherwise (another link instance, another
    /// GNSS) or a stale output (the lender not stepped this tick) lends
    /// nothing, and the output is still the stage's own.
    #[test]
    fn lent_draws_equal_own_draws() {
        let lossy: Arc<dyn ChannelModel> = Arc::new(crate::link::FixedPdr { pdr: 0.5 });
        let other: Arc<dyn ChannelModel> = Arc::new(crate::link::FixedPdr { pdr: 0.5 });
        let cpm = CpmConfig::default();
        let noisy = GnssConfig::default();
        let mut lost = 0;
        for gnss in [Some(&noisy), None] {
            let new = |m: &Arc<dyn ChannelModel>, g: Option<&GnssConfig>| {
                ChannelStage::new(9, g, m.clone(), &cpm).unwrap()
            };
            let mut lender = new(&lossy, gnss);
            let mut own = new(&lossy, gnss);
            let mut borrower = new(&lossy, gnss);
            let mut foreign = new(&other, gnss);
            let mut with_foreign = new(&lossy, gnss);
            assert!(borrower.shares_draws_with(&lender));
            assert!(!borrower.shares_draws_with(&foreign));
            for tick in 0..12u64 {
                let gt = frame(tick, 40);
                let hosts: Vec<u32> = (0..40).filter(|i| i % 2 == 0).collect();
                let a: Vec<Box<TrackList>> = hosts.iter().map(|&h| view_list(h, 3, 0.0)).collect();
                let b: Vec<Box<TrackList>> = hosts.iter().map(|&h| view_list(h, 5, 0.5)).collect();
                let va: Vec<ViewRef> = hosts
                    .iter()
                    .zip(&a)
                    .map(|(&h, l)| ViewRef {
                        host_id: h,
                        lists: vec![&**l],
                        labels: vec![],
                    })
                    .collect();
                let vb: Vec<ViewRef> = hosts
                    .iter()
                    .zip(&b)
                    .map(|(&h, l)| ViewRef {
                        host_id: h,
                        lists: vec![&**l],
                        labels: vec![],
                    })
                    .collect();
                // the lender steps every tick but the 5th (then its output is stale)
                if tick != 5 {
                    lender.step_ref(&gt, 0, &va);
                }
                foreign.step_ref(&gt, 0, &va);
                let want = own.step_ref(&gt, 0, &vb);
                let got = borrower.step_ref_like(&gt, 0, &vb, &lender);
                let got2 = with_foreign.step_ref_like(&gt, 0, &vb, &foreign);
                for g in [got, got2] {
                    assert_eq!(
                        bytemuck::bytes_of(&*g.fixes),
                        bytemuck::bytes_of(&*want.fixes)
                    );
                    assert_eq!(
                        bytemuck::bytes_of(&*g.links),
                        bytemuck::bytes_of(&*want.links)
                    );
                    assert_eq!(g.delivered.len(), want.delivered.len());
                    for (x, y) in g.delivered.iter().zip(&want.delivered) {
                        assert_eq!(bytemuck::bytes_of(&*x.cpm), bytemuck::bytes_of(&*y.cpm));
                        assert_eq!(x.cpm.count, 5);
                    }
                }
                lost += want.links.count as usize - want.delivered.len();
            }
        }
        assert!(lost > 20, "the link loses packets ({lost})");
    }
}
