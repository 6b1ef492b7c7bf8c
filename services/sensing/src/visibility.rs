//! Visibility (MODEL.md §2): which vehicles each sensor of a perceiving
//! vehicle detects, with occlusion by every other vehicle's footprint.
//!
//! The rules (`center`, `corner`, `fraction:F`) implement one trait,
//! [`VisibilityRule`], chosen by name through [`rule_from_name`]. Occluders
//! are looked up in a [`Scene`]: the vehicles of one frame sorted by x.
//! The road is long (5 km) and thin (14 m), so a line of sight from x0 to
//! x1 can only be blocked by a footprint whose centre lies within
//! [min(x0, x1) - r, max(x0, x1) + r], r the largest footprint
//! half-diagonal; a binary search finds that slice, so a 200 m line of
//! sight at 60 veh/km tests about a dozen footprints instead of 300.
//!
//! Visibility does not depend on the noise model, so [`Visibility`] is
//! computed once per frame and shared by every noise level (and every
//! shard) of a run.

use ipc_types::{GroundTruthFrame, VehicleState};

use crate::config::{OccluderIndexKind, SensingConfig, VisibilityRuleKind};
use crate::error::SensingError;
use crate::geometry::{Rect, rotate};

/// The vehicles of one frame, indexed for occluder look-up.
#[derive(Debug, Clone)]
pub struct Scene<'a> {
    vehicles: &'a [VehicleState],
    rects: Vec<Rect>,
    /// Vehicle indices sorted by x.
    order: Vec<u32>,
    /// x of `order`, ascending.
    xs: Vec<f64>,
    /// Bounding box of each footprint of `order` (same positions), grown
    /// by [`crate::geometry::BOX_MARGIN`]: `[x_lo, x_hi, y_lo, y_hi]`.
    boxes: Vec<[f64; 4]>,
    /// (id, index) sorted by id.
    by_id: Vec<(u32, u32)>,
    max_radius: f64,
    kind: OccluderIndexKind,
}

impl<'a> Scene<'a> {
    /// Indexes `vehicles` with the look-up `kind`.
    pub fn new(vehicles: &'a [VehicleState], kind: OccluderIndexKind) -> Scene<'a> {
        let rects: Vec<Rect> = vehicles.iter().map(Rect::of).collect();
        let mut order: Vec<u32> = (0..vehicles.len() as u32).collect();
        order.sort_by(|&a, &b| vehicles[a as usize].x.total_cmp(&vehicles[b as usize].x));
        let xs = order.iter().map(|&i| vehicles[i as usize].x).collect();
        let boxes = order.iter().map(|&i| rects[i as usize].bounds()).collect();
        let mut by_id: Vec<(u32, u32)> = vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| (v.id, i as u32))
            .collect();
        by_id.sort_unstable();
        let max_radius = rects.iter().map(Rect::radius).fold(0.0, f64::max);
        Scene {
            vehicles,
            rects,
            order,
            xs,
            boxes,
            by_id,
            max_radius,
            kind,
        }
    }

    /// The vehicles, in frame order.
    pub fn vehicles(&self) -> &'a [VehicleState] {
        self.vehicles
    }

    /// Footprint of vehicle `i` (frame order).
    pub fn rect(&self, i: usize) -> &Rect {
        &self.rects[i]
    }

    /// Frame index of vehicle `id`.
    pub fn index_of(&self, id: u32) -> Option<usize> {
        self.by_id
            .binary_search_by_key(&id, |&(k, _)| k)
            .ok()
            .map(|p| self.by_id[p].1 as usize)
    }

    /// Vehicles (frame indices) whose centre x lies in [lo, hi] (all of them
    /// for the brute-force index).
    pub fn centres_in_x(&self, lo: f64, hi: f64) -> &[u32] {
        match self.kind {
            OccluderIndexKind::BruteForce => &self.order,
            OccluderIndexKind::SortedX => {
                let a = self.xs.partition_point(|&x| x < lo);
                let b = self.xs.partition_point(|&x| x <= hi);
                &self.order[a..b.max(a)]
            }
        }
    }

    /// Vehicles whose footprint may reach the x-interval [lo, hi].
    fn occluder_candidates(&self, lo: f64, hi: f64) -> &[u32] {
        self.centres_in_x(lo - self.max_radius, hi + self.max_radius)
    }

    /// [`Scene::occluder_candidates`] as a range of positions in `order`
    /// (the sorted index only).
    fn occluder_range(&self, lo: f64, hi: f64) -> std::ops::Range<usize> {
        let (lo, hi) = (lo - self.max_radius, hi + self.max_radius);
        let a = self.xs.partition_point(|&x| x < lo);
        let b = self.xs.partition_point(|&x| x <= hi);
        a..b.max(a)
    }

    /// True if the segment a-b touches the footprint of any vehicle other
    /// than the frame indices in `skip`.
    pub fn segment_blocked(&self, a: [f64; 2], b: [f64; 2], skip: [usize; 2]) -> bool {
        // A footprint lies in its bounding box; one whose box (grown by
        // BOX_MARGIN, a micrometre, far above any rounding of the exact
        // test) misses the segment's box cannot touch the segment: rejected
        // before the slab test (the road is 14 m wide, most candidates
        // are in other lanes or beyond the segment's ends). The boxes are
        // stored in x order, so this scan reads them sequentially.
        let (xlo, xhi) = (a[0].min(b[0]), a[0].max(b[0]));
        let (ylo, yhi) = (a[1].min(b[1]), a[1].max(b[1]));
        let range = match self.kind {
            OccluderIndexKind::SortedX => self.occluder_range(xlo, xhi),
            OccluderIndexKind::BruteForce => 0..self.order.len(),
        };
        let order = &self.order[range.clone()];
        self.boxes[range]
            .iter()
            .zip(order)
            .filter(|(bx, _)| bx[0] <= xhi && bx[1] >= xlo && bx[2] <= yhi && bx[3] >= ylo)
            .map(|(_, &i)| i as usize)
            .filter(|i| !skip.contains(i))
            .any(|i| self.rects[i].hits_segment(a, b))
    }

    /// True if the ray `p + t d`, 0 <= t < t_max, enters the footprint of
    /// any vehicle other than those in `skip`.
    fn ray_blocked_before(&self, p: [f64; 2], d: [f64; 2], t_max: f64, skip: [usize; 2]) -> bool {
        let x1 = p[0] + d[0] * t_max;
        self.occluder_candidates(p[0].min(x1), p[0].max(x1))
            .iter()
            .map(|&i| i as usize)
            .filter(|i| !skip.contains(i))
            .any(|i| matches!(self.rects[i].entry(p, d, 0.0, t_max), Some(t) if t < t_max))
    }

    /// Fraction of the angle that vehicle `target` subtends at `sensor`
    /// not covered by a vehicle (other than `host`) nearer along the same
    /// ray, estimated on `rays` equal sub-angles (MODEL.md §2 `fraction`).
    pub fn visible_fraction(&self, sensor: [f64; 2], host: usize, target: usize, rays: u32) -> f64 {
        let r = &self.rects[target];
        let Some((lo, hi)) = r.angular_extent(sensor) else {
            return 1.0;
        };
        let to_c = [r.c[0] - sensor[0], r.c[1] - sensor[1]];
        let n = to_c[0].hypot(to_c[1]);
        if n == 0.0 {
            return 1.0;
        }
        let unit = [to_c[0] / n, to_c[1] / n];
        let far = n + r.radius();
        let mut free = 0u32;
        for k in 0..rays {
            let a = lo + (hi - lo) * (k as f64 + 0.5) / rays as f64;
            let d = rotate(unit, a);
            let t_target = r.entry(sensor, d, 0.0, far).unwrap_or(n);
            if !self.ray_blocked_before(sensor, d, t_target, [host, target]) {
                free += 1;
            }
        }
        free as f64 / rays as f64
    }
}

/// A visibility rule of MODEL.md §2: does the sensor at `sensor` on
/// vehicle `host` see vehicle `target` (frame indices into `scene`)? The
/// range check is done by the caller.
pub trait VisibilityRule: Send + Sync + std::fmt::Debug {
    /// The rule's configuration name.
    fn name(&self) -> String;
    /// True if `target` is detected.
    fn visible(&self, scene: &Scene<'_>, sensor: [f64; 2], host: usize, target: usize) -> bool;
}

/// `center`: the segment to the object's centre crosses no other footprint.
#[derive(Debug, Clone, Copy)]
pub struct CenterRule;

impl VisibilityRule for CenterRule {
    fn name(&self) -> String {
        "center".into()
    }
    fn visible(&self, scene: &Scene<'_>, sensor: [f64; 2], host: usize, target: usize) -> bool {
        !scene.segment_blocked(sensor, scene.rect(target).c, [host, target])
    }
}

/// `corner`: the centre or at least one corner has an unblocked segment
/// (Artery's field-of-view sensors).
#[derive(Debug, Clone, Copy)]
pub struct CornerRule;

impl VisibilityRule for CornerRule {
    fn name(&self) -> String {
        "corner".into()
    }
    fn visible(&self, scene: &Scene<'_>, sensor: [f64; 2], host: usize, target: usize) -> bool {
        let r = scene.rect(target);
        std::iter::once(r.c)
            .chain(r.corners())
            .any(|p| !scene.segment_blocked(sensor, p, [host, target]))
    }
}

/// `fraction:F`: at least the fraction F of the subtended angle is free.
#[derive(Debug, Clone, Copy)]
pub struct FractionRule {
    /// Required visible fraction, 0 < F <= 1.
    pub min_fraction: f64,
    /// Rays per object.
    pub rays: u32,
}

impl VisibilityRule for FractionRule {
    fn name(&self) -> String {
        format!("fraction:{}", self.min_fraction)
    }
    fn visible(&self, scene: &Scene<'_>, sensor: [f64; 2], host: usize, target: usize) -> bool {
        // Compare counts, not floats, so that F = 0.5 with 64 rays means 32 rays.
        let free = scene.visible_fraction(sensor, host, target, self.rays) * self.rays as f64;
        free + 1e-9 >= self.min_fraction * self.rays as f64
    }
}

/// The registry of visibility rules: the rule named by `cfg.visibility`.
pub fn rule_from_name(cfg: &SensingConfig) -> Result<Box<dyn VisibilityRule>, SensingError> {
    Ok(match VisibilityRuleKind::from_name(&cfg.visibility)? {
        VisibilityRuleKind::Center => Box::new(CenterRule),
        VisibilityRuleKind::Corner => Box::new(CornerRule),
        VisibilityRuleKind::Fraction(f) => Box::new(FractionRule {
            min_fraction: f,
            rays: cfg.fraction_rays,
        }),
    })
}

/// What one sensor detects at one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorView {
    /// Sensor position, road frame (host centre + rotated mount offset).
    pub position: [f64; 2],
    /// Ids of the detected vehicles, ascending.
    pub visible: Vec<u32>,
}

/// What every sensor of one perceiving vehicle detects at one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceiverView {
    /// The perceiving vehicle.
    pub host_id: u32,
    /// One entry per sensor, in sensor order.
    pub sensors: Vec<SensorView>,
}

/// Visibility of one frame for a set of perceivers: for each perceiver and
/// sensor, the detected vehicle ids. Independent of the noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct Visibility {
    /// Tick of the frame.
    pub tick: u64,
    /// Perceivers, ascending by id.
    pub perceivers: Vec<PerceiverView>,
}

impl Visibility {
    /// Computes the visibility of `gt` for `perceivers` (any order,
    /// duplicates ignored) under `cfg` (rule, range, mount offsets, index).
    pub fn compute(
        cfg: &SensingConfig,
        gt: &GroundTruthFrame,
        perceivers: &[u32],
    ) -> Result<Visibility, SensingError> {
        cfg.validate()?;
        let rule = rule_from_name(cfg)?;
        let kind = OccluderIndexKind::from_name(&cfg.occluder_index)?;
        let scene = Scene::new(gt.vehicles(), kind);
        let mut ids = perceivers.to_vec();
        ids.sort_unstable();
        ids.dedup();
        let same_mounts = cfg.mount_offsets.windows(2).all(|w| w[0] == w[1]);
        let mut out = Vec::with_capacity(ids.len());
        for id in ids {
            let host = scene.index_of(id).ok_or(SensingError::UnknownPerceiver {
                id,
                tick: gt.header.tick,
            })?;
            let hv = &scene.vehicles()[host];
            let mut sensors: Vec<SensorView> = Vec::with_capacity(cfg.sensors as usize);
            for s in 0..cfg.sensors {
                if s > 0 && same_mounts {
                    let first = sensors[0].clone();
                    sensors.push(first);
                    continue;
                }
                let off = rotate(cfg.mount_offset(s), hv.heading);
                let pos = [hv.x + off[0], hv.y + off[1]];
                let visible = sensor_view(&scene, rule.as_ref(), cfg.range_m, pos, host);
                sensors.push(SensorView {
                    position: pos,
                    visible,
                });
            }
            out.push(PerceiverView {
                host_id: id,
                sensors,
            });
        }
        Ok(Visibility {
            tick: gt.header.tick,
            perceivers: out,
        })
    }

    /// The view of perceiver `host_id`, if it was computed.
    pub fn perceiver(&self, host_id: u32) -> Option<&PerceiverView> {
        self.perceivers
            .binary_search_by_key(&host_id, |p| p.host_id)
            .ok()
            .map(|i| &self.perceivers[i])
    }

    /// Ids detected by sensor `sensor` of `host_id` (empty if unknown).
    pub fn visible(&self, host_id: u32, sensor: u32) -> &[u32] {
        self.perceiver(host_id)
            .and_then(|p| p.sensors.get(sensor as usize))
            .map(|s| s.visible.as_slice())
            .unwrap_or(&[])
    }
}

/// `dx.hypot(dy) <= r`, exactly: the squared norm decides when it is
/// clear of the boundary by far more than both roundings (relative 1e-12
/// against a few 1e-16, for a positive normal `r` and a finite norm),
/// `hypot` otherwise (and for NaN).
#[inline]
fn within(dx: f64, dy: f64, r: f64) -> bool {
    let (d2, r2) = (dx * dx + dy * dy, r * r);
    if r > 0.0 && r2.is_normal() && d2.is_finite() {
        if d2 < r2 * (1.0 - 1e-12) {
            return true;
        }
        if d2 > r2 * (1.0 + 1e-12) {
            return false;
        }
    }
    dx.hypot(dy) <= r
}

/// Ids detected by a sensor at `pos` on vehicle `host`, ascending.
pub fn sensor_view(
    scene: &Scene<'_>,
    rule: &dyn VisibilityRule,
    range_m: f64,
    pos: [f64; 2],
    host: usize,
) -> Vec<u32> {
    let vs = scene.vehicles();
    let mut visible: Vec<u32> = scene
        .centres_in_x(pos[0] - range_m, pos[0] + range_m)
        .iter()
        .map(|&i| i as usize)
        .filter(|&t| t != host)
        .filter(|&t| within(vs[t].x - pos[0], vs[t].y - pos[1], range_m))
        .filter(|&t| rule.visible(scene, pos, host, t))
        .map(|t| vs[t].id)
        .collect();
    visible.sort_unstable();
    visible
}

#[cfg(test)]
mod tests {
    use super::within;

    /// The squared-norm shortcut of the range test decides exactly as
    /// `hypot`: random offsets near and far from the range, exact
    /// boundary points, zero, NaN, huge values.
    #[test]
    fn range_shortcut_equals_hypot() {
        use rand::Rng;
        let mut rng = v2x_common::rng::stream_rng(1, v2x_common::rng::Stream::Test, 0, 0);
        let mut cases = vec![
            (200.0, 0.0, 200.0),
            (0.0, -200.0, 200.0),
            (120.0, 160.0, 200.0),
            (0.0, 0.0, 200.0),
            (f64::NAN, 1.0, 200.0),
            (1e300, 1e300, 200.0),
            (3.0, 4.0, 5.0),
            (1.0, 1.0, 0.0),
            (1.0, 1.0, -5.0),
        ];
        for _ in 0..200_000 {
            let r = rng.random::<f64>() * 400.0;
            let a = rng.random::<f64>() * std::f64::consts::TAU;
            let d = r * (1.0 + (rng.random::<f64>() - 0.5) * 1e-11 * rng.random::<f64>());
            cases.push((d * a.cos(), d * a.sin(), r));
        }
        for (dx, dy, r) in cases {
            assert_eq!(within(dx, dy, r), dx.hypot(dy) <= r, "{dx} {dy} {r}");
        }
    }
}
