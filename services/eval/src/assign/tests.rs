//! Tests of the assignments and GOSPA.

use super::components::*;
use super::gospa::*;
use super::pairs::*;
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

#[test]
fn unconstrained_with_non_finite_points_is_still_one_to_one() {
    let truth = [[0.0, 0.0], [f64::NAN, 1.0], [10.0, 0.0]];
    let fused = [[9.0, 0.0], [f64::INFINITY, 0.0], [1.0, 0.0]];
    let m = unconstrained(&truth, &fused);
    assert_eq!(m, vec![Some(2), Some(1), Some(0)]);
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
        union_min(&mut parent, i, na + j);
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

    /// The unconstrained assignment is one-to-one, covers the smaller
    /// side and reaches the optimum of pathfinding's Kuhn-Munkres on the
    /// same micrometre costs (both orientations; reused buffers).
    #[test]
    fn unconstrained_is_optimal(truth in pts(12), fused in pts(12)) {
        let mut s = AssignScratch::default();
        let mut out = Vec::new();
        for (a, b) in [(&truth, &fused), (&fused, &truth)] {
            unconstrained_into(a, b, &mut s, &mut out);
            prop_assert_eq!(out.len(), a.len());
            let got = unconstrained_cost(a, b, &out)?;
            let (rows, cols) = if a.len() <= b.len() { (a, b) } else { (b, a) };
            let cost: Vec<i64> = rows.iter()
                .flat_map(|r| cols.iter().map(move |c| micrometres(dist(*r, *c))))
                .collect();
            prop_assert_eq!(got, oracle_min(rows.len(), cols.len(), &cost));
        }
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
