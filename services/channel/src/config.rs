//! Configuration of the channel stage: the `[channel]` TOML section with
//! its nested `[channel.cpm]`, `[channel.gnss]` and `[channel.link]`
//! sections (`[channel.link.cv2x]` for the radio constants of CV2X.md §2).
//!
//! Defaults are docs/model.md §4 and CV2X.md §2. Named variants are serde
//! enums, written as kebab-case names in the file; an unknown name fails
//! deserialisation with a message that lists the valid names, so a config
//! that deserialises never holds an unknown name.

use serde::{Deserialize, Serialize};

use crate::cv2x::Cv2xParams;
use crate::error::{ChannelError, check};

/// Declares a named enum: serde reads and writes it as the variant's
/// name (an unknown name is an error that lists the valid ones), `name`
/// gives the name back (`Display` too).
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        $ty:ident, {
            $( $(#[$vmeta:meta])* $variant:ident => $name:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        pub enum $ty {
            $( $(#[$vmeta])* #[serde(rename = $name)] $variant ),+
        }

        impl $ty {
            /// The configuration name.
            pub fn name(self) -> &'static str {
                match self {
                    $( $ty::$variant => $name, )+
                }
            }
        }

        impl std::fmt::Display for $ty {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

named_enum! {
    /// CPM object inclusion rule (docs/model.md §4.1).
    Inclusion, {
        /// Every perceived object, every CPM (SAE J3224; the study).
        All => "all",
        /// ETSI TS 103 324 dynamic inclusion rules (new, moved, speed or
        /// heading changed, or last included long enough ago).
        Etsi => "etsi",
    }
}

named_enum! {
    /// CPM content (docs/model.md §4.1).
    Content, {
        /// The CAV's own fused view: one virtual sensor at the receiver.
        Fused => "fused",
        /// Each sensor's tracks unfused, tagged by `sub_source`.
        Raw => "raw",
    }
}

named_enum! {
    /// What to do when more objects qualify than a CPM can carry.
    OverflowRule, {
        /// Keep the objects nearest to the transmitter; the rest are counted
        /// in `Cpm::overflow` (and left pending under `etsi`).
        NearestFirst => "nearest-first",
    }
}

named_enum! {
    /// GNSS error model (docs/model.md §4.2).
    GnssKind, {
        /// Exact fixes.
        None => "none",
        /// Independent Gaussian error per vehicle, axis and tick (the study).
        Iid => "iid",
        /// First-order Gauss-Markov error per vehicle and axis (stationary
        /// sigma, correlation time `correlation_time_s`).
        GaussMarkov => "gauss-markov",
    }
}

named_enum! {
    /// Packet delivery model (docs/model.md §4.3).
    LinkKind, {
        /// Every CPM arrives (scenarios without packet loss).
        Ideal => "ideal",
        /// Every CPM arrives with the one probability `fixed_pdr`.
        FixedPdr => "fixed-pdr",
        /// The analytical C-V2X Mode 4 model of CV2X.md.
        Cv2xMode4 => "cv2x-mode4",
    }
}

named_enum! {
    /// Which density is the beta of the C-V2X model (CV2X.md §2).
    BetaSource, {
        /// All vehicles per metre of road (0.06 veh/m in the study).
        Density => "density",
        /// Transmitting vehicles (CAVs) per metre of road only.
        Transmitters => "transmitters",
    }
}

/// The `[channel]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ChannelConfig {
    /// CPM generation (docs/model.md §4.1).
    pub cpm: CpmConfig,
    /// GNSS error (docs/model.md §4.2).
    pub gnss: GnssConfig,
    /// Packet delivery (docs/model.md §4.3, CV2X.md).
    pub link: LinkConfig,
}

impl ChannelConfig {
    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), ChannelError> {
        self.cpm.validate()?;
        self.gnss.validate()?;
        self.link.validate()
    }
}

/// The `[channel.cpm]` section (docs/model.md §4.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CpmConfig {
    /// Object inclusion rule: `"all"` (default) or `"etsi"`.
    pub inclusion: Inclusion,
    /// Content: `"fused"` (default, the CAV's own fusion output) or `"raw"`
    /// (each sensor's tracks).
    pub content: Content,
    /// Rule applied when more objects qualify than `max_objects`:
    /// `"nearest-first"` (default).
    pub overflow: OverflowRule,
    /// Capacity of one CPM in objects, 1..=256 (`ipc_types::MAX_TRACKS`,
    /// default).
    pub max_objects: usize,
    /// ETSI rule: include an object that moved more than this since it was
    /// last included, m (default 4).
    pub etsi_position_m: f64,
    /// ETSI rule: include an object whose speed changed by more than this
    /// since it was last included, m/s (default 0.5).
    pub etsi_speed_mps: f64,
    /// ETSI rule: include an object whose heading (direction of its
    /// velocity) changed by more than this since it was last included,
    /// degrees (default 4).
    pub etsi_heading_deg: f64,
    /// ETSI rule: include an object last included this long ago or more, s
    /// (default 1).
    pub etsi_max_interval_s: f64,
}

impl Default for CpmConfig {
    fn default() -> Self {
        CpmConfig {
            inclusion: Inclusion::All,
            content: Content::Fused,
            overflow: OverflowRule::NearestFirst,
            max_objects: ipc_types::MAX_TRACKS,
            etsi_position_m: 4.0,
            etsi_speed_mps: 0.5,
            etsi_heading_deg: 4.0,
            etsi_max_interval_s: 1.0,
        }
    }
}

impl CpmConfig {
    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), ChannelError> {
        let m = self.max_objects as f64;
        check(
            "channel.cpm.max_objects",
            m,
            (1..=ipc_types::MAX_TRACKS).contains(&self.max_objects),
            "an integer in 1..=256",
        )?;
        for (key, v) in [
            ("channel.cpm.etsi_position_m", self.etsi_position_m),
            ("channel.cpm.etsi_speed_mps", self.etsi_speed_mps),
            ("channel.cpm.etsi_heading_deg", self.etsi_heading_deg),
            ("channel.cpm.etsi_max_interval_s", self.etsi_max_interval_s),
        ] {
            check(key, v, v >= 0.0, "a finite value >= 0")?;
        }
        Ok(())
    }
}

/// The `[channel.gnss]` section (docs/model.md §4.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssConfig {
    /// `"none"`, `"iid"` (default) or `"gauss-markov"`.
    pub model: GnssKind,
    /// Standard deviation of the error on each axis, m (default 2). For
    /// `gauss-markov` it is the stationary standard deviation.
    pub sigma_m: f64,
    /// Correlation time of the `gauss-markov` error, s (default 10): the
    /// autocorrelation at lag t is exp(-t / correlation_time_s).
    pub correlation_time_s: f64,
}

impl Default for GnssConfig {
    fn default() -> Self {
        GnssConfig {
            model: GnssKind::Iid,
            sigma_m: 2.0,
            correlation_time_s: 10.0,
        }
    }
}

impl GnssConfig {
    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), ChannelError> {
        check(
            "channel.gnss.sigma_m",
            self.sigma_m,
            self.sigma_m >= 0.0,
            "a finite value >= 0",
        )?;
        check(
            "channel.gnss.correlation_time_s",
            self.correlation_time_s,
            self.correlation_time_s > 0.0,
            "a finite value > 0",
        )
    }
}

/// The `[channel.link]` section (docs/model.md §4.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// `"ideal"`, `"fixed-pdr"` or `"cv2x-mode4"` (default; scenarios without
    /// packet loss use `"ideal"`).
    pub model: LinkKind,
    /// Delivery probability of `fixed-pdr`, 0..=1 (default 0.9).
    pub fixed_pdr: f64,
    /// Which density is beta: `"density"` (default, all vehicles per metre)
    /// or `"transmitters"` (CAVs per metre).
    pub beta_source: BetaSource,
    /// Explicit beta in veh/m overriding `beta_source` (default: none).
    pub beta: Option<f64>,
    /// Distance step of the precomputed PDR table, m (default 5).
    pub grid_step_m: f64,
    /// Last distance of the table, m (default 1000); past it the PDR keeps
    /// falling with the sensing term (see `docs/channel.md`).
    pub max_distance_m: f64,
    /// `cv2x-mode4` only: reuse one collision draw per link for a whole
    /// reservation (round(tau) ticks) instead of drawing every packet
    /// (default false: independent losses, as the study). The PDR per packet
    /// is unchanged; collision losses come in bursts.
    pub bursty: bool,
    /// Radio and scheduling constants of CV2X.md §2 (transmit power
    /// `power_dbm` = 23 among them).
    pub cv2x: Cv2xParams,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            model: LinkKind::Cv2xMode4,
            fixed_pdr: 0.9,
            beta_source: BetaSource::Density,
            beta: None,
            grid_step_m: 5.0,
            max_distance_m: 1000.0,
            bursty: false,
            cv2x: Cv2xParams::default(),
        }
    }
}

impl LinkConfig {
    /// Checks every value; the error names the key and the value.
    pub fn validate(&self) -> Result<(), ChannelError> {
        check(
            "channel.link.fixed_pdr",
            self.fixed_pdr,
            (0.0..=1.0).contains(&self.fixed_pdr),
            "a probability in 0..=1",
        )?;
        if let Some(b) = self.beta {
            check(
                "channel.link.beta",
                b,
                (0.0..=1.0).contains(&b),
                "a density in 0..=1 veh/m",
            )?;
        }
        check(
            "channel.link.grid_step_m",
            self.grid_step_m,
            self.grid_step_m >= 0.1 && self.grid_step_m <= 100.0,
            "a step in 0.1..=100 m",
        )?;
        check(
            "channel.link.max_distance_m",
            self.max_distance_m,
            self.max_distance_m >= self.grid_step_m && self.max_distance_m <= 5000.0,
            "a distance in grid_step_m..=5000 m",
        )?;
        self.cv2x.validate()
    }

    /// The beta (veh/m) this configuration asks for on a road of
    /// `road_length_m` holding `gt`'s vehicles: the explicit `beta` if set,
    /// else all vehicles (`density`) or the CAVs only (`transmitters`) per
    /// metre.
    pub fn beta_for(&self, gt: &ipc_types::GroundTruthFrame, road_length_m: f64) -> f64 {
        if let Some(b) = self.beta {
            return b;
        }
        let n = match self.beta_source {
            BetaSource::Density => gt.vehicles().len(),
            BetaSource::Transmitters => gt.vehicles().iter().filter(|v| v.is_cav()).count(),
        };
        if road_length_m > 0.0 {
            n as f64 / road_length_m
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_roundtrip_and_validate() {
        let c = ChannelConfig::default();
        c.validate().unwrap();
        let s = toml::to_string(&c).unwrap();
        let back: ChannelConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, c);
        assert_eq!(c.gnss.sigma_m, 2.0);
        assert_eq!(c.cpm.etsi_position_m, 4.0);
        assert_eq!(c.link.cv2x.power_dbm, 23.0);
    }

    #[test]
    fn names_parse_and_unknown_lists_valid() {
        let c: ChannelConfig = toml::from_str(
            "[cpm]\ninclusion = \"etsi\"\ncontent = \"raw\"\n[gnss]\nmodel = \"gauss-markov\"\n[link]\nmodel = \"fixed-pdr\"\nbeta = 0.1\n",
        )
        .unwrap();
        assert_eq!(c.cpm.inclusion, Inclusion::Etsi);
        assert_eq!(c.cpm.content, Content::Raw);
        assert_eq!(c.gnss.model, GnssKind::GaussMarkov);
        assert_eq!(c.link.model, LinkKind::FixedPdr);
        assert_eq!(c.link.beta, Some(0.1));
        for (section, key, valid) in [
            ("link", "model", &["ideal", "fixed-pdr", "cv2x-mode4"][..]),
            ("link", "beta_source", &["density", "transmitters"][..]),
            ("gnss", "model", &["none", "iid", "gauss-markov"][..]),
            ("cpm", "inclusion", &["all", "etsi"][..]),
            ("cpm", "content", &["fused", "raw"][..]),
            ("cpm", "overflow", &["nearest-first"][..]),
        ] {
            let text = format!("[{section}]\n{key} = \"lte\"\n");
            let e = toml::from_str::<ChannelConfig>(&text)
                .unwrap_err()
                .to_string();
            assert!(e.contains("lte"), "{e}");
            for name in valid {
                assert!(e.contains(&format!("`{name}`")), "{section}.{key}: {e}");
            }
        }
        assert_eq!(LinkKind::Cv2xMode4.to_string(), "cv2x-mode4");
        assert_eq!(
            toml::to_string(&c).unwrap().matches("gauss-markov").count(),
            1
        );
        let unknown: Result<ChannelConfig, _> = toml::from_str("[link]\nspeed = 1\n");
        assert!(unknown.is_err());
    }

    #[test]
    fn validation_names_key() {
        let mut c = ChannelConfig::default();
        c.gnss.sigma_m = -1.0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("channel.gnss.sigma_m")
        );
        let mut c = ChannelConfig::default();
        c.link.fixed_pdr = 1.5;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("channel.link.fixed_pdr")
        );
        let mut c = ChannelConfig::default();
        c.cpm.max_objects = 0;
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("max_objects")
        );
    }
}
