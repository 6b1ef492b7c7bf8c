//! The straightforward 4x4 filter (nalgebra, Joseph form), kept as the
//! reference the closed-form [`super::CvFilter`] is tested and benchmarked
//! against. Same interface, same model. Compiled for the tests and with the
//! `testing` feature only.

use super::FilterParams;
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

/// One constant-velocity Kalman filter.
#[derive(Debug, Clone, PartialEq)]
pub struct CvFilter4 {
    x: Vector4<f64>,
    p: Matrix4<f64>,
    /// Simulated time of the last detection, s.
    pub last_detection_s: f64,
    /// The sensor-local track id.
    pub track_id: u32,
}

impl CvFilter4 {
    /// A filter initialised from the first detection (docs/model.md §3: x = z,
    /// P = R; with position-only measurement the velocity starts at 0 with
    /// `init_velocity_sigma`).
    pub fn init(
        z: [f64; 4],
        sigma_pos: f64,
        sigma_vel: f64,
        prm: &FilterParams,
        time_s: f64,
        track_id: u32,
    ) -> CvFilter4 {
        let (x, pv) = if prm.measure_velocity {
            (Vector4::from(z), sigma_vel * sigma_vel * prm.noise_scale)
        } else {
            (
                Vector4::new(z[0], z[1], 0.0, 0.0),
                prm.init_velocity_sigma * prm.init_velocity_sigma,
            )
        };
        let pp = sigma_pos * sigma_pos * prm.noise_scale;
        let mut f = CvFilter4 {
            x,
            p: Matrix4::from_diagonal(&Vector4::new(pp, pp, pv, pv)),
            last_detection_s: time_s,
            track_id,
        };
        f.condition(prm.cov_floor);
        f
    }

    /// Predicts over `dt` seconds with the host moving at `v_host`.
    pub fn predict(&mut self, dt: f64, v_host: [f64; 2], q: f64) {
        if dt <= 0.0 {
            return;
        }
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        let mut x = f * self.x;
        x[0] -= v_host[0] * dt;
        x[1] -= v_host[1] * dt;
        self.x = x;
        let (a, b, c) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
        let qm = Matrix4::new(
            a, 0.0, b, 0.0, //
            0.0, a, 0.0, b, //
            b, 0.0, c, 0.0, //
            0.0, b, 0.0, c,
        );
        self.p = f * self.p * f.transpose() + qm;
        self.p = 0.5 * (self.p + self.p.transpose());
    }

    /// Updates with measurement `z` (its velocity ignored for position-only
    /// measurement).
    pub fn update(&mut self, z: [f64; 4], sigma_pos: f64, sigma_vel: f64, prm: &FilterParams) {
        let rp = sigma_pos * sigma_pos * prm.noise_scale;
        let i4 = Matrix4::<f64>::identity();
        if prm.measure_velocity {
            let r = Matrix4::from_diagonal(&Vector4::new(
                rp,
                rp,
                sigma_vel * sigma_vel * prm.noise_scale,
                sigma_vel * sigma_vel * prm.noise_scale,
            ));
            let s = self.p + r;
            // K = P S^-1 = (S^-1 P)^T since both are symmetric.
            let Some(k) = s
                .cholesky()
                .map(|c| c.solve(&self.p).transpose())
                .or_else(|| s.try_inverse().map(|si| self.p * si))
            else {
                return;
            };
            self.x += k * (Vector4::from(z) - self.x);
            let ikh = i4 - k;
            self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        } else {
            let h = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
            let r = Matrix2::from_diagonal(&Vector2::new(rp, rp));
            let s = h * self.p * h.transpose() + r;
            let Some(si) = s.try_inverse() else {
                return;
            };
            let k = self.p * h.transpose() * si;
            let y = Vector2::new(z[0], z[1]) - h * self.x;
            self.x += k * y;
            let ikh = i4 - k * h;
            self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        }
        self.condition(prm.cov_floor);
    }

    /// Symmetrises P and raises its diagonal to at least `floor` (adding a
    /// non-negative diagonal keeps P positive semi-definite).
    fn condition(&mut self, floor: f64) {
        self.p = 0.5 * (self.p + self.p.transpose());
        for i in 0..4 {
            if self.p[(i, i)].is_nan() || self.p[(i, i)] < floor {
                self.p[(i, i)] = floor;
            }
        }
    }

    /// The state [x, y, vx, vy].
    pub fn state(&self) -> [f64; 4] {
        self.x.into()
    }

    /// The covariance, row-major.
    pub fn cov(&self) -> [f64; 16] {
        let mut out = [0.0; 16];
        for r in 0..4 {
            for c in 0..4 {
                out[r * 4 + c] = self.p[(r, c)];
            }
        }
        out
    }

    /// Normalised estimation error squared of the state against `truth`.
    pub fn nees(&self, truth: [f64; 4]) -> f64 {
        let e = self.x - Vector4::from(truth);
        match self.p.cholesky() {
            Some(c) => e.dot(&c.solve(&e)),
            None => f64::INFINITY,
        }
    }
}
