//! The plain greedy implementation, the oracle of the equivalence tests and
//! the benchmark baseline (the crate's tests and the `testing` feature
//! only; not registered by name). Greedy association with the merging
//! step, exactly as docs/model.md §5.2: every pair sorted at once, sorted
//! source lists, and the plain sweep along x for the candidate pairs.
//!
//! Tie rule: pairs are visited by increasing cost, equal costs by the
//! smaller canonical index, then the larger one, so the result is a function
//! of the canonical track list alone.

use super::{AssocContext, Associator};
use crate::gate::{AssocItem, CandidateSearch, Gate, Pair, TrackClass, all_pairs};

const NONE: u32 = u32::MAX;

#[derive(Debug, Default, Clone)]
struct Cluster {
    items: Vec<u32>,
    /// Sorted source indices.
    sources: Vec<u32>,
    ego: bool,
    /// The ego track's position, when `ego`.
    ego_pos: [f64; 2],
    /// Holds a track that may not share a cluster with the ego track.
    not_ego: bool,
}

impl Cluster {
    fn reset(&mut self) {
        self.items.clear();
        self.sources.clear();
        self.ego = false;
        self.not_ego = false;
    }
    fn add(&mut self, idx: u32, it: &AssocItem) {
        self.items.push(idx);
        let p = self.sources.partition_point(|&s| s < it.source);
        self.sources.insert(p, it.source);
        match it.class {
            TrackClass::Ego => {
                self.ego = true;
                self.ego_pos = it.pos;
            }
            TrackClass::Cpm => {}
            _ => self.not_ego = true,
        }
    }
    fn accepts(&self, it: &AssocItem, items: &[AssocItem], gate: &Gate) -> bool {
        if self.sources.binary_search(&it.source).is_ok() {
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

/// Every admissible pair inside the gate by the plain sweep (sort by
/// (x, index), compare each track with those ahead within the gate's x
/// reach) or by all pairs.
pub fn candidate_pairs_reference(
    items: &[AssocItem],
    gate: &Gate,
    search: CandidateSearch,
    out: &mut Vec<Pair>,
) {
    out.clear();
    if search != CandidateSearch::Sweep {
        return all_pairs(items, gate, out);
    }
    let mut order: Vec<(f64, u32)> = items
        .iter()
        .enumerate()
        .map(|(i, it)| (it.pos[0], i as u32))
        .collect();
    order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let max_pxx = items.iter().fold(0.0f64, |m, it| m.max(it.pos_cov[0]));
    for p in 0..order.len() {
        let (xi, i) = order[p];
        let reach = gate.x_reach(items[i as usize].pos_cov[0], max_pxx);
        for &(xj, j) in &order[p + 1..] {
            if xj - xi >= reach {
                break;
            }
            let (a, b) = (&items[i as usize], &items[j as usize]);
            if !gate.admissible(a, b) {
                continue;
            }
            if let Some(cost) = gate.cost_items(a, b) {
                out.push(Pair {
                    cost,
                    a: i.min(j),
                    b: i.max(j),
                });
            }
        }
    }
}

/// The reference greedy associator (same results as [`super::Greedy`]).
#[derive(Debug, Default, Clone)]
pub struct GreedyReference {
    pairs: Vec<Pair>,
    cluster_of: Vec<u32>,
    clusters: Vec<Cluster>,
    used: usize,
    merge_buf: Vec<u32>,
}

impl GreedyReference {
    fn new_cluster(&mut self) -> u32 {
        if self.used == self.clusters.len() {
            self.clusters.push(Cluster::default());
        }
        self.clusters[self.used].reset();
        self.used += 1;
        (self.used - 1) as u32
    }
}

impl Associator for GreedyReference {
    fn name(&self) -> &'static str {
        "greedy"
    }

    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize {
        // Step 1: pairs under the gate.
        candidate_pairs_reference(items, &ctx.gate, ctx.search, &mut self.pairs);
        // Step 2: increasing distance; tie rule (a, b) canonical indices.
        // Costs are >= 0, so their bit patterns order like the values
        // (+ 0.0 turns a -0.0 into +0.0).
        self.pairs
            .sort_unstable_by_key(|p| ((p.cost + 0.0).to_bits(), p.a, p.b));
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
                    cl.add(a, &items[a as usize]);
                    cl.add(b, &items[b as usize]);
                    self.cluster_of[a as usize] = c;
                    self.cluster_of[b as usize] = c;
                }
                (c, NONE) | (NONE, c) => {
                    let other = if ca == NONE { a } else { b };
                    let cl = &mut self.clusters[c as usize];
                    if cl.accepts(&items[other as usize], items, &ctx.gate) {
                        cl.add(other, &items[other as usize]);
                        self.cluster_of[other as usize] = c;
                    }
                }
                (c1, c2) if c1 != c2 => {
                    let (k1, k2) = (&self.clusters[c1 as usize], &self.clusters[c2 as usize]);
                    let far = |k: &Cluster, other: &Cluster| {
                        k.ego
                            && !ctx
                                .gate
                                .all_within_self_report(k.ego_pos, items, &other.items)
                    };
                    let conflict = (k1.ego && k2.not_ego)
                        || (k2.ego && k1.not_ego)
                        || far(k1, k2)
                        || far(k2, k1);
                    if conflict || !disjoint(&k1.sources, &k2.sources) {
                        continue;
                    }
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
                    if small_cl.ego {
                        big_cl.ego_pos = small_cl.ego_pos;
                    }
                    big_cl.ego |= small_cl.ego;
                    big_cl.not_ego |= small_cl.not_ego;
                    // Keep the emptied cluster's buffers for reuse.
                    self.clusters[small as usize] = small_cl;
                    self.clusters[small as usize].reset();
                }
                _ => {}
            }
        }
        self.pairs = pairs;
        // Step 3: dense labels; leftovers become singletons.
        labels.clear();
        labels.resize(items.len(), NONE);
        let mut remap = vec![NONE; self.used];
        let mut next = 0u32;
        for i in 0..items.len() {
            let c = self.cluster_of[i];
            if c == NONE {
                labels[i] = next;
                next += 1;
            } else {
                if remap[c as usize] == NONE {
                    remap[c as usize] = next;
                    next += 1;
                }
                labels[i] = remap[c as usize];
            }
        }
        next as usize
    }
}
