use super::*;
use crate::linalg::{cholesky, diag};

fn inp(state: [f64; 4], cov: M4) -> FuseInput {
    FuseInput { state, cov }
}

fn ci() -> Ci {
    Ci::new(CiCriterion::TracePosition, 1e-10, 200)
}

#[test]
fn closed_form_symmetric_case() {
    // P1 = diag(1, 4, 1, 1), P2 = diag(4, 1, 1, 1): by symmetry w = 1/2,
    // P_xx = P_yy = 1 / (0.5 + 0.125) = 1.6, trace_pos = 3.2;
    // x = 1.6 * (0.5 * 0 / 1 + 0.5 * 10 / 4) = 2.0 along x.
    let a = inp([0.0, 0.0, 0.0, 0.0], diag([1.0, 4.0, 1.0, 1.0]));
    let b = inp([10.0, 0.0, 0.0, 0.0], diag([4.0, 1.0, 1.0, 1.0]));
    let mut c = ci();
    let (x, p) = c.fuse(&[a, b]).unwrap();
    assert!((c.last_weights()[0] - 0.5).abs() < 1e-9);
    assert!((p[0] - 1.6).abs() < 1e-9 && (p[5] - 1.6).abs() < 1e-9);
    assert!((x[0] - 2.0).abs() < 1e-9);
}

#[test]
fn closed_form_asymmetric_case() {
    // P1 = diag(1, 2), P2 = diag(2, 1) scaled: f(w) = 1/(w + (1-w)/2) +
    // 1/(w/2 + (1-w)) for P1 = diag(1,2), P2 = diag(2,1) (position block):
    // symmetric again; use P1 = diag(1, 3), P2 = diag(2, 1):
    // f(w) = 2/(1+w) + 3/(3-2w); f'(w) = -2/(1+w)^2 + 6/(3-2w)^2 = 0
    // => (3-2w)^2 = 3 (1+w)^2 => 3-2w = sqrt(3)(1+w) => w = (3-sqrt3)/(2+sqrt3).
    let a = inp([0.0; 4], diag([1.0, 3.0, 1.0, 1.0]));
    let b = inp([0.0; 4], diag([2.0, 1.0, 1.0, 1.0]));
    let mut c = ci();
    c.fuse(&[a, b]).unwrap();
    let s3 = 3f64.sqrt();
    let w = (3.0 - s3) / (2.0 + s3);
    assert!(
        (c.last_weights()[0] - w).abs() < 1e-8,
        "{} vs {w}",
        c.last_weights()[0]
    );
}

#[test]
fn identical_covariances_give_plain_average() {
    let cov = [
        2.0, 0.3, 0.1, 0.0, 0.3, 1.5, 0.0, 0.2, 0.1, 0.0, 0.8, 0.05, 0.0, 0.2, 0.05, 0.6,
    ];
    for n in [2usize, 3, 5] {
        let tracks: Vec<_> = (0..n)
            .map(|i| inp([i as f64, 2.0 * i as f64, 1.0, -1.0], cov))
            .collect();
        let (x, p) = ci().fuse(&tracks).unwrap();
        let mean = (n - 1) as f64 / 2.0;
        assert!(
            (x[0] - mean).abs() < 1e-9 && (x[1] - 2.0 * mean).abs() < 1e-9,
            "n={n} x={x:?}"
        );
        for k in 0..16 {
            assert!((p[k] - cov[k]).abs() < 1e-9);
        }
    }
}

fn lcg(s: &mut u64) -> f64 {
    *s = s
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (*s >> 11) as f64 / (1u64 << 53) as f64
}

fn random_spd(s: &mut u64) -> M4 {
    let mut a = [0.0; 16];
    for v in a.iter_mut() {
        *v = lcg(s) * 2.0 - 1.0;
    }
    let mut m = crate::linalg::mul(&a, &{
        let mut t = [0.0; 16];
        for r in 0..4 {
            for c in 0..4 {
                t[r * 4 + c] = a[c * 4 + r];
            }
        }
        t
    });
    let scale = 0.1 + 10.0 * lcg(s);
    for k in 0..4 {
        m[k * 5] += 0.05;
    }
    for v in m.iter_mut() {
        *v *= scale;
    }
    crate::linalg::symmetrise(&m)
}

#[test]
fn trace_not_above_smallest_input_and_spd() {
    let mut s = 7u64;
    for trial in 0..300 {
        let n = 2 + trial % 5;
        let tracks: Vec<_> = (0..n)
            .map(|_| inp([lcg(&mut s), lcg(&mut s), 0.0, 0.0], random_spd(&mut s)))
            .collect();
        let (x, p) = ci().fuse(&tracks).unwrap();
        let min_in = tracks
            .iter()
            .map(|t| trace_pos(&t.cov))
            .fold(f64::INFINITY, f64::min);
        assert!(
            trace_pos(&p) <= min_in * (1.0 + 1e-9),
            "trial {trial}: {} > {min_in}",
            trace_pos(&p)
        );
        assert!(crate::linalg::asymmetry(&p) == 0.0 || crate::linalg::asymmetry(&p) < 1e-12);
        assert!(cholesky(&p).is_some(), "fused covariance not PD");
        assert!(x.iter().all(|v| v.is_finite()));
    }
}

fn trace_pos(m: &M4) -> f64 {
    m[0] + m[5]
}

#[test]
fn n_track_optimiser_equals_two_track_for_n2() {
    let mut s = 11u64;
    for crit in [
        CiCriterion::TracePosition,
        CiCriterion::TraceFull,
        CiCriterion::Determinant,
    ] {
        for _ in 0..100 {
            let tracks = [
                inp([0.0; 4], random_spd(&mut s)),
                inp([1.0, 2.0, 0.0, 0.0], random_spd(&mut s)),
            ];
            let mut two = Ci::new(crit, 1e-10, 200);
            let (x2, p2) = two.fuse(&tracks).unwrap();
            let w2 = two.last_weights()[0];
            let mut general = Ci::new(crit, 1e-10, 500);
            let (_, pn) = general.fuse_general(&tracks).unwrap();
            let wn = general.last_weights()[0];
            let crit_of = |p: &M4| match crit {
                CiCriterion::TracePosition => trace_pos(p),
                CiCriterion::TraceFull => crate::linalg::trace(p),
                CiCriterion::Determinant => crate::linalg::spd_inverse_logdet(p).unwrap().1,
            };
            let (f2, fnn) = (crit_of(&p2), crit_of(&pn));
            assert!(
                (f2 - fnn).abs() <= 1e-7 * f2.abs().max(1.0),
                "{crit:?}: {f2} vs {fnn}"
            );
            assert!((w2 - wn).abs() < 1e-3, "{crit:?}: w {w2} vs {wn}");
            assert!(x2.iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn matches_grid_search() {
    // The two-track optimum is not worse than a fine grid over w.
    let mut s = 3u64;
    for _ in 0..50 {
        let infos = [
            crate::linalg::spd_inverse(&random_spd(&mut s)).unwrap(),
            crate::linalg::spd_inverse(&random_spd(&mut s)).unwrap(),
        ];
        let w = ci_weights_two(&infos, CiCriterion::TracePosition, 1e-12, 200).unwrap();
        let f = |w: f64| {
            eval(&infos, &[w, 1.0 - w], CiCriterion::TracePosition)
                .unwrap()
                .0
        };
        let best_grid = (0..=2000)
            .map(|k| f(k as f64 / 2000.0))
            .fold(f64::INFINITY, f64::min);
        assert!(f(w) <= best_grid * (1.0 + 1e-12), "{} > {best_grid}", f(w));
    }
}

#[test]
fn determinant_criterion_not_above_inputs() {
    let mut s = 5u64;
    for _ in 0..100 {
        let tracks = [
            inp([0.0; 4], random_spd(&mut s)),
            inp([0.0; 4], random_spd(&mut s)),
            inp([0.0; 4], random_spd(&mut s)),
        ];
        let (_, p) = Ci::new(CiCriterion::Determinant, 1e-10, 300)
            .fuse(&tracks)
            .unwrap();
        let ld = |m: &M4| crate::linalg::spd_inverse_logdet(m).unwrap().1;
        let min_in = tracks
            .iter()
            .map(|t| ld(&t.cov))
            .fold(f64::INFINITY, f64::min);
        assert!(ld(&p) <= min_in + 1e-9);
    }
}

/// A random axis-separable SPD covariance (two random 2x2 blocks), as the
/// per-axis Kalman filter produces.
fn random_separable(s: &mut u64) -> M4 {
    let mut block = || {
        let (a, b, c) = (lcg(s) * 2.0 - 1.0, lcg(s) * 2.0 - 1.0, lcg(s) * 2.0 - 1.0);
        let scale = 0.01 + 20.0 * lcg(s);
        // [[a, b], [0, c]] [[a, 0], [b, c]] + 0.05 I, scaled.
        [
            (a * a + b * b + 0.05) * scale,
            b * c * scale,
            (c * c + 0.05) * scale,
        ]
    };
    let (x, y) = (block(), block());
    join_axes(&[x, y])
}

#[test]
fn separable_form_equals_dense_form() {
    // The separable form solves the same problem as the dense 4x4 form:
    // equal criterion value at the optimum (to the optimiser's tolerance),
    // equal fused state and covariance, for all criteria and sizes.
    let mut s = 23u64;
    for crit in [
        CiCriterion::TracePosition,
        CiCriterion::TraceFull,
        CiCriterion::Determinant,
    ] {
        for trial in 0..200 {
            let n = 2 + trial % 7;
            let tracks: Vec<_> = (0..n)
                .map(|_| {
                    let cov = random_separable(&mut s);
                    assert!(axis_separable(&cov));
                    inp(
                        [
                            100.0 * lcg(&mut s),
                            10.0 * lcg(&mut s),
                            30.0 * lcg(&mut s),
                            lcg(&mut s),
                        ],
                        cov,
                    )
                })
                .collect();
            let mut fast = Ci::new(crit, 1e-10, 200);
            let mut dense = Ci::new_dense(crit, 1e-10, 200);
            let (xf, pf) = fast.fuse(&tracks).unwrap();
            let (xd, pd) = dense.fuse(&tracks).unwrap();
            let crit_of = |p: &M4| match crit {
                CiCriterion::TracePosition => p[0] + p[5],
                CiCriterion::TraceFull => p[0] + p[5] + p[10] + p[15],
                CiCriterion::Determinant => {
                    // det of the two 2x2 blocks (p is separable).
                    (p[0] * p[10] - p[2] * p[2]) * (p[5] * p[15] - p[7] * p[7])
                }
            };
            let (ff, fd) = (crit_of(&pf), crit_of(&pd));
            assert!(
                (ff - fd).abs() <= 1e-8 * fd.abs(),
                "{crit:?} n={n} trial {trial}: criterion {ff} vs {fd}"
            );
            assert!(cholesky(&pf).is_some());
            for k in 0..16 {
                assert!(
                    (pf[k] - pd[k]).abs() <= 1e-5 * pd[k].abs().max(pd[0]),
                    "{crit:?} n={n}: cov[{k}] {} vs {}",
                    pf[k],
                    pd[k]
                );
            }
            for k in 0..4 {
                assert!(
                    (xf[k] - xd[k]).abs() <= 1e-5 * (1.0 + xd[k].abs()),
                    "{crit:?} n={n}: x[{k}] {} vs {}",
                    xf[k],
                    xd[k]
                );
            }
            // Cross-axis entries are exactly zero in the separable result.
            assert!(axis_separable(&pf));
        }
    }
}

#[test]
fn separable_form_taken_only_when_every_track_is_separable() {
    let mut s = 5u64;
    let a = inp([0.0; 4], random_separable(&mut s));
    let mut b = inp([1.0, 0.0, 0.0, 0.0], random_separable(&mut s));
    let mut c = ci();
    let (_, p) = c.fuse(&[a, b]).unwrap();
    assert!(axis_separable(&p));
    // One x-y coupling in one track: the dense form, whose result couples.
    b.cov[1] = 0.1 * b.cov[0].min(b.cov[5]);
    b.cov[4] = b.cov[1];
    let (_, p) = c.fuse(&[a, b]).unwrap();
    assert!(!axis_separable(&p));
    assert!(cholesky(&p).is_some());
}

#[test]
fn projections_agree() {
    // The sort-free projection lands on the same point of the simplex as
    // the sorting one, inside, on faces and at vertices.
    let mut s = 41u64;
    let mut buf = Vec::new();
    for trial in 0..2000 {
        let n = 1 + trial % 12;
        let spread = [0.01, 0.3, 3.0, 50.0][trial % 4];
        let v: Vec<f64> = (0..n).map(|_| (lcg(&mut s) - 0.3) * spread).collect();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        project_simplex(&v, &mut a, &mut buf);
        project_simplex_fast(&v, &mut b, &mut buf);
        let sum: f64 = b.iter().sum();
        assert!((sum - 1.0).abs() < 1e-12, "trial {trial}: sum {sum}");
        assert!(b.iter().all(|&x| x >= 0.0));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "trial {trial}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn face_optimum_equals_the_optimiser() {
    // Clusters of every kind: scaled copies of one shape (the best track's
    // face is optimal), duplicated best covariances (a face of several
    // tracks: equal weights there), and unrelated covariances (usually an
    // interior optimum: the face check declines); separable and dense.
    let mut s = 11u64;
    let (mut taken, mut declined) = (0, 0);
    for case in 0..600 {
        let n = 2 + case % 7;
        let dense = case % 5 == 4;
        let base = if dense {
            random_spd(&mut s)
        } else {
            random_separable(&mut s)
        };
        let mut tracks: Vec<FuseInput> = (0..n)
            .map(|_| {
                let cov = match case % 3 {
                    0 => {
                        let f = 1.0 + 3.0 * lcg(&mut s);
                        base.map(|v| v * f)
                    }
                    _ if dense => random_spd(&mut s),
                    _ => random_separable(&mut s),
                };
                inp([0.0; 4].map(|_| 10.0 * lcg(&mut s)), cov)
            })
            .collect();
        if case % 4 == 1 {
            // Duplicate the best covariance onto two more tracks.
            let best = (0..n)
                .min_by(|&a, &b| trace_pos(&tracks[a].cov).total_cmp(&trace_pos(&tracks[b].cov)))
                .unwrap();
            for k in 0..n.min(3) {
                tracks[k].cov = tracks[best].cov;
            }
        }
        let mut c = ci();
        let separable = c.prepare(&tracks[..]).unwrap();
        let face = c.face_optimum(&tracks[..], separable);
        let (x_opt, p_opt) = ci().fuse_general(&tracks).unwrap();
        match face {
            Some((x, p)) => {
                taken += 1;
                // The face point: equal weights on the tracks sharing the
                // best covariance, P exactly that covariance; the optimiser
                // reaches the same point to its tolerance.
                let w = c.last_weights();
                let on: Vec<_> = w.iter().filter(|&&v| v > 0.0).collect();
                assert!(on.iter().all(|&&v| v == 1.0 / on.len() as f64), "{w:?}");
                assert!(tracks.iter().any(|t| t.cov == p));
                assert!(trace_pos(&p) <= trace_pos(&p_opt) * (1.0 + 1e-12));
                for k in 0..16 {
                    assert!(
                        (p[k] - p_opt[k]).abs() <= 1e-7 * (1.0 + p[k].abs()),
                        "{case} P"
                    );
                }
                for k in 0..4 {
                    assert!(
                        (x[k] - x_opt[k]).abs() <= 1e-6 * (1.0 + x[k].abs()),
                        "{case} x"
                    );
                }
                // And the stage's entry point takes it.
                let (x2, p2) = ci().fuse(&tracks).unwrap();
                assert_eq!((x2, p2), (x, p));
            }
            None => declined += 1,
        }
    }
    assert!(
        taken > 100 && declined > 100,
        "taken {taken}, declined {declined}"
    );
}

#[test]
fn uniform_covariance_clusters_equal_the_face_check() {
    // Clusters whose tracks share one covariance (a vehicle's own sensors
    // at one mount): the uniform shortcut must give the face check's answer
    // bit for bit (x the plain mean, P that covariance, equal weights), for
    // separable and dense covariances and both trace criteria; through the
    // slice and the member-list entry points alike.
    let mut s = 5u64;
    for case in 0..300 {
        let n = 2 + case % 6;
        let cov = if case % 3 == 0 {
            random_spd(&mut s)
        } else {
            random_separable(&mut s)
        };
        let tracks: Vec<FuseInput> = (0..n)
            .map(|_| inp([0.0; 4].map(|_| 50.0 * lcg(&mut s) - 25.0), cov))
            .collect();
        for crit in [CiCriterion::TracePosition, CiCriterion::TraceFull] {
            let mut general = Ci::new(crit, 1e-10, 200);
            let separable = general.prepare(&tracks[..]).unwrap();
            let want = general.face_optimum(&tracks[..], separable).unwrap();
            let mut c = Ci::new(crit, 1e-10, 200);
            assert_eq!(c.uniform_optimum(&tracks[..]), Some(Some(want)), "{case}");
            assert_eq!(c.last_weights(), general.last_weights());
            assert_eq!(c.fuse(&tracks), Some(want));
            // Members of a longer list, in scrambled order.
            let mut all = tracks.clone();
            all.reverse();
            all.insert(0, inp([1.0; 4], diag([9.0, 9.0, 9.0, 9.0])));
            let members: Vec<u32> = (1..=n as u32).rev().collect();
            assert_eq!(c.fuse_members(&all, &members), Some(want));
        }
    }
    // One track different: not uniform, the general path decides.
    let a = inp([0.0; 4], diag([1.0, 1.0, 1.0, 1.0]));
    let b = inp([1.0; 4], diag([2.0, 1.0, 1.0, 1.0]));
    assert_eq!(ci().uniform_optimum(&[a, a, b][..]), None);
    // Determinant criterion: never the shortcut.
    let mut det = Ci::new(CiCriterion::Determinant, 1e-10, 200);
    assert_eq!(det.uniform_optimum(&[a, a][..]), None);
}
