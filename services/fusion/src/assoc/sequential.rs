//! Sequential optimal assignment (docs/model.md §5.2 alternatives): the sources
//! are taken one by one in canonical order; the tracks of each are assigned
//! to the clusters built so far by an optimal assignment (Hungarian or
//! auction), and unassigned tracks open new clusters.
//!
//! Choices where docs/model.md is silent:
//! - a cluster is represented by the mean position of its members and the
//!   mean of their position covariances (for the Mahalanobis gate);
//! - the cost of a pair is the gate cost (squared Euclidean or squared
//!   Mahalanobis distance) and leaving a track unassigned costs the gate
//!   limit (G^2 or the threshold), the usual global-nearest-neighbour form;
//!   pairs outside the gate or of incompatible classes are forbidden;
//! - the problem is split into the connected components of the gated
//!   track-cluster graph, each solved exactly on integer costs (cost /
//!   limit scaled by 1e9 and rounded), so ties are resolved identically by
//!   both solvers only up to equal total cost.

use pathfinding::prelude::{Matrix, kuhn_munkres};
use v2x_common::union_find::{find, union_min};

use super::{AssocContext, Associator};
use crate::gate::{AssocItem, CandidateSearch, TrackClass};

const NONE: u32 = u32::MAX;
/// Integer scale of a normalised cost (cost / limit).
const COST_SCALE: f64 = 1e9;

/// Which optimal assignment solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolverKind {
    /// Kuhn-Munkres (pathfinding crate).
    Hungarian,
    /// Bertsekas' forward auction with epsilon scaling (this crate).
    Auction,
}

#[derive(Debug, Clone, Copy)]
struct SeqCluster {
    sum: [f64; 2],
    cov_sum: [f64; 3],
    n: u32,
    ego: bool,
    not_ego: bool,
    /// The ego track's position, when the cluster holds it.
    ego_pos: [f64; 2],
}

impl SeqCluster {
    fn centroid(&self) -> ([f64; 2], [f64; 3]) {
        let k = 1.0 / self.n as f64;
        (
            [self.sum[0] * k, self.sum[1] * k],
            [
                self.cov_sum[0] * k,
                self.cov_sum[1] * k,
                self.cov_sum[2] * k,
            ],
        )
    }
    fn add(&mut self, it: &AssocItem) {
        self.sum[0] += it.pos[0];
        self.sum[1] += it.pos[1];
        for k in 0..3 {
            self.cov_sum[k] += it.pos_cov[k];
        }
        self.n += 1;
        match it.class {
            TrackClass::Ego => {
                self.ego = true;
                self.ego_pos = it.pos;
            }
            TrackClass::Cpm => {}
            _ => self.not_ego = true,
        }
    }
}

/// Source-by-source optimal assignment (registry names `hungarian`,
/// `auction`).
#[derive(Debug, Clone)]
pub struct Sequential {
    kind: SolverKind,
    clusters: Vec<SeqCluster>,
    by_x: Vec<(f64, u32)>,
    edges: Vec<(u32, u32, f64)>,
    parent: Vec<u32>,
    comp_rows: Vec<u32>,
    comp_cols: Vec<u32>,
    col_index: Vec<u32>,
    row_index: Vec<u32>,
    weights: Vec<i64>,
    assign: Vec<usize>,
}

impl Sequential {
    /// A sequential associator with the given solver.
    pub fn new(kind: SolverKind) -> Sequential {
        Sequential {
            kind,
            clusters: Vec::new(),
            by_x: Vec::new(),
            edges: Vec::new(),
            parent: Vec::new(),
            comp_rows: Vec::new(),
            comp_cols: Vec::new(),
            col_index: Vec::new(),
            row_index: Vec::new(),
            weights: Vec::new(),
            assign: Vec::new(),
        }
    }
}

impl Associator for Sequential {
    fn name(&self) -> &'static str {
        match self.kind {
            SolverKind::Hungarian => "hungarian",
            SolverKind::Auction => "auction",
        }
    }

    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize {
        labels.clear();
        labels.resize(items.len(), NONE);
        self.clusters.clear();
        let gate = &ctx.gate;
        let limit = gate.limit();
        let mut start = 0;
        while start < items.len() {
            let src = items[start].source;
            let mut end = start + 1;
            while end < items.len() && items[end].source == src {
                end += 1;
            }
            let m = end - start;
            let k = self.clusters.len();
            // Candidate edges track -> cluster.
            self.edges.clear();
            if k > 0 {
                self.by_x.clear();
                let mut max_pxx = 0.0f64;
                for (c, cl) in self.clusters.iter().enumerate() {
                    let (p, cov) = cl.centroid();
                    max_pxx = max_pxx.max(cov[0]);
                    self.by_x.push((p[0], c as u32));
                }
                self.by_x
                    .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                for t in 0..m {
                    let it = &items[start + t];
                    let (lo, hi) = match ctx.search {
                        #[cfg(any(test, feature = "testing"))]
                        CandidateSearch::AllPairs => (0, self.by_x.len()),
                        CandidateSearch::Sweep => {
                            let r = gate.x_reach(it.pos_cov[0], max_pxx);
                            let lo = self.by_x.partition_point(|e| e.0 <= it.pos[0] - r);
                            let hi = self.by_x.partition_point(|e| e.0 < it.pos[0] + r);
                            (lo, hi)
                        }
                    };
                    for e in lo..hi {
                        let c = self.by_x[e].1;
                        let cl = &self.clusters[c as usize];
                        let (p, cov) = cl.centroid();
                        // docs/model.md §5.1: the ego track pairs with CPM
                        // tracks only, within the self-report radius (of
                        // the ego's position, not of its cluster's mean).
                        let compatible = match it.class {
                            TrackClass::Ego => !cl.not_ego && gate.within_self_report(it.pos, p),
                            TrackClass::Cpm => {
                                !cl.ego || gate.within_self_report(it.pos, cl.ego_pos)
                            }
                            _ => !cl.ego,
                        };
                        if !compatible {
                            continue;
                        }
                        if let Some(cost) = gate.cost(it.pos, it.pos_cov, p, cov) {
                            self.edges.push((t as u32, c, cost));
                        }
                    }
                }
            }
            // Components over nodes: rows 0..m, clusters m..m+k.
            self.parent.clear();
            self.parent.extend(0..(m + k) as u32);
            for &(t, c, _) in &self.edges {
                union_min(&mut self.parent, t, m as u32 + c);
            }
            // Sort edges by component root, then row, then cluster.
            let parent = &mut self.parent;
            let mut keyed: Vec<(u32, u32, u32, f64)> = self
                .edges
                .iter()
                .map(|&(t, c, cost)| (0, t, c, cost))
                .collect();
            for e in keyed.iter_mut() {
                e.0 = find(parent, e.1);
            }
            keyed.sort_unstable_by_key(|a| (a.0, a.1, a.2));
            let mut assigned = vec![NONE; m];
            self.col_index.clear();
            self.col_index.resize(k, NONE);
            self.row_index.clear();
            self.row_index.resize(m, NONE);
            let mut e0 = 0;
            while e0 < keyed.len() {
                let root = keyed[e0].0;
                let mut e1 = e0;
                while e1 < keyed.len() && keyed[e1].0 == root {
                    e1 += 1;
                }
                self.comp_rows.clear();
                self.comp_cols.clear();
                for e in &keyed[e0..e1] {
                    if self.row_index[e.1 as usize] == NONE {
                        self.row_index[e.1 as usize] = self.comp_rows.len() as u32;
                        self.comp_rows.push(e.1);
                    }
                    if self.col_index[e.2 as usize] == NONE {
                        self.col_index[e.2 as usize] = self.comp_cols.len() as u32;
                        self.comp_cols.push(e.2);
                    }
                }
                let r = self.comp_rows.len();
                let nc = self.comp_cols.len() + r;
                let forbidden = -(COST_SCALE as i64) * (r as i64 + 2) * 4;
                self.weights.clear();
                self.weights.resize(r * nc, forbidden);
                for row in 0..r {
                    self.weights[row * nc + self.comp_cols.len() + row] = -(COST_SCALE as i64);
                }
                for e in &keyed[e0..e1] {
                    let row = self.row_index[e.1 as usize] as usize;
                    let col = self.col_index[e.2 as usize] as usize;
                    let w = -((e.3 / limit).clamp(0.0, 1.0) * COST_SCALE).round() as i64;
                    self.weights[row * nc + col] = w;
                }
                self.assign.clear();
                match self.kind {
                    SolverKind::Hungarian => {
                        let mat = Matrix::from_vec(r, nc, self.weights.clone())
                            .expect("matrix dimensions match the vector length");
                        let (_, a) = kuhn_munkres(&mat);
                        self.assign.extend(a);
                    }
                    SolverKind::Auction => {
                        self.assign.resize(r, 0);
                        auction_assign(r, nc, &self.weights, forbidden, &mut self.assign);
                    }
                }
                for row in 0..r {
                    let col = self.assign[row];
                    if col < self.comp_cols.len() {
                        assigned[self.comp_rows[row] as usize] = self.comp_cols[col];
                    }
                }
                for &t in &self.comp_rows {
                    self.row_index[t as usize] = NONE;
                }
                for &c in &self.comp_cols {
                    self.col_index[c as usize] = NONE;
                }
                e0 = e1;
            }
            for t in 0..m {
                let it = &items[start + t];
                let c = if assigned[t] == NONE {
                    self.clusters.push(SeqCluster {
                        sum: [0.0; 2],
                        cov_sum: [0.0; 3],
                        n: 0,
                        ego: false,
                        not_ego: false,
                        ego_pos: [0.0; 2],
                    });
                    (self.clusters.len() - 1) as u32
                } else {
                    assigned[t]
                };
                self.clusters[c as usize].add(it);
                labels[start + t] = c;
            }
            start = end;
        }
        self.clusters.len()
    }
}

/// Forward auction (Bertsekas) with epsilon scaling for a rectangular
/// problem: `rows <= cols`, benefits `a` row-major (`rows x cols`),
/// `forbidden` marks impossible pairs. Every row must have at least one
/// allowed column and a complete assignment must exist. Writes the column
/// of each row to `assign`.
///
/// The problem is made square with `cols - rows` dummy persons of benefit 0
/// for every column (epsilon scaling with retained prices is only exact for
/// square problems); benefits are multiplied by `cols + 1` and the final
/// epsilon is 1, so the result is optimal for integer benefits.
pub fn auction_assign(rows: usize, cols: usize, a: &[i64], forbidden: i64, assign: &mut [usize]) {
    const FREE: usize = usize::MAX;
    let n = cols;
    let scale = n as i64 + 1;
    let ok = |v: i64| v > forbidden;
    let benefit = |i: usize, j: usize| -> Option<i64> {
        if i < rows {
            let v = a[i * cols + j];
            ok(v).then_some(v * scale)
        } else {
            Some(0)
        }
    };
    let (mut lo, mut hi) = (0i64, 0i64);
    for &v in a.iter().filter(|&&v| ok(v)) {
        lo = lo.min(v * scale);
        hi = hi.max(v * scale);
    }
    let range = (hi - lo).max(1);
    let mut price = vec![0i64; n];
    let mut owner = vec![FREE; n];
    let mut person = vec![FREE; n];
    let mut eps = (range / 4).max(1);
    let mut queue: Vec<usize> = Vec::with_capacity(n);
    loop {
        owner.iter_mut().for_each(|o| *o = FREE);
        person.iter_mut().for_each(|x| *x = FREE);
        queue.clear();
        queue.extend((0..n).rev());
        while let Some(i) = queue.pop() {
            let (mut best, mut bj, mut second) = (i64::MIN, FREE, i64::MIN);
            for j in 0..n {
                let Some(v) = benefit(i, j) else { continue };
                let val = v - price[j];
                if val > best {
                    second = best;
                    best = val;
                    bj = j;
                } else if val > second {
                    second = val;
                }
            }
            if bj == FREE {
                continue;
            }
            let second = if second == i64::MIN {
                best - range - eps
            } else {
                second
            };
            price[bj] += best - second + eps;
            if owner[bj] != FREE {
                let prev = owner[bj];
                person[prev] = FREE;
                queue.push(prev);
            }
            owner[bj] = i;
            person[i] = bj;
        }
        if eps == 1 {
            break;
        }
        eps = (eps / 5).max(1);
    }
    assign[..rows].copy_from_slice(&person[..rows]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auction_matches_hungarian_on_small_problems() {
        let mut s = 99u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as i64
        };
        for trial in 0..200 {
            let rows = 1 + (trial % 5);
            let cols = rows + (trial % 3) + rows; // + dummies
            let forbidden = -1_000_000_000;
            let mut w = vec![forbidden; rows * cols];
            for r in 0..rows {
                for c in 0..cols {
                    if next() % 3 != 0 {
                        w[r * cols + c] = -(next() % 1000);
                    }
                }
                w[r * cols + cols - rows + r] = -1000; // own dummy
            }
            let mat = Matrix::from_vec(rows, cols, w.clone()).unwrap();
            let (best, _) = kuhn_munkres(&mat);
            let mut assign = vec![0; rows];
            auction_assign(rows, cols, &w, forbidden, &mut assign);
            let mut used = std::collections::HashSet::new();
            let mut total = 0;
            for r in 0..rows {
                assert!(used.insert(assign[r]), "column used twice");
                assert!(w[r * cols + assign[r]] > forbidden);
                total += w[r * cols + assign[r]];
            }
            assert_eq!(total, best, "trial {trial}");
        }
    }
}
