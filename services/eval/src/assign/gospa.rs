//! GOSPA (alpha = 2) and its parts.

use super::components::sparse_assignment_with;
use super::{AssignScratch, Point, near_pairs};

/// GOSPA's integer pair weight `round((dp - cp) / cp * 1e12)` clamped to
/// `[-1e12, 0]`, with `f64::round` (half away from zero; a libm call on
/// baseline x86-64) done by truncation and an exact fraction test below
/// 2^52, where `v - trunc(v)` is exact. The sign of a zero result differs
/// (`-0.0` vs `0.0`) but both convert to the integer 0.
pub(super) fn gospa_weight(dp: f64, cp: f64) -> i64 {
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
