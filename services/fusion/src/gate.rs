//! Gating and candidate pairs (MODEL.md §5.2 step 1).
//!
//! Candidate pairs come from a sweep along x (the road is long and thin): the
//! tracks are sorted by x once and each track is compared only with the
//! tracks ahead of it inside the gate's reach along x. The all-pairs search is
//! kept as the benchmark baseline and the test oracle.

use crate::config::{CandidateSearch, GateKind};

/// What a track is, for the self-report rule of MODEL.md §5.1.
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
/// with CPM objects (MODEL.md §5.1); everything else is unrestricted here
/// (the one-track-per-source rule is checked separately).
#[inline]
pub fn classes_compatible(a: TrackClass, b: TrackClass) -> bool {
    match (a, b) {
        (TrackClass::Ego, other) | (other, TrackClass::Ego) => other == TrackClass::Cpm,
        _ => true,
    }
}

/// One track as association sees it: position, position covariance, its
/// source (dense index, canonical order) and class.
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
}

/// The gate of MODEL.md §5.2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Euclidean or Mahalanobis.
    pub kind: GateKind,
    /// Euclidean gate G, m.
    pub gate_m: f64,
    /// Mahalanobis threshold on d^2 (chi-square, 2 df).
    pub threshold: f64,
}

impl Gate {
    /// A Euclidean gate of `g` metres.
    pub fn euclidean(g: f64) -> Gate {
        Gate {
            kind: GateKind::Euclidean,
            gate_m: g,
            threshold: crate::config::CHI2_2DF_P99,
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
            GateKind::Mahalanobis => {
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

/// May items `i` and `j` be paired at all (different sources, compatible
/// classes)?
#[inline]
pub fn admissible(a: &AssocItem, b: &AssocItem) -> bool {
    a.source != b.source && classes_compatible(a.class, b.class)
}

/// Reusable buffers of [`candidate_pairs`].
#[derive(Debug, Default, Clone)]
pub struct PairScratch {
    order: Vec<(f64, u32)>,
    keys: Vec<u128>,
    sorted: Vec<AssocItem>,
    compact: Vec<SweepItem>,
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
        room(&mut self.order, m);
        room(&mut self.keys, m);
        room(&mut self.sorted, m);
        room(&mut self.compact, m);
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
        CandidateSearch::AllPairs => all_pairs(items, gate, out),
        CandidateSearch::Sweep => sweep_pairs(items, gate, scratch, out, groups),
    }
    if *groups.last().unwrap_or(&0) != out.len() as u32 {
        groups.push(out.len() as u32);
    }
}

/// The previous implementation of [`candidate_pairs`] (same pair set), kept
/// as the benchmark baseline and test oracle.
#[doc(hidden)]
pub fn candidate_pairs_reference(
    items: &[AssocItem],
    gate: &Gate,
    search: CandidateSearch,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
) {
    out.clear();
    match search {
        CandidateSearch::AllPairs => all_pairs(items, gate, out),
        CandidateSearch::Sweep => sweep_pairs_reference(items, gate, scratch, out),
    }
}

fn push_if(items: &[AssocItem], gate: &Gate, i: usize, j: usize, out: &mut Vec<Pair>) {
    let (a, b) = (&items[i], &items[j]);
    if !admissible(a, b) {
        return;
    }
    if let Some(cost) = gate.cost(a.pos, a.pos_cov, b.pos, b.pos_cov) {
        let (lo, hi) = if i < j { (i, j) } else { (j, i) };
        out.push(Pair {
            cost,
            a: lo as u32,
            b: hi as u32,
        });
    }
}

/// The n^2 baseline.
pub fn all_pairs(items: &[AssocItem], gate: &Gate, out: &mut Vec<Pair>) {
    for i in 0..items.len() {
        for j in (i + 1)..items.len() {
            push_if(items, gate, i, j, out);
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
        return sweep_euclidean(items, gate.gate_m, scratch, out, groups);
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
            if !admissible(a, b) {
                continue;
            }
            if let Some(cost) = gate.cost(a.pos, a.pos_cov, b.pos, b.pos_cov) {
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

/// The Euclidean case of [`sweep_pairs`] on the sorted keys in
/// `scratch.keys`: the same pairs with the same costs, groups and order,
/// from a compact copy of the sorted tracks (x, y, source, index, class
/// code) and a constant reach G; the class rule is evaluated only when the
/// ego track is present.
fn sweep_euclidean(
    items: &[AssocItem],
    gate_m: f64,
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
        let class = match it.class {
            TrackClass::Cpm => CLASS_CPM,
            TrackClass::Ego => CLASS_EGO,
            _ => CLASS_OTHER,
        };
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
            if a.source == b.source
                || (ego
                    && (a.class | b.class) & CLASS_EGO != 0
                    && (a.class | b.class) != (CLASS_EGO | CLASS_CPM))
            {
                continue;
            }
            // Gate::cost's Euclidean arm, term for term.
            let (dx, dy) = (b.x - a.x, b.y - a.y);
            let d2 = dx * dx + dy * dy;
            if d2 < g2 {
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

fn sweep_pairs_reference(
    items: &[AssocItem],
    gate: &Gate,
    scratch: &mut PairScratch,
    out: &mut Vec<Pair>,
) {
    let order = &mut scratch.order;
    order.clear();
    order.extend(
        items
            .iter()
            .enumerate()
            .map(|(i, it)| (it.pos[0], i as u32)),
    );
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let max_pxx = items.iter().fold(0.0f64, |m, it| m.max(it.pos_cov[0]));
    for p in 0..order.len() {
        let (xi, i) = order[p];
        let reach = gate.x_reach(items[i as usize].pos_cov[0], max_pxx);
        for &(xj, j) in &order[p + 1..] {
            if xj - xi >= reach {
                break;
            }
            push_if(items, gate, i as usize, j as usize, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(x: f64, y: f64, source: u32) -> AssocItem {
        AssocItem {
            pos: [x, y],
            pos_cov: [1.0, 0.0, 1.0],
            source,
            class: TrackClass::Onboard,
        }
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

    #[test]
    fn mahalanobis_hand_case() {
        let g = Gate {
            kind: GateKind::Mahalanobis,
            gate_m: 5.0,
            threshold: 9.21,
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
