//! A mergeable log-linear histogram of distances for exact-count,
//! bounded-memory percentiles (the localisation error of MODEL.md §7).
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
    let um = (d_m * 1e6).round().clamp(0.0, MAX_UM as f64) as u64;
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
    total: u64,
}

/// Equal when every bucket count is equal (trailing empty buckets ignored).
impl PartialEq for DistanceHistogram {
    fn eq(&self, other: &Self) -> bool {
        let trim = |c: &[u64]| c.len() - c.iter().rev().take_while(|&&x| x == 0).count();
        let (a, b) = (&self.counts, &other.counts);
        self.total == other.total && a[..trim(a)] == b[..trim(b)]
    }
}
impl Eq for DistanceHistogram {}

/// Serialised form: only the non-empty buckets, `[index, count]`.
#[derive(Serialize, Deserialize)]
struct SparseBuckets {
    buckets: Vec<[u64; 2]>,
}

impl From<DistanceHistogram> for SparseBuckets {
    fn from(h: DistanceHistogram) -> Self {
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

/// The five percentiles of MODEL.md §7's box plot, m.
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
    /// counts, but the buckets are sorted first so the counts are touched
    /// in order: the histogram spans tens of thousands of buckets, and one
    /// tick's few hundred values in random order miss the cache. Returns
    /// the number recorded.
    pub fn record_all(&mut self, values: &[f64]) -> u64 {
        let mut idx: Vec<u32> = values
            .iter()
            .filter(|d| !d.is_nan())
            .map(|&d| bucket_of(d) as u32)
            .collect();
        idx.sort_unstable();
        if let Some(&last) = idx.last()
            && self.counts.len() <= last as usize
        {
            self.counts.resize(last as usize + 1, 0);
        }
        for &i in &idx {
            self.counts[i as usize] += 1;
        }
        self.total += idx.len() as u64;
        idx.len() as u64
    }

    /// Adds every count of `other`.
    pub fn merge(&mut self, other: &DistanceHistogram) {
        if self.counts.len() < other.counts.len() {
            self.counts.resize(other.counts.len(), 0);
        }
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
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
        if self.total == 0 {
            return 0.0;
        }
        let rank = ((q / 100.0 * self.total as f64).ceil() as u64).clamp(1, self.total);
        let mut seen = 0u64;
        for (i, &c) in self.counts.iter().enumerate() {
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
        Percentiles {
            p5: self.percentile(5.0),
            p25: self.percentile(25.0),
            p50: self.percentile(50.0),
            p75: self.percentile(75.0),
            p95: self.percentile(95.0),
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
        assert_eq!(a.counts, b.counts);
        assert_eq!(a.count(), vals.len() as u64 - 1);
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
