//! Tables, `bench.json` pieces, machine conditions and the targets.

use hdrhistogram::Histogram;
use serde_json::{Value, json};

/// Microseconds of a nanosecond value.
pub fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

/// `{count, p50_us, p90_us, p99_us, p99_9_us, max_us}` of a histogram in
/// ns, the schema of the launcher's `latency.json`.
pub fn quantiles(h: &Histogram<u64>) -> Value {
    json!({
        "count": h.len(),
        "p50_us": us(h.value_at_quantile(0.5)),
        "p90_us": us(h.value_at_quantile(0.9)),
        "p99_us": us(h.value_at_quantile(0.99)),
        "p99_9_us": us(h.value_at_quantile(0.999)),
        "max_us": us(h.max()),
    })
}

/// Header of a quantile table, the first column `width` wide.
pub fn header(first: &str, width: usize) -> String {
    format!(
        "  {first:<width$} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "p50", "p90", "p99", "p99.9", "max", "count"
    )
}

/// One row of a quantile table from a `quantiles` value (n/a if null).
pub fn row(label: &str, width: usize, q: Option<&Value>) -> String {
    match q {
        Some(q) if q.is_object() => {
            let f = |k: &str| q[k].as_f64().unwrap_or(f64::NAN);
            format!(
                "  {label:<width$} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>7}",
                f("p50_us"),
                f("p90_us"),
                f("p99_us"),
                f("p99_9_us"),
                f("max_us"),
                q["count"]
            )
        }
        _ => format!(
            "  {label:<width$} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}",
            "n/a", "n/a", "n/a", "n/a", "n/a", "-"
        ),
    }
}

/// The machine and build: CPU model, cores, profile, load averages.
pub fn conditions() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    json!({
        "cpu": cpu,
        "cores": cores,
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
        "load": load(),
        "kernel": std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default().trim(),
    })
}

/// The 1/5/15-minute load averages as a string.
pub fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// Which way a target bounds its value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bound {
    /// Met if the value is at most the limit.
    AtMost,
    /// Met if the value is at least the limit.
    AtLeast,
}

/// One target of issue 16.
#[derive(Debug, Clone)]
pub struct Target {
    /// What is measured.
    pub name: String,
    /// The measured value (in `unit`), if measured.
    pub value: Option<f64>,
    /// Unit of value and limit (`us`, `x`).
    pub unit: &'static str,
    /// The limit.
    pub limit: f64,
    /// Direction.
    pub bound: Bound,
    /// What the value was computed from.
    pub detail: String,
}

impl Target {
    /// value / limit.
    pub fn ratio(&self) -> Option<f64> {
        self.value.map(|v| v / self.limit)
    }
    /// Met, not met, or n/a.
    pub fn met(&self) -> Option<bool> {
        self.value.map(|v| match self.bound {
            Bound::AtMost => v <= self.limit,
            Bound::AtLeast => v >= self.limit,
        })
    }
    /// JSON.
    pub fn json(&self) -> Value {
        json!({
            "name": self.name,
            "value": self.value,
            "unit": self.unit,
            "limit": self.limit,
            "bound": match self.bound { Bound::AtMost => "at_most", Bound::AtLeast => "at_least" },
            "ratio_to_limit": self.ratio(),
            "met": self.met(),
            "detail": self.detail,
        })
    }
}

/// Prints the targets table.
pub fn print_targets(targets: &[Target]) {
    println!(
        "  {:<74} {:>10} {:>10} {:>8}  {:<7}  from",
        "target", "measured", "limit", "ratio", "met"
    );
    for t in targets {
        let op = match t.bound {
            Bound::AtMost => "<=",
            Bound::AtLeast => ">=",
        };
        let fmt = |v: f64| {
            if t.unit == "x" && v.abs() < 0.1 {
                format!("{v:.4}x")
            } else if t.unit == "x" {
                format!("{v:.2}x")
            } else {
                format!("{v:.1} {}", t.unit)
            }
        };
        println!(
            "  {:<74} {:>10} {:>10} {:>8}  {:<7}  {}",
            t.name,
            t.value.map_or("n/a".into(), fmt),
            format!("{op} {}", fmt(t.limit)),
            t.ratio().map_or("n/a".into(), |r| format!("{r:.2}")),
            match t.met() {
                Some(true) => "met",
                Some(false) => "NOT MET",
                None => "n/a",
            },
            t.detail
        );
    }
}
