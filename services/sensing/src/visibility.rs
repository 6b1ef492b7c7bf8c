//! Visibility (docs/model.md §2): which vehicles each sensor of a perceiving
//! vehicle detects, with occlusion by every other vehicle's footprint.
//!
//! The rules (`center`, `corner`, `fraction:F`) implement one trait,
//! [`VisibilityRule`], chosen by [`rule_of`]. Occluders
//! are looked up in a [`Scene`]: the vehicles of one frame sorted by x.
//! The road is long (5 km) and thin (14 m), so a line of sight from x0 to
//! x1 can only be blocked by a footprint whose centre lies within
//! [min(x0, x1) - r, max(x0, x1) + r], r the largest footprint
//! half-diagonal; a binary search finds that slice, so a 200 m line of
//! sight at 60 veh/km tests about a dozen footprints instead of 300.
//! (The benchmark's baseline, every vehicle tested for every line of
//! sight, is the same scene with its x-window widened to the whole road:
//! `crate::testing::brute_force_engine`.)
//!
//! Visibility does not depend on the noise model, so [`Visibility`] is
//! computed once per frame and shared by every noise level (and every
//! shard) of a run.

use ipc_types::{GroundTruthFrame, VehicleState};

use crate::config::{SensingConfig, VisibilityRuleKind};
use crate::error::SensingError;
use crate::geometry::{Rect, rotate};

/// The buffers of a [`Scene`], kept from frame to frame by
/// [`VisibilityEngine`] ([`Scene::new_in`], [`Scene::into_buffers`]).
#[derive(Debug, Clone, Default)]
pub struct SceneBuffers {
    rects: Vec<Rect>,
    order: Vec<u32>,
    xs: Vec<f64>,
    boxes: Vec<[f64; 4]>,
    by_id: Vec<(u32, u32)>,
}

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
    /// Added to both ends of every x-interval looked up: 0, or infinite
    /// for the brute-force baseline (every vehicle a candidate).
    widen: f64,
}

impl<'a> Scene<'a> {
    /// Indexes `vehicles`.
    pub fn new(vehicles: &'a [VehicleState]) -> Scene<'a> {
        Scene::new_in(vehicles, 0.0, SceneBuffers::default())
    }

    /// [`Scene::new`] in the buffers of an earlier scene
    /// ([`Scene::into_buffers`]): no allocation once they have grown to
    /// the frame's size. Every x-interval looked up is widened by `widen`
    /// at both ends (0; infinite for the brute-force baseline).
    fn new_in(vehicles: &'a [VehicleState], widen: f64, bufs: SceneBuffers) -> Scene<'a> {
        let SceneBuffers {
            mut rects,
            mut order,
            mut xs,
            mut boxes,
            mut by_id,
        } = bufs;
        rects.clear();
        rects.extend(vehicles.iter().map(Rect::of));
        order.clear();
        order.extend(0..vehicles.len() as u32);
        // stable sort (equal x keep frame order); its scratch sits on the
        // stack up to 1024 vehicles
        order.sort_by(|&a, &b| vehicles[a as usize].x.total_cmp(&vehicles[b as usize].x));
        xs.clear();
        xs.extend(order.iter().map(|&i| vehicles[i as usize].x));
        boxes.clear();
        boxes.extend(order.iter().map(|&i| rects[i as usize].bounds()));
        by_id.clear();
        by_id.extend(vehicles.iter().enumerate().map(|(i, v)| (v.id, i as u32)));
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
            widen,
        }
    }

    /// The scene's buffers, for [`Scene::new_in`] on the next frame.
    pub fn into_buffers(self) -> SceneBuffers {
        SceneBuffers {
            rects: self.rects,
            order: self.order,
            xs: self.xs,
            boxes: self.boxes,
            by_id: self.by_id,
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
    /// for the brute-force baseline).
    pub fn centres_in_x(&self, lo: f64, hi: f64) -> &[u32] {
        &self.order[self.x_range(lo, hi)]
    }

    /// Positions in `order` of the centres with x in [lo, hi], the
    /// interval widened by `widen`.
    #[inline]
    fn x_range(&self, lo: f64, hi: f64) -> std::ops::Range<usize> {
        let (lo, hi) = (lo - self.widen, hi + self.widen);
        let a = self.xs.partition_point(|&x| x < lo);
        let b = self.xs.partition_point(|&x| x <= hi);
        a..b.max(a)
    }

    /// Vehicles whose footprint may reach the x-interval [lo, hi].
    fn occluder_candidates(&self, lo: f64, hi: f64) -> &[u32] {
        self.centres_in_x(lo - self.max_radius, hi + self.max_radius)
    }

    /// [`Scene::occluder_candidates`] as a range of positions in `order`.
    fn occluder_range(&self, lo: f64, hi: f64) -> std::ops::Range<usize> {
        self.x_range(lo - self.max_radius, hi + self.max_radius)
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
        let range = self.occluder_range(xlo, xhi);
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
    /// ray, estimated on `rays` equal sub-angles (docs/model.md §2 `fraction`).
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

/// A visibility rule of docs/model.md §2: does the sensor at `sensor` on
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

/// The registry of visibility rules: the rule `cfg.visibility`.
pub fn rule_of(cfg: &SensingConfig) -> Box<dyn VisibilityRule> {
    match cfg.visibility {
        VisibilityRuleKind::Center => Box::new(CenterRule),
        VisibilityRuleKind::Corner => Box::new(CornerRule),
        VisibilityRuleKind::Fraction(f) => Box::new(FractionRule {
            min_fraction: f,
            rays: cfg.fraction_rays,
        }),
    }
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
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Visibility {
    /// Tick of the frame.
    pub tick: u64,
    /// Perceivers, ascending by id.
    pub perceivers: Vec<PerceiverView>,
}

impl Visibility {
    /// Computes the visibility of `gt` for `perceivers` (any order,
    /// duplicates ignored) under `cfg` (rule, range, mount offsets, index).
    /// A loop over frames should keep a [`VisibilityEngine`] and one
    /// `Visibility` instead ([`VisibilityEngine::compute_into`]: the same
    /// result, no allocation once warm).
    pub fn compute(
        cfg: &SensingConfig,
        gt: &GroundTruthFrame,
        perceivers: &[u32],
    ) -> Result<Visibility, SensingError> {
        let mut out = Visibility::default();
        VisibilityEngine::new(cfg)?.compute_into(gt, perceivers, &mut out)?;
        Ok(out)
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

/// Detections a pre-made sensor view has room for.
const SENSOR_ROOM: usize = 64;

/// [`Visibility::compute`] for a loop over frames: the configuration is
/// parsed once (rule, occluder index, mounts) and every buffer (the scene's
/// index, the perceiver list, the per-perceiver and per-sensor vectors of
/// the output, kept in the output `Visibility` and in a pool here) is
/// reused, so that [`VisibilityEngine::compute_into`] allocates nothing
/// once the buffers have grown to the largest frame and perceiver set seen.
#[derive(Debug)]
pub struct VisibilityEngine {
    rule: Box<dyn VisibilityRule>,
    /// The scene's x-window widening (0; infinite for the baseline).
    widen: f64,
    range_m: f64,
    sensors: u32,
    offsets: Vec<[f64; 2]>,
    same_mounts: bool,
    scene: SceneBuffers,
    ids: Vec<u32>,
    /// Perceiver views not used by the last output, with their vectors.
    spare: Vec<PerceiverView>,
}

impl VisibilityEngine {
    /// The brute-force baseline of the benchmark and the tests: every
    /// vehicle is an occluder candidate of every line of sight and a
    /// target candidate of every sensor (same results).
    #[cfg(any(test, feature = "testing"))]
    pub(crate) fn brute_force(mut self) -> VisibilityEngine {
        self.widen = f64::INFINITY;
        self
    }

    /// An engine for `cfg` (validated here once).
    pub fn new(cfg: &SensingConfig) -> Result<VisibilityEngine, SensingError> {
        cfg.validate()?;
        Ok(VisibilityEngine {
            rule: rule_of(cfg),
            widen: 0.0,
            range_m: cfg.range_m,
            sensors: cfg.sensors,
            offsets: (0..cfg.sensors).map(|s| cfg.mount_offset(s)).collect(),
            same_mounts: cfg.mount_offsets.windows(2).all(|w| w[0] == w[1]),
            scene: SceneBuffers::default(),
            ids: Vec::new(),
            spare: Vec::new(),
        })
    }

    /// The visibility of `gt` for `perceivers` (any order, duplicates
    /// ignored) into `out`, whose vectors are reused: exactly
    /// [`Visibility::compute`]'s result. On an error (a perceiver not in
    /// the frame) `out` holds the perceivers before it.
    ///
    /// The sensing process calls this every tick with one engine and one
    /// `Visibility` kept for the run (see `tests/alloc.rs`).
    pub fn compute_into(
        &mut self,
        gt: &GroundTruthFrame,
        perceivers: &[u32],
        out: &mut Visibility,
    ) -> Result<(), SensingError> {
        let scene = Scene::new_in(gt.vehicles(), self.widen, std::mem::take(&mut self.scene));
        let r = self.fill(&scene, gt.header.tick, perceivers, out);
        self.scene = scene.into_buffers();
        r
    }

    fn fill(
        &mut self,
        scene: &Scene<'_>,
        tick: u64,
        perceivers: &[u32],
        out: &mut Visibility,
    ) -> Result<(), SensingError> {
        out.tick = tick;
        let vs = scene.vehicles();
        let nsens = self.sensors as usize;
        // Pre-sized for every perceiving vehicle of the frame, with room
        // for every vehicle in each sensor's list: a CAV coming within the
        // perceiver radius later finds its view ready.
        let bound = vs.iter().filter(|v| v.is_cav() || v.is_ego()).count();
        self.ids.clear();
        self.ids.reserve(perceivers.len().max(bound));
        while out.perceivers.len() + self.spare.len() < bound {
            self.spare.push(PerceiverView {
                host_id: 0,
                sensors: (0..nsens)
                    .map(|_| SensorView {
                        position: [0.0; 2],
                        visible: Vec::with_capacity(SENSOR_ROOM.min(vs.len())),
                    })
                    .collect(),
            });
        }
        out.perceivers.reserve(bound);
        self.ids.extend_from_slice(perceivers);
        self.ids.sort_unstable();
        self.ids.dedup();
        // The k-th perceiver reuses the k-th view of the last frame (the
        // same vehicle, mostly: its vectors have the right capacity);
        // views beyond this frame's count wait in `spare`.
        let n = self.ids.len();
        while out.perceivers.len() > n {
            self.spare.extend(out.perceivers.pop());
        }
        while out.perceivers.len() < n {
            out.perceivers
                .push(self.spare.pop().unwrap_or_else(|| PerceiverView {
                    host_id: 0,
                    sensors: Vec::new(),
                }));
        }
        for (k, &id) in self.ids.iter().enumerate() {
            let Some(host) = scene.index_of(id) else {
                self.spare.extend(out.perceivers.drain(k..));
                return Err(SensingError::UnknownPerceiver { id, tick });
            };
            let hv = &scene.vehicles()[host];
            let view = &mut out.perceivers[k];
            view.host_id = id;
            view.sensors.truncate(nsens);
            while view.sensors.len() < nsens {
                view.sensors.push(SensorView {
                    position: [0.0; 2],
                    visible: Vec::new(),
                });
            }
            for s in 0..nsens {
                if s > 0 && self.same_mounts {
                    let (first, rest) = view.sensors.split_at_mut(s);
                    rest[0].position = first[0].position;
                    let (src, dst) = (&first[0].visible, &mut rest[0].visible);
                    dst.clear();
                    dst.reserve(src.capacity());
                    dst.extend_from_slice(src);
                    continue;
                }
                let off = rotate(self.offsets[s], hv.heading);
                let pos = [hv.x + off[0], hv.y + off[1]];
                let sv = &mut view.sensors[s];
                sv.position = pos;
                sensor_view_into(
                    scene,
                    self.rule.as_ref(),
                    self.range_m,
                    pos,
                    host,
                    &mut sv.visible,
                );
            }
        }
        Ok(())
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
    let mut visible = Vec::new();
    sensor_view_into(scene, rule, range_m, pos, host, &mut visible);
    visible
}

/// [`sensor_view`] into `visible` (cleared first, its capacity reused).
pub fn sensor_view_into(
    scene: &Scene<'_>,
    rule: &dyn VisibilityRule,
    range_m: f64,
    pos: [f64; 2],
    host: usize,
    visible: &mut Vec<u32>,
) {
    let vs = scene.vehicles();
    let candidates = scene.centres_in_x(pos[0] - range_m, pos[0] + range_m);
    visible.clear();
    // room for every candidate and as many again when the vector must
    // grow: a reused one then grows only when the road around the sensor
    // is twice as dense as ever before
    if visible.capacity() < candidates.len() {
        visible.reserve(2 * candidates.len());
    }
    visible.extend(
        candidates
            .iter()
            .map(|&i| i as usize)
            .filter(|&t| t != host)
            .filter(|&t| within(vs[t].x - pos[0], vs[t].y - pos[1], range_m))
            .filter(|&t| rule.visible(scene, pos, host, t))
            .map(|t| vs[t].id),
    );
    visible.sort_unstable();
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
