//! The scenarios of docs/model.md §6 and the noise levels of §2.

use anyhow::{Result, bail};

/// A scenario of docs/model.md §6.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Scenario {
    /// Onboard only, no sensing error.
    O1,
    /// Onboard only, sensing error.
    O2,
    /// Onboard + V2X, no error at all.
    V1,
    /// + sensing error.
    V2,
    /// + packet loss.
    V3,
    /// + GNSS error.
    V4,
}

impl Scenario {
    /// All scenarios in table order.
    pub const ALL: [Scenario; 6] = [
        Scenario::O1,
        Scenario::O2,
        Scenario::V1,
        Scenario::V2,
        Scenario::V3,
        Scenario::V4,
    ];

    /// The id as in docs/model.md §6.
    pub fn id(self) -> &'static str {
        match self {
            Scenario::O1 => "O1",
            Scenario::O2 => "O2",
            Scenario::V1 => "V1",
            Scenario::V2 => "V2",
            Scenario::V3 => "V3",
            Scenario::V4 => "V4",
        }
    }

    /// Parses an id (case-insensitive).
    pub fn from_id(s: &str) -> Result<Scenario> {
        for sc in Scenario::ALL {
            if sc.id().eq_ignore_ascii_case(s.trim()) {
                return Ok(sc);
            }
        }
        bail!("unknown scenario `{s}`: expected one of O1, O2, V1, V2, V3, V4")
    }

    /// Sensing error on (docs/model.md §6).
    pub fn sensing_error(self) -> bool {
        !matches!(self, Scenario::O1 | Scenario::V1)
    }

    /// CPMs are fused.
    pub fn uses_v2x(self) -> bool {
        !matches!(self, Scenario::O1 | Scenario::O2)
    }

    /// Packet losses on (the configured link model; otherwise ideal).
    pub fn packet_loss(self) -> bool {
        matches!(self, Scenario::V3 | Scenario::V4)
    }

    /// GNSS error on (the configured GNSS model; otherwise exact fixes).
    pub fn gnss_error(self) -> bool {
        matches!(self, Scenario::V4)
    }
}

/// Sensing noise level (docs/model.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum NoiseLevel {
    /// No sensing error.
    None,
    /// sigma_pos = sigma_vel = d / 1000.
    Low,
    /// sigma_pos = 0.01 + d / 20, sigma_vel = d / 1000.
    High,
}

impl NoiseLevel {
    /// Config name, as `sensing.noise` takes it.
    pub fn name(self) -> &'static str {
        match self {
            NoiseLevel::None => "none",
            NoiseLevel::Low => "low",
            NoiseLevel::High => "high",
        }
    }

    /// Parses `low` or `high` (the study's labels).
    pub fn from_name(s: &str) -> Result<NoiseLevel> {
        match s.trim() {
            "low" => Ok(NoiseLevel::Low),
            "high" => Ok(NoiseLevel::High),
            "none" => bail!(
                "noise level `none` is not a study label: O1 and V1 are the scenarios without sensing error; use low, high"
            ),
            other => bail!("unknown noise level `{other}`: expected low or high"),
        }
    }

    /// The noise level a scenario uses under the study label `label`.
    pub fn for_scenario(sc: Scenario, label: NoiseLevel) -> NoiseLevel {
        if sc.sensing_error() {
            label
        } else {
            NoiseLevel::None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_of_model_section_6() {
        use Scenario::*;
        let t: Vec<(bool, bool, bool, bool)> = Scenario::ALL
            .iter()
            .map(|s| {
                (
                    s.sensing_error(),
                    s.uses_v2x(),
                    s.packet_loss(),
                    s.gnss_error(),
                )
            })
            .collect();
        assert_eq!(
            t,
            vec![
                (false, false, false, false),
                (true, false, false, false),
                (false, true, false, false),
                (true, true, false, false),
                (true, true, true, false),
                (true, true, true, true),
            ]
        );
        assert_eq!(Scenario::from_id("v3").unwrap(), V3);
        assert!(Scenario::from_id("V7").is_err());
        assert_eq!(
            NoiseLevel::for_scenario(O1, NoiseLevel::High),
            NoiseLevel::None
        );
        assert_eq!(
            NoiseLevel::for_scenario(V4, NoiseLevel::High),
            NoiseLevel::High
        );
    }
}
