//! Latency histograms of one stage process (HdrHistogram, nanoseconds,
//! 3 significant digits, 1 ns .. 100 s), written at the end as HdrHistogram
//! V2 files (`<out>/latency/<stage>.<metric>.hdr`) that the launcher merges
//! into `latency.json` and interval logs.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};

/// What is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// The stage step alone (`end_ns - start_ns`).
    Processing,
    /// From the receive of the input that completed the tick to the publish
    /// of the stage's completion marker.
    InputToOutput,
    /// From the tick's reference time to the stage's completion marker: the
    /// scheduled tick time in real-time mode (no coordinated omission: a
    /// stall shows in every tick it delays), the world's publish time of
    /// the tick in lockstep.
    SinceTick,
    /// Eval only: world publish (lockstep) or scheduled time (real-time) to
    /// the fused list's receipt.
    EndToEnd,
    /// Per hop: a consumer's receive of a sample minus its producer's
    /// publish stamp, over every input sample (markers included).
    Hop,
}

impl Metric {
    /// All metrics.
    pub const ALL: [Metric; 5] = [
        Metric::Processing,
        Metric::InputToOutput,
        Metric::SinceTick,
        Metric::EndToEnd,
        Metric::Hop,
    ];

    /// File and JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Processing => "processing",
            Metric::InputToOutput => "input_to_output",
            Metric::SinceTick => "since_tick",
            Metric::EndToEnd => "end_to_end",
            Metric::Hop => "hop",
        }
    }
}

/// A new histogram with the runtime's bounds.
pub fn new_histogram() -> Histogram<u64> {
    // Bounds are constants within hdrhistogram's limits.
    Histogram::new_with_bounds(1, 100_000_000_000, 3).unwrap_or_else(|_| {
        Histogram::new(3).unwrap_or_else(|_| unreachable!("3 significant digits are valid"))
    })
}

/// One stage's histograms.
#[derive(Debug, Clone)]
pub struct LatencyRecorder {
    hist: Vec<Histogram<u64>>,
    /// Ticks below this are not recorded (warm-up).
    pub skip_below_tick: u64,
}

impl Default for LatencyRecorder {
    fn default() -> Self {
        LatencyRecorder {
            hist: Metric::ALL.iter().map(|_| new_histogram()).collect(),
            skip_below_tick: 0,
        }
    }
}

impl LatencyRecorder {
    /// Records `to - from` for `metric` at `tick` (saturating; zero stamps
    /// ignored).
    pub fn record(&mut self, metric: Metric, tick: u64, from_ns: u64, to_ns: u64) {
        if tick < self.skip_below_tick || from_ns == 0 || to_ns == 0 {
            return;
        }
        let v = to_ns.saturating_sub(from_ns).max(1);
        self.hist[metric as usize].saturating_record(v);
    }

    /// Adds a histogram recorded elsewhere (e.g. an input's hop latency).
    pub fn add(&mut self, metric: Metric, h: &Histogram<u64>) -> Result<()> {
        self.hist[metric as usize]
            .add(h)
            .map_err(|e| anyhow::anyhow!("merging {} histogram: {e}", metric.name()))
    }

    /// The histogram of `metric`.
    pub fn get(&self, metric: Metric) -> &Histogram<u64> {
        &self.hist[metric as usize]
    }

    /// Writes every non-empty histogram to `<dir>/<name>.<metric>.hdr`.
    pub fn write(&self, dir: &Path, name: &str) -> Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut out = Vec::new();
        for m in Metric::ALL {
            let h = self.get(m);
            if h.is_empty() {
                continue;
            }
            let mut buf = Vec::new();
            V2Serializer::new()
                .serialize(h, &mut buf)
                .map_err(|e| anyhow::anyhow!("serialising histogram {name}.{}: {e}", m.name()))?;
            let p = dir.join(format!("{name}.{}.hdr", m.name()));
            std::fs::write(&p, &buf).with_context(|| format!("writing {}", p.display()))?;
            out.push(p);
        }
        Ok(out)
    }
}

/// Reads a histogram written by [`LatencyRecorder::write`].
pub fn read_histogram(path: &Path) -> Result<Histogram<u64>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .map_err(|e| anyhow::anyhow!("decoding histogram {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_write_read_round_trip() {
        let mut r = LatencyRecorder {
            skip_below_tick: 2,
            ..Default::default()
        };
        r.record(Metric::Processing, 1, 100, 5_000);
        r.record(Metric::Processing, 2, 100, 1_100);
        r.record(Metric::Processing, 3, 0, 1_100);
        r.record(Metric::SinceTick, 3, 5, 2);
        assert_eq!(r.get(Metric::Processing).len(), 1);
        assert_eq!(r.get(Metric::SinceTick).max(), 1);
        let d = tempfile::tempdir().unwrap();
        let files = r.write(d.path(), "x").unwrap();
        assert_eq!(files.len(), 2);
        let h = read_histogram(&d.path().join("x.processing.hdr")).unwrap();
        assert_eq!(h.len(), 1);
        assert!(h.equivalent(1000, h.max()));
    }
}
