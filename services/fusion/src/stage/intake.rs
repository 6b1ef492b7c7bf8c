//! Intake: validation of every input track (finite, in range, symmetric,
//! positive definite; repaired or rejected and counted), temporal alignment
//! (late inputs dropped or predicted), placement in the fusion frame
//! (docs/model.md §5.1), the synthetic ego and CAM tracks, and the
//! canonical order of the accepted tracks (see the crate doc).

use ipc_types::{CpmContent, PositionFrame, SourceKind, Track, TrackList};

use super::{CAM_SUB_SOURCE, EgoInput, EgoTrack, Fusion, InputRef, Item, Source};
use crate::config::{FrameKind, LatePolicy, NonPdPolicy, Temporal};
use crate::fuser::FuseInput;
use crate::gate::TrackClass;
use crate::linalg::{self, M4, V4};

/// What the intake makes of a covariance where nothing else decides (no
/// late prediction; `extra_var` added to the position variances): the
/// covariance part of [`Fusion::add_track`], memoised across a vehicle's
/// sensor lists, whose tracks of one object carry the same covariance.
#[derive(Debug, Clone, Copy)]
pub(super) enum CovOutcome {
    NonFinite,
    OutOfRange,
    Rejected { asym: bool },
    Accepted { cov: M4, asym: bool, repaired: bool },
}

/// Alignment of one list: offset added to positions, variance added to the
/// position diagonal, velocity of the list's frame origin (late prediction).
#[derive(Debug, Clone, Copy)]
pub(super) struct Placement {
    offset: [f64; 2],
    extra_var: f64,
    origin_vel: [f64; 2],
    /// Reference position id of the placed tracks (`AssocItem::reference`).
    reference: u32,
}

impl Placement {
    /// No offset, no variance, a still origin, reference 0: a vehicle's own
    /// lists, and sources already in the fusion frame.
    pub(super) const IN_PLACE: Placement = Placement {
        offset: [0.0; 2],
        extra_var: 0.0,
        origin_vel: [0.0; 2],
        reference: 0,
    };
}

/// The study's CPM window ([`Fusion::set_cpm_window`]).
struct CpmWindow {
    centre: [f64; 2],
    /// Squared radius (infinite: no window).
    r2: f64,
}

impl CpmWindow {
    /// Is a placed position inside (a non-finite one is: the intake's
    /// checks decide about it)?
    #[inline]
    fn contains(&self, p: [f64; 2]) -> bool {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let d2 = dx * dx + dy * dy;
        d2 < self.r2 || d2.is_nan()
    }
}

impl Fusion {
    fn reject(&mut self) {
        self.counters.rejected_tracks += 1;
    }

    /// Intake of one track: checks, temporal alignment, placement, repair.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn add_track(
        &mut self,
        src: u32,
        class: TrackClass,
        t: &Track,
        place: &Placement,
        temporal: bool,
        input: InputRef,
    ) {
        // The checks without early exits (branch-free folds the compiler
        // vectorises; the same answers as `all`/`any`).
        let finite =
            linalg::all_finite(&t.state) & linalg::all_finite(&t.cov) & t.time_s.is_finite();
        if !finite {
            self.reasons.non_finite += 1;
            return self.reject();
        }
        let (lim, max_var) = (self.cfg.max_abs_state, self.cfg.max_variance);
        let too_big = t.state.iter().fold(false, |a, v| a | (v.abs() > lim))
            | [0, 5, 10, 15]
                .iter()
                .fold(false, |a, &k| a | (t.cov[k] > max_var));
        if too_big {
            self.reasons.out_of_range += 1;
            return self.reject();
        }
        let mut state = t.state;
        // Fast path: an exactly symmetric input (the usual case) is its own
        // symmetrisation (0.5 * (a + a) == a unless a + a overflows) and has
        // zero asymmetry, so both are skipped, with identical results.
        let mut cov = if linalg::exactly_symmetric(&t.cov) {
            t.cov
        } else {
            if linalg::asymmetry(&t.cov) > ipc_types::validate::SYMMETRY_TOLERANCE {
                self.reasons.asymmetric_repaired += 1;
                self.counters.repaired_covariances += 1;
            }
            linalg::symmetrise(&t.cov)
        };
        if temporal && t.time_s < self.sim_time_s - self.cfg.late_tolerance_s {
            self.counters.late_inputs += 1;
            match self.late {
                LatePolicy::Drop => {
                    self.counters.late_dropped += 1;
                    return;
                }
                LatePolicy::Predict => {
                    let dt = self.sim_time_s - t.time_s;
                    predict(
                        &mut state,
                        &mut cov,
                        dt,
                        self.cfg.predict_q,
                        place.origin_vel,
                    );
                }
            }
        }
        state[0] += place.offset[0];
        state[1] += place.offset[1];
        cov[0] += place.extra_var;
        cov[5] += place.extra_var;
        let pd = linalg::is_pd(&cov);
        let predicted = temporal && t.time_s < self.sim_time_s - self.cfg.late_tolerance_s;
        let pd_ok = pd && !predicted;
        if !pd {
            match self.non_pd {
                NonPdPolicy::Reject => {
                    self.reasons.not_pd_rejected += 1;
                    return self.reject();
                }
                NonPdPolicy::Repair => {
                    match linalg::clamp_eigenvalues(&cov, self.cfg.repair_min_eigenvalue) {
                        Some(c) => {
                            cov = c;
                            self.reasons.not_pd_repaired += 1;
                            self.counters.repaired_covariances += 1;
                        }
                        None => {
                            self.reasons.not_pd_rejected += 1;
                            return self.reject();
                        }
                    }
                }
            }
        }
        self.items.push(Item {
            src,
            track_id: t.track_id,
            class,
            input,
            reference: place.reference,
            pd_ok,
        });
        self.fis.push(FuseInput { state, cov });
    }

    /// [`CovOutcome`] of `c`: the same checks, in the same order, with the
    /// same arithmetic as [`Fusion::add_track`] without late prediction.
    fn cov_outcome(&self, c: &M4, extra_var: f64) -> CovOutcome {
        if !linalg::all_finite(c) {
            return CovOutcome::NonFinite;
        }
        let max_var = self.cfg.max_variance;
        if [0, 5, 10, 15]
            .iter()
            .fold(false, |a, &k| a | (c[k] > max_var))
        {
            return CovOutcome::OutOfRange;
        }
        let (mut cov, asym) = if linalg::exactly_symmetric(c) {
            (*c, false)
        } else {
            let asym = linalg::asymmetry(c) > ipc_types::validate::SYMMETRY_TOLERANCE;
            (linalg::symmetrise(c), asym)
        };
        cov[0] += extra_var;
        cov[5] += extra_var;
        if linalg::is_pd(&cov) {
            return CovOutcome::Accepted {
                cov,
                asym,
                repaired: false,
            };
        }
        match self.non_pd {
            NonPdPolicy::Reject => CovOutcome::Rejected { asym },
            NonPdPolicy::Repair => {
                match linalg::clamp_eigenvalues(&cov, self.cfg.repair_min_eigenvalue) {
                    Some(cov) => CovOutcome::Accepted {
                        cov,
                        asym,
                        repaired: true,
                    },
                    None => CovOutcome::Rejected { asym },
                }
            }
        }
    }

    /// [`Fusion::add_track`] for a list in place (no offset, no variance
    /// added, no late prediction: a vehicle's own sensors), with the
    /// covariance's outcome taken from `memo` when it holds the same
    /// covariance bit for bit (else computed and stored there). Same items,
    /// counters and reasons as `add_track` (test
    /// `own_intake_memo_equals_add_track`). The outcome is a function of the
    /// covariance and the configuration alone, so the memo never goes stale.
    fn add_own_track(
        &mut self,
        src: u32,
        t: &Track,
        input: InputRef,
        memo: &mut (M4, Option<CovOutcome>),
    ) {
        let hit = memo.1.is_some() && bytemuck::bytes_of(&memo.0) == bytemuck::bytes_of(&t.cov);
        let outcome = if hit {
            memo.1.unwrap_or(CovOutcome::NonFinite)
        } else {
            let o = self.cov_outcome(&t.cov, 0.0);
            *memo = (t.cov, Some(o));
            o
        };
        let state_finite = linalg::all_finite(&t.state) & t.time_s.is_finite();
        if !state_finite || matches!(outcome, CovOutcome::NonFinite) {
            self.reasons.non_finite += 1;
            return self.reject();
        }
        let lim = self.cfg.max_abs_state;
        if t.state.iter().fold(false, |a, v| a | (v.abs() > lim))
            || matches!(outcome, CovOutcome::OutOfRange)
        {
            self.reasons.out_of_range += 1;
            return self.reject();
        }
        let (cov, asym, repaired) = match outcome {
            CovOutcome::Accepted {
                cov,
                asym,
                repaired,
            } => (Some(cov), asym, repaired),
            CovOutcome::Rejected { asym } => (None, asym, false),
            CovOutcome::NonFinite | CovOutcome::OutOfRange => unreachable!("handled above"),
        };
        if asym {
            self.reasons.asymmetric_repaired += 1;
            self.counters.repaired_covariances += 1;
        }
        let Some(cov) = cov else {
            self.reasons.not_pd_rejected += 1;
            return self.reject();
        };
        if repaired {
            self.reasons.not_pd_repaired += 1;
            self.counters.repaired_covariances += 1;
        }
        let mut state = t.state;
        state[0] += 0.0;
        state[1] += 0.0;
        self.items.push(Item {
            src,
            track_id: t.track_id,
            class: TrackClass::Onboard,
            input,
            reference: 0,
            pd_ok: !repaired,
        });
        self.fis.push(FuseInput { state, cov });
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn push_synthetic(
        &mut self,
        src: u32,
        class: TrackClass,
        id: u32,
        reference: u32,
        state: V4,
        cov: M4,
    ) {
        if linalg::all_finite(&state)
            && linalg::all_finite(&cov)
            && linalg::cholesky(&cov).is_some()
        {
            self.items.push(Item {
                src,
                track_id: id,
                class,
                input: InputRef {
                    list: u32::MAX,
                    index: 0,
                },
                reference,
                pd_ok: false,
            });
            self.fis.push(FuseInput { state, cov });
        }
    }

    /// Placement of a list in the fusion frame for the ego's fix.
    fn onboard_placement(&self, frame: PositionFrame, input: &EgoInput) -> Placement {
        let var = input.gnss_sigma_m * input.gnss_sigma_m;
        let (offset, extra) = match (frame, self.frame) {
            (PositionFrame::HostRelative | PositionFrame::EgoRelative, FrameKind::Absolute) => {
                (input.ego_fix, var)
            }
            (PositionFrame::HostRelative | PositionFrame::EgoRelative, FrameKind::EgoRelative) => {
                ([0.0; 2], 0.0)
            }
            (PositionFrame::Absolute, FrameKind::Absolute) => ([0.0; 2], 0.0),
            (PositionFrame::Absolute, FrameKind::EgoRelative) => {
                ([-input.ego_fix[0], -input.ego_fix[1]], var)
            }
        };
        let extra = if self.cfg.gnss_inflation { extra } else { 0.0 };
        let origin_vel = if frame == PositionFrame::Absolute {
            [0.0; 2]
        } else {
            input.ego_velocity
        };
        Placement {
            offset,
            extra_var: extra,
            origin_vel,
            reference: input.ego_id,
        }
    }

    /// The ego's inputs of one tick (docs/model.md §5.1): its onboard lists,
    /// the received CPMs (and their CAM tracks, `cam` option) and, when
    /// CPMs are present, its own track for self-report removal.
    pub(super) fn ego_intake(&mut self, input: &EgoInput) {
        self.ctx.gate.m4.gnss_var = input.gnss_sigma_m * input.gnss_sigma_m;
        self.counters.input_sources = (input.onboard.len() + input.cpms.len()) as u32;
        self.onboard_intake(input);
        self.cpm_intake(input);
        if !input.cpms.is_empty() {
            self.ego_track(input);
        }
    }

    /// The ego's onboard lists, placed with its GNSS fix.
    fn onboard_intake(&mut self, input: &EgoInput) {
        let temporal = self.temporal == Temporal::Timestamp;
        let use_index = duplicate_sensor_indices(input.onboard);
        for (li, list) in input.onboard.iter().enumerate() {
            let tracks = list.tracks();
            self.counters.input_tracks += tracks.len() as u32;
            let Some(frame) = PositionFrame::from_u32(list.frame) else {
                self.reasons.unknown_frame += tracks.len() as u32;
                self.counters.rejected_tracks += tracks.len() as u32;
                continue;
            };
            let place = self.onboard_placement(frame, input);
            let sid = if use_index {
                li as u32
            } else {
                list.header.sensor_index
            };
            let src = self.add_source(SourceKind::OnboardSensor as u32, sid, 0);
            for (ti, t) in tracks.iter().enumerate() {
                let r = InputRef {
                    list: li as u32,
                    index: ti as u32,
                };
                self.add_track(src, TrackClass::Onboard, t, &place, temporal, r);
            }
        }
    }

    /// The received CPMs, each placed with its transmitter's fix; a raw
    /// CPM's sensors are sources of their own.
    fn cpm_intake(&mut self, input: &EgoInput) {
        let temporal = self.temporal == Temporal::Timestamp;
        let var = input.gnss_sigma_m * input.gnss_sigma_m;
        let window = CpmWindow {
            centre: match self.frame {
                FrameKind::Absolute => input.ego_fix,
                FrameKind::EgoRelative => [0.0, 0.0],
            },
            r2: self.cpm_window_m.map_or(f64::INFINITY, |r| r * r),
        };
        for (ci, cpm) in input.cpms.iter().enumerate() {
            let objs = cpm.objects();
            self.counters.input_tracks += objs.len() as u32;
            let offset = match self.frame {
                FrameKind::Absolute => cpm.reference_position,
                FrameKind::EgoRelative => [
                    cpm.reference_position[0] - input.ego_fix[0],
                    cpm.reference_position[1] - input.ego_fix[1],
                ],
            };
            let extra = match (self.cfg.gnss_inflation, self.frame) {
                (false, _) => 0.0,
                (true, FrameKind::Absolute) => var,
                (true, FrameKind::EgoRelative) => 2.0 * var,
            };
            let place = Placement {
                offset,
                extra_var: extra,
                origin_vel: [0.0; 2],
                reference: cpm.transmitter_id,
            };
            let raw = cpm.content == CpmContent::Raw as u32;
            self.raw_subs.clear();
            let mut fused_src = None;
            for (ti, t) in objs.iter().enumerate() {
                if !window.contains([t.state[0] + offset[0], t.state[1] + offset[1]]) {
                    continue;
                }
                let src = if raw {
                    match self.raw_subs.iter().find(|s| s.0 == t.sub_source) {
                        Some(s) => s.1,
                        None => {
                            let s = self.add_source(
                                SourceKind::Cpm as u32,
                                cpm.transmitter_id,
                                t.sub_source,
                            );
                            self.raw_subs.push((t.sub_source, s));
                            s
                        }
                    }
                } else {
                    *fused_src.get_or_insert_with(|| {
                        self.add_source(SourceKind::Cpm as u32, cpm.transmitter_id, 0)
                    })
                };
                let r = InputRef {
                    list: ci as u32,
                    index: ti as u32,
                };
                self.add_track(src, TrackClass::Cpm, t, &place, temporal, r);
            }
            if self.cfg.cam && window.contains(offset) {
                let src =
                    self.add_source(SourceKind::Cpm as u32, cpm.transmitter_id, CAM_SUB_SOURCE);
                let pv = if var > 0.0 {
                    var
                } else {
                    self.cfg.covariance_floor
                };
                let vv = self.cfg.cam_velocity_variance;
                let pos = [offset[0], offset[1], 0.0, 0.0];
                self.push_synthetic(
                    src,
                    TrackClass::Cam,
                    cpm.transmitter_id,
                    cpm.transmitter_id,
                    pos,
                    linalg::diag([pv, pv, vv, vv]),
                );
            }
        }
    }

    /// The ego's own track (self-report removal, docs/model.md §5.1).
    fn ego_track(&mut self, input: &EgoInput) {
        let pos = match self.frame {
            FrameKind::Absolute => input.ego_fix,
            FrameKind::EgoRelative => [0.0, 0.0],
        };
        let ego = EgoTrack::new(
            pos,
            input.ego_velocity,
            input.gnss_sigma_m,
            self.cfg.covariance_floor,
        );
        let src = self.add_source(0, input.ego_id, 0);
        self.push_synthetic(
            src,
            TrackClass::Ego,
            input.ego_id,
            input.ego_id,
            ego.state,
            ego.cov,
        );
    }

    /// A vehicle's own sensor lists (host-relative, in place); `use_index`:
    /// sources by list position (two lists share a sensor index).
    pub(super) fn own_intake(&mut self, lists: &[&TrackList], use_index: bool) {
        for (li, list) in lists.iter().enumerate() {
            let tracks = list.tracks();
            self.counters.input_tracks += tracks.len() as u32;
            if list.frame != PositionFrame::HostRelative as u32 {
                self.reasons.unknown_frame += tracks.len() as u32;
                self.counters.rejected_tracks += tracks.len() as u32;
                continue;
            }
            let sid = if use_index {
                li as u32
            } else {
                list.header.sensor_index
            };
            let src = self.add_source(SourceKind::OnboardSensor as u32, sid, 0);
            let r = |ti: usize| InputRef {
                list: li as u32,
                index: ti as u32,
            };
            if !self.shortcuts {
                for (ti, t) in tracks.iter().enumerate() {
                    let place = Placement::IN_PLACE;
                    self.add_track(src, TrackClass::Onboard, t, &place, false, r(ti));
                }
                continue;
            }
            // The sensors' lists hold one object's tracks at the same
            // position (the same births, docs/model.md §3), with the same
            // covariance when the sensors share a mount: memo by position.
            let mut memo = std::mem::take(&mut self.cov_memo);
            if memo.len() < tracks.len() {
                memo.resize(tracks.len(), ([0.0; 16], None));
            }
            for (ti, t) in tracks.iter().enumerate() {
                self.add_own_track(src, t, r(ti), &mut memo[ti]);
            }
            self.cov_memo = memo;
        }
    }

    /// Sources already in the fusion frame ([`Fusion::fuse_sources`]); the
    /// ego track, if given, for self-report removal.
    pub(super) fn sources_intake(&mut self, sources: &[Source], ego: Option<EgoTrack>) {
        self.counters.input_sources = sources.len() as u32;
        let place = Placement::IN_PLACE;
        for (si, s) in sources.iter().enumerate() {
            self.counters.input_tracks += s.tracks.len() as u32;
            let class = match (s.kind, s.sub_source) {
                (SourceKind::Cpm, CAM_SUB_SOURCE) => TrackClass::Cam,
                (SourceKind::Cpm, _) => TrackClass::Cpm,
                _ => TrackClass::Onboard,
            };
            let src = self.add_source(s.kind as u32, s.id, s.sub_source);
            // CPM objects are placed with their transmitter's fix, onboard
            // tracks with the receiver's (the ego track's, u32::MAX).
            let place = Placement {
                reference: if s.kind == SourceKind::Cpm {
                    s.id
                } else {
                    u32::MAX
                },
                ..place
            };
            for (ti, t) in s.tracks.iter().enumerate() {
                let tr = Track {
                    track_id: t.id,
                    sub_source: s.sub_source,
                    state: t.state,
                    cov: t.cov,
                    time_s: 0.0,
                };
                let r = InputRef {
                    list: si as u32,
                    index: ti as u32,
                };
                self.add_track(src, class, &tr, &place, false, r);
            }
        }
        if let Some(e) = ego {
            let src = self.add_source(0, u32::MAX, 0);
            self.push_synthetic(src, TrackClass::Ego, 0, u32::MAX, e.state, e.cov);
        }
    }

    /// The canonical order of the accepted tracks into `self.canon`: per
    /// track (source rank << 32 | track id, index), sorted; sources ranked
    /// by key (equal keys share a rank: one source), also into
    /// `self.src_rank`. Computed as a stable counting sort by source rank,
    /// each rank's run (in index order) then sorted by (track id, index)
    /// only if it is not already: the same order as sorting every pair
    /// (test `canonical_order_equals_a_full_sort`).
    pub(super) fn canonical_order(&mut self) {
        let ns = self.src_keys.len();
        self.src_order.clear();
        self.src_order.extend(0..ns as u32);
        let keys = &self.src_keys;
        self.src_order
            .sort_unstable_by_key(|&i| (keys[i as usize], i));
        self.src_rank.clear();
        self.src_rank.resize(ns, 0);
        let mut rank = 0u32;
        for k in 0..ns {
            let i = self.src_order[k] as usize;
            if k > 0 && keys[self.src_order[k - 1] as usize] != keys[i] {
                rank += 1;
            }
            self.src_rank[i] = rank;
        }
        let nr = if ns == 0 { 0 } else { rank as usize + 1 };
        counting_canonical(
            &self.items,
            &self.src_rank,
            nr,
            &mut self.rank_start,
            &mut self.fill,
            &mut self.canon,
        );
    }
}

/// The canonical keys of `items` (source ranks `src_rank`, `nr` ranks) in
/// order, into `canon`; `rank_start` and `fill` are scratch.
fn counting_canonical(
    items: &[Item],
    src_rank: &[u32],
    nr: usize,
    rank_start: &mut Vec<u32>,
    fill: &mut Vec<u32>,
    canon: &mut Vec<(u64, u32)>,
) {
    rank_start.clear();
    rank_start.resize(nr + 1, 0);
    for it in items {
        rank_start[src_rank[it.src as usize] as usize + 1] += 1;
    }
    for k in 0..nr {
        rank_start[k + 1] += rank_start[k];
    }
    fill.clear();
    fill.extend_from_slice(&rank_start[..nr]);
    canon.clear();
    canon.resize(items.len(), (0, 0));
    for (i, it) in items.iter().enumerate() {
        let r = src_rank[it.src as usize];
        let slot = &mut fill[r as usize];
        canon[*slot as usize] = (((r as u64) << 32) | it.track_id as u64, i as u32);
        *slot += 1;
    }
    for k in 0..nr {
        let run = &mut canon[rank_start[k] as usize..rank_start[k + 1] as usize];
        if !run.is_sorted() {
            run.sort_unstable();
        }
    }
}

/// True if two lists share a sensor index (then list positions are used).
pub(super) fn duplicate_sensor_indices(lists: &[&TrackList]) -> bool {
    lists.iter().enumerate().any(|(i, a)| {
        lists[..i]
            .iter()
            .any(|b| b.header.sensor_index == a.header.sensor_index)
    })
}

/// Constant-velocity prediction over `dt` with white-noise acceleration `q`;
/// the position is relative to an origin moving at `origin_vel`.
fn predict(x: &mut V4, p: &mut M4, dt: f64, q: f64, origin_vel: [f64; 2]) {
    x[0] += (x[2] - origin_vel[0]) * dt;
    x[1] += (x[3] - origin_vel[1]) * dt;
    // F = [[I, dt I], [0, I]]: P' = F P F^T + Q.
    let mut f = linalg::diag([1.0; 4]);
    f[2] = dt;
    f[7] = dt;
    let mut ft = f;
    ft[2] = 0.0;
    ft[7] = 0.0;
    ft[8] = dt;
    ft[13] = dt;
    let mut np = linalg::mul(&linalg::mul(&f, p), &ft);
    let (q3, q2, q1) = (q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt);
    for a in 0..2 {
        np[a * 4 + a] += q3;
        np[a * 4 + a + 2] += q2;
        np[(a + 2) * 4 + a] += q2;
        np[(a + 2) * 4 + a + 2] += q1;
    }
    *p = linalg::symmetrise(&np);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The counting sort gives the order of sorting every (key, index)
    /// pair, on random items with repeated track ids, unsorted runs and
    /// empty ranks.
    #[test]
    fn canonical_order_equals_a_full_sort() {
        let mut s = 5u64;
        let mut next = move |m: u64| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) % m
        };
        let (mut rank_start, mut fill, mut canon) = (Vec::new(), Vec::new(), Vec::new());
        for case in 0..200 {
            let n_src = 1 + next(8) as usize;
            let src_rank: Vec<u32> = (0..n_src).map(|_| next(n_src as u64) as u32).collect();
            let nr = *src_rank.iter().max().unwrap() as usize + 1;
            let items: Vec<Item> = (0..next(60))
                .map(|_| Item {
                    src: next(n_src as u64) as u32,
                    track_id: if case % 3 == 0 { 7 } else { next(40) as u32 },
                    class: TrackClass::Onboard,
                    input: InputRef { list: 0, index: 0 },
                    reference: 0,
                    pd_ok: true,
                })
                .collect();
            counting_canonical(
                &items,
                &src_rank,
                nr,
                &mut rank_start,
                &mut fill,
                &mut canon,
            );
            let mut want: Vec<(u64, u32)> = items
                .iter()
                .enumerate()
                .map(|(i, it)| {
                    let r = src_rank[it.src as usize] as u64;
                    ((r << 32) | it.track_id as u64, i as u32)
                })
                .collect();
            want.sort_unstable();
            assert_eq!(canon, want, "case {case}");
        }
    }
}
