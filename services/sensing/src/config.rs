//! The stage configuration ([`SensingConfig`], TOML section `[sensing]`) and
//! its named variants: [`NoiseModel`] and [`FilterMotion`] are kebab-case
//! serde enums (an unknown name is a deserialisation error that lists the
//! valid ones); [`VisibilityRuleKind`] carries a parameter (`fraction:F`)
//! and is read from its string by [`VisibilityRuleKind::parse`], whose
//! error lists the valid forms.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Configuration of the sensing stage (docs/model.md §2-§3). Every field has the
/// docs/model.md default; unknown keys are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensingConfig {
    /// Sensors per perceiving vehicle (docs/model.md §2: S = 5).
    pub sensors: u32,
    /// Sensor range, m: an object is detectable if its centre is at most
    /// this far from the sensor (docs/model.md §2: 200 m).
    pub range_m: f64,
    /// Visibility rule (docs/model.md §2): `"center"` (default), `"corner"` or
    /// `"fraction:F"` with 0 < F <= 1.
    pub visibility: VisibilityRuleKind,
    /// Rays per object for the `fraction:F` rule: the object's angular
    /// extent is split into this many equal sub-angles, each tested at its
    /// middle ray (docs/model.md is silent; 64 resolves 1/64 of the extent).
    pub fraction_rays: u32,
    /// Noise model (docs/model.md §2): `"none"`, `"low"` (default) or `"high"`.
    pub noise: NoiseModel,
    /// White-noise acceleration spectral density per axis, m^2/s^3
    /// (docs/model.md §3: 1.0).
    pub q: f64,
    /// Motion model of the per-sensor filters (docs/model.md §3):
    /// `"relative"` (default, the model as written: the prediction moves
    /// the relative position by (v - v_host) dt) or `"ground-velocity"`
    /// (the §3 reading: it moves it by v dt, the host's own motion not
    /// compensated; see docs/sensing.md, "Filter motion").
    pub filter_motion: FilterMotion,
    /// A filter dies once its object has gone undetected for longer than
    /// this, s (docs/model.md §3: 1.0).
    pub coast_limit_s: f64,
    /// Lower bound on every diagonal element of an output covariance
    /// (docs/model.md §3: 1e-4), so that noise `none` still gives a positive
    /// definite covariance.
    pub cov_floor: f64,
    /// `true`: the measurement is the full state (H = I4, docs/model.md §3);
    /// `false`: position only (H = [I2 0]), velocity estimated by the filter.
    pub measure_velocity: bool,
    /// Standard deviation of the initial velocity per axis, m/s, used only
    /// with `measure_velocity = false` (the first detection then gives no
    /// velocity; the filter starts at v = 0 with this spread). docs/model.md is
    /// silent; 40 m/s covers highway speeds in both directions.
    pub init_velocity_sigma: f64,
    /// Mount offset of each sensor, [dx, dy] in the vehicle frame (x forward
    /// along the heading, y to the left), m. Empty = every sensor at the
    /// vehicle's centre (docs/model.md §2); otherwise exactly `sensors` entries.
    pub mount_offsets: Vec<[f64; 2]>,
    /// The measurement variance the per-sensor filters assume, relative to
    /// the true one (R_filter = scale R, docs/model.md §3 uses 1): below 1 the
    /// filters are overconfident, above 1 underconfident; the measurements
    /// themselves keep the true noise. For measuring how fusion copes with
    /// inconsistent covariances (ANEES shows the effect).
    pub filter_noise_scale: f64,
}

impl Default for SensingConfig {
    fn default() -> Self {
        SensingConfig {
            sensors: 5,
            range_m: 200.0,
            visibility: VisibilityRuleKind::Center,
            fraction_rays: 64,
            noise: NoiseModel::Low,
            q: 1.0,
            filter_motion: FilterMotion::Relative,
            coast_limit_s: 1.0,
            cov_floor: 1e-4,
            measure_velocity: true,
            init_velocity_sigma: 40.0,
            mount_offsets: Vec::new(),
            filter_noise_scale: 1.0,
        }
    }
}

/// Largest accepted sensor count (keeps the per-tick work bounded).
pub const MAX_SENSORS: u32 = 64;

impl SensingConfig {
    /// Checks every value; the error names the key, the value and the limit.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.sensors == 0 || self.sensors > MAX_SENSORS {
            return Err(ConfigError::Invalid {
                key: "sensors",
                value: self.sensors.to_string(),
                expected: "an integer in 1..=64",
            });
        }
        let positive = [
            ("range_m", self.range_m),
            ("q", self.q),
            ("cov_floor", self.cov_floor),
            ("init_velocity_sigma", self.init_velocity_sigma),
            ("filter_noise_scale", self.filter_noise_scale),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::Invalid {
                    key,
                    value: v.to_string(),
                    expected: "a finite number > 0",
                });
            }
        }
        if !(self.coast_limit_s.is_finite() && self.coast_limit_s >= 0.0) {
            return Err(ConfigError::Invalid {
                key: "coast_limit_s",
                value: self.coast_limit_s.to_string(),
                expected: "a finite number >= 0",
            });
        }
        if self.fraction_rays == 0 || self.fraction_rays > 4096 {
            return Err(ConfigError::Invalid {
                key: "fraction_rays",
                value: self.fraction_rays.to_string(),
                expected: "an integer in 1..=4096",
            });
        }
        if !self.mount_offsets.is_empty() && self.mount_offsets.len() != self.sensors as usize {
            return Err(ConfigError::Invalid {
                key: "mount_offsets",
                value: format!("{} entries", self.mount_offsets.len()),
                expected: "empty or exactly `sensors` entries",
            });
        }
        if let Some(o) = self
            .mount_offsets
            .iter()
            .find(|o| !(o[0].is_finite() && o[1].is_finite()))
        {
            return Err(ConfigError::Invalid {
                key: "mount_offsets",
                value: format!("[{}, {}]", o[0], o[1]),
                expected: "finite offsets",
            });
        }
        Ok(())
    }

    /// Mount offset of `sensor` in the vehicle frame (zero when unset).
    pub fn mount_offset(&self, sensor: u32) -> [f64; 2] {
        self.mount_offsets
            .get(sensor as usize)
            .copied()
            .unwrap_or([0.0, 0.0])
    }
}

/// The visibility rules of docs/model.md §2, written `center`, `corner` or
/// `fraction:F` in the configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum VisibilityRuleKind {
    /// The segment to the object's centre crosses no other footprint.
    Center,
    /// The centre or at least one corner has an unblocked segment.
    Corner,
    /// At least this fraction of the subtended angle is uncovered.
    Fraction(f64),
}

impl VisibilityRuleKind {
    /// Valid names, for error messages.
    pub const NAMES: &'static str = "center, corner, fraction:F (0 < F <= 1)";

    /// Parses a rule as the configuration writes it; the error lists the
    /// valid forms.
    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        let unknown = || ConfigError::UnknownName {
            key: "visibility",
            value: name.to_string(),
            valid: Self::NAMES,
        };
        match name {
            "center" => Ok(VisibilityRuleKind::Center),
            "corner" => Ok(VisibilityRuleKind::Corner),
            _ => {
                let f = name
                    .strip_prefix("fraction:")
                    .ok_or_else(unknown)?
                    .parse::<f64>()
                    .map_err(|_| unknown())?;
                if f.is_finite() && f > 0.0 && f <= 1.0 {
                    Ok(VisibilityRuleKind::Fraction(f))
                } else {
                    Err(unknown())
                }
            }
        }
    }
}

impl std::str::FromStr for VisibilityRuleKind {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        Self::parse(s)
    }
}

impl TryFrom<String> for VisibilityRuleKind {
    type Error = ConfigError;
    fn try_from(s: String) -> Result<Self, ConfigError> {
        Self::parse(&s)
    }
}

impl From<VisibilityRuleKind> for String {
    fn from(v: VisibilityRuleKind) -> String {
        v.to_string()
    }
}

impl std::fmt::Display for VisibilityRuleKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VisibilityRuleKind::Center => f.write_str("center"),
            VisibilityRuleKind::Corner => f.write_str("corner"),
            VisibilityRuleKind::Fraction(x) => write!(f, "fraction:{x}"),
        }
    }
}

/// The noise models of docs/model.md §2: standard deviations as functions of
/// the sensor-to-object distance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseModel {
    /// No noise.
    None,
    /// sigma_pos = sigma_vel = d / 1000.
    Low,
    /// sigma_pos = 0.01 + d / 20, sigma_vel = d / 1000.
    High,
}

impl NoiseModel {
    /// The configuration name.
    pub fn name(self) -> &'static str {
        match self {
            NoiseModel::None => "none",
            NoiseModel::Low => "low",
            NoiseModel::High => "high",
        }
    }

    /// (sigma_pos in m, sigma_vel in m/s) at distance `d` m (docs/model.md §2).
    pub fn sigmas(self, d: f64) -> (f64, f64) {
        match self {
            NoiseModel::None => (0.0, 0.0),
            NoiseModel::Low => (d / 1000.0, d / 1000.0),
            NoiseModel::High => (0.01 + d / 20.0, d / 1000.0),
        }
    }
}

impl std::str::FromStr for NoiseModel {
    type Err = serde::de::value::Error;
    /// Reads a name as the configuration does (the error lists the valid
    /// names).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        use serde::de::IntoDeserializer;
        Self::deserialize(s.into_deserializer())
    }
}

impl std::fmt::Display for NoiseModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The motion model of the per-sensor filters (docs/model.md §3). Both keep the
/// state [x, y, vx, vy] with the position relative to the host's centre and
/// the velocity over the ground, and both measure the ground velocity; they
/// differ only in the prediction of the relative position.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FilterMotion {
    /// docs/model.md §3 as written: x_rel += (v - v_host) dt, v_host the host's
    /// velocity at the tick the prediction starts from.
    #[default]
    Relative,
    /// The §3 reading: x_rel += v dt, the object's ground velocity only;
    /// the host's own motion is not compensated in the prediction (the
    /// filter is then consistent only for a host at rest, see
    /// docs/sensing.md).
    GroundVelocity,
}

impl FilterMotion {
    /// The configuration name.
    pub fn name(self) -> &'static str {
        match self {
            FilterMotion::Relative => "relative",
            FilterMotion::GroundVelocity => "ground-velocity",
        }
    }

    /// The host velocity that the prediction subtracts from the object's
    /// (docs/model.md §3): `v_host` itself for [`FilterMotion::Relative`] (so
    /// the default passes its operand through unchanged, bit for bit),
    /// zero for [`FilterMotion::GroundVelocity`].
    #[inline]
    pub fn host_term(self, v_host: [f64; 2]) -> [f64; 2] {
        match self {
            FilterMotion::Relative => v_host,
            FilterMotion::GroundVelocity => [0.0, 0.0],
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_model_values_and_valid() {
        let c = SensingConfig::default();
        assert_eq!(c.sensors, 5);
        assert_eq!(c.range_m, 200.0);
        assert_eq!(c.visibility, VisibilityRuleKind::Center);
        assert_eq!(c.noise, NoiseModel::Low);
        assert_eq!(c.q, 1.0);
        assert_eq!(c.coast_limit_s, 1.0);
        assert_eq!(c.cov_floor, 1e-4);
        assert!(c.measure_velocity);
        assert_eq!(c.filter_motion, FilterMotion::Relative);
        c.validate().unwrap();
    }

    #[test]
    fn toml_round_trip_and_unknown_key() {
        let c: SensingConfig = toml::from_str(
            "noise = \"high\"\nvisibility = \"fraction:0.5\"\nfilter_motion = \"ground-velocity\"",
        )
        .unwrap();
        assert_eq!(c.noise, NoiseModel::High);
        assert_eq!(c.visibility, VisibilityRuleKind::Fraction(0.5));
        assert_eq!(c.filter_motion, FilterMotion::GroundVelocity);
        c.validate().unwrap();
        let back: SensingConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        assert!(toml::from_str::<SensingConfig>("nosie = \"high\"").is_err());
        // the benchmark baseline is not a key of the user schema
        assert!(toml::from_str::<SensingConfig>("occluder_index = \"brute-force\"").is_err());
    }

    /// A bad name is refused when the configuration is read, and the
    /// message names the key, the value and the valid names.
    #[test]
    fn bad_names_list_the_valid_ones() {
        let cases = [
            (
                "visibility",
                "\"fraction:1.5\"",
                "center, corner, fraction:F",
            ),
            ("visibility", "\"bogus\"", "center, corner, fraction:F"),
            ("noise", "\"medium\"", "`none`, `low`, `high`"),
            (
                "filter_motion",
                "\"absolute\"",
                "`relative` or `ground-velocity`",
            ),
        ];
        for (key, value, valid) in cases {
            let e = toml::from_str::<SensingConfig>(&format!("{key} = {value}"))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(key) && e.contains(value.trim_matches('"')) && e.contains(valid),
                "{key}: {e}"
            );
        }
    }

    #[test]
    fn bad_values_name_the_key() {
        let mut c = SensingConfig {
            range_m: -1.0,
            ..Default::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("range_m"));
        c.range_m = 200.0;
        c.mount_offsets = vec![[0.0, 0.0]; 2];
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("mount_offsets")
        );
    }

    #[test]
    fn sigma_formulas() {
        assert_eq!(NoiseModel::None.sigmas(100.0), (0.0, 0.0));
        assert_eq!(NoiseModel::Low.sigmas(100.0), (0.1, 0.1));
        let (p, v) = NoiseModel::High.sigmas(100.0);
        assert!((p - 5.01).abs() < 1e-12 && (v - 0.1).abs() < 1e-12);
    }
}
