//! A mergeable log-linear histogram of distances for exact-count,
//! bounded-memory percentiles (the localisation error of docs/model.md §7).
//!
//! Values are stored as integer micrometres in buckets of the HdrHistogram
//! kind with 12 significant bits: values below 4096 µm (4.096 mm) each have
//! their own bucket (exact to the µm); above, a bucket spans at most 1/2048
//! of its lower edge, and the reported value is the bucket's midpoint, so a
//! percentile is within 2.5e-4 (0.025 %) relative of the exact sample
//! percentile (plus the 0.5 µm rounding). Memory grows with the LARGEST
//! value only (about 2048 buckets per doubling: 35 000 buckets, 280 KiB, for
//! 100 m), never with the number of samples; counts are `u64`, so merging is
//! exact and order-independent.

use serde::{Deserialize, Serialize};

const SUB_BITS: u32 = 12;
const SUB: u64 = 1 << SUB_BITS;
const HALF: u64 = SUB / 2;
/// Largest stored value, µm (2^50 µm = 1.1e9 m); larger values saturate.
const MAX_UM: u64 = (1 << 50) - 1;

fn index(v: u64) -> usize {
    if v < SUB {
        v as usize
    } else {
        let e = 63 - v.leading_zeros(); // >= SUB_BITS
        let shift = e - (SUB_BITS - 1);
        let sub = v >> shift; // in [HALF, SUB)
        (SUB + u64::from(e - SUB_BITS) * HALF + (sub - HALF)) as usize
    }
}

/// `(lower edge, width)` of bucket `idx`, µm.
/// Bucket of a (non-NaN) distance in metres: micrometres, rounded, clamped
/// to [0, MAX_UM]. At most `index(MAX_UM)` (~84k: fits a u32).
fn bucket_of(d_m: f64) -> usize {
    // `(d_m * 1e6).round().clamp(0, MAX_UM)` without the libm call `round`
    // compiles to on baseline x86-64: truncate, then compare the exact
    // fraction (`v - t` is exact below 2^52; larger and infinite values
    // saturate the cast and clamp to MAX_UM, negatives give 0).
    let v = d_m * 1e6;
    if v.is_nan() || v <= 0.0 {
        return 0;
    }
    let t = v as u64;
    let um = if t >= MAX_UM {
        MAX_UM
    } else {
        (t + u64::from(v - t as f64 >= 0.5)).min(MAX_UM)
    };
    index(um)
}

fn bucket(idx: usize) -> (u64, u64) {
    let idx = idx as u64;
    if idx < SUB {
        (idx, 1)
    } else {
        let k = idx - SUB;
        let e = k / HALF + u64::from(SUB_BITS);
        let shift = e - u64::from(SUB_BITS - 1);
        ((HALF + k % HALF) << shift, 1 << shift)
    }
}

/// Distance histogram (see the module doc for its accuracy).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(from = "SparseBuckets", into = "SparseBuckets")]
pub struct DistanceHistogram {
    counts: Vec<u64>,
    /// Bucket indices recorded by [`DistanceHistogram::record_all`] and not
    /// yet added to `counts` (counted in `total` already). Every reader
    /// sees `counts` plus these ([`DistanceHistogram::effective`]).
    pending: Vec<u32>,
    total: u64,
}

/// Pending bucket indices held before they are added (64 KiB).
const PENDING_MAX: usize = 1 << 14;

/// Equal when every bucket count is equal (trailing empty buckets ignored).
impl PartialEq for DistanceHistogram {
    fn eq(&self, other: &Self) -> bool {
        let trim = |c: &[u64]| c.len() - c.iter().rev().take_while(|&&x| x == 0).count();
        let (a, b) = (self.effective(), other.effective());
        self.total == other.total && a[..trim(&a)] == b[..trim(&b)]
    }
}
impl Eq for DistanceHistogram {}

/// Serialised form: only the non-empty buckets, `[index, count]`.
#[derive(Serialize, Deserialize)]
struct SparseBuckets {
    buckets: Vec<[u64; 2]>,
}

impl From<DistanceHistogram> for SparseBuckets {
    fn from(mut h: DistanceHistogram) -> Self {
        h.flush();
        SparseBuckets {
            buckets: h
                .counts
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(i, &c)| [i as u64, c])
                .collect(),
        }
    }
}

impl From<SparseBuckets> for DistanceHistogram {
    fn from(s: SparseBuckets) -> Self {
        let mut h = DistanceHistogram::default();
        let max_index = index(MAX_UM) as u64;
        for [i, c] in s.buckets {
            let i = i.min(max_index) as usize;
            if h.counts.len() <= i {
                h.counts.resize(i + 1, 0);
            }
            h.counts[i] += c;
            h.total += c;
        }
        h
    }
}

/// The five percentiles of docs/model.md §7's box plot, m.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Percentiles {
    /// 5th percentile, m.
    pub p5: f64,
    /// 25th percentile, m.
    pub p25: f64,
    /// Median, m.
    pub p50: f64,
    /// 75th percentile, m.
    pub p75: f64,
    /// 95th percentile, m.
    pub p95: f64,
    /// Number of values (0: every percentile is reported as 0).
    pub count: u64,
}

impl DistanceHistogram {
    /// Makes room for values up to `max_m` metres and a full queue of
    /// [`DistanceHistogram::record_all`], so that recording such values
    /// allocates nothing (the eval process's steady state). Changes no
    /// count.
    pub fn reserve_up_to(&mut self, max_m: f64) {
        let last = bucket_of(max_m);
        if self.counts.len() <= last {
            self.counts.resize(last + 1, 0);
        }
        // A burst is flushed once the queue reaches PENDING_MAX, after the
        // tick that filled it: room for as much again.
        self.pending
            .reserve((2 * PENDING_MAX).saturating_sub(self.pending.len()));
    }

    /// Records a distance in metres (negative as 0; NaN is ignored and
    /// returns false).
    pub fn record(&mut self, d_m: f64) -> bool {
        if d_m.is_nan() {
            return false;
        }
        let i = bucket_of(d_m);
        if self.counts.len() <= i {
            self.counts.resize(i + 1, 0);
        }
        self.counts[i] += 1;
        self.total += 1;
        true
    }

    /// [`DistanceHistogram::record`] of every value (NaN ignored), the same
    /// counts. The histogram spans tens of thousands of buckets and a
    /// study keeps one per scenario, so one tick's few hundred values in
    /// random order miss the cache (the other scenarios' histograms and
    /// stages run in between): the bucket indices are queued, and every
    /// [`PENDING_MAX`] of them are added in one burst, while the counts
    /// are in cache (sorting them first, as a per-tick batch did, cost
    /// more than it saved at this size). Integer counts, so when and in
    /// which order they are added changes nothing; readers include the
    /// queue. Returns the number recorded.
    pub fn record_all(&mut self, values: &[f64]) -> u64 {
        let before = self.pending.len();
        self.pending.extend(
            values
                .iter()
                .filter(|d| !d.is_nan())
                .map(|&d| bucket_of(d) as u32),
        );
        let n = (self.pending.len() - before) as u64;
        self.total += n;
        if self.pending.len() >= PENDING_MAX {
            self.flush();
        }
        n
    }

    /// Adds the queued bucket indices to the counts.
    fn flush(&mut self) {
        if self.pending.is_empty() {
            return;
        }
        let last = self.pending.iter().copied().max().unwrap_or(0) as usize;
        if self.counts.len() <= last {
            self.counts.resize(last + 1, 0);
        }
        for &i in &self.pending {
            self.counts[i as usize] += 1;
        }
        self.pending.clear();
    }

    /// The counts with the queued indices added (borrowed when none).
    fn effective(&self) -> std::borrow::Cow<'_, [u64]> {
        if self.pending.is_empty() {
            return std::borrow::Cow::Borrowed(&self.counts);
        }
        let mut c = self.counts.clone();
        let last = self.pending.iter().copied().max().unwrap_or(0) as usize;
        if c.len() <= last {
            c.resize(last + 1, 0);
        }
        for &i in &self.pending {
            c[i as usize] += 1;
        }
        std::borrow::Cow::Owned(c)
    }

    /// Adds every count of `other`.
    pub fn merge(&mut self, other: &DistanceHistogram) {
        let oc = other.effective();
        if self.counts.len() < oc.len() {
            self.counts.resize(oc.len(), 0);
        }
        for (a, b) in self.counts.iter_mut().zip(oc.iter()) {
            *a += b;
        }
        self.total += other.total;
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The `q`-th percentile (0 < q <= 100), m, by the nearest-rank rule:
    /// the value of rank `ceil(q / 100 * n)` (at least 1) in sorted order,
    /// reported as its bucket's representative. 0 when empty.
    pub fn percentile(&self, q: f64) -> f64 {
        self.percentile_in(&self.effective(), q)
    }

    /// [`DistanceHistogram::percentile`] over `counts` (the effective ones).
    fn percentile_in(&self, counts: &[u64], q: f64) -> f64 {
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q / 100.0 * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0u64;
        for (i, &c) in counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let (lo, w) = bucket(i);
                return (lo + w / 2) as f64 * 1e-6;
            }
        }
        0.0
    }

    /// p5, p25, p50, p75, p95.
    pub fn percentiles(&self) -> Percentiles {
        let c = self.effective();
        Percentiles {
            p5: self.percentile_in(&c, 5.0),
            p25: self.percentile_in(&c, 25.0),
            p50: self.percentile_in(&c, 50.0),
            p75: self.percentile_in(&c, 75.0),
            p95: self.percentile_in(&c, 95.0),
            count: self.total,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Recording a batch equals recording one by one (NaN, negatives, huge
    /// values and repeats included).
    #[test]
    fn record_all_equals_one_by_one() {
        let mut vals: Vec<f64> = (0..3000u64)
            .map(|k| {
                let x = (k.wrapping_mul(2_654_435_761) % 1_000_003) as f64;
                x * x * 1e-7 - 5.0
            })
            .collect();
        vals.extend([f64::NAN, -1.0, 0.0, 1e30, f64::INFINITY, 2.5, 2.5]);
        let (mut a, mut b) = (DistanceHistogram::default(), DistanceHistogram::default());
        let mut n = 0;
        for &v in &vals {
            n += u64::from(a.record(v));
        }
        assert_eq!(b.record_all(&vals[..1000]) + b.record_all(&vals[1000..]), n);
        assert_eq!(a, b);
        assert_eq!(a.counts, *b.effective());
        assert_eq!(a.count(), vals.len() as u64 - 1);
    }

    /// Across the queue's flush threshold, interleaved with merges, reads
    /// and a serde round trip: the same counts and percentiles as
    /// recording one by one.
    #[test]
    fn queued_records_equal_direct_ones() {
        let vals: Vec<f64> = (0..(3 * PENDING_MAX as u64 + 123))
            .map(|k| (k.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f64 * 1e-6)
            .collect();
        let mut direct = DistanceHistogram::default();
        for &v in &vals {
            direct.record(v);
        }
        let mut queued = DistanceHistogram::default();
        let mut other = DistanceHistogram::default();
        for (k, chunk) in vals.chunks(997).enumerate() {
            if k % 3 == 2 {
                other.record_all(chunk);
            } else {
                queued.record_all(chunk);
            }
            // reads in between see the queue
            let _ = queued.percentiles();
        }
        assert!(!queued.pending.is_empty() && !other.pending.is_empty());
        queued.merge(&other);
        assert_eq!(queued, direct);
        assert_eq!(queued.percentiles(), direct.percentiles());
        assert_eq!(queued.count(), direct.count());
        let json = serde_json::to_string(&queued).unwrap();
        assert_eq!(json, serde_json::to_string(&direct).unwrap());
        let back: DistanceHistogram = serde_json::from_str(&json).unwrap();
        assert_eq!(back, direct);
    }

    /// The branch-free rounding of `bucket_of` is `round().clamp()`.
    #[test]
    fn bucket_of_rounds_like_f64_round() {
        let reference = |d: f64| index((d * 1e6).round().clamp(0.0, MAX_UM as f64) as u64);
        let special = [
            0.0,
            -0.0,
            -1.0,
            0.5e-6,
            0.499_999_999_999_999_9e-6,
            1.5e-6,
            2.5e-6,
            4.999_999_5,
            1e9,
            (MAX_UM as f64 - 0.5) * 1e-6,
            (MAX_UM as f64 + 0.5) * 1e-6,
            MAX_UM as f64 * 1e-6,
            2e9,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
        ];
        for d in crate::test_values::rounding_cases(&special) {
            assert_eq!(bucket_of(d), reference(d), "{d:e}");
        }
    }

    #[test]
    fn bucket_layout_is_consistent() {
        for v in [0u64, 1, 4095, 4096, 4097, 8191, 8192, 12_345_678, MAX_UM] {
            let (lo, w) = bucket(index(v));
            assert!(lo <= v && v < lo + w, "v {v} lo {lo} w {w}");
            if v >= SUB {
                assert!(w * 2048 <= lo, "relative width too large at {v}");
            }
        }
        // Buckets tile the line: each starts where the previous ends.
        for i in 1..20_000 {
            let (lo0, w0) = bucket(i - 1);
            assert_eq!(bucket(i).0, lo0 + w0, "gap at bucket {i}");
        }
    }

    #[test]
    fn empty_reports_zero_with_count() {
        let h = DistanceHistogram::default();
        let p = h.percentiles();
        assert_eq!(p, Percentiles::default());
        assert_eq!(p.count, 0);
    }

    #[test]
    fn one_value_is_every_percentile() {
        let mut h = DistanceHistogram::default();
        h.record(1.234);
        let p = h.percentiles();
        for v in [p.p5, p.p25, p.p50, p.p75, p.p95] {
            assert!((v - 1.234).abs() <= 1.234 * 2.5e-4, "{v}");
        }
        // Exact below 4.096 mm.
        let mut h = DistanceHistogram::default();
        h.record(0.003);
        assert_eq!(h.percentile(50.0), 0.003);
        assert_eq!(h.percentile(100.0), 0.003);
    }

    #[test]
    fn known_distribution_nearest_rank() {
        // 1, 2, ..., 100 µm (exact buckets): the nearest-rank percentile
        // q is the value ceil(q) µm.
        let mut h = DistanceHistogram::default();
        for k in (1..=100).rev() {
            h.record(k as f64 * 1e-6);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 100);
        for (got, want) in [
            (p.p5, 5),
            (p.p25, 25),
            (p.p50, 50),
            (p.p75, 75),
            (p.p95, 95),
        ] {
            assert!((got - want as f64 * 1e-6).abs() < 1e-12, "{got} vs {want}");
        }
        // 1..=1000 mm (bucketed): within the documented 2.5e-4 relative.
        let mut h = DistanceHistogram::default();
        for k in 1..=1000 {
            h.record(k as f64 * 1e-3);
        }
        let p = h.percentiles();
        for (got, want) in [
            (p.p5, 0.05),
            (p.p25, 0.25),
            (p.p50, 0.5),
            (p.p75, 0.75),
            (p.p95, 0.95),
        ] {
            assert!((got - want).abs() <= want * 2.5e-4, "{got} vs {want}");
        }
    }

    #[test]
    fn merge_equals_recording_all_and_roundtrips() {
        let vals: Vec<f64> = (0..500)
            .map(|k| (k as f64 * 0.137).sin().abs() * 40.0)
            .collect();
        let mut all = DistanceHistogram::default();
        let mut a = DistanceHistogram::default();
        let mut b = DistanceHistogram::default();
        for (k, &v) in vals.iter().enumerate() {
            all.record(v);
            if k % 3 == 0 {
                a.record(v);
            } else {
                b.record(v);
            }
        }
        let mut ba = b.clone();
        ba.merge(&a);
        a.merge(&b);
        assert_eq!(a.percentiles(), all.percentiles());
        assert_eq!(ba.percentiles(), all.percentiles());
        let json = serde_json::to_string(&all).unwrap();
        let back: DistanceHistogram = serde_json::from_str(&json).unwrap();
        assert_eq!(back.percentiles(), all.percentiles());
        assert!(!all.record(f64::NAN));
    }
}
