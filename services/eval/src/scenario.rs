//! Per-tick evaluation of the ego's fused view and its accumulation over
//! ticks and runs (docs/model.md §7).
//!
//! [`evaluate_tick`] turns one tick into a [`TickEval`] (plain per-tick
//! numbers); [`ScenarioAccumulator::add_tick`] adds it as integer counts,
//! exact histograms and fixed-point sums (1e-9 units, `u128`), so that
//! [`ScenarioAccumulator::merge`] is exact, associative and commutative:
//! runs can be merged in any order and the number of jobs never changes a
//! result bit.

use ipc_types::{FusedList, GroundTruthFrame, NO_TRUTH, PositionFrame};
use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use crate::assign::{self, Point};
use crate::config::EvalConfig;
use crate::hist::{DistanceHistogram, Percentiles};

/// One tick of one scenario for the ego.
#[derive(Debug, Clone, Copy)]
pub struct TickInput<'a> {
    /// Ground truth of the tick.
    pub gt: &'a GroundTruthFrame,
    /// The ego's vehicle id (never a ground-truth object).
    pub ego_id: u32,
    /// The ego's fused list, frame `Absolute` (compared with true road
    /// positions) or `EgoRelative` (compared with truth relative to the
    /// ego's TRUE centre), docs/model.md §5.1, §7.
    pub fused: &'a FusedList,
    /// Every track that entered the ego's fusion, after alignment (same
    /// frame as `fused`), with its truth id (`NO_TRUTH` if none);
    /// self-reports excluded by the caller.
    pub aligned_inputs: &'a [AlignedTrack],
    /// Clusters-per-bin range: 0-200 m onboard only, 0-500 m with V2X.
    pub uses_v2x: bool,
}

/// One aligned input track of the ego's fusion with its truth id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignedTrack {
    /// Position x in the fused list's frame, m.
    pub x: f64,
    /// Position y in the fused list's frame, m.
    pub y: f64,
    /// Ground-truth vehicle id, or [`NO_TRUTH`].
    pub truth_id: u32,
}

/// Why a tick could not be evaluated (it is then counted in
/// `invalid_ticks` and contributes nothing else).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TickError {
    /// The ego id is not among the ground-truth vehicles.
    #[error("ego id {ego_id} not found among the {count} ground-truth vehicles")]
    EgoMissing {
        /// The ego id given.
        ego_id: u32,
        /// Vehicles in the frame.
        count: usize,
    },
    /// The fused list's frame is neither `Absolute` (1) nor `EgoRelative` (2).
    #[error(
        "fused list frame {frame} cannot be evaluated: expected 1 (absolute) or 2 (ego-relative)"
    )]
    Frame {
        /// The `frame` field found.
        frame: u32,
    },
}

/// The numbers of one evaluated tick.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TickEval {
    /// Whether the ego fused V2X (selects the clusters-per-bin range).
    pub uses_v2x: bool,
    /// Ground-truth vehicles per distance bin.
    pub truth: Vec<u32>,
    /// Of those, matched by the constrained (OAR) assignment.
    pub matched: Vec<u32>,
    /// Of those, paired under the threshold by the unconstrained assignment
    /// (all zero unless `eval.unconstrained`).
    pub matched_unconstrained: Vec<u32>,
    /// Fused objects whose position lies in each bin.
    pub clusters: Vec<u32>,
    /// Localisation errors of the aligned inputs with a known truth, m.
    pub loc_errors_m: Vec<f64>,
    /// Aligned inputs whose truth id is not in the ground truth (skipped).
    pub loc_unlabelled: u32,
    /// Fused objects within the region matched to no truth.
    pub ghosts: u32,
    /// Truths within the region matched to no fused object.
    pub misses: u32,
    /// GOSPA over the region.
    pub gospa: assign::Gospa,
    /// 4-D NEES of each matched fused object with its truth in the region.
    pub nees: Vec<f64>,
    /// Matched objects whose covariance is not positive definite (skipped).
    pub nees_skipped: u32,
}

fn frame_origin(t: &TickInput, ego: Point) -> Result<Point, TickError> {
    match PositionFrame::from_u32(t.fused.frame) {
        Some(PositionFrame::Absolute) => Ok(ego),
        Some(PositionFrame::EgoRelative) => Ok([0.0, 0.0]),
        _ => Err(TickError::Frame {
            frame: t.fused.frame,
        }),
    }
}

fn norm(p: Point) -> f64 {
    (p[0] * p[0] + p[1] * p[1]).sqrt()
}

/// Evaluates one tick. Every position is first moved to the evaluation
/// frame: relative to the ego's TRUE centre (truth: road position minus the
/// ego's; `Absolute` lists likewise; `EgoRelative` lists as they are).
pub fn evaluate_tick(cfg: &EvalConfig, t: &TickInput) -> Result<TickEval, TickError> {
    let mut s = EvalScratch::default();
    evaluate_tick_with(cfg, t, &mut s)?;
    Ok(s.eval)
}

/// The working buffers of [`evaluate_tick_with`]: kept by the caller (the
/// pipeline's `EvalStage`) from tick to tick, so that once they have grown
/// to the study's sizes a tick allocates nothing in the evaluation. Every buffer is cleared or
/// overwritten before it is read: a reused scratch gives exactly what a
/// fresh one gives.
#[derive(Debug, Default)]
pub struct EvalScratch {
    truth_pos: Vec<Point>,
    truth_idx: Vec<usize>,
    truth_d: Vec<f64>,
    fused_pos: Vec<Point>,
    pairs: Vec<(usize, usize, f64)>,
    region_pairs: Vec<(usize, usize, f64)>,
    matches: Vec<Option<usize>>,
    unconstrained: Vec<Option<usize>>,
    fused_matched: Vec<bool>,
    region_fused: Vec<Point>,
    fused_new: Vec<usize>,
    region_truth: Vec<Point>,
    truth_new: Vec<usize>,
    lookup_table: Vec<u32>,
    lookup_sorted: Vec<(u32, usize)>,
    assign: assign::AssignScratch,
    eval: TickEval,
}

impl TickEval {
    /// Every field back to its value in a fresh evaluation (`nb` zeroed
    /// bins), the vectors' capacity kept. Written as a full destructuring
    /// so that a new field cannot be forgotten here.
    fn reset(&mut self, uses_v2x: bool, nb: usize) {
        let TickEval {
            uses_v2x: v2x,
            truth,
            matched,
            matched_unconstrained,
            clusters,
            loc_errors_m,
            loc_unlabelled,
            ghosts,
            misses,
            gospa,
            nees,
            nees_skipped,
        } = self;
        *v2x = uses_v2x;
        for bins in [truth, matched, matched_unconstrained, clusters] {
            bins.clear();
            bins.resize(nb, 0);
        }
        loc_errors_m.clear();
        *loc_unlabelled = 0;
        *ghosts = 0;
        *misses = 0;
        *gospa = assign::Gospa::default();
        nees.clear();
        *nees_skipped = 0;
    }
}

/// [`evaluate_tick`] in caller-owned buffers: the same steps on the same
/// values (only the buffers outlive the call), so the same [`TickEval`],
/// returned borrowed from `s`.
pub fn evaluate_tick_with<'s>(
    cfg: &EvalConfig,
    t: &TickInput,
    s: &'s mut EvalScratch,
) -> Result<&'s TickEval, TickError> {
    let vehicles = t.gt.vehicles();
    let ego = vehicles
        .iter()
        .find(|v| v.id == t.ego_id)
        .ok_or(TickError::EgoMissing {
            ego_id: t.ego_id,
            count: vehicles.len(),
        })?;
    let ego_pos = [ego.x, ego.y];
    let origin = frame_origin(t, ego_pos)?;
    let EvalScratch {
        truth_pos,
        truth_idx,
        truth_d,
        fused_pos,
        pairs,
        region_pairs,
        matches: m,
        unconstrained: mu,
        fused_matched,
        region_fused,
        fused_new,
        region_truth,
        truth_new,
        lookup_table,
        lookup_sorted,
        assign: scratch,
        eval: out,
    } = s;
    out.reset(t.uses_v2x, cfg.n_bins());
    let bins = cfg.bins();

    // Ground truth within the truth range: every vehicle except the ego
    // (with its distance from the ego, used below).
    truth_pos.clear();
    truth_idx.clear();
    truth_d.clear();
    for (k, v) in vehicles.iter().enumerate() {
        if v.id == t.ego_id {
            continue;
        }
        let p = [v.x - ego_pos[0], v.y - ego_pos[1]];
        let d = norm(p);
        if d < cfg.truth_range_m {
            truth_pos.push(p);
            truth_idx.push(k);
            truth_d.push(d);
        }
    }
    let objects = t.fused.objects();
    fused_pos.clear();
    fused_pos.extend(
        objects
            .iter()
            .map(|o| [o.state[0] - origin[0], o.state[1] - origin[1]]),
    );

    // OAR, both assignments (fused anywhere, truth within the range).
    assign::near_pairs_into(truth_pos, fused_pos, cfg.match_threshold_m, scratch, pairs);
    assign::constrained_from_pairs_into(truth_pos, fused_pos, pairs, scratch, m);
    if cfg.unconstrained {
        assign::unconstrained_into(truth_pos, fused_pos, scratch, mu);
    } else {
        mu.clear();
    }
    fused_matched.clear();
    fused_matched.resize(fused_pos.len(), false);
    for (i, p) in truth_pos.iter().enumerate() {
        let d = truth_d[i];
        if let Some(j) = m[i] {
            fused_matched[j] = true;
        }
        if let Some(b) = bins.bin_of(d) {
            out.truth[b] += 1;
            if m[i].is_some() {
                out.matched[b] += 1;
            }
            if let Some(&Some(j)) = mu.get(i) {
                let dx = fused_pos[j][0] - p[0];
                let dy = fused_pos[j][1] - p[1];
                if (dx * dx + dy * dy).sqrt() < cfg.match_threshold_m {
                    out.matched_unconstrained[b] += 1;
                }
            }
        }
        if d < cfg.region_m {
            match m[i] {
                None => out.misses += 1,
                Some(j) => {
                    let v = &vehicles[truth_idx[i]];
                    let truth_state = [p[0], p[1], v.vx, v.vy];
                    match nees(
                        &objects[j].state,
                        &objects[j].cov,
                        &fused_pos[j],
                        &truth_state,
                    ) {
                        Some(e) => out.nees.push(e),
                        None => out.nees_skipped += 1,
                    }
                }
            }
        }
    }

    // Clusters per bin, ghosts; GOSPA over the region.
    // GOSPA's own pairs: when c is the match threshold they are the OAR
    // pairs restricted to the region (`assign::restrict_pairs`: the same
    // list `near_pairs` would build), else searched again.
    const DROPPED: usize = usize::MAX;
    region_fused.clear();
    fused_new.clear();
    fused_new.resize(fused_pos.len(), DROPPED);
    for (j, p) in fused_pos.iter().enumerate() {
        let d = norm(*p);
        if let Some(b) = bins.bin_of(d) {
            out.clusters[b] += 1;
        }
        if d < cfg.region_m {
            fused_new[j] = region_fused.len();
            region_fused.push(*p);
            if !fused_matched[j] {
                out.ghosts += 1;
            }
        }
    }
    region_truth.clear();
    truth_new.clear();
    truth_new.resize(truth_pos.len(), DROPPED);
    for (i, p) in truth_pos.iter().enumerate() {
        if truth_d[i] < cfg.region_m {
            truth_new[i] = region_truth.len();
            region_truth.push(*p);
        }
    }
    if cfg.gospa_c_m == cfg.match_threshold_m {
        assign::restrict_pairs_into(pairs, truth_new, fused_new, region_pairs);
    } else {
        assign::near_pairs_into(
            region_truth,
            region_fused,
            cfg.gospa_c_m,
            scratch,
            region_pairs,
        );
    }
    out.gospa = assign::gospa_from_pairs_with(
        region_truth,
        region_fused,
        region_pairs,
        cfg.gospa_c_m,
        cfg.gospa_p,
        scratch,
    );

    // Localisation error before fusion: every aligned input whose truth
    // lies in the evaluated region (less than `max_distance_m` from the
    // ego's true centre, the OAR bins' range), so that the population does
    // not depend on which CAVs were simulated farther out.
    let lookup = VehicleLookup::new(vehicles, lookup_table, lookup_sorted);
    for a in t.aligned_inputs {
        if a.truth_id == NO_TRUTH {
            continue;
        }
        match lookup.find(a.truth_id) {
            Some(k) => {
                let v = &vehicles[k];
                let (tx, ty) = (v.x - ego_pos[0], v.y - ego_pos[1]);
                if (tx * tx + ty * ty).sqrt() >= cfg.max_distance_m {
                    continue;
                }
                let dx = a.x - origin[0] - tx;
                let dy = a.y - origin[1] - ty;
                let e = (dx * dx + dy * dy).sqrt();
                if e.is_finite() {
                    out.loc_errors_m.push(e);
                } else {
                    out.loc_unlabelled += 1;
                }
            }
            None => out.loc_unlabelled += 1,
        }
    }
    Ok(out)
}

/// Frame position by vehicle id: a dense table when the ids are unique and
/// small (the world and SUMO numbering), else a sorted list searched by
/// bisection (the original path; with duplicate ids it finds the entry
/// the sorted search finds). Both give the same vehicle for unique ids.
/// Built in caller-owned buffers (reused from tick to tick).
enum VehicleLookup<'b> {
    Dense(&'b [u32]),
    Sorted(&'b [(u32, usize)]),
}

impl<'b> VehicleLookup<'b> {
    fn new(
        vehicles: &[ipc_types::VehicleState],
        table: &'b mut Vec<u32>,
        ids: &'b mut Vec<(u32, usize)>,
    ) -> VehicleLookup<'b> {
        const EMPTY: u32 = u32::MAX;
        let max = vehicles.iter().map(|v| v.id).max().unwrap_or(0) as usize;
        if max < 4 * vehicles.len() + 1024 {
            table.clear();
            table.resize(max + 1, EMPTY);
            let mut unique = true;
            for (k, v) in vehicles.iter().enumerate() {
                let slot = &mut table[v.id as usize];
                unique &= *slot == EMPTY;
                *slot = k as u32;
            }
            if unique {
                return VehicleLookup::Dense(table);
            }
        }
        ids.clear();
        ids.extend(vehicles.iter().enumerate().map(|(k, v)| (v.id, k)));
        ids.sort_unstable();
        VehicleLookup::Sorted(ids)
    }

    fn find(&self, id: u32) -> Option<usize> {
        match self {
            VehicleLookup::Dense(t) => t
                .get(id as usize)
                .filter(|&&k| k != u32::MAX)
                .map(|&k| k as usize),
            VehicleLookup::Sorted(ids) => ids
                .binary_search_by_key(&id, |e| e.0)
                .ok()
                .map(|pos| ids[pos].1),
        }
    }
}

/// 4-D NEES `e' P^-1 e` with `e` = fused state (position in the evaluation
/// frame) minus truth state; `None` if `P` is not positive definite or the
/// result is not finite.
fn nees(state: &[f64; 4], cov: &[f64; 16], pos: &Point, truth: &[f64; 4]) -> Option<f64> {
    let p = Matrix4::from_row_slice(cov);
    let p = (p + p.transpose()) * 0.5;
    let chol = p.cholesky()?;
    let e = Vector4::new(
        pos[0] - truth[0],
        pos[1] - truth[1],
        state[2] - truth[2],
        state[3] - truth[3],
    );
    let v = e.dot(&chol.solve(&e));
    (v.is_finite() && v >= 0.0).then_some(v)
}

/// Fixed-point scale of the accumulated real sums (1e-9 units).
const FIXED: f64 = 1e9;

/// A non-negative real as fixed point (saturating at 1e20 units of 1).
fn fixed(v: f64) -> u128 {
    if v.is_nan() || v <= 0.0 {
        return 0;
    }
    (v.min(1e20) * FIXED).round() as u128
}

fn unfixed(v: u128) -> f64 {
    v as f64 / FIXED
}

fn add_into(dst: &mut Vec<u64>, src: impl IntoIterator<Item = u64>) {
    for (k, v) in src.into_iter().enumerate() {
        if dst.len() <= k {
            dst.resize(k + 1, 0);
        }
        dst[k] += v;
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { 0.0 }
}

/// Accumulated results of one scenario (and noise level) over ticks and
/// runs. Mergeable and order-independent: integer counts, an exact
/// histogram and fixed-point sums only.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioAccumulator {
    /// Ticks evaluated.
    pub ticks: u64,
    /// Ticks that could not be evaluated ([`TickError`]).
    pub invalid_ticks: u64,
    truth: Vec<u64>,
    matched: Vec<u64>,
    matched_unconstrained: Vec<u64>,
    clusters_onboard: Vec<u64>,
    ticks_onboard: u64,
    clusters_v2x: Vec<u64>,
    ticks_v2x: u64,
    loc: DistanceHistogram,
    loc_unlabelled: u64,
    ghosts: u64,
    misses: u64,
    gospa_total: u128,
    gospa_localisation: u128,
    gospa_missed: u128,
    gospa_false: u128,
    nees_sum: u128,
    nees_count: u64,
    nees_skipped: u64,
}

impl ScenarioAccumulator {
    /// Evaluates one tick and adds it; a tick that cannot be evaluated is
    /// counted in `invalid_ticks` (see [`Self::try_add_tick`] for the error).
    pub fn add_tick(&mut self, cfg: &EvalConfig, t: &TickInput) {
        if self.try_add_tick(cfg, t).is_err() {
            self.invalid_ticks += 1;
        }
    }

    /// Evaluates one tick and adds it; on error nothing is added.
    pub fn try_add_tick(&mut self, cfg: &EvalConfig, t: &TickInput) -> Result<(), TickError> {
        self.try_add_tick_with(cfg, t, &mut EvalScratch::default())
    }

    /// [`Self::add_tick`] with the evaluation's buffers in `s` (reused from
    /// tick to tick; the same result as fresh buffers).
    pub fn add_tick_with(&mut self, cfg: &EvalConfig, t: &TickInput, s: &mut EvalScratch) {
        if self.try_add_tick_with(cfg, t, s).is_err() {
            self.invalid_ticks += 1;
        }
    }

    /// [`Self::try_add_tick`] with the evaluation's buffers in `s`.
    pub fn try_add_tick_with(
        &mut self,
        cfg: &EvalConfig,
        t: &TickInput,
        s: &mut EvalScratch,
    ) -> Result<(), TickError> {
        let e = evaluate_tick_with(cfg, t, s)?;
        self.add_eval(e);
        Ok(())
    }

    /// Adds an already evaluated tick.
    pub fn add_eval(&mut self, e: &TickEval) {
        self.ticks += 1;
        add_into(&mut self.truth, e.truth.iter().map(|&v| u64::from(v)));
        add_into(&mut self.matched, e.matched.iter().map(|&v| u64::from(v)));
        add_into(
            &mut self.matched_unconstrained,
            e.matched_unconstrained.iter().map(|&v| u64::from(v)),
        );
        let clusters = e.clusters.iter().map(|&v| u64::from(v));
        if e.uses_v2x {
            add_into(&mut self.clusters_v2x, clusters);
            self.ticks_v2x += 1;
        } else {
            add_into(&mut self.clusters_onboard, clusters);
            self.ticks_onboard += 1;
        }
        self.loc.record_all(&e.loc_errors_m);
        self.loc_unlabelled += u64::from(e.loc_unlabelled);
        self.ghosts += u64::from(e.ghosts);
        self.misses += u64::from(e.misses);
        self.gospa_total += fixed(e.gospa.total);
        self.gospa_localisation += fixed(e.gospa.localisation);
        self.gospa_missed += fixed(e.gospa.missed);
        self.gospa_false += fixed(e.gospa.false_);
        for &v in &e.nees {
            self.nees_sum += fixed(v);
        }
        self.nees_count += e.nees.len() as u64;
        self.nees_skipped += u64::from(e.nees_skipped);
    }

    /// Adds everything `other` accumulated (exact; any order gives the same
    /// result).
    pub fn merge(&mut self, other: &ScenarioAccumulator) {
        self.ticks += other.ticks;
        self.invalid_ticks += other.invalid_ticks;
        add_into(&mut self.truth, other.truth.iter().copied());
        add_into(&mut self.matched, other.matched.iter().copied());
        add_into(
            &mut self.matched_unconstrained,
            other.matched_unconstrained.iter().copied(),
        );
        add_into(
            &mut self.clusters_onboard,
            other.clusters_onboard.iter().copied(),
        );
        add_into(&mut self.clusters_v2x, other.clusters_v2x.iter().copied());
        self.ticks_onboard += other.ticks_onboard;
        self.ticks_v2x += other.ticks_v2x;
        self.loc.merge(&other.loc);
        self.loc_unlabelled += other.loc_unlabelled;
        self.ghosts += other.ghosts;
        self.misses += other.misses;
        self.gospa_total += other.gospa_total;
        self.gospa_localisation += other.gospa_localisation;
        self.gospa_missed += other.gospa_missed;
        self.gospa_false += other.gospa_false;
        self.nees_sum += other.nees_sum;
        self.nees_count += other.nees_count;
        self.nees_skipped += other.nees_skipped;
    }

    /// Makes room for localisation errors up to `max_m` metres, so that
    /// recording them allocates nothing (see
    /// [`DistanceHistogram::reserve_up_to`]); changes no result.
    pub fn reserve_loc_errors_up_to(&mut self, max_m: f64) {
        self.loc.reserve_up_to(max_m);
    }

    /// The metrics (denominators of 0 give 0, with the count alongside).
    pub fn finish(&self, cfg: &EvalConfig) -> ScenarioMetrics {
        let nb = cfg.n_bins();
        let at = |v: &Vec<u64>, k: usize| v.get(k).copied().unwrap_or(0);
        let oar = (0..nb)
            .map(|k| {
                let truth = at(&self.truth, k);
                let matched = at(&self.matched, k);
                let mu = at(&self.matched_unconstrained, k);
                OarBin {
                    bin_m: cfg.bin_edges(k),
                    oar: ratio(matched as f64, truth as f64),
                    oar_unconstrained: cfg.unconstrained.then(|| ratio(mu as f64, truth as f64)),
                    matched,
                    matched_unconstrained: cfg.unconstrained.then_some(mu),
                    truth,
                }
            })
            .collect();
        let ticks = self.ticks as f64;
        let sum_bins = |v: &Vec<u64>, n: usize| (0..n).map(|k| at(v, k)).sum::<u64>() as f64;
        let nb_on = cfg.cluster_bins(false);
        let nb_v2x = cfg.cluster_bins(true);
        let clusters_per_bin = ratio(
            sum_bins(&self.clusters_onboard, nb_on) / nb_on as f64
                + sum_bins(&self.clusters_v2x, nb_v2x) / nb_v2x as f64,
            ticks,
        );
        let clusters = (0..nb)
            .map(|k| ClusterBin {
                bin_m: cfg.bin_edges(k),
                clusters_per_tick: ratio(
                    (at(&self.clusters_onboard, k) + at(&self.clusters_v2x, k)) as f64,
                    ticks,
                ),
            })
            .collect();
        let loc = unfixed(self.gospa_localisation);
        let missed = unfixed(self.gospa_missed);
        let false_ = unfixed(self.gospa_false);
        let nees_sum = unfixed(self.nees_sum);
        ScenarioMetrics {
            oar,
            loc_error_m: self.loc.percentiles(),
            clusters_per_bin,
            clusters,
            ghosts_per_tick: ratio(self.ghosts as f64, ticks),
            misses_per_tick: ratio(self.misses as f64, ticks),
            gospa: GospaMetrics {
                total: ratio(unfixed(self.gospa_total), ticks),
                localisation: ratio(loc, ticks),
                missed: ratio(missed, ticks),
                false_: ratio(false_, ticks),
                total_p: ratio(loc + missed + false_, ticks),
            },
            anees: ratio(nees_sum, 4.0 * self.nees_count as f64),
            mean_nees: ratio(nees_sum, self.nees_count as f64),
            nees_count: self.nees_count,
            nees_skipped: self.nees_skipped,
            ticks: self.ticks,
            invalid_ticks: self.invalid_ticks,
            loc_unlabelled: self.loc_unlabelled,
        }
    }
}

/// OAR of one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OarBin {
    /// Bin edges `[lo, hi)`, m from the ego's true centre.
    pub bin_m: [f64; 2],
    /// Constrained OAR: `matched / truth` (0 when `truth` is 0).
    pub oar: f64,
    /// Unconstrained OAR: `matched_unconstrained / truth` (0 when `truth` is
    /// 0); only with `eval.unconstrained`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oar_unconstrained: Option<f64>,
    /// Truth-tick pairs in the bin matched by the constrained assignment.
    pub matched: u64,
    /// Truth-tick pairs paired under the threshold by the unconstrained
    /// one; only with `eval.unconstrained`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matched_unconstrained: Option<u64>,
    /// Truth-tick pairs in the bin.
    pub truth: u64,
}

/// Fused objects per tick in one bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClusterBin {
    /// Bin edges `[lo, hi)`, m.
    pub bin_m: [f64; 2],
    /// Fused objects in the bin per tick.
    pub clusters_per_tick: f64,
}

/// GOSPA averaged over ticks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GospaMetrics {
    /// Mean over ticks of the per-tick GOSPA distance, m.
    pub total: f64,
    /// Mean over ticks of the localisation part `sum d^p`, m^p (m² at p = 2).
    pub localisation: f64,
    /// Mean over ticks of the missed part `c^p / 2 * misses`, m^p.
    pub missed: f64,
    /// Mean over ticks of the false part `c^p / 2 * false`, m^p.
    #[serde(rename = "false")]
    pub false_: f64,
    /// Mean over ticks of GOSPA^p = localisation + missed + false, m^p.
    pub total_p: f64,
}

/// The metrics of one scenario (docs/model.md §7); the campaign adds
/// `"scenario"` and `"noise"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioMetrics {
    /// OAR per distance bin.
    pub oar: Vec<OarBin>,
    /// Localisation error before fusion: percentiles over all aligned
    /// inputs with a truth (0 with `count` 0 when there were none).
    pub loc_error_m: Percentiles,
    /// Fused objects per bin per tick, averaged over the bins considered
    /// (0-200 m onboard only, 0-500 m with V2X).
    pub clusters_per_bin: f64,
    /// Fused objects per tick in every bin.
    pub clusters: Vec<ClusterBin>,
    /// Fused objects within the region matched to no truth, per tick.
    pub ghosts_per_tick: f64,
    /// Truths within the region matched to no fused object, per tick.
    pub misses_per_tick: f64,
    /// GOSPA (c, p, alpha = 2) over the region.
    pub gospa: GospaMetrics,
    /// Average NEES per dimension (Li and Bar-Shalom's ANEES; 1 when
    /// consistent) of the matched fused objects in the region.
    pub anees: f64,
    /// Average 4-D NEES (4 when consistent).
    pub mean_nees: f64,
    /// Matched objects that entered the NEES.
    pub nees_count: u64,
    /// Matched objects whose covariance was not positive definite.
    pub nees_skipped: u64,
    /// Ticks evaluated.
    pub ticks: u64,
    /// Ticks that could not be evaluated.
    pub invalid_ticks: u64,
    /// Aligned inputs whose truth id was not in the ground truth.
    pub loc_unlabelled: u64,
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use ipc_types::{FLAG_CAV, FLAG_EGO, FusedObject, VehicleState};

    pub(crate) const EGO: u32 = 7;
    pub(crate) const EGO_POS: Point = [2000.0, 1.75];

    /// Ground truth with the ego at `EGO_POS` and the others at
    /// `(id, dx, dy, vx, vy)` relative to it.
    pub(crate) fn gt(others: &[(u32, f64, f64, f64, f64)]) -> Box<GroundTruthFrame> {
        let mut g = bytemuck::zeroed_box::<GroundTruthFrame>();
        let mut push = |id, flags, x, y, vx, vy| {
            let k = g.count as usize;
            g.vehicles[k] = VehicleState {
                id,
                flags,
                x,
                y,
                vx,
                vy,
                length: 4.5,
                width: 1.8,
                ..bytemuck::Zeroable::zeroed()
            };
            g.count += 1;
        };
        push(EGO, FLAG_CAV | FLAG_EGO, EGO_POS[0], EGO_POS[1], 30.0, 0.0);
        for &(id, dx, dy, vx, vy) in others {
            push(id, FLAG_CAV, EGO_POS[0] + dx, EGO_POS[1] + dy, vx, vy);
        }
        g.ego_id = EGO;
        g
    }

    /// A fused list in `frame` with objects `(x, y, vx, vy, var_pos, var_vel)`.
    fn fused(frame: PositionFrame, objs: &[(f64, f64, f64, f64, f64, f64)]) -> Box<FusedList> {
        let mut f = bytemuck::zeroed_box::<FusedList>();
        f.frame = frame as u32;
        f.host_id = EGO;
        for (k, &(x, y, vx, vy, vp, vv)) in objs.iter().enumerate() {
            let mut cov = [0.0; 16];
            cov[0] = vp;
            cov[5] = vp;
            cov[10] = vv;
            cov[15] = vv;
            f.objects[k] = FusedObject {
                cluster_id: k as u32,
                state: [x, y, vx, vy],
                cov,
                ..bytemuck::Zeroable::zeroed()
            };
        }
        f.count = objs.len() as u32;
        f
    }

    fn abs(dx: f64, dy: f64, vx: f64, vy: f64) -> (f64, f64, f64, f64, f64, f64) {
        (EGO_POS[0] + dx, EGO_POS[1] + dy, vx, vy, 1.0, 1.0)
    }

    fn input<'a>(
        g: &'a GroundTruthFrame,
        f: &'a FusedList,
        a: &'a [AlignedTrack],
        v2x: bool,
    ) -> TickInput<'a> {
        TickInput {
            gt: g,
            ego_id: EGO,
            fused: f,
            aligned_inputs: a,
            uses_v2x: v2x,
        }
    }

    /// Truths at 10 m (bin 0), exactly 50 m (bin 1), 499.9 m (bin 9) and
    /// exactly 500 m (no bin, outside the region, inside the truth range).
    fn scene() -> Box<GroundTruthFrame> {
        gt(&[
            (1, 10.0, 0.0, 30.0, 0.0),
            (2, 50.0, 0.0, 30.0, 0.0),
            (3, 499.9, 0.0, 30.0, 0.0),
            (4, 500.0, 0.0, 30.0, 0.0),
        ])
    }

    #[test]
    fn ego_excluded_bins_ghosts_misses_gospa() {
        let g = scene();
        // A self-report at the ego's own position (the ego is no truth: a
        // ghost), a match 1 m from truth 1, a match for truth 4 at 500.5 m
        // (outside the region: neither ghost nor in a bin).
        let f = fused(
            PositionFrame::Absolute,
            &[
                abs(0.0, 0.0, 30.0, 0.0),
                abs(11.0, 0.0, 30.0, 0.0),
                abs(500.5, 0.0, 30.0, 0.0),
            ],
        );
        let cfg = EvalConfig::default();
        let e = evaluate_tick(&cfg, &input(&g, &f, &[], true)).unwrap();
        assert_eq!(e.truth, vec![1, 1, 0, 0, 0, 0, 0, 0, 0, 1]);
        assert_eq!(e.matched, vec![1, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        // Off by default: not computed.
        assert_eq!(e.matched_unconstrained, vec![0; 10]);
        // The literal reading pairs truth 1 with the self-report ghost
        // (10 + 39 m beats 1 + 50 m) and counts no match under 5 m; truth
        // 0 keeps its match.
        let on = EvalConfig {
            unconstrained: true,
            ..EvalConfig::default()
        };
        let u = evaluate_tick(&on, &input(&g, &f, &[], true)).unwrap();
        assert_eq!(u, e);
        assert_eq!(e.clusters, vec![2, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!((e.ghosts, e.misses), (1, 2));
        // Region: truths 1, 2, 3; estimates: the ghost and the match.
        // 1^2 + 12.5 * (2 missed + 1 false) = 38.5.
        assert_eq!(
            (e.gospa.pairs, e.gospa.n_missed, e.gospa.n_false),
            (1, 2, 1)
        );
        assert!((e.gospa.total - 38.5f64.sqrt()).abs() < 1e-9);
        // Without the ego's exclusion the self-report would have matched.
        assert_eq!(e.nees.len(), 1);
    }

    #[test]
    fn ego_relative_frame_compares_with_truth_relative_to_true_centre() {
        let g = scene();
        let cfg = EvalConfig::default();
        let fa = fused(
            PositionFrame::Absolute,
            &[abs(0.0, 0.0, 30.0, 0.0), abs(11.0, 0.0, 30.0, 0.0)],
        );
        let fr = fused(
            PositionFrame::EgoRelative,
            &[
                (0.0, 0.0, 30.0, 0.0, 1.0, 1.0),
                (11.0, 0.0, 30.0, 0.0, 1.0, 1.0),
            ],
        );
        let aligned_abs = [AlignedTrack {
            x: EGO_POS[0] + 10.3,
            y: EGO_POS[1] + 0.4,
            truth_id: 1,
        }];
        let aligned_rel = [AlignedTrack {
            x: 10.3,
            y: 0.4,
            truth_id: 1,
        }];
        let ea = evaluate_tick(&cfg, &input(&g, &fa, &aligned_abs, true)).unwrap();
        let er = evaluate_tick(&cfg, &input(&g, &fr, &aligned_rel, true)).unwrap();
        assert_eq!(ea.matched, er.matched);
        assert_eq!((ea.ghosts, ea.misses), (er.ghosts, er.misses));
        assert!((ea.gospa.total - er.gospa.total).abs() < 1e-9);
        assert!((ea.loc_errors_m[0] - 0.5).abs() < 1e-9);
        assert!((er.loc_errors_m[0] - 0.5).abs() < 1e-12);
        // A host-relative list cannot be evaluated; the tick is counted.
        let mut fh = fused(PositionFrame::Absolute, &[]);
        fh.frame = PositionFrame::HostRelative as u32;
        assert_eq!(
            evaluate_tick(&cfg, &input(&g, &fh, &[], true)),
            Err(TickError::Frame { frame: 0 })
        );
        let mut acc = ScenarioAccumulator::default();
        acc.add_tick(&cfg, &input(&g, &fh, &[], true));
        let m = acc.finish(&cfg);
        assert_eq!((m.ticks, m.invalid_ticks), (0, 1));
        assert_eq!(m.ghosts_per_tick, 0.0);
    }

    #[test]
    fn localisation_error_labels() {
        let g = scene();
        let cfg = EvalConfig::default();
        let f = fused(PositionFrame::Absolute, &[]);
        let a = [
            AlignedTrack {
                x: EGO_POS[0] + 10.0,
                y: EGO_POS[1] + 0.3,
                truth_id: 1,
            },
            AlignedTrack {
                x: EGO_POS[0] + 50.4,
                y: EGO_POS[1],
                truth_id: 2,
            },
            AlignedTrack {
                x: 0.0,
                y: 0.0,
                truth_id: NO_TRUTH,
            },
            AlignedTrack {
                x: 0.0,
                y: 0.0,
                truth_id: 999,
            },
            // Truth 3 at 499.9 m is in the evaluated region, truth 4 at
            // 500 m is not (max_distance_m = 500, half-open): the latter
            // is neither an error nor unlabelled.
            AlignedTrack {
                x: EGO_POS[0] + 499.9,
                y: EGO_POS[1] + 0.5,
                truth_id: 3,
            },
            AlignedTrack {
                x: EGO_POS[0] + 500.0,
                y: EGO_POS[1] + 2.0,
                truth_id: 4,
            },
        ];
        let e = evaluate_tick(&cfg, &input(&g, &f, &a, false)).unwrap();
        assert_eq!(e.loc_errors_m.len(), 3);
        assert!((e.loc_errors_m[2] - 0.5).abs() < 1e-9);
        assert!((e.loc_errors_m[0] - 0.3).abs() < 1e-9);
        assert!((e.loc_errors_m[1] - 0.4).abs() < 1e-9);
        assert_eq!(e.loc_unlabelled, 1);
        // No fused objects: every truth in the region is missed.
        assert_eq!((e.ghosts, e.misses), (0, 3));
        assert!((e.gospa.total - (12.5f64 * 3.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn nees_hand_computation() {
        // Error (2, 0, 1, 0) with P = diag(4, 4, 1, 1): NEES = 4/4 + 1/1 = 2.
        let g = gt(&[(1, 10.0, 0.0, 30.0, 0.0)]);
        let f = fused(
            PositionFrame::Absolute,
            &[(EGO_POS[0] + 12.0, EGO_POS[1], 31.0, 0.0, 4.0, 1.0)],
        );
        let cfg = EvalConfig::default();
        let mut acc = ScenarioAccumulator::default();
        acc.add_tick(&cfg, &input(&g, &f, &[], false));
        let m = acc.finish(&cfg);
        assert!((m.mean_nees - 2.0).abs() < 1e-9);
        assert!((m.anees - 0.5).abs() < 1e-9);
        assert_eq!(m.nees_count, 1);
        // Not positive definite: skipped and counted.
        let f = fused(
            PositionFrame::Absolute,
            &[(EGO_POS[0] + 12.0, EGO_POS[1], 31.0, 0.0, 0.0, 1.0)],
        );
        let e = evaluate_tick(&cfg, &input(&g, &f, &[], false)).unwrap();
        assert_eq!((e.nees.len(), e.nees_skipped), (0, 1));
    }

    #[test]
    fn clusters_per_bin_ranges() {
        // Onboard: 4 objects in 0-200 m averaged over 4 bins = 1 per bin;
        // one at 300 m does not count. With V2X: 5 objects over 10 bins.
        let g = gt(&[]);
        let cfg = EvalConfig::default();
        let objs = [
            abs(10.0, 0.0, 0.0, 0.0),
            abs(60.0, 0.0, 0.0, 0.0),
            abs(-120.0, 0.0, 0.0, 0.0),
            abs(199.0, 0.0, 0.0, 0.0),
            abs(300.0, 0.0, 0.0, 0.0),
        ];
        let f = fused(PositionFrame::Absolute, &objs);
        let mut on = ScenarioAccumulator::default();
        on.add_tick(&cfg, &input(&g, &f, &[], false));
        on.add_tick(&cfg, &input(&g, &f, &[], false));
        assert!((on.finish(&cfg).clusters_per_bin - 1.0).abs() < 1e-12);
        let mut v = ScenarioAccumulator::default();
        v.add_tick(&cfg, &input(&g, &f, &[], true));
        let m = v.finish(&cfg);
        assert!((m.clusters_per_bin - 0.5).abs() < 1e-12);
        assert_eq!(m.clusters[6].clusters_per_tick, 1.0);
        // All five are ghosts (no truth at all); GOSPA = sqrt(5 * 12.5).
        assert_eq!(m.ghosts_per_tick, 5.0);
        assert!((m.gospa.total - 62.5f64.sqrt()).abs() < 1e-9);
        assert!((m.gospa.false_ - 62.5).abs() < 1e-9);
        assert!((m.gospa.total_p - 62.5).abs() < 1e-9);
    }

    /// A deterministic pseudo-random scene for tick `k` (xorshift).
    fn random_tick(k: u64) -> (Box<GroundTruthFrame>, Box<FusedList>, Vec<AlignedTrack>) {
        random_scene(k, 60)
    }

    /// [`random_tick`] with `n` vehicles besides the ego.
    fn random_scene(k: u64, n: u32) -> (Box<GroundTruthFrame>, Box<FusedList>, Vec<AlignedTrack>) {
        let mut s = k.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut others = Vec::new();
        for id in 0..n {
            let lane = (next() * 4.0).floor();
            others.push((
                100 + id,
                next() * 1400.0 - 700.0,
                lane * 3.5 - 7.0,
                30.0,
                0.0,
            ));
        }
        let g = gt(&others);
        let mut objs = Vec::new();
        let mut aligned = Vec::new();
        for &(id, dx, dy, vx, vy) in &others {
            if next() < 0.7 {
                let ex = (next() - 0.5) * 8.0;
                let ey = (next() - 0.5) * 2.0;
                objs.push(abs(dx + ex, dy + ey, vx + next() - 0.5, vy));
                aligned.push(AlignedTrack {
                    x: EGO_POS[0] + dx + ey,
                    y: EGO_POS[1] + dy + ex,
                    truth_id: id,
                });
            }
        }
        for _ in 0..5 {
            objs.push(abs(next() * 1000.0 - 500.0, next() * 14.0 - 7.0, 30.0, 0.0));
        }
        let f = fused(PositionFrame::Absolute, &objs);
        (g, f, aligned)
    }

    #[test]
    fn merge_equals_accumulating_all_ticks() {
        let cfg = EvalConfig::default();
        let mut all = ScenarioAccumulator::default();
        let mut a = ScenarioAccumulator::default();
        let mut b = ScenarioAccumulator::default();
        for k in 0..40u64 {
            let (g, f, al) = random_tick(k);
            let t = input(&g, &f, &al, k % 3 != 0);
            all.add_tick(&cfg, &t);
            if k % 2 == 0 {
                a.add_tick(&cfg, &t)
            } else {
                b.add_tick(&cfg, &t)
            }
        }
        let mut ab = a.clone();
        ab.merge(&b);
        let mut ba = b.clone();
        ba.merge(&a);
        assert_eq!(ab, all);
        assert_eq!(ba, all);
        assert_eq!(ab.finish(&cfg), all.finish(&cfg));
        // Merging an empty accumulator changes nothing.
        let mut e = all.clone();
        e.merge(&ScenarioAccumulator::default());
        assert_eq!(e, all);
        // The accumulator round-trips through JSON (for multi-process merges).
        let json = serde_json::to_string(&all).unwrap();
        let back: ScenarioAccumulator = serde_json::from_str(&json).unwrap();
        assert_eq!(back, all);
        // Sanity: the random scenes produce matches, ghosts and errors.
        let m = all.finish(&cfg);
        assert!(m.oar[0].matched > 0 && m.ghosts_per_tick > 0.0 && m.loc_error_m.count > 0);
        for bin in &m.oar {
            assert!(bin.matched <= bin.truth);
            assert_eq!(
                (bin.matched_unconstrained, bin.oar_unconstrained),
                (None, None)
            );
        }
        let total: u64 = m.oar.iter().map(|b| b.matched).sum();
        assert!(total > 0);
        // With `eval.unconstrained` the literal reading is computed too,
        // and the rest is unchanged.
        let on = EvalConfig {
            unconstrained: true,
            ..EvalConfig::default()
        };
        let mut u = ScenarioAccumulator::default();
        for k in 0..40u64 {
            let (g, f, al) = random_tick(k);
            u.add_tick(&on, &input(&g, &f, &al, k % 3 != 0));
        }
        let mu = u.finish(&on);
        let mut total_u = 0;
        for (bu, b) in mu.oar.iter().zip(&m.oar) {
            let n = bu.matched_unconstrained.unwrap();
            assert!(n <= bu.truth && bu.oar_unconstrained.is_some());
            total_u += n;
            assert_eq!((bu.oar, bu.matched, bu.truth), (b.oar, b.matched, b.truth));
        }
        assert!(total_u > 0);
    }

    /// One scratch reused over ticks of very different sizes (growing,
    /// shrinking, empty, failing, with the other GOSPA branch and another
    /// bin count in between) gives exactly what fresh buffers give, tick
    /// by tick and accumulated.
    #[test]
    fn reused_scratch_equals_fresh_buffers() {
        let base = EvalConfig::default();
        let other = EvalConfig {
            gospa_c_m: 3.0,
            bin_width_m: 100.0,
            ..EvalConfig::default()
        };
        let mut s = EvalScratch::default();
        let (mut fresh_acc, mut reused_acc) = (
            ScenarioAccumulator::default(),
            ScenarioAccumulator::default(),
        );
        let sizes = [60u32, 5, 200, 0, 30, 1, 150, 60, 0, 90];
        for (k, &n) in sizes.iter().cycle().take(30).enumerate() {
            let cfg = if k % 4 == 3 { &other } else { &base };
            let (g, f, al) = random_scene(k as u64, n);
            let mut t = input(&g, &f, &al, k % 2 == 0);
            if k % 7 == 6 {
                t.ego_id = 9999; // not in the frame: an invalid tick
            }
            let want = evaluate_tick(cfg, &t);
            let got = evaluate_tick_with(cfg, &t, &mut s).cloned();
            assert_eq!(got, want, "tick {k} with {n} vehicles");
            fresh_acc.add_tick(cfg, &t);
            reused_acc.add_tick_with(cfg, &t, &mut s);
            if let Ok(e) = want {
                assert_eq!(e.truth.len(), cfg.n_bins());
            }
        }
        assert_eq!(reused_acc, fresh_acc);
        assert!(fresh_acc.invalid_ticks > 0 && fresh_acc.ticks > 20);
        assert!(fresh_acc.finish(&base).oar[0].matched > 0);
    }

    /// The dense id table finds what the sorted search finds: unique ids
    /// (dense path), duplicates and huge ids (sorted path), absent ids.
    #[test]
    fn vehicle_lookup_paths_agree() {
        let mk = |ids: &[u32]| -> Vec<ipc_types::VehicleState> {
            ids.iter()
                .map(|&id| ipc_types::VehicleState {
                    id,
                    ..bytemuck::Zeroable::zeroed()
                })
                .collect()
        };
        // Buffers reused (dirty) across the cases, as from tick to tick.
        let (mut table, mut sorted_buf) = (vec![7u32; 3], vec![(1u32, 2usize); 9]);
        for ids in [
            vec![5u32, 0, 9, 3, 7],
            vec![5, 0, 9, 5, 7],
            vec![1, u32::MAX - 1, 4],
            vec![],
        ] {
            let vs = mk(&ids);
            let l = VehicleLookup::new(&vs, &mut table, &mut sorted_buf);
            let mut sorted: Vec<(u32, usize)> =
                vs.iter().enumerate().map(|(k, v)| (v.id, k)).collect();
            sorted.sort_unstable();
            let dense = matches!(l, VehicleLookup::Dense(_));
            assert_eq!(dense, ids == [5, 0, 9, 3, 7] || ids.is_empty(), "{ids:?}");
            for q in [0u32, 1, 2, 3, 4, 5, 7, 9, 10, 4000, u32::MAX - 1, u32::MAX] {
                let want = sorted
                    .binary_search_by_key(&q, |e| e.0)
                    .ok()
                    .map(|p| sorted[p].1);
                assert_eq!(l.find(q), want, "{ids:?} {q}");
            }
        }
    }

    #[test]
    fn metrics_json_shape() {
        let cfg = EvalConfig::default();
        let (g, f, al) = random_tick(3);
        let mut acc = ScenarioAccumulator::default();
        acc.add_tick(&cfg, &input(&g, &f, &al, true));
        let v = serde_json::to_value(acc.finish(&cfg)).unwrap();
        assert_eq!(v["oar"].as_array().unwrap().len(), 10);
        assert_eq!(v["oar"][9]["bin_m"], serde_json::json!([450.0, 500.0]));
        for k in ["oar", "matched", "truth"] {
            assert!(v["oar"][0][k].is_number(), "{k}");
        }
        assert!(v["oar"][0].get("oar_unconstrained").is_none());
        for k in ["p5", "p25", "p50", "p75", "p95"] {
            assert!(v["loc_error_m"][k].is_number(), "{k}");
        }
        for k in ["total", "localisation", "missed", "false"] {
            assert!(v["gospa"][k].is_number(), "{k}");
        }
        for k in [
            "clusters_per_bin",
            "ghosts_per_tick",
            "misses_per_tick",
            "anees",
        ] {
            assert!(v[k].is_number(), "{k}");
        }
        // Empty accumulator: still null-free.
        let s = serde_json::to_string(&ScenarioAccumulator::default().finish(&cfg)).unwrap();
        assert!(!s.contains("null"), "{s}");
    }
}
