//! The scenarios of docs/model.md §6: which errors a run has and whether
//! CPMs are fused. One definition for the launcher (campaign, study,
//! fleet file) and the stage processes (`--scenario`).

use std::fmt;

use serde::{Deserialize, Serialize};

/// A scenario of docs/model.md §6. In files and on the command line it is
/// its id (`O1` .. `V4`, case-insensitive on the command line; the
/// lower-case ids are accepted in files too).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Scenario {
    /// Onboard only, no sensing error.
    #[serde(alias = "o1")]
    O1,
    /// Onboard only, sensing error.
    #[serde(alias = "o2")]
    O2,
    /// Onboard + V2X, no error at all.
    #[serde(alias = "v1")]
    V1,
    /// + sensing error.
    #[serde(alias = "v2")]
    V2,
    /// + packet loss.
    #[serde(alias = "v3")]
    V3,
    /// + GNSS error.
    #[serde(alias = "v4")]
    V4,
}

/// An id that names no scenario (the message lists the valid ids).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownScenario(pub String);

impl fmt::Display for UnknownScenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown scenario `{}`: expected one of {}",
            self.0,
            Scenario::IDS
        )
    }
}

impl std::error::Error for UnknownScenario {}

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

    /// The valid ids, for messages.
    pub const IDS: &'static str = "O1, O2, V1, V2, V3, V4";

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

    /// Parses an id (case-insensitive, surrounding blanks ignored).
    pub fn from_id(s: &str) -> Result<Scenario, UnknownScenario> {
        Scenario::ALL
            .into_iter()
            .find(|sc| sc.id().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| UnknownScenario(s.to_string()))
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

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

impl std::str::FromStr for Scenario {
    type Err = UnknownScenario;
    fn from_str(s: &str) -> Result<Scenario, UnknownScenario> {
        Scenario::from_id(s)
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
        assert_eq!(Scenario::from_id(" v3").unwrap(), V3);
        let e = Scenario::from_id("V7").unwrap_err().to_string();
        assert!(e.contains("`V7`") && e.contains(Scenario::IDS), "{e}");
    }

    #[test]
    fn serde_is_the_id_and_a_bad_id_lists_the_valid_ones() {
        #[derive(Deserialize, Serialize)]
        struct S {
            s: Vec<Scenario>,
        }
        let v: S = serde_json::from_str(r#"{"s": ["O1", "v4"]}"#).unwrap();
        assert_eq!(v.s, vec![Scenario::O1, Scenario::V4]);
        assert_eq!(serde_json::to_string(&v).unwrap(), r#"{"s":["O1","V4"]}"#);
        let e = serde_json::from_str::<S>(r#"{"s": ["V7"]}"#)
            .err()
            .unwrap()
            .to_string();
        for id in Scenario::ALL {
            assert!(e.contains(id.id()), "{e}");
        }
    }
}
