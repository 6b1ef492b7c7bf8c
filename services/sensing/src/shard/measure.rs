//! One sensor's measurement of one object (docs/model.md §2): the true
//! host-relative position and the ground velocity plus standard normals
//! scaled by the noise model's sigmas at the sensor-to-object distance.

use ipc_types::VehicleState;

use crate::config::NoiseModel;
use crate::noise::NoiseStream;

/// One noisy measurement of `ov` by sensor `sensor` at `spos` on `hv`
/// (docs/model.md §2): z = [x, y, vx, vy] with the position relative to the
/// host's centre, and the (sigma_pos, sigma_vel) used, taken at the
/// sensor-to-object distance. Measured relative to the sensor and reported
/// relative to the host centre (the mount offset is known exactly), which
/// is the same as measuring the centre-relative position.
pub fn measure(
    noise: NoiseModel,
    rng: &mut NoiseStream,
    sensor: u32,
    spos: [f64; 2],
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    measure_with(noise, rng.normals(sensor, ov.id), spos, hv, ov)
}

/// [`measure`] with the four standard normals `n` of (sensor, object)
/// already drawn.
#[inline]
pub fn measure_with(
    noise: NoiseModel,
    n: [f64; 4],
    spos: [f64; 2],
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    let d = (ov.x - spos[0]).hypot(ov.y - spos[1]);
    measure_at(noise, n, d, hv, ov)
}

/// [`measure_with`] with the sensor-to-object distance `d` already
/// computed (`hypot` of the sensor-to-object offset).
#[inline]
pub fn measure_at(
    noise: NoiseModel,
    n: [f64; 4],
    d: f64,
    hv: &VehicleState,
    ov: &VehicleState,
) -> ([f64; 4], f64, f64) {
    let (sp, sv) = noise.sigmas(d);
    (measure_z(sp, sv, n, hv, ov), sp, sv)
}

/// The measurement of [`measure_at`] at sigmas (sp, sv).
#[inline]
pub(super) fn measure_z(
    sp: f64,
    sv: f64,
    n: [f64; 4],
    hv: &VehicleState,
    ov: &VehicleState,
) -> [f64; 4] {
    [
        ov.x - hv.x + sp * n[0],
        ov.y - hv.y + sp * n[1],
        ov.vx + sv * n[2],
        ov.vy + sv * n[3],
    ]
}
