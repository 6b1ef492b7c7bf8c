//! Built-in mobility (docs/model.md §1): a ring road with IDM car following and
//! MOBIL lane changes.
//!
//! Each direction is a ring of `road_length_m`: a vehicle leaving at one end
//! re-enters at the other, so the vehicle count and hence the density are
//! constant. Internally a vehicle has a travel coordinate `s` (centre, along
//! its direction of travel, `[0, L)`) and a lane `r` within its carriageway
//! (0 = right, slow lane; 1 = left lane); the road frame is derived from
//! them: eastbound x = s, westbound x = L - s.
//!
//! One step (dt = 0.1 s / substeps): per-lane order by `s`, lane changes
//! decided one vehicle at a time (so two vehicles never take the same gap),
//! then IDM accelerations of all vehicles from the same state and a
//! ballistic position update. Lane changes are instantaneous (as SUMO's
//! default).

use rand::Rng;
use rand_distr::StandardNormal;
use v2x_common::rng::{Stream, stream_rng};

use crate::WorldError;
use crate::config::{IdmParams, TICKS_PER_S, WorldConfig};

/// One simulated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Vehicle {
    /// Id in the frames (1..=n).
    pub id: u32,
    /// True for trucks.
    pub truck: bool,
    /// 0 = eastbound (+x), 1 = westbound (-x).
    pub dir: u8,
    /// Lane within the carriageway: 0 = right lane, 1 = left lane.
    pub r: u8,
    /// Centre position along the direction of travel, `[0, L)`, m.
    pub s: f64,
    /// Speed, m/s (>= 0).
    pub v: f64,
    /// Desired speed, m/s.
    pub v0: f64,
    /// Footprint length, m.
    pub length: f64,
    /// Footprint width, m.
    pub width: f64,
    /// Simulated time of the last lane change, s.
    pub last_change_s: f64,
}

/// The ring-road traffic state.
#[derive(Debug, Clone)]
pub struct Traffic {
    road_m: f64,
    lanes_per_dir: usize,
    dt: f64,
    substeps: u32,
    idm_car: IdmParams,
    idm_truck: IdmParams,
    /// `braking_term` of `idm_car` and `idm_truck`.
    brake_car: f64,
    brake_truck: f64,
    mobil: crate::config::MobilParams,
    /// The benchmark baseline's leader search: every vehicle scanned per
    /// query (`Traffic::naive`, feature `testing`); same results.
    #[cfg(any(test, feature = "testing"))]
    naive: bool,
    /// All vehicles, index = id - 1.
    pub vehicles: Vec<Vehicle>,
    /// Per (direction, lane) the vehicle indices sorted by `s`.
    order: Vec<Vec<usize>>,
    acc: Vec<f64>,
    time_s: f64,
    steps: u64,
    decision_period: u64,
    /// Lane changes made so far.
    pub lane_changes: u64,
    /// Times the collision guard had to correct a position (0 in a healthy
    /// run; counted for the tests).
    pub guard_events: u64,
}

fn truncated_normal(rng: &mut impl Rng, sigma: f64, lo: f64, hi: f64) -> f64 {
    if sigma == 0.0 {
        return 1.0;
    }
    for _ in 0..64 {
        let z: f64 = rng.sample(StandardNormal);
        let f = 1.0 + sigma * z;
        if (lo..=hi).contains(&f) {
            return f;
        }
    }
    1.0
}

/// IDM acceleration of a vehicle with speed `v`, desired speed `v0`, gap
/// `gap` (bumper to bumper) to a leader of speed `vl`; `None` = free road.
#[inline]
pub fn idm_accel(p: &IdmParams, v: f64, v0: f64, lead: Option<(f64, f64)>) -> f64 {
    idm_accel_with(p, braking_term(p), v, v0, lead)
}

/// `2 sqrt(a b)` of `p`, the denominator of IDM's dynamic gap term.
#[inline]
fn braking_term(p: &IdmParams) -> f64 {
    2.0 * (p.accel_mps2 * p.decel_mps2).sqrt()
}

/// [`idm_accel`] with `two_sqrt_ab = braking_term(p)` computed once (the
/// same correctly rounded value, so the same result).
#[inline]
fn idm_accel_with(
    p: &IdmParams,
    two_sqrt_ab: f64,
    v: f64,
    v0: f64,
    lead: Option<(f64, f64)>,
) -> f64 {
    let ratio = v / v0;
    let free = if p.delta == 4.0 {
        let r2 = ratio * ratio;
        r2 * r2
    } else {
        ratio.powf(p.delta)
    };
    let mut a = p.accel_mps2 * (1.0 - free);
    if let Some((gap, vl)) = lead {
        let dv = v - vl;
        let s_star = p.min_gap_m + (v * p.time_gap_s + v * dv / two_sqrt_ab).max(0.0);
        let g = gap.max(0.01);
        let q = s_star / g;
        a -= p.accel_mps2 * q * q;
    }
    a
}

impl Traffic {
    /// Places the vehicles of `cfg` on the ring (draws from
    /// `Stream::Mobility`, one generator per vehicle), not yet warmed up.
    pub fn new(cfg: &WorldConfig, run_seed: u64) -> Result<Traffic, WorldError> {
        let n = cfg.vehicle_count();
        let lanes = cfg.lanes as usize;
        let lpd = lanes / 2;
        let l = cfg.road_length_m;
        let mut vehicles = Vec::with_capacity(n);
        let longest = cfg.car_size.length.max(cfg.truck_size.length);
        let s0 = cfg.idm_car.min_gap_m.max(cfg.idm_truck.min_gap_m);
        for i in 0..n {
            let mut rng = stream_rng(run_seed, Stream::Mobility, i as u64, 0);
            let lane = i % lanes;
            let slot = i / lanes;
            let in_lane = n / lanes + usize::from(lane < n % lanes);
            let spacing = l / in_lane as f64;
            if spacing < longest + s0 {
                return Err(WorldError::Config {
                    key: "density_veh_per_km".into(),
                    value: cfg.density_veh_per_km.to_string(),
                    expected: format!(
                        "a density whose per-lane spacing ({spacing:.1} m) is at least the longest vehicle plus the jam gap ({:.1} m)",
                        longest + s0
                    ),
                });
            }
            let amp = 0.25 * (spacing - longest - s0);
            let truck = rng.random::<f64>() < cfg.truck_share;
            let u: f64 = rng.random_range(-1.0..=1.0);
            let factor = if truck {
                let sg = cfg.truck_speed_sigma;
                truncated_normal(&mut rng, sg, 1.0 - 2.0 * sg, 1.0 + 2.0 * sg)
            } else {
                truncated_normal(
                    &mut rng,
                    cfg.car_speed_sigma,
                    cfg.car_speed_min_factor,
                    cfg.car_speed_max_factor,
                )
            };
            let v0 = if truck {
                cfg.speed_limit_mps.min(cfg.truck_max_speed_mps) * factor
            } else {
                cfg.speed_limit_mps * factor
            };
            let size = if truck { cfg.truck_size } else { cfg.car_size };
            let (dir, r) = if lane < lpd {
                (0u8, lane as u8)
            } else {
                (1u8, (lanes - 1 - lane) as u8)
            };
            vehicles.push(Vehicle {
                id: i as u32 + 1,
                truck,
                dir,
                r,
                s: wrap((slot as f64 + 0.5) * spacing + u * amp, l),
                v: 0.0,
                v0,
                length: size.length,
                width: size.width,
                last_change_s: f64::NEG_INFINITY,
            });
        }
        let mut t = Traffic {
            road_m: l,
            lanes_per_dir: lpd,
            dt: 1.0 / TICKS_PER_S / cfg.substeps as f64,
            substeps: cfg.substeps,
            brake_car: braking_term(&cfg.idm_car),
            brake_truck: braking_term(&cfg.idm_truck),
            idm_car: cfg.idm_car.clone(),
            idm_truck: cfg.idm_truck.clone(),
            mobil: cfg.mobil.clone(),
            #[cfg(any(test, feature = "testing"))]
            naive: false,
            vehicles,
            order: vec![Vec::new(); 2 * lpd],
            acc: vec![0.0; n],
            time_s: 0.0,
            steps: 0,
            decision_period: ((cfg.mobil.decision_interval_s * TICKS_PER_S * cfg.substeps as f64)
                .round() as u64)
                .max(1),
            lane_changes: 0,
            guard_events: 0,
        };
        for (i, v) in t.vehicles.iter().enumerate() {
            t.order[v.dir as usize * lpd + v.r as usize].push(i);
        }
        t.sort_lanes();
        // Start near equilibrium: speed from the gap to the leader.
        for q in 0..t.order.len() {
            let ids = t.order[q].clone();
            for (k, &i) in ids.iter().enumerate() {
                let v0 = t.vehicles[i].v0;
                let p = t.params(i).clone();
                let v = match t.leader_in(q, i, k) {
                    Some(j) => ((t.gap(i, j) - p.min_gap_m) / p.time_gap_s).clamp(0.0, v0),
                    None => v0,
                };
                t.vehicles[i].v = v;
            }
        }
        Ok(t)
    }

    /// Simulated time since placement, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Road length, m.
    pub fn road_m(&self) -> f64 {
        self.road_m
    }

    /// Lanes per direction.
    pub fn lanes_per_dir(&self) -> usize {
        self.lanes_per_dir
    }

    fn params(&self, i: usize) -> &IdmParams {
        if self.vehicles[i].truck {
            &self.idm_truck
        } else {
            &self.idm_car
        }
    }

    fn sort_lanes(&mut self) {
        let veh = &self.vehicles;
        for lane in &mut self.order {
            // Nearly sorted between steps: insertion sort is linear then.
            for k in 1..lane.len() {
                let mut m = k;
                while m > 0 && key_gt(&veh[lane[m - 1]], &veh[lane[m]]) {
                    lane.swap(m - 1, m);
                    m -= 1;
                }
            }
        }
    }

    /// Bumper-to-bumper gap from follower `f` to leader `l` (same
    /// direction), along the ring.
    fn gap(&self, f: usize, l: usize) -> f64 {
        let a = &self.vehicles[f];
        let b = &self.vehicles[l];
        ring_rem(b.s - a.s, self.road_m) - 0.5 * (a.length + b.length)
    }

    /// Leader of vehicle `i`, which sits at index `k` of lane `q`.
    fn leader_in(&self, q: usize, i: usize, k: usize) -> Option<usize> {
        #[cfg(any(test, feature = "testing"))]
        if self.naive {
            return self.naive_neighbours(q, i, self.vehicles[i].s).0;
        }
        let _ = i; // (only the baseline's scan needs it)
        let lane = &self.order[q];
        if lane.len() < 2 {
            None
        } else {
            Some(lane[next_on_ring(k, lane.len())])
        }
    }

    /// (leader, follower) around position `s` in lane `q`, ignoring vehicle
    /// `skip`.
    fn neighbours(&self, q: usize, skip: usize, s: f64) -> (Option<usize>, Option<usize>) {
        #[cfg(any(test, feature = "testing"))]
        if self.naive {
            return self.naive_neighbours(q, skip, s);
        }
        let lane = &self.order[q];
        // No other vehicle in the lane: it is empty, or holds only `skip`
        // (counted as in the lane when its lane is `q`). The same test as
        // `len - [lane_of(skip) == q && skip in lane] == 0` (`skip` is
        // listed at most once), without the scan.
        if lane.is_empty() || (lane.len() == 1 && lane[0] == skip && self.lane_of(skip) == q) {
            return (None, None);
        }
        let id = self.vehicles[skip].id;
        let p = lane.partition_point(|&j| key_le(&self.vehicles[j], s, id));
        let n = lane.len();
        let mut lead = p % n;
        if lane[lead] == skip {
            lead = (lead + 1) % n;
        }
        let mut fol = (p + n - 1) % n;
        if lane[fol] == skip {
            fol = (fol + n - 1) % n;
        }
        (Some(lane[lead]), Some(lane[fol]))
    }

    /// This traffic with the benchmark baseline's leader search, every
    /// vehicle of the lane scanned per query, O(n^2) per step (the same
    /// results, tested).
    #[cfg(any(test, feature = "testing"))]
    pub fn naive(mut self) -> Traffic {
        self.naive = true;
        self
    }

    fn lane_of(&self, i: usize) -> usize {
        let v = &self.vehicles[i];
        v.dir as usize * self.lanes_per_dir + v.r as usize
    }

    /// The O(n) scan: every vehicle of the lane is tested.
    #[cfg(any(test, feature = "testing"))]
    fn naive_neighbours(&self, q: usize, skip: usize, s: f64) -> (Option<usize>, Option<usize>) {
        let me = (s, self.vehicles[skip].id);
        let l = self.road_m;
        let mut best_lead: Option<(f64, u32, usize)> = None;
        let mut best_fol: Option<(f64, u32, usize)> = None;
        for (j, v) in self.vehicles.iter().enumerate() {
            if j == skip || self.lane_of(j) != q {
                continue;
            }
            // Cyclic distance ahead and behind, ties broken by id as in the
            // sorted order.
            let ahead = if key(v) > me { v.s - s } else { v.s - s + l };
            let behind = if key(v) < me { s - v.s } else { s - v.s + l };
            if best_lead.is_none_or(|(d, id, _)| (ahead, v.id) < (d, id)) {
                best_lead = Some((ahead, v.id, j));
            }
            if best_fol.is_none_or(|(d, id, _)| (behind, u32::MAX - v.id) < (d, u32::MAX - id)) {
                best_fol = Some((behind, v.id, j));
            }
        }
        (best_lead.map(|b| b.2), best_fol.map(|b| b.2))
    }

    fn accel_behind(&self, f: usize, lead: Option<usize>) -> f64 {
        let vf = &self.vehicles[f];
        let l = lead
            .filter(|&j| j != f)
            .map(|j| (self.gap(f, j), self.vehicles[j].v));
        let (p, k) = if vf.truck {
            (&self.idm_truck, self.brake_truck)
        } else {
            (&self.idm_car, self.brake_car)
        };
        idm_accel_with(p, k, vf.v, vf.v0, l)
    }

    /// MOBIL for vehicle `i`: returns true if it should change lane.
    fn wants_change(&self, i: usize) -> bool {
        let me = &self.vehicles[i];
        if self.lanes_per_dir < 2
            || self.time_s - me.last_change_s < self.mobil.cooldown_s
            || !(self.steps + me.id as u64).is_multiple_of(self.decision_period)
        {
            return false;
        }
        let q = self.lane_of(i);
        let target_r = 1 - me.r as usize;
        let qt = me.dir as usize * self.lanes_per_dir + target_r;
        let (lead_c, fol_c) = self.neighbours(q, i, me.s);
        let (lead_t, fol_t) = self.neighbours(qt, i, me.s);
        // Safety: no overlap with either new neighbour, and the new
        // follower need not brake harder than b_safe.
        if let Some(j) = lead_t
            && self.gap(i, j) <= 0.0
        {
            return false;
        }
        let mut follower_gain = 0.0;
        if let Some(f) = fol_t {
            if self.gap(f, i) <= 0.0 {
                return false;
            }
            let after = self.accel_behind(f, Some(i));
            if after < -self.mobil.safe_decel_mps2 {
                return false;
            }
            follower_gain += after - self.accel_behind(f, lead_t);
        }
        let acc_c = self.accel_behind(i, lead_c);
        let acc_t = self.accel_behind(i, lead_t);
        if let Some(f) = fol_c
            && f != i
        {
            let before = self.accel_behind(f, Some(i));
            let after_lead = lead_c.filter(|&j| j != f);
            follower_gain += self.accel_behind(f, after_lead) - before;
        }
        let incentive = acc_t - acc_c + self.mobil.politeness * follower_gain;
        // Keep-right bias: moving left needs more, moving right less.
        let bias = if target_r > me.r as usize {
            self.mobil.right_bias_mps2
        } else {
            -self.mobil.right_bias_mps2
        };
        incentive > self.mobil.threshold_mps2 + bias
    }

    fn change_lane(&mut self, i: usize) {
        let q = self.lane_of(i);
        if let Some(pos) = self.order[q].iter().position(|&j| j == i) {
            self.order[q].remove(pos);
        }
        let v = &mut self.vehicles[i];
        v.r = 1 - v.r;
        v.last_change_s = self.time_s;
        let qt = self.lane_of(i);
        let (s, id) = key(&self.vehicles[i]);
        let veh = &self.vehicles;
        let p = self.order[qt].partition_point(|&j| key_le(&veh[j], s, id));
        self.order[qt].insert(p, i);
        self.lane_changes += 1;
    }

    /// One integration step of dt.
    fn step(&mut self) {
        self.sort_lanes();
        if self.lanes_per_dir >= 2 {
            for i in 0..self.vehicles.len() {
                if self.wants_change(i) {
                    self.change_lane(i);
                }
            }
        }
        for q in 0..self.order.len() {
            for k in 0..self.order[q].len() {
                let i = self.order[q][k];
                let lead = self.leader_in(q, i, k);
                self.acc[i] = self.accel_behind(i, lead);
            }
        }
        let dt = self.dt;
        let l = self.road_m;
        for (v, &a) in self.vehicles.iter_mut().zip(&self.acc) {
            let nv = v.v + a * dt;
            let ds = if nv < 0.0 {
                // Stops within the step (ballistic update, Treiber & Kanagaraj 2015).
                -0.5 * v.v * v.v / a
            } else {
                v.v * dt + 0.5 * a * dt * dt
            };
            v.s = wrap(v.s + ds, l);
            v.v = nv.max(0.0);
        }
        self.time_s += dt;
        self.steps += 1;
        self.guard();
    }

    /// Safety net: a follower that would overlap its leader is put just
    /// behind it at the leader's speed. Counted in `guard_events`.
    fn guard(&mut self) {
        self.sort_lanes();
        let events = self.guard_events;
        for q in 0..self.order.len() {
            let n = self.order[q].len();
            if n < 2 {
                continue;
            }
            for k in 0..n {
                let f = self.order[q][k];
                let ld = self.order[q][next_on_ring(k, n)];
                let g = self.gap(f, ld);
                if g < 0.0 {
                    self.guard_events += 1;
                    let need = 0.5 * (self.vehicles[f].length + self.vehicles[ld].length) + 0.1;
                    let (ls, lv) = (self.vehicles[ld].s, self.vehicles[ld].v);
                    let fv = &mut self.vehicles[f];
                    fv.s = wrap(ls - need, self.road_m);
                    fv.v = fv.v.min(lv);
                }
            }
        }
        // Nothing moved: the lanes are still sorted (the sort would be a
        // pass of comparisons without a swap).
        if self.guard_events != events {
            self.sort_lanes();
        }
    }

    /// Advances one 0.1 s tick (`substeps` integration steps).
    pub fn tick(&mut self) {
        for _ in 0..self.substeps {
            self.step();
        }
    }

    /// Advances `seconds` (rounded to whole ticks).
    pub fn advance(&mut self, seconds: f64) {
        let n = (seconds * TICKS_PER_S).round() as u64;
        for _ in 0..n {
            self.tick();
        }
    }

    /// Mean speed of all vehicles, m/s.
    pub fn mean_speed(&self) -> f64 {
        self.vehicles.iter().map(|v| v.v).sum::<f64>() / self.vehicles.len().max(1) as f64
    }
}

/// `(k + 1) % n` for `k < n` (the next index around a lane), without
/// the division.
#[inline]
fn next_on_ring(k: usize, n: usize) -> usize {
    if k + 1 >= n { (k + 1) % n } else { k + 1 }
}

#[inline]
fn key(v: &Vehicle) -> (f64, u32) {
    (v.s, v.id)
}

/// `key(v) <= (s, id)` without the tuple's `partial_cmp` chain: the same
/// lexicographic test (false when either position is NaN, as the tuple's).
#[inline]
fn key_le(v: &Vehicle, s: f64, id: u32) -> bool {
    v.s < s || (v.s == s && v.id <= id)
}

/// `key(a) > key(b)`, likewise.
#[inline]
fn key_gt(a: &Vehicle, b: &Vehicle) -> bool {
    a.s > b.s || (a.s == b.s && a.id > b.id)
}

fn wrap(s: f64, l: f64) -> f64 {
    let w = ring_rem(s, l);
    if w >= l { 0.0 } else { w }
}

/// `x.rem_euclid(l)` (`l > 0`), bit for bit, without the `fmod` call in
/// the cases the ring produces: a difference of two positions in `[0, l)`
/// (so `-l < x < l`) or a position moved by less than `l` (`x < 2 l`).
/// `fmod` is exact: for `-l < x < l` it returns `x` itself (so
/// `rem_euclid` gives `x`, or `x + l` rounded when `x < 0`), and for
/// `l <= x < 2 l` it returns `x - l`, which the subtraction computes
/// exactly (Sterbenz: `l <= x <= 2 l`). Anything else (larger values,
/// NaN, infinities) takes `rem_euclid` itself.
#[inline]
fn ring_rem(x: f64, l: f64) -> f64 {
    if x > -l && x < l {
        if x < 0.0 { x + l } else { x }
    } else if x >= l && x < 2.0 * l {
        x - l
    } else {
        x.rem_euclid(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idm_hand_computed() {
        let p = IdmParams::default();
        // Free road at v = v0 / 2: a (1 - 1/16).
        assert!((idm_accel(&p, 10.0, 20.0, None) - 0.9375).abs() < 1e-12);
        // Standing behind a standing leader at gap s0: s* = s0, a(1 - 0 - 1) = 0.
        assert!(idm_accel(&p, 0.0, 20.0, Some((2.0, 0.0))).abs() < 1e-12);
        // v = 20, vl = 20, gap 44: s* = 2 + 20 = 22, a = 1 (1 - (20/30)^4 - 1/4).
        let want = 1.0 - (20.0f64 / 30.0).powi(4) - 0.25;
        assert!((idm_accel(&p, 20.0, 30.0, Some((44.0, 20.0))) - want).abs() < 1e-12);
    }

    #[test]
    fn ring_rem_is_rem_euclid_bit_for_bit() {
        // the ring's cases (differences of positions in [0, l), positions
        // moved by less than l), their boundaries, and everything else
        let mut rng = stream_rng(1, Stream::Mobility, 0, 0);
        for l in [5000.0, 1000.0, 0.3, 7.0e-300, 1.0e300] {
            let mut xs = vec![
                0.0,
                -0.0,
                l,
                -l,
                2.0 * l,
                -2.0 * l,
                3.5 * l,
                -3.5 * l,
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::MIN_POSITIVE,
                -f64::MIN_POSITIVE,
            ];
            for b in [l, -l, 2.0 * l, 0.0] {
                let mut up = b;
                let mut down = b;
                for _ in 0..4 {
                    up = up.next_up();
                    down = down.next_down();
                    xs.extend([up, down]);
                }
            }
            for _ in 0..20_000 {
                let a: f64 = rng.random_range(0.0..l);
                let b: f64 = rng.random_range(0.0..l);
                let d: f64 = rng.random_range(-1.0..40.0);
                xs.extend([a - b, a + d, a + d * l, a - b * 3.0]);
            }
            for x in xs {
                let want = x.rem_euclid(l);
                assert_eq!(ring_rem(x, l).to_bits(), want.to_bits(), "{x} mod {l}");
            }
        }
    }

    #[test]
    fn key_tests_equal_the_tuple_order() {
        let vals = [-1.0, 0.0, -0.0, 1.0, 2.5, f64::NAN, f64::INFINITY];
        for &a in &vals {
            for &b in &vals {
                for (ia, ib) in [(1u32, 1u32), (1, 2), (2, 1)] {
                    let va = Vehicle {
                        id: ia,
                        truck: false,
                        dir: 0,
                        r: 0,
                        s: a,
                        v: 0.0,
                        v0: 1.0,
                        length: 1.0,
                        width: 1.0,
                        last_change_s: 0.0,
                    };
                    let vb = Vehicle {
                        id: ib,
                        s: b,
                        ..va.clone()
                    };
                    assert_eq!(key_le(&va, b, ib), key(&va) <= (b, ib), "{a} {ia} {b} {ib}");
                    assert_eq!(key_gt(&va, &vb), key(&va) > key(&vb), "{a} {ia} {b} {ib}");
                }
            }
        }
    }

    #[test]
    fn idm_with_the_braking_term_once_is_the_formula() {
        // the old expression, inline, against the precomputed denominator
        for p in [IdmParams::default(), WorldConfig::default().idm_truck] {
            let mut rng = stream_rng(2, Stream::Mobility, 0, 0);
            for _ in 0..5000 {
                let v: f64 = rng.random_range(0.0..40.0);
                let v0: f64 = rng.random_range(20.0..40.0);
                let gap: f64 = rng.random_range(-1.0..200.0);
                let vl: f64 = rng.random_range(0.0..40.0);
                let old = {
                    let r = v / v0;
                    let r2 = r * r;
                    let mut a = p.accel_mps2 * (1.0 - r2 * r2);
                    let s_star = p.min_gap_m
                        + (v * p.time_gap_s
                            + v * (v - vl) / (2.0 * (p.accel_mps2 * p.decel_mps2).sqrt()))
                        .max(0.0);
                    let q = s_star / gap.max(0.01);
                    a -= p.accel_mps2 * q * q;
                    a
                };
                let new = idm_accel(&p, v, v0, Some((gap, vl)));
                assert_eq!(new.to_bits(), old.to_bits());
            }
        }
    }

    #[test]
    fn naive_and_sorted_give_the_same_traffic() {
        let cfg = WorldConfig {
            road_length_m: 1000.0,
            ..WorldConfig::default()
        };
        let mut a = Traffic::new(&cfg, 3).unwrap();
        let mut b = Traffic::new(&cfg, 3).unwrap().naive();
        for _ in 0..300 {
            a.tick();
            b.tick();
        }
        assert!(a.lane_changes > 0);
        assert_eq!(a.vehicles, b.vehicles);
        assert_eq!(a.lane_changes, b.lane_changes);
    }

    #[test]
    fn ring_keeps_every_vehicle_and_orders_lanes() {
        let cfg = WorldConfig::default();
        let mut t = Traffic::new(&cfg, 11).unwrap();
        t.advance(30.0);
        assert_eq!(t.vehicles.len(), 300);
        let total: usize = t.order.iter().map(|o| o.len()).sum();
        assert_eq!(total, 300);
        for (q, lane) in t.order.iter().enumerate() {
            for &i in lane {
                assert_eq!(t.lane_of(i), q);
                assert!((0.0..cfg.road_length_m).contains(&t.vehicles[i].s));
            }
        }
    }
}
