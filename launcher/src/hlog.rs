//! HdrHistogram interval logs (`<out>/latency/<stage>.hlog`) in the
//! standard format that the reference readers accept (Java's
//! `HistogramLogReader` and HistogramLogAnalyzer, Python's `hdrh`,
//! this crate's `IntervalLogIterator`; docs/pipeline.md, "Latency"):
//!
//! ```text
//! #v2xfuse world latency, nanoseconds, realtime clock
//! #[Histogram log format version 1.3]
//! #[StartTime: 1766217600.123 (seconds since epoch)]
//! #[BaseTime: 1766217600.123 (seconds since epoch)]
//! #[MaxValueDivisor: 1000000.000]
//! "StartTimestamp","Interval_Length","Interval_Max","Interval_Compressed_Histogram"
//! Tag=processing,0.000,31.002,0.081,HISTFAAAA...
//! Tag=since_tick,0.000,31.002,0.152,HISTFAAAA...
//! ```
//!
//! One interval per metric, tagged with the metric's name, covering the
//! whole run: it starts at 0 s after `BaseTime` (= `StartTime` = the wall
//! clock when the world process was started) and lasts the run's length.
//! Values are nanoseconds; payloads are compressed V2
//! (`V2DeflateSerializer`, cookie `HISTFAAA...`); `Interval_Max` is the
//! maximum divided by [`MAX_VALUE_DIVISOR`] = 10^6, so it reads in
//! milliseconds, like Java's default `maxValueUnitRatio`.

use std::time::{Duration, SystemTime};

use anyhow::{Result, anyhow};
use hdrhistogram::Histogram;
use hdrhistogram::serialization::V2DeflateSerializer;
use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};

/// `Interval_Max` = max / this: ns to ms (Java's default unit ratio).
pub const MAX_VALUE_DIVISOR: f64 = 1e6;

/// The legend line after the headers (Java's `outputLegend`).
pub const LEGEND: &str =
    "\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\n";

/// The interval log format version the file follows (Java's writer
/// writes 1.3; readers skip it as a comment).
pub const FORMAT_VERSION: &str = "1.3";

/// When a run's histograms were recorded, in wall-clock time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunWindow {
    /// Start of the run (`StartTime` and `BaseTime` of the logs).
    pub start: SystemTime,
    /// Length of the run (each interval's `Interval_Length`).
    pub length: Duration,
}

/// One interval log: a comment line (`comment`, may be empty), the
/// format version, `StartTime`, `BaseTime`, `MaxValueDivisor`, the
/// legend, then one interval per `(tag, histogram)`, in order.
pub fn interval_log(
    comment: &str,
    window: RunWindow,
    histograms: &[(String, Histogram<u64>)],
) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    let mut ser = V2DeflateSerializer::new();
    {
        let mut b = IntervalLogWriterBuilder::new();
        if !comment.is_empty() {
            b.add_comment(comment);
        }
        let mut w = b
            .add_comment(&format!("[Histogram log format version {FORMAT_VERSION}]"))
            .with_start_time(window.start)
            .with_base_time(window.start)
            .with_max_value_divisor(MAX_VALUE_DIVISOR)
            .begin_log_with(&mut buf, &mut ser)?;
        for (tag, h) in histograms {
            let t = Tag::new(tag).ok_or_else(|| {
                anyhow!("interval log tag {tag:?}: no ',', ' ' or line breaks allowed")
            })?;
            w.write_histogram(h, Duration::ZERO, window.length, Some(t))
                .map_err(|e| anyhow!("writing interval {tag}: {e}"))?;
        }
    }
    // The builder writes every header line itself but not the legend,
    // which goes between the headers and the first interval.
    let at = first_interval_offset(&buf);
    buf.splice(at..at, LEGEND.bytes());
    Ok(buf)
}

/// Byte offset of the first line that does not start with `#` (the end
/// if there is none).
fn first_interval_offset(buf: &[u8]) -> usize {
    let mut at = 0;
    while at < buf.len() && buf[at] == b'#' {
        match buf[at..].iter().position(|b| *b == b'\n') {
            Some(nl) => at += nl + 1,
            None => return buf.len(),
        }
    }
    at
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use hdrhistogram::serialization::Deserializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};

    /// Every entry of an interval log, parsed and each interval
    /// deserialised: (StartTime, BaseTime, [(tag, max field, histogram)]).
    #[allow(clippy::type_complexity)]
    pub(crate) fn read_log(
        bytes: &[u8],
    ) -> (
        Option<Duration>,
        Option<Duration>,
        Vec<(String, f64, Duration, Histogram<u64>)>,
    ) {
        let mut start = None;
        let mut base = None;
        let mut intervals = Vec::new();
        let mut de = Deserializer::new();
        for e in IntervalLogIterator::new(bytes) {
            match e.expect("every line parses") {
                LogEntry::StartTime(t) => start = Some(t),
                LogEntry::BaseTime(t) => base = Some(t),
                LogEntry::Interval(i) => {
                    use base64::Engine as _;
                    let raw = base64::engine::general_purpose::STANDARD
                        .decode(i.encoded_histogram())
                        .expect("base64");
                    // Compressed V2: cookie 0x1c849314 (0x1c849304 | 0x10).
                    assert_eq!(&raw[..4], &[0x1c, 0x84, 0x93, 0x14]);
                    let h: Histogram<u64> = de.deserialize(&mut &raw[..]).expect("V2 deflate");
                    let tag = i.tag().map(|t| t.as_str().to_string()).unwrap_or_default();
                    intervals.push((tag, i.max(), i.duration(), h));
                }
            }
        }
        (start, base, intervals)
    }

    #[test]
    fn headers_legend_and_compressed_intervals() {
        let mut a = stage_runtime::latency::new_histogram();
        for v in [1_000u64, 20_000, 20_000, 3_000_000, 45_000_000] {
            a.record(v).unwrap();
        }
        let b = stage_runtime::latency::new_histogram();
        let start = SystemTime::UNIX_EPOCH + Duration::from_millis(1_766_217_600_123);
        let window = RunWindow {
            start,
            length: Duration::from_millis(31_002),
        };
        let log = interval_log(
            "v2xfuse test",
            window,
            &[("one".into(), a.clone()), ("empty".into(), b)],
        )
        .unwrap();
        let text = String::from_utf8(log.clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "#v2xfuse test");
        assert_eq!(lines[1], "#[Histogram log format version 1.3]");
        assert_eq!(
            lines[2],
            "#[StartTime: 1766217600.123 (seconds since epoch)]"
        );
        assert_eq!(
            lines[3],
            "#[BaseTime: 1766217600.123 (seconds since epoch)]"
        );
        assert_eq!(lines[4], "#[MaxValueDivisor: 1000000.000]");
        assert_eq!(lines[5], LEGEND.trim_end());
        assert!(
            lines[6].starts_with("Tag=one,0.000,31.002,45.023,HISTFAAA"),
            "{}",
            lines[6]
        );
        assert!(lines[7].starts_with("Tag=empty,0.000,31.002,0.000,HISTFAAA"));
        assert_eq!(lines.len(), 8);
        let (s, bt, iv) = read_log(&log);
        assert_eq!(s, Some(Duration::from_millis(1_766_217_600_123)));
        assert_eq!(bt, s);
        assert_eq!(iv.len(), 2);
        assert_eq!(iv[0].0, "one");
        assert_eq!(iv[0].3, a);
        assert_eq!(iv[1].3.len(), 0);
    }

    #[test]
    fn legend_goes_at_the_end_without_intervals() {
        let log = interval_log(
            "",
            RunWindow {
                start: SystemTime::now(),
                length: Duration::from_secs(1),
            },
            &[],
        )
        .unwrap();
        let text = String::from_utf8(log).unwrap();
        assert!(text.ends_with(LEGEND), "{text}");
        assert!(text.starts_with("#[Histogram log format version"));
    }
}
