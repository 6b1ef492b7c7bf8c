//! Optimal one-to-one assignments between ground truth and fused objects
//! (docs/model.md §7), and GOSPA.
//!
//! Every assignment is an exact minimum-cost assignment on INTEGER costs
//! (distances in micrometres), solved by successive shortest augmenting
//! paths with potentials ([`solve_rect`]); integer costs make the result
//! independent of summation order and bit-reproducible. Two near-equal
//! alternatives within rounding (0.5 µm per pair) may be decided either
//! way.
//!
//! - `rect`: the dense solver [`solve_rect`].
//! - `pairs`: the "closer than r" pairs of two point sets
//!   ([`near_pairs`]), found through a sort by x, never all pairs.
//! - `components`: [`constrained`], the OAR assignment. Pairs `threshold`
//!   or more apart are forbidden; among assignments the one with the most
//!   pairs wins and, among those, the one with the least total distance.
//!   It is solved per connected component of the bipartite "closer than
//!   the threshold" graph: a pair never crosses components, so the split
//!   is exact. A component is a cost matrix with the allowed distances and
//!   a forbidden cost larger than `(k + 1)` times the largest allowed cost
//!   (`k` pairs at most), so one more pair always outweighs any distance
//!   saving.
//! - `unconstrained`: [`unconstrained`], the literal reading of docs/model.md
//!   §7 (`oar_unconstrained`, opt-in through `eval.unconstrained`):
//!   minimise the total distance over all pairs (every object of the
//!   smaller side assigned), then count pairs under the threshold. One
//!   dense problem.
//! - `gospa`: [`gospa`] with alpha = 2 (García-Fernández, Rahmathullah,
//!   Svensson, 2020), whose own optimal assignment pairs objects closer
//!   than c; solved per component like [`constrained`].

mod components;
mod gospa;
mod pairs;
mod rect;
#[cfg(test)]
mod tests;
mod unconstrained;

#[cfg(any(test, feature = "testing"))]
pub use components::constrained_dense;
pub use components::{constrained, constrained_from_pairs, constrained_from_pairs_into};
pub use gospa::{Gospa, gospa, gospa_from_pairs, gospa_from_pairs_with};
pub use pairs::{near_pairs, near_pairs_into, restrict_pairs, restrict_pairs_into};
pub use rect::solve_rect;
pub use unconstrained::{unconstrained, unconstrained_into};

use components::SparseScratch;
use rect::RectScratch;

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
/// `v` as `n` copies of `x` (its capacity kept).
fn refill<T: Clone>(v: &mut Vec<T>, n: usize, x: T) {
    v.clear();
    v.resize(n, x);
}

/// Working buffers of [`near_pairs_into`], [`constrained_from_pairs_into`],
/// [`unconstrained_into`] and [`gospa_from_pairs_with`], kept by the caller from tick to tick so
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
    rect: RectScratch,
    cost: Vec<i64>,
}
