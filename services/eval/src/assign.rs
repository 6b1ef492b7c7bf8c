//! Optimal one-to-one assignments between ground truth and fused objects
//! (MODEL.md §7), and GOSPA.
//!
//! All assignments are exact minimum-cost assignments on INTEGER costs
//! (distances in micrometres), solved by successive shortest augmenting
//! paths with potentials ([`solve_rect`], `solve_geometric`); integer
//! costs make the result independent of summation order and
//! bit-reproducible. Two near-equal alternatives within rounding (0.5 µm
//! per pair) may be decided either way.
//!
//! - [`constrained`]: the OAR assignment. Pairs `threshold` or more apart
//!   are forbidden; among assignments, the one with the most pairs wins and,
//!   among those, the one with the least total distance. It is solved per
//!   connected component of the bipartite "closer than the threshold"
//!   graph: a pair never crosses components, so the components are
//!   independent problems and the split is exact. A component is a cost
//!   matrix with the allowed distances and a forbidden cost `BIG` larger
//!   than `(k + 1)` times the largest allowed cost (`k` pairs at most), so
//!   one more pair always outweighs any distance saving.
//! - [`unconstrained`]: the literal reading (MODEL.md §7
//!   `oar_unconstrained`): minimise the total distance over all pairs
//!   (every object of the smaller side assigned), then count pairs under
//!   the threshold. One problem, solved exactly by a matrix-free lazy
//!   geometric search (`solve_geometric`) when the larger side is at
//!   least twice the smaller, otherwise by the dense solver's own steps:
//!   its warm start found geometrically (`nearest_distinct`) when that is
//!   the whole answer, else `solve_rect_keyed`, [`solve_rect`] replayed on
//!   the same integer costs held as `f64` keys so that its scan vectorises
//!   (the same assignment bit for bit, ties included);
//!   [`unconstrained_dense`] (`solve_rect` on the `i64` matrix) is the
//!   tests' oracle and the fallback outside the keyed solver's range.
//! - [`gospa`]: GOSPA with alpha = 2 (García-Fernández, Rahmathullah,
//!   Svensson, 2020), whose own optimal assignment pairs objects closer than
//!   c; solved per component like [`constrained`].

/// A point in the evaluation frame (metres, relative to the ego's true centre).
pub type Point = [f64; 2];

fn dist(a: Point, b: Point) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    (dx * dx + dy * dy).sqrt()
}

/// Metres to integer micrometres (saturating; NaN becomes the maximum).
fn micrometres(d: f64) -> i64 {
    const MAX_UM: f64 = 1e15; // 1e9 m: far beyond any road, far below overflow
    let v = d * 1e6;
    if v.is_nan() {
        return MAX_UM as i64;
    }
    if v <= 0.0 {
        return 0;
    }
    if v >= MAX_UM {
        return MAX_UM as i64;
    }
    // `v.round()` (half away from zero) without the libm call it compiles
    // to on baseline x86-64: truncate, then compare the exact fraction.
    let t = v as i64;
    let frac = v - t as f64;
    t + i64::from(frac >= 0.5)
}

/// Minimum-cost assignment of every row to a distinct column
/// (`rows <= cols`), `cost` row-major `rows x cols`. Returns, per row, its
/// column. Shortest augmenting paths with potentials (Kuhn-Munkres /
/// Jonker-Volgenant style), O(rows^2 cols) worst case and much less on
/// geometric instances, where an augmenting path is usually short.
///
/// # Panics
/// If `rows > cols` or `cost.len() != rows * cols` (internal use only).
pub fn solve_rect(rows: usize, cols: usize, cost: &[i64]) -> Vec<usize> {
    let mut ws = RectScratch::default();
    solve_rect_with(&mut ws, rows, cols, cost);
    ws.mate
}

/// The working buffers of [`solve_rect`], reused across the many small
/// problems of one tick (the components of [`constrained`] and
/// [`gospa`]) instead of a dozen allocations per problem.
#[derive(Debug, Default)]
struct RectScratch {
    u: Vec<i64>,
    v: Vec<i64>,
    owner: Vec<usize>,
    mate: Vec<usize>,
    d: Vec<i64>,
    way: Vec<usize>,
    drow: Vec<i64>,
    tj: Vec<usize>,
    td: Vec<i64>,
    tv: Vec<i64>,
    tw: Vec<usize>,
    finals: Vec<usize>,
    reached: Vec<usize>,
}

/// [`solve_rect`] in `ws` (the same steps, so the same result); the
/// assignment is `ws.mate`.
fn solve_rect_with(ws: &mut RectScratch, rows: usize, cols: usize, cost: &[i64]) {
    assert!(rows <= cols, "solve_rect needs rows <= cols");
    assert_eq!(cost.len(), rows * cols);
    const NONE: usize = usize::MAX;
    const INF: i64 = i64::MAX / 4;
    // Potentials: u_i + v_j <= c_ij, equality on assigned pairs, v_j <= 0
    // and v_j = 0 on free columns (the optimality conditions of the
    // rectangular problem). Each row starts a Dijkstra search over the
    // reduced costs `c_ij - u_i - v_j >= 0` from itself to the nearest
    // free column, keeping absolute tentative distances (no per-step
    // shift of every column) and the not yet finalised columns in compact
    // position-aligned lists (no per-step test of finalised ones, one
    // gather per cell).
    let RectScratch {
        u,
        v,
        owner,
        mate,
        d,
        way,
        drow,
        tj,
        td,
        tv,
        tw,
        finals,
        reached,
    } = ws;
    let reset = |x: &mut Vec<usize>, n: usize| {
        x.clear();
        x.resize(n, NONE);
    };
    u.clear();
    u.resize(rows, 0);
    v.clear();
    v.resize(cols, 0);
    reset(owner, cols);
    reset(mate, rows);
    d.clear();
    d.resize(cols, INF);
    reset(way, cols);
    drow.clear();
    drow.resize(rows, 0);
    finals.clear();
    reached.clear();
    // Warm start (row reduction): u_i = min_j c_ij with v = 0 is feasible,
    // and a row whose cheapest column is still free takes it (a tight
    // pair; free columns keep v = 0), so only the others need a search.
    for i in 0..rows {
        let row = &cost[i * cols..(i + 1) * cols];
        let (best, &cmin) = row
            .iter()
            .enumerate()
            .min_by_key(|&(_, &c)| c)
            .expect("rows <= cols, so cols > 0");
        u[i] = cmin;
        if owner[best] == NONE {
            owner[best] = i;
            mate[i] = best;
        }
    }
    for s in 0..rows {
        if mate[s] != NONE {
            continue;
        }
        // The columns not yet finalised, position-aligned: index, tentative
        // distance, potential, predecessor row.
        tj.clear();
        tj.extend(0..cols);
        td.clear();
        td.resize(cols, INF);
        tv.clear();
        tv.extend_from_slice(v);
        tw.clear();
        tw.resize(cols, NONE);
        let mut i0 = s;
        drow[s] = 0;
        reached.push(s);
        let (end, dist_end) = loop {
            let row = &cost[i0 * cols..(i0 + 1) * cols];
            let base = drow[i0] - u[i0];
            let mut best = INF;
            let mut best_pos = 0;
            let cells = tj
                .iter()
                .zip(td.iter_mut())
                .zip(tv.iter().zip(tw.iter_mut()));
            for (pos, ((&j, dj), (&vj, wj))) in cells.enumerate() {
                let cand = base + row[j] - vj;
                if cand < *dj {
                    *dj = cand;
                    *wj = i0;
                }
                if *dj < best {
                    best = *dj;
                    best_pos = pos;
                }
            }
            let j = tj.swap_remove(best_pos);
            td.swap_remove(best_pos);
            tv.swap_remove(best_pos);
            way[j] = tw.swap_remove(best_pos);
            d[j] = best;
            finals.push(j);
            if owner[j] == NONE {
                break (j, best);
            }
            i0 = owner[j];
            drow[i0] = best;
            reached.push(i0);
        };
        for &j in finals.iter() {
            v[j] -= dist_end - d[j];
        }
        for &i in reached.iter() {
            u[i] += dist_end - drow[i];
        }
        let mut j = end;
        loop {
            let i = way[j];
            let prev = mate[i];
            owner[j] = i;
            mate[i] = j;
            if i == s {
                break;
            }
            j = prev;
        }
        finals.clear();
        reached.clear();
    }
}

/// The pairs of [`near_pairs`]`(a, b, r)` restricted to the points kept:
/// `a_new[i]` (`b_new[j]`) is the index of `a[i]` (`b[j]`) in the kept
/// subset, numbered in order, or `usize::MAX` if dropped. The result is
/// exactly `near_pairs(a_kept, b_kept, r)`: that list holds every pair
/// closer than `r` (the x window only skips pairs with `|dx| >= r`, never
/// closer than `r`), ordered by `a` index, then by `(x, index)` of `b`, and
/// an order-preserving renumbering keeps both orders; the distances are
/// the same `dist` of the same points.
pub fn restrict_pairs(
    pairs: &[(usize, usize, f64)],
    a_new: &[usize],
    b_new: &[usize],
) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    restrict_pairs_into(pairs, a_new, b_new, &mut out);
    out
}

/// [`restrict_pairs`] into `out` (cleared first; reused across ticks).
pub fn restrict_pairs_into(
    pairs: &[(usize, usize, f64)],
    a_new: &[usize],
    b_new: &[usize],
    out: &mut Vec<(usize, usize, f64)>,
) {
    out.clear();
    out.extend(pairs.iter().filter_map(|&(i, j, d)| {
        let (i, j) = (a_new[i], b_new[j]);
        (i != usize::MAX && j != usize::MAX).then_some((i, j, d))
    }));
}

/// Pairs `(i, j, d)` with `dist(a[i], b[j]) < r`, found through a sort of
/// `b` by x (the road is long and thin), never all pairs.
pub fn near_pairs(a: &[Point], b: &[Point], r: f64) -> Vec<(usize, usize, f64)> {
    let mut out = Vec::new();
    near_pairs_into(a, b, r, &mut AssignScratch::default(), &mut out);
    out
}

/// [`near_pairs`] into `out` (cleared first), with the sort buffers in
/// `s`: the same pairs in the same order (the same steps; only the
/// buffers outlive the call).
pub fn near_pairs_into(
    a: &[Point],
    b: &[Point],
    r: f64,
    s: &mut AssignScratch,
    out: &mut Vec<(usize, usize, f64)>,
) {
    // The finite points of `b` in `(x.total_cmp, index)` order, sorted as
    // packed `(total_order_key(x), index)` pairs: the key orders as
    // `total_cmp` (the same mapping `f64::total_cmp` compares), so
    // comparing the pairs is comparing `(x, index)`, without the indirect
    // look-ups of a comparator on indices. The keys are distinct, so the
    // unstable sort gives the one order a stable sort gives.
    let keyed = &mut s.keyed;
    keyed.clear();
    keyed.extend(
        b.iter()
            .enumerate()
            .filter(|(_, p)| p[0].is_finite())
            .map(|(j, p)| (total_order_key(p[0]), j)),
    );
    keyed.sort_unstable();
    let order = &mut s.order;
    order.clear();
    order.extend(keyed.iter().map(|&(_, j)| j));
    let xs = &mut s.xs;
    xs.clear();
    xs.extend(order.iter().map(|&j| b[j][0]));
    out.clear();
    for (i, &pa) in a.iter().enumerate() {
        if !pa[0].is_finite() {
            continue;
        }
        let start = xs.partition_point(|&x| x <= pa[0] - r);
        for (&x, &j) in xs[start..].iter().zip(&order[start..]) {
            if x >= pa[0] + r {
                break;
            }
            let d = dist(pa, b[j]);
            if d < r {
                out.push((i, j, d));
            }
        }
    }
}

/// Working buffers of [`near_pairs_into`], [`constrained_from_pairs_into`]
/// and [`gospa_from_pairs_with`], kept by the caller from tick to tick so
/// that a tick allocates nothing once the buffers have grown to the
/// study's sizes. Every buffer is cleared (or resized and overwritten)
/// before it is read, so results never depend on what a previous call
/// left in it.
#[derive(Debug, Default)]
pub struct AssignScratch {
    keyed: Vec<(i64, usize)>,
    order: Vec<usize>,
    xs: Vec<f64>,
    edges: Vec<(usize, usize, i64)>,
    powers: Vec<f64>,
    assignment: Vec<Option<usize>>,
    sparse: SparseScratch,
}

/// The buffers of [`sparse_assignment_with`].
#[derive(Debug, Default)]
struct SparseScratch {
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

/// An integer whose order is `f64::total_cmp`'s order of `x` (the
/// mapping `total_cmp` itself applies: negative values' magnitude bits
/// flipped).
fn total_order_key(x: f64) -> i64 {
    let bits = x.to_bits() as i64;
    bits ^ (((bits >> 63) as u64) >> 1) as i64
}

/// `v` as `n` copies of `x` (its capacity kept).
fn refill<T: Clone>(v: &mut Vec<T>, n: usize, x: T) {
    v.clear();
    v.resize(n, x);
}

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// Solves a sparse assignment: only `edges` `(a, b, cost)` may pair;
/// pairing along an edge is worth its cost, not pairing costs
/// `unpaired_cost(k)` per row of a component whose smaller side has `k`
/// nodes. Returns the pairs per `a` index. Splits into connected components
/// (exact: no pair crosses components). The tests' entry point; the
/// evaluation calls [`sparse_assignment_with`].
#[cfg(test)]
fn sparse_assignment(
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
fn sparse_assignment_with(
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
        let ra = find(parent, i);
        let rb = find(parent, na + j);
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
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

/// The OAR assignment (MODEL.md §7): per truth, the index of its matched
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

/// The unconstrained assignment (MODEL.md §7 `oar_unconstrained`): per
/// truth, its fused object in the assignment minimising the total distance
/// over all pairs, with no threshold (every object of the smaller side is
/// assigned). Callers count the pairs under the threshold.
pub fn unconstrained(truth: &[Point], fused: &[Point]) -> Vec<Option<usize>> {
    let finite = |p: &Point| p[0].is_finite() && p[1].is_finite();
    let (n, m) = (truth.len().min(fused.len()), truth.len().max(fused.len()));
    // Both solvers are exact; the choice is speed only. With few free
    // columns (the larger side barely larger) augmenting paths run along
    // the whole road, every row is reached and the dense scan's cheap
    // arithmetic wins over the lazy search's heap; with many free columns
    // paths are short and the lazy search touches a few columns per row.
    if !(truth.iter().all(finite) && fused.iter().all(finite)) {
        return unconstrained_dense(truth, fused);
    }
    if 2 * (m - n) < m {
        // The dense solver's own first step, geometrically: when every row
        // has a distinct nearest column that is its whole answer, with the
        // dense solver's tie-break, so the result is the dense one exactly.
        // Else the dense solver's steps on f64 keys (the same result bit
        // for bit, about 2.5x faster), or the dense solver itself when
        // the coordinates are out of the keyed solver's exact range.
        // With few spare columns some row's nearest column is nearly
        // always taken (see NEAREST_MIN_SPARE): skip the attempt.
        let nearest = if m - n >= NEAREST_MIN_SPARE {
            nearest_distinct(truth, fused)
        } else {
            None
        };
        return nearest
            .or_else(|| unconstrained_keyed(truth, fused))
            .unwrap_or_else(|| unconstrained_dense(truth, fused));
    }
    unconstrained_geometric(truth, fused)
}

/// Spare columns (larger side minus smaller) below which [`unconstrained`]
/// does not try [`nearest_distinct`]: it answers only when every row's
/// nearest column is distinct, which with near-equal sides hardly ever
/// happens (in the near-square instances of a 2-run study: never in 299
/// with fewer than 12 spare columns, 9 times in 174 with 12 to 19, about
/// half the time above), and a failed attempt costs about a tenth of the
/// keyed solve that follows. Speed only: both give the dense result.
const NEAREST_MIN_SPARE: usize = 16;

/// The warm start of [`solve_rect`] on the [`unconstrained_dense`] matrix
/// (rows: the smaller side, truth on a tie), found without the matrix:
/// each row's cheapest column, the first in column order among equal
/// costs, by an outward scan of the columns sorted by x that stops once
/// `|dx|` alone (a lower bound of the cost) exceeds the best cost. If the
/// rows' cheapest columns are all distinct, the dense solver takes exactly
/// these pairs and starts no search (each row's pair is tight and every
/// row is assigned), so they are its result, returned per truth; else
/// `None` (some row needs a search). Finite coordinates only.
fn nearest_distinct(truth: &[Point], fused: &[Point]) -> Option<Vec<Option<usize>>> {
    let t_rows = truth.len() <= fused.len();
    let (rows, cols) = if t_rows {
        (truth, fused)
    } else {
        (fused, truth)
    };
    let mut out = vec![None; truth.len()];
    if rows.is_empty() {
        return Some(out);
    }
    let m = cols.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_unstable_by(|&a, &b| cols[a][0].total_cmp(&cols[b][0]).then(a.cmp(&b)));
    let xs: Vec<f64> = order.iter().map(|&j| cols[j][0]).collect();
    let lb = |dx: f64| (micrometres(dx) - 1).max(0);
    let mut taken = vec![false; m];
    for (r, p) in rows.iter().enumerate() {
        let x = p[0];
        let s = xs.partition_point(|&c| c < x);
        let (mut l, mut h) = (s, s);
        // (cost, original column index): the dense row minimum's order
        let mut best = (i64::MAX, usize::MAX);
        loop {
            let left = (l > 0).then(|| (l - 1, x - xs[l - 1]));
            let right = (h < m).then(|| (h, xs[h] - x));
            let Some((k, dx)) = (match (left, right) {
                (Some(a), Some(b)) => Some(if a.1 <= b.1 { a } else { b }),
                (a, b) => a.or(b),
            }) else {
                break;
            };
            if lb(dx) > best.0 {
                break;
            }
            if k < l {
                l -= 1;
            } else {
                h += 1;
            }
            let j = order[k];
            let c = micrometres(dist(*p, cols[j]));
            if (c, j) < best {
                best = (c, j);
            }
        }
        let j = best.1;
        if taken[j] {
            return None;
        }
        taken[j] = true;
        if t_rows {
            out[r] = Some(j);
        } else {
            out[j] = Some(r);
        }
    }
    Some(out)
}

/// [`unconstrained`] by [`solve_geometric`] (finite coordinates only).
fn unconstrained_geometric(truth: &[Point], fused: &[Point]) -> Vec<Option<usize>> {
    let mut out = vec![None; truth.len()];
    if truth.is_empty() || fused.is_empty() {
        return out;
    }
    if truth.len() <= fused.len() {
        for (t, f) in solve_geometric(truth, fused).into_iter().enumerate() {
            out[t] = Some(f);
        }
    } else {
        for (f, t) in solve_geometric(fused, truth).into_iter().enumerate() {
            out[t] = Some(f);
        }
    }
    out
}

/// [`unconstrained_dense`] by [`solve_rect_keyed`] on the same costs: the
/// same steps as [`solve_rect`] on the same integer matrix, so the same
/// assignment bit for bit; `None` (the caller then runs the dense solver)
/// where a coordinate is beyond [`KEYED_COORD_LIMIT_M`], a side has more
/// than [`KEY_TAGS`] objects, or a value of the solver would leave the
/// range in which every `f64` of the scan is an exact integer.
fn unconstrained_keyed(truth: &[Point], fused: &[Point]) -> Option<Vec<Option<usize>>> {
    let mut out = vec![None; truth.len()];
    if truth.is_empty() || fused.is_empty() {
        return Some(out);
    }
    let t_rows = truth.len() <= fused.len();
    let (rows, cols) = if t_rows {
        (truth, fused)
    } else {
        (fused, truth)
    };
    let m = keyed_matrix(rows, cols)?;
    let sol = solve_rect_keyed(rows.len(), cols.len(), &m)?;
    for (r, &c) in sol.iter().enumerate() {
        let (t, f) = if t_rows { (r, c) } else { (c, r) };
        out[t] = Some(f);
    }
    Some(out)
}

/// Coordinates (m) up to which [`keyed_matrix`] is used: distances stay
/// below 3e5 m = 3e11 µm < [`KEYED_LIMIT_UM`].
const KEYED_COORD_LIMIT_M: f64 = 1e5;

/// Bound (µm) on every cost, potential and tentative distance of
/// [`solve_rect_keyed`] (2^40, about 1.1e6 m; checked as the solver runs).
/// Scaled by [`KEY_TAGS`] (2^10) and summed three at a time, every value
/// of the scan stays below 2^53 in magnitude, so `f64` arithmetic on
/// them is exact integer arithmetic.
const KEYED_LIMIT_UM: i64 = 1 << 40;

/// Tags per key: a key is `value * KEY_TAGS + tag`, `tag < KEY_TAGS`.
const KEY_TAGS: usize = 1 << 10;

/// `2^52`: adding and subtracting it rounds a value in `[0, 2^52)` to the
/// nearest integer, ties to even.
const TWO_POW_52: f64 = 4_503_599_627_370_496.0;

/// [`micrometres`] as `f64` for `0 <= d * 1e6 < 2^52` (branch-free, so the
/// matrix build vectorises): round to nearest with ties to even, then a
/// tie rounded down is moved up (half away from zero, like `micrometres`).
fn micrometres_f64(d: f64) -> f64 {
    let v = d * 1e6;
    let r = (v + TWO_POW_52) - TWO_POW_52;
    r + if v - r == 0.5 { 1.0 } else { 0.0 }
}

/// The row length of the keyed matrices is a multiple of this, the
/// number of independent accumulators of a minimum (so the loops
/// vectorise and their dependency chains stay short).
const LANES: usize = 8;

/// The keyed cost matrix of [`solve_rect_keyed`]: cell `(r, k)` is
/// `micrometres(dist(rows[r], cols[k])) * KEY_TAGS + k` (the cells of
/// [`distance_matrix`], tagged with the column), rows padded with `+inf`
/// to a multiple of [`LANES`] columns, with each row's least key (the
/// solver's warm start) taken while the row is in cache. `None` if a coordinate is not
/// finite or beyond [`KEYED_COORD_LIMIT_M`], or `cols` exceeds
/// [`KEY_TAGS`].
fn keyed_matrix(rows: &[Point], cols: &[Point]) -> Option<KeyedMatrix> {
    let ok = |p: &Point| p[0].abs() <= KEYED_COORD_LIMIT_M && p[1].abs() <= KEYED_COORD_LIMIT_M;
    if cols.len() > KEY_TAGS || !(rows.iter().all(ok) && cols.iter().all(ok)) {
        return None;
    }
    let stride = cols.len().div_ceil(LANES) * LANES;
    let mut xs = vec![0.0; stride];
    let mut ys = vec![0.0; stride];
    let mut tags = vec![0.0; stride];
    for (k, p) in cols.iter().enumerate() {
        xs[k] = p[0];
        ys[k] = p[1];
        tags[k] = k as f64;
    }
    let scale = KEY_TAGS as f64;
    let mut m = Vec::with_capacity(rows.len() * stride);
    let mut row_min = Vec::with_capacity(rows.len());
    for p in rows {
        m.extend(
            xs[..cols.len()]
                .iter()
                .zip(&ys)
                .zip(&tags)
                .map(|((&x, &y), &t)| {
                    let dx = p[0] - x;
                    let dy = p[1] - y;
                    micrometres_f64((dx * dx + dy * dy).sqrt()) * scale + t
                }),
        );
        m.extend(std::iter::repeat_n(f64::INFINITY, stride - cols.len()));
        // the row's least key while the row is in cache
        row_min.push(min_lanes(&m[m.len() - stride..]));
    }
    Some(KeyedMatrix { cells: m, row_min })
}

/// A keyed cost matrix (see [`keyed_matrix`]) and the least key of each
/// row (`min_lanes` of the row).
struct KeyedMatrix {
    cells: Vec<f64>,
    row_min: Vec<f64>,
}

impl KeyedMatrix {
    /// `cells` with rows of `stride` keys: its row minima computed here.
    #[cfg(test)]
    fn from_cells(cells: Vec<f64>, stride: usize) -> KeyedMatrix {
        let row_min = cells.chunks_exact(stride.max(1)).map(min_lanes).collect();
        KeyedMatrix { cells, row_min }
    }
}

/// The minimum of `xs` (`+inf` if empty), in [`LANES`] independent lanes
/// so that it vectorises (the minimum of exact values is
/// order-independent).
fn min_lanes(xs: &[f64]) -> f64 {
    let mut acc = [f64::INFINITY; LANES];
    let chunks = xs.chunks_exact(LANES);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..LANES {
            acc[l] = if c[l] < acc[l] { c[l] } else { acc[l] };
        }
    }
    let mut best = min_tree(acc);
    for &x in rest {
        if x < best {
            best = x;
        }
    }
    best
}

/// The minimum of the lanes by halving (a short dependency chain).
fn min_tree<const N: usize>(mut acc: [f64; N]) -> f64 {
    let mut w = N / 2;
    while w > 0 {
        for l in 0..w {
            acc[l] = if acc[l + w] < acc[l] {
                acc[l + w]
            } else {
                acc[l]
            };
        }
        w /= 2;
    }
    acc[0]
}

/// Splits a key `value * KEY_TAGS + tag` (an exact non-negative integer
/// below 2^53) into `(value, tag)`.
fn split_key(key: f64) -> (i64, usize) {
    let k = key as i64;
    (
        k >> KEY_TAGS.trailing_zeros(),
        (k & (KEY_TAGS as i64 - 1)) as usize,
    )
}

/// [`solve_rect`] on a [`keyed_matrix`] (`cost` row-major, row length
/// `cols` rounded up to a multiple of [`LANES`]): the same warm start,
/// the same Dijkstra searches and the same tie rules on the same integer
/// costs, so the same assignment bit for bit; `None` if a value leaves
/// [`KEYED_LIMIT_UM`] (then nothing is claimed).
///
/// The scan runs over every column in index order (no gather through the
/// compacted list of [`solve_rect`], so it vectorises): a finalised column
/// has tentative distance `+inf` and potential `-inf`, so its candidate is
/// `+inf`, never an improvement. Ties are decided by the first position in
/// the compacted list, as in [`solve_rect`]: that list is kept on the side
/// (`tj`, `pos`: each column's position, moved like its `swap_remove`), and
/// every tentative distance is held as the key `d * KEY_TAGS + pos`, so
/// one minimum over keys gives the least distance and, among equal ones,
/// the first position; comparing keys of the same column compares
/// distances. The warm start's row minimum (first column among equal
/// costs) is likewise the minimum of the matrix keys, tagged by column.
/// The predecessor of a column on the augmenting path is recomputed at the
/// end of the search instead of being stored by every relaxation: the
/// first row, in the order reached, whose candidate equals the final
/// distance among the rows relaxed before the column was finalised (the
/// row the strict `<` updates of [`solve_rect`] keep).
fn solve_rect_keyed(rows: usize, cols: usize, keyed: &KeyedMatrix) -> Option<Vec<usize>> {
    let cost = &keyed.cells[..];
    const NONE: usize = usize::MAX;
    let stride = cols.div_ceil(LANES) * LANES;
    assert!(rows <= cols && cols <= KEY_TAGS, "solve_rect_keyed sizes");
    assert_eq!(cost.len(), rows * stride);
    assert_eq!(keyed.row_min.len(), rows);
    let inf = f64::INFINITY;
    let scale = KEY_TAGS as i64;
    let within = |x: i64| (-KEYED_LIMIT_UM..=KEYED_LIMIT_UM).contains(&x);
    let cell = |i: usize, j: usize| split_key(cost[i * stride + j]).0;
    let mut u = vec![0i64; rows];
    let mut v = vec![0i64; cols];
    let mut owner = vec![NONE; cols];
    let mut mate = vec![NONE; rows];
    for i in 0..rows {
        let (cmin, best) = split_key(keyed.row_min[i]);
        if !within(cmin) {
            return None;
        }
        u[i] = cmin;
        if owner[best] == NONE {
            owner[best] = i;
            mate[i] = best;
        }
    }
    let mut dkey = vec![inf; stride]; // d * KEY_TAGS + pos; +inf when final
    let mut pkey = vec![0.0f64; stride]; // v * KEY_TAGS + column - pos; -inf when final
    let mut vkey = vec![0.0f64; cols]; // v * KEY_TAGS
    let mut dfin = vec![0i64; cols];
    let mut fin_at = vec![0usize; cols];
    let mut drow = vec![0i64; rows];
    let mut tj: Vec<usize> = Vec::with_capacity(cols);
    let mut pos = vec![0usize; cols];
    let mut finals: Vec<usize> = Vec::new();
    let mut reached: Vec<usize> = Vec::new();
    let mut path: Vec<(usize, usize)> = Vec::new();
    for s in 0..rows {
        if mate[s] != NONE {
            continue;
        }
        dkey.fill(inf);
        pkey[..cols].copy_from_slice(&vkey);
        tj.clear();
        tj.extend(0..cols);
        for (j, p) in pos.iter_mut().enumerate() {
            *p = j;
        }
        let mut i0 = s;
        drow[s] = 0;
        reached.push(s);
        let (end, dist_end) = loop {
            let row = &cost[i0 * stride..(i0 + 1) * stride];
            let base = ((drow[i0] - u[i0]) * scale) as f64;
            // One pass: relax every column from row i0 (a finalised or
            // padding column stays +inf) and keep the least key in
            // LANES independent accumulators (the stride is a multiple).
            let mut acc = [inf; LANES];
            let (rc, _) = row.as_chunks::<LANES>();
            let (dc, _) = dkey.as_chunks_mut::<LANES>();
            let (pc, _) = pkey.as_chunks::<LANES>();
            for ((c, d), p) in rc.iter().zip(dc.iter_mut()).zip(pc) {
                let mut n = [0.0; LANES];
                for l in 0..LANES {
                    let x = base + c[l] - p[l];
                    n[l] = if x < d[l] { x } else { d[l] };
                }
                *d = n;
                for l in 0..LANES {
                    acc[l] = if n[l] < acc[l] { n[l] } else { acc[l] };
                }
            }
            let (best, at) = split_key(min_tree(acc));
            if !within(best) {
                return None;
            }
            let j = tj[at];
            // swap_remove(at) of the compacted list: its last column moves
            // to position `at`, and its keys follow.
            let last = tj.pop().expect("j is in the list");
            if last != j {
                let moved = pos[last] as f64 - at as f64;
                tj[at] = last;
                pos[last] = at;
                dkey[last] -= moved;
                pkey[last] += moved;
            }
            dfin[j] = best;
            fin_at[j] = reached.len();
            dkey[j] = inf;
            pkey[j] = -inf;
            finals.push(j);
            if owner[j] == NONE {
                break (j, best);
            }
            i0 = owner[j];
            drow[i0] = best;
            reached.push(i0);
        };
        let way = |j: usize| -> usize {
            // no candidate is below the final distance, so the first equal
            // one is the row the strict `<` updates kept
            *reached[..fin_at[j]]
                .iter()
                .find(|&&r| drow[r] - u[r] + cell(r, j) - v[j] == dfin[j])
                .expect("the final distance is some row's candidate")
        };
        let mut j = end;
        loop {
            let i = way(j);
            path.push((i, j));
            if i == s {
                break;
            }
            j = mate[i];
        }
        for &j in &finals {
            v[j] -= dist_end - dfin[j];
            if !within(v[j]) {
                return None;
            }
            vkey[j] = (v[j] * scale) as f64;
        }
        for &i in &reached {
            u[i] += dist_end - drow[i];
            if !within(u[i]) {
                return None;
            }
        }
        for &(i, j) in &path {
            owner[j] = i;
            mate[i] = j;
        }
        path.clear();
        finals.clear();
        reached.clear();
    }
    Some(mate)
}

/// The same assignment as [`unconstrained`], solved on the dense cost
/// matrix by [`solve_rect`]: the oracle of the tests and the baseline of
/// the `eval` benchmark.
pub fn unconstrained_dense(truth: &[Point], fused: &[Point]) -> Vec<Option<usize>> {
    let mut out = vec![None; truth.len()];
    if truth.is_empty() || fused.is_empty() {
        return out;
    }
    let t_rows = truth.len() <= fused.len();
    let (rows, cols) = if t_rows {
        (truth, fused)
    } else {
        (fused, truth)
    };
    let m = distance_matrix(rows, cols);
    let sol = solve_rect(rows.len(), cols.len(), &m);
    for (r, &c) in sol.iter().enumerate() {
        let (t, f) = if t_rows { (r, c) } else { (c, r) };
        out[t] = Some(f);
    }
    out
}

/// The row-major matrix `micrometres(dist(rows[r], cols[c]))` (the cells
/// of [`dense`] with the cost `micrometres`; `dist` is symmetric bit for
/// bit, the squares of `a - b` and `b - a` being equal), built from the
/// columns' coordinates as two flat arrays in one pass per row.
fn distance_matrix(rows: &[Point], cols: &[Point]) -> Vec<i64> {
    let xs: Vec<f64> = cols.iter().map(|p| p[0]).collect();
    let ys: Vec<f64> = cols.iter().map(|p| p[1]).collect();
    let mut m = vec![0i64; rows.len() * cols.len()];
    if cols.is_empty() {
        return m;
    }
    for (row, p) in m.chunks_exact_mut(cols.len()).zip(rows) {
        for ((c, &x), &y) in row.iter_mut().zip(&xs).zip(&ys) {
            let dx = p[0] - x;
            let dy = p[1] - y;
            *c = micrometres((dx * dx + dy * dy).sqrt());
        }
    }
    m
}

/// Exact minimum-cost assignment of every row point to a distinct column
/// point (`rows.len() <= cols.len()`, all coordinates finite), cost
/// `micrometres(dist)`: per row, its column.
///
/// The same successive shortest augmenting paths with potentials as
/// [`solve_rect`] (`u_i + v_j <= c_ij`, equality on assigned pairs,
/// `v_j <= 0`, `v_j = 0` on free columns), but the Dijkstra search never
/// builds the cost matrix: columns are sorted by x, and each row reached
/// by the search enumerates its columns outward in `|dx|` order, lazily.
/// `|dx|` (in µm, minus 1 for rounding) is a lower bound of the distance
/// and `-v_j >= 0`, so `d_i + lb(|dx|) - u_i` bounds the key of every column
/// the row has not enumerated yet; the row's stream sits in the same heap
/// as the columns with that bound as key, and is advanced only when the
/// bound is the smallest key. The search is therefore an exact Dijkstra
/// (same distances as the dense scan, hence an optimal assignment) that
/// touches only the columns whose bound is under the augmenting path's
/// length.
fn solve_geometric(rows: &[Point], cols: &[Point]) -> Vec<usize> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    const NONE: usize = usize::MAX;
    const INF: i64 = i64::MAX / 4;
    let (n, m) = (rows.len(), cols.len());
    debug_assert!(n <= m);
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_unstable_by(|&a, &b| cols[a][0].total_cmp(&cols[b][0]).then(a.cmp(&b)));
    let cpts: Vec<Point> = order.iter().map(|&j| cols[j]).collect();
    let xs: Vec<f64> = cpts.iter().map(|p| p[0]).collect();
    let start: Vec<usize> = rows
        .iter()
        .map(|p| xs.partition_point(|&x| x < p[0]))
        .collect();
    // Lower bound of the cost from |dx| (metres).
    let lb = |dx: f64| (micrometres(dx) - 1).max(0);
    let mut u = vec![0i64; n];
    let mut v = vec![0i64; m];
    let mut owner = vec![NONE; m]; // row holding sorted column k
    let mut mate = vec![NONE; n]; // sorted column held by row i
    let mut dcol = vec![INF; m];
    let mut way = vec![NONE; m];
    let mut done = vec![false; m];
    let mut drow = vec![0i64; n];
    let mut lo = vec![0usize; n];
    let mut hi = vec![0usize; n];
    let mut touched: Vec<usize> = Vec::new();
    let mut reached: Vec<usize> = Vec::new();
    let mut finals: Vec<usize> = Vec::new();
    // Heap entries: (key, tag); tag < m is column tag, tag >= m the stream
    // of row tag - m.
    let mut heap: BinaryHeap<Reverse<(i64, usize)>> = BinaryHeap::new();
    // Next column of row i's stream: (sorted index, |dx|), nearest first.
    let peek = |i: usize, lo: &[usize], hi: &[usize]| -> Option<(usize, f64)> {
        let x = rows[i][0];
        let left = (lo[i] > 0).then(|| (lo[i] - 1, x - xs[lo[i] - 1]));
        let right = (hi[i] < m).then(|| (hi[i], xs[hi[i]] - x));
        match (left, right) {
            (Some(l), Some(r)) => Some(if l.1 <= r.1 { l } else { r }),
            (l, r) => l.or(r),
        }
    };
    // Warm start as in solve_rect: u_i = the cost to the nearest column
    // (found by the outward x scan), which the row takes if still free.
    for i in 0..n {
        let (mut l, mut h) = (start[i], start[i]);
        let mut best = (INF, NONE);
        loop {
            let x = rows[i][0];
            let left = (l > 0).then(|| (l - 1, x - xs[l - 1]));
            let right = (h < m).then(|| (h, xs[h] - x));
            let Some((k, dx)) = (match (left, right) {
                (Some(a), Some(b)) => Some(if a.1 <= b.1 { a } else { b }),
                (a, b) => a.or(b),
            }) else {
                break;
            };
            if lb(dx) > best.0 {
                break;
            }
            if k < l {
                l -= 1;
            } else {
                h += 1;
            }
            let c = micrometres(dist(rows[i], cpts[k]));
            if c < best.0 || (c == best.0 && k < best.1) {
                best = (c, k);
            }
        }
        u[i] = best.0;
        if owner[best.1] == NONE {
            owner[best.1] = i;
            mate[i] = best.1;
        }
    }
    for s in 0..n {
        if mate[s] != NONE {
            continue;
        }
        heap.clear();
        drow[s] = 0;
        lo[s] = start[s];
        hi[s] = start[s];
        reached.push(s);
        if let Some((_, dx)) = peek(s, &lo, &hi) {
            heap.push(Reverse((lb(dx) - u[s], m + s)));
        }
        let (end, dist_end) = loop {
            let Some(Reverse((key, tag))) = heap.pop() else {
                unreachable!("rows <= cols: a free column is always reachable");
            };
            if tag >= m {
                let i = tag - m;
                let Some((k, _)) = peek(i, &lo, &hi) else {
                    continue;
                };
                if k < lo[i] {
                    lo[i] -= 1;
                } else {
                    hi[i] += 1;
                }
                if !done[k] {
                    let c = micrometres(dist(rows[i], cpts[k]));
                    let cand = drow[i] + c - u[i] - v[k];
                    if cand < dcol[k] {
                        if dcol[k] == INF {
                            touched.push(k);
                        }
                        dcol[k] = cand;
                        way[k] = i;
                        heap.push(Reverse((cand, k)));
                    }
                }
                if let Some((_, dx)) = peek(i, &lo, &hi) {
                    heap.push(Reverse((drow[i] + lb(dx) - u[i], tag)));
                }
                continue;
            }
            let k = tag;
            if done[k] || key != dcol[k] {
                continue;
            }
            done[k] = true;
            finals.push(k);
            let i = owner[k];
            if i == NONE {
                break (k, key);
            }
            drow[i] = key;
            lo[i] = start[i];
            hi[i] = start[i];
            reached.push(i);
            if let Some((_, dx)) = peek(i, &lo, &hi) {
                heap.push(Reverse((key + lb(dx) - u[i], m + i)));
            }
        };
        // Potentials (see solve_rect): finalised columns and reached rows
        // move by the slack to the path's length; free columns keep v = 0.
        for &k in &finals {
            v[k] -= dist_end - dcol[k];
        }
        for &i in &reached {
            u[i] += dist_end - drow[i];
        }
        // Augment along the path.
        let mut k = end;
        loop {
            let i = way[k];
            let prev = mate[i];
            owner[k] = i;
            mate[i] = k;
            if i == s {
                break;
            }
            k = prev;
        }
        for &k in &touched {
            dcol[k] = INF;
            done[k] = false;
        }
        touched.clear();
        finals.clear();
        reached.clear();
    }
    mate.into_iter().map(|k| order[k]).collect()
}

/// GOSPA's integer pair weight `round((dp - cp) / cp * 1e12)` clamped to
/// `[-1e12, 0]`, with `f64::round` (half away from zero; a libm call on
/// baseline x86-64) done by truncation and an exact fraction test below
/// 2^52, where `v - trunc(v)` is exact. The sign of a zero result differs
/// (`-0.0` vs `0.0`) but both convert to the integer 0.
fn gospa_weight(dp: f64, cp: f64) -> i64 {
    let v = (dp - cp) / cp * 1e12;
    let w = if v.abs() < 4_503_599_627_370_496.0 {
        let t = v as i64;
        let frac = v - t as f64;
        (t + i64::from(frac >= 0.5) - i64::from(frac <= -0.5)) as f64
    } else {
        v.round()
    };
    w.clamp(-1e12, 0.0) as i64
}

/// GOSPA of one tick with its parts (alpha = 2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gospa {
    /// GOSPA distance, m: `(localisation + missed + false)^(1/p)`.
    pub total: f64,
    /// Sum over assigned pairs of `d^p`, m^p.
    pub localisation: f64,
    /// `c^p / 2` times the number of missed truths, m^p.
    pub missed: f64,
    /// `c^p / 2` times the number of false estimates, m^p.
    pub false_: f64,
    /// Assigned pairs.
    pub pairs: usize,
    /// Truths left unassigned.
    pub n_missed: usize,
    /// Estimates left unassigned.
    pub n_false: usize,
}

/// GOSPA (alpha = 2, cut-off `c`, order `p`) between the truths `x` and the
/// estimates `y`: the minimum over assignments of `sum d^p` over pairs
/// closer than `c` plus `c^p / 2` per unassigned object, to the power `1/p`.
pub fn gospa(x: &[Point], y: &[Point], c: f64, p: f64) -> Gospa {
    gospa_from_pairs(x, y, &near_pairs(x, y, c), c, p)
}

/// [`gospa`] given its pairs: `pairs` must be `near_pairs(x, y, c)`, in
/// its order (for instance the pairs of a superset of points closer than
/// the same `c`, restricted to `x` and `y` and renumbered in order, see
/// [`restrict_pairs`]).
pub fn gospa_from_pairs(
    x: &[Point],
    y: &[Point],
    pairs: &[(usize, usize, f64)],
    c: f64,
    p: f64,
) -> Gospa {
    gospa_from_pairs_with(x, y, pairs, c, p, &mut AssignScratch::default())
}

/// [`gospa_from_pairs`] with its buffers in `s` (the same steps, so the
/// same result bit for bit).
pub fn gospa_from_pairs_with(
    x: &[Point],
    y: &[Point],
    pairs: &[(usize, usize, f64)],
    c: f64,
    p: f64,
    s: &mut AssignScratch,
) -> Gospa {
    let cp = c.powf(p);
    // Pair cost relative to leaving both unassigned: (d^p - c^p) / c^p in
    // [-1, 0), integer-scaled by 1e12 (exact choice up to 1e-12 relative).
    // Each pair's d^p is kept for the localisation sum below.
    s.edges.clear();
    s.powers.clear();
    for &(i, j, d) in pairs {
        let dp = d.powf(p);
        s.powers.push(dp);
        s.edges.push((i, j, gospa_weight(dp, cp)));
    }
    sparse_assignment_with(
        &mut s.sparse,
        x.len(),
        y.len(),
        &s.edges,
        |_, _| 0,
        &mut s.assignment,
    );
    // The sum over assigned pairs of d^p, in truth order: `pairs` is in
    // `near_pairs` order (ascending truth index, each (i, j) once) and a
    // truth has at most one assigned estimate, so this adds the same
    // terms in the same order as summing `dist(x[i], y[j]).powf(p)` over
    // the truths; the pair's `d` is that `dist` (`near_pairs` computes it
    // on the same points), so its power is the same value.
    let mut g = Gospa::default();
    for (k, &(i, j, _)) in pairs.iter().enumerate() {
        if s.assignment[i] == Some(j) {
            g.localisation += s.powers[k];
            g.pairs += 1;
        }
    }
    g.n_missed = x.len() - g.pairs;
    g.n_false = y.len() - g.pairs;
    g.missed = cp / 2.0 * g.n_missed as f64;
    g.false_ = cp / 2.0 * g.n_false as f64;
    g.total = (g.localisation + g.missed + g.false_).powf(1.0 / p);
    g
}

#[cfg(test)]
mod tests {
    use super::*;
    use pathfinding::prelude::{Matrix, kuhn_munkres_min};
    use proptest::prelude::*;

    fn count(m: &[Option<usize>]) -> usize {
        m.iter().filter(|x| x.is_some()).count()
    }

    #[test]
    fn micrometres_rounds_like_f64_round() {
        let reference = |d: f64| {
            let v = d * 1e6;
            if v.is_nan() {
                1e15 as i64
            } else {
                v.round().clamp(0.0, 1e15) as i64
            }
        };
        let special = [
            0.0,
            -0.0,
            -1.0,
            0.5e-6,
            0.499_999_999_999_999_9e-6,
            1.5e-6,
            2.5e-6,
            4.999_999_5,
            1e9,
            1e9 - 0.4e-6,
            2e9,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
        ];
        for d in crate::test_values::rounding_cases(&special) {
            assert_eq!(micrometres(d), reference(d), "{d:e}");
        }
    }

    #[test]
    fn solver_hand_case() {
        // rows 2, cols 3: best is r0->c1 (1) + r1->c0 (2) = 3.
        let cost = [4, 1, 3, 2, 0, 5];
        // r0->c1 (1) + r1->c0 (2) = 3 vs r0->c2 + r1->c1 = 3: tie; check cost.
        let s = solve_rect(2, 3, &cost);
        let total: i64 = s.iter().enumerate().map(|(r, &c)| cost[r * 3 + c]).sum();
        assert_eq!(total, 3);
        assert_ne!(s[0], s[1]);
    }

    #[test]
    fn one_to_one_beats_greedy_nearest() {
        // T1 (0,0), T2 (4,0); F1 (1,0) is nearest to T1 (1 m) and 3 m from
        // T2; F2 (-3.5,0) is 3.5 m from T1 and 7.5 m from T2. Greedy
        // nearest-first takes F1-T1 and strands T2 (F2 is 7.5 m away): one
        // match. The optimal assignment matches both: F1-T2, F2-T1.
        let truth = [[0.0, 0.0], [4.0, 0.0]];
        let fused = [[1.0, 0.0], [-3.5, 0.0]];
        let m = constrained(&truth, &fused, 5.0);
        assert_eq!(m, vec![Some(1), Some(0)]);
        assert_eq!(constrained_dense(&truth, &fused, 5.0), m);
    }

    #[test]
    fn cardinality_before_distance() {
        // Min total distance alone (1 + forbidden) would prefer T1-F1 at
        // 1 m; two pairs at 4.9 m each win because pairs are maximised first.
        let truth = [[0.0, 0.0], [9.8, 0.0]];
        let fused = [[4.9, 0.0], [-4.9, 0.0]];
        let m = constrained(&truth, &fused, 5.0);
        assert_eq!(m, vec![Some(1), Some(0)]);
        // Threshold is strict: exactly 5 m never matches.
        assert_eq!(constrained(&[[0.0, 0.0]], &[[5.0, 0.0]], 5.0), vec![None]);
    }

    #[test]
    fn unconstrained_pairs_truth_with_ghost() {
        // T1 (0,0) has a real estimate R (-4,0) 4 m away and a ghost G
        // (5.5,0); T3 (-40,0) is undetected. Constrained: T1-R, 1 match.
        // Unconstrained: T1-R + T3-G = 4 + 45.5 = 49.5 but T1-G + T3-R =
        // 5.5 + 36 = 41.5 wins, and neither pair is under 5 m: 0 matches.
        let truth = [[0.0, 0.0], [-40.0, 0.0]];
        let fused = [[-4.0, 0.0], [5.5, 0.0]];
        assert_eq!(constrained(&truth, &fused, 5.0), vec![Some(0), None]);
        assert_eq!(unconstrained(&truth, &fused), vec![Some(1), Some(0)]);
    }

    #[test]
    fn gospa_hand_computation() {
        // Truths (0,0), (10,0), (100,0); estimates (1,0), (10,3), (50,0),
        // (200,0). Pairs: 1 m and 3 m; (100,0) missed; two false.
        // d^2 = (1 + 9) + 12.5 * 1 + 12.5 * 2 = 47.5.
        let x = [[0.0, 0.0], [10.0, 0.0], [100.0, 0.0]];
        let y = [[1.0, 0.0], [10.0, 3.0], [50.0, 0.0], [200.0, 0.0]];
        let g = gospa(&x, &y, 5.0, 2.0);
        assert!((g.localisation - 10.0).abs() < 1e-12);
        assert_eq!(g.missed, 12.5);
        assert_eq!(g.false_, 25.0);
        assert!((g.total - 47.5f64.sqrt()).abs() < 1e-12);
        assert_eq!((g.pairs, g.n_missed, g.n_false), (2, 1, 2));
    }

    #[test]
    fn gospa_prefers_one_close_pair_to_two_far_ones() {
        // T1 0, F1 1, T2 5.99, F2 -4.99 on a line. The OAR assignment
        // makes two pairs at 4.99 m (cost 2 * 24.9 = 49.8 in GOSPA terms);
        // GOSPA's own optimum pairs T1-F1 (1) and leaves T2 and F2
        // (12.5 + 12.5): 26.
        let x = [[0.0, 0.0], [5.99, 0.0]];
        let y = [[1.0, 0.0], [-4.99, 0.0]];
        assert_eq!(count(&constrained(&x, &y, 5.0)), 2);
        let g = gospa(&x, &y, 5.0, 2.0);
        assert_eq!(g.pairs, 1);
        assert!((g.total - 26f64.sqrt()).abs() < 1e-9, "{g:?}");
        // Empty sets.
        let g = gospa(&[], &[], 5.0, 2.0);
        assert_eq!(g.total, 0.0);
        let g = gospa(&x, &[], 5.0, 2.0);
        assert!((g.total - 25f64.sqrt()).abs() < 1e-12);
    }

    fn pts(max: usize) -> impl Strategy<Value = Vec<Point>> {
        prop::collection::vec(
            (0.0..40.0f64, -6.0..6.0f64).prop_map(|(x, y)| [x, y]),
            0..max,
        )
    }

    /// Total cost (µm) of an assignment, after checking it is one-to-one
    /// and covers the smaller side.
    fn unconstrained_cost(
        truth: &[Point],
        fused: &[Point],
        m: &[Option<usize>],
    ) -> Result<i64, TestCaseError> {
        let mut used = std::collections::HashSet::new();
        let mut total = 0;
        for (i, j) in m.iter().enumerate() {
            if let Some(j) = *j {
                prop_assert!(used.insert(j), "fused {} used twice", j);
                total += micrometres(dist(truth[i], fused[j]));
            }
        }
        prop_assert_eq!(used.len(), truth.len().min(fused.len()));
        Ok(total)
    }

    fn check_against_dense(truth: &[Point], fused: &[Point]) -> Result<(), TestCaseError> {
        let d = unconstrained_dense(truth, fused);
        let want = unconstrained_cost(truth, fused, &d)?;
        for g in [
            unconstrained(truth, fused),
            unconstrained_geometric(truth, fused),
        ] {
            prop_assert_eq!(g.len(), truth.len());
            prop_assert_eq!(unconstrained_cost(truth, fused, &g)?, want);
        }
        Ok(())
    }

    #[test]
    fn geometric_equals_dense_on_synthetic_scenes() {
        use crate::synthetic::{SceneParams, synthetic_tick};
        let cases = [
            SceneParams::default(),
            SceneParams {
                detect_range_m: 200.0,
                ghosts: 2,
                ..SceneParams::default()
            },
            SceneParams {
                fused_error_m: 4.0,
                input_error_m: 10.0,
                ghosts: 50,
                ..SceneParams::default()
            },
            SceneParams {
                detect_prob: 1.0,
                detect_range_m: 2000.0,
                ghosts: 80,
                fused_error_m: 6.0,
                ..SceneParams::default()
            },
        ];
        let mut under = [0usize; 2];
        for (c, p) in cases.iter().enumerate() {
            for seed in 0..6 {
                let s = synthetic_tick(p, 1000 * c as u64 + seed);
                let ego = [s.gt.vehicles[0].x, s.gt.vehicles[0].y];
                let truth: Vec<Point> = s.gt.vehicles()[1..]
                    .iter()
                    .map(|v| [v.x - ego[0], v.y - ego[1]])
                    .collect();
                let fused: Vec<Point> = s
                    .fused
                    .objects()
                    .iter()
                    .map(|o| [o.state[0] - ego[0], o.state[1] - ego[1]])
                    .collect();
                check_against_dense(&truth, &fused).unwrap();
                // Both orientations (truth rows and fused rows).
                check_against_dense(&fused, &truth).unwrap();
                // The OAR count under the threshold agrees too (no exact
                // ties in continuous random scenes).
                for (k, m) in [
                    unconstrained_geometric(&truth, &fused),
                    unconstrained_dense(&truth, &fused),
                ]
                .iter()
                .enumerate()
                {
                    under[k] += m
                        .iter()
                        .enumerate()
                        .filter(|(i, j)| j.is_some_and(|j| dist(truth[*i], fused[j]) < 5.0))
                        .count();
                }
            }
        }
        assert_eq!(under[0], under[1]);
        assert!(under[0] > 0);
    }

    /// Where the dense solver's warm start needs no search,
    /// [`nearest_distinct`] returns the dense assignment itself (not only
    /// one of equal cost), ties included; elsewhere it declines.
    fn check_nearest_distinct(truth: &[Point], fused: &[Point]) -> Result<bool, TestCaseError> {
        let d = unconstrained_dense(truth, fused);
        let u = unconstrained(truth, fused);
        let (n, m) = (truth.len().min(fused.len()), truth.len().max(fused.len()));
        if 2 * (m - n) < m {
            prop_assert_eq!(&u, &d, "unconstrained differs from the dense oracle");
        }
        match nearest_distinct(truth, fused) {
            Some(g) => {
                prop_assert_eq!(&g, &d);
                Ok(true)
            }
            None => {
                // some row's cheapest column (first in column order) is
                // shared: recompute by brute force
                let t_rows = truth.len() <= fused.len();
                let (rows, cols) = if t_rows {
                    (truth, fused)
                } else {
                    (fused, truth)
                };
                let mins: Vec<usize> = rows
                    .iter()
                    .map(|p| {
                        (0..cols.len())
                            .min_by_key(|&j| micrometres(dist(*p, cols[j])))
                            .unwrap()
                    })
                    .collect();
                let mut s = mins.clone();
                s.sort_unstable();
                s.dedup();
                prop_assert!(s.len() < mins.len(), "declined with distinct minima");
                Ok(false)
            }
        }
    }

    #[test]
    fn nearest_distinct_is_the_dense_result_on_synthetic_scenes() {
        use crate::synthetic::{SceneParams, synthetic_tick};
        let mut took = [0usize; 2];
        for (c, p) in [
            SceneParams::default(),
            SceneParams {
                fused_error_m: 0.0,
                ghosts: 0,
                ..SceneParams::default()
            },
            SceneParams {
                detect_prob: 1.0,
                detect_range_m: 2000.0,
                ghosts: 30,
                ..SceneParams::default()
            },
        ]
        .iter()
        .enumerate()
        {
            for seed in 0..8 {
                let s = synthetic_tick(p, 500 * c as u64 + seed);
                let ego = [s.gt.vehicles[0].x, s.gt.vehicles[0].y];
                let truth: Vec<Point> = s.gt.vehicles()[1..]
                    .iter()
                    .map(|v| [v.x - ego[0], v.y - ego[1]])
                    .collect();
                let fused: Vec<Point> = s
                    .fused
                    .objects()
                    .iter()
                    .map(|o| [o.state[0] - ego[0], o.state[1] - ego[1]])
                    .collect();
                for (a, b) in [(&truth, &fused), (&fused, &truth)] {
                    took[usize::from(check_nearest_distinct(a, b).unwrap())] += 1;
                }
            }
        }
        assert!(
            took[0] > 0 && took[1] > 0,
            "both branches exercised: {took:?}"
        );
    }

    #[test]
    fn nearest_distinct_ties_follow_the_dense_column_order() {
        // Row (0,0) is exactly 1 m from columns 0 (1,0), 1 (-1,0), 2 (0,1):
        // the dense warm start takes the first, column 0, and so must this.
        let truth = [[0.0, 0.0]];
        let fused = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]];
        assert_eq!(nearest_distinct(&truth, &fused), Some(vec![Some(0)]));
        let fused = [[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0]];
        assert_eq!(nearest_distinct(&truth, &fused), Some(vec![Some(0)]));
        assert_eq!(unconstrained_dense(&truth, &fused), vec![Some(0)]);
        // Two rows sharing their nearest column: declined.
        let truth = [[0.0, 0.0], [0.5, 0.0]];
        assert_eq!(nearest_distinct(&truth, &[[0.2, 0.0], [9.0, 0.0]]), None);
        // Empty sides.
        assert_eq!(nearest_distinct(&[], &fused), Some(vec![]));
        assert_eq!(nearest_distinct(&fused, &[]), Some(vec![None; 3]));
    }

    #[test]
    fn non_finite_points_fall_back_to_dense() {
        let truth = [[0.0, 0.0], [f64::NAN, 1.0], [10.0, 0.0]];
        let fused = [[9.0, 0.0], [f64::INFINITY, 0.0], [1.0, 0.0]];
        assert_eq!(
            unconstrained(&truth, &fused),
            unconstrained_dense(&truth, &fused)
        );
        assert_eq!(unconstrained(&truth, &fused)[0], Some(2));
        assert_eq!(unconstrained(&[], &fused), Vec::<Option<usize>>::new());
        assert_eq!(unconstrained(&truth[..1], &[]), vec![None]);
    }

    /// One connected component of the reference: its `a` nodes, its `b`
    /// nodes (global indices, increasing) and its edges (local indices).
    type Component = (Vec<usize>, Vec<usize>, Vec<(usize, usize, i64)>);

    /// The per-component-`Vec` implementation [`sparse_assignment`]
    /// replaced (flat lists, one reused solver workspace): the oracle of
    /// `flat_components_equal_reference`.
    fn sparse_assignment_reference(
        na: usize,
        nb: usize,
        edges: &[(usize, usize, i64)],
        unpaired_cost: impl Fn(usize, i64) -> i64,
    ) -> Vec<Option<usize>> {
        let mut result = vec![None; na];
        if edges.is_empty() {
            return result;
        }
        let mut parent: Vec<usize> = (0..na + nb).collect();
        for &(i, j, _) in edges {
            let ra = find(&mut parent, i);
            let rb = find(&mut parent, na + j);
            if ra != rb {
                parent[ra.max(rb)] = ra.min(rb);
            }
        }
        // Component index of each root, local index of each node.
        let mut comp_of_root = vec![usize::MAX; na + nb];
        let mut local = vec![usize::MAX; na + nb];
        let mut comps: Vec<Component> = Vec::new();
        let mut has_edge = vec![false; na + nb];
        for &(i, j, _) in edges {
            has_edge[i] = true;
            has_edge[na + j] = true;
        }
        for node in 0..na + nb {
            if !has_edge[node] {
                continue;
            }
            let r = find(&mut parent, node);
            if comp_of_root[r] == usize::MAX {
                comp_of_root[r] = comps.len();
                comps.push((Vec::new(), Vec::new(), Vec::new()));
            }
            let c = &mut comps[comp_of_root[r]];
            if node < na {
                local[node] = c.0.len();
                c.0.push(node);
            } else {
                local[node] = c.1.len();
                c.1.push(node - na);
            }
        }
        for &(i, j, w) in edges {
            let r = find(&mut parent, i);
            comps[comp_of_root[r]].2.push((local[i], local[na + j], w));
        }
        for (a_nodes, b_nodes, c_edges) in &comps {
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
            let mut cost = vec![forbidden; rows * cols];
            for &(la, lb, w) in c_edges {
                let (r, c) = if a_rows { (la, lb) } else { (lb, la) };
                cost[r * cols + c] = w;
            }
            let sol = solve_rect(rows, cols, &cost);
            for (r, &c) in sol.iter().enumerate() {
                if cost[r * cols + c] < forbidden {
                    let (la, lb) = if a_rows { (r, c) } else { (c, r) };
                    result[a_nodes[la]] = Some(b_nodes[lb]);
                }
            }
        }
        result
    }

    /// The keyed matrix of an integer cost matrix (any costs, for the
    /// solver's own tests).
    fn keyed_from_costs(rows: usize, cols: usize, cost: &[i64]) -> KeyedMatrix {
        let stride = cols.div_ceil(LANES) * LANES;
        let mut m = vec![f64::INFINITY; rows * stride];
        for r in 0..rows {
            for c in 0..cols {
                m[r * stride + c] = (cost[r * cols + c] * KEY_TAGS as i64 + c as i64) as f64;
            }
        }
        KeyedMatrix::from_cells(m, stride)
    }

    #[test]
    fn micrometres_f64_equals_micrometres() {
        let special = [
            0.0,
            -0.0,
            0.5e-6,
            0.499_999_999_999_999_9e-6,
            1.5e-6,
            2.5e-6,
            4.999_999_5,
            f64::MIN_POSITIVE,
            1e5,
            2e5 + 0.5e-6,
            3e5 - 0.5e-6,
        ];
        for d in crate::test_values::rounding_cases(&special) {
            assert_eq!(micrometres_f64(d), micrometres(d) as f64, "{d:e}");
        }
    }

    #[test]
    fn keyed_declines_out_of_its_range() {
        // A coordinate beyond the limit: declined, and `unconstrained`
        // still gives the dense result.
        let truth = [[0.0, 0.0], [2e5, 0.0], [10.0, 1.0]];
        let fused = [[1.0, 0.0], [9.0, 0.0], [-3.0, 0.0]];
        assert_eq!(unconstrained_keyed(&truth, &fused), None);
        assert_eq!(
            unconstrained(&truth, &fused),
            unconstrained_dense(&truth, &fused)
        );
        // More columns than tags.
        assert!(keyed_matrix(&[[0.0, 0.0]], &vec![[1.0, 0.0]; KEY_TAGS + 1]).is_none());
        assert!(keyed_matrix(&[[0.0, 0.0]], &vec![[1.0, 0.0]; KEY_TAGS]).is_some());
        // A cost beyond the exact range.
        let big = KEYED_LIMIT_UM + 1;
        assert_eq!(
            solve_rect_keyed(1, 2, &keyed_from_costs(1, 2, &[big, big])),
            None
        );
        let ok = keyed_from_costs(2, 3, &[4, 1, 3, 2, 0, 5]);
        assert_eq!(
            solve_rect_keyed(2, 3, &ok),
            Some(solve_rect(2, 3, &[4, 1, 3, 2, 0, 5]))
        );
    }

    /// [`unconstrained_keyed`] returns the dense oracle's assignment itself
    /// (not only one of the same cost), and so does `unconstrained` where
    /// it takes the dense path (near-equal sides; with the larger side at
    /// least twice the smaller it uses the geometric solver, checked for
    /// cost only by [`check_against_dense`]).
    fn check_keyed(truth: &[Point], fused: &[Point]) -> Result<(), TestCaseError> {
        let d = unconstrained_dense(truth, fused);
        prop_assert_eq!(unconstrained_keyed(truth, fused), Some(d.clone()));
        let (n, m) = (truth.len().min(fused.len()), truth.len().max(fused.len()));
        if 2 * (m - n) < m {
            prop_assert_eq!(unconstrained(truth, fused), d);
        }
        Ok(())
    }

    #[test]
    fn keyed_is_the_dense_result_on_synthetic_scenes() {
        use crate::synthetic::{SceneParams, synthetic_tick};
        // The study's near-square instances: a V2X view with ghosts and
        // misses (about as many fused objects as truths in the window).
        let cases = [
            SceneParams::default(),
            SceneParams {
                fused_error_m: 4.0,
                input_error_m: 10.0,
                ghosts: 50,
                ..SceneParams::default()
            },
            SceneParams {
                detect_range_m: 1000.0,
                detect_prob: 0.8,
                ghosts: 25,
                ..SceneParams::default()
            },
            SceneParams {
                fused_error_m: 0.0,
                detect_prob: 1.0,
                detect_range_m: 2000.0,
                ghosts: 0,
                ..SceneParams::default()
            },
        ];
        let mut searched = 0;
        for (c, p) in cases.iter().enumerate() {
            for seed in 0..4 {
                let s = synthetic_tick(p, 700 * c as u64 + seed);
                let ego = [s.gt.vehicles[0].x, s.gt.vehicles[0].y];
                let truth: Vec<Point> = s.gt.vehicles()[1..]
                    .iter()
                    .map(|v| [v.x - ego[0], v.y - ego[1]])
                    .filter(|p| p[0].hypot(p[1]) < 1000.0)
                    .collect();
                let fused: Vec<Point> = s
                    .fused
                    .objects()
                    .iter()
                    .map(|o| [o.state[0] - ego[0], o.state[1] - ego[1]])
                    .collect();
                check_keyed(&truth, &fused).unwrap();
                check_keyed(&fused, &truth).unwrap();
                searched += usize::from(nearest_distinct(&truth, &fused).is_none());
            }
        }
        assert!(searched > 0, "some scenes need searches");
    }

    fn oracle_min(rows: usize, cols: usize, cost: &[i64]) -> i64 {
        if rows == 0 {
            return 0;
        }
        let m = Matrix::from_vec(rows, cols, cost.to_vec()).unwrap();
        kuhn_munkres_min(&m).0
    }

    /// `near_pairs` as it was before the scratch buffers and the packed
    /// sort keys (the reference of `near_pairs_into_equals_reference`).
    fn near_pairs_reference(a: &[Point], b: &[Point], r: f64) -> Vec<(usize, usize, f64)> {
        let mut order: Vec<usize> = (0..b.len()).filter(|&j| b[j][0].is_finite()).collect();
        order.sort_unstable_by(|&i, &j| b[i][0].total_cmp(&b[j][0]).then(i.cmp(&j)));
        let xs: Vec<f64> = order.iter().map(|&j| b[j][0]).collect();
        let mut out = Vec::new();
        for (i, &pa) in a.iter().enumerate() {
            if !pa[0].is_finite() {
                continue;
            }
            let start = xs.partition_point(|&x| x <= pa[0] - r);
            for k in start..order.len() {
                if xs[k] >= pa[0] + r {
                    break;
                }
                let j = order[k];
                let d = dist(pa, b[j]);
                if d < r {
                    out.push((i, j, d));
                }
            }
        }
        out
    }

    /// `gospa_from_pairs` as it was before the kept powers and the
    /// truncating rounding.
    fn gospa_reference(
        x: &[Point],
        y: &[Point],
        pairs: &[(usize, usize, f64)],
        c: f64,
        p: f64,
    ) -> Gospa {
        let cp = c.powf(p);
        let edges: Vec<(usize, usize, i64)> = pairs
            .iter()
            .map(|&(i, j, d)| {
                let w = ((d.powf(p) - cp) / cp * 1e12).round();
                (i, j, w.clamp(-1e12, 0.0) as i64)
            })
            .collect();
        let assignment = sparse_assignment(x.len(), y.len(), &edges, |_, _| 0);
        let mut g = Gospa::default();
        for (i, m) in assignment.iter().enumerate() {
            if let Some(j) = *m {
                g.localisation += dist(x[i], y[j]).powf(p);
                g.pairs += 1;
            }
        }
        g.n_missed = x.len() - g.pairs;
        g.n_false = y.len() - g.pairs;
        g.missed = cp / 2.0 * g.n_missed as f64;
        g.false_ = cp / 2.0 * g.n_false as f64;
        g.total = (g.localisation + g.missed + g.false_).powf(1.0 / p);
        g
    }

    #[test]
    fn gospa_weight_rounds_like_f64_round() {
        let reference = |dp: f64, cp: f64| {
            let w = ((dp - cp) / cp * 1e12).round();
            w.clamp(-1e12, 0.0) as i64
        };
        let cps = [25.0, 1.0, 9.0, 1e-300, 1e300, f64::INFINITY, 0.0];
        let mut n = 0;
        for &cp in &cps {
            // d^p around c^p (weights near 0 and -1e12, exact halves:
            // (dp - cp) / cp * 1e12 = k + 0.5 for dp = cp * (1 + (k + 0.5) / 1e12))
            for k in -2000i64..2000 {
                for dp in [
                    cp * (1.0 + (k as f64 + 0.5) / 1e12),
                    cp * (1.0 + k as f64 / 1e12),
                    cp * (k as f64 + 1000.5) / 2000.0,
                    cp * k as f64 / 1777.0,
                ] {
                    assert_eq!(gospa_weight(dp, cp), reference(dp, cp), "{dp:e} {cp:e}");
                    n += 1;
                }
            }
            for dp in [0.0, -0.0, cp, f64::NAN, f64::INFINITY, f64::MIN_POSITIVE] {
                assert_eq!(gospa_weight(dp, cp), reference(dp, cp), "{dp:e} {cp:e}");
            }
        }
        // distances of the shared rounding inputs, squared
        for d in crate::test_values::rounding_cases(&[0.0, 4.999_999_5, 5.0, 2.5]) {
            for (c, p) in [(5.0f64, 2.0f64), (3.0, 1.0), (5.0, 3.0)] {
                let (dp, cp) = (d.powf(p), c.powf(p));
                assert_eq!(gospa_weight(dp, cp), reference(dp, cp), "{d:e}");
                n += 1;
            }
        }
        assert!(n > 20_000);
    }

    /// The packed key orders as `f64::total_cmp`.
    #[test]
    fn total_order_key_orders_as_total_cmp() {
        let mut v = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1.5,
            -1.5,
            1e-300,
            -1e300,
        ];
        v.extend((0..200).map(|k| ((k * 7919 % 401) as f64 - 200.0) * 0.37));
        for &a in &v {
            for &b in &v {
                assert_eq!(
                    total_order_key(a).cmp(&total_order_key(b)),
                    a.total_cmp(&b),
                    "{a} {b}"
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        /// The solver reaches the optimum of pathfinding's Kuhn-Munkres.
        #[test]
        fn solver_matches_kuhn_munkres(rows in 0usize..7, extra in 0usize..4,
                                       seed in prop::collection::vec(0i64..1000, 70)) {
            let cols = rows + extra;
            let cost: Vec<i64> = (0..rows * cols).map(|k| seed[k % seed.len()] * (k as i64 % 7 + 1)).collect();
            let s = solve_rect(rows, cols, &cost);
            let mut seen = std::collections::HashSet::new();
            for &c in &s { prop_assert!(c < cols && seen.insert(c)); }
            let total: i64 = s.iter().enumerate().map(|(r, &c)| cost[r * cols + c]).sum();
            prop_assert_eq!(total, oracle_min(rows, cols, &cost));
        }

        /// The keyed solver takes the same steps as [`solve_rect`]: the same
        /// assignment on integer matrices full of exact ties.
        #[test]
        fn keyed_solver_equals_solve_rect(rows in 0usize..12, extra in 0usize..5, range in 1i64..2000,
                                          seed in prop::collection::vec(0i64..1_000_000, 1..220)) {
            let cols = rows + extra;
            let cost: Vec<i64> = (0..rows * cols).map(|k| seed[k % seed.len()] % range).collect();
            prop_assert_eq!(
                solve_rect_keyed(rows, cols, &keyed_from_costs(rows, cols, &cost)),
                Some(solve_rect(rows, cols, &cost))
            );
        }

        /// [`unconstrained_keyed`] is the dense assignment itself on random,
        /// stretched (along a road) and near-square scenes, with duplicate
        /// points and on a grid (exact ties), both orientations.
        #[test]
        fn keyed_equals_dense(truth in pts(60), other in pts(60), stretch in 1.0..40.0f64,
                              dup in 0usize..8, grid in 0.0..1.0f64, near in 0.0..1.0f64) {
            let mut truth: Vec<Point> = truth.iter().map(|p| [p[0] * stretch, p[1]]).collect();
            let mut fused: Vec<Point> = if near < 0.5 {
                // near-square: a noisy copy of the truths plus a few ghosts
                truth.iter().zip(other.iter().cycle()).map(|(t, o)| [t[0] + (o[0] - 20.0) / 8.0, t[1] + o[1] / 4.0]).collect()
            } else {
                other.iter().map(|p| [p[0] * stretch, p[1]]).collect()
            };
            fused.extend(other.iter().take(dup).map(|p| [p[0] * stretch, p[1]]));
            truth.extend_from_slice(&fused[..dup.min(fused.len())]);
            if grid < 0.3 {
                for p in truth.iter_mut().chain(fused.iter_mut()) {
                    *p = [p[0].round(), p[1].round()];
                }
            }
            check_keyed(&truth, &fused)?;
            check_keyed(&fused, &truth)?;
            if !truth.is_empty() {
                check_keyed(&truth[1..], &fused)?;
            }
        }

        /// Component split == one dense problem (same pairs count and the
        /// same total distance), and only pairs under the threshold.
        #[test]
        fn components_are_exact(truth in pts(14), fused in pts(14)) {
            let a = constrained(&truth, &fused, 5.0);
            let b = constrained_dense(&truth, &fused, 5.0);
            prop_assert_eq!(count(&a), count(&b));
            let total = |m: &[Option<usize>]| -> i64 {
                m.iter().enumerate().filter_map(|(i, j)| j.map(|j| micrometres(dist(truth[i], fused[j])))).sum()
            };
            prop_assert_eq!(total(&a), total(&b));
            let mut used = std::collections::HashSet::new();
            for (i, j) in a.iter().enumerate() {
                if let Some(j) = *j {
                    prop_assert!(dist(truth[i], fused[j]) < 5.0);
                    prop_assert!(used.insert(j));
                }
            }
        }

        /// The flat component split returns exactly the reference's pairs
        /// (same components, same local problems), with the OAR and the
        /// GOSPA costs, on random scenes and on a grid (exact ties).
        #[test]
        fn flat_components_equal_reference(truth in pts(30), fused in pts(30), grid in 0.0..1.0f64) {
            let snap = |v: &[Point]| -> Vec<Point> {
                v.iter().map(|p| if grid < 0.5 { [p[0].round(), p[1].round()] } else { *p }).collect()
            };
            let (truth, fused) = (snap(&truth), snap(&fused));
            let edges: Vec<(usize, usize, i64)> = near_pairs(&truth, &fused, 5.0)
                .into_iter()
                .map(|(i, j, d)| (i, j, micrometres(d)))
                .collect();
            let oar = |k: usize, max_w: i64| (k as i64 + 1).saturating_mul(max_w + 1);
            prop_assert_eq!(
                sparse_assignment(truth.len(), fused.len(), &edges, oar),
                sparse_assignment_reference(truth.len(), fused.len(), &edges, oar)
            );
            let g: Vec<(usize, usize, i64)> = edges.iter().map(|&(i, j, w)| (i, j, w - 5_000_000)).collect();
            prop_assert_eq!(
                sparse_assignment(truth.len(), fused.len(), &g, |_, _| 0),
                sparse_assignment_reference(truth.len(), fused.len(), &g, |_, _| 0)
            );
        }

        /// The unconstrained pairs under the threshold form a valid
        /// matching, so the constrained (maximum) one never has fewer.
        #[test]
        fn constrained_never_fewer_than_unconstrained(truth in pts(14), fused in pts(14)) {
            let a = count(&constrained(&truth, &fused, 5.0));
            let u = unconstrained(&truth, &fused);
            let b = u.iter().enumerate()
                .filter(|(i, j)| j.is_some_and(|j| dist(truth[*i], fused[j]) < 5.0))
                .count();
            prop_assert!(a >= b);
        }

        /// The geometric solver reaches the dense optimum (same total
        /// cost; a valid one-to-one assignment of the smaller side) on
        /// random scenes, long thin ones, and ones with duplicate points
        /// (ties), whichever side is smaller.
        #[test]
        fn geometric_equals_dense(truth in pts(40), fused in pts(40),
                                  stretch in 1.0..40.0f64, dup in 0usize..6) {
            let mut truth: Vec<Point> = truth.iter().map(|p| [p[0] * stretch, p[1]]).collect();
            let fused: Vec<Point> = fused.iter().map(|p| [p[0] * stretch, p[1]]).collect();
            truth.extend_from_slice(&fused[..dup.min(fused.len())]);
            check_against_dense(&truth, &fused)?;
        }

        /// [`nearest_distinct`] equals the dense oracle whenever it answers
        /// (near-equal sides, grid points with many exact ties).
        #[test]
        fn nearest_distinct_equals_dense(truth in pts(30), fused in pts(30), grid in 0.0..1.0f64) {
            let snap = |v: &[Point]| -> Vec<Point> {
                v.iter().map(|p| if grid < 0.5 { [p[0].round(), p[1].round()] } else { *p }).collect()
            };
            let (truth, fused) = (snap(&truth), snap(&fused));
            check_nearest_distinct(&truth, &fused)?;
            check_nearest_distinct(&fused, &truth)?;
        }

        /// `near_pairs_into` with one scratch reused over scenes of
        /// different sizes (grid points: exact ties of x; -0.0 and 0.0;
        /// non-finite points) gives exactly the comparator-sorted
        /// implementation it replaced: same pairs, order and distances;
        /// and GOSPA / OAR with reused buffers equal fresh ones.
        #[test]
        fn near_pairs_into_equals_reference(a in pts(40), b in pts(40), c in pts(12),
                                            grid in 0.0..1.0f64) {
            let snap = |v: &[Point]| -> Vec<Point> {
                v.iter().map(|p| if grid < 0.5 { [p[0].round(), p[1].round()] } else { *p }).collect()
            };
            let (mut a, mut b, c) = (snap(&a), snap(&b), snap(&c));
            a.push([f64::NAN, 0.0]);
            a.push([-0.0, 0.0]);
            b.push([0.0, 1.0]);
            b.push([-0.0, 2.0]);
            b.push([f64::INFINITY, 0.0]);
            b.push([1.0, f64::NAN]);
            let mut s = AssignScratch::default();
            let mut out = vec![(7, 7, 7.0)];
            let mut m = vec![Some(3)];
            for (x, y) in [(&a, &b), (&c, &a), (&b, &c), (&a, &b), (&c, &c)] {
                near_pairs_into(x, y, 5.0, &mut s, &mut out);
                let want = near_pairs_reference(x, y, 5.0);
                prop_assert_eq!(out.len(), want.len());
                for (g, w) in out.iter().zip(&want) {
                    prop_assert_eq!((g.0, g.1, g.2.to_bits()), (w.0, w.1, w.2.to_bits()));
                }
                let pairs = out.clone();
                // `p` opaque: with a constant 2 the optimiser may turn one
                // side's `powf` into `d * d`, which differs from libm's
                // `pow` in the last bit (the study's `p` is configuration)
                let p = std::hint::black_box(2.0);
                let g = gospa_from_pairs_with(x, y, &pairs, 5.0, p, &mut s);
                prop_assert_eq!(g, gospa_reference(x, y, &want, 5.0, p));
                constrained_from_pairs_into(x, y, &pairs, &mut s, &mut m);
                prop_assert_eq!(&m, &constrained(x, y, 5.0));
            }
        }

        /// Restricting the pairs of a superset to kept points (random
        /// masks, grid points with exact ties of x and of distance) gives
        /// exactly `near_pairs` of the kept points: same pairs, same order,
        /// same distances; and so the same GOSPA.
        #[test]
        fn restricted_pairs_equal_near_pairs(a in pts(40), b in pts(40), grid in 0.0..1.0f64,
                                             ka in any::<u64>(), kb in any::<u64>()) {
            let snap = |v: &[Point]| -> Vec<Point> {
                v.iter().map(|p| if grid < 0.5 { [p[0].round(), p[1].round()] } else { *p }).collect()
            };
            let (mut a, mut b) = (snap(&a), snap(&b));
            // a dropped non-finite point on each side, and a kept one
            a.push([f64::NAN, 0.0]);
            b.push([1.0, f64::NAN]);
            b.push([f64::INFINITY, 0.0]);
            let renumber = |n: usize, mask: u64, keep_last: bool| -> Vec<usize> {
                let mut next = 0;
                (0..n).map(|i| {
                    if (mask >> (i % 64)) & 1 == 1 || (keep_last && i + 1 == n) {
                        next += 1;
                        next - 1
                    } else {
                        usize::MAX
                    }
                }).collect()
            };
            let (a_new, b_new) = (renumber(a.len(), ka, true), renumber(b.len(), kb, true));
            let kept = |v: &[Point], new: &[usize]| -> Vec<Point> {
                v.iter().zip(new).filter(|(_, k)| **k != usize::MAX).map(|(p, _)| *p).collect()
            };
            let (ak, bk) = (kept(&a, &a_new), kept(&b, &b_new));
            let got = restrict_pairs(&near_pairs(&a, &b, 5.0), &a_new, &b_new);
            let want = near_pairs(&ak, &bk, 5.0);
            prop_assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                prop_assert_eq!((g.0, g.1, g.2.to_bits()), (w.0, w.1, w.2.to_bits()));
            }
            prop_assert_eq!(gospa_from_pairs(&ak, &bk, &got, 5.0, 2.0), gospa(&ak, &bk, 5.0, 2.0));
        }

        /// The flat distance matrix of the unconstrained oracle holds the
        /// cells of the generic `dense` builder, bit for bit, both
        /// orientations, and the oracle's assignment is unchanged.
        #[test]
        fn distance_matrix_equals_generic_cells(truth in pts(30), fused in pts(30), stretch in 1.0..60.0f64) {
            let truth: Vec<Point> = truth.iter().map(|p| [p[0] * stretch, p[1]]).collect();
            for (r, c) in [(&truth, &fused), (&fused, &truth)] {
                let m = distance_matrix(r, c);
                prop_assert_eq!(m.len(), r.len() * c.len());
                for (i, pr) in r.iter().enumerate() {
                    for (j, pc) in c.iter().enumerate() {
                        // `dense` computes dist(truth, fused): either order
                        prop_assert_eq!(m[i * c.len() + j], micrometres(dist(*pc, *pr)));
                        prop_assert_eq!(m[i * c.len() + j], micrometres(dist(*pr, *pc)));
                    }
                }
            }
            let generic: Vec<Option<usize>> = dense(&truth, &fused, micrometres)
                .into_iter()
                .map(|m| m.map(|(j, _)| j))
                .collect();
            prop_assert_eq!(unconstrained_dense(&truth, &fused), generic);
        }

        /// GOSPA is symmetric, zero on identical sets, and obeys the
        /// triangle inequality (it is a metric for alpha = 2).
        #[test]
        fn gospa_is_a_metric(a in pts(8), b in pts(8), c in pts(8)) {
            let d = |u: &[Point], v: &[Point]| gospa(u, v, 5.0, 2.0).total;
            prop_assert!((d(&a, &b) - d(&b, &a)).abs() < 1e-9);
            prop_assert!(d(&a, &a).abs() < 1e-12);
            prop_assert!(d(&a, &c) <= d(&a, &b) + d(&b, &c) + 1e-6);
        }
    }
}
