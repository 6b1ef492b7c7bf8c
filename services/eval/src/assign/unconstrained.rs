//! The unconstrained assignment (docs/model.md §7 `oar_unconstrained`).

use super::rect::solve_rect_with;
use super::{AssignScratch, Point, dist, micrometres, refill};

/// The unconstrained assignment (docs/model.md §7 `oar_unconstrained`): per
/// truth, its fused object in the assignment minimising the total distance
/// over all pairs, with no threshold (every object of the smaller side is
/// assigned). Callers count the pairs under the threshold.
///
/// On a road this reading is degenerate: with Euclidean costs on
/// near-collinear points a shifted assignment and the correct one tie
/// (truths at 0, 10, 20, 30, 40 m and fused objects at -10, 0, 10, 20,
/// 30 m cost 50 m either way), so the count under the threshold depends on
/// the solver's tie-breaking (docs/eval.md).
pub fn unconstrained(truth: &[Point], fused: &[Point]) -> Vec<Option<usize>> {
    let mut out = Vec::new();
    unconstrained_into(truth, fused, &mut AssignScratch::default(), &mut out);
    out
}

/// [`unconstrained`] with its buffers in `s`, the assignment in `out`
/// (cleared first): one dense problem, rows the smaller side (truth on a
/// tie), costs `micrometres(dist)`.
pub fn unconstrained_into(
    truth: &[Point],
    fused: &[Point],
    s: &mut AssignScratch,
    out: &mut Vec<Option<usize>>,
) {
    refill(out, truth.len(), None);
    if truth.is_empty() || fused.is_empty() {
        return;
    }
    let t_rows = truth.len() <= fused.len();
    let (rows, cols) = if t_rows {
        (truth, fused)
    } else {
        (fused, truth)
    };
    s.cost.clear();
    for r in rows {
        s.cost
            .extend(cols.iter().map(|c| micrometres(dist(*r, *c))));
    }
    solve_rect_with(&mut s.rect, rows.len(), cols.len(), &s.cost);
    for (r, &c) in s.rect.mate.iter().enumerate() {
        let (t, f) = if t_rows { (r, c) } else { (c, r) };
        out[t] = Some(f);
    }
}
