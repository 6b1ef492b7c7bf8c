//! Plain covariance intersection, the oracle of the equivalence tests and
//! the benchmark baseline (the crate's tests and the `testing` feature
//! only): the dense 4x4 form for every cluster, the information sum
//! accumulated in full and symmetrised, the sorting projection onto the
//! simplex, no face check, and the fused estimate recombined from the
//! final weights. Same optimisers as [`Ci`](super::Ci), so the same
//! optimum to their tolerance.

use super::{CiCriterion, Dense, Problem, SimplexScratch, criterion, project_simplex, room, solve};
use crate::fuser::{FuseInput, Fuser};
use crate::linalg::{self, M4, V4, ZERO};

/// The criterion at `w` from the full information sum, symmetrised.
fn eval_plain(infos: &[M4], w: &[f64], crit: CiCriterion) -> Option<(f64, M4)> {
    let mut info = ZERO;
    for (i, &wi) in infos.iter().zip(w) {
        if wi != 0.0 {
            linalg::axpy(&mut info, wi, i);
        }
    }
    criterion(&linalg::symmetrise(&info), crit)
}

/// The dense problem on the plain evaluation and projection.
struct Plain<'a> {
    infos: &'a [M4],
    crit: CiCriterion,
}

impl Problem for Plain<'_> {
    type Cov = M4;
    fn eval(&self, w: &[f64]) -> Option<(f64, M4)> {
        eval_plain(self.infos, w, self.crit)
    }
    fn gradient(&self, p: &M4, g: &mut [f64]) {
        Dense {
            infos: self.infos,
            crit: self.crit,
        }
        .gradient(p, g);
    }
    fn project(&self, v: &[f64], out: &mut [f64], buf: &mut Vec<f64>) {
        project_simplex(v, out, buf);
    }
}

/// Plain CI (registry names of the CI family; not registered itself).
#[derive(Debug, Clone)]
pub struct CiReference {
    crit: CiCriterion,
    tol: f64,
    max_iter: u32,
    infos: Vec<M4>,
    info_x: Vec<V4>,
    w: Vec<f64>,
    scratch: SimplexScratch,
}

impl CiReference {
    /// Plain CI with the given criterion, weight tolerance and iteration
    /// limit.
    pub fn new(crit: CiCriterion, tol: f64, max_iter: u32) -> CiReference {
        CiReference {
            crit,
            tol,
            max_iter,
            infos: Vec::new(),
            info_x: Vec::new(),
            w: Vec::new(),
            scratch: SimplexScratch::default(),
        }
    }
}

impl Fuser for CiReference {
    fn name(&self) -> &'static str {
        match self.crit {
            CiCriterion::TracePosition => "ci",
            CiCriterion::TraceFull => "ci-full-trace",
            CiCriterion::Determinant => "ci-det",
        }
    }

    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        let n = tracks.len();
        room(&mut self.w, n);
        self.scratch.presize(n);
        self.infos.clear();
        self.info_x.clear();
        for t in tracks {
            let inv = linalg::spd_inverse(&t.cov)?;
            self.info_x.push(linalg::mul_v(&inv, &t.state));
            self.infos.push(inv);
        }
        let prob = Plain {
            infos: &self.infos,
            crit: self.crit,
        };
        solve(
            &prob,
            n,
            self.crit,
            self.tol,
            self.max_iter,
            &mut self.w,
            &mut self.scratch,
        )?;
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
}
