//! Gating and candidate pairs (docs/model.md §5.2 step 1).
//!
//! Candidate pairs come from a sweep along x (the road is long and thin): the
//! tracks are sorted by x once and each track is compared only with the
//! tracks ahead of it inside the gate's reach along x. The all-pairs search
//! (the benchmark baseline and test oracle) exists only in the crate's tests
//! and with the `testing` feature.

use crate::config::{GateKind, GnssTerm};

/// Candidate pair search.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CandidateSearch {
    /// Sort along x and sweep a window (the stage's search).
    Sweep,
    /// Every pair: benchmark baseline and test oracle.
    #[cfg(any(test, feature = "testing"))]
    AllPairs,
}

/// What a track is, for the self-report rule of docs/model.md §5.1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TrackClass {
    /// From one of the ego's (or host's) onboard sensors.
    Onboard,
    /// An object of a received CPM.
    Cpm,
    /// A transmitter's own position from its CPM (`cam` option).
    Cam,
    /// The ego's own track (self-report removal).
    Ego,
}

/// May tracks of these classes share a cluster? The ego track clusters only
/// with CPM objects (docs/model.md §5.1); everything else is unrestricted here
/// (the one-track-per-source rule is checked separately).
#[inline]
pub fn classes_compatible(a: TrackClass, b: TrackClass) -> bool {
    match (a, b) {
        (TrackClass::Ego, other) | (other, TrackClass::Ego) => other == TrackClass::Cpm,
        _ => true,
    }
}

/// One track as association sees it: position, position covariance, its
/// source (dense index, canonical order) and class; for the `mahalanobis4`
/// gate also its velocity, full covariance and reference position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssocItem {
    /// Position (x, y) in the fusion frame, m.
    pub pos: [f64; 2],
    /// Position covariance (xx, xy, yy), m^2.
    pub pos_cov: [f64; 3],
    /// Source index; no cluster holds two tracks with the same index.
    pub source: u32,
    /// Class (self-report rule).
    pub class: TrackClass,
    /// Velocity (vx, vy), m/s.
    pub vel: [f64; 2],
    /// Covariance of [x, y, vx, vy] as the `mahalanobis4` gate uses it
    /// (row-major; the ego track's with the covariance floor).
    pub cov: [f64; 16],
    /// Which GNSS fix placed the track (the ego's for its onboard tracks and
    /// its own track, the transmitter's for CPM objects, one value for all
    /// tracks of a vehicle's own fusion).
    pub reference: u32,
}

impl AssocItem {
    /// An item with position data only (velocity 0, covariance diagonal
    /// from `pos_cov`'s variances and 1 on the velocity, reference 0): for
    /// the position gates.
    pub fn planar(pos: [f64; 2], pos_cov: [f64; 3], source: u32, class: TrackClass) -> AssocItem {
        let mut cov = [0.0; 16];
        cov[0] = pos_cov[0];
        cov[1] = pos_cov[1];
        cov[4] = pos_cov[1];
        cov[5] = pos_cov[2];
        cov[10] = 1.0;
        cov[15] = 1.0;
        AssocItem {
            pos,
            pos_cov,
            source,
            class,
            vel: [0.0; 2],
            cov,
            reference: 0,
        }
    }
}

/// Parameters of the `mahalanobis4` gate (docs/fusion.md, "The 4-D gate").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mahalanobis4 {
    /// Threshold on d^2 (chi-square, 4 df).
    pub threshold: f64,
    /// Candidates: only pairs closer than this, m.
    pub radius_m: f64,
    /// Floor on each track's position variances inside the gate, m^2.
    pub pos_var_floor: f64,
    /// When the GNSS term applies.
    pub gnss: GnssTerm,
    /// GNSS variance sigma^2 per axis of one fix, m^2 (set per call).
    pub gnss_var: f64,
    /// Euclidean floor: pairs closer than this pass, m (0 = off).
    pub floor_m: f64,
}

impl Default for Mahalanobis4 {
    fn default() -> Self {
        Mahalanobis4 {
            threshold: crate::config::CHI2_4DF_P1EM4,
            radius_m: 30.0,
            pos_var_floor: 1.0,
            gnss: GnssTerm::CrossReference,
            gnss_var: 0.0,
            floor_m: 0.0,
        }
    }
}

/// The quadratic form [a b; b c]^-1 of (u, v), or `None` unless the matrix
/// is positive definite.
#[inline]
fn quad2(a: f64, b: f64, c: f64, u: f64, v: f64) -> Option<f64> {
    let (q, pd) = quad2_flagged(a, b, c, u, v);
    pd.then_some(q)
}

/// [`quad2`]'s value and whether the matrix is positive definite (the value
/// means nothing when it is not), with no branch.
#[inline]
fn quad2_flagged(a: f64, b: f64, c: f64, u: f64, v: f64) -> (f64, bool) {
    let det = a * c - b * b;
    (
        (u * u * c - 2.0 * u * v * b + v * v * a) / det,
        positive_finite(det) & (a > 0.0),
    )
}

impl Mahalanobis4 {
    /// The squared Mahalanobis distance of the full-state difference of `a`
    /// and `b` under S = P_a' + P_b' + g (P' = P with each position
    /// variance raised to the floor; g = 2 sigma^2 on the position
    /// diagonal by the GNSS rule), and whether the pair passes: d^2 below
    /// the threshold, or the positions closer than the Euclidean floor.
    /// `None` outside the candidate radius or if S is not positive
    /// definite.
    #[inline]
    pub fn distance(&self, a: &AssocItem, b: &AssocItem) -> Option<(f64, bool)> {
        let dx = b.pos[0] - a.pos[0];
        let dy = b.pos[1] - a.pos[1];
        let e2 = dx * dx + dy * dy;
        if e2.is_nan() || e2 >= self.radius_m * self.radius_m {
            return None;
        }
        let dvx = b.vel[0] - a.vel[0];
        let dvy = b.vel[1] - a.vel[1];
        let g = match self.gnss {
            GnssTerm::None => 0.0,
            GnssTerm::CrossReference if a.reference == b.reference => 0.0,
            _ => 2.0 * self.gnss_var,
        };
        let (p, q) = (&a.cov, &b.cov);
        let fl = self.pos_var_floor;
        let mut s = [0.0; 16];
        for k in 0..16 {
            s[k] = p[k] + q[k];
        }
        s[0] = p[0].max(fl) + q[0].max(fl) + g;
        s[5] = p[5].max(fl) + q[5].max(fl) + g;
        // Block-diagonal by axis (x, vx) and (y, vy): two 2x2 forms.
        let d2 = if s[1] == 0.0 && s[3] == 0.0 && s[6] == 0.0 && s[11] == 0.0 {
            quad2(s[0], s[2], s[10], dx, dvx)? + quad2(s[5], s[7], s[15], dy, dvy)?
        } else {
            let s = crate::linalg::symmetrise(&s);
            let inv = crate::linalg::spd_inverse(&s)?;
            let d = [dx, dy, dvx, dvy];
            let w = crate::linalg::mul_v(&inv, &d);
            d.iter().zip(w).map(|(u, v)| u * v).sum::<f64>()
        };
        if !d2.is_finite() {
            return None;
        }
        let d2 = d2.max(0.0);
        let pass = d2 < self.threshold || e2 < self.floor_m * self.floor_m;
        Some((d2, pass))
    }
}

/// The gate of docs/model.md §5.2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Euclidean or Mahalanobis.
    pub kind: GateKind,
    /// Euclidean gate G, m.
    pub gate_m: f64,
    /// Mahalanobis threshold on d^2 (chi-square, 2 df).
    pub threshold: f64,
    /// The `mahalanobis4` gate's parameters.
    pub m4: Mahalanobis4,
    /// Self-report radius, m: the ego track pairs with a CPM track only
    /// closer than this, whatever the gate (`fusion.self_report_radius_m`).
    pub self_report_m: f64,
}

impl Gate {
    /// A Euclidean gate of `g` metres.
    pub fn euclidean(g: f64) -> Gate {
        Gate {
            kind: GateKind::Euclidean,
            gate_m: g,
            threshold: crate::config::CHI2_2DF_P99,
            m4: Mahalanobis4::default(),
            self_report_m: crate::config::DEFAULT_SELF_REPORT_RADIUS_M,
        }
    }

    /// Are `a` and `b` within the self-report radius of each other (the
    /// bound on a pair with the ego track)?
    #[inline]
    pub fn within_self_report(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        dx * dx + dy * dy < self.self_report_m * self.self_report_m
    }

    /// Is every track `members` of `items` within the self-report radius of
    /// the ego track's position `ego` (a join or merge with the ego's
    /// cluster, docs/model.md §5.1)?
    pub fn all_within_self_report(
        &self,
        ego: [f64; 2],
        items: &[AssocItem],
        members: &[u32],
    ) -> bool {
        members
            .iter()
            .all(|&i| self.within_self_report(ego, items[i as usize].pos))
    }

    /// May items `a` and `b` be paired at all: different sources,
    /// compatible classes and, for a pair with the ego track, within the
    /// self-report radius?
    #[inline]
    pub fn admissible(&self, a: &AssocItem, b: &AssocItem) -> bool {
        a.source != b.source
            && classes_compatible(a.class, b.class)
            && (a.class != TrackClass::Ego && b.class != TrackClass::Ego
                || self.within_self_report(a.pos, b.pos))
    }

    /// The pair cost of two items if the pair passes the gate: [`Gate::cost`]
    /// for the position gates, the squared full-state Mahalanobis distance
    /// for `mahalanobis4` ([`Mahalanobis4::distance`]; a pair passing by the
    /// Euclidean floor keeps its d^2, which may exceed the threshold).
    #[inline]
    pub fn cost_items(&self, a: &AssocItem, b: &AssocItem) -> Option<f64> {
        match self.kind {
            GateKind::Mahalanobis4 => match self.m4.distance(a, b) {
                Some((d2, true)) => Some(d2),
                _ => None,
            },
            _ => self.cost(a.pos, a.pos_cov, b.pos, b.pos_cov),
        }
    }

    /// The pair cost if the pair is strictly inside the gate: the squared
    /// Euclidean distance (m^2) or the squared Mahalanobis distance under the
    /// summed position covariances.
    #[inline]
    pub fn cost(
        &self,
        a_pos: [f64; 2],
        a_cov: [f64; 3],
        b_pos: [f64; 2],
        b_cov: [f64; 3],
    ) -> Option<f64> {
        let dx = b_pos[0] - a_pos[0];
        let dy = b_pos[1] - a_pos[1];
        match self.kind {
            GateKind::Euclidean => {
                let d2 = dx * dx + dy * dy;
                (d2 < self.gate_m * self.gate_m).then_some(d2)
            }
            // Positions alone cannot decide the 4-D gate; the stage and the
            // pair associators call `cost_items` for it. Here: the 2-D form.
            GateKind::Mahalanobis | GateKind::Mahalanobis4 => {
                let sxx = a_cov[0] + b_cov[0];
                let sxy = a_cov[1] + b_cov[1];
                let syy = a_cov[2] + b_cov[2];
                let det = sxx * syy - sxy * sxy;
                if det.is_nan() || det <= 0.0 || !det.is_finite() {
                    return None;
                }
                let d2 = (dx * dx * syy - 2.0 * dx * dy * sxy + dy * dy * sxx) / det;
                (d2 < self.threshold && d2.is_finite()).then_some(d2.max(0.0))
            }
        }
    }

    /// The cost limit (a pair's cost is below it): G^2 or the threshold. The
    /// cost of leaving a track unassigned in the optimal assignments.
    pub fn limit(&self) -> f64 {
        match self.kind {
            GateKind::Euclidean => self.gate_m * self.gate_m,
            GateKind::Mahalanobis => self.threshold,
            GateKind::Mahalanobis4 => self.m4.threshold,
        }
    }

    /// Largest |dx| at which a track with x-variance `pxx` can still pass the
    /// gate with a partner whose x-variance is at most `max_pxx`
    /// (d^2 >= dx^2 / S_xx for any positive-definite S).
    #[inline]
    pub fn x_reach(&self, pxx: f64, max_pxx: f64) -> f64 {
        match self.kind {
            GateKind::Euclidean => self.gate_m,
            GateKind::Mahalanobis => (self.threshold * (pxx + max_pxx)).sqrt(),
            GateKind::Mahalanobis4 => self.m4.radius_m,
        }
    }
}

/// A candidate pair inside the gate; `a < b` (indices into the item list).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    /// Gate cost (see [`Gate::cost`]).
    pub cost: f64,
    /// First item (smaller index).
    pub a: u32,
    /// Second item.
    pub b: u32,
}

/// Reusable buffers of [`candidate_pairs`].
#[derive(Debug, Default, Clone)]
pub struct PairScratch {
    keys: Vec<u128>,
    sorted: Vec<AssocItem>,
    compact: Vec<SweepItem>,
    compact4: Vec<SweepItem4>,
    dirs: Vec<u8>,
    ids: Vec<u32>,
    vals: Vec<f64>,
    counts: Vec<u32>,
    tmp: Vec<u128>,
    groups: Vec<u32>,
}

/// Room for `n` items in `v`, with as much again of headroom when it has
/// to grow: a buffer reused from call to call then reallocates only when
/// an input is twice as large as every one before.
pub(crate) fn room<T>(v: &mut Vec<T>, n: usize) {
    if v.capacity() < n {
        v.reserve(2 * n - v.len());
    }
}

impl PairScratch {
    /// Room for a search on `m` items (see [`room`]).
    pub(crate) fn presize(&mut self, m: usize) {
        room(&mut self.keys, m);
        room(&mut self.sorted, m);
        room(&mut self.compact, m);
        room(&mut self.compact4, m);
        room(&mut self.dirs, m);
        room(&mut self.ids, m);
        room(&mut self.vals, m);
        room(&mut self.tmp, m);
        // (`groups` is lent out by `candidate_pairs` during the call)
    }
}

/// Sorts unique `u128` keys by a counting pass on buckets of `vals` in
/// `[lo, hi]`, then sorts each bucket; the same result as `sort_unstable`
/// (keys are unique, so the sorted order is unique) provided `vals[k]` is a
/// non-decreasing function of `keys[k]` (e.g. the top 64 bits are
/// `total_order_key(v)` and `vals[k] = v`, or `sqrt(v)` for `v >= 0`).
pub fn bucket_sort_keys(
    keys: &mut Vec<u128>,
    vals: &[f64],
    lo: f64,
    hi: f64,
    counts: &mut Vec<u32>,
    tmp: &mut Vec<u128>,
) {
    let n = keys.len();
    let span = hi - lo;
    if n < 128 || !(span.is_finite() && span > 0.0 && lo.is_finite()) {
        keys.sort_unstable();
        return;
    }
    let nb = n;
    // (v - lo) * scale is monotone non-decreasing in v (rounding is
    // monotone), so bucket order never contradicts value order.
    let scale = nb as f64 / span;
    let bucket = |v: f64| (((v - lo) * scale) as usize).min(nb - 1);
    counts.clear();
    counts.resize(nb + 1, 0);
    for &v in vals {
        counts[bucket(v) + 1] += 1;
    }
    for b in 0..nb {
        counts[b + 1] += counts[b];
    }
    tmp.clear();
    tmp.resize(n, 0);
    for (k, &v) in keys.iter().zip(vals) {
        let slot = &mut counts[bucket(v)];
        tmp[*slot as usize] = *k;
        *slot += 1;
    }
    // counts[b] is now the end of bucket b (= start of b + 1).
    let mut start = 0usize;
    for b in 0..nb {
        let end = counts[b] as usize;
        let run = &mut tmp[start..end];
        if run.len() > 16 {
            run.sort_unstable();
        } else {
            for i in 1..run.len() {
                let x = run[i];
                let mut j = i;
                while j > 0 && run[j - 1] > x {
                    run[j] = run[j - 1];
                    j -= 1;
                }
                run[j] = x;
            }
        }
        start = end;
    }
    std::mem::swap(keys, tmp);
}

/// A u64 that orders like `f64::total_cmp` of `x`.
#[inline]
fn total_order_key(x: f64) -> u64 {
    let b = x.to_bits();
    if b >> 63 == 1 { !b } else { b | (1 << 63) }
}

/// Every admissible pair inside the gate, by the chosen search, appended to
/// `out` (cleared first) in no particular order.
pub fn candidate_pairs(
    items: &[AssocItem],
    gate: &Gate,
    search: CandidateSearch,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
) {
    let mut groups = std::mem::take(&mut scratch.groups);
    candidate_pairs_grouped(items, gate, search, scratch, out, &mut groups);
    scratch.groups = groups;
}

/// [`candidate_pairs`], also splitting `out` into independent groups:
/// `groups` (cleared first) holds increasing offsets into `out`, from 0 to
/// `out.len()`, such that no two pairs of different groups share a track.
/// The sweep finds them for free: it emits pairs by the first track's
/// position along x, and a group ends where no pair emitted so far reaches
/// the next track. The all-pairs search gives one group.
pub fn candidate_pairs_grouped(
    items: &[AssocItem],
    gate: &Gate,
    search: CandidateSearch,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
    groups: &mut Vec<u32>,
) {
    out.clear();
    groups.clear();
    scratch.presize(items.len());
    room(out, 4 * items.len());
    room(groups, items.len() + 1);
    groups.push(0);
    match search {
        CandidateSearch::Sweep => sweep_pairs(items, gate, scratch, out, groups),
        #[cfg(any(test, feature = "testing"))]
        CandidateSearch::AllPairs => all_pairs(items, gate, out),
    }
    if *groups.last().unwrap_or(&0) != out.len() as u32 {
        groups.push(out.len() as u32);
    }
}

/// The n^2 baseline (tests and the `testing` feature).
#[cfg(any(test, feature = "testing"))]
pub fn all_pairs(items: &[AssocItem], gate: &Gate, out: &mut Vec<Pair>) {
    for i in 0..items.len() {
        for j in (i + 1)..items.len() {
            let (a, b) = (&items[i], &items[j]);
            if !gate.admissible(a, b) {
                continue;
            }
            if let Some(cost) = gate.cost_items(a, b) {
                out.push(Pair {
                    cost,
                    a: i as u32,
                    b: j as u32,
                });
            }
        }
    }
}

/// Sweep along x: the items are sorted once by (x, index) as packed integer
/// keys and copied in that order (contiguous scans); each item is compared
/// with the items ahead of it within the gate's x reach. Same pair set as
/// the all-pairs search (`sweep_equals_all_pairs`).
fn sweep_pairs(
    items: &[AssocItem],
    gate: &Gate,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
    groups: &mut Vec<u32>,
) {
    let keys = &mut scratch.keys;
    keys.clear();
    keys.extend(
        items
            .iter()
            .enumerate()
            .map(|(i, it)| ((total_order_key(it.pos[0]) as u128) << 64) | i as u128),
    );
    scratch.vals.clear();
    scratch.vals.extend(items.iter().map(|it| it.pos[0]));
    let (lo, hi) = scratch
        .vals
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    bucket_sort_keys(
        keys,
        &scratch.vals,
        lo,
        hi,
        &mut scratch.counts,
        &mut scratch.tmp,
    );
    if gate.kind == GateKind::Euclidean {
        return sweep_euclidean(items, gate.gate_m, gate.self_report_m, scratch, out, groups);
    }
    if gate.kind == GateKind::Mahalanobis4 {
        return sweep_m4(items, &gate.m4, gate.self_report_m, scratch, out, groups);
    }
    let sorted = &mut scratch.sorted;
    let ids = &mut scratch.ids;
    sorted.clear();
    ids.clear();
    for &k in keys.iter() {
        let i = k as u32;
        ids.push(i);
        sorted.push(items[i as usize]);
    }
    let max_pxx = items.iter().fold(0.0f64, |m, it| m.max(it.pos_cov[0]));
    let n = sorted.len();
    // Largest sorted position reached by a pair so far: a track beyond it
    // shares no pair with any earlier track, so a new group starts there.
    let mut max_q = 0usize;
    for p in 0..n {
        if p > max_q && *groups.last().unwrap_or(&0) != out.len() as u32 {
            groups.push(out.len() as u32);
        }
        let a = &sorted[p];
        let xi = a.pos[0];
        let reach = gate.x_reach(a.pos_cov[0], max_pxx);
        for q in (p + 1)..n {
            let b = &sorted[q];
            if b.pos[0] - xi >= reach {
                break;
            }
            if !gate.admissible(a, b) {
                continue;
            }
            if let Some(cost) = gate.cost_items(a, b) {
                let (i, j) = (ids[p], ids[q]);
                let (lo, hi) = if i < j { (i, j) } else { (j, i) };
                out.push(Pair { cost, a: lo, b: hi });
                max_q = max_q.max(q);
            }
        }
    }
}

/// One track of the Euclidean sweep, compact: position, source and
/// whether it is the ego track (class rule), and its index.
#[derive(Debug, Clone, Copy, Default)]
struct SweepItem {
    x: f64,
    y: f64,
    source: u32,
    id: u32,
    class: u8,
}

/// Class codes of [`SweepItem`]: pairs are admissible unless one is the
/// ego track and the other is not a CPM object ([`classes_compatible`]).
const CLASS_OTHER: u8 = 0;
const CLASS_CPM: u8 = 1;
const CLASS_EGO: u8 = 2;

/// The class of a track as the sweeps compare it.
#[inline]
fn sweep_class(c: TrackClass) -> u8 {
    match c {
        TrackClass::Cpm => CLASS_CPM,
        TrackClass::Ego => CLASS_EGO,
        _ => CLASS_OTHER,
    }
}

/// The Euclidean case of [`sweep_pairs`] on the sorted keys in
/// `scratch.keys`: the same pairs with the same costs, groups and order,
/// from a compact copy of the sorted tracks (x, y, source, index, class
/// code) and a constant reach G; the class rule is evaluated only when the
/// ego track is present.
fn sweep_euclidean(
    items: &[AssocItem],
    gate_m: f64,
    self_report_m: f64,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
    groups: &mut Vec<u32>,
) {
    let sorted = &mut scratch.compact;
    sorted.clear();
    let mut ego = false;
    sorted.extend(scratch.keys.iter().map(|&k| {
        let i = k as u32;
        let it = &items[i as usize];
        let class = sweep_class(it.class);
        ego |= class == CLASS_EGO;
        SweepItem {
            x: it.pos[0],
            y: it.pos[1],
            source: it.source,
            id: i,
            class,
        }
    }));
    let g2 = gate_m * gate_m;
    let sr2 = self_report_m * self_report_m;
    let n = sorted.len();
    let mut max_q = 0usize;
    for p in 0..n {
        if p > max_q && *groups.last().unwrap_or(&0) != out.len() as u32 {
            groups.push(out.len() as u32);
        }
        let a = sorted[p];
        for (q, b) in sorted.iter().enumerate().skip(p + 1) {
            if b.x - a.x >= gate_m {
                break;
            }
            let ego_pair = ego && (a.class | b.class) & CLASS_EGO != 0;
            if a.source == b.source || (ego_pair && (a.class | b.class) != (CLASS_EGO | CLASS_CPM))
            {
                continue;
            }
            // Gate::cost's Euclidean arm, term for term.
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let d2 = dx * dx + dy * dy;
            if d2 < g2 && (!ego_pair || d2 < sr2) {
                let (lo, hi) = if a.id < b.id {
                    (a.id, b.id)
                } else {
                    (b.id, a.id)
                };
                out.push(Pair {
                    cost: d2,
                    a: lo,
                    b: hi,
                });
                max_q = max_q.max(q);
            }
        }
    }
}

/// One track of the `mahalanobis4` sweep, compact: state, the diagonal of
/// its covariance with the position floor applied, the two in-axis cross
/// terms, source, reference, the admissibility codes, index and position
/// in the order along x.
#[derive(Debug, Clone, Copy, Default)]
struct SweepItem4 {
    s: [f64; 4],
    /// xx and yy raised to the floor, vx-vx and vy-vy as they are.
    var: [f64; 4],
    /// x-vx and y-vy.
    cross: [f64; 2],
    /// Squared candidate radius of a pair with this track: the radius, or
    /// for the ego track the smaller of it and the self-report radius.
    lim2: f64,
    /// Reach along x (see [`sweep_m4`]).
    reach: f64,
    source: u32,
    reference: u32,
    id: u32,
    /// Position in the order along x.
    q: u32,
    /// The track's class bit, and the class bits it may not pair with
    /// ([`classes_compatible`]: the ego track pairs only with CPM objects).
    class: u8,
    refuses: u8,
    /// No entry couples the x axis (x, vx) with the y axis (y, vy).
    sep: bool,
}

/// Class bits of [`SweepItem4`].
const BIT_EGO: u8 = 1;
const BIT_CPM: u8 = 2;
const BIT_OTHER: u8 = 4;

/// Directions of travel of the `mahalanobis4` sweep: along +x, along -x,
/// undirected.
const DIR_POS: usize = 0;
const DIR_NEG: usize = 1;
const DIR_NONE: usize = 2;

/// `0 < x < inf` (not NaN), from the bits: positive subnormals and normals
/// are exactly the patterns 1..=0x7FEF_FFFF_FFFF_FFFF. (One subtraction and
/// one compare, where the float comparisons compile to a classification.)
#[inline]
fn positive_finite(x: f64) -> bool {
    x.to_bits().wrapping_sub(1) < 0x7FEF_FFFF_FFFF_FFFF
}

/// What every pair test of the `mahalanobis4` sweep reads.
struct Sweep4<'s> {
    /// The gate's parameters, and the tracks (for the general form).
    m4: &'s Mahalanobis4,
    items: &'s [AssocItem],
    /// Threshold with the early rejection's margin.
    t: f64,
    /// The threshold itself.
    threshold: f64,
    /// Squared Euclidean floor.
    floor2: f64,
    /// The GNSS term, and whether it applies to every pair (else only to
    /// pairs of different references).
    g_cross: f64,
    g_all: bool,
}

impl Sweep4<'_> {
    /// The pairs of `a` with the tracks `bs` ahead of it along x closer
    /// than `limit` along x (`bs` sorted by x), appended to `out`;
    /// `max_q`: the largest position along x of a partner so far.
    #[inline(always)]
    fn scan(
        &self,
        a: &SweepItem4,
        bs: &[SweepItem4],
        limit: f64,
        out: &mut Vec<Pair>,
        max_q: &mut u32,
    ) {
        let t = self.t;
        for b in bs {
            let dx = b.s[0] - a.s[0];
            if dx >= limit {
                break;
            }
            let dy = b.s[1] - a.s[1];
            let e2 = dx * dx + dy * dy;
            // (a select by index: no branch, and exact for any g_cross)
            let g = [0.0, self.g_cross][usize::from(self.g_all | (a.reference != b.reference))];
            let dvx = b.s[2] - a.s[2];
            let dvy = b.s[3] - a.s[3];
            // S's diagonal: the floored position variances plus the GNSS
            // term, the velocity variances.
            let sx = a.var[0] + b.var[0] + g;
            let sy = a.var[1] + b.var[1] + g;
            let svx = a.var[2] + b.var[2];
            let svy = a.var[3] + b.var[3];
            let floor = e2 < self.floor2;
            // (NaN fails the comparison)
            let inside = e2 < a.lim2.min(b.lim2);
            // Refused: the same source, incompatible classes, outside the
            // candidate (for the ego track also the self-report) radius,
            // or ruled out by one component and not inside the floor. (One
            // branch for all of them.)
            let refused = (a.source == b.source)
                | ((a.class & b.refuses) | (b.class & a.refuses) != 0)
                | !inside
                | (!floor
                    & ((dvx * dvx >= t * svx)
                        | (dvy * dvy >= t * svy)
                        | (dx * dx >= t * sx)
                        | (dy * dy >= t * sy)));
            if refused {
                continue;
            }
            let (cost, pass) = if a.sep && b.sep {
                // `Mahalanobis4::distance`'s two 2x2 forms, term for term
                let (u, pd_x) = quad2_flagged(sx, a.cross[0] + b.cross[0], svx, dx, dvx);
                let (v, pd_y) = quad2_flagged(sy, a.cross[1] + b.cross[1], svy, dy, dvy);
                let d2 = u + v;
                let valid = pd_x & pd_y & (d2.abs() < f64::INFINITY);
                let d2 = d2.max(0.0);
                (d2, valid & ((d2 < self.threshold) | floor))
            } else {
                self.m4
                    .distance(&self.items[a.id as usize], &self.items[b.id as usize])
                    .unwrap_or((0.0, false))
            };
            if pass {
                let (lo, hi) = if a.id < b.id {
                    (a.id, b.id)
                } else {
                    (b.id, a.id)
                };
                out.push(Pair { cost, a: lo, b: hi });
                *max_q = (*max_q).max(b.q);
            }
        }
    }
}

/// The `mahalanobis4` case of [`sweep_pairs`] on the sorted keys in
/// `scratch.keys`: the same pairs with the same costs and groups as the
/// general path, from a compact copy of the sorted tracks.
///
/// A pair is rejected early, before the full form, when one component
/// alone rules it out: for a positive-definite S, d^2 >= u_k^2 / S_kk for
/// every component k of the difference u (the quadratic form is at least
/// its minimum over the other components, u_k^2 / S_kk), so u_k^2 >= t S_kk
/// with t the threshold means d^2 >= t; such a pair passes only by the
/// Euclidean floor.
///
/// By direction of travel: a track is directed along +x (-x) when
/// vx > 0 (< 0) and vx^2 >= t P_vxvx (with a margin). Two tracks directed
/// opposite ways have dvx^2 = (|vx_a| + |vx_b|)^2 >= vx_a^2 + vx_b^2 >=
/// t (P_a,vxvx + P_b,vxvx): the early rejection refuses them outside the
/// floor. So the tracks are kept in three runs (along +x, along -x,
/// undirected), each sorted by x, and a directed track scans its own
/// direction and the undirected ones over its reach, the other direction
/// only over the floor; an undirected track scans all three. Each track's
/// partners ahead of it are visited in the order of the runs, not along x,
/// so the pairs of one track come in another order than the general path's
/// (the groups are the same).
fn sweep_m4(
    items: &[AssocItem],
    m4: &Mahalanobis4,
    self_report_m: f64,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
    groups: &mut Vec<u32>,
) {
    let fl = m4.pos_var_floor;
    let (r, r2) = (m4.radius_m, m4.radius_m * m4.radius_m);
    let ego_lim2 = r2.min(self_report_m * self_report_m);
    // (a relative margin keeps the early rejection clear of the rounding
    // of the full form at the threshold)
    let t = m4.threshold * (1.0 + 1e-9);
    let (g_cross, g_all) = match m4.gnss {
        GnssTerm::None => (0.0, true),
        GnssTerm::CrossReference => (2.0 * m4.gnss_var, false),
        GnssTerm::All => (2.0 * m4.gnss_var, true),
    };
    let sw = Sweep4 {
        m4,
        items,
        t,
        threshold: m4.threshold,
        floor2: m4.floor_m * m4.floor_m,
        g_cross,
        g_all,
    };
    // Directions, in the order along x (the margin 1e-6 covers the
    // rounding of the pair test's dvx^2 and t (P_a + P_b)).
    let direction = |it: &AssocItem| {
        let (v, w) = (it.vel[0], it.cov[10]);
        if v * v >= t * (1.0 + 1e-6) * w {
            if v > 0.0 {
                DIR_POS
            } else if v < 0.0 {
                DIR_NEG
            } else {
                DIR_NONE
            }
        } else {
            DIR_NONE
        }
    };
    let dirs = &mut scratch.dirs;
    dirs.clear();
    let mut start = [0usize; 4];
    for &k in &scratch.keys {
        let d = direction(&items[k as u32 as usize]);
        dirs.push(d as u8);
        start[d + 1] += 1;
    }
    for d in 0..3 {
        start[d + 1] += start[d];
    }
    let sorted = &mut scratch.compact4;
    sorted.clear();
    sorted.resize(scratch.keys.len(), SweepItem4::default());
    let mut next = [start[0], start[1], start[2]];
    for (p, (&k, &d)) in scratch.keys.iter().zip(dirs.iter()).enumerate() {
        let i = k as u32;
        let it = &items[i as usize];
        let (class, refuses, lim2) = match it.class {
            TrackClass::Ego => (BIT_EGO, BIT_EGO | BIT_OTHER, ego_lim2),
            TrackClass::Cpm => (BIT_CPM, 0, r2),
            TrackClass::Onboard | TrackClass::Cam => (BIT_OTHER, BIT_EGO, r2),
        };
        sorted[next[d as usize]] = SweepItem4 {
            s: [it.pos[0], it.pos[1], it.vel[0], it.vel[1]],
            var: [it.cov[0].max(fl), it.cov[5].max(fl), it.cov[10], it.cov[15]],
            cross: [it.cov[2], it.cov[7]],
            lim2,
            reach: 0.0,
            source: it.source,
            reference: it.reference,
            id: i,
            q: p as u32,
            class,
            refuses,
            sep: crate::linalg::axis_separable(&it.cov),
        };
        next[d as usize] += 1;
    }
    // Each track's reach along x: beyond sqrt(t (P_a,xx + max P_xx + g))
    // (floored variances, the largest GNSS term) the early rejection
    // refuses every partner, so the scan stops there (at least the
    // Euclidean floor, at most the candidate radius; a relative margin
    // covers the rounding of the square root).
    let max_v0 = sorted.iter().fold(0.0f64, |m, it| m.max(it.var[0]));
    for it in sorted.iter_mut() {
        let x = (t * (it.var[0] + max_v0 + g_cross)).sqrt() * (1.0 + 1e-12);
        it.reach = if x.is_nan() {
            r
        } else {
            x.max(m4.floor_m).min(r)
        };
    }
    // The opposite direction's partners: only inside the floor (and the
    // candidate radius).
    let floor_reach = m4.floor_m.min(r);
    // cursor[d]: the first track of run d after the current one along x.
    let mut cursor = [start[0], start[1], start[2]];
    let mut max_q = 0u32;
    for (p, &d) in dirs.iter().enumerate() {
        if p as u32 > max_q && *groups.last().unwrap_or(&0) != out.len() as u32 {
            groups.push(out.len() as u32);
        }
        let d = d as usize;
        let a = &sorted[cursor[d]];
        cursor[d] += 1;
        let ra = a.reach;
        let run = |e: usize| &sorted[cursor[e]..start[e + 1]];
        match d {
            DIR_NONE => {
                for e in [DIR_POS, DIR_NEG, DIR_NONE] {
                    sw.scan(a, run(e), ra, out, &mut max_q);
                }
            }
            _ => {
                let other = if d == DIR_POS { DIR_NEG } else { DIR_POS };
                sw.scan(a, run(d), ra, out, &mut max_q);
                sw.scan(a, run(DIR_NONE), ra, out, &mut max_q);
                sw.scan(a, run(other), floor_reach.min(ra), out, &mut max_q);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(x: f64, y: f64, source: u32) -> AssocItem {
        AssocItem::planar([x, y], [1.0, 0.0, 1.0], source, TrackClass::Onboard)
    }

    /// A uniform value in [0, 1) from a 64-bit LCG state.
    /// A 5 m Euclidean gate and a Mahalanobis gate at 9.21 (chi-square,
    /// 2 df, p = 0.99).
    fn both_gates() -> [Gate; 2] {
        [
            Gate::euclidean(5.0),
            Gate {
                kind: GateKind::Mahalanobis,
                gate_m: 5.0,
                threshold: 9.21,
                m4: crate::gate::Mahalanobis4::default(),
                self_report_m: crate::config::DEFAULT_SELF_REPORT_RADIUS_M,
            },
        ]
    }

    fn unit(s: &mut u64) -> f64 {
        *s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*s >> 11) as f64 / (1u64 << 53) as f64
    }

    fn sorted(mut v: Vec<Pair>) -> Vec<(u32, u32)> {
        v.sort_by_key(|p| (p.a, p.b));
        v.into_iter().map(|p| (p.a, p.b)).collect()
    }

    #[test]
    fn sweep_equals_all_pairs() {
        let mut items = Vec::new();
        let mut s = 12345u64;
        for k in 0..300 {
            let x = unit(&mut s) * 400.0;
            let y = unit(&mut s) * 14.0 - 7.0;
            let mut it = item(x, y, k % 7);
            it.pos_cov = [0.5 + (k % 5) as f64, 0.1, 1.0];
            items.push(it);
        }
        for gate in both_gates() {
            let mut a = Vec::new();
            let mut b = Vec::new();
            let mut sc = PairScratch::default();
            candidate_pairs(&items, &gate, CandidateSearch::Sweep, &mut sc, &mut a);
            candidate_pairs(&items, &gate, CandidateSearch::AllPairs, &mut sc, &mut b);
            assert!(!a.is_empty());
            assert_eq!(sorted(a), sorted(b));
        }
    }

    #[test]
    fn groups_share_no_track() {
        // Random items along 2 km: every pair lies inside one group, groups
        // are increasing offsets covering all pairs, and no track has pairs
        // in two groups; several groups exist (the road has gaps).
        let mut s = 777u64;
        let mut items = Vec::new();
        for k in 0..400 {
            let x = unit(&mut s) * 2000.0;
            items.push(item(x, (k % 4) as f64 * 3.5 - 5.25, k % 9));
        }
        let (mut pairs, mut groups) = (Vec::new(), Vec::new());
        let mut sc = PairScratch::default();
        for gate in both_gates() {
            candidate_pairs_grouped(
                &items,
                &gate,
                CandidateSearch::Sweep,
                &mut sc,
                &mut pairs,
                &mut groups,
            );
            assert_eq!(groups[0], 0);
            assert_eq!(*groups.last().unwrap() as usize, pairs.len());
            assert!(groups.windows(2).all(|w| w[0] < w[1]));
            assert!(groups.len() > 10, "{} groups", groups.len());
            let mut group_of = vec![usize::MAX; items.len()];
            for (g, w) in groups.windows(2).enumerate() {
                for p in &pairs[w[0] as usize..w[1] as usize] {
                    for t in [p.a, p.b] {
                        let e = &mut group_of[t as usize];
                        assert!(*e == usize::MAX || *e == g, "track {t} in two groups");
                        *e = g;
                    }
                }
            }
            let mut all = Vec::new();
            candidate_pairs(&items, &gate, CandidateSearch::AllPairs, &mut sc, &mut all);
            assert_eq!(sorted(pairs.clone()), sorted(all));
        }
    }

    #[test]
    fn bucket_sort_equals_sort_unstable() {
        // Values with many exact ties (multiples of 0.25), -0.0 and +0.0,
        // and the upper end hi itself; keys unique through the low bits.
        let mut s = 99u64;
        for n in [10usize, 16, 17, 40, 63, 64, 65, 500, 3000] {
            let mut vals = Vec::new();
            let mut keys = Vec::new();
            for k in 0..n {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let v = match k % 7 {
                    0 => 0.0,
                    1 => -0.0,
                    2 => 25.0,
                    3 => ((s >> 40) % 100) as f64 * 0.25,
                    _ => (s >> 11) as f64 / (1u64 << 53) as f64 * 25.0,
                };
                vals.push(v);
                keys.push(
                    ((total_order_key(v) as u128) << 64) | (s as u32 as u128) << 32 | k as u128,
                );
            }
            let mut expect = keys.clone();
            expect.sort_unstable();
            let (mut counts, mut tmp) = (Vec::new(), Vec::new());
            bucket_sort_keys(&mut keys, &vals, -0.0, 25.0, &mut counts, &mut tmp);
            assert_eq!(keys, expect, "n = {n}");
        }
        // total_order_key orders like total_cmp.
        let xs = [-1e300, -3.5, -0.0, 0.0, 1e-310, 2.0, f64::INFINITY];
        for w in xs.windows(2) {
            assert!(total_order_key(w[0]) < total_order_key(w[1]));
        }
    }

    #[test]
    fn gate_is_strict_and_classes_respected() {
        let g = Gate::euclidean(5.0);
        assert!(
            g.cost([0.0, 0.0], [1.0, 0.0, 1.0], [5.0, 0.0], [1.0, 0.0, 1.0])
                .is_none()
        );
        assert!(
            g.cost(
                [0.0, 0.0],
                [1.0, 0.0, 1.0],
                [3.0, 4.0 - 1e-9],
                [1.0, 0.0, 1.0]
            )
            .is_some()
        );
        assert!(!classes_compatible(TrackClass::Ego, TrackClass::Onboard));
        assert!(!classes_compatible(TrackClass::Cam, TrackClass::Ego));
        assert!(classes_compatible(TrackClass::Ego, TrackClass::Cpm));
        assert!(classes_compatible(TrackClass::Onboard, TrackClass::Cpm));
    }

    /// A pair with the ego track is a candidate only within the self-report
    /// radius, whatever the gate: in every gate kind and both searches.
    #[test]
    fn ego_pairs_end_at_the_self_report_radius() {
        let mut ego = AssocItem::planar([0.0, 0.0], [4.0, 0.0, 4.0], 0, TrackClass::Ego);
        ego.cov[10] = 1e4;
        ego.cov[15] = 1e4;
        let cpm = |x: f64, source: u32| {
            let mut it = AssocItem::planar([x, 0.0], [1e6, 0.0, 1e6], source, TrackClass::Cpm);
            it.reference = source;
            it
        };
        // CPM tracks 10 m and 20 m from the ego, and one CPM-CPM pair 20 m
        // apart, all inside every gate below.
        let items = [ego, cpm(10.0, 1), cpm(20.0, 2), cpm(40.0, 3)];
        let mut wide = Gate::euclidean(1e5);
        wide.m4.radius_m = 1e5;
        wide.m4.floor_m = 1e5;
        let gates = [
            wide,
            Gate {
                kind: GateKind::Mahalanobis,
                ..wide
            },
            Gate {
                kind: GateKind::Mahalanobis4,
                ..wide
            },
        ];
        for gate in gates {
            for search in [CandidateSearch::Sweep, CandidateSearch::AllPairs] {
                let mut pairs = Vec::new();
                let mut sc = PairScratch::default();
                candidate_pairs(&items, &gate, search, &mut sc, &mut pairs);
                let got = sorted(pairs);
                // (0, 1) at 10 m passes; (0, 2) at 20 m and (0, 3) do not.
                assert!(got.contains(&(0, 1)), "{:?} {search:?}: {got:?}", gate.kind);
                assert!(
                    !got.contains(&(0, 2)),
                    "{:?} {search:?}: {got:?}",
                    gate.kind
                );
                assert!(
                    !got.contains(&(0, 3)),
                    "{:?} {search:?}: {got:?}",
                    gate.kind
                );
                assert!(got.contains(&(2, 3)), "{:?} {search:?}: {got:?}", gate.kind);
                let wider = Gate {
                    self_report_m: 1e5,
                    ..gate
                };
                let mut pairs = Vec::new();
                candidate_pairs(&items, &wider, search, &mut sc, &mut pairs);
                assert!(
                    sorted(pairs).contains(&(0, 3)),
                    "{:?} {search:?}",
                    gate.kind
                );
            }
        }
    }

    /// A track for the 4-D gate: position, velocity, per-axis variances of
    /// position and velocity, reference position.
    fn track4(pos: [f64; 2], vel: [f64; 2], pv: f64, vv: f64, reference: u32) -> AssocItem {
        let mut it = AssocItem::planar(pos, [pv, 0.0, pv], reference, TrackClass::Cpm);
        it.vel = vel;
        it.cov = crate::linalg::diag([pv, pv, vv, vv]);
        it.reference = reference;
        it
    }

    fn gate4(gnss: GnssTerm, gnss_var: f64) -> Gate {
        Gate {
            kind: GateKind::Mahalanobis4,
            m4: Mahalanobis4 {
                gnss,
                gnss_var,
                ..Mahalanobis4::default()
            },
            ..Gate::euclidean(5.0)
        }
    }

    /// Two vehicles in adjacent lanes (3.5 m apart laterally, side by side)
    /// at speeds 2 m/s apart, each seen by its own CAV: well-converged
    /// tracks (position variance 0.5 m^2, velocity variance 0.01 (m/s)^2).
    /// Positions alone would pass a chi-square(4) gate after the GNSS term
    /// (3.5^2 / (2 + 8) = 1.2), the velocity difference separates them:
    /// 2^2 / 0.02 = 200. The same two tracks at one speed pass.
    #[test]
    fn mahalanobis4_separates_adjacent_lanes_by_velocity() {
        let g = gate4(GnssTerm::CrossReference, 4.0);
        let a = track4([100.0, 0.0], [30.0, 0.0], 0.5, 0.01, 1);
        let b = track4([100.0, 3.5], [32.0, 0.0], 0.5, 0.01, 2);
        let (d2, pass) = g.m4.distance(&a, &b).unwrap();
        // x: 0; y: 3.5^2 / (1 + 1 + 8) (floor 1 m^2 each, 2 sigma^2 = 8);
        // vx: 2^2 / 0.02; vy: 0
        let expect = 3.5 * 3.5 / 10.0 + 4.0 / 0.02;
        assert!((d2 - expect).abs() < 1e-9 * expect, "{d2} vs {expect}");
        assert!(!pass && g.cost_items(&a, &b).is_none());
        let b_same_speed = track4([100.0, 3.5], [30.0, 0.0], 0.5, 0.01, 2);
        assert!(g.cost_items(&a, &b_same_speed).is_some());
        // and the 2-D Euclidean gate of today cannot tell them apart
        assert!(Gate::euclidean(5.0).cost_items(&a, &b).is_some());
    }

    /// Two tracks of one vehicle from two CAVs, 6 m apart: the GNSS
    /// variance (sigma = 2 m: 2 sigma^2 = 8 per axis) and the tracks'
    /// own variances (4 m^2 each) explain the distance: d^2 = 36 / 16 +
    /// velocity term; the same pair from one reference position (no GNSS
    /// term) does not pass, nor does it with the term off.
    #[test]
    fn mahalanobis4_joins_one_vehicle_explained_by_gnss() {
        let g = gate4(GnssTerm::CrossReference, 4.0);
        let a = track4([200.0, 1.0], [30.0, 0.1], 4.0, 0.04, 1);
        let b = track4([204.8, 4.6], [30.1, 0.0], 4.0, 0.04, 2);
        let (dx, dy, dv) = (4.8f64, 3.6f64, 0.1f64);
        assert!(((dx * dx + dy * dy).sqrt() - 6.0).abs() < 1e-12);
        let expect = (dx * dx + dy * dy) / 16.0 + 2.0 * dv * dv / 0.08;
        let (d2, pass) = g.m4.distance(&a, &b).unwrap();
        assert!((d2 - expect).abs() < 1e-9 * expect, "{d2} vs {expect}");
        assert!(pass && d2 < CHI2_4);
        // Tighter tracks (1 m^2, the floor) with velocities 0.5 m/s apart
        // per axis: from one reference position 36 / 2 + 2 * 0.25 / 0.08 =
        // 24.25 fails; from two, 36 / 10 + 6.25 = 9.85 passes.
        let a1 = track4([200.0, 1.0], [30.0, 0.1], 1.0, 0.04, 1);
        let b1 = track4([204.8, 4.6], [30.5, -0.4], 1.0, 0.04, 1);
        let (d2, pass) = g.m4.distance(&a1, &b1).unwrap();
        assert!(!pass && (d2 - 24.25).abs() < 1e-9, "{d2}");
        let b2 = track4([204.8, 4.6], [30.5, -0.4], 1.0, 0.04, 2);
        let (d2, pass) = g.m4.distance(&a1, &b2).unwrap();
        assert!(pass && (d2 - 9.85).abs() < 1e-9, "{d2}");
        assert!(gate4(GnssTerm::None, 4.0).cost_items(&a1, &b2).is_none());
        assert!(gate4(GnssTerm::All, 4.0).cost_items(&a1, &b1).is_some());
    }

    /// The floors: a position variance below 1 m^2 counts as 1 m^2; a
    /// coupled covariance takes the 4x4 form, equal to the 2x2 forms when
    /// the coupling is zero; beyond the candidate radius nothing passes;
    /// the Euclidean floor passes a close pair whatever its d^2.
    #[test]
    fn mahalanobis4_floors_forms_and_radius() {
        let g = gate4(GnssTerm::None, 0.0);
        let a = track4([0.0, 0.0], [30.0, 0.0], 1e-4, 0.01, 1);
        let b = track4([2.0, 0.0], [30.0, 0.0], 1e-4, 0.01, 1);
        let (d2, _) = g.m4.distance(&a, &b).unwrap();
        assert!((d2 - 2.0).abs() < 1e-12, "{d2}");
        // the same through the dense form: a zero-size coupling entry
        let mut bc = b;
        bc.cov[1] = 1e-300;
        bc.cov[4] = 1e-300;
        let (d2c, _) = g.m4.distance(&a, &bc).unwrap();
        assert!((d2c - d2).abs() < 1e-9);
        // position-velocity correlation (x with vx): [[2, 0.1], [0.1, 0.02]]
        let mut ac = a;
        ac.cov[2] = 0.05;
        ac.cov[8] = 0.05;
        let mut bv = b;
        bv.cov[2] = 0.05;
        bv.cov[8] = 0.05;
        bv.vel = [30.1, 0.0];
        let (d2, _) = g.m4.distance(&ac, &bv).unwrap();
        let (s_a, s_b, s_c, u, v) = (2.0, 0.1, 0.02, 2.0, 0.1);
        let expect = (u * u * s_c - 2.0 * u * v * s_b + v * v * s_a) / (s_a * s_c - s_b * s_b);
        assert!((d2 - expect).abs() < 1e-9, "{d2} vs {expect}");
        let far = track4([30.0, 0.0], [30.0, 0.0], 1e6, 1e6, 2);
        assert!(g.m4.distance(&a, &far).is_none());
        // Euclidean floor of 2.5 m: b at 2 m with a velocity 3 m/s off
        let fast = track4([2.0, 0.0], [33.0, 0.0], 1e-4, 0.01, 1);
        assert!(g.cost_items(&a, &fast).is_none());
        let mut gf = g;
        gf.m4.floor_m = 2.5;
        let c = gf.cost_items(&a, &fast).unwrap();
        assert!(c > CHI2_4, "keeps its d^2: {c}");
        let farther = track4([2.6, 0.0], [33.0, 0.0], 1e-4, 0.01, 1);
        assert!(gf.cost_items(&a, &farther).is_none());
    }

    const CHI2_4: f64 = crate::config::CHI2_4DF_P1EM4;

    #[test]
    fn sweep_equals_all_pairs_4d() {
        let mut s = 4321u64;
        let items: Vec<AssocItem> = (0..300)
            .map(|k| {
                let x = unit(&mut s) * 400.0;
                let y = (k % 4) as f64 * 3.5 + unit(&mut s) - 0.5;
                let v = 25.0 + 5.0 * unit(&mut s);
                track4([x, y], [v, 0.0], 0.5 + 4.0 * unit(&mut s), 0.5, k % 7)
            })
            .collect();
        // Both directions of travel (lanes 0-1 along +x, 2-3 along -x),
        // with undirected tracks among them: slow ones, ones near the
        // direction threshold, wide velocity variances.
        let both: Vec<AssocItem> = (0..400)
            .map(|k| {
                let x = unit(&mut s) * 300.0;
                let lane = k % 4;
                let y = lane as f64 * 3.5 - 5.25 + unit(&mut s) - 0.5;
                let sign = if lane < 2 { 1.0 } else { -1.0 };
                let (v, vv) = match k % 9 {
                    0 => (unit(&mut s) * 4.0, 0.5),
                    1 => (4.9 + 0.2 * unit(&mut s), 0.5 + 2.0 * unit(&mut s)),
                    2 => (25.0, 50.0 * unit(&mut s)),
                    _ => (20.0 + 10.0 * unit(&mut s), 0.01 + unit(&mut s)),
                };
                track4([x, y], [sign * v, 0.0], 0.5 + 4.0 * unit(&mut s), vv, k % 7)
            })
            .collect();
        // The same with every class (onboard tracks of shared sources,
        // the ego track with an uninformative velocity, which pairs only
        // with CPM objects inside the self-report radius), in-axis
        // position-velocity correlations and a few covariances that couple
        // the axes (the general form).
        let mut mixed = both.clone();
        for (k, it) in mixed.iter_mut().enumerate() {
            if k % 5 == 0 {
                it.class = TrackClass::Onboard;
                it.source = 100 + (k % 3) as u32;
            }
            if k % 3 == 0 {
                let c = 0.3 * (it.cov[0] * it.cov[10]).sqrt();
                it.cov[2] = c;
                it.cov[8] = c;
                it.cov[7] = -c.min((it.cov[5] * it.cov[15]).sqrt() * 0.3);
                it.cov[13] = it.cov[7];
            }
            if k % 37 == 0 {
                let c = 0.2 * (it.cov[0] * it.cov[5]).sqrt();
                it.cov[1] = c;
                it.cov[4] = c;
            }
        }
        mixed[200].class = TrackClass::Ego;
        mixed[200].source = 200;
        mixed[200].vel = [0.0, 0.0];
        mixed[200].cov[10] = 1e4;
        mixed[200].cov[15] = 1e4;
        let mut self_report = gate4(GnssTerm::CrossReference, 4.0);
        self_report.self_report_m = 12.0;
        let mut sc = PairScratch::default();
        // The per-track reach along x: narrow tracks (reach set by the
        // widest one), a wide track, no GNSS term, the Euclidean floor above
        // the reach of the narrowest tracks.
        let mut with_wide = items.clone();
        with_wide[17].cov[0] = 300.0;
        with_wide[17].pos_cov[0] = 300.0;
        let mut floored = gate4(GnssTerm::None, 0.0);
        floored.m4.floor_m = 8.0;
        for (items, g) in [
            (&items, gate4(GnssTerm::CrossReference, 4.0)),
            (&items, gate4(GnssTerm::All, 4.0)),
            (&items, floored),
            (&with_wide, gate4(GnssTerm::CrossReference, 4.0)),
            (&with_wide, floored),
            (&both, gate4(GnssTerm::CrossReference, 4.0)),
            (&both, floored),
            (&mixed, gate4(GnssTerm::CrossReference, 4.0)),
            (&mixed, floored),
            (&mixed, self_report),
        ] {
            let (mut a, mut b, mut groups) = (Vec::new(), Vec::new(), Vec::new());
            candidate_pairs_grouped(
                items,
                &g,
                CandidateSearch::Sweep,
                &mut sc,
                &mut a,
                &mut groups,
            );
            candidate_pairs(items, &g, CandidateSearch::AllPairs, &mut sc, &mut b);
            assert!(!a.is_empty());
            let exact = |v: &[Pair]| {
                let mut v: Vec<(u32, u32, u64)> =
                    v.iter().map(|p| (p.a, p.b, p.cost.to_bits())).collect();
                v.sort();
                v
            };
            assert_eq!(exact(&a), exact(&b));
            // groups: increasing offsets over all pairs, no track in two
            assert_eq!((groups[0], *groups.last().unwrap()), (0, a.len() as u32));
            let mut group_of = vec![u32::MAX; items.len()];
            for (gi, w) in groups.windows(2).enumerate() {
                for p in &a[w[0] as usize..w[1] as usize] {
                    for t in [p.a, p.b] {
                        let seen = &mut group_of[t as usize];
                        assert!(
                            *seen == u32::MAX || *seen == gi as u32,
                            "track {t} in two groups"
                        );
                        *seen = gi as u32;
                    }
                }
            }
        }
        // The ego track does pair (with CPM objects only).
        let mut ego_pairs = Vec::new();
        candidate_pairs(
            &mixed,
            &self_report,
            CandidateSearch::Sweep,
            &mut sc,
            &mut ego_pairs,
        );
        ego_pairs.retain(|p| p.a == 200 || p.b == 200);
        assert!(!ego_pairs.is_empty());
        assert!(ego_pairs.iter().all(|p| {
            let other = if p.a == 200 { p.b } else { p.a };
            mixed[other as usize].class == TrackClass::Cpm
        }));
        // The opposite directions do pair, but only within the floor.
        let mut opposite = Vec::new();
        candidate_pairs(
            &both,
            &floored,
            CandidateSearch::Sweep,
            &mut sc,
            &mut opposite,
        );
        assert!(opposite.iter().any(|p| {
            let (a, b) = (&both[p.a as usize], &both[p.b as usize]);
            a.vel[0] * b.vel[0] < -100.0
        }));
    }

    #[test]
    fn mahalanobis_hand_case() {
        let g = Gate {
            kind: GateKind::Mahalanobis,
            gate_m: 5.0,
            threshold: 9.21,
            m4: crate::gate::Mahalanobis4::default(),
            self_report_m: crate::config::DEFAULT_SELF_REPORT_RADIUS_M,
        };
        // S = diag(2, 8): d^2 = 4/2 + 16/8 = 4.
        let d2 = g
            .cost([0.0, 0.0], [1.0, 0.0, 4.0], [2.0, 4.0], [1.0, 0.0, 4.0])
            .unwrap();
        assert!((d2 - 4.0).abs() < 1e-12);
        assert!(
            g.cost([0.0, 0.0], [1.0, 0.0, 4.0], [5.0, 0.0], [1.0, 0.0, 4.0])
                .is_none()
        );
    }
}
