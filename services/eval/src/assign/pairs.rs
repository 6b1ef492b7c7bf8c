//! Pairs of points closer than a radius.

use super::{AssignScratch, Point, dist};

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

/// An integer whose order is `f64::total_cmp`'s order of `x` (the
/// mapping `total_cmp` itself applies: negative values' magnitude bits
/// flipped).
pub(super) fn total_order_key(x: f64) -> i64 {
    let bits = x.to_bits() as i64;
    bits ^ (((bits >> 63) as u64) >> 1) as i64
}
