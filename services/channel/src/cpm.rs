//! CPM generation (docs/model.md §4.1): one [`CpmGenerator`] per transmitting
//! CAV packs what it perceives into an ipc-types [`Cpm`] each tick.
//!
//! - Reference position: the transmitter's GNSS fix. Object positions are
//!   carried relative to it: a host-relative track r (relative to the
//!   transmitter's *true* centre, as sensing and the CAV's own fusion
//!   produce it) is sent as r, and the receiver places it at g_tx + r
//!   (docs/model.md §5.1), so the transmitter's GNSS error moves all its objects.
//! - Content `fused`: the CAV's own fused view (one list, `sub_source` 0);
//!   `raw`: each sensor's list, `sub_source` = the list's index in `views`
//!   (sensing passes its lists in sensor order).
//! - Inclusion `all`: every object; `etsi`: ETSI TS 103 324 dynamic rules
//!   against what this generator last included of the same (sub_source,
//!   track_id) (see [`CpmGenerator::generate`]).
//! - The CPM never describes its transmitter: the sensing never sees its own
//!   vehicle, and when labels are given an object labelled as the
//!   transmitter is removed and counted in [`CpmStats::self_removed`].
//! - Overflow (`nearest-first`): when more objects qualify than the CPM
//!   holds, the nearest to the transmitter are kept and the others counted in
//!   `Cpm::overflow` and [`CpmStats::overflow`]; under `etsi` they stay
//!   pending (their memory is not updated), so they qualify again next tick.

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use ipc_types::{
    Cpm, CpmContent, FrameHeader, FusedList, MAX_TRACKS, NO_TRUTH, PositionFrame, SourceKind,
    Track, TrackList, TruthLabels,
};

use crate::config::{Content, CpmConfig, Inclusion, OverflowRule};

/// Counters of CPM generation; mergeable.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CpmStats {
    /// CPMs generated.
    pub cpms: u64,
    /// Objects offered (all tracks of all views).
    pub offered: u64,
    /// Objects included in the CPMs.
    pub included: u64,
    /// Objects left out by the `etsi` inclusion rules.
    pub excluded_by_rule: u64,
    /// Objects left out because the CPM was full (also in `Cpm::overflow`).
    pub overflow: u64,
    /// Objects removed because their label said they are the transmitter.
    pub self_removed: u64,
    /// Views skipped because they were not host-relative (their tracks are
    /// not sent; counted per track in `offered` too).
    pub rejected_views: u64,
}

impl CpmStats {
    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &CpmStats) {
        self.cpms += other.cpms;
        self.offered += other.offered;
        self.included += other.included;
        self.excluded_by_rule += other.excluded_by_rule;
        self.overflow += other.overflow;
        self.self_removed += other.self_removed;
        self.rejected_views += other.rejected_views;
    }
}

/// A host-relative [`TrackList`] of `host_id` holding `tracks` (at most
/// `MAX_TRACKS`; the rest are counted in `overflow`), header kind
/// [`SourceKind::Fusion`]: the `views` argument of
/// [`CpmGenerator::generate`] built from plain tracks.
pub fn track_list(host_id: u32, tick: u64, sim_time_s: f64, tracks: &[Track]) -> Box<TrackList> {
    let mut l: Box<TrackList> = bytemuck::zeroed_box();
    l.header = FrameHeader::new(SourceKind::Fusion, host_id, tick, sim_time_s);
    l.host_id = host_id;
    l.frame = PositionFrame::HostRelative as u32;
    let n = tracks.len().min(MAX_TRACKS);
    l.tracks[..n].copy_from_slice(&tracks[..n]);
    l.count = n as u32;
    l.overflow = (tracks.len() - n) as u32;
    l
}

/// The CPM view (content `fused`) of a CAV's own fused list: one track per
/// fused object (track id = cluster id, `sub_source` 0, time = the list's
/// simulated time), positions relative to the CAV's true centre.
///
/// `placed_at`: where the CAV's fusion placed the CAV itself, i.e. the GNSS
/// fix it used for the `absolute` frame (docs/model.md §5.1: an onboard track r
/// landed at g + r, so subtracting g gives r back). Lists in the
/// `HostRelative` or `EgoRelative` frame hold onboard tracks as measured
/// (relative to the CAV) and are copied unchanged.
pub fn fused_view(fused: &FusedList, placed_at: [f64; 2]) -> Box<TrackList> {
    let shift = if fused.frame == PositionFrame::Absolute as u32 {
        placed_at
    } else {
        [0.0, 0.0]
    };
    let t = fused.header.sim_time_s;
    let tracks: Vec<Track> = fused
        .objects()
        .iter()
        .map(|o| Track {
            track_id: o.cluster_id,
            sub_source: 0,
            state: [
                o.state[0] - shift[0],
                o.state[1] - shift[1],
                o.state[2],
                o.state[3],
            ],
            cov: o.cov,
            time_s: t,
        })
        .collect();
    let mut l = track_list(fused.host_id, fused.header.tick, t, &tracks);
    l.header.run = fused.header.run;
    l.overflow += fused.overflow;
    l
}

/// What the ETSI rules remember of an object's last inclusion.
#[derive(Debug, Clone, Copy)]
struct LastIncluded {
    /// Estimated absolute position (reference fix + relative position).
    pos: [f64; 2],
    speed: f64,
    heading: f64,
    time_s: f64,
    /// Tick the object was last offered (to forget vanished objects).
    seen_tick: u64,
}

/// One candidate object during generation: where its track is (no copy of
/// the 176-byte track until it is written into the CPM).
#[derive(Debug, Clone, Copy)]
struct Candidate {
    /// Index of its view.
    view: u32,
    /// Index of the track in that view.
    index: u32,
    label: u32,
    key: (u32, u32),
    /// Distance from the transmitter, filled only when the CPM overflows.
    range: f64,
}

impl Candidate {
    fn track<'a>(&self, views: &[&'a TrackList]) -> &'a Track {
        &views[self.view as usize].tracks()[self.index as usize]
    }
}

/// The CPM generator of one transmitter.
#[derive(Debug, Clone)]
pub struct CpmGenerator {
    cfg: CpmConfig,
    transmitter_id: u32,
    memory: HashMap<(u32, u32), LastIncluded>,
    /// Candidates of the current CPM (kept to avoid reallocation).
    cands: Vec<Candidate>,
}

impl CpmGenerator {
    /// A generator for `transmitter_id`. `cfg` should have passed
    /// [`CpmConfig::validate`]; a `max_objects` outside 1..=256 is clamped.
    pub fn new(cfg: &CpmConfig, transmitter_id: u32) -> Self {
        // The ETSI rules build every CPM through the candidates and the
        // memory: room for a full CPM from the start (the channel stage
        // makes its generators before they first transmit, so a CAV
        // coming within range allocates nothing).
        let etsi = cfg.inclusion == Inclusion::Etsi;
        let room = if etsi { 2 * MAX_TRACKS } else { 0 };
        CpmGenerator {
            cfg: cfg.clone(),
            transmitter_id,
            memory: HashMap::with_capacity(room),
            cands: Vec::with_capacity(room),
        }
    }

    /// The transmitter this generator belongs to.
    pub fn transmitter_id(&self) -> u32 {
        self.transmitter_id
    }

    /// Builds the CPM of `tick`.
    ///
    /// `views`: the CAV's own fused view (`PositionFrame::HostRelative`,
    /// relative to its true centre) for content `fused`, or its sensors'
    /// lists for `raw`. `labels`: optional evaluation side channel, aligned
    /// with `views` (empty slice = none); returned labels are aligned with
    /// the CPM's objects (`NO_TRUTH` without input labels).
    ///
    /// ETSI rules (`etsi`): an object is included if it is new (no memory of
    /// its (sub_source, track_id)), or since its last inclusion its
    /// estimated absolute position (reference fix + relative position) moved
    /// more than `etsi_position_m`, its speed changed more than
    /// `etsi_speed_mps`, its velocity heading more than `etsi_heading_deg`,
    /// or `etsi_max_interval_s` or more elapsed. Objects not offered this
    /// tick are forgotten (they are new when they come back). The rules rely
    /// on track ids that are stable from tick to tick.
    pub fn generate(
        &mut self,
        tick: u64,
        sim_time_s: f64,
        reference_fix: [f64; 2],
        views: &[&TrackList],
        labels: &[&TruthLabels],
    ) -> (Box<Cpm>, Box<TruthLabels>, CpmStats) {
        let mut cpm: Box<Cpm> = bytemuck::zeroed_box();
        let mut out_labels: Box<TruthLabels> = bytemuck::zeroed_box();
        let stats = self.generate_into(
            tick,
            sim_time_s,
            reference_fix,
            views,
            labels,
            &mut cpm,
            &mut out_labels,
        );
        (cpm, out_labels, stats)
    }

    /// [`CpmGenerator::generate`] into caller-owned buffers (reused from
    /// tick to tick by the pipeline). Objects past `count` keep stale data,
    /// which no reader looks at.
    #[allow(clippy::too_many_arguments)]
    pub fn generate_into(
        &mut self,
        tick: u64,
        sim_time_s: f64,
        reference_fix: [f64; 2],
        views: &[&TrackList],
        labels: &[&TruthLabels],
        cpm: &mut Cpm,
        out_labels: &mut TruthLabels,
    ) -> CpmStats {
        if self.cfg.inclusion == Inclusion::All {
            let cap = self.cfg.max_objects.clamp(1, MAX_TRACKS);
            let offered: usize = views
                .iter()
                .filter(|v| v.frame == PositionFrame::HostRelative as u32)
                .map(|v| v.tracks().len())
                .sum();
            if offered <= cap {
                return self.generate_all_into(
                    tick,
                    sim_time_s,
                    reference_fix,
                    views,
                    labels,
                    cpm,
                    out_labels,
                );
            }
        }
        self.generate_general_into(
            tick,
            sim_time_s,
            reference_fix,
            views,
            labels,
            cpm,
            out_labels,
        )
    }

    /// The header fields of a CPM of this generator.
    fn cpm_header(&self, tick: u64, sim_time_s: f64, reference_fix: [f64; 2], cpm: &mut Cpm) {
        cpm.header = FrameHeader::new(SourceKind::Cpm, self.transmitter_id, tick, sim_time_s);
        cpm.transmitter_id = self.transmitter_id;
        cpm.content = if self.cfg.content == Content::Raw {
            CpmContent::Raw as u32
        } else {
            CpmContent::Fused as u32
        };
        cpm.generation_time_s = sim_time_s;
        cpm.reference_position = reference_fix;
    }

    /// Every object the views offer for this CPM, in offer order: counts
    /// `offered`, views in a frame other than host-relative
    /// (`rejected_views`) and the transmitter's own reports
    /// (`self_removed`), and calls `f(view, index, track, label,
    /// sub_source)` for the rest (`sub_source`: the view index for raw
    /// content, else 0). Both generation paths take their objects from it.
    fn for_each_offered(
        &self,
        views: &[&TrackList],
        labels: &[&TruthLabels],
        stats: &mut CpmStats,
        mut f: impl FnMut(usize, usize, &Track, u32, u32),
    ) {
        let raw = self.cfg.content == Content::Raw;
        for (vi, view) in views.iter().enumerate() {
            let tracks = view.tracks();
            stats.offered += tracks.len() as u64;
            if view.frame != PositionFrame::HostRelative as u32 {
                stats.rejected_views += 1;
                continue;
            }
            let lab = labels.get(vi).map(|l| l.labels()).unwrap_or(&[]);
            let sub = if raw { vi as u32 } else { 0 };
            for (ti, t) in tracks.iter().enumerate() {
                let label = lab.get(ti).copied().unwrap_or(NO_TRUTH);
                if label == self.transmitter_id {
                    stats.self_removed += 1;
                    continue;
                }
                f(vi, ti, t, label, sub);
            }
        }
    }

    /// [`CpmGenerator::generate_into`] under the `all` rule when every
    /// offered object fits (no overflow): the objects are written straight
    /// into the CPM in offer order, as the general path would (tested
    /// equal against [`CpmGenerator::generate_general_into`]).
    #[allow(clippy::too_many_arguments)]
    fn generate_all_into(
        &mut self,
        tick: u64,
        sim_time_s: f64,
        reference_fix: [f64; 2],
        views: &[&TrackList],
        labels: &[&TruthLabels],
        cpm: &mut Cpm,
        out_labels: &mut TruthLabels,
    ) -> CpmStats {
        let mut stats = CpmStats {
            cpms: 1,
            ..Default::default()
        };
        let mut n = 0usize;
        self.for_each_offered(views, labels, &mut stats, |_, _, t, label, sub| {
            let o = &mut cpm.objects[n];
            *o = *t;
            o.sub_source = sub;
            out_labels.truth_ids[n] = label;
            n += 1;
        });
        stats.included = n as u64;
        self.cpm_header(tick, sim_time_s, reference_fix, cpm);
        cpm.count = n as u32;
        cpm.overflow = 0;
        out_labels.header = cpm.header;
        out_labels.count = cpm.count;
        stats
    }

    /// [`CpmGenerator::generate_into`] by candidates: every rule, overflow
    /// included (the path of the `etsi` rule and of full CPMs, and the
    /// reference of the direct `all` path).
    #[allow(clippy::too_many_arguments)]
    pub fn generate_general_into(
        &mut self,
        tick: u64,
        sim_time_s: f64,
        reference_fix: [f64; 2],
        views: &[&TrackList],
        labels: &[&TruthLabels],
        cpm: &mut Cpm,
        out_labels: &mut TruthLabels,
    ) -> CpmStats {
        let mut stats = CpmStats {
            cpms: 1,
            ..Default::default()
        };
        let mut cands = std::mem::take(&mut self.cands);
        cands.clear();
        // Room for every offered track, and twice that for the ETSI memory,
        // so that a busier tick than before allocates nothing.
        let offered: usize = views.iter().map(|v| v.tracks().len()).sum();
        if cands.capacity() < offered {
            cands.reserve(2 * offered);
        }
        if self.cfg.inclusion == Inclusion::Etsi
            && self.memory.capacity() < self.memory.len() + offered
        {
            self.memory.reserve(2 * offered);
        }
        self.for_each_offered(views, labels, &mut stats, |vi, ti, t, label, sub| {
            cands.push(Candidate {
                view: vi as u32,
                index: ti as u32,
                label,
                key: (sub, t.track_id),
                range: 0.0,
            });
        });

        // Inclusion rules.
        if self.cfg.inclusion == Inclusion::Etsi {
            let before = cands.len();
            cands.retain(|c| self.etsi_wants(c.key, c.track(views), reference_fix, sim_time_s));
            stats.excluded_by_rule = (before - cands.len()) as u64;
        }

        // Overflow.
        let cap = self.cfg.max_objects.clamp(1, MAX_TRACKS);
        let mut overflow = 0usize;
        if cands.len() > cap {
            match self.cfg.overflow {
                OverflowRule::NearestFirst => {
                    for c in cands.iter_mut() {
                        let st = c.track(views).state;
                        c.range = st[0].hypot(st[1]);
                    }
                    // the stable sort by range, without its buffer:
                    // ties in candidate order, which is (view, index)
                    cands.sort_unstable_by(|a, b| {
                        a.range
                            .total_cmp(&b.range)
                            .then((a.view, a.index).cmp(&(b.view, b.index)))
                    });
                }
            }
            overflow = cands.len() - cap;
            cands.truncate(cap);
        }
        stats.overflow = overflow as u64;
        stats.included = cands.len() as u64;

        // Memory for the ETSI rules: update included objects, forget the
        // ones no longer offered.
        if self.cfg.inclusion == Inclusion::Etsi {
            for c in &cands {
                let s = c.track(views).state;
                self.memory.insert(
                    c.key,
                    LastIncluded {
                        pos: [reference_fix[0] + s[0], reference_fix[1] + s[1]],
                        speed: s[2].hypot(s[3]),
                        heading: s[3].atan2(s[2]),
                        time_s: sim_time_s,
                        seen_tick: tick,
                    },
                );
            }
            // Mark offered keys as seen this tick.
            let raw = self.cfg.content == Content::Raw;
            for (vi, view) in views.iter().enumerate() {
                let sub = if raw { vi as u32 } else { 0 };
                for t in view.tracks() {
                    if let Some(m) = self.memory.get_mut(&(sub, t.track_id)) {
                        m.seen_tick = tick;
                    }
                }
            }
            self.memory.retain(|_, m| m.seen_tick == tick);
        }

        self.cpm_header(tick, sim_time_s, reference_fix, cpm);
        cpm.count = cands.len() as u32;
        cpm.overflow = overflow as u32;
        out_labels.header = cpm.header;
        out_labels.count = cpm.count;
        for (i, c) in cands.iter().enumerate() {
            cpm.objects[i] = Track {
                sub_source: c.key.0,
                ..*c.track(views)
            };
            out_labels.truth_ids[i] = c.label;
        }
        self.cands = cands;
        stats
    }

    /// Whether the ETSI dynamic rules include `c` now.
    fn etsi_wants(
        &self,
        key: (u32, u32),
        track: &Track,
        reference_fix: [f64; 2],
        now_s: f64,
    ) -> bool {
        let Some(m) = self.memory.get(&key) else {
            return true;
        };
        let s = track.state;
        let pos = [reference_fix[0] + s[0], reference_fix[1] + s[1]];
        let moved = (pos[0] - m.pos[0]).hypot(pos[1] - m.pos[1]);
        let speed = s[2].hypot(s[3]);
        let heading = s[3].atan2(s[2]);
        let mut dh = (heading - m.heading).abs() % std::f64::consts::TAU;
        if dh > std::f64::consts::PI {
            dh = std::f64::consts::TAU - dh;
        }
        // Time with a 1 us tolerance: 10 ticks of 0.1 s are 1 s.
        moved > self.cfg.etsi_position_m
            || (speed - m.speed).abs() > self.cfg.etsi_speed_mps
            || dh.to_degrees() > self.cfg.etsi_heading_deg
            || now_s - m.time_s >= self.cfg.etsi_max_interval_s - 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Validate;

    fn track(id: u32, x: f64, y: f64, vx: f64) -> Track {
        let mut cov = [0.0; 16];
        for i in 0..4 {
            cov[i * 5] = 0.1;
        }
        Track {
            track_id: id,
            sub_source: 0,
            state: [x, y, vx, 0.0],
            cov,
            time_s: 0.0,
        }
    }

    fn list(host: u32, tracks: &[Track]) -> Box<TrackList> {
        let mut l: Box<TrackList> = bytemuck::zeroed_box();
        l.header = FrameHeader::new(SourceKind::Fusion, host, 0, 0.0);
        l.host_id = host;
        l.frame = PositionFrame::HostRelative as u32;
        l.count = tracks.len() as u32;
        l.tracks[..tracks.len()].copy_from_slice(tracks);
        l
    }

    fn labels(ids: &[u32]) -> Box<TruthLabels> {
        let mut l: Box<TruthLabels> = bytemuck::zeroed_box();
        l.count = ids.len() as u32;
        l.truth_ids[..ids.len()].copy_from_slice(ids);
        l
    }

    #[test]
    fn all_rule_carries_relative_positions_and_header() {
        let mut g = CpmGenerator::new(&CpmConfig::default(), 7);
        let v = list(7, &[track(1, 10.0, 2.0, 30.0), track(2, -50.0, 0.0, 25.0)]);
        let (cpm, lab, st) = g.generate(3, 0.3, [100.0, 1.0], &[&v], &[]);
        cpm.validate().unwrap();
        assert_eq!(cpm.header.source_kind, SourceKind::Cpm as u32);
        assert_eq!(
            (cpm.header.source_id, cpm.transmitter_id, cpm.header.tick),
            (7, 7, 3)
        );
        assert_eq!(cpm.reference_position, [100.0, 1.0]);
        assert_eq!(cpm.count, 2);
        assert_eq!(cpm.objects[0].state, [10.0, 2.0, 30.0, 0.0]);
        assert_eq!(lab.labels(), &[NO_TRUTH, NO_TRUTH]);
        assert_eq!((st.offered, st.included, st.overflow), (2, 2, 0));
    }

    #[test]
    fn never_contains_transmitter() {
        let mut g = CpmGenerator::new(&CpmConfig::default(), 7);
        let v = list(7, &[track(1, 0.0, 0.0, 30.0), track(2, 20.0, 0.0, 30.0)]);
        let l = labels(&[7, 12]);
        let (cpm, lab, st) = g.generate(0, 0.0, [0.0, 0.0], &[&v], &[&l]);
        assert_eq!(cpm.count, 1);
        assert_eq!(lab.labels(), &[12]);
        assert!(lab.labels().iter().all(|&id| id != 7));
        assert_eq!(st.self_removed, 1);
    }

    #[test]
    fn etsi_excludes_unchanged_and_includes_by_rule() {
        let cfg = CpmConfig {
            inclusion: Inclusion::Etsi,
            ..Default::default()
        };
        let mut g = CpmGenerator::new(&cfg, 1);
        // Tick 0: everything is new.
        let v0 = list(
            1,
            &[
                track(1, 10.0, 0.0, 30.0),
                track(2, 20.0, 0.0, 30.0),
                track(3, 30.0, 0.0, 30.0),
                track(4, 40.0, 0.0, 30.0),
            ],
        );
        let (c0, _, s0) = g.generate(0, 0.0, [0.0, 0.0], &[&v0], &[]);
        assert_eq!((c0.count, s0.excluded_by_rule), (4, 0));
        // Tick 1 (0.1 s): object 1 unchanged (excluded), 2 moved 5 m,
        // 3 sped up by 1 m/s, 4 turned by 10 degrees.
        let mut t4 = track(4, 40.0, 0.0, 0.0);
        let a = 10f64.to_radians();
        t4.state[2] = 30.0 * a.cos();
        t4.state[3] = 30.0 * a.sin();
        let v1 = list(
            1,
            &[
                track(1, 10.0, 0.0, 30.0),
                track(2, 25.0, 0.0, 30.0),
                track(3, 30.0, 0.0, 31.0),
                t4,
            ],
        );
        let (c1, _, s1) = g.generate(1, 0.1, [0.0, 0.0], &[&v1], &[]);
        let ids: Vec<u32> = c1.objects().iter().map(|t| t.track_id).collect();
        assert_eq!(ids, vec![2, 3, 4]);
        assert_eq!(s1.excluded_by_rule, 1);
        // Small changes below every threshold: nothing sent until 1 s has
        // passed since the last inclusion of object 1 (tick 0).
        for k in 2..10u64 {
            let v = list(1, &[track(1, 10.0 + 0.1 * k as f64, 0.0, 30.2)]);
            let (c, _, _) = g.generate(k, k as f64 * 0.1, [0.0, 0.0], &[&v], &[]);
            assert_eq!(c.count, 0, "tick {k}");
        }
        let v = list(1, &[track(1, 11.0, 0.0, 30.2)]);
        let (c, _, _) = g.generate(10, 1.0, [0.0, 0.0], &[&v], &[]);
        assert_eq!(c.count, 1, "1 s since last inclusion");
        // Objects that vanished are forgotten: 2 reappears as new.
        let v = list(1, &[track(2, 25.0, 0.0, 30.0)]);
        let (c, _, _) = g.generate(11, 1.1, [0.0, 0.0], &[&v], &[]);
        assert_eq!(c.count, 1);
    }

    #[test]
    fn overflow_nearest_first_counted() {
        let cfg = CpmConfig {
            max_objects: 3,
            ..Default::default()
        };
        let mut g = CpmGenerator::new(&cfg, 1);
        let v = list(
            1,
            &[
                track(1, 100.0, 0.0, 0.0),
                track(2, -5.0, 0.0, 0.0),
                track(3, 50.0, 0.0, 0.0),
                track(4, 0.0, 20.0, 0.0),
                track(5, 150.0, 0.0, 0.0),
            ],
        );
        let (c, _, s) = g.generate(0, 0.0, [0.0, 0.0], &[&v], &[]);
        let ids: Vec<u32> = c.objects().iter().map(|t| t.track_id).collect();
        assert_eq!(ids, vec![2, 4, 3]);
        assert_eq!((c.overflow, s.overflow, s.included), (2, 2, 3));
        // At full capacity (256) too.
        let many: Vec<Track> = (0..300).map(|i| track(i, i as f64, 0.0, 0.0)).collect();
        let mut g = CpmGenerator::new(&CpmConfig::default(), 1);
        let mut big: Box<TrackList> = list(1, &many[..256]);
        let v2 = list(1, &many[256..]);
        big.header.sensor_index = 0;
        let (c, _, s) = g.generate(0, 0.0, [0.0, 0.0], &[&big, &v2], &[]);
        assert_eq!((c.count, c.overflow, s.offered), (256, 44, 300));
    }

    #[test]
    fn fused_view_undoes_absolute_placement() {
        let mut f: Box<FusedList> = bytemuck::zeroed_box();
        f.header = FrameHeader::new(SourceKind::Fusion, 5, 2, 0.2);
        f.host_id = 5;
        f.frame = PositionFrame::Absolute as u32;
        f.count = 1;
        f.objects[0].cluster_id = 9;
        f.objects[0].state = [1012.0, 3.5, 30.0, 0.0];
        f.objects[0].cov = track(0, 0.0, 0.0, 0.0).cov;
        let v = fused_view(&f, [1000.0, 1.75]);
        assert_eq!(v.frame, PositionFrame::HostRelative as u32);
        assert_eq!(v.tracks()[0].state, [12.0, 1.75, 30.0, 0.0]);
        assert_eq!(
            (v.tracks()[0].track_id, v.host_id, v.header.tick),
            (9, 5, 2)
        );
        f.frame = PositionFrame::EgoRelative as u32;
        assert_eq!(fused_view(&f, [1000.0, 1.75]).tracks()[0].state[0], 1012.0);
    }

    #[test]
    fn raw_tags_sub_source() {
        let cfg = CpmConfig {
            content: Content::Raw,
            ..Default::default()
        };
        let mut g = CpmGenerator::new(&cfg, 1);
        let a = list(1, &[track(1, 10.0, 0.0, 0.0)]);
        let b = list(1, &[track(1, 10.5, 0.0, 0.0)]);
        let (c, _, _) = g.generate(0, 0.0, [0.0, 0.0], &[&a, &b], &[]);
        assert_eq!(c.content, CpmContent::Raw as u32);
        let subs: Vec<u32> = c.objects().iter().map(|t| t.sub_source).collect();
        assert_eq!(subs, vec![0, 1]);
    }

    /// The direct `all` path writes exactly what the candidate path
    /// writes (every byte of the CPM and labels, and the counters): raw
    /// and fused content, labelled and unlabelled views, the transmitter
    /// among the labels, views in the wrong frame, and CPMs from empty to
    /// over capacity (then the general path runs for both).
    #[test]
    fn direct_all_path_equals_candidate_path() {
        use rand::Rng;
        let mut rng = v2x_common::rng::stream_rng(3, v2x_common::rng::Stream::Test, 0, 0);
        let mut direct_runs = 0;
        for case in 0..300u32 {
            let cfg = CpmConfig {
                max_objects: [256, 6, 20][case as usize % 3],
                content: if case % 2 == 0 {
                    Content::Fused
                } else {
                    Content::Raw
                },
                ..Default::default()
            };
            let nviews = 1 + (case % 5) as usize;
            let mut lists = Vec::new();
            let mut labs = Vec::new();
            for v in 0..nviews {
                let k = rng.random_range(0..12usize);
                let tracks: Vec<Track> = (0..k)
                    .map(|i| track(i as u32 * 3 + v as u32, rng.random(), rng.random(), 1.0))
                    .collect();
                let mut l = list(7, &tracks);
                if rng.random_range(0..10) == 0 {
                    l.frame = ipc_types::PositionFrame::Absolute as u32;
                }
                lists.push(l);
                let ids: Vec<u32> = (0..k).map(|_| rng.random_range(0..12u32)).collect();
                labs.push(labels(&ids));
            }
            let views: Vec<&TrackList> = lists.iter().map(|l| &**l).collect();
            let nl = rng.random_range(0..=nviews);
            let lab: Vec<&TruthLabels> = labs.iter().take(nl).map(|l| &**l).collect();
            let mut a = CpmGenerator::new(&cfg, 7);
            let mut b = CpmGenerator::new(&cfg, 7);
            let (mut ca, mut cb): (Box<Cpm>, Box<Cpm>) =
                (bytemuck::zeroed_box(), bytemuck::zeroed_box());
            let (mut la, mut lb): (Box<TruthLabels>, Box<TruthLabels>) =
                (bytemuck::zeroed_box(), bytemuck::zeroed_box());
            let sa = a.generate_into(4, 0.4, [1.0, 2.0], &views, &lab, &mut ca, &mut la);
            let sb = b.generate_general_into(4, 0.4, [1.0, 2.0], &views, &lab, &mut cb, &mut lb);
            assert_eq!(sa, sb);
            assert_eq!(bytemuck::bytes_of(&*ca), bytemuck::bytes_of(&*cb));
            assert_eq!(bytemuck::bytes_of(&*la), bytemuck::bytes_of(&*lb));
            direct_runs += (sa.overflow == 0) as u32;
        }
        assert!(direct_runs > 150, "{direct_runs}");
    }
}
