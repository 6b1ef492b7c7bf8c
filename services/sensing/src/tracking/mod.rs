//! Sensor-level tracking (docs/model.md §3): one constant-velocity Kalman
//! filter per sensor per object.
//!
//! State [x, y, vx, vy]: position relative to the perceiving vehicle's
//! centre, velocity absolute. The prediction over dt moves the relative
//! position by (v - v_host) dt, v_host the host's velocity at the tick the
//! prediction starts from (`sensing.filter_motion = "relative"`, the
//! default), or by v dt without the host's motion (`"ground-velocity"`, the
//! §3 reading: the caller passes [`FilterMotion::host_term`] of the host's
//! velocity, zero for that reading), and adds white-noise acceleration of
//! spectral density q per axis. Measurements are the full state (H = I4) or the
//! position only (H = [I2 0]), with R = diag(sigma_pos^2, sigma_pos^2,
//! sigma_vel^2, sigma_vel^2) at the object's current distance. The update
//! uses the Joseph form, which stays valid with R = 0 (noise `none`), and
//! the result is symmetrised and floored on the diagonal.
//!
//! Implementation: F, Q, H and R never couple the x and y axes and P
//! starts diagonal (P = R), so P stays block-diagonal per axis for ever and
//! the 4x4 filter is exactly two independent 2x2 filters, (x, vx) and
//! (y, vy). [`CvFilter`] runs those in closed form (symmetric by
//! construction, no matrix library, no allocation); the Joseph-form update
//! with the optimal gain equals P+ = R S^-1 P, which is what it evaluates.
//! `reference::CvFilter4` (tests and the `testing` feature) keeps the
//! straightforward nalgebra 4x4 filter; the tests check that both agree to
//! 1e-9 on random sequences and the `sensing` benchmark times one against
//! the other. [`GroupFilter`] ([`group`]) is the covariance half shared by
//! the sensors of one mount. The boundary speaks
//! `[f64; 4]` / `[f64; 16]` (row-major, exact zeros in the cross-axis
//! entries) as in `ipc_types::Track`.

use crate::config::FilterMotion;

/// Filter constants taken from [`crate::SensingConfig`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterParams {
    /// Motion model (docs/model.md §3): which host velocity the prediction
    /// subtracts ([`FilterMotion::host_term`], applied by the caller to the
    /// `v_host` it passes to `predict`).
    pub motion: FilterMotion,
    /// White-noise acceleration spectral density per axis, m^2/s^3.
    pub q: f64,
    /// Lower bound on the covariance diagonal.
    pub cov_floor: f64,
    /// Full-state measurement (true) or position only (false).
    pub measure_velocity: bool,
    /// Initial velocity standard deviation for position-only measurement.
    pub init_velocity_sigma: f64,
    /// Measurement variance the filter assumes relative to the true one
    /// (`sensing.filter_noise_scale`; 1 = the true R, docs/model.md §3).
    pub noise_scale: f64,
}

impl FilterParams {
    /// The filter constants of `cfg`.
    pub fn of(cfg: &crate::SensingConfig) -> FilterParams {
        FilterParams {
            motion: cfg.filter_motion,
            q: cfg.q,
            cov_floor: cfg.cov_floor,
            measure_velocity: cfg.measure_velocity,
            init_velocity_sigma: cfg.init_velocity_sigma,
            noise_scale: cfg.filter_noise_scale,
        }
    }
}

/// One axis of the filter: position p, velocity v and their covariance
/// [[a, b], [b, c]].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    p: f64,
    v: f64,
    a: f64,
    b: f64,
    c: f64,
}

impl Axis {
    #[inline]
    fn predict(&mut self, dt: f64, v_host: f64, qa: f64, qb: f64, qc: f64) {
        // x' = F x - [v_host dt, 0]; P' = F P F^T + Q with F = [[1, dt], [0, 1]]
        self.p += (self.v - v_host) * dt;
        let (a, b, c) = (self.a, self.b, self.c);
        let bc = b + dt * c;
        self.a = a + dt * b + dt * bc + qa;
        self.b = bc + qb;
        self.c = c + qc;
    }

    /// Determinant of S = P + diag(r1, r2).
    #[inline]
    fn det_s(&self, r1: f64, r2: f64) -> f64 {
        (self.a + r1) * (self.c + r2) - self.b * self.b
    }

    /// Full-state update with S = P + diag(r1, r2), `d` = det S != 0.
    #[inline]
    fn update_full(&mut self, zp: f64, zv: f64, r1: f64, r2: f64, d: f64) {
        let (a, b, c) = (self.a, self.b, self.c);
        let bb = b * b;
        // K = P S^-1 = [[a (c + r2) - b^2, b r1], [b r2, c (a + r1) - b^2]] / d
        let k11 = (a * (c + r2) - bb) / d;
        let k12 = b * r1 / d;
        let k21 = b * r2 / d;
        let k22 = (c * (a + r1) - bb) / d;
        let (ep, ev) = (zp - self.p, zv - self.v);
        self.p += k11 * ep + k12 * ev;
        self.v += k21 * ep + k22 * ev;
        // P+ = (I - K) P = R S^-1 P (the Joseph form at the optimal gain)
        self.a = r1 * k11;
        self.b = r1 * r2 * b / d;
        self.c = r2 * k22;
    }

    /// Position-only update with S = a + r1 != 0.
    #[inline]
    fn update_pos(&mut self, zp: f64, r1: f64, s: f64) {
        let (a, b, c) = (self.a, self.b, self.c);
        let e = zp - self.p;
        self.p += a / s * e;
        self.v += b / s * e;
        self.a = a * r1 / s;
        self.b = b * r1 / s;
        self.c = c - b * b / s;
    }

    #[inline]
    fn floor(&mut self, floor: f64) {
        if self.a.is_nan() || self.a < floor {
            self.a = floor;
        }
        if self.c.is_nan() || self.c < floor {
            self.c = floor;
        }
    }

    /// e^T P^-1 e for e = (ep, ev), or None if P is not positive definite.
    fn nees(&self, ep: f64, ev: f64) -> Option<f64> {
        let det = self.a * self.c - self.b * self.b;
        if !(self.a > 0.0 && det > 0.0) {
            return None;
        }
        Some((self.c * ep * ep - 2.0 * self.b * ep * ev + self.a * ev * ev) / det)
    }
}

/// One constant-velocity Kalman filter (two independent per-axis 2x2
/// filters, see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CvFilter {
    ax: Axis,
    ay: Axis,
    /// Simulated time of the last detection, s.
    pub last_detection_s: f64,
    /// The sensor-local track id.
    pub track_id: u32,
}

impl CvFilter {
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
    ) -> CvFilter {
        let (vx, vy, pv) = if prm.measure_velocity {
            (z[2], z[3], sigma_vel * sigma_vel * prm.noise_scale)
        } else {
            (0.0, 0.0, prm.init_velocity_sigma * prm.init_velocity_sigma)
        };
        let pp = sigma_pos * sigma_pos * prm.noise_scale;
        let mut f = CvFilter {
            ax: Axis {
                p: z[0],
                v: vx,
                a: pp,
                b: 0.0,
                c: pv,
            },
            ay: Axis {
                p: z[1],
                v: vy,
                a: pp,
                b: 0.0,
                c: pv,
            },
            last_detection_s: time_s,
            track_id,
        };
        f.condition(prm.cov_floor);
        f
    }

    /// Predicts over `dt` seconds with the host moving at `v_host`.
    #[inline]
    pub fn predict(&mut self, dt: f64, v_host: [f64; 2], q: f64) {
        if dt <= 0.0 {
            return;
        }
        let (qa, qb, qc) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
        self.ax.predict(dt, v_host[0], qa, qb, qc);
        self.ay.predict(dt, v_host[1], qa, qb, qc);
    }

    /// Updates with measurement `z` (its velocity ignored for position-only
    /// measurement). A singular innovation covariance (possible only with
    /// a zero floor and zero noise) leaves the filter unchanged.
    #[inline]
    pub fn update(&mut self, z: [f64; 4], sigma_pos: f64, sigma_vel: f64, prm: &FilterParams) {
        let rp = sigma_pos * sigma_pos * prm.noise_scale;
        if prm.measure_velocity {
            let rv = sigma_vel * sigma_vel * prm.noise_scale;
            let (dx, dy) = (self.ax.det_s(rp, rv), self.ay.det_s(rp, rv));
            if !(dx != 0.0 && dx.is_finite() && dy != 0.0 && dy.is_finite()) {
                return;
            }
            self.ax.update_full(z[0], z[2], rp, rv, dx);
            self.ay.update_full(z[1], z[3], rp, rv, dy);
        } else {
            let (sx, sy) = (self.ax.a + rp, self.ay.a + rp);
            if !(sx != 0.0 && sx.is_finite() && sy != 0.0 && sy.is_finite()) {
                return;
            }
            self.ax.update_pos(z[0], rp, sx);
            self.ay.update_pos(z[1], rp, sy);
        }
        self.condition(prm.cov_floor);
    }

    /// Raises the covariance diagonal to at least `floor` (adding a
    /// non-negative diagonal keeps P positive semi-definite); P is
    /// symmetric by construction.
    #[inline]
    fn condition(&mut self, floor: f64) {
        self.ax.floor(floor);
        self.ay.floor(floor);
    }

    /// The state [x, y, vx, vy].
    #[inline]
    pub fn state(&self) -> [f64; 4] {
        [self.ax.p, self.ay.p, self.ax.v, self.ay.v]
    }

    /// The covariance, row-major; the cross-axis entries are exact zeros.
    #[inline]
    pub fn cov(&self) -> [f64; 16] {
        let (x, y) = (&self.ax, &self.ay);
        [
            x.a, 0.0, x.b, 0.0, //
            0.0, y.a, 0.0, y.b, //
            x.b, 0.0, x.c, 0.0, //
            0.0, y.b, 0.0, y.c,
        ]
    }

    /// Normalised estimation error squared of the state against `truth`.
    pub fn nees(&self, truth: [f64; 4]) -> f64 {
        let s = self.state();
        match (
            self.ax.nees(s[0] - truth[0], s[2] - truth[2]),
            self.ay.nees(s[1] - truth[1], s[3] - truth[3]),
        ) {
            (Some(a), Some(b)) => a + b,
            _ => f64::INFINITY,
        }
    }
}

mod group;
#[cfg(any(test, feature = "testing"))]
pub mod reference;
#[cfg(test)]
mod tests;

pub use group::GroupFilter;
