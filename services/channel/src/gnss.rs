//! GNSS fixes (docs/model.md §4.2): every vehicle's true centre plus an error
//! from the configured model, drawn from the seeded streams.
//!
//! Both noisy models draw the same two standard normals per vehicle and
//! tick, from `stream_rng(run_seed, Stream::Gnss, vehicle_id, tick)`, so
//! `iid` and `gauss-markov` (and any sigma) share their draws (common random
//! numbers). `gauss-markov` is the stationary first-order process
//! e_k = rho e_{k-1} + sigma sqrt(1 - rho^2) z_k, rho = exp(-dt / T), started
//! from its stationary law (e = sigma z) when a vehicle is first seen.

use std::collections::HashMap;

use rand::Rng;
use rand_distr::StandardNormal;

use ipc_types::{
    FrameHeader, GnssFix, GnssFixes, GroundTruthFrame, MAX_VEHICLES, SourceKind, TICK_S,
};
use v2x_common::rng::{Stream, stream_rng};

use crate::config::{GnssConfig, GnssKind};
use crate::error::ChannelError;

/// Per-vehicle Gauss-Markov state: the tick of the last error and the error.
#[derive(Debug, Clone, Copy)]
struct GmState {
    tick: u64,
    err: [f64; 2],
}

/// The GNSS error model of one run.
#[derive(Debug, Clone)]
pub struct GnssModel {
    cfg: GnssConfig,
    run_seed: u64,
    state: HashMap<u32, GmState>,
}

impl GnssModel {
    /// The configuration.
    pub fn config(&self) -> &GnssConfig {
        &self.cfg
    }

    /// True if a fix depends only on (run seed, vehicle, tick), not on
    /// earlier ticks (every model but `gauss-markov`), so ticks whose fixes
    /// nobody reads may be skipped.
    pub fn is_memoryless(&self) -> bool {
        self.cfg.model != GnssKind::GaussMarkov
    }

    /// A model for the run with `run_seed`.
    pub fn new(cfg: &GnssConfig, run_seed: u64) -> Result<Self, ChannelError> {
        cfg.validate()?;
        Ok(GnssModel {
            cfg: cfg.clone(),
            run_seed,
            state: HashMap::new(),
        })
    }

    /// The two standard normals of `vehicle_id` at `tick`.
    fn normals(&self, vehicle_id: u32, tick: u64) -> [f64; 2] {
        let mut rng = stream_rng(self.run_seed, Stream::Gnss, vehicle_id as u64, tick);
        [rng.sample(StandardNormal), rng.sample(StandardNormal)]
    }

    /// The error (x, y) of `vehicle_id` at `tick`, m. Gauss-Markov advances
    /// the vehicle's state; ticks must not go backwards for one vehicle (a
    /// repeated or earlier tick restarts it from the stationary law).
    pub fn error(&mut self, vehicle_id: u32, tick: u64) -> [f64; 2] {
        let s = self.cfg.sigma_m;
        match self.cfg.model {
            GnssKind::None => [0.0, 0.0],
            GnssKind::Iid => {
                let z = self.normals(vehicle_id, tick);
                [s * z[0], s * z[1]]
            }
            GnssKind::GaussMarkov => {
                let z = self.normals(vehicle_id, tick);
                let err = match self.state.get(&vehicle_id) {
                    Some(st) if st.tick < tick => {
                        let dt = (tick - st.tick) as f64 * TICK_S;
                        let rho = (-dt / self.cfg.correlation_time_s).exp();
                        let k = s * (1.0 - rho * rho).sqrt();
                        [rho * st.err[0] + k * z[0], rho * st.err[1] + k * z[1]]
                    }
                    _ => [s * z[0], s * z[1]],
                };
                self.state.insert(vehicle_id, GmState { tick, err });
                err
            }
        }
    }

    /// Every vehicle's fix for the frame's tick: true centre + error, with
    /// `sigma` the configured per-axis sigma (0 for `none`). Vehicles that
    /// left the frame are forgotten (their Gauss-Markov state too).
    pub fn fixes(&mut self, gt: &GroundTruthFrame) -> Box<GnssFixes> {
        let mut out: Box<GnssFixes> = bytemuck::zeroed_box();
        self.fixes_into(gt, &mut out);
        out
    }

    /// [`GnssModel::fixes`] into a caller-owned buffer (reused from tick to
    /// tick; entries past `count` keep stale data, which no reader looks at).
    pub fn fixes_into(&mut self, gt: &GroundTruthFrame, out: &mut GnssFixes) {
        let tick = gt.header.tick;
        out.header = FrameHeader::new(SourceKind::Gnss, 0, tick, gt.header.sim_time_s);
        out.header.run = gt.header.run;
        let sigma = match self.cfg.model {
            GnssKind::None => 0.0,
            _ => self.cfg.sigma_m,
        };
        let vehicles = gt.vehicles();
        // Room for a state per vehicle of the frame before any is
        // inserted (and as many again): vehicles entering allocate nothing.
        if self.cfg.model == GnssKind::GaussMarkov
            && self.state.capacity() < self.state.len() + vehicles.len()
        {
            self.state.reserve(2 * vehicles.len());
        }
        for (i, v) in vehicles.iter().enumerate().take(MAX_VEHICLES) {
            let e = self.error(v.id, tick);
            out.fixes[i] = GnssFix {
                vehicle_id: v.id,
                _pad: 0,
                x: v.x + e[0],
                y: v.y + e[1],
                sigma,
            };
        }
        out.count = vehicles.len().min(MAX_VEHICLES) as u32;
        if self.cfg.model == GnssKind::GaussMarkov && self.state.len() > vehicles.len() {
            self.state.retain(|_, st| st.tick == tick);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use ipc_types::{Validate, VehicleState};

    fn frame(tick: u64, n: u32) -> Box<GroundTruthFrame> {
        let mut gt: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        gt.header = FrameHeader::new(SourceKind::World, 0, tick, tick as f64 * TICK_S);
        for i in 0..n {
            gt.vehicles[i as usize] = VehicleState {
                id: i,
                x: 10.0 * i as f64,
                y: 1.75,
                length: 4.5,
                width: 1.8,
                ..VehicleState::zeroed()
            };
        }
        gt.count = n;
        gt
    }

    #[test]
    fn none_is_exact() {
        let mut g = GnssModel::new(
            &GnssConfig {
                model: GnssKind::None,
                ..Default::default()
            },
            1,
        )
        .unwrap();
        let gt = frame(3, 5);
        let f = g.fixes(&gt);
        f.validate().unwrap();
        for (fx, v) in f.fixes().iter().zip(gt.vehicles()) {
            assert_eq!((fx.x, fx.y, fx.sigma), (v.x, v.y, 0.0));
        }
    }

    /// iid: sample variance per axis within sampling error of sigma^2, and
    /// lag-1 correlation (over time) and x-y correlation within 4/sqrt(n) of 0.
    #[test]
    fn iid_sigma_and_no_correlation() {
        let cfg = GnssConfig::default();
        let mut g = GnssModel::new(&cfg, 7).unwrap();
        let (nveh, nticks) = (200u32, 100u64);
        let mut errs: Vec<Vec<[f64; 2]>> = vec![Vec::new(); nveh as usize];
        for t in 0..nticks {
            let gt = frame(t, nveh);
            let f = g.fixes(&gt);
            assert!(f.fixes().iter().all(|x| x.sigma == 2.0));
            for (fx, v) in f.fixes().iter().zip(gt.vehicles()) {
                errs[v.id as usize].push([fx.x - v.x, fx.y - v.y]);
            }
        }
        let all: Vec<[f64; 2]> = errs.iter().flatten().copied().collect();
        let n = all.len() as f64;
        for axis in 0..2 {
            let var = all.iter().map(|e| e[axis] * e[axis]).sum::<f64>() / n;
            // Var of the sample variance of a normal: 2 sigma^4 / n.
            let se = (2.0f64).sqrt() * 4.0 / n.sqrt();
            assert!((var - 4.0).abs() < 4.0 * se, "axis {axis}: var {var}");
        }
        let xy = all.iter().map(|e| e[0] * e[1]).sum::<f64>() / n / 4.0;
        assert!(xy.abs() < 4.0 / n.sqrt(), "x-y correlation {xy}");
        let mut lag = 0.0;
        let mut m = 0.0;
        for e in &errs {
            for w in e.windows(2) {
                lag += w[0][0] * w[1][0];
                m += 1.0;
            }
        }
        let rho = lag / m / 4.0;
        assert!(rho.abs() < 4.0 / m.sqrt(), "lag-1 correlation {rho}");
    }

    /// Gauss-Markov: stationary sigma and autocorrelation exp(-lag dt / T)
    /// at lags 1, 10 and 30 ticks, within sampling error (over independent
    /// vehicles, T = 2 s).
    #[test]
    fn gauss_markov_autocorrelation() {
        let cfg = GnssConfig {
            model: GnssKind::GaussMarkov,
            sigma_m: 2.0,
            correlation_time_s: 2.0,
        };
        // 4 independent runs (seeds) of 500 vehicles.
        let per_run = 500u32;
        let nticks = 31u64;
        let mut series: Vec<Vec<f64>> = Vec::new();
        for seed in 11..15u64 {
            let mut g = GnssModel::new(&cfg, seed).unwrap();
            let mut run: Vec<Vec<f64>> = vec![Vec::new(); per_run as usize];
            for t in 0..nticks {
                let gt = frame(t, per_run);
                let f = g.fixes(&gt);
                for (fx, v) in f.fixes().iter().zip(gt.vehicles()) {
                    run[v.id as usize].push(fx.x - v.x);
                }
            }
            series.extend(run);
        }
        let n = series.len() as f64;
        let var_end = series.iter().map(|s| s[30] * s[30]).sum::<f64>() / n;
        assert!(
            (var_end - 4.0).abs() < 4.0 * 2f64.sqrt() * 4.0 / n.sqrt(),
            "stationary var {var_end}"
        );
        for lag in [1usize, 10, 30] {
            let c = series.iter().map(|s| s[0] * s[lag]).sum::<f64>() / n / 4.0;
            let want = (-(lag as f64) * TICK_S / 2.0).exp();
            // Sample correlation of n pairs: se ~ (1 - rho^2) / sqrt(n) plus
            // the variance estimate's own error; 4/sqrt(n) bounds both.
            assert!(
                (c - want).abs() < 4.0 / n.sqrt(),
                "lag {lag}: {c} vs {want}"
            );
        }
    }

    #[test]
    fn same_draws_across_sigma() {
        let gt = frame(5, 3);
        let mut a = GnssModel::new(
            &GnssConfig {
                sigma_m: 1.0,
                ..Default::default()
            },
            9,
        )
        .unwrap();
        let mut b = GnssModel::new(
            &GnssConfig {
                sigma_m: 2.0,
                ..Default::default()
            },
            9,
        )
        .unwrap();
        let (fa, fb) = (a.fixes(&gt), b.fixes(&gt));
        for ((x, y), v) in fa.fixes().iter().zip(fb.fixes()).zip(gt.vehicles()) {
            assert!(((y.x - v.x) - 2.0 * (x.x - v.x)).abs() < 1e-12);
        }
    }
}
