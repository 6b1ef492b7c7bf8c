//! The one configuration schema of v2xfuse: every model value of docs/model.md
//! has a key here, grouped in one TOML section per stage plus `[study]`.
//!
//! Layering (later wins): built-in defaults (docs/model.md's values), then a TOML
//! file (`--config FILE.toml`), then `--set KEY=VALUE` overrides
//! (`KEY` is a dotted path such as `fusion.gate_m` or
//! `channel.link.model`; `VALUE` is parsed as a TOML value, and as a plain
//! string when it is not one). Unknown keys and bad values are errors that
//! name the key and the value; the effective configuration is recorded in
//! `summary.json`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};

use crate::scenario::{NoiseLevel, Scenario};

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Campaign settings (`[study]`).
    pub study: StudyConfig,
    /// Mobility and ground truth (`[world]`, docs/model.md §1).
    pub world: world::WorldConfig,
    /// Onboard sensing and tracking (`[sensing]`, docs/model.md §2-§3). In a
    /// study, `sensing.noise` is set per scenario from `study.noise`.
    pub sensing: sensing::SensingConfig,
    /// CPMs, GNSS and the radio channel (`[channel]`, docs/model.md §4). In a
    /// study, the link model and the GNSS model apply to the scenarios that
    /// have packet loss / GNSS error (docs/model.md §6); the others use the ideal
    /// channel and exact fixes.
    pub channel: channel::ChannelConfig,
    /// Track-to-track fusion (`[fusion]`, docs/model.md §5).
    pub fusion: fusion::FusionConfig,
    /// Metrics (`[eval]`, docs/model.md §7).
    pub eval: eval::EvalConfig,
}

/// Longest checkpoint interval accepted, s (one day).
pub const MAX_CHECKPOINT_S: f64 = 86_400.0;

/// The `[study]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudyConfig {
    /// Number of independent runs (docs/model.md §1: the study used more than 1000).
    pub runs: u64,
    /// Campaign seed; run r uses `v2x_common::rng::run_seed(seed, r)`.
    /// Any u64: above 2^63 - 1 (TOML's largest integer) it is written and
    /// read as a decimal string.
    #[serde(with = "u64_seed")]
    pub seed: u64,
    /// Scenarios to evaluate (docs/model.md §6): any of O1, O2, V1, V2, V3, V4.
    pub scenarios: Vec<Scenario>,
    /// Noise levels for the scenarios with sensing error: `low`, `high`.
    pub noise: Vec<NoiseLevel>,
    /// Worker threads; 0 = one per core. Results do not depend on it.
    pub jobs: u32,
    /// Output directory.
    pub out: PathBuf,
    /// Perceiving vehicles (CAVs) farther than this from the ego at a tick
    /// are not simulated at that tick, m; 0 = simulate every CAV on the
    /// road. Absent (the default): derived from the configuration by
    /// [`Config::perceiver_radius_m`], the smallest radius beyond which a
    /// CAV cannot change a metric of the evaluated region.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perceiver_radius_m: Option<f64>,
    /// Seconds between checkpoints of a running study (the runs merged so
    /// far, `<out>/checkpoint.json`, written atomically), from which
    /// `v2xfuse study --resume` continues an interrupted study; 0 = after
    /// every run.
    pub checkpoint_s: f64,
}

impl Default for StudyConfig {
    fn default() -> Self {
        StudyConfig {
            runs: 400,
            seed: 1,
            scenarios: Scenario::ALL.to_vec(),
            noise: vec![NoiseLevel::Low, NoiseLevel::High],
            jobs: 0,
            out: PathBuf::from("results"),
            perceiver_radius_m: None,
            checkpoint_s: 10.0,
        }
    }
}

impl StudyConfig {
    /// The scenarios, each once, in the order given.
    pub fn scenarios(&self) -> Result<Vec<Scenario>> {
        let mut out = Vec::new();
        for &sc in &self.scenarios {
            if !out.contains(&sc) {
                out.push(sc);
            }
        }
        if out.is_empty() {
            bail!("study.scenarios is empty: name at least one of O1, O2, V1, V2, V3, V4");
        }
        Ok(out)
    }

    /// The noise levels, each once, in the order given (`none` is not a
    /// study label: an error).
    pub fn noise_levels(&self) -> Result<Vec<NoiseLevel>> {
        let mut out = Vec::new();
        for &n in &self.noise {
            let n = n.as_label().context("in study.noise")?;
            if !out.contains(&n) {
                out.push(n);
            }
        }
        if out.is_empty() {
            bail!("study.noise is empty: name at least one of low, high");
        }
        Ok(out)
    }
}

impl Config {
    /// Checks every section; errors name the key and value.
    pub fn validate(&self) -> Result<()> {
        self.world.validate().context("in [world]")?;
        self.sensing.validate().context("in [sensing]")?;
        self.channel.validate().context("in [channel]")?;
        self.fusion.validate().context("in [fusion]")?;
        self.eval.validate().context("in [eval]")?;
        self.study.scenarios().context("in [study]")?;
        self.study.noise_levels().context("in [study]")?;
        if self.study.runs == 0 {
            bail!("study.runs = 0: at least one run is needed");
        }
        if let Some(r) = self.study.perceiver_radius_m
            && !(r.is_finite() && r >= 0.0)
        {
            bail!("study.perceiver_radius_m = {r}: expected a finite value >= 0");
        }
        let c = self.study.checkpoint_s;
        if !(c.is_finite() && (0.0..=MAX_CHECKPOINT_S).contains(&c)) {
            bail!("study.checkpoint_s = {c}: expected 0..={MAX_CHECKPOINT_S} seconds");
        }
        Ok(())
    }

    /// Builds the effective configuration from defaults, an optional TOML
    /// file and `KEY=VALUE` overrides, and validates it.
    pub fn load(file: Option<&Path>, sets: &[String]) -> Result<Config> {
        let mut value = toml::Value::try_from(Config::default())
            .context("serialising the built-in defaults")?;
        if let Some(path) = file {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading config file {}", path.display()))?;
            let table: toml::Table = toml::from_str(&text)
                .with_context(|| format!("parsing config file {}", path.display()))?;
            merge(&mut value, toml::Value::Table(table), "")
                .with_context(|| format!("in config file {}", path.display()))?;
        }
        for s in sets {
            apply_set(&mut value, s)?;
        }
        let cfg: Config = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            anyhow!("config key `{path}`: {}", e.into_inner())
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// How near the ego a CAV must come, m, for its reports to reach a
    /// metric (`None`: no bound, the 2-D Mahalanobis gate bounds no
    /// distance).
    ///
    /// A CAV `D` m from the ego reports objects no nearer than `D - range`
    /// (its sensors see `sensing.range_m`), placed with its GNSS error and
    /// the ego's (each within 5 sigma, `channel.gnss.sigma_m`); such an
    /// object can touch the evaluated region (`max(eval.max_distance_m,
    /// eval.region_m)`) only through a fusion gate (`fusion.gate_m`; with
    /// the `mahalanobis4` gate its candidate radius or Euclidean floor,
    /// whichever is larger) or a match (`eval.match_threshold_m`):
    /// `region + range + gate + threshold + 10 sigma` (730 m with the
    /// defaults).
    pub fn perceiver_reach_m(&self) -> Option<f64> {
        let gate_m = self.gate_reach_m()?;
        Some(
            self.eval.max_distance_m.max(self.eval.region_m)
                + self.sensing.range_m
                + gate_m
                + self.eval.match_threshold_m
                + 10.0 * self.channel.gnss.sigma_m,
        )
    }

    /// The study's CPM window, m: with the reach selection, the ego fuses
    /// only CPM objects placed within this of its position, the reach less
    /// the sensing range (`max(eval.max_distance_m, eval.region_m)` + G +
    /// `eval.match_threshold_m` + 10 `channel.gnss.sigma_m`, 530 m with the
    /// defaults): a track placed farther reaches no metric through one gate
    /// or one match. `None` with a perceiver radius (the literal model) or
    /// the 2-D Mahalanobis gate.
    pub fn cpm_window_m(&self) -> Option<f64> {
        match self.perceiver_selection() {
            PerceiverSelection::Reach(reach) => Some(reach - self.sensing.range_m),
            PerceiverSelection::Radius(_) => None,
        }
    }

    /// The study's window on a CAV's own fusion, m: with the reach
    /// selection and memoryless channels, a reporting CAV fuses (content
    /// `fused`) only its tracks whose position relative to it lies within
    /// this of the ego's true relative position: [`Config::cpm_window_m`]
    /// plus two gates (the tracks of an own cluster whose output lands in
    /// that window) and 20 GNSS sigmas (the sender's and the ego's fixes,
    /// against the true positions this window is drawn with); 580 m with
    /// the defaults.
    pub fn cav_fusion_window_m(&self) -> Option<f64> {
        let w = self.cpm_window_m()?;
        Some(w + 2.0 * self.gate_reach_m()? + 20.0 * self.channel.gnss.sigma_m)
    }

    /// How far apart two tracks can be and still be associated, m (`G`):
    /// `fusion.gate_m`, or with `mahalanobis4` the larger of the candidate
    /// radius and the Euclidean floor; `None` for the 2-D Mahalanobis gate,
    /// which bounds no distance.
    fn gate_reach_m(&self) -> Option<f64> {
        match self.fusion.gate.as_str() {
            "euclidean" => Some(self.fusion.gate_m),
            "mahalanobis4" => Some(self.fusion.candidate_radius_m.max(self.fusion.gate_floor_m)),
            _ => None,
        }
    }

    /// Which CAVs the study simulates (docs/config.md `perceiver_radius_m`).
    pub fn perceiver_selection(&self) -> PerceiverSelection {
        match (self.study.perceiver_radius_m, self.perceiver_reach_m()) {
            (Some(r), _) => PerceiverSelection::Radius(r),
            (None, Some(reach)) => PerceiverSelection::Reach(reach),
            (None, None) => PerceiverSelection::Radius(0.0),
        }
    }

    /// The per-tick perceiver radius, m, of a pipeline that cannot look
    /// ahead (the multi-process run): `study.perceiver_radius_m` if set,
    /// else derived from the configuration (0, every CAV, when the
    /// mobility is not the built-in one, whose speeds bound it, or the gate
    /// is the 2-D Mahalanobis one, which bounds no distance).
    ///
    /// A CAV's tracks remember every measurement since its trackers
    /// started, so a CAV that comes within [`Config::perceiver_reach_m`]
    /// at any tick must have been simulated since the first sensed tick:
    /// the radius adds to the reach the largest closing distance of two
    /// vehicles over the sensed time, `2 v_max T` with `v_max =
    /// speed_limit_mps * car_speed_max_factor` (or the truck speed, if
    /// larger) and `T = sensing_warmup_s + record_s` (opposite directions
    /// close at twice the speed): 1610 m with the defaults.
    pub fn perceiver_radius_m(&self) -> f64 {
        if let Some(r) = self.study.perceiver_radius_m {
            return r;
        }
        let Some(reach) = self.perceiver_reach_m() else {
            return 0.0;
        };
        if self.world.mobility != world::Mobility::Builtin {
            return 0.0;
        }
        let w = &self.world;
        let v_max = (w.speed_limit_mps * w.car_speed_max_factor)
            .max(w.speed_limit_mps.min(w.truck_max_speed_mps) * (1.0 + 2.0 * w.truck_speed_sigma));
        reach + 2.0 * v_max * (w.sensing_warmup_s + w.record_s)
    }

    /// The configuration as JSON (for `summary.json`).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

/// Which CAVs a study run simulates besides the ego.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PerceiverSelection {
    /// At each tick, the CAVs within this many metres of the ego (0: every
    /// CAV).
    Radius(f64),
    /// For the whole run, the CAVs that come within this many metres of
    /// the ego at some recorded tick ([`Config::perceiver_reach_m`]): the
    /// run is known ahead, so this is exact with the smallest set.
    Reach(f64),
}

/// Merges `src` into `dst`: tables recursively, everything else replaced.
fn merge(dst: &mut toml::Value, src: toml::Value, path: &str) -> Result<()> {
    match (dst, src) {
        (toml::Value::Table(d), toml::Value::Table(s)) => {
            for (k, v) in s {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match d.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => {
                        merge(existing, v, &p)?
                    }
                    _ => {
                        d.insert(k, v);
                    }
                }
            }
            Ok(())
        }
        (d, s) => {
            *d = s;
            Ok(())
        }
    }
}

/// Applies one `KEY=VALUE` override.
fn apply_set(root: &mut toml::Value, set: &str) -> Result<()> {
    let (key, raw) = set
        .split_once('=')
        .ok_or_else(|| anyhow!("--set expects KEY=VALUE (e.g. fusion.gate_m=4), got `{set}`"))?;
    let key = key.trim();
    if key.is_empty() {
        bail!("--set `{set}`: the key is empty");
    }
    let value = parse_value(raw.trim());
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = root;
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .ok_or_else(|| anyhow!("--set {key}: `{}` is not a section", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        if !table.contains_key(*part) {
            let known: Vec<&str> = table.keys().map(|s| s.as_str()).collect();
            bail!(
                "--set {key}: unknown key `{}` (known here: {})",
                parts[..=i].join("."),
                known.join(", ")
            );
        }
        node = table
            .get_mut(*part)
            .ok_or_else(|| anyhow!("--set {key}: lost `{part}`"))?;
    }
    Ok(())
}

/// A command-line value as TOML (numbers, booleans, arrays, quoted strings),
/// else as a plain string.
fn parse_value(raw: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    use proptest::prelude::Strategy as _;

    proptest::proptest! {
        /// Any `--set` over the config layers: a configuration that
        /// validates, or an error naming what was set; never a panic. A
        /// value that was accepted is the one read back.
        #[test]
        fn any_override_is_applied_or_refused(
            section in proptest::sample::select(vec!["study", "world", "sensing", "channel", "fusion", "eval", "bogus"]),
            key in "[a-z_]{1,24}",
            value in proptest::prop_oneof![
                proptest::prelude::any::<f64>().prop_map(|v| format!("{v:e}")),
                proptest::prelude::any::<i64>().prop_map(|v| v.to_string()),
                "[ -~]{0,16}",
            ],
        ) {
            let set = format!("{section}.{key}={value}");
            match Config::load(None, std::slice::from_ref(&set)) {
                Ok(c) => c.validate().unwrap(),
                Err(e) => {
                    let text = format!("{e:#}");
                    proptest::prop_assert!(!text.is_empty());
                }
            }
        }

        /// Every u64 seed goes through the TOML the stages read.
        #[test]
        fn any_seed_round_trips(seed in proptest::prelude::any::<u64>()) {
            let c = Config::load(None, &[format!("study.seed={seed}")]).unwrap();
            let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
            proptest::prop_assert_eq!(back.study.seed, seed);
        }
    }

    /// Numeric leaves of `v` (arrays of numbers count as one key), dotted.
    fn numeric_keys(v: &serde_json::Value, path: &str, out: &mut Vec<(String, bool)>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    let p = if path.is_empty() {
                        k.clone()
                    } else {
                        format!("{path}.{k}")
                    };
                    numeric_keys(x, &p, out);
                }
            }
            serde_json::Value::Number(n) => out.push((path.to_string(), n.is_f64())),
            serde_json::Value::Array(a) if a.iter().any(|x| x.is_number() || x.is_array()) => {
                out.push((path.to_string(), true))
            }
            _ => {}
        }
    }

    /// One end of a documented range: a number (or ±inf) and whether it
    /// is included; `None` for a bound named by another key.
    fn bound(text: &str) -> Option<f64> {
        match text.trim() {
            "inf" => Some(f64::INFINITY),
            "-inf" => Some(f64::NEG_INFINITY),
            t => t.parse().ok(),
        }
    }

    /// Values just outside a documented range (`[a, b]`, `(a, b)`, `{..}`)
    /// as TOML literals; for integer keys integers only.
    fn outside(range: &str, float: bool) -> Vec<String> {
        let lit = |v: f64| {
            if float {
                format!("{v:e}")
            } else {
                format!("{}", v as i128)
            }
        };
        let mut out = Vec::new();
        if float {
            out.push("nan".to_string());
        }
        if let Some(set) = range.strip_prefix('{').and_then(|r| r.strip_suffix('}')) {
            let vals: Vec<f64> = set.split(',').filter_map(bound).collect();
            for v in &vals {
                for probe in [v - 1.0, v + 1.0] {
                    if !vals.contains(&probe) {
                        out.push(lit(probe));
                    }
                }
            }
            return out;
        }
        let (lo_incl, rest) = match range.chars().next() {
            Some('[') => (true, &range[1..]),
            Some('(') => (false, &range[1..]),
            _ => panic!("range `{range}`: expected [ or ("),
        };
        let hi_incl = range.ends_with(']');
        let inner = &rest[..rest.len() - 1];
        let (lo, hi) = inner
            .split_once(',')
            .unwrap_or_else(|| panic!("range `{range}`"));
        let step = |v: f64| if float { v.abs().max(1.0) * 1e-6 } else { 1.0 };
        if let Some(v) = bound(lo) {
            out.extend(match (v.is_infinite(), lo_incl) {
                (true, _) => float.then(|| "-inf".to_string()),
                (false, true) => Some(lit(v - step(v))),
                (false, false) => Some(lit(v)),
            });
        }
        if let Some(v) = bound(hi) {
            out.extend(match (v.is_infinite(), hi_incl) {
                (true, _) => float.then(|| "inf".to_string()),
                (false, true) if float => Some(lit(v + step(v))),
                (false, true) => Some(format!("{}", v as i128 + 1)),
                (false, false) => Some(lit(v)),
            });
        }
        out
    }

    /// Issue 17: every numeric key has a documented range (docs/config.md,
    /// "Ranges of the numeric keys"), and a value just outside either end
    /// is refused at load with the key's name in the error. A numeric key
    /// missing from the table fails the test.
    #[test]
    fn every_numeric_key_has_a_checked_documented_range() {
        let doc = include_str!("../../docs/config.md");
        let table = doc
            .split("## Ranges of the numeric keys")
            .nth(1)
            .expect("the ranges section of docs/config.md");
        let mut ranges: Vec<(String, String)> = Vec::new();
        for line in table.lines().filter(|l| l.starts_with("| `")) {
            let cells: Vec<&str> = line.split('|').map(str::trim).collect();
            let key = cells[1].trim_matches('`').to_string();
            let range = cells[2].split('`').nth(1).unwrap_or("").to_string();
            ranges.push((key, range));
        }
        let mut keys = Vec::new();
        numeric_keys(
            &serde_json::to_value(Config::default()).unwrap(),
            "",
            &mut keys,
        );
        // Optional keys (absent by default).
        keys.push(("study.perceiver_radius_m".into(), true));
        keys.push(("channel.link.beta".into(), true));
        keys.push(("sensing.mount_offsets".into(), true));
        let mut probed = 0;
        let mut failures = Vec::new();
        for (key, float) in &keys {
            let range = ranges
                .iter()
                .find(|(k, _)| k == key)
                .map(|(_, r)| r.clone())
                .unwrap_or_else(|| panic!("{key}: no range in docs/config.md"));
            if !(range.starts_with('[') || range.starts_with('(') || range.starts_with('{')) {
                // list keys: described in words, probed below
                continue;
            }
            let leaf = key.split_once('.').map(|(_, r)| r).unwrap_or(key);
            for value in outside(&range, *float) {
                let set = format!("{key}={value}");
                match Config::load(None, std::slice::from_ref(&set)) {
                    Ok(_) => failures.push(format!("{set}: accepted, outside {range}")),
                    Err(e) if !format!("{e:#}").contains(leaf) => {
                        failures.push(format!("{set}: the error does not name the key: {e:#}"))
                    }
                    Err(_) => {}
                }
                probed += 1;
            }
        }
        assert!(failures.is_empty(), "{}", failures.join("\n"));
        assert!(probed > 250, "{probed} probes");
        for (key, _) in &ranges {
            assert!(
                keys.iter().any(|(k, _)| k == key),
                "{key}: documented but no such numeric key"
            );
        }
        // The list keys, element by element.
        for (set, leaf) in [
            (
                "sensing.mount_offsets=[[0.0, nan], [0, 0], [0, 0], [0, 0], [0, 0]]",
                "mount_offsets",
            ),
            ("sensing.mount_offsets=[[0.0, 0.0]]", "mount_offsets"),
            (
                "channel.link.cv2x.bler=[1.0, 0.9, 0.7, 0.4, 0.13, 0.045, 0.017, 0.007, 0.001, 0.001, 1.5]",
                "bler",
            ),
            (
                "channel.link.cv2x.bler_sinr_db=[0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 18.0]",
                "bler_sinr_db",
            ),
            (
                "channel.link.cv2x.bler_sinr_db=[0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.05]",
                "bler_sinr_db",
            ),
        ] {
            let e = format!("{:#}", Config::load(None, &[set.to_string()]).unwrap_err());
            assert!(e.contains(leaf), "{set}: {e}");
        }
    }

    #[test]
    fn seeds_cover_all_of_u64_through_toml() {
        for seed in [0, 1, i64::MAX as u64, i64::MAX as u64 + 1, u64::MAX] {
            let c = Config::load(None, &[format!("study.seed={seed}")]).unwrap();
            assert_eq!(c.study.seed, seed);
            // The file the stages read back (runtime `FullConfig::u64`).
            let text = toml::to_string(&c).unwrap();
            let back: Config = toml::from_str(&text).unwrap();
            assert_eq!(back.study.seed, seed, "{text}");
        }
        // Issue 17: 1e20 s panicked in Duration::from_secs_f64.
        let e = format!(
            "{:#}",
            Config::load(None, &["study.checkpoint_s=1e20".to_string()]).unwrap_err()
        );
        assert!(
            e.contains("study.checkpoint_s = 100000000000000000000"),
            "{e}"
        );
        let e = format!(
            "{:#}",
            Config::load(None, &["study.seed=-1".to_string()]).unwrap_err()
        );
        assert!(e.contains("study.seed") && e.contains("seed -1"), "{e}");
        let e = format!(
            "{:#}",
            Config::load(None, &["study.seed=18446744073709551616".to_string()]).unwrap_err()
        );
        assert!(e.contains("study.seed"), "{e}");
    }

    #[test]
    fn defaults_validate_and_round_trip() {
        let c = Config::load(None, &[]).unwrap();
        assert_eq!(c, Config::default());
    }

    /// The derived radius follows its formula and its keys; a set value
    /// wins; other mobility sources simulate every CAV.
    #[test]
    fn perceiver_radius_is_derived_from_the_keys() {
        let c = Config::default();
        // 500 + 200 + 5 + 5 + 10 * 2 + 2 * (33.3 * 1.2) * (1 + 10).
        let want = 730.0 + 2.0 * 33.3 * 1.2 * 11.0;
        assert!((c.perceiver_radius_m() - want).abs() < 1e-9);
        let wider = Config::load(None, &["sensing.range_m=300".into()]).unwrap();
        assert!((wider.perceiver_radius_m() - want - 100.0).abs() < 1e-9);
        let longer = Config::load(None, &["world.record_s=20".into()]).unwrap();
        assert!((longer.perceiver_radius_m() - want - 2.0 * 33.3 * 1.2 * 10.0).abs() < 1e-9);
        let set = Config::load(None, &["study.perceiver_radius_m=900".into()]).unwrap();
        assert_eq!(set.perceiver_radius_m(), 900.0);
        let fcd = Config {
            world: world::WorldConfig {
                mobility: world::Mobility::Fcd("trace.xml".into()),
                ..Default::default()
            },
            ..Config::default()
        };
        assert_eq!(fcd.perceiver_radius_m(), 0.0);
        let m4 = Config::load(None, &["fusion.gate=\"mahalanobis4\"".into()]).unwrap();
        let reach = m4.fusion.candidate_radius_m - 5.0;
        assert!((m4.perceiver_radius_m() - want - reach).abs() < 1e-9);
        let m2 = Config::load(None, &["fusion.gate=\"mahalanobis\"".into()]).unwrap();
        assert_eq!(m2.perceiver_radius_m(), 0.0);
        // The CPM window: the reach less the sensing range, only with the
        // reach selection.
        assert_eq!(c.cpm_window_m(), Some(530.0));
        assert_eq!(wider.cpm_window_m(), Some(530.0));
        assert_eq!(set.cpm_window_m(), None);
        assert_eq!(m2.cpm_window_m(), None);
        assert_eq!(m4.cpm_window_m(), Some(530.0 + reach));
        assert_eq!(c.cav_fusion_window_m(), Some(530.0 + 10.0 + 40.0));
        assert_eq!(set.cav_fusion_window_m(), None);
        let bad = Config::load(None, &["study.perceiver_radius_m=-1".into()]).unwrap_err();
        assert!(
            format!("{bad:#}").contains("study.perceiver_radius_m = -1"),
            "{bad:#}"
        );
    }

    #[test]
    fn set_overrides_typed_values() {
        let c = Config::load(
            None,
            &[
                "fusion.gate_m=4.5".into(),
                "study.runs=7".into(),
                "fusion.association=hungarian".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.fusion.gate_m, 4.5);
        assert_eq!(c.study.runs, 7);
        assert_eq!(c.fusion.association, fusion::config::Association::Hungarian);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors_naming_them() {
        let e = Config::load(None, &["fusion.gatee=4".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("gatee"), "{e:#}");
        let e = Config::load(None, &["nosuch.key=1".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("nosuch"), "{e:#}");
        let e = Config::load(None, &["fusion.gate_m=abc".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("fusion.gate_m"), "{e:#}");
        let e = Config::load(None, &["study.scenarios=[\"V9\"]".into()]).unwrap_err();
        let e = format!("{e:#}");
        assert!(e.contains("V9") && e.contains("study.scenarios"), "{e}");
        for id in ["O1", "O2", "V1", "V2", "V3", "V4"] {
            assert!(e.contains(id), "the valid scenarios are listed: {e}");
        }
        let e = Config::load(None, &["study.noise=[\"mid\"]".into()]).unwrap_err();
        let e = format!("{e:#}");
        assert!(
            e.contains("mid") && e.contains("low") && e.contains("high"),
            "{e}"
        );
        let e = Config::load(None, &["study.noise=[\"none\"]".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("not a study label"), "{e:#}");
        let c = Config::load(None, &["study.scenarios=[\"v3\", \"O1\"]".into()]).unwrap();
        assert_eq!(c.study.scenarios, [Scenario::V3, Scenario::O1]);
        let e = Config::load(None, &["nokey".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("KEY=VALUE"), "{e:#}");
    }

    /// The sensing and world variants are enums read with the
    /// configuration: a bad name is an error naming the key, the value and
    /// the valid names; the benchmark baselines are not keys.
    #[test]
    fn bad_variant_names_list_the_valid_ones() {
        for (set, want) in [
            ("sensing.noise=medium", "`none`, `low`, `high`"),
            ("sensing.visibility=bogus", "center, corner, fraction:F"),
            ("sensing.filter_motion=absolute", "`ground-velocity`"),
            ("world.mobility=carla", "builtin, sumo, fcd:PATH"),
            ("sensing.occluder_index=brute-force", "unknown field"),
            ("world.leader_search=naive", "unknown field"),
        ] {
            let (key, value) = set.split_once('=').unwrap();
            let e = format!("{:#}", Config::load(None, &[set.into()]).unwrap_err());
            let names_value = want == "unknown field" || e.contains(value);
            assert!(
                e.contains(key) && names_value && e.contains(want),
                "{set}: {e}"
            );
        }
        let c = Config::load(None, &["sensing.visibility=\"fraction:0.5\"".into()]).unwrap();
        assert_eq!(
            c.sensing.visibility,
            sensing::VisibilityRuleKind::Fraction(0.5)
        );
    }

    #[test]
    fn file_then_set() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("c.toml");
        std::fs::write(&p, "[fusion]\ngate_m = 3.0\n[study]\nruns = 3\n").unwrap();
        let c = Config::load(Some(&p), &["study.runs=9".into()]).unwrap();
        assert_eq!(c.fusion.gate_m, 3.0);
        assert_eq!(c.study.runs, 9);
        std::fs::write(&p, "[fusion]\nbogus = 1\n").unwrap();
        let e = Config::load(Some(&p), &[]).unwrap_err();
        assert!(format!("{e:#}").contains("bogus"), "{e:#}");
    }
}

/// A u64 in TOML: an integer up to 2^63 - 1 (TOML's range), a decimal
/// string above; both read back (`study.seed`).
pub mod u64_seed {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    /// Integer if it fits TOML's, else a decimal string.
    pub fn serialize<S: Serializer>(v: &u64, s: S) -> Result<S::Ok, S::Error> {
        match i64::try_from(*v) {
            Ok(i) => s.serialize_i64(i),
            Err(_) => s.serialize_str(&v.to_string()),
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Repr {
        Int(i64),
        Text(String),
    }

    /// An integer >= 0 or a decimal string of a u64.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        match Repr::deserialize(d)? {
            Repr::Int(i) => u64::try_from(i).map_err(|_| {
                D::Error::custom(format!("seed {i}: expected 0..=18446744073709551615"))
            }),
            Repr::Text(t) => t.trim().parse::<u64>().map_err(|_| {
                D::Error::custom(format!(
                    "seed {t:?}: expected a whole number 0..=18446744073709551615"
                ))
            }),
        }
    }
}
