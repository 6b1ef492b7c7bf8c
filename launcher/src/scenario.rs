//! The scenarios of docs/model.md §6 and the noise levels of §2.

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

/// A scenario of docs/model.md §6: the one definition, shared with the
/// stage processes.
pub use v2x_common::scenario::Scenario;

/// Sensing noise level (docs/model.md §2); in files its name (`none`,
/// `low`, `high`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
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

    /// `self` if it is a study label (`low`, `high`); `none` is not one.
    pub fn as_label(self) -> Result<NoiseLevel> {
        if self == NoiseLevel::None {
            bail!(
                "noise level `none` is not a study label: O1 and V1 are the scenarios without sensing error; use low, high"
            );
        }
        Ok(self)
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

impl From<NoiseLevel> for sensing::NoiseModel {
    /// The sensing stage's noise model of the level (`sensing.noise`).
    fn from(level: NoiseLevel) -> sensing::NoiseModel {
        match level {
            NoiseLevel::None => sensing::NoiseModel::None,
            NoiseLevel::Low => sensing::NoiseModel::Low,
            NoiseLevel::High => sensing::NoiseModel::High,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_labels() {
        use Scenario::*;
        assert_eq!(
            NoiseLevel::for_scenario(O1, NoiseLevel::High),
            NoiseLevel::None
        );
        assert_eq!(
            NoiseLevel::for_scenario(V4, NoiseLevel::High),
            NoiseLevel::High
        );
        let e = NoiseLevel::None.as_label().unwrap_err().to_string();
        assert!(
            e.contains("not a study label") && e.contains("low, high"),
            "{e}"
        );
        assert_eq!(NoiseLevel::Low.as_label().unwrap(), NoiseLevel::Low);
    }
}
