//! Covariance intersection (Julier and Uhlmann; docs/model.md §5.3):
//! P^-1 = sum_i w_i P_i^-1, x = P sum_i w_i P_i^-1 x_i, w on the simplex,
//! chosen to minimise a criterion of P.
//!
//! Optimiser (docs/model.md is silent on it): every criterion is convex in w
//! (trace of a linear map of the inverse of an affine matrix function, or
//! -ln det of an affine one), with analytic gradients
//! d f / d w_i = -<P_i^-1, M>, M = P S P (S the position selector),
//! P P (full trace) or P (determinant).
//! - First, for the trace criteria, the face check ([`Ci::face_optimum`]):
//!   if the first-order optimality condition holds at the best track (and
//!   the tracks sharing its covariance), that is the exact optimum and no
//!   iteration runs. CI on covariances of similar shape keeps the best one,
//!   so this is nearly every cluster in practice (99.95 % of multi-track
//!   clusters in a V4 high-noise run).
//! - Two tracks: a bracketed root search (Illinois regula falsi) on the
//!   derivative along w in [0, 1], started from w = 1/2.
//! - n tracks: projected gradient on the simplex with Barzilai-Borwein steps
//!   and Armijo backtracking, started from equal weights.
//!
//! Tie rule: both start at equal weights and stop there when the derivative
//! (the spread of the gradient) vanishes, so identical covariances give the
//! plain average; otherwise the minimiser is unique in practice.

use super::{FuseInput, Fuser};
use crate::gate::room;
use crate::linalg::{self, M4, V4, ZERO, axis_separable};

/// What CI minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CiCriterion {
    /// Trace of the position block of P (default, `ci`).
    TracePosition,
    /// Trace of the full P (`ci-full-trace`).
    TraceFull,
    /// Determinant of P (`ci-det`), as ln det.
    Determinant,
}

/// Relative size under which the derivative counts as zero (tie rule).
const TIE_REL: f64 = 1e-12;

/// Relative margin by which every off-face derivative must exceed the
/// face's for [`Ci::face_optimum`] to apply (round-off is ~1e-15).
const FACE_REL: f64 = 1e-9;

/// Evaluates the criterion at `w`: returns (f, P). Accumulates only the
/// lower triangle of sum w_i P_i^-1 (all that the Cholesky factorisation
/// reads): the P_i^-1 are exactly symmetric, so the sum is too and its
/// symmetrisation is the identity; the result equals the plain form's
/// (full accumulation, then symmetrised) bit for bit.
#[inline]
fn eval(infos: &[M4], w: &[f64], crit: CiCriterion) -> Option<(f64, M4)> {
    const LOWER: [usize; 10] = [0, 4, 5, 8, 9, 10, 12, 13, 14, 15];
    let mut info = ZERO;
    for (i, &wi) in infos.iter().zip(w) {
        if wi != 0.0 {
            for k in LOWER {
                info[k] += wi * i[k];
            }
        }
    }
    criterion(&info, crit)
}

/// The criterion of P = `info`^-1 and P itself; `None` unless `info` is
/// positive definite and the value finite.
#[inline]
fn criterion(info: &M4, crit: CiCriterion) -> Option<(f64, M4)> {
    let (p, f) = match crit {
        CiCriterion::TracePosition => {
            let p = linalg::spd_inverse(info)?;
            (p, linalg::trace_pos(&p))
        }
        CiCriterion::TraceFull => {
            let p = linalg::spd_inverse(info)?;
            (p, linalg::trace(&p))
        }
        CiCriterion::Determinant => {
            let (p, logdet_info) = linalg::spd_inverse_logdet(info)?;
            (p, -logdet_info)
        }
    };
    f.is_finite().then_some((f, p))
}

/// The matrix M with d f / d w_i = -<P_i^-1, M>.
fn grad_matrix(p: &M4, crit: CiCriterion) -> M4 {
    match crit {
        CiCriterion::TracePosition => {
            let mut m = ZERO;
            for k in 0..4 {
                for l in 0..4 {
                    m[k * 4 + l] = p[k * 4] * p[l] + p[k * 4 + 1] * p[4 + l];
                }
            }
            m
        }
        CiCriterion::TraceFull => linalg::mul(p, p),
        CiCriterion::Determinant => *p,
    }
}

/// One CI weight problem: the criterion f(w) and its gradient. The
/// optimisers below are generic over it, so the dense 4x4 form and the
/// axis-separable form run the same iterations.
trait Problem {
    /// The fused covariance at given weights, in the problem's own form.
    type Cov: Copy;
    /// f(w) and the covariance at w; `None` on numerical breakdown.
    fn eval(&self, w: &[f64]) -> Option<(f64, Self::Cov)>;
    /// d f / d w_i at the covariance of an [`Problem::eval`], into `g`
    /// (one entry per track).
    fn gradient(&self, p: &Self::Cov, g: &mut [f64]);
    /// The Euclidean projection of `v` onto the simplex, into `out`.
    fn project(&self, v: &[f64], out: &mut [f64], buf: &mut Vec<f64>) {
        project_simplex_fast(v, out, buf);
    }
}

/// The general problem on 4x4 information matrices.
struct Dense<'a> {
    infos: &'a [M4],
    crit: CiCriterion,
}

impl Problem for Dense<'_> {
    type Cov = M4;
    fn eval(&self, w: &[f64]) -> Option<(f64, M4)> {
        eval(self.infos, w, self.crit)
    }
    fn gradient(&self, p: &M4, g: &mut [f64]) {
        let m = grad_matrix(p, self.crit);
        for (gi, i) in g.iter_mut().zip(self.infos) {
            *gi = -linalg::dot(i, &m);
        }
    }
}

/// Information of one axis, the symmetric 2x2 [[p, q], [q, r]] over
/// (position, velocity) of that axis, as (p, q, r).
type Sym2 = [f64; 3];

/// Inverse of a symmetric positive-definite 2x2 and its determinant;
/// `None` unless positive definite (p > 0, det > 0, finite).
#[inline]
fn inv2(m: Sym2) -> Option<(Sym2, f64)> {
    let det = m[0] * m[2] - m[1] * m[1];
    if !(m[0] > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    Some(([m[2] / det, -m[1] / det, m[0] / det], det))
}

/// The x-axis and y-axis blocks of an axis-separable 4x4 (state order
/// x, y, vx, vy): ((c00, c02, c22), (c11, c13, c33)).
#[inline]
fn split_axes(c: &M4) -> [Sym2; 2] {
    [[c[0], c[2], c[10]], [c[5], c[7], c[15]]]
}

/// The 4x4 of two per-axis 2x2 blocks (inverse of [`split_axes`]).
#[inline]
fn join_axes(b: &[Sym2; 2]) -> M4 {
    let mut m = ZERO;
    let [x, y] = b;
    m[0] = x[0];
    m[2] = x[1];
    m[8] = x[1];
    m[10] = x[2];
    m[5] = y[0];
    m[7] = y[1];
    m[13] = y[1];
    m[15] = y[2];
    m
}

/// The problem on axis-separable inputs: the 4x4 information sum is
/// block-diagonal by axis, so P is two 2x2 inverses and every criterion
/// splits into a sum over the axes (trace) or a product (determinant).
/// Mathematically identical to [`Dense`] on such inputs, at a fraction of
/// the cost (`optimised_path_equals_reference` checks the results agree).
struct Separable<'a> {
    infos: &'a [[Sym2; 2]],
    crit: CiCriterion,
}

impl Problem for Separable<'_> {
    type Cov = [Sym2; 2];
    #[inline]
    fn eval(&self, w: &[f64]) -> Option<(f64, [Sym2; 2])> {
        let mut s = [[0.0; 3]; 2];
        for (i, &wi) in self.infos.iter().zip(w) {
            if wi != 0.0 {
                for a in 0..2 {
                    for k in 0..3 {
                        s[a][k] += wi * i[a][k];
                    }
                }
            }
        }
        let (px, dx) = inv2(s[0])?;
        let (py, dy) = inv2(s[1])?;
        let f = match self.crit {
            CiCriterion::TracePosition => px[0] + py[0],
            CiCriterion::TraceFull => px[0] + px[2] + py[0] + py[2],
            CiCriterion::Determinant => -(dx.ln() + dy.ln()),
        };
        f.is_finite().then_some((f, [px, py]))
    }
    #[inline]
    fn gradient(&self, p: &[Sym2; 2], g: &mut [f64]) {
        // Per axis M with d f / d w_i = -<I_i, M>, as (m00, m01, m11):
        // position trace: M = u u^T, u = P e_pos = (a, b); full trace:
        // M = P P; determinant: M = P.
        let m = p.map(|[a, b, c]| match self.crit {
            CiCriterion::TracePosition => [a * a, a * b, b * b],
            CiCriterion::TraceFull => [a * a + b * b, b * (a + c), b * b + c * c],
            CiCriterion::Determinant => [a, b, c],
        });
        for (gi, i) in g.iter_mut().zip(self.infos) {
            let mut d = 0.0;
            for a in 0..2 {
                d += i[a][0] * m[a][0] + 2.0 * i[a][1] * m[a][1] + i[a][2] * m[a][2];
            }
            *gi = -d;
        }
    }
}

/// Optimal weight of the first of two tracks given their information
/// matrices (inverse covariances); `None` on numerical breakdown.
pub fn ci_weights_two(infos: &[M4; 2], crit: CiCriterion, tol: f64, max_iter: u32) -> Option<f64> {
    let prob = Dense { infos, crit };
    weights_two(&prob, tol, max_iter).map(|r| r.0)
}

/// The two-track optimiser, also returning the covariance at the returned
/// weight (the weight returned is always the last one evaluated).
fn weights_two<P: Problem>(prob: &P, tol: f64, max_iter: u32) -> Option<(f64, Option<P::Cov>)> {
    // h(w) = (derivative, scale, P at w).
    let h = |w: f64| -> Option<(f64, f64, P::Cov)> {
        let (_, p) = prob.eval(&[w, 1.0 - w])?;
        let mut g = [0.0; 2];
        prob.gradient(&p, &mut g);
        Some((g[0] - g[1], g[0].abs() + g[1].abs(), p))
    };
    let (hm, scale, pm) = h(0.5)?;
    if hm.abs() <= TIE_REL * scale {
        return Some((0.5, Some(pm)));
    }
    let (mut lo, mut hi, mut hlo, mut hhi);
    if hm > 0.0 {
        let (h0, _, p0) = h(0.0)?;
        if h0 >= 0.0 {
            return Some((0.0, Some(p0)));
        }
        (lo, hi, hlo, hhi) = (0.0, 0.5, h0, hm);
    } else {
        let (h1, _, p1) = h(1.0)?;
        if h1 <= 0.0 {
            return Some((1.0, Some(p1)));
        }
        (lo, hi, hlo, hhi) = (0.5, 1.0, hm, h1);
    }
    // Illinois regula falsi on h (increasing: f convex).
    let mut side = 0i8;
    let mut w = 0.5 * (lo + hi);
    let mut p_at_w = None;
    for _ in 0..max_iter {
        let mut next = (lo * hhi - hi * hlo) / (hhi - hlo);
        if !next.is_finite() || next <= lo || next >= hi {
            next = 0.5 * (lo + hi);
        }
        let (hn, _, pn) = h(next)?;
        let step = (next - w).abs();
        w = next;
        p_at_w = Some(pn);
        if hn == 0.0 {
            break;
        }
        if hn > 0.0 {
            hi = next;
            hhi = hn;
            if side == -1 {
                hlo *= 0.5;
            }
            side = -1;
        } else {
            lo = next;
            hlo = hn;
            if side == 1 {
                hhi *= 0.5;
            }
            side = 1;
        }
        if step < tol || hi - lo < tol {
            break;
        }
    }
    let w_out = w.clamp(0.0, 1.0);
    // P is known at w_out only if w_out was the last point evaluated.
    Some((w_out, p_at_w.filter(|_| w_out.to_bits() == w.to_bits())))
}

/// Euclidean projection of `v` onto the probability simplex without a
/// sort (Michelot's algorithm): theta starts at (sum v - 1) / n and is
/// recomputed over the entries still above it until none drops out; theta
/// only grows, so it stops after at most n rounds, at the same theta as the
/// sorting method ([`project_simplex`]; `projections_agree`). Usually one
/// or two rounds (weights inside the simplex stay there).
fn project_simplex_fast(v: &[f64], out: &mut [f64], buf: &mut Vec<f64>) {
    if v.len() > 64 {
        return project_simplex(v, out, buf);
    }
    // The common case first: every entry stays above the first theta (the
    // first round of the loop below keeps them all).
    let (sum, min) = v
        .iter()
        .fold((0.0, f64::INFINITY), |(s, m), &x| (s + x, m.min(x)));
    let theta0 = (sum - 1.0) / v.len() as f64;
    if min > theta0 {
        for (o, &x) in out.iter_mut().zip(v) {
            *o = x - theta0;
        }
        return;
    }
    let mut active = if v.len() == 64 {
        u64::MAX
    } else {
        (1u64 << v.len()) - 1
    };
    let mut theta = theta0;
    loop {
        let (mut sum, mut cnt, mut keep) = (0.0, 0u32, 0u64);
        let mut m = active;
        while m != 0 {
            let i = m.trailing_zeros() as usize;
            m &= m - 1;
            if v[i] > theta {
                sum += v[i];
                cnt += 1;
                keep |= 1 << i;
            }
        }
        if keep == active || cnt == 0 {
            break;
        }
        active = keep;
        theta = (sum - 1.0) / cnt as f64;
    }
    for (o, &x) in out.iter_mut().zip(v) {
        *o = (x - theta).max(0.0);
    }
}

/// Euclidean projection of `v` onto the probability simplex (Duchi et al.).
fn project_simplex(v: &[f64], out: &mut [f64], buf: &mut Vec<f64>) {
    buf.clear();
    buf.extend_from_slice(v);
    // Descending by total order; insertion sort for the few weights of a
    // cluster (the sorted sequence is unique, so any sort gives it).
    if buf.len() <= 16 {
        for i in 1..buf.len() {
            let x = buf[i];
            let mut j = i;
            while j > 0 && buf[j - 1].total_cmp(&x) == std::cmp::Ordering::Less {
                buf[j] = buf[j - 1];
                j -= 1;
            }
            buf[j] = x;
        }
    } else {
        buf.sort_unstable_by(|a, b| b.total_cmp(a));
    }
    let mut cum = 0.0;
    let mut theta = 0.0;
    for (j, &u) in buf.iter().enumerate() {
        cum += u;
        let t = (cum - 1.0) / (j + 1) as f64;
        if u - t > 0.0 {
            theta = t;
        }
    }
    for (o, &x) in out.iter_mut().zip(v) {
        *o = (x - theta).max(0.0);
    }
}

/// Reusable buffers of the n-track optimiser.
#[derive(Debug, Default, Clone)]
pub struct SimplexScratch {
    g: Vec<f64>,
    gn: Vec<f64>,
    wn: Vec<f64>,
    trial: Vec<f64>,
    buf: Vec<f64>,
}

impl SimplexScratch {
    /// Room for `n` weights (see `crate::gate::room`).
    fn presize(&mut self, n: usize) {
        for v in [
            &mut self.g,
            &mut self.gn,
            &mut self.wn,
            &mut self.trial,
            &mut self.buf,
        ] {
            room(v, n);
        }
    }
}

/// Optimal CI weights for n tracks (information matrices `infos`) written to
/// `w`; `None` on numerical breakdown.
pub fn ci_weights_simplex(
    infos: &[M4],
    crit: CiCriterion,
    tol: f64,
    max_iter: u32,
    w: &mut Vec<f64>,
    s: &mut SimplexScratch,
) -> Option<()> {
    let prob = Dense { infos, crit };
    weights_simplex(&prob, infos.len(), crit, tol, max_iter, w, s).map(|_| ())
}

/// The n-track optimiser, also returning the covariance at the final
/// weights (`None` for fewer than two tracks).
fn weights_simplex<P: Problem>(
    prob: &P,
    n: usize,
    crit: CiCriterion,
    tol: f64,
    max_iter: u32,
    w: &mut Vec<f64>,
    s: &mut SimplexScratch,
) -> Option<Option<P::Cov>> {
    w.clear();
    w.resize(n, 1.0 / n as f64);
    if n < 2 {
        return Some(None);
    }
    let (mut f, p) = prob.eval(w)?;
    let mut p_cur = p;
    s.g.resize(n, 0.0);
    s.gn.resize(n, 0.0);
    prob.gradient(&p, &mut s.g);
    let spread = |g: &[f64]| {
        let (lo, hi) = g
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        (hi - lo, g.iter().fold(0.0f64, |m, v| m.max(v.abs())))
    };
    let (sp, mag) = spread(&s.g);
    if sp <= TIE_REL * mag {
        return Some(Some(p_cur));
    }
    let mut t = 0.5 / (n as f64 * sp);
    s.wn.resize(n, 0.0);
    s.trial.resize(n, 0.0);
    for _ in 0..max_iter {
        let mut accepted = None;
        for _ in 0..60 {
            for i in 0..n {
                s.trial[i] = w[i] - t * s.g[i];
            }
            prob.project(&s.trial, &mut s.wn, &mut s.buf);
            let mut gd = 0.0;
            let mut dmax = 0.0f64;
            for i in 0..n {
                let d = s.wn[i] - w[i];
                gd += s.g[i] * d;
                dmax = dmax.max(d.abs());
            }
            if dmax < tol {
                return Some(Some(p_cur));
            }
            if let Some((fnew, pnew)) = prob.eval(&s.wn)
                && fnew <= f + 1e-4 * gd
            {
                accepted = Some((fnew, pnew, dmax));
                break;
            }
            t *= 0.5;
        }
        let (fnew, pnew, dmax) = accepted?;
        prob.gradient(&pnew, &mut s.gn);
        let (mut ss, mut sy) = (0.0, 0.0);
        for i in 0..n {
            let si = s.wn[i] - w[i];
            ss += si * si;
            sy += si * (s.gn[i] - s.g[i]);
        }
        t = if sy > 0.0 { ss / sy } else { t * 2.0 };
        if !t.is_finite() || t <= 0.0 {
            t = 0.5 / (n as f64 * sp);
        }
        std::mem::swap(w, &mut s.wn);
        std::mem::swap(&mut s.g, &mut s.gn);
        p_cur = pnew;
        let rel = (f - fnew).abs() / f.abs().max(f64::MIN_POSITIVE);
        f = fnew;
        if dmax < tol || (crit != CiCriterion::Determinant && rel < tol) {
            break;
        }
    }
    Some(Some(p_cur))
}

/// The CI combination for given weights: P = (sum w_i P_i^-1)^-1,
/// x = P sum w_i P_i^-1 x_i.
pub fn ci_combine(tracks: &[FuseInput], w: &[f64]) -> Option<(V4, M4)> {
    let mut info = ZERO;
    let mut info_x = [0.0; 4];
    for (t, &wi) in tracks.iter().zip(w) {
        if wi == 0.0 {
            continue;
        }
        let inv = linalg::spd_inverse(&t.cov)?;
        linalg::axpy(&mut info, wi, &inv);
        let ix = linalg::mul_v(&inv, &t.state);
        for k in 0..4 {
            info_x[k] += wi * ix[k];
        }
    }
    let p = linalg::spd_inverse(&linalg::symmetrise(&info))?;
    Some((linalg::mul_v(&p, &info_x), p))
}

/// The tracks of one cluster as CI reads them: a slice, or members of the
/// stage's track list (same values, same order, so the same results).
trait Tracks {
    fn len(&self) -> usize;
    fn get(&self, i: usize) -> &FuseInput;
    fn iter(&self) -> impl Iterator<Item = &FuseInput> {
        (0..self.len()).map(|i| self.get(i))
    }
}

impl Tracks for [FuseInput] {
    #[inline]
    fn len(&self) -> usize {
        <[FuseInput]>::len(self)
    }
    #[inline]
    fn get(&self, i: usize) -> &FuseInput {
        &self[i]
    }
}

/// `all[members[i]]`.
struct Members<'a> {
    all: &'a [FuseInput],
    members: &'a [u32],
}

impl Tracks for Members<'_> {
    #[inline]
    fn len(&self) -> usize {
        self.members.len()
    }
    #[inline]
    fn get(&self, i: usize) -> &FuseInput {
        &self.all[self.members[i] as usize]
    }
}

/// Covariance intersection (registry names `ci`, `ci-full-trace`, `ci-det`).
///
/// Clusters whose covariances are all axis-separable (every track of the
/// per-axis Kalman filter, docs/model.md §3) take the separable form of the same
/// problem (two 2x2 blocks instead of a 4x4); others the dense form.
#[derive(Debug, Clone)]
pub struct Ci {
    crit: CiCriterion,
    tol: f64,
    max_iter: u32,
    infos: Vec<M4>,
    info_x: Vec<V4>,
    sep: Vec<[Sym2; 2]>,
    w: Vec<f64>,
    scratch: SimplexScratch,
    dense_only: bool,
    /// Calls answered by the face check, and by the optimiser.
    face_calls: u64,
    optimiser_calls: u64,
}

impl Ci {
    /// CI with the given criterion, weight tolerance and iteration limit.
    pub fn new(crit: CiCriterion, tol: f64, max_iter: u32) -> Ci {
        Ci {
            crit,
            tol,
            max_iter,
            infos: Vec::new(),
            info_x: Vec::new(),
            sep: Vec::new(),
            w: Vec::new(),
            scratch: SimplexScratch::default(),
            dense_only: false,
            face_calls: 0,
            optimiser_calls: 0,
        }
    }

    /// CI that never takes the separable form (for tests comparing the two).
    #[doc(hidden)]
    pub fn new_dense(crit: CiCriterion, tol: f64, max_iter: u32) -> Ci {
        Ci {
            dense_only: true,
            ..Ci::new(crit, tol, max_iter)
        }
    }

    /// The weights of the last [`Fuser::fuse`] call.
    pub fn last_weights(&self) -> &[f64] {
        &self.w
    }

    /// Fuses with the n-track optimiser even for two tracks (for the
    /// equivalence test and comparisons).
    pub fn fuse_general(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        if self.prepare(tracks)? {
            let prob = Separable {
                infos: &self.sep,
                crit: self.crit,
            };
            let p = weights_simplex(
                &prob,
                tracks.len(),
                self.crit,
                self.tol,
                self.max_iter,
                &mut self.w,
                &mut self.scratch,
            )?;
            return self.finish_separable(p);
        }
        ci_weights_simplex(
            &self.infos,
            self.crit,
            self.tol,
            self.max_iter,
            &mut self.w,
            &mut self.scratch,
        )?;
        self.combine()
    }

    /// The optimum when it lies on the face of the best track: let k be the
    /// track with the smallest criterion value f(P_k) and K the tracks whose
    /// covariance equals P_k. Every weight vector supported on K gives
    /// P = P_k; if moving weight from K to any other track increases f to
    /// first order (d f / d w_i > d f / d w_k, by a relative margin
    /// `FACE_REL` far above round-off), that face is optimal (f is convex,
    /// so the first-order condition is sufficient) and the face holds every
    /// optimum. Its point nearest to equal weights (the tie rule) is equal
    /// weights on K, where x = P sum_K (1/|K|) P_k^-1 x_i is the plain mean
    /// of K's states. Exact in P (the input covariance itself) and in the
    /// weights, where the iterative optimiser approaches them to its
    /// tolerance; one gradient instead of several iterations. In practice
    /// the common case: CI on covariances of similar shape keeps the best
    /// of them. `None` (use the optimiser) otherwise, and for `ci-det`.
    fn face_optimum<T: Tracks + ?Sized>(
        &mut self,
        tracks: &T,
        separable: bool,
    ) -> Option<(V4, M4)> {
        let value = |c: &M4| match self.crit {
            CiCriterion::TracePosition => Some(c[0] + c[5]),
            CiCriterion::TraceFull => Some(c[0] + c[5] + c[10] + c[15]),
            CiCriterion::Determinant => None,
        };
        let n = tracks.len();
        if n < 2 {
            return None;
        }
        let mut k = 0;
        let mut fk = value(&tracks.get(0).cov)?;
        for (i, t) in tracks.iter().enumerate().skip(1) {
            let fi = value(&t.cov)?;
            if fi < fk {
                (k, fk) = (i, fi);
            }
        }
        let ck = tracks.get(k).cov;
        let g = &mut self.scratch.g;
        g.clear();
        g.resize(n, 0.0);
        if separable {
            Separable {
                infos: &self.sep,
                crit: self.crit,
            }
            .gradient(&split_axes(&ck), g);
        } else {
            Dense {
                infos: &self.infos,
                crit: self.crit,
            }
            .gradient(&ck, g);
        }
        let gk = g[k];
        let margin = FACE_REL * gk.abs();
        if !(gk.is_finite() && margin > 0.0) {
            return None;
        }
        let mut on_face = 0u32;
        let mut sum = [0.0; 4];
        for (t, &gi) in tracks.iter().zip(g.iter()) {
            if t.cov == ck {
                on_face += 1;
                for (s, x) in sum.iter_mut().zip(&t.state) {
                    *s += x;
                }
            } else if (gi - gk).partial_cmp(&margin) != Some(std::cmp::Ordering::Greater) {
                // Not clearly worse (or NaN): the optimiser decides.
                return None;
            }
        }
        let m = on_face as f64;
        self.w.clear();
        self.w.extend(
            tracks
                .iter()
                .map(|t| if t.cov == ck { 1.0 / m } else { 0.0 }),
        );
        Some((sum.map(|s| s / m), ck))
    }

    /// Information matrices and vectors of the tracks; `Some(true)` when
    /// the separable form applies (then only `sep` and `info_x` are
    /// filled; `info_x` in state order either way).
    fn prepare<T: Tracks + ?Sized>(&mut self, tracks: &T) -> Option<bool> {
        self.infos.clear();
        self.info_x.clear();
        self.sep.clear();
        // Room for this cluster and a twice larger one (a larger cluster
        // than every one before is what made these grow in a stage loop).
        let n = tracks.iter().count();
        room(&mut self.infos, n);
        room(&mut self.info_x, n);
        room(&mut self.sep, n);
        room(&mut self.w, n);
        self.scratch.presize(n);
        if !self.dense_only && tracks.iter().all(|t| axis_separable(&t.cov)) {
            for t in tracks.iter() {
                let [cx, cy] = split_axes(&t.cov);
                let (ix, _) = inv2(cx)?;
                let (iy, _) = inv2(cy)?;
                let [x, y, vx, vy] = t.state;
                self.info_x.push([
                    ix[0] * x + ix[1] * vx,
                    iy[0] * y + iy[1] * vy,
                    ix[1] * x + ix[2] * vx,
                    iy[1] * y + iy[2] * vy,
                ]);
                self.sep.push([ix, iy]);
            }
            return Some(true);
        }
        for t in tracks.iter() {
            let inv = linalg::spd_inverse(&t.cov)?;
            self.info_x.push(linalg::mul_v(&inv, &t.state));
            self.infos.push(inv);
        }
        Some(false)
    }

    /// sum_i w_i P_i^-1 x_i, accumulated as in [`Ci::combine`].
    fn info_x_sum(&self) -> V4 {
        let mut ix = [0.0; 4];
        for (x, &w) in self.info_x.iter().zip(&self.w) {
            if w == 0.0 {
                continue;
            }
            for k in 0..4 {
                ix[k] += w * x[k];
            }
        }
        ix
    }

    fn combine(&self) -> Option<(V4, M4)> {
        let mut info = ZERO;
        let mut ix = [0.0; 4];
        for ((i, x), &w) in self.infos.iter().zip(&self.info_x).zip(&self.w) {
            if w == 0.0 {
                continue;
            }
            linalg::axpy(&mut info, w, i);
            for k in 0..4 {
                ix[k] += w * x[k];
            }
        }
        let p = linalg::spd_inverse(&linalg::symmetrise(&info))?;
        Some((linalg::mul_v(&p, &ix), p))
    }

    /// The fused state and 4x4 covariance of the separable form at the
    /// final weights (`p`: the optimiser's last evaluation, if at them).
    fn finish_separable(&self, p: Option<[Sym2; 2]>) -> Option<(V4, M4)> {
        let p = match p {
            Some(p) => p,
            None => {
                let prob = Separable {
                    infos: &self.sep,
                    crit: self.crit,
                };
                prob.eval(&self.w)?.1
            }
        };
        let ix = self.info_x_sum();
        let [px, py] = p;
        let x = [
            px[0] * ix[0] + px[1] * ix[2],
            py[0] * ix[1] + py[1] * ix[3],
            px[1] * ix[0] + px[2] * ix[2],
            py[1] * ix[1] + py[2] * ix[3],
        ];
        Some((x, join_axes(&p)))
    }
}

impl Fuser for Ci {
    fn name(&self) -> &'static str {
        match self.crit {
            CiCriterion::TracePosition => "ci",
            CiCriterion::TraceFull => "ci-full-trace",
            CiCriterion::Determinant => "ci-det",
        }
    }

    fn paths(&self) -> (u64, u64) {
        (self.face_calls, self.optimiser_calls)
    }

    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        self.fuse_tracks(tracks)
    }

    fn fuse_members(&mut self, all: &[FuseInput], members: &[u32]) -> Option<(V4, M4)> {
        self.fuse_tracks(&Members { all, members })
    }
}

impl Ci {
    /// [`Ci::face_optimum`] when every track has the same covariance (the
    /// usual cluster of one vehicle's own sensors: sensors at one mount see
    /// an object from the same distance every tick, so their filters'
    /// covariances agree bit for bit, docs/model.md §2-§3): the same decisions
    /// and the same numbers as the general path, which would compute the
    /// same information matrix and the same gradient entry for every track.
    /// `Some(answer)` when decided, `None` to take the general path.
    fn uniform_optimum<T: Tracks + ?Sized>(&mut self, tracks: &T) -> Option<Option<(V4, M4)>> {
        let n = tracks.len();
        if n < 2 || self.crit == CiCriterion::Determinant {
            return None;
        }
        let ck_ref = &tracks.get(0).cov;
        // Equal bit for bit (the usual case, one cheap comparison; the same
        // entry, as the copies of one list are, needs none) implies equal as
        // numbers unless NaN; otherwise the numeric comparison decides
        // (-0.0 == 0.0). A NaN covariance gets a non-finite gradient below
        // and takes the general path, as before.
        let same = |c: &M4| {
            std::ptr::eq(c, ck_ref)
                || bytemuck::bytes_of(c) == bytemuck::bytes_of(ck_ref)
                || *c == *ck_ref
        };
        if !tracks.iter().skip(1).all(|t| same(&t.cov)) {
            return None;
        }
        let ck = *ck_ref;
        // k = 0: every criterion value is the same, the first is kept.
        let gk = if !self.dense_only && axis_separable(&ck) {
            let [cx, cy] = split_axes(&ck);
            // prepare() fails on the first track, before the face check
            let Some((ix, _)) = inv2(cx) else {
                return Some(None);
            };
            let Some((iy, _)) = inv2(cy) else {
                return Some(None);
            };
            let mut g = [0.0];
            Separable {
                infos: &[[ix, iy]],
                crit: self.crit,
            }
            .gradient(&[cx, cy], &mut g);
            g[0]
        } else {
            let Some(inv) = linalg::spd_inverse(&ck) else {
                return Some(None);
            };
            let mut g = [0.0];
            Dense {
                infos: &[inv],
                crit: self.crit,
            }
            .gradient(&ck, &mut g);
            g[0]
        };
        let margin = FACE_REL * gk.abs();
        if !(gk.is_finite() && margin > 0.0) {
            return None;
        }
        let mut sum = [0.0; 4];
        for t in tracks.iter() {
            for (s, x) in sum.iter_mut().zip(&t.state) {
                *s += x;
            }
        }
        let m = n as f64;
        self.w.clear();
        self.w.resize(n, 1.0 / m);
        self.face_calls += 1;
        Some(Some((sum.map(|s| s / m), ck)))
    }

    fn fuse_tracks<T: Tracks + ?Sized>(&mut self, tracks: &T) -> Option<(V4, M4)> {
        if let Some(r) = self.uniform_optimum(tracks) {
            return r;
        }
        let (n, crit, tol, max_iter) = (tracks.len(), self.crit, self.tol, self.max_iter);
        let separable = self.prepare(tracks)?;
        if let Some(r) = self.face_optimum(tracks, separable) {
            self.face_calls += 1;
            return Some(r);
        }
        self.optimiser_calls += 1;
        if separable {
            let prob = Separable {
                infos: &self.sep,
                crit,
            };
            let p = solve(
                &prob,
                n,
                crit,
                tol,
                max_iter,
                &mut self.w,
                &mut self.scratch,
            )?;
            return self.finish_separable(p);
        }
        let prob = Dense {
            infos: &self.infos,
            crit,
        };
        let p = solve(
            &prob,
            n,
            crit,
            tol,
            max_iter,
            &mut self.w,
            &mut self.scratch,
        )?;
        match p {
            // P at the final weights is the optimiser's last evaluation:
            // the same sum and inverse as `combine` computes, bit for bit.
            Some(p) => Some((linalg::mul_v(&p, &self.info_x_sum()), p)),
            None => self.combine(),
        }
    }
}

/// The weights of `n` tracks of `prob` into `w`: two tracks by the root
/// search, more by the simplex optimiser; also the covariance at them when
/// the optimiser's last evaluation was there.
fn solve<P: Problem>(
    prob: &P,
    n: usize,
    crit: CiCriterion,
    tol: f64,
    max_iter: u32,
    w: &mut Vec<f64>,
    scratch: &mut SimplexScratch,
) -> Option<Option<P::Cov>> {
    if n == 2 {
        let (w0, p) = weights_two(prob, tol, max_iter)?;
        w.clear();
        w.extend([w0, 1.0 - w0]);
        Some(p)
    } else {
        weights_simplex(prob, n, crit, tol, max_iter, w, scratch)
    }
}

#[cfg(any(test, feature = "testing"))]
pub mod reference;
#[cfg(test)]
mod tests;
