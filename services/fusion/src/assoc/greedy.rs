//! Greedy association with the merging step, exactly as docs/model.md §5.2.
//!
//! Tie rule: pairs are visited by increasing cost, equal costs by the
//! smaller canonical index, then the larger one, so the result is a function
//! of the canonical track list alone.
//!
//! Implementation: the pairs come in groups that share no track (from the
//! sweep along x) and each group is visited in the order of the exact key
//! (cost bits, a, b), the order of the tuple (exactly the global order's
//! result, see `associate`), sorted on 64-bit keys with an exact re-sort of
//! near-tie runs (`sort_group`); a cluster's source set is a `u128`
//! bit mask when there are at most 128 sources (the common case), else a
//! sorted list. A group with many tight pairs (copies of one object
//! centimetres apart, as noise-free and low-noise frames have them) is
//! first contracted: its tight blocks become clusters by union-find and only
//! the first pair between two blocks is sorted (`Greedy::contract_group`).
//! `GreedyReference` (tests and the `testing` feature) is the plain
//! implementation, the test oracle and benchmark baseline.
//!
//! The same code runs `greedy-consistent` ([`super::GreedyConsistent`]):
//! with representative consistency on, every group is sorted and visited
//! (the order-free and contraction shortcuts assume no further rule), each
//! cluster keeps its representative, and a join or merge also needs the
//! two representatives gated.

use v2x_common::union_find::{find as find_root, union_min};

use super::{AssocContext, Associator};
use crate::gate::{AssocItem, Gate, Pair, PairScratch, TrackClass, candidate_pairs_grouped};

const NONE: u32 = u32::MAX;
/// Cluster ids at and above this are components of order-free groups
/// (no [`Cluster`] record).
const FREE_BASE: u32 = 1 << 31;

#[derive(Debug, Default, Clone)]
struct Cluster {
    items: Vec<u32>,
    /// Source set as a bit mask (narrow mode, at most 128 sources).
    mask: u128,
    /// Sorted source indices (wide mode only).
    sources: Vec<u32>,
    ego: bool,
    /// The ego track's position, when `ego`.
    ego_pos: [f64; 2],
    /// Holds a track that may not share a cluster with the ego track.
    not_ego: bool,
    /// Representative (representative consistency only): the member with
    /// the smallest position trace, ties to the smaller index.
    rep: u32,
}

impl Cluster {
    fn reset(&mut self) {
        self.items.clear();
        self.sources.clear();
        self.mask = 0;
        self.ego = false;
        self.not_ego = false;
        self.rep = NONE;
    }
    #[inline]
    fn add(&mut self, idx: u32, it: &AssocItem, wide: bool) {
        // Room for one item per source was made by `presize`.
        self.items.push(idx);
        if wide {
            let p = self.sources.partition_point(|&s| s < it.source);
            self.sources.insert(p, it.source);
        } else {
            self.mask |= 1u128 << it.source;
        }
        match it.class {
            TrackClass::Ego => {
                self.ego = true;
                self.ego_pos = it.pos;
            }
            TrackClass::Cpm => {}
            _ => self.not_ego = true,
        }
    }
    /// May `it` join (one track per source; the class rule and the
    /// self-report radius of docs/model.md §5.1)?
    #[inline]
    fn accepts(&self, it: &AssocItem, wide: bool, items: &[AssocItem], gate: &Gate) -> bool {
        let has = if wide {
            self.sources.binary_search(&it.source).is_ok()
        } else {
            self.mask & (1u128 << it.source) != 0
        };
        if has {
            return false;
        }
        match it.class {
            TrackClass::Ego => {
                !self.not_ego && gate.all_within_self_report(it.pos, items, &self.items)
            }
            TrackClass::Cpm => !self.ego || gate.within_self_report(self.ego_pos, it.pos),
            _ => !self.ego,
        }
    }
}

/// Low key bits that carry a pair's index within its group.
const LOCAL_BITS: u32 = 12;
const LOCAL_MASK: u64 = (1 << LOCAL_BITS) - 1;

/// The exact visiting key of a pair: (cost bits, a, b) packed. Costs are
/// never negative, so their bit patterns order like the values (adding 0.0
/// turns -0.0 into +0.0).
#[inline]
fn exact_key(p: &Pair) -> u128 {
    (((p.cost + 0.0).to_bits() as u128) << 64) | ((p.a as u128) << 32) | p.b as u128
}

/// Appends the indices of `pairs[s..e]` to `order` in exact key order.
fn sort_group(pairs: &[Pair], s: usize, e: usize, keys: &mut Vec<u64>, order: &mut Vec<u32>) {
    sort_by_exact_key(pairs, e - s, |j| (s + j) as u32, keys, order);
}

/// Appends the `len` pair indices `at(0..len)` to `order` in exact key
/// order.
fn sort_by_exact_key(
    pairs: &[Pair],
    len: usize,
    at: impl Fn(usize) -> u32,
    keys: &mut Vec<u64>,
    order: &mut Vec<u32>,
) {
    if len <= 1 || len > LOCAL_MASK as usize + 1 {
        let start = order.len();
        order.extend((0..len).map(&at));
        order[start..].sort_unstable_by_key(|&k| exact_key(&pairs[k as usize]));
        return;
    }
    keys.clear();
    keys.extend(
        (0..len).map(|j| ((pairs[at(j) as usize].cost + 0.0).to_bits() & !LOCAL_MASK) | j as u64),
    );
    keys.sort_unstable();
    let start = order.len();
    order.extend(keys.iter().map(|&k| at((k & LOCAL_MASK) as usize)));
    // Runs whose costs agree above the local bits: exact order.
    let mut i = 0;
    while i < len {
        let hi = keys[i] >> LOCAL_BITS;
        let mut j = i + 1;
        while j < len && keys[j] >> LOCAL_BITS == hi {
            j += 1;
        }
        if j - i > 1 {
            order[start + i..start + j].sort_unstable_by_key(|&k| exact_key(&pairs[k as usize]));
        }
        i = j;
    }
}

/// The representative of {a's cluster, b}: smaller position trace, ties to
/// the smaller index (`a` may be NONE).
fn better_rep(a: u32, b: u32, items: &[AssocItem]) -> u32 {
    if a == NONE {
        return b;
    }
    let trace = |i: u32| items[i as usize].pos_cov[0] + items[i as usize].pos_cov[2];
    match trace(b).total_cmp(&trace(a)) {
        std::cmp::Ordering::Less => b,
        std::cmp::Ordering::Greater => a,
        std::cmp::Ordering::Equal => a.min(b),
    }
}

/// Are tracks `a` and `b` a pair inside the gate (the pair being visited,
/// or a gate evaluation)?
fn gated(ctx: &AssocContext, items: &[AssocItem], a: u32, b: u32, pair: (u32, u32)) -> bool {
    if (a, b) == pair || (b, a) == pair {
        return true;
    }
    ctx.gate
        .cost_items(&items[a as usize], &items[b as usize])
        .is_some()
}

fn disjoint(a: &[u32], b: &[u32]) -> bool {
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => return false,
        }
    }
    true
}

/// The greedy associator (registry name `greedy`).
#[derive(Debug, Default, Clone)]
pub struct Greedy {
    pairs: Vec<Pair>,
    keys64: Vec<u64>,
    order: Vec<u32>,
    groups: Vec<u32>,
    scratch: PairScratch,
    cluster_of: Vec<u32>,
    clusters: Vec<Cluster>,
    used: usize,
    merge_buf: Vec<u32>,
    remap: Vec<u32>,
    /// Per track / per source: the last group (+1) that saw it.
    track_seen: Vec<u32>,
    source_seen: Vec<u32>,
    /// Union-find parents of the tracks of order-free groups.
    parent: Vec<u32>,
    /// Components of order-free groups so far, and their dense labels.
    free_used: u32,
    free_remap: Vec<u32>,
    /// Tight-block contraction (`contract_group`): the cluster of each
    /// union-find root, the tracks seeded, the pairs left to sort and the
    /// best pair per block pair.
    root_cl: Vec<u32>,
    seeded: Vec<u32>,
    rest: Vec<u32>,
    best: Vec<u32>,
    best_used: Vec<u32>,
    /// Groups decided by the contraction (for tests and diagnostics).
    contracted: u64,
}

/// Smallest group (pairs) worth trying the contraction on.
const CONTRACT_MIN_PAIRS: usize = 24;

impl Greedy {
    /// An order-free group (see `associate`): its clusters are the connected
    /// components of its pairs, found by union-find; each component gets a
    /// fresh id from `FREE_BASE` in `cluster_of`.
    fn free_components(&mut self, s: usize, e: usize) {
        for p in &self.pairs[s..e] {
            for t in [p.a, p.b] {
                self.parent[t as usize] = t;
            }
        }
        for k in s..e {
            let Pair { a, b, .. } = self.pairs[k];
            union_min(&mut self.parent, a, b);
        }
        for k in s..e {
            let Pair { a, b, .. } = self.pairs[k];
            for t in [a, b] {
                if self.cluster_of[t as usize] != NONE {
                    continue;
                }
                let r = find_root(&mut self.parent, t);
                if self.cluster_of[r as usize] == NONE {
                    self.cluster_of[r as usize] = FREE_BASE + self.free_used;
                    self.free_used += 1;
                }
                self.cluster_of[t as usize] = self.cluster_of[r as usize];
            }
        }
    }

    /// Does the order of `pairs[s..e]` not matter (distinct sources, no ego
    /// track)? `stamp` is unique to the group and non-zero.
    fn free_order(
        pairs: &[Pair],
        items: &[AssocItem],
        track_seen: &mut [u32],
        source_seen: &mut [u32],
        stamp: u32,
    ) -> bool {
        for p in pairs {
            for t in [p.a, p.b] {
                let seen = &mut track_seen[t as usize];
                if *seen == stamp {
                    continue;
                }
                *seen = stamp;
                let it = &items[t as usize];
                let src = &mut source_seen[it.source as usize];
                if *src == stamp {
                    return false;
                }
                *src = stamp;
                if it.class == TrackClass::Ego {
                    return false;
                }
            }
        }
        true
    }

    /// Tight-block contraction of a group whose order matters (see
    /// `associate`, where the argument is given): its tight pairs (cost
    /// below `tight`) are decided by union-find when every tight component
    /// may be one cluster, the components become clusters, and of the
    /// other pairs only those the visiting order can act on are sorted and
    /// appended to `order`. Returns false, with nothing changed, when the
    /// group is small, has few tight pairs, or a tight component holds two
    /// tracks of one source or the ego track with an onboard or CAM track.
    fn contract_group(
        &mut self,
        s: usize,
        e: usize,
        items: &[AssocItem],
        gate: &Gate,
        tight: f64,
        wide: bool,
    ) -> bool {
        let len = e - s;
        if len < CONTRACT_MIN_PAIRS {
            return false;
        }
        let n_tight: usize = self.pairs[s..e]
            .iter()
            .map(|p| (p.cost < tight) as usize)
            .sum();
        if n_tight * 3 < len {
            return false;
        }
        for p in &self.pairs[s..e] {
            for t in [p.a, p.b] {
                self.parent[t as usize] = t;
                self.root_cl[t as usize] = NONE;
            }
        }
        for p in &self.pairs[s..e] {
            if p.cost < tight {
                union_min(&mut self.parent, p.a, p.b);
            }
        }
        let used0 = self.used;
        self.seeded.clear();
        for k in s..e {
            let Pair { cost, a, b } = self.pairs[k];
            if cost >= tight {
                continue;
            }
            for t in [a, b] {
                if self.cluster_of[t as usize] != NONE {
                    continue;
                }
                let r = find_root(&mut self.parent, t) as usize;
                let c = if self.root_cl[r] == NONE {
                    let c = self.new_cluster();
                    self.root_cl[r] = c;
                    c
                } else {
                    self.root_cl[r]
                };
                let it = &items[t as usize];
                let cl = &mut self.clusters[c as usize];
                if !cl.accepts(it, wide, items, gate) {
                    for &u in &self.seeded {
                        self.cluster_of[u as usize] = NONE;
                    }
                    self.used = used0;
                    return false;
                }
                cl.add(t, it, wide);
                self.cluster_of[t as usize] = c;
                self.seeded.push(t);
            }
        }
        self.contracted += 1;
        // The other pairs. One inside a block is a skip; of the pairs
        // between two blocks only the first in the visiting order can act.
        let m = self.used - used0;
        let dedup = m * m <= 8 * len;
        if dedup {
            self.best.clear();
            self.best.resize(m * m, NONE);
            self.best_used.clear();
        }
        self.rest.clear();
        for k in s..e {
            let p = &self.pairs[k];
            if p.cost < tight {
                continue;
            }
            let (ca, cb) = (self.cluster_of[p.a as usize], self.cluster_of[p.b as usize]);
            if ca == NONE || cb == NONE {
                self.rest.push(k as u32);
                continue;
            }
            if ca == cb {
                continue;
            }
            if !dedup {
                self.rest.push(k as u32);
                continue;
            }
            let (i, j) = ((ca as usize - used0), (cb as usize - used0));
            let slot = i.min(j) * m + i.max(j);
            let cur = self.best[slot];
            if cur == NONE {
                self.best[slot] = k as u32;
                self.best_used.push(slot as u32);
            } else if exact_key(p) < exact_key(&self.pairs[cur as usize]) {
                self.best[slot] = k as u32;
            }
        }
        if dedup {
            for &slot in &self.best_used {
                self.rest.push(self.best[slot as usize]);
            }
        }
        let rest = std::mem::take(&mut self.rest);
        sort_by_exact_key(
            &self.pairs,
            rest.len(),
            |j| rest[j],
            &mut self.keys64,
            &mut self.order,
        );
        self.rest = rest;
        true
    }

    fn new_cluster(&mut self) -> u32 {
        if self.used == self.clusters.len() {
            self.clusters.push(Cluster::default());
        }
        self.clusters[self.used].reset();
        self.used += 1;
        (self.used - 1) as u32
    }

    /// May clusters `c1` and `c2` merge (no shared source, no ego
    /// conflict: the class rule and the self-report radius)?
    fn mergeable(&self, c1: u32, c2: u32, wide: bool, items: &[AssocItem], gate: &Gate) -> bool {
        let (k1, k2) = (&self.clusters[c1 as usize], &self.clusters[c2 as usize]);
        let far = |k: &Cluster, other: &Cluster| {
            k.ego && !gate.all_within_self_report(k.ego_pos, items, &other.items)
        };
        let conflict =
            (k1.ego && k2.not_ego) || (k2.ego && k1.not_ego) || far(k1, k2) || far(k2, k1);
        let overlap = if wide {
            !disjoint(&k1.sources, &k2.sources)
        } else {
            k1.mask & k2.mask != 0
        };
        !(conflict || overlap)
    }

    /// Merges two mergeable clusters (the smaller into the larger); with
    /// `items` (representative consistency), keeps the representative.
    fn merge(&mut self, c1: u32, c2: u32, wide: bool, items: Option<&[AssocItem]>) {
        let (k1, k2) = (&self.clusters[c1 as usize], &self.clusters[c2 as usize]);
        // Merge the smaller into the larger.
        let (big, small) = if k1.items.len() >= k2.items.len() {
            (c1, c2)
        } else {
            (c2, c1)
        };
        let small_cl = std::mem::take(&mut self.clusters[small as usize]);
        let big_cl = &mut self.clusters[big as usize];
        for &i in &small_cl.items {
            self.cluster_of[i as usize] = big;
        }
        big_cl.items.extend_from_slice(&small_cl.items);
        if wide {
            self.merge_buf.clear();
            let (x, y) = (&big_cl.sources, &small_cl.sources);
            let (mut i, mut j) = (0, 0);
            while i < x.len() || j < y.len() {
                if j >= y.len() || (i < x.len() && x[i] < y[j]) {
                    self.merge_buf.push(x[i]);
                    i += 1;
                } else {
                    self.merge_buf.push(y[j]);
                    j += 1;
                }
            }
            std::mem::swap(&mut big_cl.sources, &mut self.merge_buf);
        } else {
            big_cl.mask |= small_cl.mask;
        }
        if small_cl.ego {
            big_cl.ego_pos = small_cl.ego_pos;
        }
        big_cl.ego |= small_cl.ego;
        big_cl.not_ego |= small_cl.not_ego;
        if let Some(items) = items {
            big_cl.rep = better_rep(big_cl.rep, small_cl.rep, items);
        }
        // Keep the emptied cluster's buffers for reuse.
        self.clusters[small as usize] = small_cl;
        self.clusters[small as usize].reset();
    }
}

use crate::gate::room;

impl Greedy {
    /// Sizes every buffer of a call on `m` items ahead of it (see
    /// [`room`]): no allocation in the steady state of a stage loop, where
    /// inputs vary around a stable size.
    fn presize(&mut self, m: usize, n_sources: usize) {
        room(&mut self.pairs, 4 * m);
        room(&mut self.keys64, 4 * m);
        room(&mut self.order, 4 * m);
        room(&mut self.groups, m + 1);
        for v in [
            &mut self.cluster_of,
            &mut self.merge_buf,
            &mut self.remap,
            &mut self.track_seen,
            &mut self.source_seen,
            &mut self.parent,
            &mut self.free_remap,
            &mut self.root_cl,
            &mut self.seeded,
            &mut self.rest,
            &mut self.best_used,
        ] {
            room(v, m);
        }
        room(&mut self.best, 8 * m);
        room(&mut self.clusters, m);
        while self.clusters.len() < m {
            self.clusters.push(Cluster {
                items: Vec::new(),
                mask: 0,
                sources: Vec::new(),
                ego: false,
                ego_pos: [0.0; 2],
                not_ego: false,
                rep: NONE,
            });
        }
        // A cluster holds at most one track per source (merges too), so
        // room for `n_sources` items (and source indices) is room for any
        // cluster of the call.
        let wide = n_sources > 128;
        // A call opens at most `m` clusters.
        for cl in &mut self.clusters[..m] {
            room(&mut cl.items, n_sources);
            if wide {
                room(&mut cl.sources, n_sources);
            }
        }
        self.scratch.presize(m);
    }
}

impl Associator for Greedy {
    fn name(&self) -> &'static str {
        "greedy"
    }

    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize {
        self.associate_with(items, ctx, labels, false)
    }

    fn plain_greedy(&self) -> bool {
        true
    }
}

impl Greedy {
    /// The greedy association; `consistent`: with representative
    /// consistency (`greedy-consistent`).
    pub(super) fn associate_with(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
        consistent: bool,
    ) -> usize {
        let n_sources = items.iter().map(|it| it.source as usize + 1).max();
        self.presize(items.len(), n_sources.unwrap_or(0));
        // Step 1: pairs under the gate, in groups that share no track.
        candidate_pairs_grouped(
            items,
            &ctx.gate,
            ctx.search,
            &mut self.scratch,
            &mut self.pairs,
            &mut self.groups,
        );
        // Step 2: increasing distance; tie rule (a, b) canonical indices.
        // Costs are >= 0, so their bit patterns order like the values
        // (+ 0.0 turns a -0.0 into +0.0); the packed key orders exactly like
        // the tuple (cost bits, a, b).
        //
        // The pairs are visited one group at a time (groups of the sweep:
        // no two groups share a track), each group's pairs in that order.
        // This is the global order's result exactly: a cluster only ever
        // grows along pairs, so it lies inside one group, and every decision
        // reads only the clusters of the pair's two tracks. Sorting many
        // small groups is cheaper than one big sort and keeps each in cache.
        //
        // Within a group, the pairs are sorted on 64-bit keys: the cost bits
        // with their lowest LOCAL_BITS replaced by the pair's index in the
        // group. That orders by cost except among costs equal in all higher
        // bits (relative difference below 2^-40); each such run is then
        // re-sorted by the exact (cost bits, a, b), so the final order is
        // exactly the tuple order.
        //
        // A group whose tracks all come from different sources, and which
        // does not hold the ego track (whose class rule and self-report
        // radius can refuse a join), needs no sort: there every pair joins its two tracks'
        // clusters (no `accepts` or merge check can fail), so in any
        // visiting order the clusters are the group's connected components,
        // found by union-find (`free_components`) without visiting pairs.
        // (Representative consistency is a further rule: there every group
        // is sorted.)
        self.order.clear();
        self.cluster_of.clear();
        self.cluster_of.resize(items.len(), NONE);
        self.parent.resize(items.len(), 0);
        self.free_used = 0;
        self.track_seen.clear();
        self.track_seen.resize(items.len(), 0);
        let max_source = items.iter().map(|it| it.source).max().unwrap_or(0);
        self.source_seen.clear();
        self.source_seen.resize(max_source as usize + 1, 0);
        self.root_cl.resize(items.len(), NONE);
        let wide = items.iter().any(|it| it.source >= 128);
        self.used = 0;
        let tight = ctx.gate.limit() / 16.0;
        let groups = std::mem::take(&mut self.groups);
        for (g, w) in groups.windows(2).enumerate() {
            let (s, e) = (w[0] as usize, w[1] as usize);
            if consistent {
                sort_group(&self.pairs, s, e, &mut self.keys64, &mut self.order);
            } else if Greedy::free_order(
                &self.pairs[s..e],
                items,
                &mut self.track_seen,
                &mut self.source_seen,
                g as u32 + 1,
            ) {
                self.free_components(s, e);
            } else if !self.contract_group(s, e, items, &ctx.gate, tight, wide) {
                sort_group(&self.pairs, s, e, &mut self.keys64, &mut self.order);
            }
        }
        self.groups = groups;
        let order = std::mem::take(&mut self.order);
        if consistent {
            self.visit(&order, items, &ctx.gate, wide, Some(ctx));
        } else {
            self.visit(&order, items, &ctx.gate, wide, None);
        }
        self.order = order;
        // Step 3: dense labels; leftovers become singletons.
        labels.clear();
        labels.resize(items.len(), NONE);
        self.remap.clear();
        self.remap.resize(self.used, NONE);
        self.free_remap.clear();
        self.free_remap.resize(self.free_used as usize, NONE);
        let mut next = 0u32;
        for i in 0..items.len() {
            let c = self.cluster_of[i];
            if c == NONE {
                labels[i] = next;
                next += 1;
            } else {
                let r = if c >= FREE_BASE {
                    &mut self.free_remap[(c - FREE_BASE) as usize]
                } else {
                    &mut self.remap[c as usize]
                };
                if *r == NONE {
                    *r = next;
                    next += 1;
                }
                labels[i] = *r;
            }
        }
        next as usize
    }

    /// Step 2 proper: the pairs `order` in turn, each joining, merging or
    /// skipped by the greedy's rules; with `consistent` (the context), a
    /// join or merge also needs the two clusters' representatives gated.
    #[inline(always)]
    fn visit(
        &mut self,
        order: &[u32],
        items: &[AssocItem],
        gate: &Gate,
        wide: bool,
        consistent: Option<&AssocContext>,
    ) {
        let reps = consistent.map(|_| items);
        for &k in order {
            let Pair { a, b, .. } = self.pairs[k as usize];
            let (ca, cb) = (self.cluster_of[a as usize], self.cluster_of[b as usize]);
            match (ca, cb) {
                (NONE, NONE) => {
                    let c = self.new_cluster();
                    let cl = &mut self.clusters[c as usize];
                    cl.add(a, &items[a as usize], wide);
                    cl.add(b, &items[b as usize], wide);
                    if consistent.is_some() {
                        cl.rep = better_rep(better_rep(NONE, a, items), b, items);
                    }
                    self.cluster_of[a as usize] = c;
                    self.cluster_of[b as usize] = c;
                }
                (c, NONE) | (NONE, c) => {
                    let other = if ca == NONE { a } else { b };
                    let cl = &mut self.clusters[c as usize];
                    if cl.accepts(&items[other as usize], wide, items, gate)
                        && consistent.is_none_or(|ctx| gated(ctx, items, cl.rep, other, (a, b)))
                    {
                        cl.add(other, &items[other as usize], wide);
                        if consistent.is_some() {
                            cl.rep = better_rep(cl.rep, other, items);
                        }
                        self.cluster_of[other as usize] = c;
                    }
                }
                (c1, c2)
                    if c1 != c2
                        && self.mergeable(c1, c2, wide, items, gate)
                        && consistent.is_none_or(|ctx| {
                            let (r1, r2) = (
                                self.clusters[c1 as usize].rep,
                                self.clusters[c2 as usize].rep,
                            );
                            gated(ctx, items, r1, r2, (a, b))
                        }) =>
                {
                    self.merge(c1, c2, wide, reps);
                }
                _ => {}
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gate::{CandidateSearch, Gate};

    fn it(x: f64, y: f64, source: u32) -> AssocItem {
        AssocItem {
            pos: [x, y],
            pos_cov: [1.0, 0.0, 1.0],
            vel: [0.0; 2],
            cov: [0.0; 16],
            reference: 0,
            source,
            class: TrackClass::Onboard,
        }
    }

    fn run(items: &[AssocItem]) -> Vec<Vec<u32>> {
        let ctx = AssocContext {
            gate: Gate::euclidean(5.0),
            search: CandidateSearch::Sweep,
        };
        let mut labels = Vec::new();
        let n = Greedy::default().associate(items, &ctx, &mut labels);
        let mut groups = vec![Vec::new(); n];
        for (i, &l) in labels.iter().enumerate() {
            groups[l as usize].push(i as u32);
        }
        groups.sort();
        groups
    }

    #[test]
    fn two_sources_two_objects() {
        // Source 0 sees objects at x=0 and x=20; source 1 at x=0.5 and x=21.
        let items = [
            it(0.0, 0.0, 0),
            it(20.0, 0.0, 0),
            it(0.5, 0.0, 1),
            it(21.0, 0.0, 1),
        ];
        assert_eq!(run(&items), vec![vec![0, 2], vec![1, 3]]);
    }

    #[test]
    fn chain_joined_by_merging() {
        // Sources 0,1 pair at d=1 ({0,1}), sources 2,3 at d=1 ({2,3}); the
        // link 1-2 (d=3) joins both clusters through the merging step.
        let items = [
            it(0.0, 0.0, 0),
            it(1.0, 0.0, 1),
            it(4.0, 0.0, 2),
            it(5.0, 0.0, 3),
        ];
        assert_eq!(run(&items), vec![vec![0, 1, 2, 3]]);
    }

    #[test]
    fn merge_blocked_by_shared_source() {
        // {0(s0),1(s1)} and {2(s0),3(s2)}: the link 1-2 (d=3) would merge two
        // clusters that both hold source 0, so it is skipped.
        let items = [
            it(0.0, 0.0, 0),
            it(1.0, 0.0, 1),
            it(4.0, 0.0, 0),
            it(5.0, 0.0, 2),
        ];
        assert_eq!(run(&items), vec![vec![0, 1], vec![2, 3]]);
    }

    #[test]
    fn pair_blocked_because_cluster_holds_source() {
        // {0(s0), 1(s1)} at d=1; track 2 of source 1 at 2 m from track 0 may
        // not join (the cluster already holds source 1): it stays alone.
        let items = [it(0.0, 0.0, 0), it(1.0, 0.0, 1), it(-2.0, 0.0, 1)];
        assert_eq!(run(&items), vec![vec![0, 1], vec![2]]);
    }

    #[test]
    fn pair_just_outside_gate() {
        let items = [
            it(0.0, 0.0, 0),
            it(5.0, 0.0, 1),
            it(100.0, 0.0, 0),
            it(104.999, 0.0, 1),
        ];
        assert_eq!(run(&items), vec![vec![0], vec![1], vec![2, 3]]);
    }

    #[test]
    fn group_sort_is_the_exact_tuple_order() {
        // Costs with exact ties (0 and 1.0), ties in all but the lowest
        // mantissa bits, -0.0, and distinct costs; indices in scrambled
        // order. The order must equal sorting the exact (cost, a, b) keys.
        let one = 1.0f64.to_bits();
        let costs = [
            0.0,
            -0.0,
            1.0,
            f64::from_bits(one + 1),
            f64::from_bits(one + 7),
            f64::from_bits(one + 4095),
            f64::from_bits(one + 4096),
            1.0,
            0.25,
            3.5,
            0.0,
        ];
        // Small and large groups, random costs in [0, 25) among the
        // special ones.
        for size in [60, 300, 3000] {
            let mut pairs = Vec::new();
            let mut s = 3u32;
            for k in 0..size {
                s = s.wrapping_mul(1103515245).wrapping_add(12345);
                let cost = if k % 2 == 0 {
                    costs[(k / 2) % costs.len()]
                } else {
                    (s >> 8) as f64 / (1u32 << 24) as f64 * 25.0
                };
                let a = (s >> 8) % 50;
                pairs.push(Pair {
                    cost,
                    a,
                    b: a + 1 + (k as u32 % 7),
                });
            }
            let (mut keys, mut order) = (Vec::new(), Vec::new());
            sort_group(&pairs, 0, pairs.len(), &mut keys, &mut order);
            let mut want: Vec<u32> = (0..pairs.len() as u32).collect();
            want.sort_by_key(|&k| exact_key(&pairs[k as usize]));
            let got: Vec<u128> = order
                .iter()
                .map(|&k| exact_key(&pairs[k as usize]))
                .collect();
            let exp: Vec<u128> = want
                .iter()
                .map(|&k| exact_key(&pairs[k as usize]))
                .collect();
            assert_eq!(got, exp, "size {size}");
        }
    }

    #[test]
    fn ego_only_with_cpm() {
        let mut items = vec![it(0.0, 0.0, 0), it(0.5, 0.0, 1), it(0.2, 0.0, 2)];
        items[0].class = TrackClass::Ego;
        items[1].class = TrackClass::Onboard;
        items[2].class = TrackClass::Cpm;
        // ego-cpm (0.2) pair first; the onboard track (0.3 from the cpm) may
        // not join a cluster holding the ego.
        assert_eq!(run(&items), vec![vec![0, 2], vec![1]]);
    }
}

#[cfg(test)]
mod component_tests {
    use super::*;
    use crate::assoc::GreedyReference;
    use crate::gate::{CandidateSearch, Gate};

    /// Uniform draws in [0, 1) from a seeded LCG (test scenes).
    fn unit_stream(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Sweep groups that hold several components (vehicles side by side in
    /// lanes too far apart to pair, seen by the same sources), some of them
    /// order-free and some not (a source with two tracks inside the gate,
    /// the ego track next to onboard tracks): the same labels as the
    /// reference greedy.
    #[test]
    fn groups_split_into_components_equal_the_reference() {
        let ctx = AssocContext {
            gate: Gate::euclidean(5.0),
            search: CandidateSearch::Sweep,
        };
        let mut u = unit_stream(9);
        for case in 0..200 {
            let mut items = Vec::new();
            for obj in 0..(2 + case % 6) {
                let (x, y) = (3.0 * obj as f64 + u(), [-5.25, 5.25, 1.75][obj % 3]);
                for src in 0..(2 + (case + obj) % 5) as u32 {
                    let class = if src == 0 && case % 4 == 1 {
                        TrackClass::Ego
                    } else if src % 2 == 0 {
                        TrackClass::Cpm
                    } else {
                        TrackClass::Onboard
                    };
                    items.push(AssocItem {
                        pos: [x + u() - 0.5, y + u() - 0.5],
                        pos_cov: [1.0, 0.0, 1.0],
                        vel: [0.0; 2],
                        cov: [0.0; 16],
                        reference: 0,
                        source: src + if class == TrackClass::Ego { 100 } else { 0 },
                        class,
                    });
                    if (case + obj + src as usize).is_multiple_of(7) {
                        // a second track of this source near the first
                        let mut dup = *items.last().unwrap();
                        dup.pos[0] += 1.0 + u();
                        items.push(dup);
                    }
                }
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            let na = Greedy::default().associate(&items, &ctx, &mut a);
            let nb = GreedyReference::default().associate(&items, &ctx, &mut b);
            assert_eq!((na, &a), (nb, &b), "case {case}");
        }
    }

    /// Three tight blocks, A = sources 0..6 at x = 0, B = sources 6..12
    /// spread over x = 3.5..4.4, C = sources 6 and 12..17 at y = 3.7 (B and
    /// C share source 6, and are out of the gate of each other). Visited in
    /// order, the A-B pair at 3.5 m merges A and B before the A-C pairs at
    /// 3.7 m, which are then refused: {A, B}, {C}. Keeping an A-B pair other
    /// than the first (up to 4.4 m) would merge A and C instead.
    #[test]
    fn block_pairs_keep_their_first_pair() {
        let ctx = AssocContext {
            gate: Gate::euclidean(5.0),
            search: CandidateSearch::Sweep,
        };
        let mut items = Vec::new();
        let mut push = |x: f64, y: f64, source: u32| {
            items.push(AssocItem {
                pos: [x, y],
                pos_cov: [1.0, 0.0, 1.0],
                vel: [0.0; 2],
                cov: [0.0; 16],
                reference: 0,
                source,
                class: TrackClass::Cpm,
            })
        };
        for k in 0..6u32 {
            push(0.001 * k as f64, 0.0, k);
        }
        for k in 0..6u32 {
            push(3.5 + 0.18 * k as f64, 0.0, 6 + k);
        }
        for (k, src) in [6u32, 12, 13, 14, 15, 16].into_iter().enumerate() {
            push(0.001 * k as f64, 3.7, src);
        }
        let mut g = Greedy::default();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let na = g.associate(&items, &ctx, &mut a);
        let nb = GreedyReference::default().associate(&items, &ctx, &mut b);
        assert_eq!(g.contracted, 1, "the group is contracted");
        assert_eq!((na, &a), (nb, &b));
        assert_eq!(na, 2);
        assert!(a[..12].iter().all(|&l| l == a[0]), "{a:?}");
        assert!(a[12..].iter().all(|&l| l == a[12] && l != a[0]), "{a:?}");
    }

    /// Scenes as the study's noise-free and low-noise ego frames make them:
    /// many sources per object, copies centimetres (or 1e-13 m) apart,
    /// vehicles side by side in adjacent lanes (3.5 m, inside the gate) and
    /// bumper to bumper, seen by overlapping sources, so the groups need an
    /// order; some with a source's second track inside a tight block or the
    /// ego track next to onboard copies (the contraction must decline), some
    /// spread beyond the tight cost, some under the Mahalanobis gate.
    /// Labels equal the reference greedy; both the contraction and its
    /// refusal are exercised.
    #[test]
    fn contracted_groups_equal_the_reference() {
        let mut u = unit_stream(21);
        let (mut contracted, mut declined) = (0u64, 0u64);
        for case in 0..300 {
            let spread = [1e-13, 0.05, 0.3, 0.8, 2.0][case % 5];
            let gate = if case % 7 == 3 {
                Gate {
                    kind: crate::config::GateKind::Mahalanobis,
                    ..Gate::euclidean(5.0)
                }
            } else {
                Gate::euclidean(5.0)
            };
            let ctx = AssocContext {
                gate,
                search: CandidateSearch::Sweep,
            };
            let n_sources = 4 + case % 9;
            let mut items = Vec::new();
            let lanes = [-5.25, -1.75, 1.75, 5.25];
            for obj in 0..(3 + case % 5) {
                let x = 4.0 * (obj / 2) as f64 + 2.0 * u();
                let y = lanes[(obj + case) % 4];
                for src in 0..n_sources as u32 {
                    if u() < 0.25 {
                        continue; // this source does not see it
                    }
                    let class = if src == 0 && case % 6 == 1 {
                        TrackClass::Ego
                    } else if src < 3 {
                        TrackClass::Onboard
                    } else {
                        TrackClass::Cpm
                    };
                    if class == TrackClass::Ego && obj > 0 {
                        continue;
                    }
                    items.push(AssocItem {
                        pos: [x + spread * (u() - 0.5), y + spread * (u() - 0.5)],
                        pos_cov: [0.5 + u(), 0.1 * u(), 0.5 + u()],
                        vel: [0.0; 2],
                        cov: [0.0; 16],
                        reference: 0,
                        source: src,
                        class,
                    });
                    if (case + obj + src as usize).is_multiple_of(11) {
                        let mut dup = *items.last().unwrap();
                        dup.pos[0] += spread * u();
                        items.push(dup);
                    }
                }
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            let mut g = Greedy::default();
            let na = g.associate(&items, &ctx, &mut a);
            let nb = GreedyReference::default().associate(&items, &ctx, &mut b);
            assert_eq!((na, &a), (nb, &b), "case {case}");
            if g.contracted > 0 {
                contracted += 1;
            } else {
                declined += 1;
            }
        }
        assert!(contracted > 30, "contracted {contracted}");
        assert!(declined > 20, "declined {declined}");
    }
}
