//! Synthetic ticks for benchmarks and tests: a plausible highway scene
//! around the ego with a noisy fused view, its aligned inputs and ghosts.
//! NOT a model of anything (no sensing, no occlusion): it only gives the
//! metrics realistic sizes (about 120 truths in the 1000 m window, 100
//! fused objects, 700 aligned inputs at the defaults).

use ipc_types::{
    FLAG_CAV, FLAG_EGO, FusedList, FusedObject, GroundTruthFrame, MAX_CLUSTERS, MAX_VEHICLES,
    NO_TRUTH, PositionFrame, VehicleState,
};

use crate::scenario::AlignedTrack;

/// Sizes and noise of a synthetic tick.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneParams {
    /// Vehicles per km over all four lanes (docs/model.md §1: 60).
    pub vehicles_per_km: f64,
    /// Ground truth spans the ego's x +- this, m.
    pub half_length_m: f64,
    /// Truths within this distance of the ego may be in the fused view, m.
    pub detect_range_m: f64,
    /// Probability that a truth in range is in the fused view.
    pub detect_prob: f64,
    /// Half-width of the uniform position error of fused objects, m.
    pub fused_error_m: f64,
    /// Half-width of the uniform position error of aligned inputs, m.
    pub input_error_m: f64,
    /// Ghost objects (fused objects near no truth) per tick.
    pub ghosts: usize,
    /// Aligned inputs per fused object.
    pub inputs_per_object: usize,
}

impl Default for SceneParams {
    fn default() -> Self {
        SceneParams {
            vehicles_per_km: 60.0,
            half_length_m: 1000.0,
            detect_range_m: 700.0,
            detect_prob: 0.85,
            fused_error_m: 2.0,
            input_error_m: 4.0,
            ghosts: 10,
            inputs_per_object: 7,
        }
    }
}

/// One synthetic tick; the ego is vehicle 0 at (2500, -1.75).
pub struct SyntheticTick {
    /// Ground truth (the ego first).
    pub gt: Box<GroundTruthFrame>,
    /// The ego's fused view, frame `Absolute`.
    pub fused: Box<FusedList>,
    /// Aligned inputs with their truth ids.
    pub aligned: Vec<AlignedTrack>,
    /// The ego id (0).
    pub ego_id: u32,
}

struct XorShift(u64);

impl XorShift {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn sym(&mut self, half: f64) -> f64 {
        (self.next() * 2.0 - 1.0) * half
    }
}

/// Builds the synthetic tick of `seed` (deterministic).
pub fn synthetic_tick(p: &SceneParams, seed: u64) -> SyntheticTick {
    let mut r = XorShift(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1);
    let ego = [2500.0, -1.75];
    let mut gt = bytemuck::zeroed_box::<GroundTruthFrame>();
    let vehicle = |id, flags, x: f64, y: f64, vx: f64| VehicleState {
        id,
        flags,
        lane: ((y + 5.25) / 3.5).round().clamp(0.0, 3.0) as u32,
        x,
        y,
        vx,
        heading: if vx < 0.0 { std::f64::consts::PI } else { 0.0 },
        length: 4.5,
        width: 1.8,
        ..bytemuck::Zeroable::zeroed()
    };
    gt.vehicles[0] = vehicle(0, FLAG_CAV | FLAG_EGO, ego[0], ego[1], 30.0);
    let n = ((p.vehicles_per_km * 2.0 * p.half_length_m / 1000.0) as usize).min(MAX_VEHICLES - 1);
    for k in 0..n {
        let lane = (r.next() * 4.0).floor().min(3.0);
        let y = -5.25 + 3.5 * lane;
        let vx = if y < 0.0 { 30.0 } else { -30.0 };
        gt.vehicles[k + 1] = vehicle(
            k as u32 + 1,
            FLAG_CAV,
            ego[0] + r.sym(p.half_length_m),
            y,
            vx,
        );
    }
    gt.count = n as u32 + 1;
    gt.ego_id = 0;
    let mut fused = bytemuck::zeroed_box::<FusedList>();
    fused.frame = PositionFrame::Absolute as u32;
    let mut aligned = Vec::new();
    let mut objs = Vec::new();
    for v in &gt.vehicles[1..=n] {
        if (v.x - ego[0]).hypot(v.y - ego[1]) < p.detect_range_m && r.next() < p.detect_prob {
            objs.push([
                v.x + r.sym(p.fused_error_m),
                v.y + r.sym(p.fused_error_m * 0.3),
                v.vx,
            ]);
            for _ in 0..p.inputs_per_object {
                aligned.push(AlignedTrack {
                    x: v.x + r.sym(p.input_error_m),
                    y: v.y + r.sym(p.input_error_m * 0.3),
                    truth_id: v.id,
                });
            }
        }
    }
    for _ in 0..p.ghosts {
        let x = ego[0] + r.sym(p.detect_range_m);
        let y = r.sym(7.0);
        objs.push([x, y, 30.0]);
        aligned.push(AlignedTrack {
            x,
            y,
            truth_id: NO_TRUTH,
        });
    }
    objs.truncate(MAX_CLUSTERS);
    for (k, o) in objs.iter().enumerate() {
        let mut cov = [0.0; 16];
        let var = (p.fused_error_m * p.fused_error_m / 3.0).max(1e-4);
        cov[0] = var;
        cov[5] = var * 0.09;
        cov[10] = 0.01;
        cov[15] = 0.01;
        fused.objects[k] = FusedObject {
            cluster_id: k as u32,
            state: [o[0], o[1], o[2], 0.0],
            cov,
            ..bytemuck::Zeroable::zeroed()
        };
    }
    fused.count = objs.len() as u32;
    SyntheticTick {
        gt,
        fused,
        aligned,
        ego_id: 0,
    }
}
