//! The OAR assignment, solved per connected component.

pub(super) use v2x_common::union_find::{find, union_min};

use super::rect::{RectScratch, solve_rect_with};
use super::{AssignScratch, Point, micrometres, near_pairs, refill};
#[cfg(any(test, feature = "testing"))]
use super::{dist, solve_rect};

/// The buffers of [`sparse_assignment_with`].
#[derive(Debug, Default)]
pub(super) struct SparseScratch {
    parent: Vec<usize>,
    comp_of_root: Vec<usize>,
    comp_of: Vec<usize>,
    local: Vec<usize>,
    has_edge: Vec<bool>,
    counts: Vec<[usize; 2]>,
    start: Vec<[usize; 2]>,
    a_flat: Vec<usize>,
    b_flat: Vec<usize>,
    e_count: Vec<usize>,
    e_fill: Vec<usize>,
    e_flat: Vec<(usize, usize, i64)>,
    cost: Vec<i64>,
    ws: RectScratch,
    degree: Vec<u32>,
    rest: Vec<(usize, usize, i64)>,
}

/// Solves a sparse assignment: only `edges` `(a, b, cost)` may pair;
/// pairing along an edge is worth its cost, not pairing costs
/// `unpaired_cost(k)` per row of a component whose smaller side has `k`
/// nodes. Returns the pairs per `a` index. Splits into connected components
/// (exact: no pair crosses components). The tests' entry point; the
/// evaluation calls [`sparse_assignment_with`].
#[cfg(test)]
pub(super) fn sparse_assignment(
    na: usize,
    nb: usize,
    edges: &[(usize, usize, i64)],
    unpaired_cost: impl Fn(usize, i64) -> i64,
) -> Vec<Option<usize>> {
    let mut result = Vec::new();
    sparse_assignment_with(
        &mut SparseScratch::default(),
        na,
        nb,
        edges,
        unpaired_cost,
        &mut result,
    );
    result
}

/// [`sparse_assignment`] with its buffers in `s` and the result in
/// `result` (the same steps on the same lists, so the same pairs).
pub(super) fn sparse_assignment_with(
    s: &mut SparseScratch,
    na: usize,
    nb: usize,
    edges: &[(usize, usize, i64)],
    unpaired_cost: impl Fn(usize, i64) -> i64,
    result: &mut Vec<Option<usize>>,
) {
    refill(result, na, None);
    if edges.is_empty() {
        return;
    }
    let SparseScratch {
        parent,
        comp_of_root,
        comp_of,
        local,
        has_edge,
        counts,
        start,
        a_flat,
        b_flat,
        e_count,
        e_fill,
        e_flat,
        cost,
        ws,
        degree,
        rest,
    } = s;
    // One-edge components (both ends of degree 1) decided at once, as the
    // component loop below decides them; the rest keeps its order, so its
    // components are the same node and edge lists in the same order (only
    // numbered without the one-edge ones; components are independent).
    refill(degree, na + nb, 0u32);
    for &(i, j, _) in edges {
        degree[i] += 1;
        degree[na + j] += 1;
    }
    rest.clear();
    for &(i, j, w) in edges {
        if degree[i] == 1 && degree[na + j] == 1 {
            if w < unpaired_cost(1, w) {
                result[i] = Some(j);
            }
        } else {
            rest.push((i, j, w));
        }
    }
    if rest.is_empty() {
        return;
    }
    let edges: &[(usize, usize, i64)] = rest;
    parent.clear();
    parent.extend(0..na + nb);
    for &(i, j, _) in edges {
        union_min(parent, i, na + j);
    }
    // Component index of each root (numbered in node order), local index
    // of each node (its rank among its component's nodes of its side).
    refill(comp_of_root, na + nb, usize::MAX);
    refill(comp_of, na + nb, usize::MAX);
    refill(local, na + nb, usize::MAX);
    refill(has_edge, na + nb, false);
    for &(i, j, _) in edges {
        has_edge[i] = true;
        has_edge[na + j] = true;
    }
    // Per component: node counts of each side.
    counts.clear();
    for node in 0..na + nb {
        if !has_edge[node] {
            continue;
        }
        let r = find(parent, node);
        if comp_of_root[r] == usize::MAX {
            comp_of_root[r] = counts.len();
            counts.push([0; 2]);
        }
        let c = comp_of_root[r];
        comp_of[node] = c;
        let side = usize::from(node >= na);
        local[node] = counts[c][side];
        counts[c][side] += 1;
    }
    // Flat lists, grouped by component, in node order and edge order (the
    // order of the per-component lists this replaced: same problems, so
    // the same results).
    let nc = counts.len();
    refill(start, nc + 1, [0usize; 2]);
    for c in 0..nc {
        start[c + 1][0] = start[c][0] + counts[c][0];
        start[c + 1][1] = start[c][1] + counts[c][1];
    }
    refill(a_flat, start[nc][0], 0usize);
    refill(b_flat, start[nc][1], 0usize);
    for node in 0..na + nb {
        let c = comp_of[node];
        if c == usize::MAX {
            continue;
        }
        if node < na {
            a_flat[start[c][0] + local[node]] = node;
        } else {
            b_flat[start[c][1] + local[node]] = node - na;
        }
    }
    refill(e_count, nc + 1, 0usize);
    for &(i, _, _) in edges {
        e_count[comp_of[i] + 1] += 1;
    }
    for c in 0..nc {
        e_count[c + 1] += e_count[c];
    }
    e_fill.clear();
    e_fill.extend_from_slice(e_count);
    refill(e_flat, edges.len(), (0usize, 0usize, 0i64));
    for &(i, j, w) in edges {
        let c = comp_of[i];
        e_flat[e_fill[c]] = (local[i], local[na + j], w);
        e_fill[c] += 1;
    }
    for c in 0..nc {
        let a_nodes = &a_flat[start[c][0]..start[c + 1][0]];
        let b_nodes = &b_flat[start[c][1]..start[c + 1][1]];
        let c_edges = &e_flat[e_count[c]..e_count[c + 1]];
        if a_nodes.len() == 1 && b_nodes.len() == 1 {
            // One edge: pair if that beats leaving both unpaired.
            let w = c_edges[0].2;
            if w < unpaired_cost(1, w) {
                result[a_nodes[0]] = Some(b_nodes[0]);
            }
            continue;
        }
        let max_w = c_edges.iter().map(|e| e.2).max().unwrap_or(0);
        let k = a_nodes.len().min(b_nodes.len());
        let forbidden = unpaired_cost(k, max_w);
        let a_rows = a_nodes.len() <= b_nodes.len();
        let (rows, cols) = if a_rows {
            (a_nodes.len(), b_nodes.len())
        } else {
            (b_nodes.len(), a_nodes.len())
        };
        cost.clear();
        cost.resize(rows * cols, forbidden);
        for &(la, lb, w) in c_edges {
            let (r, c) = if a_rows { (la, lb) } else { (lb, la) };
            cost[r * cols + c] = w;
        }
        solve_rect_with(ws, rows, cols, cost);
        for (r, &c) in ws.mate.iter().enumerate() {
            if cost[r * cols + c] < forbidden {
                let (la, lb) = if a_rows { (r, c) } else { (c, r) };
                result[a_nodes[la]] = Some(b_nodes[lb]);
            }
        }
    }
}

/// The OAR assignment (docs/model.md §7): per truth, the index of its matched
/// fused object. Pairs `threshold` or more apart are forbidden; the number
/// of pairs is maximised first, then the total distance minimised.
pub fn constrained(truth: &[Point], fused: &[Point], threshold: f64) -> Vec<Option<usize>> {
    constrained_from_pairs(truth, fused, &near_pairs(truth, fused, threshold))
}

/// [`constrained`] given its pairs: `pairs` must be `near_pairs(truth,
/// fused, threshold)` (the caller keeps them, e.g. for [`gospa_from_pairs`]).
pub fn constrained_from_pairs(
    truth: &[Point],
    fused: &[Point],
    pairs: &[(usize, usize, f64)],
) -> Vec<Option<usize>> {
    let mut out = Vec::new();
    constrained_from_pairs_into(truth, fused, pairs, &mut AssignScratch::default(), &mut out);
    out
}

/// [`constrained_from_pairs`] with its buffers in `s`, the assignment in
/// `out` (the same steps, so the same assignment).
pub fn constrained_from_pairs_into(
    truth: &[Point],
    fused: &[Point],
    pairs: &[(usize, usize, f64)],
    s: &mut AssignScratch,
    out: &mut Vec<Option<usize>>,
) {
    s.edges.clear();
    s.edges
        .extend(pairs.iter().map(|&(i, j, d)| (i, j, micrometres(d))));
    // Forbidden cost: more than k allowed pairs can ever cost, so one more
    // pair always wins (maximum cardinality first).
    sparse_assignment_with(
        &mut s.sparse,
        truth.len(),
        fused.len(),
        &s.edges,
        |k, max_w| (k as i64 + 1).saturating_mul(max_w + 1),
        out,
    );
}

#[cfg(any(test, feature = "testing"))]
/// The same assignment as [`constrained`], solved as ONE dense problem
/// (no component split): the reference for tests and the baseline of the
/// `eval` benchmark.
pub fn constrained_dense(truth: &[Point], fused: &[Point], threshold: f64) -> Vec<Option<usize>> {
    let thr_um = micrometres(threshold);
    let k = truth.len().min(fused.len());
    let forbidden = (k as i64 + 1) * (thr_um + 1);
    dense(truth, fused, |d| {
        if d < threshold {
            micrometres(d)
        } else {
            forbidden
        }
    })
    .into_iter()
    .map(|m| m.filter(|&(_, c)| c < forbidden).map(|(j, _)| j))
    .collect()
}

#[cfg(any(test, feature = "testing"))]
/// Dense min-cost assignment with `cost(d)`; per truth `(fused, cost)`.
fn dense(truth: &[Point], fused: &[Point], cost: impl Fn(f64) -> i64) -> Vec<Option<(usize, i64)>> {
    let mut out = vec![None; truth.len()];
    if truth.is_empty() || fused.is_empty() {
        return out;
    }
    let t_rows = truth.len() <= fused.len();
    let (rows, cols) = if t_rows {
        (truth.len(), fused.len())
    } else {
        (fused.len(), truth.len())
    };
    let mut m = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let (t, f) = if t_rows { (r, c) } else { (c, r) };
            m.push(cost(dist(truth[t], fused[f])));
        }
    }
    let sol = solve_rect(rows, cols, &m);
    for (r, &c) in sol.iter().enumerate() {
        let (t, f) = if t_rows { (r, c) } else { (c, r) };
        out[t] = Some((f, m[r * cols + c]));
    }
    out
}
