//! The stage: alignment (docs/model.md §5.1), canonical ordering, association
//! (§5.2), fusion (§5.3) and output, behind [`Fusion`].

use ipc_types::{
    Cpm, CpmContent, FrameHeader, FusedList, FusedObject, FusionCounters, MAX_CLUSTERS,
    MAX_MEMBERS, MAX_TRACKS, MemberRef, NO_TRUTH, PositionFrame, SourceKind, Track, TrackList,
    TruthLabels,
};

use crate::assoc::{self, AssocContext, Associator};
use crate::config::{
    CandidateSearch, FrameKind, FusionConfig, GateKind, GnssTerm, LatePolicy, NonPdPolicy, Temporal,
};
use crate::error::FusionError;
use crate::fuser::{self, FuseInput, Fuser};
use crate::gate::{AssocItem, Gate, Mahalanobis4, Pair, PairScratch, TrackClass};
use crate::linalg::{self, M4, V4};

/// `sub_source` of a CAM track (`cam` option): the transmitter's own reported
/// position, a one-track source of its own.
pub const CAM_SUB_SOURCE: u32 = u32::MAX;

/// Inputs of one ego tick. Onboard lists are [`PositionFrame::HostRelative`]
/// (relative to the ego's true centre, docs/model.md §3); CPM objects are relative
/// to the CPM's `reference_position` (its transmitter's GNSS fix).
#[derive(Debug, Clone, Copy)]
pub struct EgoInput<'a> {
    /// Tick number.
    pub tick: u64,
    /// Simulated time of the tick, s.
    pub sim_time_s: f64,
    /// Ego vehicle id.
    pub ego_id: u32,
    /// The ego's GNSS fix (exact when GNSS is off), road frame, m.
    pub ego_fix: [f64; 2],
    /// The ego's own velocity over the ground, m/s (the ego knows its own
    /// speed): the velocity of its self-report track and the host motion of
    /// late onboard inputs predicted to the tick.
    pub ego_velocity: [f64; 2],
    /// GNSS sigma per axis, m; 0 when GNSS error is off (the ego track's
    /// covariance and the optional inflation).
    pub gnss_sigma_m: f64,
    /// The ego's onboard track lists, one per sensor.
    pub onboard: &'a [&'a TrackList],
    /// CPMs received this tick.
    pub cpms: &'a [&'a Cpm],
}

/// One track of a [`Source`] (already in the fusion frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceTrack {
    /// Track id, unique within the source.
    pub id: u32,
    /// State [x, y, vx, vy].
    pub state: [f64; 4],
    /// Covariance, row-major.
    pub cov: [f64; 16],
}

/// One source (virtual sensor) for [`Fusion::fuse_sources`], positions
/// already in the fusion frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Source {
    /// [`SourceKind::OnboardSensor`] or [`SourceKind::Cpm`].
    pub kind: SourceKind,
    /// Sensor index or transmitter id.
    pub id: u32,
    /// Sub-source (raw CPM content sensor; [`CAM_SUB_SOURCE`] for a CAM), else 0.
    pub sub_source: u32,
    /// Tracks.
    pub tracks: Vec<SourceTrack>,
}

/// The ego's own track for self-report removal (docs/model.md §5.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoTrack {
    /// State in the fusion frame.
    pub state: [f64; 4],
    /// Covariance.
    pub cov: [f64; 16],
}

impl EgoTrack {
    /// docs/model.md §5.1: position `pos`, velocity `vel`; position variance
    /// sigma^2 when `gnss_sigma_m > 0`, else `floor`; velocity variance `floor`.
    pub fn new(pos: [f64; 2], vel: [f64; 2], gnss_sigma_m: f64, floor: f64) -> EgoTrack {
        let pv = if gnss_sigma_m > 0.0 {
            gnss_sigma_m * gnss_sigma_m
        } else {
            floor
        };
        EgoTrack {
            state: [pos[0], pos[1], vel[0], vel[1]],
            cov: linalg::diag([pv, pv, floor, floor]),
        }
    }
}

/// One fused object of [`FuseResult`].
#[derive(Debug, Clone, PartialEq)]
pub struct FusedCluster {
    /// Fused state.
    pub state: [f64; 4],
    /// Fused covariance.
    pub cov: [f64; 16],
    /// Member tracks, in canonical order.
    pub members: Vec<MemberRef>,
}

/// Result of [`Fusion::fuse_sources`].
#[derive(Debug, Clone, PartialEq)]
pub struct FuseResult {
    /// Fused objects (self-report cluster removed), canonical order.
    pub clusters: Vec<FusedCluster>,
    /// Counters.
    pub counters: FusionCounters,
    /// Detailed reasons of the last call.
    pub reasons: Reasons,
}

/// Why tracks were rejected or repaired in the last call (finer than
/// [`FusionCounters`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Reasons {
    /// State or covariance not finite (rejected).
    pub non_finite: u32,
    /// |state| above `max_abs_state` or a variance above `max_variance` (rejected).
    pub out_of_range: u32,
    /// List frame unknown (its tracks rejected).
    pub unknown_frame: u32,
    /// Not positive definite and `non_pd = "reject"` (rejected), or not repairable.
    pub not_pd_rejected: u32,
    /// Asymmetric covariance symmetrised (repaired).
    pub asymmetric_repaired: u32,
    /// Not positive definite, eigenvalues clamped (repaired).
    pub not_pd_repaired: u32,
    /// Fusion broke down numerically; the member with the smallest position
    /// trace was output instead.
    pub fuse_fallbacks: u32,
}

impl Reasons {
    /// Every count multiplied by `k` (`k` identical inputs).
    fn times(self, k: u32) -> Reasons {
        Reasons {
            non_finite: self.non_finite * k,
            out_of_range: self.out_of_range * k,
            unknown_frame: self.unknown_frame * k,
            not_pd_rejected: self.not_pd_rejected * k,
            asymmetric_repaired: self.asymmetric_repaired * k,
            not_pd_repaired: self.not_pd_repaired * k,
            fuse_fallbacks: self.fuse_fallbacks * k,
        }
    }
}

/// Reference from an output track of [`Fusion::fuse_own_sensors_with_members`]
/// to one input track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputRef {
    /// Index of the list in the `lists` argument.
    pub list: u32,
    /// Index of the track in that list.
    pub index: u32,
}

/// For each output track, its input tracks (canonical order).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClusterMembers {
    offsets: Vec<u32>,
    entries: Vec<InputRef>,
}

impl ClusterMembers {
    /// Number of output tracks described.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    /// True if no output track is described.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The input tracks of output track `k`.
    pub fn of(&self, k: usize) -> &[InputRef] {
        &self.entries[self.offsets[k] as usize..self.offsets[k + 1] as usize]
    }

    /// The truth label of each output track by majority over its members'
    /// labels (`labels[i]` labels `lists[i]`); ties go to the smallest truth
    /// id, so a real vehicle wins over [`NO_TRUTH`]. Writes `out` (count and
    /// ids; the header is left to the caller).
    pub fn majority_labels(&self, labels: &[&TruthLabels], out: &mut TruthLabels) {
        let n = self.len().min(MAX_TRACKS);
        let label_of = |r: &InputRef| {
            labels
                .get(r.list as usize)
                .and_then(|l| l.labels().get(r.index as usize).copied())
                .unwrap_or(NO_TRUTH)
        };
        for k in 0..n {
            // The usual cluster: every member carries one label, the
            // majority (and the only candidate) without counting.
            let members = self.of(k);
            if let Some(first) = members.first().map(label_of)
                && members[1..].iter().all(|r| label_of(r) == first)
            {
                out.truth_ids[k] = first;
                continue;
            }
            // Votes counted in place (a cluster has a handful of members;
            // no allocation): the most votes, ties to the smallest id.
            let mut best: Option<(u32, u32)> = None;
            for (i, r) in members.iter().enumerate() {
                let id = label_of(r);
                if members[..i].iter().any(|q| label_of(q) == id) {
                    continue;
                }
                let votes = members[i..].iter().filter(|q| label_of(q) == id).count() as u32;
                best = match best {
                    Some((b, bv)) if bv > votes || (bv == votes && b < id) => Some((b, bv)),
                    _ => Some((id, votes)),
                };
            }
            out.truth_ids[k] = best.map(|b| b.0).unwrap_or(NO_TRUTH);
        }
        for id in out.truth_ids[n..].iter_mut() {
            *id = 0;
        }
        out.count = n as u32;
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct SourceKey {
    kind: u32,
    id: u32,
    sub: u32,
}

/// A track's metadata; its state and covariance are the entry of the same
/// index in `Fusion::fis` (one contiguous list the fuser reads clusters
/// from, [`Fuser::fuse_members`]).
#[derive(Debug, Clone, Copy)]
struct Item {
    src: u32,
    track_id: u32,
    class: TrackClass,
    input: InputRef,
    /// Which GNSS fix placed the track (`AssocItem::reference`).
    reference: u32,
    /// The covariance as stored passed `linalg::is_pd` and is exactly
    /// symmetric (no repair, no late prediction): a fused covariance equal
    /// to it bit for bit passes the post-fusion checks unchanged.
    pd_ok: bool,
}

#[derive(Debug, Clone, Copy)]
struct OutCluster {
    state: V4,
    cov: M4,
    start: u32,
    len: u32,
}

/// What the intake makes of a covariance where nothing else decides (no
/// late prediction; `extra_var` added to the position variances): the
/// covariance part of [`Fusion::add_track`], memoised across a vehicle's
/// sensor lists, whose tracks of one object carry the same covariance.
#[derive(Debug, Clone, Copy)]
enum CovOutcome {
    NonFinite,
    OutOfRange,
    Rejected { asym: bool },
    Accepted { cov: M4, asym: bool, repaired: bool },
}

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
struct AlignedBox {
    diam2: f64,
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    cluster: u32,
}

/// Alignment of one list: offset added to positions, variance added to the
/// position diagonal, velocity of the list's frame origin (late prediction).
#[derive(Debug, Clone, Copy)]
struct Placement {
    offset: [f64; 2],
    extra_var: f64,
    origin_vel: [f64; 2],
    /// Reference position id of the placed tracks (`AssocItem::reference`).
    reference: u32,
}

/// The fusion stage, built once from its configuration; holds scratch
/// buffers only, no state between calls (memoryless, docs/model.md §5).
#[derive(Debug)]
pub struct Fusion {
    cfg: FusionConfig,
    frame: FrameKind,
    ctx: AssocContext,
    temporal: Temporal,
    late: LatePolicy,
    non_pd: NonPdPolicy,
    associator: Box<dyn Associator>,
    fuser: Box<dyn Fuser>,
    sim_time_s: f64,
    counters: FusionCounters,
    reasons: Reasons,
    src_keys: Vec<SourceKey>,
    src_rank: Vec<u32>,
    src_order: Vec<u32>,
    items: Vec<Item>,
    fis: Vec<FuseInput>,
    canon: Vec<(u64, u32)>,
    assoc_items: Vec<AssocItem>,
    labels: Vec<u32>,
    remap: Vec<u32>,
    cl_offsets: Vec<u32>,
    cl_members: Vec<u32>,
    out: Vec<OutCluster>,
    raw_subs: Vec<(u32, u32)>,
    fill: Vec<u32>,
    rank_start: Vec<u32>,
    pair_buf: Vec<Pair>,
    pair_scratch: PairScratch,
    rep_buf: Vec<u32>,
    /// Reference position id per track (index of `fis`), for fusers that
    /// use them ([`Fuser::uses_references`]).
    refs: Vec<u32>,
    cov_memo: Vec<(M4, Option<CovOutcome>)>,
    /// Own fusion of identical lists without associating the copies
    /// ([`Fusion::identical_lists`]); off only to test it.
    shortcuts: bool,
    /// Calls answered by that shortcut.
    identical_calls: u64,
    /// Own fusion of aligned lists: the tracks per list when every list
    /// holds the same number of accepted tracks (set by the intake, taken
    /// by [`Fusion::run`]; see [`Fusion::aligned_labels`]).
    aligned: Option<usize>,
    /// Calls whose association [`Fusion::aligned_labels`] answered.
    aligned_calls: u64,
    /// Scratch of [`Fusion::aligned_labels`]: canonical index per (list
    /// position, source rank); per hypothesised cluster its largest intra
    /// cost and bounding box.
    aligned_slot: Vec<u32>,
    aligned_box: Vec<AlignedBox>,
    /// Take the previous (reference) code paths: for the equivalence test
    /// and the benchmark baseline.
    reference: bool,
}

impl Fusion {
    /// Builds the stage; the algorithms are looked up by name.
    pub fn new(cfg: &FusionConfig) -> Result<Fusion, FusionError> {
        Fusion::build(cfg, false)
    }

    /// The stage on the previous, unoptimised code paths (same results
    /// within round-off; see docs/fusion.md): the oracle of the equivalence
    /// test and the baseline of the benchmark. Not for production use.
    #[doc(hidden)]
    pub fn new_reference(cfg: &FusionConfig) -> Result<Fusion, FusionError> {
        Fusion::build(cfg, true)
    }

    fn build(cfg: &FusionConfig, reference: bool) -> Result<Fusion, FusionError> {
        cfg.validate()?;
        Ok(Fusion {
            frame: FrameKind::from_name(&cfg.frame)?,
            ctx: AssocContext {
                gate: Gate {
                    kind: GateKind::from_name(&cfg.gate)?,
                    gate_m: cfg.gate_m,
                    threshold: cfg.mahalanobis_threshold,
                    m4: Mahalanobis4 {
                        threshold: cfg.mahalanobis4_threshold,
                        radius_m: cfg.candidate_radius_m,
                        pos_var_floor: cfg.gate_position_variance_floor,
                        gnss: GnssTerm::from_name(&cfg.gate_gnss)?,
                        gnss_var: 0.0,
                        floor_m: cfg.gate_floor_m,
                    },
                },
                search: CandidateSearch::from_name(&cfg.candidates)?,
            },
            temporal: Temporal::from_name(&cfg.temporal)?,
            late: LatePolicy::from_name(&cfg.late_policy)?,
            non_pd: NonPdPolicy::from_name(&cfg.non_pd)?,
            associator: if reference {
                assoc::reference_from_name(&cfg.association)?
            } else {
                assoc::from_name(&cfg.association)?
            },
            fuser: if reference {
                fuser::reference_from_name(&cfg.fusion, cfg)?
            } else {
                fuser::from_name(&cfg.fusion, cfg)?
            },
            cfg: cfg.clone(),
            sim_time_s: 0.0,
            counters: FusionCounters::default(),
            reasons: Reasons::default(),
            src_keys: Vec::new(),
            src_rank: Vec::new(),
            src_order: Vec::new(),
            items: Vec::new(),
            fis: Vec::new(),
            canon: Vec::new(),
            assoc_items: Vec::new(),
            labels: Vec::new(),
            remap: Vec::new(),
            cl_offsets: Vec::new(),
            cl_members: Vec::new(),
            out: Vec::new(),
            raw_subs: Vec::new(),
            fill: Vec::new(),
            rank_start: Vec::new(),
            pair_buf: Vec::new(),
            pair_scratch: PairScratch::default(),
            rep_buf: Vec::new(),
            refs: Vec::new(),
            cov_memo: Vec::new(),
            shortcuts: !reference,
            identical_calls: 0,
            aligned: None,
            aligned_calls: 0,
            aligned_slot: Vec::new(),
            aligned_box: Vec::new(),
            reference,
        })
    }

    /// The configuration the stage was built from.
    pub fn config(&self) -> &FusionConfig {
        &self.cfg
    }

    /// Detailed rejection/repair reasons of the last call.
    pub fn last_reasons(&self) -> Reasons {
        self.reasons
    }

    /// Counters of the last call.
    pub fn last_counters(&self) -> FusionCounters {
        self.counters
    }

    /// The stage without the own fusion's shortcuts (the identical-lists
    /// path and the covariance memo; the same results): the oracle of their
    /// equivalence tests.
    #[doc(hidden)]
    pub fn without_shortcuts(mut self) -> Fusion {
        self.shortcuts = false;
        self
    }

    /// Own-fusion calls since the stage was built whose lists were all the
    /// same and were fused without associating the copies (diagnostics).
    pub fn identical_list_calls(&self) -> u64 {
        self.identical_calls
    }

    /// Own-fusion calls since the stage was built whose association was
    /// answered by the aligned-lists check (diagnostics).
    pub fn aligned_list_calls(&self) -> u64 {
        self.aligned_calls
    }

    /// Since the stage was built: multi-track clusters whose fusion had a
    /// closed-form answer (CI's face check) and clusters that ran the
    /// iterative weight optimiser ([`Fuser::paths`]).
    pub fn fuser_paths(&self) -> (u64, u64) {
        self.fuser.paths()
    }

    fn begin(&mut self, sim_time_s: f64) {
        self.aligned = None;
        self.ctx.gate.m4.gnss_var = 0.0;
        self.sim_time_s = sim_time_s;
        self.counters = FusionCounters::default();
        self.reasons = Reasons::default();
        self.src_keys.clear();
        self.items.clear();
        self.fis.clear();
    }

    fn add_source(&mut self, kind: u32, id: u32, sub: u32) -> u32 {
        self.src_keys.push(SourceKey { kind, id, sub });
        (self.src_keys.len() - 1) as u32
    }

    fn reject(&mut self) {
        self.counters.rejected_tracks += 1;
    }

    /// Intake of one track: checks, temporal alignment, placement, repair.
    #[allow(clippy::too_many_arguments)]
    fn add_track(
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
        let mut cov = if !self.reference && linalg::exactly_symmetric(&t.cov) {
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
        let pd = if self.reference {
            linalg::cholesky(&cov).is_some()
        } else {
            linalg::is_pd(&cov)
        };
        let predicted = temporal && t.time_s < self.sim_time_s - self.cfg.late_tolerance_s;
        let pd_ok = pd && !self.reference && !predicted;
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
    fn push_synthetic(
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

    /// Canonical order, association, fusion; fills `self.out`.
    fn run(&mut self) {
        // Sources ranked by key (equal keys share a rank = one source).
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
        self.canon.clear();
        if self.reference {
            for (i, it) in self.items.iter().enumerate() {
                let r = self.src_rank[it.src as usize] as u64;
                self.canon.push(((r << 32) | it.track_id as u64, i as u32));
            }
            self.canon.sort_unstable();
        } else {
            // Same order as sorting all (key, index) pairs: a stable counting
            // sort by source rank, then each rank's run (in index order) is
            // sorted by (track id, index) only if it is not already.
            let nr = if ns == 0 { 0 } else { rank as usize + 1 };
            self.rank_start.clear();
            self.rank_start.resize(nr + 1, 0);
            for it in &self.items {
                self.rank_start[self.src_rank[it.src as usize] as usize + 1] += 1;
            }
            for k in 0..nr {
                self.rank_start[k + 1] += self.rank_start[k];
            }
            self.fill.clear();
            self.fill.extend_from_slice(&self.rank_start[..nr]);
            self.canon.resize(self.items.len(), (0, 0));
            for (i, it) in self.items.iter().enumerate() {
                let r = self.src_rank[it.src as usize];
                let slot = &mut self.fill[r as usize];
                self.canon[*slot as usize] = (((r as u64) << 32) | it.track_id as u64, i as u32);
                *slot += 1;
            }
            for k in 0..nr {
                let run =
                    &mut self.canon[self.rank_start[k] as usize..self.rank_start[k + 1] as usize];
                if !run.is_sorted() {
                    run.sort_unstable();
                }
            }
        }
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
        if self.fuser.uses_references() {
            self.refs.clear();
            self.refs.extend(self.items.iter().map(|it| it.reference));
            self.fuser
                .set_references(&self.refs, self.ctx.gate.m4.gnss_var);
        }
        self.out.clear();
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
    fn aligned_labels(&mut self, per: usize) -> Option<usize> {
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

    fn member_ref(&self, i: u32) -> MemberRef {
        let it = &self.items[i as usize];
        let k = self.src_keys[it.src as usize];
        MemberRef {
            source_kind: k.kind,
            source_id: k.id,
            sub_source: k.sub,
            track_id: it.track_id,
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

    /// docs/model.md §5: alignment (§5.1), self-report removal via the ego track
    /// when CPMs are present, association (§5.2), fusion (§5.3). Writes
    /// `out` in place (for shared-memory loans); entries past the new counts
    /// are zeroed up to the old counts.
    pub fn fuse_ego(&mut self, input: &EgoInput, out: &mut FusedList) {
        self.begin(input.sim_time_s);
        self.ctx.gate.m4.gnss_var = input.gnss_sigma_m * input.gnss_sigma_m;
        let temporal = self.temporal == Temporal::Timestamp;
        self.counters.input_sources = (input.onboard.len() + input.cpms.len()) as u32;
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
        let var = input.gnss_sigma_m * input.gnss_sigma_m;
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
            if self.cfg.cam {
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
        if !input.cpms.is_empty() {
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
        self.run();
        let (frame, origin, ego_pos) = match self.frame {
            FrameKind::Absolute => (PositionFrame::Absolute, [0.0, 0.0], input.ego_fix),
            FrameKind::EgoRelative => (PositionFrame::EgoRelative, input.ego_fix, [0.0, 0.0]),
        };
        self.write_fused_list(
            input.ego_id,
            input.tick,
            input.sim_time_s,
            frame,
            origin,
            ego_pos,
            out,
        );
    }

    /// Over capacity (more than `MAX_CLUSTERS` clusters or `MAX_MEMBERS`
    /// members): which clusters to keep. A fixed-size object list keeps
    /// what matters most to the vehicle, the objects nearest to it
    /// (`ego_pos`, fusion frame): clusters by increasing distance (ties by
    /// index), each taken if it still fits; the rest are counted in
    /// `overflow`. Written in the usual (canonical) order.
    fn nearest_that_fit(&self, ego_pos: [f64; 2]) -> Vec<bool> {
        let d2 = |c: &OutCluster| {
            let (dx, dy) = (c.state[0] - ego_pos[0], c.state[1] - ego_pos[1]);
            dx * dx + dy * dy
        };
        let mut order: Vec<usize> = (0..self.out.len()).collect();
        order.sort_by(|&a, &b| {
            d2(&self.out[a])
                .total_cmp(&d2(&self.out[b]))
                .then(a.cmp(&b))
        });
        let mut keep = vec![false; self.out.len()];
        let (mut count, mut members) = (0usize, 0usize);
        for k in order {
            let len = self.out[k].len as usize;
            if count < MAX_CLUSTERS && members + len <= MAX_MEMBERS {
                keep[k] = true;
                count += 1;
                members += len;
            }
        }
        keep
    }

    #[allow(clippy::too_many_arguments)]
    fn write_fused_list(
        &mut self,
        host: u32,
        tick: u64,
        sim_time_s: f64,
        frame: PositionFrame,
        origin: [f64; 2],
        ego_pos: [f64; 2],
        out: &mut FusedList,
    ) {
        let old_count = (out.count as usize).min(MAX_CLUSTERS);
        let old_members = (out.member_count as usize).min(MAX_MEMBERS);
        out.header = FrameHeader::new(SourceKind::Fusion, host, tick, sim_time_s);
        out.host_id = host;
        out.frame = frame as u32;
        out._pad = 0;
        out.origin = origin;
        let mut count = 0usize;
        let mut members = 0usize;
        let mut overflow = 0u32;
        let total: usize = self.out.iter().map(|c| c.len as usize).sum();
        let keep = if self.out.len() > MAX_CLUSTERS || total > MAX_MEMBERS {
            self.nearest_that_fit(ego_pos)
        } else {
            Vec::new()
        };
        for (k, c) in self.out.iter().enumerate() {
            let len = c.len as usize;
            if (!keep.is_empty() && !keep[k])
                || count >= MAX_CLUSTERS
                || members + len > MAX_MEMBERS
            {
                overflow += 1;
                continue;
            }
            for (k, &i) in self.cl_members[c.start as usize..c.start as usize + len]
                .iter()
                .enumerate()
            {
                out.members[members + k] = self.member_ref(i);
            }
            out.objects[count] = FusedObject {
                cluster_id: count as u32,
                member_offset: members as u32,
                member_count: len as u32,
                _pad: 0,
                state: c.state,
                cov: c.cov,
            };
            count += 1;
            members += len;
        }
        for o in out.objects[count..old_count.max(count)].iter_mut() {
            *o = bytemuck::Zeroable::zeroed();
        }
        for m in out.members[members..old_members.max(members)].iter_mut() {
            *m = bytemuck::Zeroable::zeroed();
        }
        out.count = count as u32;
        out.member_count = members as u32;
        out.overflow = overflow;
        out.counters = self.counters;
    }

    /// docs/model.md §4.1 content `fused`: a CAV fuses its own sensors'
    /// host-relative lists into one host-relative list (one virtual sensor);
    /// no ego track, no GNSS; temporal alignment ideal (a vehicle's sensors
    /// are synchronised, §2). Output: header [`SourceKind::Fusion`],
    /// `source_id` = host, frame `HostRelative`, one track per cluster with
    /// track id = cluster index, time = `sim_time_s`.
    pub fn fuse_own_sensors(
        &mut self,
        host_id: u32,
        tick: u64,
        sim_time_s: f64,
        lists: &[&TrackList],
        out: &mut TrackList,
    ) {
        self.own_sensors(sim_time_s, lists);
        self.write_track_list(host_id, tick, sim_time_s, out);
    }

    /// [`Fusion::fuse_own_sensors`], also giving for each output track its
    /// input tracks (list index, track index) so evaluation can propagate
    /// truth labels ([`ClusterMembers::majority_labels`]).
    pub fn fuse_own_sensors_with_members(
        &mut self,
        host_id: u32,
        tick: u64,
        sim_time_s: f64,
        lists: &[&TrackList],
        out: &mut TrackList,
        members: &mut ClusterMembers,
    ) {
        self.own_sensors(sim_time_s, lists);
        let n = self.write_track_list(host_id, tick, sim_time_s, out);
        members.offsets.clear();
        members.entries.clear();
        members.offsets.push(0);
        for c in &self.out[..n] {
            for &i in &self.cl_members[c.start as usize..(c.start + c.len) as usize] {
                members.entries.push(self.items[i as usize].input);
            }
            members.offsets.push(members.entries.len() as u32);
        }
    }

    fn own_sensors(&mut self, sim_time_s: f64, lists: &[&TrackList]) {
        self.begin(sim_time_s);
        self.counters.input_sources = lists.len() as u32;
        let use_index = duplicate_sensor_indices(lists);
        if self.shortcuts {
            if self.identical_lists(lists, use_index) {
                self.identical_calls += 1;
                return;
            }
            // declined: start the intake over
            self.begin(sim_time_s);
            self.counters.input_sources = lists.len() as u32;
        }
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
            let place = Placement {
                offset: [0.0; 2],
                extra_var: 0.0,
                origin_vel: [0.0; 2],
                reference: 0,
            };
            if self.reference || !self.shortcuts {
                for (ti, t) in tracks.iter().enumerate() {
                    let r = InputRef {
                        list: li as u32,
                        index: ti as u32,
                    };
                    self.add_track(src, TrackClass::Onboard, t, &place, false, r);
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
                let r = InputRef {
                    list: li as u32,
                    index: ti as u32,
                };
                self.add_own_track(src, t, r, &mut memo[ti]);
            }
            self.cov_memo = memo;
        }
        let per = lists.first().map_or(0, |l| l.tracks().len());
        if self.shortcuts
            && !self.reference
            && lists.len() >= 2
            && self.counters.rejected_tracks == 0
            && lists
                .iter()
                .all(|l| l.tracks().len() == per && l.frame == PositionFrame::HostRelative as u32)
            && self.items.len() == per * lists.len()
            && self.associator.name() == "greedy"
            && self.ctx.gate.kind == GateKind::Euclidean
        {
            self.aligned = Some(per);
        }
        self.run();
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
    fn identical_lists(&mut self, lists: &[&TrackList], use_index: bool) -> bool {
        if lists.len() < 2
            || self.associator.name() != "greedy"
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
        let place = Placement {
            offset: [0.0; 2],
            extra_var: 0.0,
            origin_vel: [0.0; 2],
            reference: 0,
        };
        let sid = |li: usize, l: &TrackList| {
            if use_index {
                li as u32
            } else {
                l.header.sensor_index
            }
        };
        let src = self.add_source(SourceKind::OnboardSensor as u32, sid(0, first), 0);
        for (ti, t) in first.tracks().iter().enumerate() {
            let r = InputRef {
                list: 0,
                index: ti as u32,
            };
            self.add_track(src, TrackClass::Onboard, t, &place, false, r);
        }
        // Each copy pair must pass the gate at cost 0; distinct tracks must
        // cost more than 0 (then all cost-0 pairs are the copy pairs).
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
        if zero_pair {
            return false;
        }
        // Sources by key (all distinct here: distinct sensor indices, or
        // list positions), the first-ranked list's tracks in canonical
        // order (track id, then index).
        let n_lists = lists.len();
        self.src_order.clear();
        self.src_order.extend(0..n_lists as u32);
        self.src_order
            .sort_unstable_by_key(|&li| (sid(li as usize, lists[li as usize]), li));
        let per = self.items.len();
        for li in 1..n_lists {
            let src = self.add_source(SourceKind::OnboardSensor as u32, sid(li, lists[li]), 0);
            for k in 0..per {
                let mut it = self.items[k];
                it.src = src;
                it.input.list = li as u32;
                self.items.push(it);
            }
        }
        let tracks_in = first.tracks().len() as u32;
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
        true
    }

    /// Writes `self.out` as a track list; returns the number written.
    fn write_track_list(
        &mut self,
        host: u32,
        tick: u64,
        sim_time_s: f64,
        out: &mut TrackList,
    ) -> usize {
        let old = (out.count as usize).min(MAX_TRACKS);
        out.header = FrameHeader::new(SourceKind::Fusion, host, tick, sim_time_s);
        out.host_id = host;
        out.frame = PositionFrame::HostRelative as u32;
        let n = self.out.len().min(MAX_TRACKS);
        for (k, c) in self.out[..n].iter().enumerate() {
            out.tracks[k] = Track {
                track_id: k as u32,
                sub_source: 0,
                state: c.state,
                cov: c.cov,
                time_s: sim_time_s,
            };
        }
        for t in out.tracks[n..old.max(n)].iter_mut() {
            *t = bytemuck::Zeroable::zeroed();
        }
        out.count = n as u32;
        out.overflow = (self.out.len() - n) as u32;
        n
    }

    /// Generic entry for the `fuse` command and tests: sources already in
    /// the fusion frame; `ego` enables self-report removal (the ego track
    /// clusters only with CPM tracks and its cluster is dropped). Temporal
    /// alignment is not applied (the sources carry no times).
    pub fn fuse_sources(&mut self, sources: &[Source], ego: Option<EgoTrack>) -> FuseResult {
        self.begin(0.0);
        self.counters.input_sources = sources.len() as u32;
        let place = Placement {
            offset: [0.0; 2],
            extra_var: 0.0,
            origin_vel: [0.0; 2],
            reference: 0,
        };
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
        self.run();
        let clusters = self
            .out
            .iter()
            .map(|c| FusedCluster {
                state: c.state,
                cov: c.cov,
                members: self.cl_members[c.start as usize..(c.start + c.len) as usize]
                    .iter()
                    .map(|&i| self.member_ref(i))
                    .collect(),
            })
            .collect();
        FuseResult {
            clusters,
            counters: self.counters,
            reasons: self.reasons,
        }
    }
}

/// True if two lists share a sensor index (then list positions are used).
fn duplicate_sensor_indices(lists: &[&TrackList]) -> bool {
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
