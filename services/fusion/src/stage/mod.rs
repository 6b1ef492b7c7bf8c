//! The stage behind [`Fusion`]: its inputs, its results and the calls that
//! run one fusion (docs/model.md §5). Each call goes through three steps,
//! one module each:
//! - [`intake`]: validation of the inputs, alignment to the fusion frame
//!   (§5.1) and the canonical order;
//! - [`associate`]: association (§5.2) and the fusion of each cluster
//!   (§5.3);
//! - [`output`]: the fused list written into the ipc-types messages.

mod associate;
mod intake;
mod output;

use ipc_types::{Cpm, FusedList, FusionCounters, MemberRef, PositionFrame, SourceKind, TrackList};

use crate::assoc::{self, AssocContext, Associator};
use crate::config::{FrameKind, FusionConfig, GateKind, LatePolicy, NonPdPolicy, Temporal};
use crate::error::FusionError;
use crate::fuser::{self, FuseInput, Fuser};
use crate::gate::{AssocItem, CandidateSearch, Gate, Mahalanobis4, Pair, PairScratch, TrackClass};
use crate::linalg::{self, M4, V4};

use associate::AlignedBox;
use intake::{CovOutcome, duplicate_sensor_indices};
pub use output::ClusterMembers;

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
    /// The own fusion's shortcuts: identical lists without associating
    /// the copies ([`Fusion::identical_lists`]), the aligned-lists check and
    /// the covariance memo; off only in the equivalence tests.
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
    /// The study's CPM window ([`Fusion::set_cpm_window`]): CPM objects
    /// and CAM tracks placed farther than this from the ego's position in
    /// the fusion frame are not fused (`None`: every one).
    cpm_window_m: Option<f64>,
}

impl Fusion {
    /// Builds the stage; the algorithms are built from the configuration's
    /// names.
    pub fn new(cfg: &FusionConfig) -> Result<Fusion, FusionError> {
        cfg.validate()?;
        Ok(Fusion::with_parts(
            cfg,
            assoc::build(cfg.association),
            fuser::build(cfg.fusion, cfg),
        ))
    }

    /// The stage of a validated `cfg` around the given algorithms.
    fn with_parts(
        cfg: &FusionConfig,
        associator: Box<dyn Associator>,
        fuser: Box<dyn Fuser>,
    ) -> Fusion {
        Fusion {
            frame: cfg.frame,
            ctx: AssocContext {
                gate: Gate {
                    kind: cfg.gate,
                    gate_m: cfg.gate_m,
                    threshold: cfg.mahalanobis_threshold,
                    m4: Mahalanobis4 {
                        threshold: cfg.mahalanobis4_threshold,
                        radius_m: cfg.candidate_radius_m,
                        pos_var_floor: cfg.gate_position_variance_floor,
                        gnss: cfg.gate_gnss,
                        gnss_var: 0.0,
                        floor_m: cfg.gate_floor_m,
                    },
                    self_report_m: cfg.self_report_radius_m,
                },
                search: CandidateSearch::Sweep,
            },
            temporal: cfg.temporal,
            late: cfg.late_policy,
            non_pd: cfg.non_pd,
            associator,
            fuser,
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
            cpm_window_m: None,
            fill: Vec::new(),
            rank_start: Vec::new(),
            pair_buf: Vec::new(),
            pair_scratch: PairScratch::default(),
            rep_buf: Vec::new(),
            refs: Vec::new(),
            cov_memo: Vec::new(),
            shortcuts: true,
            identical_calls: 0,
            aligned: None,
            aligned_calls: 0,
            aligned_slot: Vec::new(),
            aligned_box: Vec::new(),
        }
    }

    /// The stage on the plain implementations (the plain greedy and CI,
    /// without the own fusion's shortcuts): the oracle of the equivalence
    /// tests and the benchmark baseline (same results within round-off;
    /// docs/fusion.md).
    #[cfg(any(test, feature = "testing"))]
    pub fn new_reference(cfg: &FusionConfig) -> Result<Fusion, FusionError> {
        let mut f = Fusion::new(cfg)?;
        f.associator = assoc::build_reference(cfg.association);
        f.fuser = fuser::build_reference(cfg.fusion, cfg);
        Ok(f.without_shortcuts())
    }

    /// The stage with the given candidate search (all pairs: the
    /// benchmark baseline of the sweep).
    #[cfg(any(test, feature = "testing"))]
    pub fn with_candidate_search(mut self, search: CandidateSearch) -> Fusion {
        self.ctx.search = search;
        self
    }

    /// The stage without the own fusion's shortcuts (the identical-lists
    /// path, the aligned-lists check and the covariance memo; the same
    /// results): the oracle of their equivalence tests.
    #[cfg(any(test, feature = "testing"))]
    pub fn without_shortcuts(mut self) -> Fusion {
        self.shortcuts = false;
        self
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

    /// Fuse at the ego only the CPM objects (and CAM tracks) placed within
    /// `radius_m` of the ego's position in the fusion frame (its fix, or
    /// the origin in `ego-relative`); `None` (the default) fuses every one.
    /// The study sets it to the distance beyond which no placed track
    /// reaches a metric (`launcher::Config::cpm_window_m`: the evaluated
    /// region, one gate, one match and ten GNSS sigmas); the received
    /// CPMs and every counter of them are unchanged.
    pub fn set_cpm_window(&mut self, radius_m: Option<f64>) {
        self.cpm_window_m = radius_m;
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

    /// docs/model.md §5: alignment (§5.1), self-report removal via the ego track
    /// when CPMs are present, association (§5.2), fusion (§5.3). Writes
    /// `out` in place (for shared-memory loans); entries past the new counts
    /// are zeroed up to the old counts.
    pub fn fuse_ego(&mut self, input: &EgoInput, out: &mut FusedList) {
        self.begin(input.sim_time_s);
        self.ego_intake(input);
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
        self.write_members(n, members);
    }

    /// The own fusion of `lists` into `self.out`.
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
        self.own_intake(lists, use_index);
        let per = lists.first().map_or(0, |l| l.tracks().len());
        if self.shortcuts
            && lists.len() >= 2
            && self.counters.rejected_tracks == 0
            && lists
                .iter()
                .all(|l| l.tracks().len() == per && l.frame == PositionFrame::HostRelative as u32)
            && self.items.len() == per * lists.len()
            && self.associator.plain_greedy()
            && self.ctx.gate.kind == GateKind::Euclidean
        {
            self.aligned = Some(per);
        }
        self.run();
    }

    /// Generic entry for the `fuse` command and tests: sources already in
    /// the fusion frame; `ego` enables self-report removal (the ego track
    /// clusters only with CPM tracks and its cluster is dropped). Temporal
    /// alignment is not applied (the sources carry no times).
    pub fn fuse_sources(&mut self, sources: &[Source], ego: Option<EgoTrack>) -> FuseResult {
        self.begin(0.0);
        self.sources_intake(sources, ego);
        self.run();
        self.fuse_result()
    }
}
