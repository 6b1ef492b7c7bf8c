//! Packet delivery (docs/model.md §4.3): the [`ChannelModel`] interface, its
//! three models by name (`ideal`, `fixed-pdr`, `cv2x-mode4`), the
//! per-link Bernoulli draw [`delivered`] and the per-distance statistics
//! [`LinkStats`].

use rand::Rng;
use serde::{Deserialize, Serialize};

use ipc_types::{Cpm, GroundTruthFrame, VehicleState};
use v2x_common::rng::{Stream, stream_rng};

use crate::config::{LinkConfig, LinkKind};
use crate::cv2x::{Cv2xModel, PdrRow, distance_grid};
use crate::error::{ChannelError, check};

/// A packet delivery model: the probability that one CPM sent over a
/// transmitter-receiver distance reaches the receiver.
pub trait ChannelModel: Send + Sync {
    /// Packet delivery ratio at `distance_m` (>= 0), in 0..=1.
    fn pdr(&self, distance_m: f64) -> f64;
    /// The model's configuration name.
    fn name(&self) -> &'static str;
    /// For a bursty model (`channel.link.bursty`): the delivery probability
    /// split into the per-packet part and the collision-free part that is
    /// drawn once per reservation, with the reservation length in ticks.
    /// `None` (the default) for per-packet independent losses.
    fn bursty_split(&self, _distance_m: f64) -> Option<BurstySplit> {
        None
    }
}

/// PDR(d) = `per_packet` x `collision_free` for the bursty option: the
/// collision draw is reused for `reservation_ticks` ticks (CV2X.md §6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BurstySplit {
    /// (1 - dHD)(1 - dSEN)(1 - dPRO): drawn every packet.
    pub per_packet: f64,
    /// 1 - dCOL: drawn once per reservation of the link.
    pub collision_free: f64,
    /// Reservation length in ticks (round(tau)).
    pub reservation_ticks: u64,
}

/// Every packet arrives.
#[derive(Debug, Clone, Copy, Default)]
pub struct Ideal;

impl ChannelModel for Ideal {
    fn pdr(&self, _distance_m: f64) -> f64 {
        1.0
    }
    fn name(&self) -> &'static str {
        LinkKind::Ideal.name()
    }
}

/// Every packet arrives with one probability, whatever the distance.
#[derive(Debug, Clone, Copy)]
pub struct FixedPdr {
    /// The delivery probability.
    pub pdr: f64,
}

impl ChannelModel for FixedPdr {
    fn pdr(&self, _distance_m: f64) -> f64 {
        self.pdr
    }
    fn name(&self) -> &'static str {
        LinkKind::FixedPdr.name()
    }
}

/// The C-V2X Mode 4 model (CV2X.md) computed once on a distance grid and
/// interpolated linearly. Past the last grid point the PDR keeps falling
/// with the sensing term: PDR(d) = PDR(d_max) (1 - dSEN(d)) / (1 - dSEN(d_max)),
/// which is continuous at d_max and follows the dominant loss there
/// (CV2X.md §6).
#[derive(Debug, Clone)]
pub struct Cv2xTable {
    step: f64,
    rows: Vec<PdrRow>,
    model: Cv2xModel,
    tail_ref: f64,
    bursty: Option<u64>,
}

impl Cv2xTable {
    /// Computes the table for `beta` on `0..=max_distance_m` in steps of
    /// `step_m`.
    pub fn new(model: Cv2xModel, step_m: f64, max_distance_m: f64) -> Result<Self, ChannelError> {
        check("channel.link.grid_step_m", step_m, step_m > 0.0, "> 0")?;
        check(
            "channel.link.max_distance_m",
            max_distance_m,
            max_distance_m >= step_m,
            ">= grid_step_m",
        )?;
        let rows: Vec<PdrRow> = distance_grid(step_m, max_distance_m)
            .into_iter()
            .map(|d| model.row(d))
            .collect();
        let last = rows[rows.len() - 1].distance_m;
        let tail_ref = model.sensing_success(last);
        Ok(Cv2xTable {
            step: step_m,
            rows,
            model,
            tail_ref,
            bursty: None,
        })
    }

    /// Makes the collision term bursty: one collision draw per link and
    /// reservation of `reservation_ticks` ticks (`None`: independent).
    pub fn with_bursty(mut self, reservation_ticks: Option<u64>) -> Self {
        self.bursty = reservation_ticks.map(|t| t.max(1));
        self
    }

    /// The computed grid rows.
    pub fn rows(&self) -> &[PdrRow] {
        &self.rows
    }

    /// The underlying model (direct evaluation, intermediates).
    pub fn model(&self) -> &Cv2xModel {
        &self.model
    }
}

impl ChannelModel for Cv2xTable {
    fn pdr(&self, distance_m: f64) -> f64 {
        let d = distance_m.abs();
        let t = d / self.step;
        let i = t.floor() as usize;
        let n = self.rows.len();
        if i + 1 < n {
            let f = t - i as f64;
            let (a, b) = (self.rows[i].pdr, self.rows[i + 1].pdr);
            return a + f * (b - a);
        }
        let last = self.rows[n - 1];
        if d <= last.distance_m || self.tail_ref <= 0.0 {
            return if self.tail_ref <= 0.0 && d > last.distance_m {
                0.0
            } else {
                last.pdr
            };
        }
        (last.pdr * self.model.sensing_success(d) / self.tail_ref).clamp(0.0, last.pdr)
    }
    fn name(&self) -> &'static str {
        LinkKind::Cv2xMode4.name()
    }
    fn bursty_split(&self, distance_m: f64) -> Option<BurstySplit> {
        let reservation_ticks = self.bursty?;
        let d = distance_m.abs();
        let t = d / self.step;
        let i = t.floor() as usize;
        let pdr = self.pdr(d);
        // Per-packet part = pdr + col share (pdr = p (1 - dCOL), col = p dCOL),
        // interpolated like the PDR; past the table no collision split.
        let per_packet = if i + 1 < self.rows.len() {
            let f = t - i as f64;
            let (a, b) = (&self.rows[i], &self.rows[i + 1]);
            (a.pdr + a.col) + f * ((b.pdr + b.col) - (a.pdr + a.col))
        } else {
            pdr
        };
        let collision_free = if per_packet > 0.0 {
            (pdr / per_packet).clamp(0.0, 1.0)
        } else {
            1.0
        };
        Some(BurstySplit {
            per_packet,
            collision_free,
            reservation_ticks,
        })
    }
}

/// Builds the configured channel model for density `beta_veh_per_m`
/// (ignored unless the model is `cv2x-mode4`; an explicit `cfg.beta`
/// overrides it). The registry of link models by name.
pub fn channel_from_config(
    cfg: &LinkConfig,
    beta_veh_per_m: f64,
) -> Result<Box<dyn ChannelModel>, ChannelError> {
    cfg.validate()?;
    Ok(match cfg.model {
        LinkKind::Ideal => Box::new(Ideal),
        LinkKind::FixedPdr => Box::new(FixedPdr { pdr: cfg.fixed_pdr }),
        LinkKind::Cv2xMode4 => {
            let beta = cfg.beta.unwrap_or(beta_veh_per_m);
            let model = Cv2xModel::new(&cfg.cv2x, beta)?;
            let reservation = cfg.cv2x.reservation_tau.round() as u64;
            Box::new(
                Cv2xTable::new(model, cfg.grid_step_m, cfg.max_distance_m)?
                    .with_bursty(cfg.bursty.then_some(reservation)),
            )
        }
    })
}

/// Transmitter-receiver distance, m (footprint centres, road frame).
pub fn link_distance(tx: &VehicleState, rx: &VehicleState) -> f64 {
    (tx.x - rx.x).hypot(tx.y - rx.y)
}

/// The uniform draw of link (tx, rx) at `tick`: from
/// `stream_rng(run_seed, Stream::PacketLoss, (tx << 32) | rx, tick)`, the
/// same in every scenario (common random numbers, docs/model.md §6).
pub fn link_uniform(run_seed: u64, tick: u64, tx_id: u32, rx_id: u32) -> f64 {
    let entity = ((tx_id as u64) << 32) | rx_id as u64;
    stream_rng(run_seed, Stream::PacketLoss, entity, tick).random::<f64>()
}

/// Whether the CPM `tx` sends at `tick` reaches `rx` (docs/model.md §4.3): one
/// Bernoulli draw per (transmitter, receiver, tick), delivered iff
/// u < PDR(d) with u from [`link_uniform`]. A vehicle never receives its own
/// CPM (false when the ids are equal).
pub fn delivered(
    model: &dyn ChannelModel,
    run_seed: u64,
    tick: u64,
    tx: &VehicleState,
    rx: &VehicleState,
) -> bool {
    if tx.id == rx.id {
        return false;
    }
    let d = link_distance(tx, rx);
    if let Some(b) = model.bursty_split(d) {
        if link_uniform(run_seed, tick, tx.id, rx.id) >= b.per_packet {
            return false;
        }
        // The collision draw of the link's current reservation; reservations
        // of different transmitters are staggered by a per-transmitter phase.
        let period = b.reservation_ticks;
        let phase = v2x_common::rng::mix64(tx.id as u64) % period;
        let reservation = (tick + phase) / period;
        let entity = ((tx.id as u64) << 32) | rx.id as u64;
        let u: f64 = stream_rng(
            run_seed,
            Stream::PacketLoss,
            entity,
            (1 << 63) | reservation,
        )
        .random();
        return u < b.collision_free;
    }
    let p = model.pdr(d);
    if p >= 1.0 {
        return true;
    }
    link_uniform(run_seed, tick, tx.id, rx.id) < p
}

/// Looks vehicles up by id in one ground-truth frame (built once per tick).
#[derive(Debug, Clone)]
pub struct VehicleIndex<'a> {
    gt: &'a GroundTruthFrame,
    /// (id, index into the frame's vehicles), sorted by id.
    by_id: Vec<(u32, usize)>,
}

impl<'a> VehicleIndex<'a> {
    /// Indexes `gt`'s vehicles.
    pub fn new(gt: &'a GroundTruthFrame) -> Self {
        let mut by_id: Vec<(u32, usize)> = gt
            .vehicles()
            .iter()
            .enumerate()
            .map(|(i, v)| (v.id, i))
            .collect();
        by_id.sort_unstable();
        VehicleIndex { gt, by_id }
    }

    /// The indexed frame.
    pub fn frame(&self) -> &'a GroundTruthFrame {
        self.gt
    }

    /// The vehicle with `id`, if it is in the frame.
    pub fn get(&self, id: u32) -> Option<&'a VehicleState> {
        let k = self.by_id.binary_search_by_key(&id, |e| e.0).ok()?;
        self.gt.vehicles().get(self.by_id[k].1)
    }
}

/// The indices (into `cpms`) of the CPMs that reach receiver `rx_id` at
/// `tick`, recording every link in `stats`. Positions are the true ones of
/// `vehicles`. CPMs whose transmitter is not in the frame (or is the
/// receiver) are not links and are skipped (not counted).
pub fn deliver_to(
    model: &dyn ChannelModel,
    run_seed: u64,
    tick: u64,
    vehicles: &VehicleIndex<'_>,
    rx_id: u32,
    cpms: &[&Cpm],
    stats: &mut LinkStats,
) -> Vec<usize> {
    let Some(rx) = vehicles.get(rx_id) else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (i, cpm) in cpms.iter().enumerate() {
        let Some(tx) = vehicles.get(cpm.transmitter_id) else {
            continue;
        };
        if tx.id == rx.id {
            continue;
        }
        let ok = delivered(model, run_seed, tick, tx, rx);
        stats.record(link_distance(tx, rx), ok);
        if ok {
            out.push(i);
        }
    }
    out
}

/// Sent and received CPMs per distance bin (default 50 m, docs/model.md §7's
/// measured PDR per bin); mergeable over receivers, ticks and runs.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    /// Bin width, m.
    pub bin_m: u32,
    /// Links attempted per bin (bin i covers [i bin_m, (i+1) bin_m)).
    pub sent: Vec<u64>,
    /// Links delivered per bin.
    pub received: Vec<u64>,
}

impl Default for LinkStats {
    fn default() -> Self {
        LinkStats::new(50)
    }
}

/// One bin of [`LinkStats::pdr_by_bin`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BinPdr {
    /// Lower edge, m.
    pub lo_m: f64,
    /// Upper edge, m.
    pub hi_m: f64,
    /// Links attempted.
    pub sent: u64,
    /// Links delivered.
    pub received: u64,
    /// received / sent (None for an empty bin).
    pub pdr: Option<f64>,
}

impl LinkStats {
    /// Empty statistics with bins of `bin_m` metres (at least 1).
    pub fn new(bin_m: u32) -> Self {
        LinkStats {
            bin_m: bin_m.max(1),
            sent: Vec::new(),
            received: Vec::new(),
        }
    }

    /// Records one link over `distance_m`.
    pub fn record(&mut self, distance_m: f64, delivered: bool) {
        let b = (distance_m.max(0.0) / self.bin_m as f64) as usize;
        if self.sent.len() <= b {
            self.sent.resize(b + 1, 0);
            self.received.resize(b + 1, 0);
        }
        self.sent[b] += 1;
        if delivered {
            self.received[b] += 1;
        }
    }

    /// Adds `other`'s counts; both must have the same bin width.
    pub fn merge(&mut self, other: &LinkStats) -> Result<(), ChannelError> {
        if other.bin_m != self.bin_m {
            return Err(ChannelError::OutOfRange {
                key: "LinkStats.bin_m",
                value: other.bin_m as f64,
                expected: "the same bin width as the statistics merged into",
            });
        }
        if self.sent.len() < other.sent.len() {
            self.sent.resize(other.sent.len(), 0);
            self.received.resize(other.sent.len(), 0);
        }
        for (i, (&s, &r)) in other.sent.iter().zip(&other.received).enumerate() {
            self.sent[i] += s;
            self.received[i] += r;
        }
        Ok(())
    }

    /// Total links attempted.
    pub fn total_sent(&self) -> u64 {
        self.sent.iter().sum()
    }

    /// Total links delivered.
    pub fn total_received(&self) -> u64 {
        self.received.iter().sum()
    }

    /// Measured PDR per bin.
    pub fn pdr_by_bin(&self) -> Vec<BinPdr> {
        let w = self.bin_m as f64;
        self.sent
            .iter()
            .zip(&self.received)
            .enumerate()
            .map(|(i, (&s, &r))| BinPdr {
                lo_m: i as f64 * w,
                hi_m: (i + 1) as f64 * w,
                sent: s,
                received: r,
                pdr: (s > 0).then(|| r as f64 / s as f64),
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cv2x::Cv2xParams;
    use bytemuck::Zeroable;

    fn veh(id: u32, x: f64) -> VehicleState {
        VehicleState {
            id,
            x,
            length: 4.5,
            width: 1.8,
            ..VehicleState::zeroed()
        }
    }

    #[test]
    fn ideal_and_fixed() {
        let mut cfg = LinkConfig {
            model: LinkKind::Ideal,
            ..Default::default()
        };
        let m = channel_from_config(&cfg, 0.06).unwrap();
        assert_eq!(m.name(), "ideal");
        assert!((0..100).all(|t| delivered(m.as_ref(), 1, t, &veh(1, 0.0), &veh(2, 900.0))));
        assert!(
            !delivered(m.as_ref(), 1, 0, &veh(1, 0.0), &veh(1, 0.0)),
            "no self-reception"
        );
        cfg.model = LinkKind::FixedPdr;
        cfg.fixed_pdr = 0.0;
        let m = channel_from_config(&cfg, 0.06).unwrap();
        assert!((0..100).all(|t| !delivered(m.as_ref(), 1, t, &veh(1, 0.0), &veh(2, 1.0))));
    }

    #[test]
    fn table_interpolates_and_extends() {
        let cfg = LinkConfig {
            grid_step_m: 25.0,
            beta: Some(0.1),
            ..Default::default()
        };
        let m = channel_from_config(&cfg, 0.06).unwrap();
        let direct = Cv2xModel::new(&Cv2xParams::default(), 0.1).unwrap();
        for d in [0.0, 25.0, 400.0, 1000.0] {
            assert!((m.pdr(d) - direct.row(d).pdr).abs() < 1e-12);
        }
        let mid = 0.5 * (direct.row(400.0).pdr + direct.row(425.0).pdr);
        assert!((m.pdr(412.5) - mid).abs() < 1e-12);
        // Past the grid: continuous and falling.
        let at = m.pdr(1000.0);
        assert!(m.pdr(1000.001) <= at && (m.pdr(1000.001) - at).abs() < 1e-6);
        assert!(m.pdr(1200.0) <= m.pdr(1100.0));
        assert!(m.pdr(5000.0) >= 0.0);
    }

    /// Delivered fraction per 50 m bin against the mean PDR of the bin's
    /// links, within 4 standard errors (binomial sampling error).
    #[test]
    fn delivered_fraction_matches_pdr() {
        let cfg = LinkConfig {
            grid_step_m: 25.0,
            ..Default::default()
        };
        let m = channel_from_config(&cfg, 0.06).unwrap();
        let mut stats = LinkStats::default();
        let nbins = 12;
        let mut expected = vec![0.0; nbins];
        let mut var = vec![0.0; nbins];
        let rx = veh(0, 0.0);
        let per_bin = 4000u32;
        for b in 0..nbins as u32 {
            for j in 0..per_bin {
                let d = b as f64 * 50.0 + (j as f64 + 0.5) * 50.0 / per_bin as f64;
                let tx = veh(1 + b * per_bin + j, d);
                let p = m.pdr(d);
                expected[b as usize] += p;
                var[b as usize] += p * (1.0 - p);
                stats.record(d, delivered(m.as_ref(), 42, 7, &tx, &rx));
            }
        }
        for (b, bin) in stats.pdr_by_bin().iter().enumerate() {
            let n = bin.sent as f64;
            assert_eq!(bin.sent, per_bin as u64);
            let want = expected[b] / n;
            let se = (var[b].max(1e-9)).sqrt() / n;
            let got = bin.pdr.unwrap();
            assert!(
                (got - want).abs() < 4.0 * se + 1e-9,
                "bin {b}: {got} vs {want} (se {se})"
            );
        }
    }

    /// Common random numbers: the same link draw in every model, so a
    /// delivery under a lower PDR implies one under a higher PDR.
    #[test]
    fn losses_nest_across_models() {
        let lo = FixedPdr { pdr: 0.5 };
        let hi = FixedPdr { pdr: 0.8 };
        let (mut n_lo, mut n_hi) = (0, 0);
        for t in 0..2000u64 {
            let (tx, rx) = (veh(3, 0.0), veh(9, 100.0));
            let a = delivered(&lo, 5, t, &tx, &rx);
            let b = delivered(&hi, 5, t, &tx, &rx);
            assert!(!a || b, "tick {t}");
            n_lo += a as u32;
            n_hi += b as u32;
        }
        // 2000 draws: binomial sd about 22 and 18.
        assert!((n_lo as f64 - 1000.0).abs() < 90.0, "{n_lo}");
        assert!((n_hi as f64 - 1600.0).abs() < 72.0, "{n_hi}");
        // Direction matters: (tx, rx) and (rx, tx) are different links.
        let same = (0..200u64)
            .filter(|&t| link_uniform(1, t, 3, 9) == link_uniform(1, t, 9, 3))
            .count();
        assert_eq!(same, 0);
    }

    #[test]
    fn deliver_to_counts_links_and_skips_self() {
        let mut gt: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        for (i, x) in [0.0, 30.0, 120.0].iter().enumerate() {
            gt.vehicles[i] = veh(i as u32 + 1, *x);
        }
        gt.count = 3;
        let mk = |tx: u32| {
            let mut c: Box<Cpm> = bytemuck::zeroed_box();
            c.transmitter_id = tx;
            c
        };
        let cpms = [mk(1), mk(2), mk(3), mk(77)];
        let refs: Vec<&Cpm> = cpms.iter().map(|c| c.as_ref()).collect();
        let index = VehicleIndex::new(&gt);
        let mut stats = LinkStats::default();
        let got = deliver_to(&Ideal, 1, 0, &index, 1, &refs, &mut stats);
        assert_eq!(got, vec![1, 2], "own CPM and unknown transmitter skipped");
        assert_eq!(
            (stats.sent.clone(), stats.received.clone()),
            (vec![1, 0, 1], vec![1, 0, 1])
        );
        assert!(deliver_to(&Ideal, 1, 0, &index, 99, &refs, &mut stats).is_empty());
    }

    /// Bursty option: same marginal PDR, but collision losses repeat over a
    /// reservation, so consecutive losses are more frequent than independent.
    #[test]
    fn bursty_keeps_pdr_and_correlates_losses() {
        let base = LinkConfig {
            grid_step_m: 25.0,
            beta: Some(0.3),
            ..Default::default()
        };
        let indep = channel_from_config(&base, 0.3).unwrap();
        let bursty = channel_from_config(
            &LinkConfig {
                bursty: true,
                ..base
            },
            0.3,
        )
        .unwrap();
        assert!(indep.bursty_split(400.0).is_none());
        let s = bursty.bursty_split(400.0).unwrap();
        assert!((s.per_packet * s.collision_free - bursty.pdr(400.0)).abs() < 1e-12);
        let p = bursty.pdr(400.0);
        let tx = veh(1, 0.0);
        let n_links = 3000u32;
        let (mut ok, mut both_lost, mut pairs) = (0u64, 0u64, 0u64);
        let (mut both_lost_indep, mut ok_indep) = (0u64, 0u64);
        for r in 0..n_links {
            let rx = veh(10 + r, 400.0);
            let mut prev: Option<(bool, bool)> = None;
            for t in 0..4u64 {
                let a = delivered(bursty.as_ref(), 3, t, &tx, &rx);
                let b = delivered(indep.as_ref(), 3, t, &tx, &rx);
                ok += a as u64;
                ok_indep += b as u64;
                if let Some((pa, pb)) = prev {
                    pairs += 1;
                    both_lost += (!pa && !a) as u64;
                    both_lost_indep += (!pb && !b) as u64;
                }
                prev = Some((a, b));
            }
        }
        let n = (n_links * 4) as f64;
        let se = (p * (1.0 - p) / n).sqrt();
        // Bursty draws are correlated within a link; 4 ticks per link at most
        // double the variance, so allow 4 sqrt(4) standard errors.
        assert!(
            (ok as f64 / n - p).abs() < 8.0 * se,
            "bursty {} vs {p}",
            ok as f64 / n
        );
        assert!((ok_indep as f64 / n - p).abs() < 4.0 * se);
        let q = 1.0 - p;
        let indep_rate = both_lost_indep as f64 / pairs as f64;
        let bursty_rate = both_lost as f64 / pairs as f64;
        assert!(
            (indep_rate - q * q).abs() < 4.0 * (q * q * (1.0 - q * q) / pairs as f64).sqrt() * 2.0
        );
        assert!(
            bursty_rate > indep_rate + 0.05,
            "bursty {bursty_rate} vs independent {indep_rate}"
        );
    }

    #[test]
    fn stats_merge() {
        let mut a = LinkStats::default();
        a.record(10.0, true);
        let mut b = LinkStats::default();
        b.record(120.0, false);
        b.record(10.0, false);
        a.merge(&b).unwrap();
        assert_eq!(a.sent, vec![2, 0, 1]);
        assert_eq!(a.received, vec![1, 0, 0]);
        assert!(a.merge(&LinkStats::new(25)).is_err());
        let json = serde_json::to_string(&a).unwrap();
        assert_eq!(serde_json::from_str::<LinkStats>(&json).unwrap(), a);
    }
}
