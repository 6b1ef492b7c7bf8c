//! Weighted average in information form (docs/model.md §5.3's naive
//! independent-information fusion): P = (sum P_i^-1)^-1, x = P sum P_i^-1 x_i.

use super::{FuseInput, Fuser};
use crate::linalg::{self, M4, V4, ZERO};

/// Registry name `weighted-average`.
#[derive(Debug, Clone, Copy, Default)]
pub struct WeightedAverage;

impl Fuser for WeightedAverage {
    fn name(&self) -> &'static str {
        "weighted-average"
    }

    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)> {
        let mut info = ZERO;
        let mut info_x = [0.0; 4];
        for t in tracks {
            let inv = linalg::spd_inverse(&t.cov)?;
            linalg::axpy(&mut info, 1.0, &inv);
            let ix = linalg::mul_v(&inv, &t.state);
            for k in 0..4 {
                info_x[k] += ix[k];
            }
        }
        let p = linalg::spd_inverse(&linalg::symmetrise(&info))?;
        Some((linalg::mul_v(&p, &info_x), p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::diag;

    #[test]
    fn diagonal_case_is_inverse_variance_mean() {
        let a = FuseInput {
            state: [0.0, 10.0, 1.0, 2.0],
            cov: diag([1.0, 4.0, 2.0, 1.0]),
        };
        let b = FuseInput {
            state: [3.0, 13.0, 4.0, 5.0],
            cov: diag([2.0, 4.0, 1.0, 3.0]),
        };
        let (x, p) = WeightedAverage.fuse(&[a, b]).unwrap();
        for k in 0..4 {
            let (va, vb) = (a.cov[k * 5], b.cov[k * 5]);
            let var = 1.0 / (1.0 / va + 1.0 / vb);
            assert!((p[k * 5] - var).abs() < 1e-12);
            let mean = var * (a.state[k] / va + b.state[k] / vb);
            assert!((x[k] - mean).abs() < 1e-12);
        }
    }

    #[test]
    fn equals_information_form_with_correlations() {
        // Full covariances: compare with the information form computed by
        // nalgebra's general inverse.
        let c1 = [
            2.0, 0.3, 0.1, 0.0, 0.3, 1.5, 0.0, 0.2, 0.1, 0.0, 0.8, 0.05, 0.0, 0.2, 0.05, 0.6,
        ];
        let c2 = [
            1.0, -0.2, 0.0, 0.1, -0.2, 3.0, 0.1, 0.0, 0.0, 0.1, 0.5, 0.0, 0.1, 0.0, 0.0, 0.9,
        ];
        let x1 = [1.0, 2.0, 3.0, 4.0];
        let x2 = [1.5, 1.0, 2.5, 4.5];
        let (x, p) = WeightedAverage
            .fuse(&[
                FuseInput { state: x1, cov: c1 },
                FuseInput { state: x2, cov: c2 },
            ])
            .unwrap();
        let m1 = nalgebra::Matrix4::from_row_slice(&c1)
            .try_inverse()
            .unwrap();
        let m2 = nalgebra::Matrix4::from_row_slice(&c2)
            .try_inverse()
            .unwrap();
        let pf = (m1 + m2).try_inverse().unwrap();
        let xf = pf
            * (m1 * nalgebra::Vector4::from_row_slice(&x1)
                + m2 * nalgebra::Vector4::from_row_slice(&x2));
        for r in 0..4 {
            assert!((x[r] - xf[r]).abs() < 1e-10);
            for c in 0..4 {
                assert!((p[r * 4 + c] - pf[(r, c)]).abs() < 1e-10);
            }
        }
    }
}
