//! Greedy association with merging and representative consistency
//! (`greedy-consistent`; docs/fusion.md, "Representative consistency").
//!
//! As the greedy of docs/model.md §5.2 (pairs by increasing cost, tie rule by
//! canonical indices, one track per source per cluster, the self-report
//! class rule), except that a join or a merge also requires the two
//! clusters' representatives to be a pair inside the gate. A cluster's
//! representative is its member with the smallest position trace (ties to
//! the smaller canonical index), the member CI nearly always keeps; so a
//! track with a wide covariance, gated with two distinct objects, cannot
//! chain them into one cluster.

use super::{AssocContext, Associator};
use crate::gate::{AssocItem, Pair, PairScratch, TrackClass, candidate_pairs_grouped};

const NONE: u32 = u32::MAX;

#[derive(Debug, Default, Clone)]
struct Cluster {
    items: Vec<u32>,
    /// Sorted source indices.
    sources: Vec<u32>,
    ego: bool,
    /// Holds a track that may not share a cluster with the ego track.
    not_ego: bool,
    /// Representative: the member with the smallest position trace.
    rep: u32,
}

fn trace(it: &AssocItem) -> f64 {
    it.pos_cov[0] + it.pos_cov[2]
}

impl Cluster {
    fn reset(&mut self) {
        self.items.clear();
        self.sources.clear();
        self.ego = false;
        self.not_ego = false;
        self.rep = NONE;
    }
    fn add(&mut self, idx: u32, items: &[AssocItem]) {
        let it = &items[idx as usize];
        self.items.push(idx);
        let p = self.sources.partition_point(|&s| s < it.source);
        self.sources.insert(p, it.source);
        match it.class {
            TrackClass::Ego => self.ego = true,
            TrackClass::Cpm => {}
            _ => self.not_ego = true,
        }
        self.rep = better_rep(self.rep, idx, items);
    }
    fn accepts(&self, it: &AssocItem) -> bool {
        if self.sources.binary_search(&it.source).is_ok() {
            return false;
        }
        match it.class {
            TrackClass::Ego => !self.not_ego,
            TrackClass::Cpm => true,
            _ => !self.ego,
        }
    }
}

/// The representative of {a's cluster, b}: smaller position trace, ties to
/// the smaller index (`a` may be NONE).
fn better_rep(a: u32, b: u32, items: &[AssocItem]) -> u32 {
    if a == NONE {
        return b;
    }
    let (ta, tb) = (trace(&items[a as usize]), trace(&items[b as usize]));
    match tb.total_cmp(&ta) {
        std::cmp::Ordering::Less => b,
        std::cmp::Ordering::Greater => a,
        std::cmp::Ordering::Equal => a.min(b),
    }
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

/// The `greedy-consistent` associator.
#[derive(Debug, Default, Clone)]
pub struct GreedyConsistent {
    pairs: Vec<Pair>,
    scratch: PairScratch,
    cluster_of: Vec<u32>,
    clusters: Vec<Cluster>,
    used: usize,
    merge_buf: Vec<u32>,
    remap: Vec<u32>,
    groups: Vec<u32>,
}

impl GreedyConsistent {
    fn new_cluster(&mut self) -> u32 {
        if self.used == self.clusters.len() {
            self.clusters.push(Cluster::default());
        }
        self.clusters[self.used].reset();
        self.used += 1;
        (self.used - 1) as u32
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

impl Associator for GreedyConsistent {
    fn name(&self) -> &'static str {
        "greedy-consistent"
    }

    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize {
        candidate_pairs_grouped(
            items,
            &ctx.gate,
            ctx.search,
            &mut self.scratch,
            &mut self.pairs,
            &mut self.groups,
        );
        // Increasing cost, ties by (a, b); costs are >= 0, so their bit
        // patterns order like the values (+ 0.0 turns -0.0 into +0.0).
        // Each group of the sweep (no two groups share a track) is sorted
        // on its own and the groups are visited in turn: a cluster only
        // grows along pairs, so it lies inside one group, and every
        // decision (the representatives included) reads only the clusters
        // of the pair's two tracks, so this is the global order's result.
        let key =
            |p: &Pair| ((p.cost + 0.0).to_bits() as u128) << 64 | (p.a as u128) << 32 | p.b as u128;
        for w in self.groups.windows(2) {
            self.pairs[w[0] as usize..w[1] as usize].sort_unstable_by_key(key);
        }
        self.cluster_of.clear();
        self.cluster_of.resize(items.len(), NONE);
        self.used = 0;
        let pairs = std::mem::take(&mut self.pairs);
        for p in &pairs {
            let (a, b) = (p.a, p.b);
            let (ca, cb) = (self.cluster_of[a as usize], self.cluster_of[b as usize]);
            match (ca, cb) {
                (NONE, NONE) => {
                    let c = self.new_cluster();
                    let cl = &mut self.clusters[c as usize];
                    cl.add(a, items);
                    cl.add(b, items);
                    self.cluster_of[a as usize] = c;
                    self.cluster_of[b as usize] = c;
                }
                (c, NONE) | (NONE, c) => {
                    let other = if ca == NONE { a } else { b };
                    let cl = &self.clusters[c as usize];
                    if cl.accepts(&items[other as usize])
                        && gated(ctx, items, cl.rep, other, (a, b))
                    {
                        self.clusters[c as usize].add(other, items);
                        self.cluster_of[other as usize] = c;
                    }
                }
                (c1, c2) if c1 != c2 => {
                    let (k1, k2) = (&self.clusters[c1 as usize], &self.clusters[c2 as usize]);
                    let conflict = (k1.ego && k2.not_ego) || (k2.ego && k1.not_ego);
                    if conflict
                        || !disjoint(&k1.sources, &k2.sources)
                        || !gated(ctx, items, k1.rep, k2.rep, (a, b))
                    {
                        continue;
                    }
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
                    big_cl.ego |= small_cl.ego;
                    big_cl.not_ego |= small_cl.not_ego;
                    big_cl.rep = better_rep(big_cl.rep, small_cl.rep, items);
                    self.clusters[small as usize] = small_cl;
                    self.clusters[small as usize].reset();
                }
                _ => {}
            }
        }
        self.pairs = pairs;
        labels.clear();
        labels.resize(items.len(), NONE);
        self.remap.clear();
        self.remap.resize(self.used, NONE);
        let mut next = 0u32;
        for i in 0..items.len() {
            let c = self.cluster_of[i];
            if c == NONE {
                labels[i] = next;
                next += 1;
            } else {
                if self.remap[c as usize] == NONE {
                    self.remap[c as usize] = next;
                    next += 1;
                }
                labels[i] = self.remap[c as usize];
            }
        }
        next as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assoc::Greedy;
    use crate::config::{CandidateSearch, GateKind, GnssTerm};
    use crate::gate::{Gate, Mahalanobis4};

    /// A track at (x, y) with speed vx, position variance pv (per axis) and
    /// velocity variance vv, from `source`.
    fn track(x: f64, y: f64, vx: f64, pv: f64, vv: f64, source: u32) -> AssocItem {
        let mut it = AssocItem::planar([x, y], [pv, 0.0, pv], source, TrackClass::Cpm);
        it.vel = [vx, 0.0];
        it.cov = crate::linalg::diag([pv, pv, vv, vv]);
        it.reference = source;
        it
    }

    fn ctx() -> AssocContext {
        AssocContext {
            gate: Gate {
                kind: GateKind::Mahalanobis4,
                m4: Mahalanobis4 {
                    gnss: GnssTerm::None,
                    ..Mahalanobis4::default()
                },
                ..Gate::euclidean(5.0)
            },
            search: CandidateSearch::Sweep,
        }
    }

    /// A and C are distinct vehicles 12 m apart at one speed (tight
    /// tracks); B, from a third source, is a wide track between them, gated
    /// with both. Greedy joins B with C and then A with that cluster
    /// (A-B-C, no source shared); representative consistency refuses the
    /// merge because A and C, the representatives, are not a gated pair.
    #[test]
    fn refuses_a_chain_of_distinct_objects() {
        let items = [
            track(0.0, 0.0, 30.0, 1.0, 0.01, 0),
            track(6.5, 0.0, 30.0, 40.0, 0.01, 1),
            track(12.0, 0.0, 30.0, 1.0, 0.01, 2),
        ];
        let c = ctx();
        assert!(c.gate.cost_items(&items[0], &items[1]).is_some());
        assert!(c.gate.cost_items(&items[1], &items[2]).is_some());
        assert!(c.gate.cost_items(&items[0], &items[2]).is_none());
        let mut labels = Vec::new();
        let n = Greedy::default().associate(&items, &c, &mut labels);
        assert_eq!(n, 1, "greedy chains A-B-C: {labels:?}");
        let n = GreedyConsistent::default().associate(&items, &c, &mut labels);
        assert_eq!(n, 2, "{labels:?}");
        // B (cost to C: 5.5^2 / 41 < 6.5^2 / 41 to A) joins C; A alone.
        assert_eq!(labels[1], labels[2]);
        assert_ne!(labels[0], labels[1]);
    }

    /// Where the representatives are gated the result is the greedy's:
    /// three sources, two objects each, well apart.
    #[test]
    fn equals_greedy_without_chains() {
        let mut items = Vec::new();
        for s in 0..3u32 {
            items.push(track(0.0 + 0.3 * s as f64, 0.0, 30.0, 1.0, 0.01, s));
            items.push(track(40.0 - 0.2 * s as f64, 3.5, 28.0, 1.0, 0.01, s));
        }
        let c = ctx();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let na = Greedy::default().associate(&items, &c, &mut a);
        let nb = GreedyConsistent::default().associate(&items, &c, &mut b);
        assert_eq!((na, nb), (2, 2));
        assert_eq!(a, b);
    }

    /// Group by group (the sweep) equals the global order (all pairs: one
    /// group), on a random scene of 4 lanes, 6 sources, noisy copies.
    #[test]
    fn groups_equal_the_global_order() {
        let mut s = 99u64;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut items = Vec::new();
        for src in 0..6u32 {
            for obj in 0..80 {
                if u() < 0.3 {
                    continue;
                }
                let x = obj as f64 * 9.0 + (obj % 4) as f64;
                let y = (obj % 4) as f64 * 3.5;
                let v = 25.0 + (obj % 5) as f64 * 0.5;
                let pv = 0.5 + 6.0 * u();
                items.push(track(
                    x + 3.0 * (u() - 0.5),
                    y + 2.0 * (u() - 0.5),
                    v + 0.2 * (u() - 0.5),
                    pv,
                    0.01 + 0.05 * u(),
                    src,
                ));
            }
        }
        let mut c = ctx();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let na = GreedyConsistent::default().associate(&items, &c, &mut a);
        c.search = CandidateSearch::AllPairs;
        let nb = GreedyConsistent::default().associate(&items, &c, &mut b);
        assert!(na < items.len());
        assert_eq!((na, a), (nb, b));
    }

    /// The ego track joins only CPM objects, as in the greedy.
    #[test]
    fn ego_rule() {
        let mut ego = track(0.0, 0.0, 30.0, 1.0, 0.01, 0);
        ego.class = TrackClass::Ego;
        let mut onboard = track(0.2, 0.0, 30.0, 1.0, 0.01, 1);
        onboard.class = TrackClass::Onboard;
        let cpm = track(0.1, 0.0, 30.0, 1.0, 0.01, 2);
        let items = [ego, onboard, cpm];
        let mut labels = Vec::new();
        let n = GreedyConsistent::default().associate(&items, &ctx(), &mut labels);
        assert_eq!(n, 2);
        assert_eq!(labels[0], labels[2]);
        assert_ne!(labels[0], labels[1]);
    }
}
