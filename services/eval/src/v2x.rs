//! V2X statistics per noise level (docs/model.md §7 last bullet): CAVs
//! perceiving each object, CPMs received per object, measured PDR per bin.

use ipc_types::{GroundTruthFrame, TruthLabels};
use serde::{Deserialize, Serialize};

use crate::config::EvalConfig;
use crate::scenario::TickError;

/// One tick of the V2X statistics for the ego.
#[derive(Debug, Clone, Copy)]
pub struct V2xTickInput<'a> {
    /// Ground truth of the tick.
    pub gt: &'a GroundTruthFrame,
    /// The ego's vehicle id.
    pub ego_id: u32,
    /// Truth ids of each CAV's (other than the ego) output this tick.
    pub cav_view_labels: &'a [&'a TruthLabels],
    /// Truth ids of the objects of each CPM the ego received this tick.
    pub received_cpm_labels: &'a [&'a TruthLabels],
    /// Every CPM sent towards the ego this tick: distance and whether it
    /// arrived.
    pub links: &'a [LinkSample],
}

/// One CPM transmission towards the ego.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkSample {
    /// Transmitter-receiver distance, m.
    pub distance_m: f64,
    /// Whether the CPM arrived.
    pub received: bool,
}

/// Accumulated V2X statistics (integer counts only: exact merges).
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
pub struct V2xAccumulator {
    /// Ticks evaluated.
    pub ticks: u64,
    /// Ticks that could not be evaluated (ego missing).
    pub invalid_ticks: u64,
    object_ticks: u64,
    cav_views: u64,
    cpm_views: u64,
    sent: Vec<u64>,
    received: Vec<u64>,
    sent_beyond: u64,
    received_beyond: u64,
}

/// Counts, per list, the truths of `ids` (sorted ids of the region's
/// truths) that the list contains at least once; `pos_of(id)` is the
/// position of `id` in `ids` (`ids.binary_search(id).ok()`).
fn count_views<'l>(
    lists: impl IntoIterator<Item = &'l TruthLabels>,
    stamp: &mut [usize],
    pos_of: impl Fn(u32) -> Option<usize>,
) -> u64 {
    let mut n = 0;
    for (k, l) in lists.into_iter().enumerate() {
        for &id in l.labels() {
            if let Some(pos) = pos_of(id)
                && stamp[pos] != k
            {
                stamp[pos] = k;
                n += 1;
            }
        }
    }
    n
}

/// Working buffers of the V2X statistics, kept by the caller from tick to
/// tick (cleared before use: the same counts as fresh buffers).
#[derive(Debug, Default)]
pub struct V2xScratch {
    ids: Vec<u32>,
    stamp: Vec<usize>,
    /// Position in `ids` by id (`u32::MAX`: none); every entry is
    /// `u32::MAX` between ticks (the entries set are reset after use).
    table: Vec<u32>,
}

impl V2xAccumulator {
    /// Adds one tick; a tick without the ego is counted in `invalid_ticks`.
    pub fn add_tick(&mut self, cfg: &EvalConfig, t: &V2xTickInput) {
        if self.try_add_tick(cfg, t).is_err() {
            self.invalid_ticks += 1;
        }
    }

    /// Adds one tick; on error nothing is added.
    pub fn try_add_tick(&mut self, cfg: &EvalConfig, t: &V2xTickInput) -> Result<(), TickError> {
        self.try_add_parts(
            cfg,
            t.gt,
            t.ego_id,
            t.cav_view_labels.iter().copied(),
            t.received_cpm_labels.iter().copied(),
            t.links.iter().copied(),
            &mut V2xScratch::default(),
        )
    }

    /// [`Self::try_add_tick`] on the parts of a [`V2xTickInput`] given as
    /// iterators (the pipeline passes its CPM labels and link samples
    /// without collecting them) and with the buffers in `s`: the same
    /// counts.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn try_add_parts<'l>(
        &mut self,
        cfg: &EvalConfig,
        gt: &GroundTruthFrame,
        ego_id: u32,
        cav_view_labels: impl IntoIterator<Item = &'l TruthLabels>,
        received_cpm_labels: impl IntoIterator<Item = &'l TruthLabels>,
        links: impl IntoIterator<Item = LinkSample>,
        s: &mut V2xScratch,
    ) -> Result<(), TickError> {
        let vehicles = gt.vehicles();
        let ego = vehicles
            .iter()
            .find(|v| v.id == ego_id)
            .ok_or(TickError::EgoMissing {
                ego_id,
                count: vehicles.len(),
            })?;
        // Every ground-truth vehicle within the region (the ego excluded).
        let ids = &mut s.ids;
        ids.clear();
        ids.extend(
            vehicles
                .iter()
                .filter(|v| v.id != ego_id && (v.x - ego.x).hypot(v.y - ego.y) < cfg.region_m)
                .map(|v| v.id),
        );
        ids.sort_unstable();
        ids.dedup();
        self.ticks += 1;
        self.object_ticks += ids.len() as u64;
        let stamp = &mut s.stamp;
        stamp.clear();
        stamp.resize(ids.len(), usize::MAX);
        // The position of an id in `ids`: a dense table when the ids are
        // small (the world's numbering), else by bisection; the same
        // position either way (the ids are distinct).
        const NONE: u32 = u32::MAX;
        let max = ids.last().copied().unwrap_or(0) as usize;
        if max < 4 * ids.len() + 1024 {
            let table = &mut s.table;
            if table.len() <= max {
                table.resize(max + 1, NONE);
            }
            for (pos, &id) in ids.iter().enumerate() {
                table[id as usize] = pos as u32;
            }
            let pos_of = |id: u32| {
                table
                    .get(id as usize)
                    .filter(|&&p| p != NONE)
                    .map(|&p| p as usize)
            };
            self.cav_views += count_views(cav_view_labels, stamp, pos_of);
            stamp.fill(usize::MAX);
            self.cpm_views += count_views(received_cpm_labels, stamp, pos_of);
            for &id in ids.iter() {
                table[id as usize] = NONE;
            }
        } else {
            let pos_of = |id: u32| ids.binary_search(&id).ok();
            self.cav_views += count_views(cav_view_labels, stamp, pos_of);
            stamp.fill(usize::MAX);
            self.cpm_views += count_views(received_cpm_labels, stamp, pos_of);
        }
        let nb = cfg.n_bins();
        if self.sent.len() < nb {
            self.sent.resize(nb, 0);
            self.received.resize(nb, 0);
        }
        let bins = cfg.bins();
        for l in links {
            match bins.bin_of(l.distance_m) {
                Some(b) => {
                    self.sent[b] += 1;
                    self.received[b] += u64::from(l.received);
                }
                None => {
                    self.sent_beyond += 1;
                    self.received_beyond += u64::from(l.received);
                }
            }
        }
        Ok(())
    }

    /// Adds everything `other` accumulated (exact, order-independent).
    pub fn merge(&mut self, other: &V2xAccumulator) {
        self.ticks += other.ticks;
        self.invalid_ticks += other.invalid_ticks;
        self.object_ticks += other.object_ticks;
        self.cav_views += other.cav_views;
        self.cpm_views += other.cpm_views;
        let n = self.sent.len().max(other.sent.len());
        self.sent.resize(n, 0);
        self.received.resize(n, 0);
        for (k, (&s, &r)) in other.sent.iter().zip(&other.received).enumerate() {
            self.sent[k] += s;
            self.received[k] += r;
        }
        self.sent_beyond += other.sent_beyond;
        self.received_beyond += other.received_beyond;
    }

    /// The statistics (denominators of 0 give 0, with the count alongside).
    pub fn finish(&self, cfg: &EvalConfig) -> V2xMetrics {
        let ratio = |a: u64, b: u64| if b > 0 { a as f64 / b as f64 } else { 0.0 };
        let pdr = (0..cfg.n_bins())
            .map(|k| {
                let sent = self.sent.get(k).copied().unwrap_or(0);
                let received = self.received.get(k).copied().unwrap_or(0);
                PdrBin {
                    bin_m: cfg.bin_edges(k),
                    pdr: ratio(received, sent),
                    sent,
                    received,
                }
            })
            .collect();
        V2xMetrics {
            cavs_per_object: ratio(self.cav_views, self.object_ticks),
            cpms_per_object: ratio(self.cpm_views, self.object_ticks),
            pdr,
            object_ticks: self.object_ticks,
            sent_beyond: self.sent_beyond,
            received_beyond: self.received_beyond,
            ticks: self.ticks,
            invalid_ticks: self.invalid_ticks,
        }
    }
}

/// Measured PDR of one distance bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PdrBin {
    /// Bin edges `[lo, hi)`, m (transmitter-ego distance).
    pub bin_m: [f64; 2],
    /// `received / sent` (0 when `sent` is 0).
    pub pdr: f64,
    /// CPMs sent towards the ego from this distance.
    pub sent: u64,
    /// Of those, received.
    pub received: u64,
}

/// V2X statistics of one noise level; the campaign adds `"noise"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct V2xMetrics {
    /// Mean over (truth in the region, tick) of the number of CAVs other
    /// than the ego whose output contains the truth (zeros included).
    pub cavs_per_object: f64,
    /// Mean over (truth in the region, tick) of the number of CPMs received
    /// by the ego that contain it.
    pub cpms_per_object: f64,
    /// Measured PDR per bin.
    pub pdr: Vec<PdrBin>,
    /// (truth, tick) pairs averaged over.
    pub object_ticks: u64,
    /// CPMs sent from beyond the last bin.
    pub sent_beyond: u64,
    /// Of those, received.
    pub received_beyond: u64,
    /// Ticks evaluated.
    pub ticks: u64,
    /// Ticks that could not be evaluated.
    pub invalid_ticks: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::tests::{EGO, gt};

    fn labels(ids: &[u32]) -> Box<TruthLabels> {
        let mut l = bytemuck::zeroed_box::<TruthLabels>();
        l.truth_ids[..ids.len()].copy_from_slice(ids);
        l.count = ids.len() as u32;
        l
    }

    #[test]
    fn views_are_counted_once_per_list_and_only_in_the_region() {
        // Truths 1 and 2 in the region, 3 outside (600 m).
        let g = gt(&[
            (1, 10.0, 0.0, 0.0, 0.0),
            (2, -300.0, 0.0, 0.0, 0.0),
            (3, 600.0, 0.0, 0.0, 0.0),
        ]);
        // CAV A sees 1 twice (a split cluster) and 3; CAV B sees 1 and 2;
        // one CPM received (from B); the ego id in a list is not a truth.
        let a = labels(&[1, 1, 3, ipc_types::NO_TRUTH]);
        let b = labels(&[1, 2, EGO]);
        let cavs = [&*a, &*b];
        let cpms = [&*b];
        let links = [
            LinkSample {
                distance_m: 10.0,
                received: true,
            },
            LinkSample {
                distance_m: 49.0,
                received: false,
            },
            LinkSample {
                distance_m: 50.0,
                received: true,
            },
            LinkSample {
                distance_m: 700.0,
                received: false,
            },
        ];
        let cfg = EvalConfig::default();
        let mut acc = V2xAccumulator::default();
        acc.add_tick(
            &cfg,
            &V2xTickInput {
                gt: &g,
                ego_id: EGO,
                cav_view_labels: &cavs,
                received_cpm_labels: &cpms,
                links: &links,
            },
        );
        let m = acc.finish(&cfg);
        // (truth 1: A, B = 2; truth 2: B = 1) / 2 objects.
        assert_eq!(m.object_ticks, 2);
        assert!((m.cavs_per_object - 1.5).abs() < 1e-12);
        assert!((m.cpms_per_object - 1.0).abs() < 1e-12);
        assert_eq!((m.pdr[0].sent, m.pdr[0].received), (2, 1));
        assert_eq!(m.pdr[0].pdr, 0.5);
        assert_eq!(m.pdr[1].pdr, 1.0);
        assert_eq!((m.pdr[2].sent, m.pdr[2].pdr), (0, 0.0));
        assert_eq!(m.sent_beyond, 1);
        // Merge is exact and order-independent.
        let mut two = acc.clone();
        two.merge(&acc);
        let m2 = two.finish(&cfg);
        assert_eq!(m2.cavs_per_object, m.cavs_per_object);
        assert_eq!(m2.object_ticks, 4);
        let v = serde_json::to_value(&m).unwrap();
        assert!(v["cavs_per_object"].is_number() && v["pdr"][0]["bin_m"].is_array());
    }

    /// The parts entry with one scratch reused over ticks of different
    /// region sizes counts exactly what `add_tick` counts with fresh
    /// buffers (the stamps of a larger earlier tick must not leak).
    #[test]
    fn reused_scratch_counts_like_fresh_buffers() {
        let cfg = EvalConfig::default();
        let (mut fresh, mut reused) = (V2xAccumulator::default(), V2xAccumulator::default());
        let mut s = V2xScratch::default();
        for k in 0..12u32 {
            let n = [40u32, 3, 0, 25, 1, 60][k as usize % 6];
            let mut others: Vec<_> = (0..n)
                .map(|i| (100 + i, f64::from(i * 37 % 900) - 450.0, 0.0, 0.0, 0.0))
                .collect();
            let mut ids: Vec<u32> = (0..n)
                .filter(|i| (i + k) % 3 != 0)
                .map(|i| 100 + i)
                .collect();
            if k % 5 == 4 {
                // a huge id: the bisection path
                others.push((3_000_000, 5.0, 0.0, 0.0, 0.0));
                ids.push(3_000_000);
            }
            let g = gt(&others);
            let (a, b) = (labels(&ids), labels(&ids[ids.len() / 2..]));
            let cavs = [&*a, &*b, &*a];
            let cpms = [&*b];
            let links = [LinkSample {
                distance_m: f64::from(k * 50),
                received: k % 2 == 0,
            }];
            let ego_id = if k == 7 { 9999 } else { EGO };
            let t = V2xTickInput {
                gt: &g,
                ego_id,
                cav_view_labels: &cavs,
                received_cpm_labels: &cpms,
                links: &links,
            };
            fresh.add_tick(&cfg, &t);
            let r = reused.try_add_parts(
                &cfg,
                t.gt,
                t.ego_id,
                cavs.iter().copied(),
                cpms.iter().copied(),
                links.iter().copied(),
                &mut s,
            );
            if r.is_err() {
                reused.invalid_ticks += 1;
            }
        }
        assert_eq!(reused, fresh);
        assert!(fresh.invalid_ticks == 1 && fresh.cav_views > 0 && fresh.cpm_views > 0);
    }
}
