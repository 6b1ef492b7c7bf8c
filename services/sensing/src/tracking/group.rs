//! [`GroupFilter`]: the covariance half of [`CvFilter`] shared by the
//! sensors of one mount (the lockstep hosts of [`crate::shard`]).

use super::{Axis, CvFilter, FilterParams};

/// The covariance half of [`CvFilter`] shared by several filters whose
/// covariances evolve identically: the covariance recursion depends only
/// on dt, R and which ticks update (never on the measurements), so the
/// sensors of one vehicle at one mount (same detections, same distances)
/// keep bit-identical covariances and gains for the same object. One
/// `GroupFilter` computes them once and applies each gain to every
/// member's state `[x, y, vx, vy]`; every operation is, member by member,
/// the same arithmetic as [`CvFilter`]'s (tested bit-identical).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroupFilter {
    /// Covariance of the (x, vx) axis: [[a, b], [b, c]].
    x: [f64; 3],
    /// Covariance of the (y, vy) axis.
    y: [f64; 3],
    /// Simulated time of the last detection, s.
    pub last_detection_s: f64,
    /// The sensor-local track id (the same for every member).
    pub track_id: u32,
}

/// The shared covariance update of one axis of [`Axis::update_full`]:
/// returns the gain (k11, k12, k21, k22) and writes P+.
#[inline]
fn gain_full(cov: &mut [f64; 3], r1: f64, r2: f64, d: f64) -> [f64; 4] {
    let [a, b, c] = *cov;
    let bb = b * b;
    let k11 = (a * (c + r2) - bb) / d;
    let k12 = b * r1 / d;
    let k21 = b * r2 / d;
    let k22 = (c * (a + r1) - bb) / d;
    *cov = [r1 * k11, r1 * r2 * b / d, r2 * k22];
    [k11, k12, k21, k22]
}

/// The shared covariance update of [`Axis::update_pos`]: returns the
/// gains (a / s, b / s) and writes P+.
#[inline]
fn gain_pos(cov: &mut [f64; 3], r1: f64, s: f64) -> [f64; 2] {
    let [a, b, c] = *cov;
    *cov = [a * r1 / s, b * r1 / s, c - b * b / s];
    [a / s, b / s]
}

#[inline]
fn floor3(cov: &mut [f64; 3], floor: f64) {
    if cov[0].is_nan() || cov[0] < floor {
        cov[0] = floor;
    }
    if cov[2].is_nan() || cov[2] < floor {
        cov[2] = floor;
    }
}

#[inline]
fn det_s3(cov: &[f64; 3], r1: f64, r2: f64) -> f64 {
    (cov[0] + r1) * (cov[2] + r2) - cov[1] * cov[1]
}

impl GroupFilter {
    /// [`CvFilter::init`] for every member: `states[i]` is set from `z[i]`.
    pub fn init(
        z: &[[f64; 4]],
        states: &mut [[f64; 4]],
        sigma_pos: f64,
        sigma_vel: f64,
        prm: &FilterParams,
        time_s: f64,
        track_id: u32,
    ) -> GroupFilter {
        let pv = if prm.measure_velocity {
            sigma_vel * sigma_vel * prm.noise_scale
        } else {
            prm.init_velocity_sigma * prm.init_velocity_sigma
        };
        for (st, z) in states.iter_mut().zip(z) {
            *st = if prm.measure_velocity {
                *z
            } else {
                [z[0], z[1], 0.0, 0.0]
            };
        }
        let pp = sigma_pos * sigma_pos * prm.noise_scale;
        let mut f = GroupFilter {
            x: [pp, 0.0, pv],
            y: [pp, 0.0, pv],
            last_detection_s: time_s,
            track_id,
        };
        floor3(&mut f.x, prm.cov_floor);
        floor3(&mut f.y, prm.cov_floor);
        f
    }

    /// [`CvFilter::predict`] of the covariance and of every member state.
    #[inline]
    pub fn predict(&mut self, states: &mut [[f64; 4]], dt: f64, v_host: [f64; 2], q: f64) {
        if dt <= 0.0 {
            return;
        }
        let (qa, qb, qc) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
        for st in states.iter_mut() {
            st[0] += (st[2] - v_host[0]) * dt;
            st[1] += (st[3] - v_host[1]) * dt;
        }
        for cov in [&mut self.x, &mut self.y] {
            let [a, b, c] = *cov;
            let bc = b + dt * c;
            *cov = [a + dt * b + dt * bc + qa, bc + qb, c + qc];
        }
    }

    /// [`CvFilter::update`] of every member state `states[i]` with its
    /// measurement `z[i]`, all at the same sigmas.
    #[inline]
    pub fn update(
        &mut self,
        z: &[[f64; 4]],
        states: &mut [[f64; 4]],
        sigma_pos: f64,
        sigma_vel: f64,
        prm: &FilterParams,
    ) {
        let rp = sigma_pos * sigma_pos * prm.noise_scale;
        if prm.measure_velocity {
            let rv = sigma_vel * sigma_vel * prm.noise_scale;
            let (dx, dy) = (det_s3(&self.x, rp, rv), det_s3(&self.y, rp, rv));
            if !(dx != 0.0 && dx.is_finite() && dy != 0.0 && dy.is_finite()) {
                return;
            }
            let kx = gain_full(&mut self.x, rp, rv, dx);
            let ky = gain_full(&mut self.y, rp, rv, dy);
            for (st, z) in states.iter_mut().zip(z) {
                let (ep, ev) = (z[0] - st[0], z[2] - st[2]);
                st[0] += kx[0] * ep + kx[1] * ev;
                st[2] += kx[2] * ep + kx[3] * ev;
                let (ep, ev) = (z[1] - st[1], z[3] - st[3]);
                st[1] += ky[0] * ep + ky[1] * ev;
                st[3] += ky[2] * ep + ky[3] * ev;
            }
        } else {
            let (sx, sy) = (self.x[0] + rp, self.y[0] + rp);
            if !(sx != 0.0 && sx.is_finite() && sy != 0.0 && sy.is_finite()) {
                return;
            }
            let kx = gain_pos(&mut self.x, rp, sx);
            let ky = gain_pos(&mut self.y, rp, sy);
            for (st, z) in states.iter_mut().zip(z) {
                let e = z[0] - st[0];
                st[0] += kx[0] * e;
                st[2] += kx[1] * e;
                let e = z[1] - st[1];
                st[1] += ky[0] * e;
                st[3] += ky[1] * e;
            }
        }
        floor3(&mut self.x, prm.cov_floor);
        floor3(&mut self.y, prm.cov_floor);
    }

    /// The covariance, row-major, as [`CvFilter::cov`].
    #[inline]
    pub fn cov(&self) -> [f64; 16] {
        let ([xa, xb, xc], [ya, yb, yc]) = (self.x, self.y);
        [
            xa, 0.0, xb, 0.0, //
            0.0, ya, 0.0, yb, //
            xb, 0.0, xc, 0.0, //
            0.0, yb, 0.0, yc,
        ]
    }

    /// The member with state `state` as a stand-alone [`CvFilter`]
    /// (exactly the filter it would have been).
    pub fn member(&self, state: [f64; 4]) -> CvFilter {
        let axis = |p: f64, v: f64, c: [f64; 3]| Axis {
            p,
            v,
            a: c[0],
            b: c[1],
            c: c[2],
        };
        CvFilter {
            ax: axis(state[0], state[2], self.x),
            ay: axis(state[1], state[3], self.y),
            last_detection_s: self.last_detection_s,
            track_id: self.track_id,
        }
    }
}
