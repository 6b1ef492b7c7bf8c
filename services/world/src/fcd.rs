//! SUMO FCD (`--fcd-output`) and vType readers (docs/model.md §1, SUMO.md).
//!
//! The FCD is parsed with quick-xml's event reader (no DOM). Each
//! `<vehicle>` row becomes a [`VehicleState`] in the road frame:
//! - SUMO's x, y is the front-bumper centre and `angle` the navigation
//!   heading in degrees (0 north, 90 east, clockwise); the heading of the
//!   frame is `90 - angle` in radians, normalised to `[0, 2 pi)`, and the
//!   centre is the front minus half the length along the heading;
//! - the footprint comes from the vehicle's `type` through [`TypeSizes`];
//! - lanes map `EB_0 -> 0`, `EB_1 -> 1`, `WB_1 -> 2`, `WB_0 -> 3`
//!   (docs/model.md §1 numbering from y = -5.25 to y = +5.25);
//! - SUMO's string ids are remapped to `u32` 1, 2, ... in order of first
//!   appearance, stable over the file.
//!
//! Errors name the line and the attribute.

use std::collections::HashMap;

use ipc_types::{FLAG_TRUCK, VehicleState};
use quick_xml::events::{BytesStart, Event};
use quick_xml::reader::Reader;

use crate::config::Size;

/// Footprints of SUMO vehicle types by type id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TypeSizes {
    /// Type id -> footprint.
    pub sizes: HashMap<String, Size>,
}

impl TypeSizes {
    /// `car` and `truck` with the given sizes (the `--car-size` and
    /// `--truck-size` flags).
    pub fn car_truck(car: Size, truck: Size) -> TypeSizes {
        let mut sizes = HashMap::new();
        sizes.insert("car".to_string(), car);
        sizes.insert("truck".to_string(), truck);
        TypeSizes { sizes }
    }

    /// True if the type counts as a truck (its id starts with `truck`).
    pub fn is_truck(type_id: &str) -> bool {
        type_id.starts_with("truck")
    }
}

/// An error reading FCD or vType XML; every variant names the line.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FcdError {
    /// Malformed XML (including a file cut inside a tag).
    #[error("line {line}: malformed XML: {message}")]
    Xml {
        /// 1-based line.
        line: usize,
        /// The parser's message.
        message: String,
    },
    /// The file ends before the closing tag of an open element.
    #[error("line {line}: truncated file: it ends inside <{element}> (no closing tag)")]
    Truncated {
        /// Last line of the file.
        line: usize,
        /// Innermost open element.
        element: String,
    },
    /// A required attribute is missing.
    #[error("line {line}: <{element}> has no attribute `{attribute}`")]
    MissingAttribute {
        /// 1-based line.
        line: usize,
        /// Element name.
        element: String,
        /// The missing attribute.
        attribute: &'static str,
    },
    /// A numeric attribute does not parse as a finite number.
    #[error(
        "line {line}: attribute `{attribute}` of <{element}> is {value:?}, not a finite number"
    )]
    NotNumeric {
        /// 1-based line.
        line: usize,
        /// Element name.
        element: String,
        /// The attribute.
        attribute: &'static str,
        /// Its text.
        value: String,
    },
    /// An attribute value that is not allowed (unknown type or lane, ...).
    #[error("line {line}: attribute `{attribute}` = {value:?}: {expected}")]
    BadValue {
        /// 1-based line.
        line: usize,
        /// The attribute.
        attribute: &'static str,
        /// Its text.
        value: String,
        /// What is allowed.
        expected: String,
    },
    /// A vehicle appears twice in one timestep.
    #[error("line {line}: vehicle {id:?} appears twice in the timestep at {time_s} s")]
    Duplicate {
        /// 1-based line.
        line: usize,
        /// SUMO id.
        id: String,
        /// Timestep time.
        time_s: f64,
    },
    /// No `<timestep>` at all.
    #[error("no <timestep> element in the file")]
    Empty,
}

/// One parsed timestep.
#[derive(Debug, Clone, PartialEq)]
pub struct FcdStep {
    /// SUMO time, s.
    pub time_s: f64,
    /// Vehicles (id remapped, flags only [`FLAG_TRUCK`]), in file order.
    pub vehicles: Vec<VehicleState>,
}

/// A parsed FCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct Fcd {
    /// Timesteps in file order.
    pub steps: Vec<FcdStep>,
    /// SUMO id of u32 id `k` at index `k - 1`.
    pub sumo_ids: Vec<String>,
}

/// Lane number of a SUMO lane id on the generated highway.
pub fn lane_of(sumo_lane: &str) -> Option<u32> {
    match sumo_lane {
        "EB_0" => Some(0),
        "EB_1" => Some(1),
        "WB_1" => Some(2),
        "WB_0" => Some(3),
        _ => None,
    }
}

struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl Lines<'_> {
    fn at(&mut self, pos: usize) -> usize {
        let pos = pos.min(self.bytes.len());
        if pos > self.pos {
            self.line += self.bytes[self.pos..pos]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            self.pos = pos;
        }
        self.line
    }
}

/// Raw attributes of one element: (name, value).
type AttrList<'a> = Vec<(&'a [u8], std::borrow::Cow<'a, [u8]>)>;

fn attrs<'a>(e: &'a BytesStart<'a>, line: usize, element: &str) -> Result<AttrList<'a>, FcdError> {
    let mut out = Vec::new();
    for a in e.attributes() {
        let a = a.map_err(|err| FcdError::Xml {
            line,
            message: format!("in <{element}>: {err}"),
        })?;
        out.push((a.key.into_inner(), a.value));
    }
    Ok(out)
}

fn get<'b>(
    list: &'b [(&[u8], std::borrow::Cow<'_, [u8]>)],
    name: &'static str,
    line: usize,
    element: &str,
) -> Result<&'b str, FcdError> {
    let v = list
        .iter()
        .find(|(k, _)| *k == name.as_bytes())
        .ok_or_else(|| FcdError::MissingAttribute {
            line,
            element: element.into(),
            attribute: name,
        })?;
    std::str::from_utf8(&v.1).map_err(|_| FcdError::BadValue {
        line,
        attribute: name,
        value: String::from_utf8_lossy(&v.1).into_owned(),
        expected: "UTF-8 text".into(),
    })
}

fn num(
    list: &[(&[u8], std::borrow::Cow<'_, [u8]>)],
    name: &'static str,
    line: usize,
    element: &str,
) -> Result<f64, FcdError> {
    let s = get(list, name, line, element)?;
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(FcdError::NotNumeric {
            line,
            element: element.into(),
            attribute: name,
            value: s.into(),
        }),
    }
}

/// Converts one FCD row to the road frame (front bumper -> centre).
pub fn to_state(
    x_front: f64,
    y_front: f64,
    angle_deg: f64,
    speed: f64,
    size: Size,
) -> VehicleState {
    let heading = (90.0 - angle_deg)
        .to_radians()
        .rem_euclid(std::f64::consts::TAU);
    let (sin, cos) = heading.sin_cos();
    VehicleState {
        x: x_front - 0.5 * size.length * cos,
        y: y_front - 0.5 * size.length * sin,
        vx: speed * cos,
        vy: speed * sin,
        heading,
        length: size.length,
        width: size.width,
        ..bytemuck::Zeroable::zeroed()
    }
}

/// Largest |x| or |y| accepted in an FCD file, m (1000 km).
pub const MAX_COORD_M: f64 = 1e6;
/// Largest speed accepted in an FCD file, m/s (540 km/h).
pub const MAX_SPEED_MPS: f64 = 150.0;

/// Parses an FCD document. Values are range-checked: |x|, |y| at most
/// [`MAX_COORD_M`], speed in [0, [`MAX_SPEED_MPS`]], timestep times
/// strictly increasing; each violation is an error naming the line, the
/// attribute and the value.
pub fn parse_fcd(bytes: &[u8], sizes: &TypeSizes) -> Result<Fcd, FcdError> {
    let mut reader = Reader::from_reader(bytes);
    reader.config_mut().check_end_names = true;
    let mut lines = Lines {
        bytes,
        pos: 0,
        line: 1,
    };
    let mut stack: Vec<String> = Vec::new();
    let mut steps: Vec<FcdStep> = Vec::new();
    let mut ids: HashMap<String, u32> = HashMap::new();
    let mut sumo_ids: Vec<String> = Vec::new();
    let mut seen_in_step: HashMap<u32, ()> = HashMap::new();
    loop {
        let start = reader.buffer_position() as usize;
        let ev = reader.read_event();
        let ev = match ev {
            Ok(ev) => ev,
            Err(e) => {
                let line = lines.at(reader.error_position() as usize);
                let msg = e.to_string();
                // A file cut inside a tag ends in an unclosed-tag error.
                if reader.buffer_position() as usize >= bytes.len() && !stack.is_empty() {
                    return Err(FcdError::Truncated {
                        line,
                        element: stack.last().cloned().unwrap_or_default(),
                    });
                }
                return Err(FcdError::Xml { line, message: msg });
            }
        };
        // Skip leading whitespace so that the line is the tag's own.
        let tag_pos = start
            + bytes[start.min(bytes.len())..]
                .iter()
                .take_while(|b| b.is_ascii_whitespace())
                .count();
        let line = lines.at(tag_pos);
        match ev {
            Event::Start(ref e) | Event::Empty(ref e) => {
                let empty = matches!(ev, Event::Empty(_));
                let name = String::from_utf8_lossy(e.name().as_ref()).into_owned();
                match name.as_str() {
                    "timestep" => {
                        let a = attrs(e, line, "timestep")?;
                        let time_s = num(&a, "time", line, "timestep")?;
                        if let Some(prev) = steps.last().map(|s| s.time_s)
                            && time_s <= prev
                        {
                            return Err(FcdError::BadValue {
                                line,
                                attribute: "time",
                                value: time_s.to_string(),
                                expected: format!(
                                    "a time after the previous timestep's ({prev} s): time goes forward"
                                ),
                            });
                        }
                        steps.push(FcdStep {
                            time_s,
                            vehicles: Vec::new(),
                        });
                        seen_in_step.clear();
                    }
                    "vehicle" if stack.last().map(String::as_str) == Some("timestep") => {
                        let a = attrs(e, line, "vehicle")?;
                        let (sid, mut v) = fcd_vehicle(&a, line, sizes)?;
                        let next = sumo_ids.len() as u32 + 1;
                        let id = *ids.entry(sid.to_string()).or_insert(next);
                        if id == next {
                            sumo_ids.push(sid.to_string());
                        }
                        let step = steps.last_mut().ok_or(FcdError::Empty)?;
                        if seen_in_step.insert(id, ()).is_some() {
                            return Err(FcdError::Duplicate {
                                line,
                                id: sid.into(),
                                time_s: step.time_s,
                            });
                        }
                        v.id = id;
                        step.vehicles.push(v);
                    }
                    _ => {}
                }
                if !empty {
                    stack.push(name);
                }
            }
            Event::End(_) => {
                stack.pop();
            }
            Event::Eof => {
                if let Some(open) = stack.last() {
                    return Err(FcdError::Truncated {
                        line: lines.at(bytes.len()),
                        element: open.clone(),
                    });
                }
                break;
            }
            _ => {}
        }
    }
    if steps.is_empty() {
        return Err(FcdError::Empty);
    }
    Ok(Fcd { steps, sumo_ids })
}

/// One `<vehicle>` of a timestep: its SUMO id and its state (centre pose,
/// size by type, lane, truck flag; the id is the caller's), every value
/// checked.
fn fcd_vehicle<'b>(
    a: &'b [(&[u8], std::borrow::Cow<'_, [u8]>)],
    line: usize,
    sizes: &TypeSizes,
) -> Result<(&'b str, VehicleState), FcdError> {
    let sid = get(a, "id", line, "vehicle")?;
    let x = num(a, "x", line, "vehicle")?;
    let y = num(a, "y", line, "vehicle")?;
    let angle = num(a, "angle", line, "vehicle")?;
    let speed = num(a, "speed", line, "vehicle")?;
    for (attribute, v, lo, hi, unit) in [
        ("x", x, -MAX_COORD_M, MAX_COORD_M, "m"),
        ("y", y, -MAX_COORD_M, MAX_COORD_M, "m"),
        ("speed", speed, 0.0, MAX_SPEED_MPS, "m/s"),
    ] {
        if !(lo..=hi).contains(&v) {
            return Err(FcdError::BadValue {
                line,
                attribute,
                value: v.to_string(),
                expected: format!("a value in [{lo}, {hi}] {unit}"),
            });
        }
    }
    let ty = get(a, "type", line, "vehicle")?;
    let lane_s = get(a, "lane", line, "vehicle")?;
    let size = *sizes.sizes.get(ty).ok_or_else(|| {
            let mut known: Vec<&str> = sizes.sizes.keys().map(String::as_str).collect();
            known.sort_unstable();
            FcdError::BadValue {
                line,
                attribute: "type",
                value: ty.into(),
                expected: format!(
                    "a type with a known size (known: {}; give sizes with a route file's vTypes or --car-size/--truck-size)",
                    known.join(", ")
                ),
            }
        })?;
    let lane = lane_of(lane_s).ok_or_else(|| FcdError::BadValue {
        line,
        attribute: "lane",
        value: lane_s.into(),
        expected: "one of EB_0, EB_1, WB_1, WB_0".into(),
    })?;
    let mut v = to_state(x, y, angle, speed, size);
    v.lane = lane;
    if TypeSizes::is_truck(ty) {
        v.flags = FLAG_TRUCK;
    }
    Ok((sid, v))
}

/// Reads `<vType id length width>` elements (anywhere, e.g. inside a
/// `<vTypeDistribution>`) of a SUMO route file.
pub fn parse_vtypes(bytes: &[u8]) -> Result<TypeSizes, FcdError> {
    let mut reader = Reader::from_reader(bytes);
    reader.config_mut().check_end_names = true;
    let mut lines = Lines {
        bytes,
        pos: 0,
        line: 1,
    };
    let mut out = TypeSizes::default();
    let mut depth = 0usize;
    loop {
        let start = reader.buffer_position() as usize;
        let ev = reader.read_event().map_err(|e| FcdError::Xml {
            line: lines.at(reader.error_position() as usize),
            message: e.to_string(),
        })?;
        let tag_pos = start
            + bytes[start.min(bytes.len())..]
                .iter()
                .take_while(|b| b.is_ascii_whitespace())
                .count();
        let line = lines.at(tag_pos);
        match ev {
            Event::Start(ref e) | Event::Empty(ref e) => {
                if matches!(ev, Event::Start(_)) {
                    depth += 1;
                }
                if e.name().as_ref() == b"vType" {
                    let a = attrs(e, line, "vType")?;
                    let id = get(&a, "id", line, "vType")?.to_string();
                    let length = num(&a, "length", line, "vType")?;
                    let width = num(&a, "width", line, "vType")?;
                    out.sizes.insert(id, Size { length, width });
                }
            }
            Event::End(_) => depth = depth.saturating_sub(1),
            Event::Eof => {
                if depth > 0 {
                    return Err(FcdError::Truncated {
                        line: lines.at(bytes.len()),
                        element: "routes".into(),
                    });
                }
                break;
            }
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAR: Size = Size {
        length: 4.5,
        width: 1.8,
    };
    const TRUCK: Size = Size {
        length: 12.0,
        width: 2.5,
    };

    fn sizes() -> TypeSizes {
        TypeSizes::car_truck(CAR, TRUCK)
    }

    const DOC: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<!-- generated -->
<fcd-export>
    <timestep time="200.00">
        <vehicle id="eb.1" x="100.00" y="-1.75" angle="90.00" type="car" speed="20.00" pos="100.00" lane="EB_1" slope="0.00"/>
        <vehicle id="wb.7" x="400.00" y="5.25" angle="270.00" type="truck" speed="10.00" pos="4600.00" lane="WB_0" slope="0.00"/>
    </timestep>
    <timestep time="200.10">
        <vehicle id="wb.7" x="399.00" y="5.25" angle="270.00" type="truck" speed="10.00" pos="4601.00" lane="WB_0" slope="0.00"/>
    </timestep>
</fcd-export>
"#;

    #[test]
    fn front_bumper_to_centre_both_directions() {
        let f = parse_fcd(DOC.as_bytes(), &sizes()).unwrap();
        assert_eq!(f.steps.len(), 2);
        assert_eq!(f.sumo_ids, vec!["eb.1", "wb.7"]);
        let eb = f.steps[0].vehicles[0];
        assert_eq!((eb.id, eb.lane, eb.flags), (1, 1, 0));
        assert!((eb.x - 97.75).abs() < 1e-9 && (eb.y + 1.75).abs() < 1e-9);
        assert!(eb.heading.abs() < 1e-12 && (eb.vx - 20.0).abs() < 1e-9 && eb.vy.abs() < 1e-9);
        let wb = f.steps[0].vehicles[1];
        assert_eq!((wb.id, wb.lane, wb.flags), (2, 3, FLAG_TRUCK));
        assert!((wb.x - 406.0).abs() < 1e-9, "{}", wb.x);
        assert!((wb.heading - std::f64::consts::PI).abs() < 1e-12);
        assert!((wb.vx + 10.0).abs() < 1e-9);
        assert_eq!((wb.length, wb.width), (12.0, 2.5));
        assert_eq!(f.steps[1].vehicles[0].id, 2, "ids stable over the file");
    }

    fn err(doc: &str) -> FcdError {
        parse_fcd(doc.as_bytes(), &sizes()).unwrap_err()
    }

    #[test]
    fn out_of_range_values_name_line_and_attribute() {
        // Issue 17: x = 1e30, negative speeds, time going backwards were
        // accepted.
        for (from, to, attribute) in [
            (r#"x="399.00""#, r#"x="1e30""#, "x"),
            (
                r#"y="5.25" angle="270.00" type="truck" speed="10.00" pos="4601.00""#,
                r#"y="5.25" angle="270.00" type="truck" speed="-3" pos="4601.00""#,
                "speed",
            ),
            (r#"time="200.10""#, r#"time="199.90""#, "time"),
        ] {
            assert!(DOC.contains(from), "{from}");
            match err(&DOC.replace(from, to)) {
                FcdError::BadValue {
                    attribute: a, line, ..
                } => {
                    assert_eq!(a, attribute);
                    assert!(line == 8 || line == 9, "{attribute}: line {line}");
                }
                e => panic!("{attribute}: {e}"),
            }
        }
    }

    proptest::proptest! {
        /// Any bytes, and any edit of a valid document: an error or a
        /// parse, never a panic; whatever parses holds only values in range.
        #[test]
        fn any_input_is_parsed_or_refused(
            bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..400),
            at in 0usize..DOC.len(),
            cut in 0usize..40,
            insert in "[ -~]{0,12}",
        ) {
            let _ = parse_fcd(&bytes, &sizes());
            let at = (0..=at).rev().find(|i| DOC.is_char_boundary(*i)).unwrap_or(0);
            let end = (at + cut).min(DOC.len());
            let end = (end..=DOC.len()).find(|i| DOC.is_char_boundary(*i)).unwrap_or(DOC.len());
            let doc = format!("{}{}{}", &DOC[..at], insert, &DOC[end..]);
            if let Ok(f) = parse_fcd(doc.as_bytes(), &sizes()) {
                let mut prev = f64::NEG_INFINITY;
                for s in &f.steps {
                    proptest::prop_assert!(s.time_s > prev);
                    prev = s.time_s;
                    for v in &s.vehicles {
                        proptest::prop_assert!(v.x.abs() <= MAX_COORD_M + 20.0);
                        proptest::prop_assert!(v.vx.hypot(v.vy) <= MAX_SPEED_MPS + 1e-9);
                    }
                }
            }
        }
    }

    #[test]
    fn missing_attribute_names_line_and_attribute() {
        let e = err(&DOC.replace(r#"x="399.00" "#, ""));
        assert_eq!(
            e,
            FcdError::MissingAttribute {
                line: 9,
                element: "vehicle".into(),
                attribute: "x"
            }
        );
        assert!(e.to_string().contains("line 9") && e.to_string().contains("`x`"));
    }

    #[test]
    fn non_numeric_names_line_and_attribute() {
        let e = err(&DOC.replace(
            r#"speed="10.00" pos="4600.00""#,
            r#"speed="fast" pos="4600.00""#,
        ));
        assert!(
            matches!(
                e,
                FcdError::NotNumeric {
                    line: 6,
                    attribute: "speed",
                    ..
                }
            ),
            "{e:?}"
        );
        let e = err(&DOC.replace(r#"time="200.10""#, r#"time="nan""#));
        assert!(
            matches!(
                e,
                FcdError::NotNumeric {
                    line: 8,
                    attribute: "time",
                    ..
                }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn truncated_names_line() {
        let cut = &DOC[..DOC.find("<timestep time=\"200.10\">").unwrap() + 30];
        let e = err(cut);
        let s = e.to_string();
        assert!(s.contains("line 9") && s.contains("truncated"), "{s}");
        let cut = &DOC[..DOC.find("</fcd-export>").unwrap()];
        let e = err(cut);
        assert!(matches!(e, FcdError::Truncated { line: 11, .. }), "{e:?}");
    }

    #[test]
    fn unknown_type_and_lane() {
        let e = err(&DOC.replace(r#"type="car""#, r#"type="bus""#));
        assert!(
            matches!(
                e,
                FcdError::BadValue {
                    line: 5,
                    attribute: "type",
                    ..
                }
            ),
            "{e:?}"
        );
        let e = err(&DOC.replace("EB_1", ":E_0_0"));
        assert!(
            matches!(
                e,
                FcdError::BadValue {
                    line: 5,
                    attribute: "lane",
                    ..
                }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn vtypes_inside_distribution() {
        let r = r#"<routes>
  <vTypeDistribution id="mix">
    <vType id="car" length="4.5" width="1.8" probability="0.85"/>
    <vType id="truck" length="12" width="2.5" probability="0.15"/>
  </vTypeDistribution>
</routes>"#;
        assert_eq!(parse_vtypes(r.as_bytes()).unwrap(), sizes());
        let e = parse_vtypes(r.replace(r#" width="2.5""#, "").as_bytes()).unwrap_err();
        assert!(
            matches!(
                e,
                FcdError::MissingAttribute {
                    line: 4,
                    attribute: "width",
                    ..
                }
            ),
            "{e:?}"
        );
    }
}
