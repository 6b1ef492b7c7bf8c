//! Small dense linear algebra on row-major 4x4 arrays (`[f64; 16]`), the
//! layout of [`ipc_types::Track::cov`]. Hand-written because fusion calls
//! these thousands of times per frame and a fixed 4x4 Cholesky is cheaper
//! than going through a general library; nalgebra is used only for the rare
//! eigenvalue repair.

/// A row-major 4x4 matrix.
pub type M4 = [f64; 16];

/// A 4-vector.
pub type V4 = [f64; 4];

/// The 4x4 zero matrix.
pub const ZERO: M4 = [0.0; 16];

/// Element (r, c).
#[inline]
pub fn at(m: &M4, r: usize, c: usize) -> f64 {
    m[r * 4 + c]
}

/// (m + m^T) / 2.
#[inline]
pub fn symmetrise(m: &M4) -> M4 {
    let mut s = *m;
    for r in 0..4 {
        for c in (r + 1)..4 {
            let v = 0.5 * (m[r * 4 + c] + m[c * 4 + r]);
            s[r * 4 + c] = v;
            s[c * 4 + r] = v;
        }
    }
    s
}

/// True if `m` equals its transpose bit for bit and so
/// `symmetrise(m) == m` bit for bit (every entry at most `f64::MAX / 2` in
/// magnitude, so `a + a` cannot overflow; the bit comparison excludes a
/// +0/-0 pair, which symmetrising would turn into +0).
#[inline]
pub fn exactly_symmetric(m: &M4) -> bool {
    let lim = f64::MAX / 2.0;
    // upper and lower triangle entries, pairwise; no early exits
    const UP: [usize; 6] = [1, 2, 3, 6, 7, 11];
    const LO: [usize; 6] = [4, 8, 12, 9, 13, 14];
    UP.iter().zip(LO).fold(true, |a, (&u, l)| {
        a & (m[u].to_bits() == m[l].to_bits()) & (m[u].abs() <= lim)
    })
}

/// Largest relative asymmetry |m_rc - m_cr| / max|m|.
pub fn asymmetry(m: &M4) -> f64 {
    let scale = m.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if scale == 0.0 {
        return 0.0;
    }
    let mut worst = 0.0f64;
    for r in 0..4 {
        for c in (r + 1)..4 {
            worst = worst.max((m[r * 4 + c] - m[c * 4 + r]).abs());
        }
    }
    worst / scale
}

/// Lower Cholesky factor of a symmetric matrix (only the lower triangle is
/// read); `None` if a pivot is not strictly positive or not finite.
#[inline]
pub fn cholesky(m: &M4) -> Option<M4> {
    let mut l = ZERO;
    for j in 0..4 {
        let mut d = m[j * 4 + j];
        for k in 0..j {
            d -= l[j * 4 + k] * l[j * 4 + k];
        }
        if d.is_nan() || d <= 0.0 || !d.is_finite() {
            return None;
        }
        let djj = d.sqrt();
        l[j * 4 + j] = djj;
        let inv = 1.0 / djj;
        for i in (j + 1)..4 {
            let mut s = m[i * 4 + j];
            for k in 0..j {
                s -= l[i * 4 + k] * l[j * 4 + k];
            }
            l[i * 4 + j] = s * inv;
        }
    }
    Some(l)
}

/// Is a covariance separable by axis: no entry couples (x, vx) with
/// (y, vy) (state order x, y, vx, vy)? Tracks of the per-axis Kalman filter
/// of docs/model.md §3 always are (its x and y never couple), and so is every
/// GNSS-inflated one (§5.1).
#[inline]
pub fn axis_separable(c: &M4) -> bool {
    // Entries with one index in {0, 2} (x axis) and the other in {1, 3}
    // (y axis), both triangles.
    const CROSS: [usize; 8] = [1, 3, 4, 6, 9, 11, 12, 14];
    CROSS.iter().all(|&k| c[k] == 0.0)
}

/// Does [`cholesky`] succeed on `m`? The same pivots, computed the same
/// way, but for an axis-separable `m` only the four non-trivial ones (the
/// skipped terms are products with exact zeros), so the answer is the same
/// bit for bit.
#[inline]
pub fn is_pd(m: &M4) -> bool {
    if !axis_separable(m) {
        return cholesky(m).is_some();
    }
    // !(d.is_nan() || d <= 0.0 || !d.is_finite()), as cholesky tests it
    // (NaN fails both comparisons)
    let ok = |d: f64| d > 0.0 && d < f64::INFINITY;
    // Pivots 0 and 1: m00, m11 (l10 = m10 / l00 = 0).
    if !(ok(m[0]) && ok(m[5])) {
        return false;
    }
    // Pivot 2: m22 - l20^2 (l21 = 0); pivot 3: m33 - l31^2 (l30 = l32 = 0).
    second_pivot_positive(m[0], m[8], m[10]) && second_pivot_positive(m[5], m[13], m[15])
}

/// Is the second Cholesky pivot of the 2x2 [[a, b], [b, c]] (a > 0,
/// finite), `c - (b * (1 / sqrt(a)))^2` as [`cholesky`] computes it,
/// positive and finite? Fast path without the square root and division:
/// when `a c - b^2 > 1e-9 a c` (products normal and finite) the exact pivot
/// `(a c - b^2) / a` exceeds `1e-9 c`, far above the few-ulp rounding of
/// the computed one (`|error| <= 4 eps c`), so the computed pivot is
/// positive too; every other case takes the exact computation.
#[inline]
fn second_pivot_positive(a: f64, b: f64, c: f64) -> bool {
    let (ac, bb) = (a * c, b * b);
    if ac > 0.0 && ac.is_normal() && bb.is_finite() && ac - bb > 1e-9 * ac {
        return true;
    }
    let l = b * (1.0 / a.sqrt());
    let d = c - l * l;
    !(d.is_nan() || d <= 0.0 || !d.is_finite())
}

/// Inverse of a symmetric positive-definite matrix through its Cholesky
/// factor, together with ln det(m); `None` if `m` is not positive definite.
#[inline]
pub fn spd_inverse_logdet(m: &M4) -> Option<(M4, f64)> {
    let l = cholesky(m)?;
    let logdet = 2.0 * (l[0] * l[5] * l[10] * l[15]).ln();
    Some((inverse_from_cholesky(&l), logdet))
}

/// Inverse of a symmetric positive-definite matrix; `None` if it is not.
#[inline]
pub fn spd_inverse(m: &M4) -> Option<M4> {
    cholesky(m).map(|l| inverse_from_cholesky(&l))
}

/// m^-1 from the lower Cholesky factor `l` of m.
#[inline]
fn inverse_from_cholesky(l: &M4) -> M4 {
    // Linv = L^-1 (lower triangular).
    let mut li = ZERO;
    for j in 0..4 {
        li[j * 4 + j] = 1.0 / l[j * 4 + j];
        for i in (j + 1)..4 {
            let mut s = 0.0;
            for k in j..i {
                s -= l[i * 4 + k] * li[k * 4 + j];
            }
            li[i * 4 + j] = s / l[i * 4 + i];
        }
    }
    // m^-1 = Linv^T Linv.
    let mut inv = ZERO;
    for r in 0..4 {
        for c in r..4 {
            let mut s = 0.0;
            for k in c..4 {
                s += li[k * 4 + r] * li[k * 4 + c];
            }
            inv[r * 4 + c] = s;
            inv[c * 4 + r] = s;
        }
    }
    inv
}

/// m v.
#[inline]
pub fn mul_v(m: &M4, v: &V4) -> V4 {
    let mut o = [0.0; 4];
    for r in 0..4 {
        o[r] = m[r * 4] * v[0] + m[r * 4 + 1] * v[1] + m[r * 4 + 2] * v[2] + m[r * 4 + 3] * v[3];
    }
    o
}

/// a b.
#[inline]
pub fn mul(a: &M4, b: &M4) -> M4 {
    let mut o = ZERO;
    for r in 0..4 {
        for c in 0..4 {
            let mut s = 0.0;
            for k in 0..4 {
                s += a[r * 4 + k] * b[k * 4 + c];
            }
            o[r * 4 + c] = s;
        }
    }
    o
}

/// Frobenius inner product sum_ij a_ij b_ij.
#[inline]
pub fn dot(a: &M4, b: &M4) -> f64 {
    let mut s = 0.0;
    for i in 0..16 {
        s += a[i] * b[i];
    }
    s
}

/// acc += w m.
#[inline]
pub fn axpy(acc: &mut M4, w: f64, m: &M4) {
    for i in 0..16 {
        acc[i] += w * m[i];
    }
}

/// Trace.
#[inline]
pub fn trace(m: &M4) -> f64 {
    m[0] + m[5] + m[10] + m[15]
}

/// Trace of the position block (x, y).
#[inline]
pub fn trace_pos(m: &M4) -> f64 {
    m[0] + m[5]
}

/// True if every entry is finite.
#[inline]
pub fn all_finite(m: &[f64]) -> bool {
    // no early exit: a branch-free fold the compiler vectorises
    m.iter().fold(true, |a, v| a & v.is_finite())
}

/// Repairs a symmetric matrix to be positive definite by clamping its
/// eigenvalues to at least `min_eig`; `None` if the decomposition produced
/// non-finite values.
pub fn clamp_eigenvalues(m: &M4, min_eig: f64) -> Option<M4> {
    let mat = nalgebra::Matrix4::from_row_slice(m);
    let eig = nalgebra::SymmetricEigen::new(mat);
    let vals = eig.eigenvalues.map(|v| {
        if v.is_finite() {
            v.max(min_eig)
        } else {
            min_eig
        }
    });
    let rebuilt =
        eig.eigenvectors * nalgebra::Matrix4::from_diagonal(&vals) * eig.eigenvectors.transpose();
    let mut out = ZERO;
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = rebuilt[(r, c)];
        }
    }
    let out = symmetrise(&out);
    if all_finite(&out) && cholesky(&out).is_some() {
        Some(out)
    } else {
        None
    }
}

/// Diagonal matrix.
pub fn diag(d: [f64; 4]) -> M4 {
    let mut m = ZERO;
    for i in 0..4 {
        m[i * 4 + i] = d[i];
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_of_known_matrix() {
        let m = [
            4.0, 1.0, 0.5, 0.0, //
            1.0, 3.0, 0.0, 0.2, //
            0.5, 0.0, 2.0, 0.1, //
            0.0, 0.2, 0.1, 1.0,
        ];
        let (inv, logdet) = spd_inverse_logdet(&m).unwrap();
        let id = mul(&m, &inv);
        for r in 0..4 {
            for c in 0..4 {
                let e = if r == c { 1.0 } else { 0.0 };
                assert!((id[r * 4 + c] - e).abs() < 1e-12);
            }
        }
        let det = nalgebra::Matrix4::from_row_slice(&m).determinant();
        assert!((logdet - det.ln()).abs() < 1e-12);
    }

    #[test]
    fn not_pd_is_rejected_and_repaired() {
        let m = diag([1.0, -1.0, 1.0, 1.0]);
        assert!(cholesky(&m).is_none());
        let r = clamp_eigenvalues(&m, 1e-6).unwrap();
        assert!(cholesky(&r).is_some());
        assert!((r[5] - 1e-6).abs() < 1e-12);
    }

    /// The separable 4x4 with x block [[x0, x1], [x1, x2]] over (x, vx)
    /// and y block `y` over (y, vy).
    fn separable(x: [f64; 3], y: [f64; 3]) -> M4 {
        let mut m = ZERO;
        (m[0], m[2], m[8], m[10]) = (x[0], x[1], x[1], x[2]);
        (m[5], m[7], m[13], m[15]) = (y[0], y[1], y[1], y[2]);
        m
    }

    #[test]
    fn is_pd_agrees_with_cholesky() {
        // Separable matrices from PD through the boundary (det -> 0) to
        // indefinite, zero, negative, NaN and infinite entries; and a
        // coupled one (the Cholesky path).
        let mut cases = Vec::new();
        for &(a, b, c) in &[
            (1.0, 0.0, 1.0),
            (1.0, 0.999_999_999, 1.0),
            (1.0, 1.0, 1.0),
            (1.0, 1.000_000_001, 1.0),
            (4.0, 2.0, 1.0),
            (4.0, 2.0, 1.0 + 1e-15),
            (0.0, 0.0, 1.0),
            (-1.0, 0.0, 1.0),
            (1.0, 0.0, 0.0),
            (f64::NAN, 0.0, 1.0),
            (1.0, f64::INFINITY, 1.0),
            (1e-300, 1e-160, 1e-20),
        ] {
            for &(d, e, f) in &[(2.0, 0.5, 1.0), (a, b, c), (1.0, 0.3, 0.09 + 1e-17)] {
                cases.push(separable([a, b, c], [d, e, f]));
            }
        }
        let mut coupled = diag([2.0, 2.0, 1.0, 1.0]);
        coupled[1] = 1.9;
        coupled[4] = 1.9;
        cases.push(coupled);
        coupled[1] = 2.1;
        coupled[4] = 2.1;
        cases.push(coupled);
        let mut seen = [false; 2];
        for m in &cases {
            let want = cholesky(m).is_some();
            seen[want as usize] = true;
            assert_eq!(is_pd(m), want, "{m:?}");
        }
        assert!(seen[0] && seen[1]);
    }

    #[test]
    fn is_pd_fast_path_agrees_near_the_boundary() {
        // b^2 = a c (1 - r) for r from 1e-6 down through the fast path's
        // 1e-9 margin to below the rounding, on both sides, at many scales.
        let mut seen = [0usize; 2];
        for &scale in &[1e-300, 1e-150, 1e-8, 1.0, 1e8, 1e150] {
            for &(a, c) in &[(1.0, 1.0), (4.0, 0.3), (1e-3, 7.0), (2.5e4, 1e-4)] {
                let (a, c) = (a * scale, c * scale);
                for k in 0..=120 {
                    let r = 10f64.powf(-6.0 - 0.1 * k as f64);
                    for sign in [1.0, -1.0] {
                        let b = (a * c * (1.0 - sign * r)).sqrt();
                        let m = separable([a, b, c], [c, b, a]);
                        let want = cholesky(&m).is_some();
                        seen[want as usize] += 1;
                        assert_eq!(is_pd(&m), want, "{m:?}");
                    }
                }
            }
        }
        assert!(seen[0] > 0 && seen[1] > 0, "{seen:?}");
    }
}
