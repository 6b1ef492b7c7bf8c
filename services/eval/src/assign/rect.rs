//! The dense minimum-cost assignment solver.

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
pub(super) struct RectScratch {
    u: Vec<i64>,
    v: Vec<i64>,
    owner: Vec<usize>,
    pub(super) mate: Vec<usize>,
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
pub(super) fn solve_rect_with(ws: &mut RectScratch, rows: usize, cols: usize, cost: &[i64]) {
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
