//! The analytical C-V2X Mode 4 packet delivery model of CV2X.md (after
//! Gonzalez-Martin et al., IEEE TVT 2019; equation numbers in brackets are
//! the paper's, section numbers CV2X.md's).
//!
//! PDR(d) = (1 - dHD)(1 - dSEN(d))(1 - dPRO(d))(1 - dCOL(d))  [6].
//!
//! Everything that does not depend on the distance d is computed once in
//! [`Cv2xModel::new`]: the sensing profile, its autocorrelation R(k), the
//! two scheduling branches (CV2X.md §5 d-e), the interferer grid and each
//! interferer's interference-plus-noise distribution Y on the 0.1 dB grid.
//!
//! Speed: the expensive term is p_SINR,i = E[BLER(S - Y_i)], a double sum
//! over the received power S and the interference I (CV2X.md §6). For one
//! distance the inner sum over S, G(Y) = sum_j w_j BLER(s_j - Y), is a
//! piecewise *linear* function of Y whose kinks all lie on the S grid
//! shifted by the BLER knots; when the knots are multiples of the dB step
//! (validated), every kink is on the grid `lo + m * step`. So G is tabulated
//! once per distance as an intercept and a slope per grid interval (each
//! found from prefix sums of the S weights), and each of the many (I, Y)
//! points costs one lookup. This is the exact double sum, not an
//! approximation ([`p_sinr_direct`] is the literal double sum; a test checks
//! they agree).

use serde::{Deserialize, Serialize};

use crate::error::{ChannelError, check};

/// Speed of light used for the breakpoint distance, m/s. 3e8 (not
/// 299 792 458) reproduces CV2X.md §3's d_BP = 177.3 m.
const SPEED_OF_LIGHT: f64 = 3.0e8;

/// Radio, propagation and scheduling constants (CV2X.md §2-§4): the
/// `[channel.link.cv2x]` section. Defaults are the study's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Cv2xParams {
    /// Transmit power P_t, dBm (default 23).
    pub power_dbm: f64,
    /// Packet rate lambda, Hz (default 10; reservation interval 1000/lambda ms).
    pub rate_hz: f64,
    /// Sub-channels per sub-frame S (default 4; one packet uses one).
    pub subchannels: u32,
    /// Noise power over the whole channel, dBm (default -95: -174 dBm/Hz,
    /// 10 MHz, 9 dB noise figure).
    pub noise_dbm: f64,
    /// Resource blocks of the whole channel (default 50, 10 MHz).
    pub channel_rbs: f64,
    /// Data resource blocks of one sub-channel (default 10); the noise in
    /// the SINR is `noise_dbm - 10 log10(channel_rbs / data_rbs)` = -101.99.
    pub data_rbs: f64,
    /// Sensing threshold P_sen, dBm (default -90.5).
    pub sensing_threshold_dbm: f64,
    /// Carrier frequency f_c, GHz (default 5.91).
    pub carrier_ghz: f64,
    /// Antenna height of transmitter and receiver, m (default 1.5).
    pub antenna_height_m: f64,
    /// Log-normal shadowing standard deviation, dB (default 3).
    pub shadowing_db: f64,
    /// Candidate resources N_c as a fraction of N (default 0.2).
    pub candidate_fraction: f64,
    /// Mean transmissions per reservation tau (default 10, the mean of the
    /// 5..15 reselection counter, keep probability 0) [24].
    pub reservation_tau: f64,
    /// Grid step of every power distribution, dB (default 0.1).
    pub db_step: f64,
    /// Half width of every Gaussian grid, in standard deviations (default 6).
    pub gauss_span_sigmas: f64,
    /// Half width of the integer sensing grid x = -W..W, m (default 1500).
    pub sensing_half_width_m: u32,
    /// Interferers lie on a regular grid up to this distance from the
    /// receiver: K = round(range * beta) on each side (default 1000 m).
    pub interferer_range_m: f64,
    /// SINR knots of the BLER curve, dB, increasing (default 0, 2, ..., 20);
    /// multiples of `db_step`.
    pub bler_sinr_db: Vec<f64>,
    /// BLER at each knot (default MCS 9, 190 B: 1, 0.9, 0.7, 0.4, 0.13,
    /// 0.045, 0.017, 0.007, 1e-3, 1e-3, 1e-3); below the first knot the
    /// first value, linear in between.
    pub bler: Vec<f64>,
    /// BLER above the last knot (default 1e-4, CV2X.md §4).
    pub bler_above: f64,
}

impl Default for Cv2xParams {
    fn default() -> Self {
        Cv2xParams {
            power_dbm: 23.0,
            rate_hz: 10.0,
            subchannels: 4,
            noise_dbm: -95.0,
            channel_rbs: 50.0,
            data_rbs: 10.0,
            sensing_threshold_dbm: -90.5,
            carrier_ghz: 5.91,
            antenna_height_m: 1.5,
            shadowing_db: 3.0,
            candidate_fraction: 0.2,
            reservation_tau: 10.0,
            db_step: 0.1,
            gauss_span_sigmas: 6.0,
            sensing_half_width_m: 1500,
            interferer_range_m: 1000.0,
            bler_sinr_db: (0..=10).map(|i| 2.0 * i as f64).collect(),
            bler: vec![
                1.0, 0.9, 0.7, 0.4, 0.13, 0.045, 0.017, 0.007, 1e-3, 1e-3, 1e-3,
            ],
            bler_above: 1e-4,
        }
    }
}

impl Cv2xParams {
    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), ChannelError> {
        const P: &str = "a finite value";
        check(
            "channel.link.cv2x.power_dbm",
            self.power_dbm,
            self.power_dbm.abs() < 100.0,
            "a power in -100..100 dBm",
        )?;
        check(
            "channel.link.cv2x.rate_hz",
            self.rate_hz,
            self.rate_hz > 0.0 && self.rate_hz <= 1000.0,
            "a rate in (0, 1000] Hz",
        )?;
        check(
            "channel.link.cv2x.subchannels",
            self.subchannels as f64,
            (1..=100).contains(&self.subchannels),
            "1..=100",
        )?;
        check("channel.link.cv2x.noise_dbm", self.noise_dbm, true, P)?;
        check(
            "channel.link.cv2x.channel_rbs",
            self.channel_rbs,
            self.channel_rbs > 0.0,
            "> 0",
        )?;
        check(
            "channel.link.cv2x.data_rbs",
            self.data_rbs,
            self.data_rbs > 0.0 && self.data_rbs <= self.channel_rbs,
            "in (0, channel_rbs]",
        )?;
        check(
            "channel.link.cv2x.sensing_threshold_dbm",
            self.sensing_threshold_dbm,
            true,
            P,
        )?;
        check(
            "channel.link.cv2x.carrier_ghz",
            self.carrier_ghz,
            self.carrier_ghz > 0.0,
            "> 0",
        )?;
        check(
            "channel.link.cv2x.antenna_height_m",
            self.antenna_height_m,
            self.antenna_height_m > 0.0,
            "> 0",
        )?;
        check(
            "channel.link.cv2x.shadowing_db",
            self.shadowing_db,
            self.shadowing_db > 0.0 && self.shadowing_db <= 20.0,
            "in (0, 20] dB",
        )?;
        check(
            "channel.link.cv2x.candidate_fraction",
            self.candidate_fraction,
            self.candidate_fraction > 0.0 && self.candidate_fraction <= 1.0,
            "in (0, 1]",
        )?;
        check(
            "channel.link.cv2x.reservation_tau",
            self.reservation_tau,
            self.reservation_tau >= 1.0,
            ">= 1",
        )?;
        check(
            "channel.link.cv2x.db_step",
            self.db_step,
            self.db_step >= 0.01 && self.db_step <= 1.0,
            "in [0.01, 1] dB",
        )?;
        check(
            "channel.link.cv2x.gauss_span_sigmas",
            self.gauss_span_sigmas,
            self.gauss_span_sigmas >= 2.0 && self.gauss_span_sigmas <= 10.0,
            "in [2, 10]",
        )?;
        check(
            "channel.link.cv2x.sensing_half_width_m",
            self.sensing_half_width_m as f64,
            (10..=20_000).contains(&self.sensing_half_width_m),
            "10..=20000",
        )?;
        check(
            "channel.link.cv2x.interferer_range_m",
            self.interferer_range_m,
            self.interferer_range_m > 0.0 && self.interferer_range_m <= 10_000.0,
            "in (0, 10000] m",
        )?;
        let n = self.bler_sinr_db.len();
        check(
            "channel.link.cv2x.bler_sinr_db (length)",
            n as f64,
            n >= 2 && n == self.bler.len(),
            "at least 2 knots, as many as bler",
        )?;
        for w in self.bler_sinr_db.windows(2) {
            check(
                "channel.link.cv2x.bler_sinr_db",
                w[1],
                w[1] > w[0],
                "strictly increasing knots",
            )?;
        }
        for &k in &self.bler_sinr_db {
            let m = k / self.db_step;
            check(
                "channel.link.cv2x.bler_sinr_db",
                k,
                (m - m.round()).abs() < 1e-6,
                "knots that are multiples of db_step",
            )?;
        }
        check(
            "channel.link.cv2x.bler_above",
            self.bler_above,
            (0.0..=1.0).contains(&self.bler_above),
            "a probability in 0..=1",
        )?;
        for &b in self.bler.iter() {
            check(
                "channel.link.cv2x.bler",
                b,
                (0.0..=1.0).contains(&b),
                "probabilities in 0..=1",
            )?;
        }
        Ok(())
    }

    /// Noise over the data resource blocks, dBm (CV2X.md §2: -101.99).
    pub fn noise_data_dbm(&self) -> f64 {
        self.noise_dbm - 10.0 * (self.channel_rbs / self.data_rbs).log10()
    }

    /// Resources per reservation interval N = S * 1000 / lambda [28].
    pub fn resources(&self) -> f64 {
        self.subchannels as f64 * 1000.0 / self.rate_hz
    }

    /// Half-duplex error dHD = lambda / 1000 [7].
    pub fn d_hd(&self) -> f64 {
        self.rate_hz / 1000.0
    }

    /// Path loss PL(x), dB (CV2X.md §3: WINNER+ B1 line of sight with the
    /// free-space floor; x = max(|x|, 3)).
    pub fn path_loss_db(&self, x: f64) -> f64 {
        let x = x.abs().max(3.0);
        let h = self.antenna_height_m;
        let fc = self.carrier_ghz;
        let d_bp = 4.0 * h * h * fc * 1e9 / SPEED_OF_LIGHT;
        let pl = if x < d_bp {
            22.7 * x.log10() + 27.0 + 20.0 * fc.log10()
        } else {
            40.0 * x.log10() + 7.56 - 2.0 * 17.3 * h.log10() + 2.7 * fc.log10()
        };
        let pl_fs = 20.0 * x.log10() + 46.4 + 20.0 * (fc / 5.0).log10();
        pl.max(pl_fs)
    }

    /// PSR(mu; theta) = P[mu + X > theta], X ~ N(0, shadowing^2).
    pub fn psr(&self, mu_dbm: f64, theta_dbm: f64) -> f64 {
        0.5 * libm::erfc((theta_dbm - mu_dbm) / (self.shadowing_db * std::f64::consts::SQRT_2))
    }

    /// Mean received power at distance x, dBm.
    pub fn mean_rx_dbm(&self, x: f64) -> f64 {
        self.power_dbm - self.path_loss_db(x)
    }

    /// BLER at `sinr_db` (CV2X.md §4: linear between knots, the first value
    /// at or below the first knot, `bler_above` above the last).
    pub fn bler_at(&self, sinr_db: f64) -> f64 {
        let k = &self.bler_sinr_db;
        let v = &self.bler;
        if sinr_db <= k[0] {
            return v[0];
        }
        let last = k.len() - 1;
        if sinr_db > k[last] {
            return self.bler_above;
        }
        let i = k.partition_point(|&x| x < sinr_db).max(1);
        let t = (sinr_db - k[i - 1]) / (k[i] - k[i - 1]);
        v[i - 1] + t * (v[i] - v[i - 1])
    }

    /// Excluded resources E(h) for a count h of sensed vehicles (CV2X.md
    /// §5 b): h + sum_{k=1}^{floor h} max(0, 1 - k / (N - h)). When h >= N
    /// the formula has no meaning; every resource is excluded (E = N).
    pub fn excluded(&self, h: f64) -> f64 {
        let n = self.resources();
        let free = n - h;
        if free <= 0.0 {
            return n;
        }
        let mut e = h;
        let top = h.floor() as u64;
        for k in 1..=top {
            let t = 1.0 - k as f64 / free;
            if t <= 0.0 {
                break;
            }
            e += t;
        }
        e.min(n)
    }
}

/// One row of the PDR curve: the PDR and the four error shares (CV2X.md §1),
/// which sum to 1 - pdr.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PdrRow {
    /// Transmitter-receiver distance, m.
    pub distance_m: f64,
    /// Packet delivery ratio.
    pub pdr: f64,
    /// Half-duplex share dHD.
    pub hd: f64,
    /// Sensing share dSEN (1 - dHD).
    pub sen: f64,
    /// Propagation share dPRO (1 - dHD)(1 - dSEN).
    pub pro: f64,
    /// Collision share dCOL (1 - dHD)(1 - dSEN)(1 - dPRO).
    pub col: f64,
}

/// The four conditional error probabilities at one distance (CV2X.md §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terms {
    /// dHD [7].
    pub d_hd: f64,
    /// dSEN(d) [10].
    pub d_sen: f64,
    /// dPRO(d) [13].
    pub d_pro: f64,
    /// dCOL(d) [15], [21], the mix of both branches.
    pub d_col: f64,
    /// dCOL of the plain exclusion branch (CV2X.md §5 c).
    pub d_col2: f64,
    /// dCOL of the raised-threshold branch (CV2X.md §5 e; 0 when skipped).
    pub d_col3: f64,
}

impl Terms {
    /// The PDR and the error shares at `distance_m`.
    pub fn row(&self, distance_m: f64) -> PdrRow {
        let ok_hd = 1.0 - self.d_hd;
        let ok_sen = 1.0 - self.d_sen;
        let ok_pro = 1.0 - self.d_pro;
        PdrRow {
            distance_m,
            pdr: ok_hd * ok_sen * ok_pro * (1.0 - self.d_col),
            hd: self.d_hd,
            sen: self.d_sen * ok_hd,
            pro: self.d_pro * ok_hd * ok_sen,
            col: self.d_col * ok_hd * ok_sen * ok_pro,
        }
    }
}

/// The distance-independent quantities of the scheduling model (CV2X.md
/// §5 a-e), exposed for tests and reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Intermediates {
    /// Density beta, veh/m.
    pub beta: f64,
    /// Resources per reservation interval N.
    pub n: f64,
    /// Candidate resources N_c.
    pub n_c: f64,
    /// Vehicles one vehicle senses, Spsr = beta sum_x psr(x).
    pub spsr: f64,
    /// R0 = R(0), the autocorrelation of the sensing profile at lag 0.
    pub r0: f64,
    /// Excluded resources of the plain branch Ne2 = E(Spsr / 2).
    pub ne2: f64,
    /// Available resources of the plain branch Na2 = N - Ne2.
    pub na2: f64,
    /// Channel busy ratio CBR = Ne2 / N [34].
    pub cbr: f64,
    /// Mixing weight alpha [22].
    pub alpha: f64,
    /// Excluded resources of the raised-threshold branch Ne3 (0 if skipped).
    pub ne3: f64,
    /// Available resources of the raised-threshold branch Na3.
    pub na3: f64,
    /// The raised sensing threshold theta3, dBm.
    pub theta3_dbm: f64,
    /// Whether the raised-threshold branch was computed (alpha < 1).
    pub branch3: bool,
}

/// A scheduling branch: its (Ne, Na) and its sensing threshold.
#[derive(Debug, Clone, Copy)]
struct Branch {
    ne: f64,
    na: f64,
    theta: f64,
}

/// The C-V2X Mode 4 model for one parameter set and one beta; evaluate it at
/// any distance with [`Cv2xModel::terms`] / [`Cv2xModel::row`].
#[derive(Debug, Clone)]
pub struct Cv2xModel {
    p: Cv2xParams,
    inter: Intermediates,
    noise: f64,
    /// R(k), k = 0..=2W (sensing-profile autocorrelation).
    r: Vec<f64>,
    /// Interferer positions x_i (receiver at the origin).
    xs: Vec<f64>,
    /// Index of each interferer's |x_i| in `ys`.
    x_class: Vec<usize>,
    /// Y = interference plus noise, dBm, per distinct |x_i|, on the I grid
    /// (row-major, `i_weights.len()` per class).
    ys: Vec<f64>,
    /// Normalised Gaussian weights of the I grid.
    i_weights: Vec<f64>,
    b2: Branch,
    b3: Option<Branch>,
}

impl Cv2xModel {
    /// Builds the model (everything that does not depend on d).
    pub fn new(params: &Cv2xParams, beta: f64) -> Result<Self, ChannelError> {
        params.validate()?;
        check(
            "beta",
            beta,
            (0.0..=1.0).contains(&beta),
            "a density in 0..=1 veh/m",
        )?;
        let p = params.clone();
        let n = p.resources();
        let n_c = p.candidate_fraction * n;
        let psen = p.sensing_threshold_dbm;
        let w = p.sensing_half_width_m as i64;

        // a. Sensing profile on the integer grid x = -W..W and R(k).
        let mu_at: Vec<f64> = (0..=w).map(|x| p.mean_rx_dbm(x as f64)).collect();
        let psr_grid: Vec<f64> = (-w..=w)
            .map(|x| p.psr(mu_at[x.unsigned_abs() as usize], psen))
            .collect();
        let sum_psr: f64 = psr_grid.iter().sum();
        let spsr = beta * sum_psr;
        let len = psr_grid.len();
        let r: Vec<f64> = (0..len)
            .map(|k| {
                psr_grid[..len - k]
                    .iter()
                    .zip(&psr_grid[k..])
                    .map(|(a, b)| a * b)
                    .sum()
            })
            .collect();
        let r0 = r[0];

        // c. Plain exclusion branch, d. mixing weight.
        let ne2 = p.excluded(spsr / 2.0);
        let na2 = n - ne2;
        let cbr = ne2 / n;
        let alpha = if cbr < 0.2 {
            0.0
        } else if cbr <= 0.7 {
            2.0 * cbr - 0.4
        } else {
            1.0
        };
        let b2 = Branch {
            ne: ne2,
            na: na2,
            theta: psen,
        };

        // e. Raised-threshold branch.
        let b3 = if alpha < 1.0 {
            let mut theta3 = psen;
            let mut steps = 0u32;
            loop {
                let s: f64 = (-w..=w)
                    .map(|x| p.psr(mu_at[x.unsigned_abs() as usize], theta3))
                    .sum();
                let ne3 = p.excluded(beta * s);
                let na3 = n - ne3;
                // The sensed count falls to zero as theta3 rises, so the loop
                // ends; the cap only guards absurd parameters.
                if na3 >= n_c || steps > 100_000 {
                    break Some(Branch {
                        ne: ne3,
                        na: na3,
                        theta: theta3,
                    });
                }
                theta3 = psen + (steps + 1) as f64 * p.db_step;
                steps += 1;
            }
        } else {
            None
        };

        // g. Interferers on a regular grid, x = 0 excluded.
        let k = (p.interferer_range_m * beta).round() as i64;
        let xs: Vec<f64> = if beta > 0.0 {
            (-k..=k)
                .filter(|&i| i != 0)
                .map(|i| i as f64 / beta)
                .collect()
        } else {
            Vec::new()
        };
        let x_class: Vec<usize> = xs
            .iter()
            .map(|x| ((x.abs() * beta).round() as usize).saturating_sub(1))
            .collect();
        let noise = p.noise_data_dbm();
        let sigma = p.shadowing_db;
        let half = (p.gauss_span_sigmas * sigma / p.db_step).round() as i64;
        let mut i_weights: Vec<f64> = (-half..=half)
            .map(|l| {
                let z = l as f64 * p.db_step / sigma;
                (-0.5 * z * z).exp()
            })
            .collect();
        let wsum: f64 = i_weights.iter().sum();
        i_weights.iter_mut().for_each(|x| *x /= wsum);
        let noise_mw = 10f64.powf(noise / 10.0);
        let mut ys = Vec::with_capacity(k.max(0) as usize * i_weights.len());
        for c in 1..=k.max(0) {
            let mu_i = p.mean_rx_dbm(c as f64 / beta);
            for l in -half..=half {
                let i_dbm = mu_i + l as f64 * p.db_step;
                ys.push(10.0 * (10f64.powf(i_dbm / 10.0) + noise_mw).log10());
            }
        }

        let inter = Intermediates {
            beta,
            n,
            n_c,
            spsr,
            r0,
            ne2,
            na2,
            cbr,
            alpha,
            ne3: b3.map_or(0.0, |b| b.ne),
            na3: b3.map_or(0.0, |b| b.na),
            theta3_dbm: b3.map_or(psen, |b| b.theta),
            branch3: b3.is_some(),
        };
        Ok(Cv2xModel {
            p,
            inter,
            noise,
            r,
            xs,
            x_class,
            ys,
            i_weights,
            b2,
            b3,
        })
    }

    /// The distance-independent intermediates (CV2X.md §6 checks).
    pub fn intermediates(&self) -> &Intermediates {
        &self.inter
    }

    /// The parameters the model was built with.
    pub fn params(&self) -> &Cv2xParams {
        &self.p
    }

    /// Same-resource probability p_same(D) of a branch (CV2X.md §5 f).
    fn p_same(&self, b: &Branch, d: usize) -> f64 {
        if b.na <= 0.0 {
            return 1.0;
        }
        let n = self.inter.n;
        let rd = self.r.get(d).copied().unwrap_or(0.0);
        let base = b.ne * b.ne / n;
        let ce = if self.inter.spsr > 0.0 && self.inter.r0 > 0.0 {
            base + (rd / self.inter.r0)
                * (self.inter.beta * b.ne * self.inter.r0 / self.inter.spsr - base)
        } else {
            base
        };
        let ca = n - 2.0 * b.ne + ce;
        (ca / (b.na * b.na)).clamp(0.0, 1.0)
    }

    /// The four terms at distance `d` (m).
    pub fn terms(&self, d: f64) -> Terms {
        let p = &self.p;
        let d = d.abs();
        let mu_s = p.mean_rx_dbm(d);
        let d_sen = 1.0 - p.psr(mu_s, p.sensing_threshold_dbm);
        let d_hd = p.d_hd();
        let Some(g) = SumOverS::new(p, mu_s) else {
            // No received power above P_sen on the grid: every packet is a
            // sensing error; dPRO = 1 by convention, no collision term.
            return Terms {
                d_hd,
                d_sen,
                d_pro: 1.0,
                d_col: 0.0,
                d_col2: 0.0,
                d_col3: 0.0,
            };
        };
        let d_pro = g.eval(self.noise);
        let nw = self.i_weights.len();
        let classes = self.ys.len() / nw.max(1);
        let table = g.table();
        let p_int: Vec<f64> = (0..classes)
            .map(|c| {
                if d_pro >= 1.0 {
                    return 0.0;
                }
                let ys = &self.ys[c * nw..(c + 1) * nw];
                let p_sinr: f64 = ys
                    .iter()
                    .zip(&self.i_weights)
                    .map(|(&y, &w)| w * table.eval(y))
                    .sum();
                ((p_sinr - d_pro) / (1.0 - d_pro)).clamp(0.0, 1.0)
            })
            .collect();
        let keep = 1.0 - 1.0 / p.reservation_tau;
        let mut prod2 = 1.0;
        let mut prod3 = 1.0;
        for (x, &c) in self.xs.iter().zip(&self.x_class) {
            let pi = p_int[c];
            if pi == 0.0 {
                continue;
            }
            let dd = (x - d).abs().round();
            let di = dd as usize;
            let mu = p.mean_rx_dbm(dd);
            let ps2 = 1.0 - keep * p.psr(mu, self.b2.theta);
            prod2 *= 1.0 - ps2 * self.p_same(&self.b2, di) * pi;
            if let Some(b3) = &self.b3 {
                let ps3 = 1.0 - keep * p.psr(mu, b3.theta);
                prod3 *= 1.0 - ps3 * self.p_same(b3, di) * pi;
            }
        }
        let d_col2 = 1.0 - prod2;
        let d_col3 = if self.b3.is_some() { 1.0 - prod3 } else { 0.0 };
        let a = self.inter.alpha;
        let d_col = a * d_col2 + (1.0 - a) * d_col3;
        Terms {
            d_hd,
            d_sen,
            d_pro,
            d_col,
            d_col2,
            d_col3,
        }
    }

    /// The PDR row at distance `d` (m).
    pub fn row(&self, d: f64) -> PdrRow {
        self.terms(d).row(d)
    }

    /// The sensing success 1 - dSEN(d) (used to extend a table smoothly).
    pub fn sensing_success(&self, d: f64) -> f64 {
        self.p
            .psr(self.p.mean_rx_dbm(d), self.p.sensing_threshold_dbm)
    }
}

/// The received-power grid of one distance: S ~ N(mu_S, sigma^2) truncated
/// to S >= P_sen on the dB grid, with prefix sums of the weights w_j and of
/// w_j s_j, so that G(Y) = sum_j w_j BLER(s_j - Y) costs one pass over the
/// BLER segments.
struct SumOverS<'a> {
    p: &'a Cv2xParams,
    lo: f64,
    step: f64,
    /// Number of grid points.
    m: usize,
    /// P0[j] = sum_{i<j} w_i.
    p0: Vec<f64>,
    /// P1[j] = sum_{i<j} w_i s_i.
    p1: Vec<f64>,
}

impl<'a> SumOverS<'a> {
    fn new(p: &'a Cv2xParams, mu_s: f64) -> Option<Self> {
        let sigma = p.shadowing_db;
        let span = p.gauss_span_sigmas * sigma;
        let step = p.db_step;
        let lo = p.sensing_threshold_dbm.max(mu_s - span);
        let hi = mu_s + span;
        if lo > hi {
            return None;
        }
        let m = ((hi - lo) / step + 1e-9).floor() as usize + 1;
        let mut p0 = Vec::with_capacity(m + 1);
        let mut p1 = Vec::with_capacity(m + 1);
        let (mut a, mut b) = (0.0, 0.0);
        p0.push(0.0);
        p1.push(0.0);
        for j in 0..m {
            let s = lo + j as f64 * step;
            let z = (s - mu_s) / sigma;
            let w = (-0.5 * z * z).exp();
            a += w;
            b += w * s;
            p0.push(a);
            p1.push(b);
        }
        let total = a;
        p0.iter_mut().for_each(|x| *x /= total);
        p1.iter_mut().for_each(|x| *x /= total);
        Some(SumOverS {
            p,
            lo,
            step,
            m,
            p0,
            p1,
        })
    }

    /// Number of grid points s_j <= t.
    fn count_le(&self, t: f64) -> usize {
        let c = ((t - self.lo) / self.step).floor() + 1.0;
        if c <= 0.0 {
            0
        } else {
            (c as usize).min(self.m)
        }
    }

    /// G(Y) as intercept and slope in Y, for the index ranges Y falls in.
    fn linear_at(&self, y: f64) -> (f64, f64) {
        let k = &self.p.bler_sinr_db;
        let v = &self.p.bler;
        let last = k.len() - 1;
        let mut c_prev = self.count_le(y + k[0]);
        // s_j - Y <= k0: BLER = v0.
        let mut intercept = v[0] * self.p0[c_prev];
        let mut slope = 0.0;
        for i in 0..last {
            let c = self.count_le(y + k[i + 1]);
            let w = self.p0[c] - self.p0[c_prev];
            if w != 0.0 {
                let ws = self.p1[c] - self.p1[c_prev];
                let g = (v[i + 1] - v[i]) / (k[i + 1] - k[i]);
                // sum w_j (v_i + g (s_j - Y - k_i))
                intercept += (v[i] - g * k[i]) * w + g * ws;
                slope -= g * w;
            }
            c_prev = c;
        }
        intercept += self.p.bler_above * (self.p0[self.m] - self.p0[c_prev]);
        (intercept, slope)
    }

    /// G(Y) evaluated directly.
    fn eval(&self, y: f64) -> f64 {
        let (a, b) = self.linear_at(y);
        a + b * y
    }

    /// G tabulated per grid interval (exact: see the module doc).
    fn table(&self) -> GTable {
        let k = &self.p.bler_sinr_db;
        let step = self.step;
        let k_first = (k[0] / step).round() as i64;
        let k_last = (k[k.len() - 1] / step).round() as i64;
        // Kinks at Y = lo + (j - n_k) step, j in 0..m; one interval margin.
        let m_min = -k_last - 1;
        let m_max = self.m as i64 - k_first + 1;
        let base = self.lo + m_min as f64 * step;
        let coef: Vec<(f64, f64)> = (0..(m_max - m_min))
            .map(|i| self.linear_at(base + (i as f64 + 0.5) * step))
            .collect();
        GTable {
            base,
            step,
            coef,
            below: self.p.bler_above,
            above: self.p.bler[0],
        }
    }
}

/// G(Y) as one linear piece per grid interval.
struct GTable {
    base: f64,
    step: f64,
    coef: Vec<(f64, f64)>,
    /// G for Y below the table: every SINR above the last knot.
    below: f64,
    /// G for Y above the table: every SINR at or below the first knot.
    above: f64,
}

impl GTable {
    #[inline]
    fn eval(&self, y: f64) -> f64 {
        let t = (y - self.base) / self.step;
        if t < 0.0 {
            return self.below;
        }
        let i = t as usize;
        match self.coef.get(i) {
            Some(&(a, b)) => a + b * y,
            None => self.above,
        }
    }
}

/// p_SINR at distance `d` for an interferer at `x_i` as the literal double
/// sum of CV2X.md §6 (S on the truncated grid, I on mu_I +- span), without
/// the tabulation of [`Cv2xModel`]: the test oracle and benchmark baseline.
pub fn p_sinr_direct(p: &Cv2xParams, d: f64, x_i: f64) -> f64 {
    let sigma = p.shadowing_db;
    let span = p.gauss_span_sigmas * sigma;
    let step = p.db_step;
    let mu_s = p.mean_rx_dbm(d);
    let lo = p.sensing_threshold_dbm.max(mu_s - span);
    let hi = mu_s + span;
    if lo > hi {
        return 1.0;
    }
    let m = ((hi - lo) / step + 1e-9).floor() as usize + 1;
    let s_pts: Vec<(f64, f64)> = (0..m)
        .map(|j| {
            let s = lo + j as f64 * step;
            let z = (s - mu_s) / sigma;
            (s, (-0.5 * z * z).exp())
        })
        .collect();
    let sw: f64 = s_pts.iter().map(|x| x.1).sum();
    let half = (span / step).round() as i64;
    let mu_i = p.mean_rx_dbm(x_i);
    let noise_mw = 10f64.powf(p.noise_data_dbm() / 10.0);
    let i_pts: Vec<(f64, f64)> = (-half..=half)
        .map(|l| {
            let z = l as f64 * step / sigma;
            let i_dbm = mu_i + l as f64 * step;
            (
                10.0 * (10f64.powf(i_dbm / 10.0) + noise_mw).log10(),
                (-0.5 * z * z).exp(),
            )
        })
        .collect();
    let iw: f64 = i_pts.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for &(y, wi) in &i_pts {
        let mut inner = 0.0;
        for &(s, ws) in &s_pts {
            inner += ws * p.bler_at(s - y);
        }
        acc += wi * inner;
    }
    acc / (sw * iw)
}

/// dPRO at distance `d` as the literal sum (test oracle).
pub fn d_pro_direct(p: &Cv2xParams, d: f64) -> f64 {
    let sigma = p.shadowing_db;
    let span = p.gauss_span_sigmas * sigma;
    let mu_s = p.mean_rx_dbm(d);
    let lo = p.sensing_threshold_dbm.max(mu_s - span);
    let hi = mu_s + span;
    if lo > hi {
        return 1.0;
    }
    let m = ((hi - lo) / p.db_step + 1e-9).floor() as usize + 1;
    let noise = p.noise_data_dbm();
    let (mut a, mut w) = (0.0, 0.0);
    for j in 0..m {
        let s = lo + j as f64 * p.db_step;
        let z = (s - mu_s) / sigma;
        let wj = (-0.5 * z * z).exp();
        a += wj * p.bler_at(s - noise);
        w += wj;
    }
    a / w
}

/// The PDR curve at `distances` for density `beta` (veh/m). Invalid
/// parameters or beta give an empty vector; use [`try_pdr_curve`] for the
/// error.
pub fn pdr_curve(params: &Cv2xParams, beta: f64, distances: &[f64]) -> Vec<PdrRow> {
    try_pdr_curve(params, beta, distances).unwrap_or_default()
}

/// [`pdr_curve`] with the construction error.
pub fn try_pdr_curve(
    params: &Cv2xParams,
    beta: f64,
    distances: &[f64],
) -> Result<Vec<PdrRow>, ChannelError> {
    let m = Cv2xModel::new(params, beta)?;
    Ok(distances.iter().map(|&d| m.row(d)).collect())
}

/// The report of `v2xfuse pdr`: serialises exactly as
/// `{"beta": f, "rows": [{"distance_m": f, "pdr": f, "hd": f, "sen": f,
/// "pro": f, "col": f}, ...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PdrReport {
    /// Density beta, veh/m.
    pub beta: f64,
    /// One row per distance.
    pub rows: Vec<PdrRow>,
}

impl PdrReport {
    /// The curve on a `step_m` grid from 0 to `max_m` (the CLI: 25 m, 1000 m).
    pub fn compute(
        params: &Cv2xParams,
        beta: f64,
        step_m: f64,
        max_m: f64,
    ) -> Result<Self, ChannelError> {
        check("step_m", step_m, step_m > 0.0, "> 0")?;
        check("max_m", max_m, max_m >= 0.0, ">= 0")?;
        Ok(PdrReport {
            beta,
            rows: try_pdr_curve(params, beta, &distance_grid(step_m, max_m))?,
        })
    }

    /// A plain-text table (one row per distance, shares in columns).
    pub fn to_text(&self, power_dbm: f64) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# C-V2X Mode 4 PDR (CV2X.md): beta = {} veh/m, P_t = {} dBm",
            self.beta, power_dbm
        );
        let _ = writeln!(
            s,
            "{:>10} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "distance_m", "pdr", "hd", "sen", "pro", "col"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:>10.0} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
                r.distance_m, r.pdr, r.hd, r.sen, r.pro, r.col
            );
        }
        s
    }
}

/// Distances 0, step, 2 step, ... up to `max` inclusive.
pub fn distance_grid(step: f64, max: f64) -> Vec<f64> {
    let n = (max / step + 1e-9).floor() as usize;
    (0..=n).map(|i| i as f64 * step).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_loss_checks() {
        let p = Cv2xParams::default();
        for (x, want) in [
            (50.0, 81.83),
            (100.0, 87.85),
            (200.0, 95.59),
            (300.0, 102.64),
            (500.0, 111.51),
        ] {
            let pl = p.path_loss_db(x);
            assert!((pl - want).abs() < 0.006, "PL({x}) = {pl}, want {want}");
        }
        // x = max(|x|, 3) and symmetry.
        assert_eq!(p.path_loss_db(0.0), p.path_loss_db(3.0));
        assert_eq!(p.path_loss_db(-120.0), p.path_loss_db(120.0));
        // Breakpoint 177.3 m: the LOS formula switches there.
        let h: f64 = 1.5;
        let d_bp = 4.0 * h * h * 5.91e9 / SPEED_OF_LIGHT;
        assert!((d_bp - 177.3).abs() < 0.01);
        assert!((p.noise_data_dbm() - (-101.99)).abs() < 0.005);
        assert_eq!(p.resources(), 400.0);
    }

    #[test]
    fn bler_interpolation() {
        let p = Cv2xParams::default();
        assert_eq!(p.bler_at(-5.0), 1.0);
        assert_eq!(p.bler_at(0.0), 1.0);
        assert!((p.bler_at(1.0) - 0.95).abs() < 1e-12);
        assert!((p.bler_at(2.0) - 0.9).abs() < 1e-12);
        assert!((p.bler_at(5.0) - 0.55).abs() < 1e-12);
        assert!((p.bler_at(7.0) - 0.265).abs() < 1e-12);
        assert!((p.bler_at(15.0) - 0.004).abs() < 1e-12);
        assert!((p.bler_at(20.0) - 1e-3).abs() < 1e-15);
        assert_eq!(p.bler_at(20.05), 1e-4);
        assert_eq!(p.bler_at(40.0), 1e-4);
    }

    #[test]
    fn intermediates_beta_01() {
        let m = Cv2xModel::new(&Cv2xParams::default(), 0.1).unwrap();
        let i = m.intermediates();
        assert!((i.cbr - 0.2707).abs() < 5e-5, "CBR {}", i.cbr);
        assert!((i.alpha - 0.1413).abs() < 1e-4, "alpha {}", i.alpha);
        assert!((i.ne2 - 108.26).abs() < 5e-3, "Ne2 {}", i.ne2);
        assert!((i.ne3 - 204.32).abs() < 5e-3, "Ne3 {}", i.ne3);
        assert!(i.branch3);
        assert_eq!(i.theta3_dbm, -90.5, "no raise needed at beta 0.1");
    }

    #[test]
    fn excluded_hand_case() {
        let p = Cv2xParams::default();
        // h = 2.5: 2.5 + (1 - 1/397.5) + (1 - 2/397.5)
        let want = 2.5 + 2.0 - 3.0 / 397.5;
        assert!((p.excluded(2.5) - want).abs() < 1e-12);
        assert_eq!(p.excluded(0.0), 0.0);
        assert_eq!(p.excluded(450.0), 400.0);
    }

    #[test]
    fn tabulated_sum_equals_double_sum() {
        let p = Cv2xParams::default();
        for d in [0.0, 150.0, 420.0, 610.0] {
            let g = SumOverS::new(&p, p.mean_rx_dbm(d)).unwrap();
            assert!((g.eval(p.noise_data_dbm()) - d_pro_direct(&p, d)).abs() < 1e-12);
            let table = g.table();
            for x in [10.0, 35.0, -80.0, 333.3, 900.0] {
                let mu_i = p.mean_rx_dbm(x);
                let half = (p.gauss_span_sigmas * p.shadowing_db / p.db_step).round() as i64;
                let noise_mw = 10f64.powf(p.noise_data_dbm() / 10.0);
                let (mut acc, mut ws) = (0.0, 0.0);
                for l in -half..=half {
                    let z = l as f64 * p.db_step / p.shadowing_db;
                    let w = (-0.5 * z * z).exp();
                    let y = 10.0
                        * (10f64.powf((mu_i + l as f64 * p.db_step) / 10.0) + noise_mw).log10();
                    acc += w * table.eval(y);
                    ws += w;
                }
                let direct = p_sinr_direct(&p, d, x);
                assert!(
                    (acc / ws - direct).abs() < 1e-9,
                    "d {d} x {x}: {} vs {direct}",
                    acc / ws
                );
            }
        }
    }

    #[test]
    fn report_json_shape() {
        let r = PdrReport::compute(&Cv2xParams::default(), 0.06, 25.0, 1000.0).unwrap();
        assert_eq!(r.rows.len(), 41);
        let json = serde_json::to_string(&r).unwrap();
        assert!(
            json.starts_with(r#"{"beta":0.06,"rows":[{"distance_m":0.0,"pdr":"#),
            "{json}"
        );
        let i = json.find(r#"{"distance_m":25.0,"#).unwrap();
        let row_end = i + json[i..].find('}').unwrap();
        let row = &json[i..row_end];
        let order: Vec<usize> = [
            "\"distance_m\"",
            "\"pdr\"",
            "\"hd\"",
            "\"sen\"",
            "\"pro\"",
            "\"col\"",
        ]
        .iter()
        .map(|k| row.find(k).unwrap())
        .collect();
        assert!(order.windows(2).all(|w| w[0] < w[1]), "{row}");
        let v: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(v["rows"][40]["distance_m"], 1000.0);
        assert!(r.to_text(23.0).lines().count() == 43);
    }

    #[test]
    fn shares_sum_to_loss() {
        let m = Cv2xModel::new(&Cv2xParams::default(), 0.06).unwrap();
        let mut last = 1.0;
        for d in distance_grid(25.0, 1000.0) {
            let r = m.row(d);
            assert!((r.hd + r.sen + r.pro + r.col - (1.0 - r.pdr)).abs() < 1e-12);
            assert!(r.pdr <= last + 1e-9, "PDR falls with distance");
            last = r.pdr;
        }
    }
}
