//! Measurement noise (docs/model.md §2): standard normals scaled by the noise
//! model's sigma at the sensor-to-object distance.
//!
//! The draws of one perceiving vehicle at one tick come from
//! `stream_rng(run_seed, Stream::SensingNoise, host_id, tick)`. Within that
//! stream the four normals of (sensor s, object id) start at a fixed
//! position, word `((id << 16) | s) * 8` (the stream is ordered by object
//! id, then sensor, then component, and each block is reached by seeking).
//! So a draw depends only on (run seed, host, tick, sensor, object) — not
//! on the shard layout, on which other perceivers exist, or on which other
//! objects are visible — and the three noise models (and the visibility
//! rules) share the same draws (common random numbers, docs/model.md §6).
//!
//! Normals come from `rand_distr`'s [`StandardNormal`] (the ziggurat
//! method), fed by `BlockRng`: the four 64-bit words of the block first,
//! and, in the rare case a sample is rejected and the four normals need
//! more than four words, the words of the key's own overflow region of the
//! same stream (word `2^64 + ((id << 16) | s) * 2^16`), so blocks never
//! spill into each other. Sensors are limited to `s < 2^16`
//! ([`crate::config::MAX_SENSORS`] is far below).
//!
//! Implementation: seeking a `rand_chacha` generator refills its whole
//! four-block (256 byte, 64 word) buffer, which holds the blocks of eight
//! consecutive sensors of one object id. [`NoiseStream::fill_normals`]
//! draws a sensor's detections and [`TickDraws::fill`] draws all sensors
//! of a perceiver object by object, so one refill serves the (up to eight)
//! sensors of an object; the words read are the same, so the normals are
//! bit-identical to one seek per draw, which stays available as
//! [`NoiseStream::normals`] (tested equal).

use rand::{Rng, RngCore};
use rand_distr::StandardNormal;
use v2x_common::rng::{ChaCha8Rng, Stream, stream_rng};

/// Draws of one perceiving vehicle at one tick.
#[derive(Debug, Clone)]
pub struct NoiseStream {
    rng: ChaCha8Rng,
}

/// 32-bit words in one `rand_chacha` refill (four ChaCha blocks).
const BUF_WORDS: u128 = 64;
/// 32-bit words of one (sensor, object) block: four 64-bit words.
const BLOCK_WORDS: u128 = 8;
/// Sensor indices per object id in the stream layout.
const SENSOR_BITS: u32 = 16;
/// First word of the overflow regions (above every block: the blocks end
/// below word 2^51).
const OVERFLOW_BASE: u128 = 1 << 64;
/// 32-bit words of each key's overflow region.
const OVERFLOW_WORDS: u128 = 1 << 16;

/// Index of the block of (sensor, object) in the stream.
#[inline]
fn block_of(sensor: u32, object_id: u32) -> u128 {
    assert!(
        sensor < 1 << SENSOR_BITS,
        "sensor index {sensor} >= 2^{SENSOR_BITS}"
    );
    ((object_id as u128) << SENSOR_BITS) | sensor as u128
}

/// The uniform source of one (sensor, object): the block's four words,
/// then, only if the ziggurat rejected a sample, the key's overflow region
/// (reached by seeking `rng`, whose buffer the caller does not rely on).
struct BlockRng<'a> {
    words: [u64; 4],
    next: usize,
    block: u128,
    seeked: bool,
    rng: &'a mut ChaCha8Rng,
}

impl<'a> BlockRng<'a> {
    /// The source of block `block` whose four words are `words`.
    fn new(words: [u64; 4], block: u128, rng: &'a mut ChaCha8Rng) -> BlockRng<'a> {
        BlockRng {
            words,
            next: 0,
            block,
            seeked: false,
            rng,
        }
    }

    /// The four standard normals x, y, vx, vy.
    #[inline]
    fn normals(mut self) -> [f64; 4] {
        let mut out = [0.0; 4];
        for z in &mut out {
            *z = self.sample(StandardNormal);
        }
        out
    }

    /// True if the block's four words did not suffice (tests).
    #[cfg(test)]
    fn overflowed(&self) -> bool {
        self.seeked
    }
}

impl RngCore for BlockRng<'_> {
    #[inline]
    fn next_u64(&mut self) -> u64 {
        if self.next < 4 {
            let w = self.words[self.next];
            self.next += 1;
            return w;
        }
        if !self.seeked {
            self.rng
                .set_word_pos(OVERFLOW_BASE + self.block * OVERFLOW_WORDS);
            self.seeked = true;
        }
        self.rng.next_u64()
    }

    fn next_u32(&mut self) -> u32 {
        self.next_u64() as u32
    }

    fn fill_bytes(&mut self, dst: &mut [u8]) {
        for chunk in dst.chunks_mut(8) {
            let w = self.next_u64().to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
    }
}

/// The four 64-bit words at 32-bit word offset `o` of a refill buffer.
#[inline]
fn words_at(buf: &[u8; 4 * BUF_WORDS as usize], o: usize) -> [u64; 4] {
    let w = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&buf[4 * o + 8 * i..4 * o + 8 * i + 8]);
        u64::from_le_bytes(b)
    };
    [w(0), w(1), w(2), w(3)]
}

/// One buffered refill of a stream: the 64 words of refill group `group`.
struct Refill {
    group: u128,
    buf: [u8; 4 * BUF_WORDS as usize],
}

impl Refill {
    fn new() -> Refill {
        Refill {
            group: u128::MAX,
            buf: [0; 4 * BUF_WORDS as usize],
        }
    }

    /// The normals of block `block`, refilling only if it lies outside the
    /// buffered group.
    #[inline]
    fn normals(&mut self, rng: &mut ChaCha8Rng, block: u128) -> [f64; 4] {
        let word = block * BLOCK_WORDS;
        let g = word / BUF_WORDS;
        if g != self.group {
            // a seek at a buffer boundary refills exactly the buffer,
            // which the 256-byte read then consumes without a refill
            rng.set_word_pos(g * BUF_WORDS);
            rng.fill_bytes(&mut self.buf);
            self.group = g;
        }
        let words = words_at(&self.buf, (word % BUF_WORDS) as usize);
        BlockRng::new(words, block, rng).normals()
    }
}

impl NoiseStream {
    /// The stream of `host_id` at `tick`.
    pub fn new(run_seed: u64, host_id: u32, tick: u64) -> NoiseStream {
        NoiseStream {
            rng: stream_rng(run_seed, Stream::SensingNoise, host_id as u64, tick),
        }
    }

    /// The four standard normals of (sensor, object), components in the
    /// order x, y, vx, vy, by seeking the generator to their block (one
    /// refill per draw): the path [`NoiseStream::fill_normals`] and
    /// [`TickDraws::fill`] are tested against. Panics if `sensor >= 2^16`.
    pub fn normals(&mut self, sensor: u32, object_id: u32) -> [f64; 4] {
        let block = block_of(sensor, object_id);
        self.rng.set_word_pos(block * BLOCK_WORDS);
        let words = [(); 4].map(|_| self.rng.next_u64());
        BlockRng::new(words, block, &mut self.rng).normals()
    }

    /// [`NoiseStream::normals`] of every id in `object_ids` for `sensor`,
    /// into `out` (cleared first), aligned with `object_ids`; the numbers
    /// are the same.
    pub fn fill_normals(&mut self, sensor: u32, object_ids: &[u32], out: &mut Vec<[f64; 4]>) {
        out.clear();
        let mut refill = Refill::new();
        for &id in object_ids {
            out.push(refill.normals(&mut self.rng, block_of(sensor, id)));
        }
    }
}

/// The normals of every (perceiver, sensor, detected object) of one tick,
/// drawn once and shared by the noise levels of a run (docs/model.md §6: the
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
        let mut refill = Refill::new();
        for p in &vis.perceivers {
            let mut rng = NoiseStream::new(run_seed, p.host_id, vis.tick);
            self.hosts
                .push((p.host_id, self.ranges.len() as u32, p.sensors.len() as u32));
            let first: &[u32] = p.sensors.first().map_or(&[], |v| &v.visible);
            let shared = first.windows(2).all(|w| w[0] < w[1])
                && p.sensors.iter().all(|v| v.visible == first);
            if shared {
                // Every sensor detects the same (sorted) ids, the default
                // with one mount: object by object, so one refill serves
                // the sensors of an object; sensor-major in `normals`.
                let (n, base) = (first.len(), self.normals.len());
                for s in 0..p.sensors.len() {
                    self.ranges.push(((base + s * n) as u32, n as u32));
                }
                self.normals.resize(base + p.sensors.len() * n, [0.0; 4]);
                refill.group = u128::MAX;
                for (k, &id) in first.iter().enumerate() {
                    for s in 0..p.sensors.len() {
                        self.normals[base + s * n + k] =
                            refill.normals(&mut rng.rng, block_of(s as u32, id));
                    }
                }
                continue;
            }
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
            for sensor in [0u32, 1, 4, 7, 8, 63, (1 << 16) - 1] {
                for len in 1..=ids.len() {
                    let mut out = Vec::new();
                    s.fill_normals(sensor, &ids[..len], &mut out);
                    assert_eq!(out.len(), len);
                    for (k, &id) in ids[..len].iter().enumerate() {
                        let r = s.normals(sensor, id);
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

    #[test]
    fn overflowing_blocks_are_keyed_and_equal_on_every_path() {
        // a rejected ziggurat sample takes words from the key's overflow
        // region: find such keys, check every path gives the same numbers
        let mut rng = NoiseStream::new(9, 4, 2).rng;
        let mut over = Vec::new();
        for id in 0..4000u32 {
            for s in 0..5u32 {
                let block = block_of(s, id);
                rng.set_word_pos(block * BLOCK_WORDS);
                let words = [(); 4].map(|_| rng.next_u64());
                let mut b = BlockRng::new(words, block, &mut rng);
                let _: [f64; 4] = [(); 4].map(|_| b.sample(StandardNormal));
                if b.overflowed() {
                    over.push((s, id));
                }
            }
        }
        // a few percent of the blocks (each normal is rejected about 1 %
        // of the time), never none, never most
        assert!(over.len() > 20 && over.len() < 2000, "{}", over.len());
        let mut a = NoiseStream::new(9, 4, 2);
        for &(s, id) in &over {
            let r = a.normals(s, id);
            let mut out = Vec::new();
            a.fill_normals(s, &[id.saturating_sub(1), id, id + 1], &mut out);
            assert_eq!(out[1].map(f64::to_bits), r.map(f64::to_bits));
            assert!(r.iter().all(|z| z.is_finite()));
            assert_ne!(r, a.normals(s, id + 1));
        }
    }

    #[test]
    #[should_panic(expected = "sensor index")]
    fn sensor_index_beyond_the_layout_panics() {
        let _ = NoiseStream::new(1, 1, 1).normals(1 << 16, 0);
    }

    #[test]
    fn normal_tails_have_their_probabilities() {
        // P(|z| > 2) = 0.0455, P(|z| > 3) = 0.0027; bounds 4 binomial
        // standard errors
        let n = 60_000u32;
        let mut s = NoiseStream::new(3, 2, 1);
        let (mut t2, mut t3) = (0u32, 0u32);
        for id in 0..n / 4 {
            for z in s.normals(id % 3, id) {
                t2 += (z.abs() > 2.0) as u32;
                t3 += (z.abs() > 3.0) as u32;
            }
        }
        let nf = n as f64;
        for (count, p) in [(t2, 0.045_500_26), (t3, 0.002_699_8)] {
            let f = count as f64 / nf;
            let se = (p * (1.0 - p) / nf).sqrt();
            assert!((f - p).abs() < 4.0 * se, "tail {f} vs {p}");
        }
    }

    #[test]
    fn tick_draws_equal_one_seek_per_draw_shared_or_not() {
        use crate::visibility::{PerceiverView, SensorView};
        let view = |visible: Vec<u32>| SensorView {
            position: [0.0, 0.0],
            visible,
        };
        let vis = crate::Visibility {
            tick: 12,
            perceivers: vec![
                PerceiverView {
                    host_id: 3,
                    sensors: (0..5).map(|_| view(vec![1, 2, 9, 40, 41])).collect(),
                },
                PerceiverView {
                    host_id: 8,
                    sensors: vec![view(vec![5, 1]), view(vec![]), view(vec![7, 9, 11])],
                },
                PerceiverView {
                    host_id: 9,
                    sensors: (0..10).map(|_| view(vec![0, 3])).collect(),
                },
            ],
        };
        let mut d = TickDraws::new();
        d.fill(77, &vis);
        for p in &vis.perceivers {
            let mut r = NoiseStream::new(77, p.host_id, 12);
            for (s, v) in p.sensors.iter().enumerate() {
                let mut ids = v.visible.clone();
                ids.sort_unstable();
                let got = d.get(77, 12, p.host_id, s as u32).unwrap();
                assert_eq!(got.len(), ids.len());
                for (k, &id) in ids.iter().enumerate() {
                    let want = r.normals(s as u32, id);
                    assert_eq!(got[k].map(f64::to_bits), want.map(f64::to_bits));
                }
            }
        }
        assert!(d.get(78, 12, 3, 0).is_none());
        assert!(d.get(77, 12, 3, 5).is_none());
    }
}
