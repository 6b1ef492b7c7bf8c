//! Measurement noise (MODEL.md §2): standard normals scaled by the noise
//! model's sigma at the sensor-to-object distance.
//!
//! The draws of one perceiving vehicle at one tick come from
//! `stream_rng(run_seed, Stream::SensingNoise, host_id, tick)`. Within that
//! stream the four normals of (sensor s, object id) sit at a fixed position,
//! word `((s << 32) | id) * 8`: the stream is ordered by sensor, then
//! object id, then component, and each block is reached by seeking. So a
//! draw depends only on (run seed, host, tick, sensor, object) — not on the
//! shard layout, on which other perceivers exist, or on which other objects
//! are visible — and the three noise models (and the visibility rules)
//! share the same draws (common random numbers, MODEL.md §6). Normals come
//! from the Box-Muller transform, which uses exactly two 64-bit words per
//! pair, so a block never spills into the next one.
//!
//! Implementation: seeking a `rand_chacha` generator refills its whole
//! four-block (256 byte, 64 word) buffer, which holds the draws of eight
//! consecutive object ids, for the 32 bytes one (sensor, object) needs.
//! [`NoiseStream::fill_normals`] draws a sensor's sorted detections in one
//! pass and seeks only when an id leaves the buffered group, so
//! neighbouring ids (the world numbers vehicles along their lanes) share a
//! refill. The words read are the same, so the normals are bit-identical
//! to one seek per draw, which stays available as
//! [`NoiseStream::normals_reference`] (tested equal).

use rand::RngCore;
use v2x_common::rng::{ChaCha8Rng, Stream, stream_rng};

/// Draws of one perceiving vehicle at one tick.
#[derive(Debug, Clone)]
pub struct NoiseStream {
    rng: ChaCha8Rng,
}

/// 32-bit words in one `rand_chacha` refill (four ChaCha blocks).
const BUF_WORDS: u128 = 64;

impl NoiseStream {
    /// The stream of `host_id` at `tick`.
    pub fn new(run_seed: u64, host_id: u32, tick: u64) -> NoiseStream {
        NoiseStream {
            rng: stream_rng(run_seed, Stream::SensingNoise, host_id as u64, tick),
        }
    }

    /// The four standard normals of (sensor, object), components in the
    /// order x, y, vx, vy.
    pub fn normals(&mut self, sensor: u32, object_id: u32) -> [f64; 4] {
        self.normals_reference(sensor, object_id)
    }

    /// [`NoiseStream::normals`] of every id in `object_ids` for `sensor`,
    /// into `out` (cleared first), aligned with `object_ids`. One seek
    /// (one 4-block refill) serves every id of the same group of eight
    /// consecutive ids, so sorted, clustered ids cost up to 8x fewer
    /// refills than one seek per id; the numbers are the same.
    pub fn fill_normals(&mut self, sensor: u32, object_ids: &[u32], out: &mut Vec<[f64; 4]>) {
        out.clear();
        let mut group = u128::MAX;
        let mut buf = [0u8; 4 * BUF_WORDS as usize];
        for &id in object_ids {
            let word = (((sensor as u128) << 32) | id as u128) * 8;
            let g = word / BUF_WORDS;
            if g != group {
                // a seek at a buffer boundary refills exactly the buffer,
                // which the 256-byte read then consumes without a refill
                self.rng.set_word_pos(g * BUF_WORDS);
                self.rng.fill_bytes(&mut buf);
                group = g;
            }
            let o = (word % BUF_WORDS) as usize * 4;
            let w = |i: usize| {
                let mut b = [0u8; 8];
                b.copy_from_slice(&buf[o + 8 * i..o + 8 * i + 8]);
                u64::from_le_bytes(b)
            };
            let (a, b) = box_muller(w(0), w(1));
            let (c, d) = box_muller(w(2), w(3));
            out.push([a, b, c, d]);
        }
    }

    /// The normals of (sensor, object) by seeking the `rand_chacha`
    /// generator to them and reading them: the original path (one refill
    /// per draw), the reference [`NoiseStream::fill_normals`] is tested
    /// against.
    pub fn normals_reference(&mut self, sensor: u32, object_id: u32) -> [f64; 4] {
        let block = ((sensor as u128) << 32) | object_id as u128;
        self.rng.set_word_pos(block * 8);
        let (a, b) = box_muller(self.rng.next_u64(), self.rng.next_u64());
        let (c, d) = box_muller(self.rng.next_u64(), self.rng.next_u64());
        [a, b, c, d]
    }
}

/// The normals of every (perceiver, sensor, detected object) of one tick,
/// drawn once and shared by the noise levels of a run (MODEL.md §6: the
/// levels use the same draws, scaled by their own sigmas), so a study with
/// `low` and `high` pays for one set of draws instead of two. Aligned with
/// each sensor's detections in ascending id order (the order
/// [`crate::SensingShard`] measures them in); the numbers are exactly those
/// of [`NoiseStream::fill_normals`] on the same ids.
#[derive(Debug, Clone, Default)]
pub struct TickDraws {
    run_seed: u64,
    tick: u64,
    filled: bool,
    /// Per perceiver (ascending host id): (host id, first entry of `ranges`,
    /// number of sensors).
    hosts: Vec<(u32, u32, u32)>,
    /// Per (perceiver, sensor): (first entry of `normals`, count).
    ranges: Vec<(u32, u32)>,
    normals: Vec<[f64; 4]>,
    scratch: Vec<[f64; 4]>,
    ids: Vec<u32>,
}

impl TickDraws {
    /// No draws yet.
    pub fn new() -> TickDraws {
        TickDraws::default()
    }

    /// Draws the normals of every sensor of every perceiver in `vis` for
    /// run `run_seed` at tick `vis.tick`, replacing the previous tick's
    /// (buffers are reused).
    pub fn fill(&mut self, run_seed: u64, vis: &crate::Visibility) {
        self.run_seed = run_seed;
        self.tick = vis.tick;
        self.filled = true;
        self.hosts.clear();
        self.ranges.clear();
        self.normals.clear();
        for p in &vis.perceivers {
            let mut rng = NoiseStream::new(run_seed, p.host_id, vis.tick);
            self.hosts
                .push((p.host_id, self.ranges.len() as u32, p.sensors.len() as u32));
            for (s, view) in p.sensors.iter().enumerate() {
                let mut ids: &[u32] = &view.visible;
                if !ids.windows(2).all(|w| w[0] < w[1]) {
                    // the shard measures sorted, de-duplicated ids
                    self.ids.clear();
                    self.ids.extend_from_slice(ids);
                    self.ids.sort_unstable();
                    self.ids.dedup();
                    ids = &self.ids;
                }
                rng.fill_normals(s as u32, ids, &mut self.scratch);
                self.ranges
                    .push((self.normals.len() as u32, self.scratch.len() as u32));
                self.normals.extend_from_slice(&self.scratch);
            }
        }
    }

    /// The normals of `sensor` of `host` (aligned with its sorted detected
    /// ids), if these draws are of run `run_seed` at `tick` and hold that
    /// sensor.
    pub fn get(&self, run_seed: u64, tick: u64, host: u32, sensor: u32) -> Option<&[[f64; 4]]> {
        if !self.filled || self.run_seed != run_seed || self.tick != tick {
            return None;
        }
        let k = self.hosts.binary_search_by_key(&host, |h| h.0).ok()?;
        let (_, first, n) = self.hosts[k];
        if sensor >= n {
            return None;
        }
        let (start, len) = self.ranges[(first + sensor) as usize];
        self.normals.get(start as usize..(start + len) as usize)
    }
}

/// Two independent standard normals from two uniform 64-bit words.
fn box_muller(w1: u64, w2: u64) -> (f64, f64) {
    const SCALE: f64 = 1.0 / (1u64 << 53) as f64;
    // u1 in (0, 1] so that ln(u1) is finite; u2 in [0, 1)
    let u1 = ((w1 >> 11) + 1) as f64 * SCALE;
    let u2 = (w2 >> 11) as f64 * SCALE;
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    (r * c, r * s)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_keyed_not_ordered() {
        let mut a = NoiseStream::new(5, 10, 3);
        let mut b = NoiseStream::new(5, 10, 3);
        let x = a.normals(2, 77);
        let _ = b.normals(0, 1);
        let _ = b.normals(4, 300);
        assert_eq!(
            b.normals(2, 77),
            x,
            "a block does not depend on what was drawn before"
        );
        assert_ne!(a.normals(2, 78), x);
        assert_ne!(a.normals(3, 77), x);
        assert_ne!(NoiseStream::new(5, 11, 3).normals(2, 77), x);
        assert_ne!(NoiseStream::new(5, 10, 4).normals(2, 77), x);
    }

    #[test]
    fn block_path_is_bit_identical_to_seeking_rand_chacha() {
        // single draws, batches of every length, odd and even ids, runs of
        // consecutive ids (one refill shared), large sensor indices and ids
        for (seed, host, tick) in [(5u64, 10u32, 3u64), (0, 0, 0), (u64::MAX, 511, 1 << 40)] {
            let mut s = NoiseStream::new(seed, host, tick);
            let ids: Vec<u32> = (0..9)
                .map(|k| k * 37 + k % 2)
                .chain(100..111) // consecutive: shared refills
                .chain([u32::MAX, 0, 1])
                .collect();
            for sensor in [0u32, 1, 4, 63, u32::MAX >> 3] {
                for len in 1..=ids.len() {
                    let mut out = Vec::new();
                    s.fill_normals(sensor, &ids[..len], &mut out);
                    assert_eq!(out.len(), len);
                    for (k, &id) in ids[..len].iter().enumerate() {
                        let r = s.normals_reference(sensor, id);
                        assert_eq!(out[k].map(f64::to_bits), r.map(f64::to_bits));
                        assert_eq!(s.normals(sensor, id).map(f64::to_bits), r.map(f64::to_bits));
                    }
                }
            }
        }
    }

    #[test]
    fn normals_have_unit_moments() {
        // mean 0 +- 4 sigma/sqrt(n); variance 1 +- 4 sqrt(2/n); components
        // uncorrelated within a block
        let n = 40_000u32;
        let mut s = NoiseStream::new(1, 2, 3);
        let (mut sum, mut sq, mut cross) = ([0.0; 4], [0.0; 4], 0.0);
        for id in 0..n {
            let z = s.normals(id % 5, id);
            for k in 0..4 {
                sum[k] += z[k];
                sq[k] += z[k] * z[k];
            }
            cross += z[0] * z[2];
        }
        let nf = n as f64;
        for k in 0..4 {
            let mean = sum[k] / nf;
            let var = sq[k] / nf - mean * mean;
            assert!(mean.abs() < 4.0 / nf.sqrt(), "mean {mean}");
            assert!((var - 1.0).abs() < 4.0 * (2.0 / nf).sqrt(), "var {var}");
        }
        assert!((cross / nf).abs() < 4.0 / nf.sqrt());
    }
}
