//! GNSS-aware fusion, "split CI" (docs/fusion.md, "Split CI"): covariance
//! intersection within each reference position, split covariance
//! intersection across reference positions with the GNSS error treated as
//! independent between fixes.
//!
//! A track placed with the fix g_r carries, besides its own (filter and
//! fusion) error of unknown correlation with the other tracks', the fix's
//! GNSS error: common to every track placed with that fix, independent
//! between fixes (docs/model.md §4.2: drawn per vehicle), of variance sigma^2
//! per axis, and not part of the track's covariance (docs/model.md §5.1:
//! covariances carried over unchanged). So:
//! 1. the tracks of one reference position are fused by CI (their GNSS
//!    error is common, CI's weights are unaffected by it): x_k, P_k;
//! 2. across the K reference positions, split CI (Julier and Uhlmann's
//!    split form with a correlated part P_k and an independent part
//!    sigma^2 I on the position block): P_k' = P_k / w_k + sigma^2 I_pos,
//!    with w_k = (1 / tr_pos(P_k)) / sum_j (1 / tr_pos(P_j)) (the fast-CI
//!    weights), combined by summing information:
//!    P = (sum_k P_k'^-1)^-1, x = P sum_k P_k'^-1 x_k.
//!
//! Without GNSS error (sigma = 0) or with one reference position it is
//! plain CI over the whole cluster.

use super::{Ci, FuseInput, Fuser};
use crate::linalg::{self, M4, V4};

/// Split CI over reference positions around an inner CI.
#[derive(Debug)]
pub struct SplitCi {
    inner: Ci,
    refs: Vec<u32>,
    gnss_var: f64,
    /// Scratch: distinct references of a cluster, and the members of one.
    keys: Vec<u32>,
    group: Vec<u32>,
    parts: Vec<(V4, M4)>,
}

impl SplitCi {
    /// Split CI with `inner` as the within-reference CI.
    pub fn new(inner: Ci) -> SplitCi {
        SplitCi {
            inner,
            refs: Vec::new(),
            gnss_var: 0.0,
            keys: Vec::new(),
            group: Vec::new(),
            parts: Vec::new(),
        }
    }
}

impl Fuser for SplitCi {
    fn name(&self) -> &'static str {
        "split-ci"
    }

    fn paths(&self) -> (u64, u64) {
        self.inner.paths()
    }

    fn uses_references(&self) -> bool {
        true
    }

    fn set_references(&mut self, refs: &[u32], gnss_var: f64) {
        self.refs.clear();
        self.refs.extend_from_slice(refs);
        self.gnss_var = gnss_var;
    }

    /// Without references (a direct call): every track its own reference.
    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        let members: Vec<u32> = (0..tracks.len() as u32).collect();
        let saved = std::mem::replace(&mut self.refs, members.clone());
        let r = self.fuse_members(tracks, &members);
        self.refs = saved;
        r
    }

    fn fuse_members(&mut self, all: &[FuseInput], members: &[u32]) -> Option<(V4, M4)> {
        let var = self.gnss_var;
        let refs = &self.refs;
        let ref_of = |i: u32| refs.get(i as usize).copied();
        self.keys.clear();
        for &i in members {
            let r = ref_of(i)?;
            if !self.keys.contains(&r) {
                self.keys.push(r);
            }
        }
        if var.is_nan() || var <= 0.0 || self.keys.len() < 2 {
            return self.inner.fuse_members(all, members);
        }
        // Per reference position: CI of its tracks (a single track as is).
        let mut parts = std::mem::take(&mut self.parts);
        parts.clear();
        let mut total = 0.0;
        for k in 0..self.keys.len() {
            let key = self.keys[k];
            self.group.clear();
            self.group
                .extend(members.iter().copied().filter(|&i| ref_of(i) == Some(key)));
            let part = if self.group.len() == 1 {
                let t = &all[self.group[0] as usize];
                Some((t.state, t.cov))
            } else {
                let group = std::mem::take(&mut self.group);
                let r = self.inner.fuse_members(all, &group);
                self.group = group;
                r
            };
            let Some(part) = part else {
                self.parts = parts;
                return None;
            };
            total += 1.0 / linalg::trace_pos(&part.1);
            parts.push(part);
        }
        let fused = split_combine(&parts, total, var);
        self.parts = parts;
        fused
    }
}

/// Split CI across the per-reference parts (x_k, P_k): w_k = (1 /
/// tr_pos(P_k)) / `total`, P_k' = P_k / w_k + `var` on the position
/// diagonal, information summed.
fn split_combine(parts: &[(V4, M4)], total: f64, var: f64) -> Option<(V4, M4)> {
    if !(total.is_finite() && total > 0.0) {
        return None;
    }
    if parts.iter().all(|(_, p)| linalg::axis_separable(p)) {
        split_combine_separable(parts, total, var)
    } else {
        split_combine_dense(parts, total, var)
    }
}

/// [`split_combine`] on the 4x4 forms.
fn split_combine_dense(parts: &[(V4, M4)], total: f64, var: f64) -> Option<(V4, M4)> {
    let mut info = [0.0; 16];
    let mut info_x = [0.0; 4];
    for (x, p) in parts {
        let w = (1.0 / linalg::trace_pos(p)) / total;
        let mut pk = [0.0; 16];
        for (o, v) in pk.iter_mut().zip(p) {
            *o = v / w;
        }
        pk[0] += var;
        pk[5] += var;
        let yk = linalg::spd_inverse(&pk)?;
        linalg::axpy(&mut info, 1.0, &yk);
        let yx = linalg::mul_v(&yk, x);
        for (a, b) in info_x.iter_mut().zip(yx) {
            *a += b;
        }
    }
    let p = linalg::symmetrise(&linalg::spd_inverse(&info)?);
    let x = linalg::mul_v(&p, &info_x);
    Some((x, p))
}

/// [`split_combine`] when every part is axis-separable: the information
/// sum is block-diagonal by axis, so the same sums on the two 2x2 blocks
/// (x, vx) and (y, vy).
fn split_combine_separable(parts: &[(V4, M4)], total: f64, var: f64) -> Option<(V4, M4)> {
    let mut x = [0.0; 4];
    let mut p = [0.0; 16];
    // (position index, velocity index) per axis, into the state
    for (ip, iv) in [(0usize, 2usize), (1, 3)] {
        let (kpp, kpv, kvv) = (ip * 5, ip * 4 + iv, iv * 5);
        let (mut ya, mut yb, mut yc, mut yu, mut yv) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (xs, pk) in parts {
            let w = (1.0 / linalg::trace_pos(pk)) / total;
            let (a, b, c) = (pk[kpp] / w + var, pk[kpv] / w, pk[kvv] / w);
            let det = a * c - b * b;
            if !(det > 0.0 && det.is_finite()) {
                return None;
            }
            let (ia, ib, ic) = (c / det, -b / det, a / det);
            ya += ia;
            yb += ib;
            yc += ic;
            yu += ia * xs[ip] + ib * xs[iv];
            yv += ib * xs[ip] + ic * xs[iv];
        }
        let det = ya * yc - yb * yb;
        if !(det > 0.0 && det.is_finite()) {
            return None;
        }
        let (pa, pb, pc) = (yc / det, -yb / det, ya / det);
        x[ip] = pa * yu + pb * yv;
        x[iv] = pb * yu + pc * yv;
        p[kpp] = pa;
        p[kpv] = pb;
        p[iv * 4 + ip] = pb;
        p[kvv] = pc;
    }
    Some((x, p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fuser::CiCriterion;

    fn split() -> SplitCi {
        SplitCi::new(Ci::new(CiCriterion::TracePosition, 1e-9, 100))
    }

    fn track(x: [f64; 4], d: [f64; 4]) -> FuseInput {
        FuseInput {
            state: x,
            cov: linalg::diag(d),
        }
    }

    /// Two reference positions, one track each, against a hand computation.
    /// P1 = diag(1, 1, 0.1, 0.1), P2 = diag(4, 4, 0.4, 0.4), sigma^2 = 4:
    /// tr_pos 2 and 8, w = (1/2, 1/8) / (5/8) = (0.8, 0.2);
    /// P1' = diag(1.25 + 4, 1.25 + 4, 0.125, 0.125),
    /// P2' = diag(20 + 4, 20 + 4, 2, 2);
    /// P_xx = 1 / (1/5.25 + 1/24) = 126 / 29.25 = 4.307692...,
    /// x = P_xx (0 / 5.25 + 3 / 24) = 0.538461...,
    /// P_vv = 1 / (8 + 0.5) = 0.117647..., vx = P_vv (8 * 25 + 0.5 * 26).
    #[test]
    fn two_references_hand_case() {
        let all = [
            track([0.0, 1.0, 25.0, 0.0], [1.0, 1.0, 0.1, 0.1]),
            track([3.0, 1.0, 26.0, 0.0], [4.0, 4.0, 0.4, 0.4]),
        ];
        let mut f = split();
        f.set_references(&[7, 9], 4.0);
        let (x, p) = f.fuse_members(&all, &[0, 1]).unwrap();
        let pxx = 1.0 / (1.0 / 5.25 + 1.0 / 24.0);
        let pvv = 1.0 / (8.0 + 0.5);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12 * b.abs().max(1.0);
        assert!(close(p[0], pxx) && close(p[5], pxx), "{p:?}");
        assert!(close(p[10], pvv) && close(p[15], pvv), "{p:?}");
        assert!(close(x[0], pxx * 3.0 / 24.0), "{x:?}");
        assert!(close(x[1], 1.0), "{x:?}");
        assert!(close(x[2], pvv * (8.0 * 25.0 + 0.5 * 26.0)), "{x:?}");
        assert!(p[1].abs() < 1e-15 && p[2].abs() < 1e-15);
        // Same references, or no GNSS error: plain CI (min trace: the
        // tighter track, whose covariance is a multiple of the other's).
        let mut ci = Ci::new(CiCriterion::TracePosition, 1e-9, 100);
        let plain = ci.fuse_members(&all, &[0, 1]).unwrap();
        for (refs, var) in [([7, 7], 4.0), ([7, 9], 0.0)] {
            f.set_references(&refs, var);
            assert_eq!(f.fuse_members(&all, &[0, 1]).unwrap(), plain);
        }
    }

    /// The 2x2 path equals the 4x4 path on separable parts.
    #[test]
    fn separable_path_equals_dense_path() {
        let mut p1 = linalg::diag([1.0, 2.0, 0.1, 0.2]);
        p1[2] = 0.05;
        p1[8] = 0.05;
        let mut p2 = linalg::diag([4.0, 3.0, 0.4, 0.3]);
        p2[7] = -0.1;
        p2[13] = -0.1;
        let parts = [([0.0, 1.0, 25.0, 0.1], p1), ([3.0, 1.5, 26.0, 0.0], p2)];
        let total = 1.0 / linalg::trace_pos(&p1) + 1.0 / linalg::trace_pos(&p2);
        let (xa, pa) = split_combine_separable(&parts, total, 4.0).unwrap();
        let (xb, pb) = split_combine_dense(&parts, total, 4.0).unwrap();
        for (a, b) in xa.iter().zip(xb).chain(pa.iter().zip(pb)) {
            assert!((a - b).abs() < 1e-12 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    /// Three tracks on two references: the two of one reference are fused
    /// by CI first (identical covariances: their plain average), then split
    /// CI with the third, as the two-track hand case.
    #[test]
    fn ci_within_a_reference_first() {
        let all = [
            track([-1.0, 1.0, 24.0, 0.0], [1.0, 1.0, 0.1, 0.1]),
            track([3.0, 1.0, 26.0, 0.0], [4.0, 4.0, 0.4, 0.4]),
            track([1.0, 1.0, 26.0, 0.0], [1.0, 1.0, 0.1, 0.1]),
        ];
        let mut f = split();
        f.set_references(&[7, 9, 7], 4.0);
        let (x, _) = f.fuse_members(&all, &[0, 1, 2]).unwrap();
        let pairwise = [track([0.0, 1.0, 25.0, 0.0], [1.0, 1.0, 0.1, 0.1]), all[1]];
        f.set_references(&[7, 9], 4.0);
        let (y, _) = f.fuse_members(&pairwise, &[0, 1]).unwrap();
        for (a, b) in x.iter().zip(y) {
            assert!((a - b).abs() < 1e-9, "{x:?} vs {y:?}");
        }
    }
}
