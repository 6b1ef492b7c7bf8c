//! Tests of the per-sensor filters: NEES consistency, the closed form
//! against the 4x4 reference, the group filter against separate filters.

#![allow(clippy::needless_range_loop)]

use super::*;
use rand::Rng;
use rand_distr::StandardNormal;
use v2x_common::rng::{Stream, stream_rng};

fn params(q: f64) -> FilterParams {
    FilterParams {
        motion: FilterMotion::Relative,
        q,
        cov_floor: 1e-4,
        measure_velocity: true,
        init_velocity_sigma: 40.0,
        noise_scale: 1.0,
    }
}

/// Mean NEES at tick `at` over `runs` Monte Carlo runs of a target
/// whose motion follows the filter's model: constant velocity plus the
/// discretised white-noise acceleration of density `q_true` (0 = an
/// exactly constant velocity), seen from a host whose velocity changes
/// every tick.
fn mean_nees(
    q_true: f64,
    q_filter: f64,
    sp: f64,
    sv: f64,
    runs: u64,
    at: u64,
    pos_only: bool,
) -> f64 {
    mean_nees_with(
        FilterMotion::Relative,
        28.0,
        q_true,
        q_filter,
        sp,
        sv,
        runs,
        at,
        pos_only,
    )
}

/// [`mean_nees`] with a filter motion and the host's initial speed.
#[allow(clippy::too_many_arguments)]
fn mean_nees_with(
    motion: FilterMotion,
    host_speed: f64,
    q_true: f64,
    q_filter: f64,
    sp: f64,
    sv: f64,
    runs: u64,
    at: u64,
    pos_only: bool,
) -> f64 {
    let dt = 0.1;
    let mut prm = params(q_filter);
    prm.motion = motion;
    prm.measure_velocity = !pos_only;
    let mut total = 0.0;
    for run in 0..runs {
        let mut rng = stream_rng(11, Stream::Test, run, 0);
        let mut obj = [30.0, 1.75, 25.0 + rng.random::<f64>(), 0.1];
        let mut host = [0.0, -1.75];
        let mut vh = [host_speed, 0.0];
        let meas = |rng: &mut v2x_common::rng::ChaCha8Rng, obj: &[f64; 4], host: &[f64; 2]| {
            let n: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
            [
                obj[0] - host[0] + sp * n[0],
                obj[1] - host[1] + sp * n[1],
                obj[2] + sv * n[2],
                obj[3] + sv * n[3],
            ]
        };
        let z = meas(&mut rng, &obj, &host);
        let mut f = CvFilter::init(z, sp, sv, &prm, 0.0, 0);
        for k in 1..=at {
            // truth: object CV + sampled white-noise acceleration (exact
            // discretisation: w ~ N(0, Q)); host at vh over the step
            for axis in 0..2 {
                let (a, b, c) = (
                    q_true * dt * dt * dt / 3.0,
                    q_true * dt * dt / 2.0,
                    q_true * dt,
                );
                let n1: f64 = rng.sample(StandardNormal);
                let n2: f64 = rng.sample(StandardNormal);
                // Cholesky of [[a, b], [b, c]]
                let l11 = a.sqrt();
                let (l21, l22) = if l11 > 0.0 {
                    (b / l11, (c - b * b / a).max(0.0).sqrt())
                } else {
                    (0.0, 0.0)
                };
                obj[axis] += obj[axis + 2] * dt + l11 * n1;
                obj[axis + 2] += l21 * n1 + l22 * n2;
                host[axis] += vh[axis] * dt;
            }
            f.predict(dt, prm.motion.host_term(vh), q_filter);
            vh = if host_speed == 0.0 {
                [0.0, 0.0]
            } else {
                [
                    vh[0] + rng.random_range(-0.3..0.3),
                    rng.random_range(-0.2..0.2),
                ]
            };
            let z = meas(&mut rng, &obj, &host);
            f.update(z, sp, sv, &prm);
            let _ = k;
        }
        total += f.nees([obj[0] - host[0], obj[1] - host[1], obj[2], obj[3]]);
    }
    total / runs as f64
}

/// Two-sided bound on the mean of `runs` chi-square(4) values: the sum
/// is chi-square(4 runs), mean 4, std sqrt(8 / runs); z = 3.5 keeps the
/// false-alarm probability under 1e-3 (normal approximation, good at
/// 4000+ degrees of freedom).
fn assert_consistent(mean: f64, runs: u64) {
    let half = 3.5 * (8.0 / runs as f64).sqrt();
    eprintln!("mean NEES over {runs} runs: {mean:.4} (bound 4 +- {half:.4})");
    assert!(
        (mean - 4.0).abs() < half,
        "mean NEES {mean} outside 4 +- {half}"
    );
}

/// `noise_scale` is the variance the filter assumes relative to the
/// true one: init gives P = scale R, and an update at (sp, sv) with
/// scale 0.5 is the update at (sp, sv) / sqrt(2) with scale 1.
#[test]
fn noise_scale_scales_the_assumed_variance() {
    let mut half = params(1.0);
    half.noise_scale = 0.5;
    let f = CvFilter::init([10.0, 2.0, 25.0, 0.0], 2.0, 0.4, &half, 0.0, 7);
    let c = f.cov();
    assert_eq!((c[0], c[5]), (2.0, 2.0));
    assert!((c[10] - 0.08).abs() < 1e-15 && c[15] == c[10]);
    let r2 = std::f64::consts::FRAC_1_SQRT_2;
    let one = params(1.0);
    let mut a = f;
    let mut b = CvFilter::init([10.0, 2.0, 25.0, 0.0], 2.0 * r2, 0.4 * r2, &one, 0.0, 7);
    for k in 1..=5 {
        let z = [10.0 + 2.5 * k as f64, 2.1, 25.2, -0.1];
        a.predict(0.1, [0.0; 2], 1.0);
        b.predict(0.1, [0.0; 2], 1.0);
        a.update(z, 2.0, 0.4, &half);
        b.update(z, 2.0 * r2, 0.4 * r2, &one);
    }
    for (x, y) in a.cov().iter().zip(b.cov()) {
        assert!((x - y).abs() <= 1e-12 * y.abs().max(1.0), "{x} vs {y}");
    }
    // overconfident filters: the NEES mean is about twice chi-square(4)'s
    let mut prm = params(1.0);
    prm.noise_scale = 0.5;
    let runs = 2000;
    let m = mean_nees_scaled(&prm, 5.01, 0.1, runs, 10);
    assert!(m > 4.0 + 3.5 * (8.0 / runs as f64).sqrt(), "mean NEES {m}");
}

/// Mean NEES at tick `at` of a constant-velocity target seen from a
/// host at rest, with filter parameters `prm` (for `noise_scale`).
fn mean_nees_scaled(prm: &FilterParams, sp: f64, sv: f64, runs: u64, at: u64) -> f64 {
    let mut total = 0.0;
    for run in 0..runs {
        let mut rng = stream_rng(12, Stream::Test, run, 0);
        let obj = [30.0, 1.75, 25.0, 0.1];
        let meas = |rng: &mut v2x_common::rng::ChaCha8Rng, t: f64| {
            let n: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
            [
                obj[0] + obj[2] * t + sp * n[0],
                obj[1] + obj[3] * t + sp * n[1],
                obj[2] + sv * n[2],
                obj[3] + sv * n[3],
            ]
        };
        let mut f = CvFilter::init(meas(&mut rng, 0.0), sp, sv, prm, 0.0, 0);
        for k in 1..=at {
            f.predict(0.1, [0.0; 2], prm.q);
            f.update(meas(&mut rng, 0.1 * k as f64), sp, sv, prm);
        }
        let t = 0.1 * at as f64;
        total += f.nees([obj[0] + obj[2] * t, obj[1] + obj[3] * t, obj[2], obj[3]]);
    }
    total / runs as f64
}

#[test]
fn nees_consistent_for_model_matched_target() {
    let runs = 2000;
    assert_consistent(mean_nees(1.0, 1.0, 0.2, 0.2, runs, 15, false), runs);
    // the "high" noise magnitudes at 100 m
    assert_consistent(mean_nees(1.0, 1.0, 5.01, 0.1, runs, 10, false), runs);
}

/// The `ground-velocity` reading (docs/model.md §3) is consistent for a host
/// at rest (it is then the model's filter) and not for a moving one:
/// each prediction misses the host's own displacement v_host dt, so the
/// error is a bias the covariance does not hold. A large q only widens
/// the covariance until the filter follows its measurements. The
/// numbers printed are those of docs/sensing.md ("Filter motion").
#[test]
fn ground_velocity_reading_is_consistent_only_for_a_host_at_rest() {
    let runs = 2000;
    let gv = FilterMotion::GroundVelocity;
    // the model-matched case of `nees_consistent_for_model_matched_target`
    assert_consistent(
        mean_nees_with(gv, 0.0, 1.0, 1.0, 0.2, 0.2, runs, 15, false),
        runs,
    );
    assert_consistent(
        mean_nees_with(gv, 0.0, 1.0, 1.0, 5.01, 0.1, runs, 10, false),
        runs,
    );
    let bound = 4.0 + 3.5 * (8.0 / runs as f64).sqrt();
    for (q, sp, sv) in [
        (1.0, 0.1, 0.1),
        (1.0, 5.01, 0.1),
        (1000.0, 0.1, 0.1),
        (1000.0, 5.01, 0.1),
        (3000.0, 5.01, 0.1),
    ] {
        let m = mean_nees_with(gv, 28.0, 1.0, q, sp, sv, runs, 15, false);
        eprintln!("ground-velocity, host at 28 m/s, q {q}, sigma_pos {sp}: mean NEES {m:.1}");
        assert!(m > bound, "q {q} sigma {sp}: mean NEES {m}");
    }
}

#[test]
fn nees_consistent_for_exact_constant_velocity() {
    let runs = 2000;
    assert_consistent(mean_nees(0.0, 1e-9, 0.2, 0.2, runs, 10, false), runs);
}

#[test]
fn nees_detects_a_wrong_q() {
    // A filter that assumes far less manoeuvring than the target does is
    // overconfident: the same statistic must fall outside the bound.
    let runs = 2000;
    let m = mean_nees(1.0, 1e-3, 0.05, 0.05, runs, 30, false);
    assert!(m > 4.0 + 3.5 * (8.0 / runs as f64).sqrt(), "mean NEES {m}");
}

#[test]
fn position_only_filter_is_consistent_after_convergence() {
    // With an uninformative velocity prior, consistency holds only
    // approximately until the prior is forgotten; after 30 ticks it is.
    let runs = 2000;
    let m = mean_nees(1.0, 1.0, 0.2, 0.2, runs, 30, true);
    // position-only: the velocity prior (sigma 40 m/s, mean 0) is not the
    // truth's distribution, so allow only the sampling error
    assert_consistent(m, runs);
}

#[test]
fn zero_noise_tracks_truth_with_floor() {
    let prm = params(1.0);
    let mut f = CvFilter::init([10.0, 2.0, 30.0, 0.0], 0.0, 0.0, &prm, 0.0, 7);
    assert_eq!(f.cov()[0], 1e-4);
    f.predict(0.1, [25.0, 0.0], 1.0);
    // object moved 3 m, host 2.5 m; the truth moves with a different
    // velocity (accelerated) and the filter follows the measurement exactly
    f.update([10.5, 2.0, 31.0, 0.0], 0.0, 0.0, &prm);
    let s = f.state();
    for (a, b) in s.iter().zip([10.5, 2.0, 31.0, 0.0]) {
        assert!((a - b).abs() < 1e-9, "{s:?}");
    }
    let c = f.cov();
    for i in 0..4 {
        assert!((c[i * 5] - 1e-4).abs() < 1e-12, "{c:?}");
        for j in 0..4 {
            assert_eq!(c[i * 4 + j], c[j * 4 + i]);
        }
    }
}

/// The closed-form per-axis filter against the nalgebra 4x4 reference
/// on random sequences (random noise levels including zero, both
/// measurement models, random host velocities, coasting gaps, dt = 0):
/// states and covariances agree to 1e-9 relative (each entry against
/// its natural scale: |x_i| + sigma_i for the state, sigma_i sigma_j
/// for P_ij) and the cross-axis covariance entries are exact zeros in
/// both.
#[test]
fn closed_form_matches_4x4_reference() {
    let mut worst: f64 = 0.0;
    for seq in 0..400u64 {
        let mut rng = stream_rng(3, Stream::Test, seq, 1);
        let prm = FilterParams {
            motion: FilterMotion::Relative,
            q: [1.0, 0.01, 5.0][(seq % 3) as usize],
            // (config validation requires a floor > 0)
            cov_floor: [1e-4, 1e-9, 1e-6][(seq % 3) as usize],
            measure_velocity: seq % 4 != 3,
            init_velocity_sigma: 40.0,
            noise_scale: 1.0,
        };
        let sig = |rng: &mut v2x_common::rng::ChaCha8Rng| -> f64 {
            match rng.random_range(0..4) {
                0 => 0.0,
                1 => rng.random_range(0.001..0.2),
                _ => rng.random_range(0.01..10.0),
            }
        };
        let mut truth = [
            rng.random_range(-200.0..200.0),
            rng.random_range(-7.0..7.0),
            rng.random_range(-33.0..33.0),
            rng.random_range(-1.0..1.0),
        ];
        let noisy = |rng: &mut v2x_common::rng::ChaCha8Rng, t: &[f64; 4], sp: f64, sv: f64| {
            let n: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
            [
                t[0] + sp * n[0],
                t[1] + sp * n[1],
                t[2] + sv * n[2],
                t[3] + sv * n[3],
            ]
        };
        let (sp, sv) = (sig(&mut rng), sig(&mut rng));
        let z = noisy(&mut rng, &truth, sp, sv);
        let mut a = CvFilter::init(z, sp, sv, &prm, 0.0, 1);
        let mut b = reference::CvFilter4::init(z, sp, sv, &prm, 0.0, 1);
        for _ in 0..rng.random_range(1..60) {
            let dt = [0.1, 0.1, 0.1, 0.2, 0.0][rng.random_range(0..5)];
            let vh = [rng.random_range(-33.0..33.0), rng.random_range(-1.0..1.0)];
            a.predict(dt, vh, prm.q);
            b.predict(dt, vh, prm.q);
            truth[0] += (truth[2] - vh[0]) * dt;
            truth[1] += (truth[3] - vh[1]) * dt;
            truth[2] += rng.random_range(-0.5..0.5);
            if rng.random::<f64>() < 0.8 {
                let (sp, sv) = (sig(&mut rng), sig(&mut rng));
                let z = noisy(&mut rng, &truth, sp, sv);
                a.update(z, sp, sv, &prm);
                b.update(z, sp, sv, &prm);
            }
            let (sa, sb, pa, pb) = (a.state(), b.state(), a.cov(), b.cov());
            for i in 0..4 {
                let scale = sb[i].abs() + pb[i * 5].sqrt();
                let e = if sa[i] == sb[i] {
                    0.0
                } else {
                    (sa[i] - sb[i]).abs() / scale
                };
                assert!(e <= 1e-9, "seq {seq}: state {i}: {sa:?} vs {sb:?}");
                worst = worst.max(e);
                for j in 0..4 {
                    let (x, y) = (pa[i * 4 + j], pb[i * 4 + j]);
                    if i % 2 != j % 2 {
                        assert!(x == 0.0 && y == 0.0, "seq {seq}: cross-axis P{i}{j}");
                        continue;
                    }
                    let scale = (pb[i * 5] * pb[j * 5]).sqrt();
                    let e = if x == y { 0.0 } else { (x - y).abs() / scale };
                    assert!(e <= 1e-9, "seq {seq}: P{i}{j}: {pa:?} vs {pb:?}");
                    worst = worst.max(e);
                    assert_eq!(x, pa[j * 4 + i], "symmetric by construction");
                }
            }
            let t = [truth[0], truth[1], truth[2], truth[3]];
            let (na, nb) = (a.nees(t), b.nees(t));
            assert!(
                na == nb || (na - nb).abs() <= 1e-6 * nb.max(1.0),
                "nees {na} vs {nb}"
            );
        }
    }
    eprintln!("worst relative difference closed form vs 4x4: {worst:.3e}");
}

#[test]
fn prediction_compensates_host_motion() {
    let prm = params(1.0);
    let mut f = CvFilter::init([10.0, 0.0, 30.0, 1.0], 0.1, 0.1, &prm, 0.0, 0);
    f.predict(0.1, [20.0, 0.0], 1.0);
    let s = f.state();
    assert!((s[0] - 11.0).abs() < 1e-12 && (s[1] - 0.1).abs() < 1e-12);
}

/// docs/model.md §3, the `ground-velocity` reading, against a two-step case
/// computed by hand (exact rational arithmetic of the per-axis Kalman
/// recursion): the host moves at 20 m/s along x and 1 m/s across, and
/// the prediction ignores it (x_rel += v dt). q = 1, dt = 0.1 s,
/// sigma_pos = 1 m, sigma_vel = 0.5 m/s.
#[test]
fn ground_velocity_filter_two_steps_by_hand() {
    let mut prm = params(1.0);
    prm.motion = FilterMotion::GroundVelocity;
    let vh = prm.motion.host_term([20.0, 1.0]);
    assert_eq!(vh, [0.0, 0.0]);
    let mut f = CvFilter::init([10.0, 3.5, 30.0, 0.0], 1.0, 0.5, &prm, 0.0, 0);
    f.predict(0.1, vh, prm.q);
    // p = 10 + 30 x 0.1 = 13 (the relative reading: 10 + (30 - 20) 0.1 = 11);
    // a = 1 + 0.1^2 x 0.25 + 0.1^3 / 3, b = 0.1 x 0.25 + 0.1^2 / 2, c = 0.25 + 0.1
    let (s, c) = (f.state(), f.cov());
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    assert!(
        close(s[0], 13.0) && close(s[1], 3.5) && close(s[2], 30.0),
        "{s:?}"
    );
    assert!(close(c[0], 1.0025 + 0.001 / 3.0) && close(c[2], 0.03) && close(c[10], 0.35));
    f.update([12.0, 3.0, 31.0, 0.5], 1.0, 0.5, &prm);
    let want1 = [
        12.524650233177882,
        3.262325116588941,
        30.57677520541861,
        0.2883876027093049,
    ];
    let (s, c) = (f.state(), f.cov());
    for k in 0..4 {
        assert!(close(s[k], want1[k]), "step 1: {s:?}");
    }
    assert!(close(c[0], 0.5003331112591606) && close(c[5], 0.5003331112591606));
    assert!(close(c[2], 0.006245836109260493) && close(c[10], 0.14575526038196757));
    f.predict(0.1, prm.motion.host_term([20.0, 1.0]), prm.q);
    f.update([15.5, 3.25, 30.5, -0.5], 1.0, 0.5, &prm);
    let want2 = [
        15.55214876909624,
        3.250067101949188,
        30.538037242967487,
        -0.10243191900871527,
    ];
    let (s, c) = (f.state(), f.cov());
    for k in 0..4 {
        assert!(close(s[k], want2[k]), "step 2: {s:?}");
    }
    assert!(close(c[0], 0.3342335655760867) && close(c[15], 0.12381684683081934));
    assert!(close(c[2], 0.008669094199643975) && close(c[7], 0.008669094199643975));
    // The relative reading of the same measurements (same covariances,
    // positions by hand: 11.5253..., 13.5557...).
    let rel = params(1.0);
    let mut g = CvFilter::init([10.0, 3.5, 30.0, 0.0], 1.0, 0.5, &rel, 0.0, 0);
    g.predict(0.1, rel.motion.host_term([20.0, 0.0]), rel.q);
    g.update([12.0, 3.0, 31.0, 0.5], 1.0, 0.5, &rel);
    assert!(close(g.state()[0], 11.525316455696203), "{:?}", g.state());
    g.predict(0.1, rel.motion.host_term([20.0, 0.0]), rel.q);
    g.update([15.5, 3.25, 30.5, -0.5], 1.0, 0.5, &rel);
    assert!(close(g.state()[0], 13.555691502089653), "{:?}", g.state());
    assert_eq!(g.cov(), f.cov(), "the covariance recursion is the same");
}

/// A group of filters sharing their covariance is, member by member,
/// bit-identical to stand-alone filters fed the same measurements:
/// random sequences of predictions (dt = 0 included), updates and
/// coasting, both measurement models, zero noise included.
#[test]
fn group_filter_is_bit_identical_to_separate_filters() {
    let mut rng = stream_rng(21, Stream::Test, 0, 0);
    for case in 0..300u64 {
        let mut prm = params(if case % 5 == 0 {
            0.0
        } else {
            rng.random::<f64>() * 3.0
        });
        prm.measure_velocity = case % 3 != 0;
        prm.cov_floor = if case % 7 == 0 { 0.0 } else { 1e-4 };
        let members = 1 + (case % 6) as usize;
        let zero = case % 4 == 0;
        let draw = |rng: &mut v2x_common::rng::ChaCha8Rng| -> (f64, f64, Vec<[f64; 4]>) {
            let (sp, sv) = if zero {
                (0.0, 0.0)
            } else {
                (rng.random::<f64>() * 3.0, rng.random::<f64>())
            };
            let z = (0..members)
                .map(|_| std::array::from_fn(|_| rng.random::<f64>() * 100.0 - 50.0))
                .collect();
            (sp, sv, z)
        };
        let (sp, sv, z) = draw(&mut rng);
        let mut states = vec![[0.0; 4]; members];
        let mut g = GroupFilter::init(&z, &mut states, sp, sv, &prm, 0.5, 7);
        let mut single: Vec<CvFilter> = z
            .iter()
            .map(|z| CvFilter::init(*z, sp, sv, &prm, 0.5, 7))
            .collect();
        for _ in 0..40 {
            let dt = if rng.random::<f64>() < 0.1 { 0.0 } else { 0.1 };
            let vh = [rng.random::<f64>() * 30.0, rng.random::<f64>() - 0.5];
            g.predict(&mut states, dt, vh, prm.q);
            single.iter_mut().for_each(|f| f.predict(dt, vh, prm.q));
            if rng.random::<f64>() < 0.7 {
                let (sp, sv, z) = draw(&mut rng);
                g.update(&z, &mut states, sp, sv, &prm);
                for (f, z) in single.iter_mut().zip(&z) {
                    f.update(*z, sp, sv, &prm);
                }
            }
            for (f, st) in single.iter().zip(&states) {
                let m = g.member(*st);
                assert_eq!(m.state().map(f64::to_bits), f.state().map(f64::to_bits));
                assert_eq!(m.cov().map(f64::to_bits), f.cov().map(f64::to_bits));
                assert_eq!(g.cov().map(f64::to_bits), f.cov().map(f64::to_bits));
                assert_eq!(m, *f);
            }
        }
    }
}
