//! Configuration of the world stage (TOML section `[world]`), with the
//! defaults of docs/model.md §1. Every field is documented here; `docs/world.md`
//! repeats the table with the reasoning behind the choices.

use serde::{Deserialize, Serialize};

use crate::WorldError;

/// Size of a vehicle footprint, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Size {
    /// Length along the heading, m.
    pub length: f64,
    /// Width across the heading, m.
    pub width: f64,
}

impl Size {
    /// Parses `LxW`, e.g. `4.5x1.8` (the `--car-size` flag format).
    pub fn parse(s: &str) -> Result<Size, WorldError> {
        let bad = || WorldError::Config {
            key: "size".into(),
            value: s.into(),
            expected: "LENGTHxWIDTH in metres, both > 0, e.g. 4.5x1.8".into(),
        };
        let (l, w) = s.split_once(['x', 'X']).ok_or_else(bad)?;
        let length: f64 = l.trim().parse().map_err(|_| bad())?;
        let width: f64 = w.trim().parse().map_err(|_| bad())?;
        if !(length.is_finite() && length > 0.0 && width.is_finite() && width > 0.0) {
            return Err(bad());
        }
        Ok(Size { length, width })
    }
}

/// Parameters of the Intelligent Driver Model for one vehicle class
/// (Treiber, Hennecke, Helbing, Phys. Rev. E 62, 1805, 2000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdmParams {
    /// Maximum acceleration a, m/s^2.
    pub accel_mps2: f64,
    /// Comfortable deceleration b, m/s^2.
    pub decel_mps2: f64,
    /// Desired time gap T, s.
    pub time_gap_s: f64,
    /// Minimum (jam) gap s0, bumper to bumper, m.
    pub min_gap_m: f64,
    /// Acceleration exponent delta.
    pub delta: f64,
}

impl Default for IdmParams {
    /// Passenger-car values of Treiber & Kesting, "Traffic Flow Dynamics"
    /// (Springer 2013), Table 11.2, highway column.
    fn default() -> Self {
        IdmParams {
            accel_mps2: 1.0,
            decel_mps2: 1.5,
            time_gap_s: 1.0,
            min_gap_m: 2.0,
            delta: 4.0,
        }
    }
}

impl IdmParams {
    /// Default truck parameters: longer time gap, weaker acceleration.
    pub fn truck() -> Self {
        IdmParams {
            accel_mps2: 0.5,
            decel_mps2: 1.5,
            time_gap_s: 1.5,
            min_gap_m: 2.0,
            delta: 4.0,
        }
    }

    fn validate(&self, key: &str) -> Result<(), WorldError> {
        positive(&format!("{key}.accel_mps2"), self.accel_mps2)?;
        positive(&format!("{key}.decel_mps2"), self.decel_mps2)?;
        positive(&format!("{key}.time_gap_s"), self.time_gap_s)?;
        non_negative(&format!("{key}.min_gap_m"), self.min_gap_m)?;
        positive(&format!("{key}.delta"), self.delta)
    }
}

/// Parameters of the MOBIL lane-change model (Kesting, Treiber, Helbing,
/// "General lane-changing model MOBIL for car-following models", TRR 1999,
/// 2007), asymmetric (European, keep-right) variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MobilParams {
    /// Politeness factor p (typical 0..0.5).
    pub politeness: f64,
    /// Changing threshold, m/s^2.
    pub threshold_mps2: f64,
    /// Bias towards the right lane, m/s^2.
    pub right_bias_mps2: f64,
    /// Maximum safe deceleration imposed on the new follower, m/s^2.
    pub safe_decel_mps2: f64,
    /// Minimum time between two lane changes of one vehicle, s (prevents
    /// ping-pong changes; not part of MOBIL itself).
    pub cooldown_s: f64,
    /// Each vehicle reconsiders its lane every this many seconds (staggered
    /// by id), rather than at every step.
    pub decision_interval_s: f64,
}

impl Default for MobilParams {
    /// Typical values from Treiber's MOBIL page and Kesting et al. 2007.
    fn default() -> Self {
        MobilParams {
            politeness: 0.2,
            threshold_mps2: 0.2,
            right_bias_mps2: 0.2,
            safe_decel_mps2: 4.0,
            cooldown_s: 3.0,
            decision_interval_s: 0.5,
        }
    }
}

/// SUMO settings for `mobility = "sumo"` and for reading FCD files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SumoConfig {
    /// The `sumo` binary (looked up on PATH when not a path).
    pub sumo_binary: String,
    /// The `netconvert` binary (looked up on PATH when not a path).
    pub netconvert_binary: String,
    /// Simulated seconds before the recorded FCD window (SUMO.md: 200 s).
    pub warmup_s: f64,
    /// Truck share in the generated route file (SUMO.md: 0.15 worked well).
    pub truck_share: f64,
    /// Vehicles inserted per carriageway at t = 0 (`random_free`). 0 means
    /// `density_veh_per_km * road_length_m / 1000 / 2`.
    pub initial_per_direction: u32,
    /// Poisson inflow per carriageway, veh/s (SUMO.md: 0.8).
    pub inflow_veh_per_s: f64,
    /// Car speed factor distribution, SUMO syntax.
    pub car_speed_factor: String,
    /// Footprint of FCD type `car` when no vType gives one.
    pub car_size: Size,
    /// Footprint of FCD type `truck` when no vType gives one.
    pub truck_size: Size,
    /// Optional route file whose `<vType id length width>` give the sizes of
    /// the FCD types for `mobility = "fcd:PATH"` (empty: none).
    pub route_file: String,
}

impl Default for SumoConfig {
    fn default() -> Self {
        SumoConfig {
            sumo_binary: "sumo".into(),
            netconvert_binary: "netconvert".into(),
            warmup_s: 200.0,
            truck_share: 0.15,
            initial_per_direction: 0,
            inflow_veh_per_s: 0.8,
            car_speed_factor: "normc(1,0.1,0.2,2)".into(),
            car_size: Size {
                length: 4.5,
                width: 1.8,
            },
            truck_size: Size {
                length: 12.0,
                width: 2.5,
            },
            route_file: String::new(),
        }
    }
}

/// Where the ground truth comes from (`mobility` key), written `builtin`,
/// `sumo` or `fcd:PATH` in the configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum Mobility {
    /// Built-in ring road with IDM + MOBIL (`builtin`).
    Builtin,
    /// SUMO run as a subprocess (`sumo`).
    Sumo,
    /// A SUMO FCD file (`fcd:PATH`).
    Fcd(String),
}

impl Mobility {
    /// Parses a mobility as the configuration writes it; the error lists
    /// the valid forms.
    pub fn parse(name: &str) -> Result<Mobility, WorldError> {
        match name {
            "builtin" => Ok(Mobility::Builtin),
            "sumo" => Ok(Mobility::Sumo),
            _ => match name.strip_prefix("fcd:") {
                Some(p) if !p.is_empty() => Ok(Mobility::Fcd(p.to_string())),
                _ => Err(WorldError::Config {
                    key: "mobility".into(),
                    value: name.into(),
                    expected: "one of builtin, sumo, fcd:PATH".into(),
                }),
            },
        }
    }
}

impl TryFrom<String> for Mobility {
    type Error = WorldError;
    fn try_from(s: String) -> Result<Mobility, WorldError> {
        Mobility::parse(&s)
    }
}

impl From<Mobility> for String {
    fn from(m: Mobility) -> String {
        m.to_string()
    }
}

impl std::fmt::Display for Mobility {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Mobility::Builtin => f.write_str("builtin"),
            Mobility::Sumo => f.write_str("sumo"),
            Mobility::Fcd(p) => write!(f, "fcd:{p}"),
        }
    }
}

impl std::str::FromStr for Mobility {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Mobility, WorldError> {
        Mobility::parse(s)
    }
}

/// Configuration of the world stage (docs/model.md §1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Road length, m (docs/model.md §1: 5000). x runs over [0, road_length_m).
    pub road_length_m: f64,
    /// Number of lanes, both directions together: 2 or 4 (docs/model.md §1: 4).
    pub lanes: u32,
    /// Lane width, m (docs/model.md §1: 3.5).
    pub lane_width_m: f64,
    /// Vehicles per km over all lanes (docs/model.md §1: 60).
    pub density_veh_per_km: f64,
    /// Share of trucks among the vehicles (docs/model.md §1: 0.1).
    pub truck_share: f64,
    /// Passenger car footprint (docs/model.md §1: 4.5 x 1.8 m).
    pub car_size: Size,
    /// Truck footprint (docs/model.md §1: 12 x 2.5 m).
    pub truck_size: Size,
    /// Speed limit, m/s (docs/model.md §1: 33.3).
    pub speed_limit_mps: f64,
    /// Desired speed of a car = speed limit x factor, factor drawn from a
    /// normal N(1, car_speed_sigma) truncated (by redrawing) to
    /// [car_speed_min_factor, car_speed_max_factor] ("truncated-normal
    /// speed factor", SUMO's `normc` speedFactor).
    pub car_speed_sigma: f64,
    /// Lower truncation of the car speed factor.
    pub car_speed_min_factor: f64,
    /// Upper truncation of the car speed factor.
    pub car_speed_max_factor: f64,
    /// Truck desired speed = min(speed limit, truck_max_speed_mps) x factor,
    /// factor N(1, truck_speed_sigma) truncated to [1 - 2 sigma, 1 + 2 sigma].
    pub truck_max_speed_mps: f64,
    /// Spread of the truck speed factor.
    pub truck_speed_sigma: f64,
    /// IDM parameters of cars.
    pub idm_car: IdmParams,
    /// IDM parameters of trucks.
    pub idm_truck: IdmParams,
    /// MOBIL parameters (all vehicles).
    pub mobil: MobilParams,
    /// Integration sub-steps per 0.1 s tick (ballistic update).
    pub substeps: u32,
    /// Simulated mobility warm-up before tick 0, s: the traffic relaxes from
    /// its initial placement to a steady state (see docs/world.md for the
    /// test that checks 120 s is enough).
    pub mobility_warmup_s: f64,
    /// Sensing warm-up before the recorded window, s (docs/model.md §1: 1.0).
    pub sensing_warmup_s: f64,
    /// Recorded window, s (docs/model.md §1: 10).
    pub record_s: f64,
    /// Share of CAVs, ego included (docs/model.md §1: 0.5).
    pub cav_fraction: f64,
    /// Ego selection window, lower x bound, m (docs/model.md §1: 1500).
    pub ego_x_min_m: f64,
    /// Ego selection window, upper x bound, m (docs/model.md §1: 3500).
    pub ego_x_max_m: f64,
    /// Ground-truth source: `builtin`, `sumo` or `fcd:PATH`.
    pub mobility: Mobility,
    /// SUMO and FCD settings.
    pub sumo: SumoConfig,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            road_length_m: 5000.0,
            lanes: 4,
            lane_width_m: 3.5,
            density_veh_per_km: 60.0,
            truck_share: 0.1,
            car_size: Size {
                length: 4.5,
                width: 1.8,
            },
            truck_size: Size {
                length: 12.0,
                width: 2.5,
            },
            speed_limit_mps: 33.3,
            car_speed_sigma: 0.1,
            car_speed_min_factor: 0.8,
            car_speed_max_factor: 1.2,
            truck_max_speed_mps: 25.0,
            truck_speed_sigma: 0.05,
            idm_car: IdmParams::default(),
            idm_truck: IdmParams::truck(),
            mobil: MobilParams::default(),
            substeps: 1,
            mobility_warmup_s: 120.0,
            sensing_warmup_s: 1.0,
            record_s: 10.0,
            cav_fraction: 0.5,
            ego_x_min_m: 1500.0,
            ego_x_max_m: 3500.0,
            mobility: Mobility::Builtin,
            sumo: SumoConfig::default(),
        }
    }
}

fn err(key: &str, value: impl std::fmt::Display, expected: &str) -> WorldError {
    WorldError::Config {
        key: key.into(),
        value: value.to_string(),
        expected: expected.into(),
    }
}

fn positive(key: &str, v: f64) -> Result<(), WorldError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(err(key, v, "a finite value > 0"))
    }
}

/// Longest road accepted, m (100 km; the study's is 5 km).
pub const MAX_ROAD_LENGTH_M: f64 = 100_000.0;
/// Longest mobility warm-up accepted, s (one hour of simulated traffic).
pub const MAX_MOBILITY_WARMUP_S: f64 = 3600.0;
/// Longest sensing warm-up accepted, s (the study's is 1 s).
pub const MAX_SENSING_WARMUP_S: f64 = 600.0;
/// Longest recorded window accepted, s (one day: 864000 ticks).
pub const MAX_RECORD_S: f64 = 86_400.0;

/// `v <= max` (bounds that keep a run finite and its buffers allocatable).
fn at_most(key: &str, v: f64, max: f64) -> Result<(), WorldError> {
    if v <= max {
        Ok(())
    } else {
        Err(err(key, v, &format!("at most {max}")))
    }
}

fn non_negative(key: &str, v: f64) -> Result<(), WorldError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(err(key, v, "a finite value >= 0"))
    }
}

fn unit(key: &str, v: f64) -> Result<(), WorldError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(err(key, v, "a value in [0, 1]"))
    }
}

/// Ticks per second (docs/model.md §1: 10 Hz).
pub const TICKS_PER_S: f64 = 10.0;

fn ticks(seconds: f64) -> u64 {
    (seconds * TICKS_PER_S).round() as u64
}

impl WorldConfig {
    /// Checks every key; the error names the key, the value and the limit.
    pub fn validate(&self) -> Result<(), WorldError> {
        positive("road_length_m", self.road_length_m)?;
        at_most("road_length_m", self.road_length_m, MAX_ROAD_LENGTH_M)?;
        if self.lanes != 2 && self.lanes != 4 {
            return Err(err("lanes", self.lanes, "2 or 4 (lanes are numbered 0..3)"));
        }
        positive("lane_width_m", self.lane_width_m)?;
        positive("density_veh_per_km", self.density_veh_per_km)?;
        unit("truck_share", self.truck_share)?;
        for (k, s) in [("car_size", self.car_size), ("truck_size", self.truck_size)] {
            positive(&format!("{k}.length"), s.length)?;
            positive(&format!("{k}.width"), s.width)?;
            if s.width > self.lane_width_m {
                return Err(err(&format!("{k}.width"), s.width, "at most lane_width_m"));
            }
        }
        positive("speed_limit_mps", self.speed_limit_mps)?;
        non_negative("car_speed_sigma", self.car_speed_sigma)?;
        positive("car_speed_min_factor", self.car_speed_min_factor)?;
        if !(self.car_speed_max_factor.is_finite()
            && self.car_speed_max_factor >= 1.0
            && self.car_speed_min_factor <= 1.0)
        {
            return Err(err(
                "car_speed_max_factor",
                self.car_speed_max_factor,
                "a finite value >= 1 with car_speed_min_factor <= 1",
            ));
        }
        positive("truck_max_speed_mps", self.truck_max_speed_mps)?;
        non_negative("truck_speed_sigma", self.truck_speed_sigma)?;
        if self.truck_speed_sigma >= 0.5 {
            return Err(err(
                "truck_speed_sigma",
                self.truck_speed_sigma,
                "a value < 0.5",
            ));
        }
        self.idm_car.validate("idm_car")?;
        self.idm_truck.validate("idm_truck")?;
        let m = &self.mobil;
        if !m.politeness.is_finite() {
            return Err(err("mobil.politeness", m.politeness, "a finite value"));
        }
        non_negative("mobil.threshold_mps2", m.threshold_mps2)?;
        non_negative("mobil.right_bias_mps2", m.right_bias_mps2)?;
        positive("mobil.safe_decel_mps2", m.safe_decel_mps2)?;
        non_negative("mobil.cooldown_s", m.cooldown_s)?;
        non_negative("mobil.decision_interval_s", m.decision_interval_s)?;
        if self.substeps == 0 || self.substeps > 100 {
            return Err(err("substeps", self.substeps, "1..=100"));
        }
        non_negative("mobility_warmup_s", self.mobility_warmup_s)?;
        at_most(
            "mobility_warmup_s",
            self.mobility_warmup_s,
            MAX_MOBILITY_WARMUP_S,
        )?;
        non_negative("sensing_warmup_s", self.sensing_warmup_s)?;
        at_most(
            "sensing_warmup_s",
            self.sensing_warmup_s,
            MAX_SENSING_WARMUP_S,
        )?;
        positive("record_s", self.record_s)?;
        at_most("record_s", self.record_s, MAX_RECORD_S)?;
        if self.record_s * TICKS_PER_S < 0.5 {
            return Err(err("record_s", self.record_s, "at least one tick (0.1 s)"));
        }
        if !(self.cav_fraction > 0.0 && self.cav_fraction <= 1.0) {
            return Err(err(
                "cav_fraction",
                self.cav_fraction,
                "a value in (0, 1] (the ego is a CAV)",
            ));
        }
        if !(self.ego_x_min_m.is_finite() && self.ego_x_min_m >= 0.0) {
            return Err(err("ego_x_min_m", self.ego_x_min_m, "a finite value >= 0"));
        }
        if !(self.ego_x_max_m.is_finite()
            && self.ego_x_max_m >= self.ego_x_min_m
            && self.ego_x_max_m <= self.road_length_m)
        {
            return Err(err(
                "ego_x_max_m",
                self.ego_x_max_m,
                "a value in [ego_x_min_m, road_length_m]",
            ));
        }
        // Capacity (ipc_types::MAX_VEHICLES): the built-in ring road must
        // fit into one ground-truth frame, checked before any run starts.
        if self.mobility == Mobility::Builtin && self.vehicle_count() > ipc_types::MAX_VEHICLES {
            return Err(err(
                "density_veh_per_km",
                self.density_veh_per_km,
                &format!(
                    "at most {} vehicles on the road (ipc_types::MAX_VEHICLES): \
                     density_veh_per_km x road_length_m / 1000 = {} here",
                    ipc_types::MAX_VEHICLES,
                    self.vehicle_count()
                ),
            ));
        }
        let s = &self.sumo;
        if s.sumo_binary.is_empty() {
            return Err(err("sumo.sumo_binary", "\"\"", "a binary name or path"));
        }
        if s.netconvert_binary.is_empty() {
            return Err(err(
                "sumo.netconvert_binary",
                "\"\"",
                "a binary name or path",
            ));
        }
        non_negative("sumo.warmup_s", s.warmup_s)?;
        at_most("sumo.warmup_s", s.warmup_s, MAX_MOBILITY_WARMUP_S)?;
        unit("sumo.truck_share", s.truck_share)?;
        positive("sumo.inflow_veh_per_s", s.inflow_veh_per_s)?;
        at_most("sumo.inflow_veh_per_s", s.inflow_veh_per_s, 100.0)?;
        if s.initial_per_direction as usize > ipc_types::MAX_VEHICLES {
            return Err(err(
                "sumo.initial_per_direction",
                s.initial_per_direction,
                &format!("0..={} (ipc_types::MAX_VEHICLES)", ipc_types::MAX_VEHICLES),
            ));
        }
        for (k, z) in [
            ("sumo.car_size", s.car_size),
            ("sumo.truck_size", s.truck_size),
        ] {
            positive(&format!("{k}.length"), z.length)?;
            positive(&format!("{k}.width"), z.width)?;
        }
        Ok(())
    }

    /// Ticks of the sensing warm-up: the first recorded tick (10 by default).
    pub fn first_recorded_tick(&self) -> u64 {
        ticks(self.sensing_warmup_s)
    }

    /// All ticks of a run: sensing warm-up plus recorded window (110).
    pub fn total_ticks(&self) -> u64 {
        ticks(self.sensing_warmup_s) + ticks(self.record_s)
    }

    /// The number of vehicles of the built-in ring road.
    pub fn vehicle_count(&self) -> usize {
        (self.density_veh_per_km * self.road_length_m / 1000.0).round() as usize
    }

    /// The y of the centre of `lane` (0..lanes, from the lowest y).
    pub fn lane_y(&self, lane: u32) -> f64 {
        (lane as f64 - (self.lanes as f64 - 1.0) / 2.0) * self.lane_width_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 120 veh/km on the 5 km road (600 vehicles, issue 19) fits; a road
    /// that would not fit into one frame is refused before a run, naming
    /// the key.
    #[test]
    fn vehicle_capacity_is_checked_up_front() {
        let mut c = WorldConfig {
            density_veh_per_km: 120.0,
            ..Default::default()
        };
        assert_eq!(c.vehicle_count(), 600);
        c.validate().unwrap();
        c.density_veh_per_km = 205.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("density_veh_per_km") && e.contains("MAX_VEHICLES") && e.contains("1025"),
            "{e}"
        );
    }

    #[test]
    fn defaults_are_model_values_and_valid() {
        let c = WorldConfig::default();
        c.validate().unwrap();
        assert_eq!(c.total_ticks(), 110);
        assert_eq!(c.first_recorded_tick(), 10);
        assert_eq!(c.vehicle_count(), 300);
        assert_eq!(c.lane_y(0), -5.25);
        assert_eq!(c.lane_y(1), -1.75);
        assert_eq!(c.lane_y(2), 1.75);
        assert_eq!(c.lane_y(3), 5.25);
    }

    #[test]
    fn toml_round_trip_and_unknown_key_rejected() {
        let c = WorldConfig::default();
        let s = toml::to_string(&c).unwrap();
        let back: WorldConfig = toml::from_str(&s).unwrap();
        assert_eq!(back, c);
        let partial: WorldConfig =
            toml::from_str("cav_fraction = 0.25\n[mobil]\npoliteness = 0.1\n").unwrap();
        assert_eq!(partial.cav_fraction, 0.25);
        assert_eq!(partial.mobil.politeness, 0.1);
        assert_eq!(partial.mobil.safe_decel_mps2, 4.0);
        assert!(toml::from_str::<WorldConfig>("cav_fractoin = 0.5").is_err());
    }

    #[test]
    fn bad_values_name_the_key() {
        type Edit = Box<dyn Fn(&mut WorldConfig)>;
        let cases: Vec<(&str, Edit)> = vec![
            ("road_length_m", Box::new(|c| c.road_length_m = -1.0)),
            ("lanes", Box::new(|c| c.lanes = 3)),
            ("truck_share", Box::new(|c| c.truck_share = 1.5)),
            ("cav_fraction", Box::new(|c| c.cav_fraction = 0.0)),
            ("ego_x_max_m", Box::new(|c| c.ego_x_max_m = 6000.0)),
            (
                "idm_car.time_gap_s",
                Box::new(|c| c.idm_car.time_gap_s = f64::NAN),
            ),
            ("substeps", Box::new(|c| c.substeps = 0)),
            ("truck_size.width", Box::new(|c| c.truck_size.width = 4.0)),
            // Issue 17: values that aborted (allocation) or ran forever.
            ("road_length_m", Box::new(|c| c.road_length_m = 1e12)),
            ("sensing_warmup_s", Box::new(|c| c.sensing_warmup_s = 1e12)),
            (
                "mobility_warmup_s",
                Box::new(|c| c.mobility_warmup_s = 1e12),
            ),
            ("record_s", Box::new(|c| c.record_s = 1e12)),
        ];
        for (key, f) in cases {
            let mut c = WorldConfig::default();
            f(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
    }

    #[test]
    fn registries_list_valid_names() {
        assert_eq!(
            Mobility::parse("fcd:a.xml").unwrap(),
            Mobility::Fcd("a.xml".into())
        );
        for bad in ["fcd:", "carla"] {
            let e = Mobility::parse(bad).unwrap_err().to_string();
            assert!(
                e.contains("builtin, sumo, fcd:PATH") && e.contains(bad),
                "{e}"
            );
            // the same message when the configuration is read
            let e = toml::from_str::<WorldConfig>(&format!("mobility = \"{bad}\""))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("mobility") && e.contains(bad) && e.contains("builtin, sumo, fcd:PATH"),
                "{e}"
            );
        }
        let c: WorldConfig = toml::from_str("mobility = \"fcd:t.xml\"").unwrap();
        assert_eq!(c.mobility, Mobility::Fcd("t.xml".into()));
        assert_eq!(c.mobility.to_string(), "fcd:t.xml");
        // the benchmark baseline is not a key of the user schema
        assert!(toml::from_str::<WorldConfig>("leader_search = \"naive\"").is_err());
        assert_eq!(
            Size::parse("12x2.5").unwrap(),
            Size {
                length: 12.0,
                width: 2.5
            }
        );
        assert!(Size::parse("12").is_err());
        assert!(Size::parse("0x2").is_err());
    }
}
