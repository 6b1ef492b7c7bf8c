//! Association driving: the association items of the canonical track list,
//! the associator (or, for an own fusion, the shortcuts that give the plain
//! greedy's answer without running it: identical lists, aligned lists), the
//! clusters by first occurrence, and the fusion of each cluster
//! (docs/model.md §5.2-§5.3) into `Fusion::out`.

use ipc_types::{PositionFrame, SourceKind, Track, TrackList};

use super::intake::Placement;
use super::{Fusion, InputRef, Item, OutCluster};
use crate::config::GateKind;
use crate::fuser::{FuseInput, Fuser};
use crate::gate::{AssocItem, TrackClass};
use crate::linalg::{self, M4, V4};

/// The fuser's answer for `members`, symmetrised and checked (finite,
/// positive definite), or `None` for the caller's fallback. When the fused
/// covariance is the first member's own bit for bit (a cluster of one
/// covariance, `Ci::uniform_optimum`) and that one passed the intake's PD
/// check exactly symmetric (`Item::pd_ok`), the checks' answers are known:
/// symmetrising a symmetric finite matrix returns it unchanged (0.5 (v + v)
/// = v), and `is_pd` of the same matrix is the same; only the state is
/// checked.
fn checked_fuse(
    fuser: &mut dyn Fuser,
    fis: &[FuseInput],
    items: &[Item],
    members: &[u32],
) -> Option<(V4, M4)> {
    let (x, p) = fuser.fuse_members(fis, members)?;
    let m0 = members[0] as usize;
    if items[m0].pd_ok && bytemuck::bytes_of(&p) == bytemuck::bytes_of(&fis[m0].cov) {
        return linalg::all_finite(&x).then_some((x, p));
    }
    let p = linalg::symmetrise(&p);
    (linalg::all_finite(&x) && linalg::all_finite(&p) && linalg::is_pd(&p)).then_some((x, p))
}

/// A hypothesised cluster of [`Fusion::aligned_labels`]: its members'
/// largest pair cost (squared distance) and bounding box.
#[derive(Debug, Clone, Copy)]
pub(super) struct AlignedBox {
    diam2: f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    cluster: u32,
}

impl Fusion {
    /// Canonical order, association, fusion; fills `self.out`.
    pub(super) fn run(&mut self) {
        self.canonical_order();
        self.fill_assoc_items();
        let aligned = self.aligned.take().and_then(|per| self.aligned_labels(per));
        let n_clusters = match aligned {
            Some(n) => {
                self.aligned_calls += 1;
                n
            }
            None => self
                .associator
                .associate(&self.assoc_items, &self.ctx, &mut self.labels),
        };
        self.group_clusters(n_clusters);
        self.fuse_clusters();
    }

    /// The association item of every track, in canonical order.
    fn fill_assoc_items(&mut self) {
        self.assoc_items.clear();
        let (floor, cam_vv) = (self.cfg.covariance_floor, self.cfg.cam_velocity_variance);
        for &(key, i) in &self.canon {
            let (it, fi) = (&self.items[i as usize], &self.fis[i as usize]);
            self.assoc_items.push(AssocItem {
                pos: [fi.state[0], fi.state[1]],
                pos_cov: [fi.cov[0], fi.cov[1], fi.cov[5]],
                source: (key >> 32) as u32,
                class: it.class,
                vel: [fi.state[2], fi.state[3]],
                // The ego track enters the 4-D gate with the covariance
                // floor on its position (the gate's GNSS term covers its
                // fix) and an uninformative velocity, as a CAM track's:
                // the pipeline's stages do not pass the ego's velocity
                // (`EgoInput::ego_velocity` is 0 there).
                cov: if it.class == TrackClass::Ego {
                    linalg::diag([floor, floor, cam_vv, cam_vv])
                } else {
                    fi.cov
                },
                reference: it.reference,
            });
        }
    }

    /// Clusters relabelled by first occurrence in canonical order, their
    /// members (track indices) grouped by a counting sort into
    /// `cl_offsets` / `cl_members`.
    fn group_clusters(&mut self, n_clusters: usize) {
        // Relabel by first occurrence in canonical order; counting sort.
        self.remap.clear();
        self.remap.resize(n_clusters, u32::MAX);
        let mut next = 0u32;
        for l in self.labels.iter_mut() {
            let r = &mut self.remap[*l as usize];
            if *r == u32::MAX {
                *r = next;
                next += 1;
            }
            *l = *r;
        }
        let nc = next as usize;
        self.cl_offsets.clear();
        self.cl_offsets.resize(nc + 1, 0);
        for &l in &self.labels {
            self.cl_offsets[l as usize + 1] += 1;
        }
        for k in 0..nc {
            self.cl_offsets[k + 1] += self.cl_offsets[k];
        }
        self.cl_members.clear();
        self.cl_members.resize(self.labels.len(), 0);
        self.fill.clear();
        self.fill.extend_from_slice(&self.cl_offsets[..nc]);
        for (c, &l) in self.labels.iter().enumerate() {
            self.cl_members[self.fill[l as usize] as usize] = self.canon[c].1;
            self.fill[l as usize] += 1;
        }
        self.counters.clusters = nc as u32;
    }

    /// Each cluster's fused state and covariance into `self.out`; the
    /// cluster of the ego track is dropped (self-report removal, counted
    /// when it held other tracks), a fusion that breaks down falls back to
    /// the member with the smallest position trace (counted).
    fn fuse_clusters(&mut self) {
        if self.fuser.uses_references() {
            self.refs.clear();
            self.refs.extend(self.items.iter().map(|it| it.reference));
            self.fuser
                .set_references(&self.refs, self.ctx.gate.m4.gnss_var);
        }
        self.out.clear();
        let nc = self.counters.clusters as usize;
        for k in 0..nc {
            let (s, e) = (self.cl_offsets[k] as usize, self.cl_offsets[k + 1] as usize);
            let members = &self.cl_members[s..e];
            if members
                .iter()
                .any(|&i| self.items[i as usize].class == TrackClass::Ego)
            {
                if members.len() > 1 {
                    self.counters.self_reports_removed += 1;
                }
                continue;
            }
            let (state, cov) = if members.len() == 1 {
                let fi = &self.fis[members[0] as usize];
                (fi.state, fi.cov)
            } else {
                let fused = checked_fuse(&mut *self.fuser, &self.fis, &self.items, members);
                match fused {
                    Some(v) => v,
                    None => {
                        self.reasons.fuse_fallbacks += 1;
                        let fis = &self.fis;
                        let best = members
                            .iter()
                            .map(|&i| fis[i as usize])
                            .min_by(|a, b| {
                                linalg::trace_pos(&a.cov).total_cmp(&linalg::trace_pos(&b.cov))
                            })
                            .unwrap_or(fis[members[0] as usize]);
                        (best.state, best.cov)
                    }
                }
            };
            self.out.push(OutCluster {
                state,
                cov,
                start: s as u32,
                len: (e - s) as u32,
            });
        }
    }
    /// The greedy association of an own fusion whose lists are aligned
    /// (every list holds `per` accepted tracks, one source each): the
    /// hypothesis "the tracks at position k of every list form one
    /// cluster" checked against the greedy's rule (docs/model.md §5.2), in
    /// `self.labels` (per canonical track, its list position) with the
    /// cluster count, or `None` when the check fails (then the associator
    /// runs as usual). The sensors of one vehicle see the same objects and
    /// start their filters together (docs/model.md §2-§3), so their lists hold
    /// one object at one position; with small noise the copies are far
    /// closer to each other than to any other object's.
    ///
    /// Why the answer is the greedy's exactly, when the check passes:
    /// 1. every pair of a hypothesised cluster passes the gate, and its
    ///    tracks come from distinct sources (one per list) with no ego
    ///    track, so visiting its pairs always joins or merges: once all of
    ///    them are visited it is one cluster holding every source;
    /// 2. every pair of tracks from different sources and different
    ///    hypothesised clusters A, B costs strictly more than every pair
    ///    inside A and inside B, so it is visited after both are complete
    ///    (by induction over such pairs in visiting order: the earlier ones
    ///    changed nothing), and then it is skipped, since A and B share
    ///    every source.
    ///
    /// So the greedy's clusters are the hypothesised ones, and the labels
    /// are relabelled by first occurrence like the associator's.
    pub(super) fn aligned_labels(&mut self, per: usize) -> Option<usize> {
        let nl = self.src_keys.len();
        if per == 0 || nl < 2 || self.canon.len() != per * nl {
            return None;
        }
        let slot = &mut self.aligned_slot;
        slot.clear();
        slot.resize(per * nl, u32::MAX);
        for (c, &(key, i)) in self.canon.iter().enumerate() {
            let (r, h) = (
                (key >> 32) as usize,
                self.items[i as usize].input.index as usize,
            );
            if r >= nl || h >= per || self.items[i as usize].class != TrackClass::Onboard {
                return None;
            }
            let s = &mut slot[h * nl + r];
            if *s != u32::MAX {
                return None; // two lists share a source rank
            }
            *s = c as u32;
        }
        let g2 = self.ctx.gate.limit();
        let pts = &self.assoc_items;
        // Gate::cost's Euclidean arm (the sweep's cost), term for term.
        let cost = |a: u32, b: u32| {
            let (p, q) = (pts[a as usize].pos, pts[b as usize].pos);
            let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
            dx * dx + dy * dy
        };
        let boxes = &mut self.aligned_box;
        boxes.clear();
        let mut max_diam2 = 0.0f64;
        for h in 0..per {
            let m = &slot[h * nl..(h + 1) * nl];
            let mut b = AlignedBox {
                diam2: 0.0,
                x0: f64::INFINITY,
                x1: f64::NEG_INFINITY,
                y0: f64::INFINITY,
                y1: f64::NEG_INFINITY,
                cluster: h as u32,
            };
            for (k, &a) in m.iter().enumerate() {
                let p = pts[a as usize].pos;
                b.x0 = b.x0.min(p[0]);
                b.x1 = b.x1.max(p[0]);
                b.y0 = b.y0.min(p[1]);
                b.y1 = b.y1.max(p[1]);
                for &o in &m[k + 1..] {
                    let d2 = cost(a, o);
                    // strictly inside the gate (NaN fails too)
                    if d2.partial_cmp(&g2) != Some(std::cmp::Ordering::Less) {
                        return None;
                    }
                    b.diam2 = b.diam2.max(d2);
                }
            }
            max_diam2 = max_diam2.max(b.diam2);
            boxes.push(b);
        }
        // Cross pairs at most max(diam A, diam B) apart would break (2):
        // sweep the boxes along x within the largest diameter (with a
        // margin for the rounding of the box gap, which only widens the
        // exact check), then test the members of close boxes exactly.
        boxes.sort_unstable_by(|a, b| a.x0.total_cmp(&b.x0));
        let reach = max_diam2.sqrt() * (1.0 + 1e-9) + 1e-12;
        for (ia, a) in boxes.iter().enumerate() {
            for b in &boxes[ia + 1..] {
                if b.x0 - a.x1 > reach {
                    break;
                }
                let lim = a.diam2.max(b.diam2);
                let gx = (b.x0 - a.x1).max(a.x0 - b.x1).max(0.0);
                let gy = (b.y0 - a.y1).max(a.y0 - b.y1).max(0.0);
                if gx * gx + gy * gy > lim * (1.0 + 1e-9) + 1e-18 {
                    continue;
                }
                let (ma, mb) = (a.cluster as usize * nl, b.cluster as usize * nl);
                for ra in 0..nl {
                    for rb in 0..nl {
                        // same source: never a candidate pair
                        if ra != rb && cost(slot[ma + ra], slot[mb + rb]) <= lim {
                            return None;
                        }
                    }
                }
            }
        }
        self.labels.clear();
        self.labels.extend(
            self.canon
                .iter()
                .map(|&(_, i)| self.items[i as usize].input.index),
        );
        Some(per)
    }

    /// Own fusion of lists that are all the same, bit for bit (a vehicle's
    /// sensors at one mount without measurement noise: the same detections,
    /// the same filter arithmetic, the same track ids; docs/model.md §2-§3), with
    /// the greedy association: the result of [`Fusion::run`] without
    /// associating all copies. Intake is per track and deterministic, so
    /// every list yields the same accepted tracks; the copies of one track
    /// are pairs of cost 0 (inside every gate) from distinct sources, and
    /// when every pair of distinct tracks of one list costs more than 0,
    /// the greedy visits all cost-0 pairs first and so clusters exactly the
    /// copies of each track (every cluster then holds every source, and no
    /// later pair may join or merge). Clusters come out in the canonical
    /// order of their copies in the first-ranked list, members by source
    /// rank; each is fused by the configured fuser as usual. `false` when a
    /// condition does not hold (the intake state is then partial: the caller
    /// starts over).
    pub(super) fn identical_lists(&mut self, lists: &[&TrackList], use_index: bool) -> bool {
        if lists.len() < 2
            || !self.associator.plain_greedy()
            || self.ctx.gate.kind == GateKind::Mahalanobis4
        {
            return false;
        }
        let first = lists[0];
        fn bytes(l: &TrackList) -> &[u8] {
            bytemuck::cast_slice::<Track, u8>(l.tracks())
        }
        if first.frame != PositionFrame::HostRelative as u32
            || lists[1..]
                .iter()
                .any(|l| l.frame != first.frame || bytes(l) != bytes(first))
        {
            return false;
        }
        // Intake of the first list.
        let src = self.add_source(
            SourceKind::OnboardSensor as u32,
            sid(0, first, use_index),
            0,
        );
        for (ti, t) in first.tracks().iter().enumerate() {
            let r = InputRef {
                list: 0,
                index: ti as u32,
            };
            self.add_track(src, TrackClass::Onboard, t, &Placement::IN_PLACE, false, r);
        }
        if !self.copies_only_at_cost_zero() {
            return false;
        }
        self.replicate_first_list(lists, use_index);
        self.fuse_copies(lists.len());
        true
    }

    /// Does each copy pair pass the gate at cost 0, and every pair of
    /// distinct tracks of the first list cost more than 0 (then the cost-0
    /// pairs are exactly the copy pairs)?
    fn copies_only_at_cost_zero(&mut self) -> bool {
        let gate = self.ctx.gate;
        let fis = &self.fis;
        if fis.iter().any(|f| {
            let (p, c) = ([f.state[0], f.state[1]], [f.cov[0], f.cov[1], f.cov[5]]);
            gate.cost(p, c, p, c) != Some(0.0)
        }) {
            return false;
        }
        self.assoc_items.clear();
        self.assoc_items.extend(fis.iter().map(|f| AssocItem {
            pos: [f.state[0], f.state[1]],
            pos_cov: [f.cov[0], f.cov[1], f.cov[5]],
            source: 0,
            class: TrackClass::Cpm,
            vel: [f.state[2], f.state[3]],
            cov: f.cov,
            reference: 0,
        }));
        // Distinct-source copies of the one list, so every pair is a
        // candidate (same positions and covariances as across the lists).
        for (k, it) in self.assoc_items.iter_mut().enumerate() {
            it.source = k as u32;
        }
        let mut pairs = std::mem::take(&mut self.pair_buf);
        crate::gate::candidate_pairs(
            &self.assoc_items,
            &gate,
            self.ctx.search,
            &mut self.pair_scratch,
            &mut pairs,
        );
        let zero_pair = pairs.iter().any(|p| p.cost <= 0.0);
        self.pair_buf = pairs;
        !zero_pair
    }

    /// The other lists' items as copies of the first list's (the same
    /// intake answers, so the counters and reasons times the list count);
    /// sources by key (all distinct here: distinct sensor indices, or list
    /// positions) into `src_order`, the first list's tracks in canonical
    /// order (track id, then index) into `canon`.
    fn replicate_first_list(&mut self, lists: &[&TrackList], use_index: bool) {
        let n_lists = lists.len();
        self.src_order.clear();
        self.src_order.extend(0..n_lists as u32);
        self.src_order
            .sort_unstable_by_key(|&li| (sid(li as usize, lists[li as usize], use_index), li));
        let per = self.items.len();
        for li in 1..n_lists {
            let s = sid(li, lists[li], use_index);
            let src = self.add_source(SourceKind::OnboardSensor as u32, s, 0);
            for k in 0..per {
                let mut it = self.items[k];
                it.src = src;
                it.input.list = li as u32;
                self.items.push(it);
            }
        }
        let tracks_in = lists[0].tracks().len() as u32;
        self.counters.input_tracks = tracks_in * n_lists as u32;
        let rejected = self.counters.rejected_tracks;
        self.counters.rejected_tracks = rejected * n_lists as u32;
        self.reasons = self.reasons.times(n_lists as u32);
        self.counters.repaired_covariances *= n_lists as u32;
        self.canon.clear();
        self.canon
            .extend((0..per).map(|k| ((self.items[k].track_id as u64) << 32 | k as u64, k as u32)));
        if !self.canon.is_sorted() {
            self.canon.sort_unstable();
        }
    }

    /// One cluster per track of the first list, its copies in every list
    /// (members by source rank), fused by the configured fuser.
    fn fuse_copies(&mut self, n_lists: usize) {
        let per = self.items.len() / n_lists;
        self.out.clear();
        self.cl_members.clear();
        for c in 0..per {
            let k = self.canon[c].1 as usize;
            let start = self.cl_members.len();
            self.cl_members.extend(
                self.src_order
                    .iter()
                    .map(|&li| (li as usize * per + k) as u32),
            );
            let len = self.cl_members.len() - start;
            // the copies' state and covariance: entry k, n_lists times
            self.rep_buf.clear();
            self.rep_buf.resize(len, k as u32);
            let fused = checked_fuse(&mut *self.fuser, &self.fis, &self.items, &self.rep_buf);
            let (state, cov) = match fused {
                Some(v) => v,
                None => {
                    self.reasons.fuse_fallbacks += 1;
                    (self.fis[k].state, self.fis[k].cov)
                }
            };
            self.out.push(OutCluster {
                state,
                cov,
                start: start as u32,
                len: len as u32,
            });
        }
        self.counters.clusters = per as u32;
    }
}

/// The source id of list `li`: its position when two lists share a sensor
/// index (`use_index`), else its sensor index.
pub(super) fn sid(li: usize, l: &TrackList, use_index: bool) -> u32 {
    if use_index {
        li as u32
    } else {
        l.header.sensor_index
    }
}
