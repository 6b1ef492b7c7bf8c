//! Fast covariance intersection (docs/model.md §5.3): CI with weights from the
//! inverse traces of the position blocks, w_i = (1/tr P_i) / sum_j (1/tr P_j),
//! no optimisation. The position block is used, the same criterion as `ci`.

use super::{FuseInput, Fuser, ci::ci_combine};
use crate::linalg::{self, M4, V4};

/// Registry name `fast-ci`.
#[derive(Debug, Clone, Default)]
pub struct FastCi {
    w: Vec<f64>,
}

impl Fuser for FastCi {
    fn name(&self) -> &'static str {
        "fast-ci"
    }

    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        self.w.clear();
        self.w
            .extend(tracks.iter().map(|t| 1.0 / linalg::trace_pos(&t.cov)));
        let s: f64 = self.w.iter().sum();
        if !(s.is_finite() && s > 0.0) {
            return None;
        }
        self.w.iter_mut().for_each(|w| *w /= s);
        ci_combine(tracks, &self.w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::diag;

    #[test]
    fn inverse_trace_weights() {
        // tr_pos = 2 and 6: weights 3/4, 1/4; P = (0.75/1 + 0.25/3)^-1 per axis.
        let a = FuseInput {
            state: [0.0; 4],
            cov: diag([1.0, 1.0, 1.0, 1.0]),
        };
        let b = FuseInput {
            state: [4.0, 0.0, 0.0, 0.0],
            cov: diag([3.0, 3.0, 3.0, 3.0]),
        };
        let (x, p) = FastCi::default().fuse(&[a, b]).unwrap();
        let var = 1.0 / (0.75 + 0.25 / 3.0);
        assert!((p[0] - var).abs() < 1e-12);
        assert!((x[0] - var * (0.25 / 3.0) * 4.0).abs() < 1e-12);
    }
}
