//! Seeded random streams.
//!
//! Every draw in v2xfuse comes from a [`ChaCha8Rng`] created by [`stream_rng`]
//! from `(run seed, stream tag, entity id, tick)`. The generator for one
//! entity at one tick does not depend on what else was drawn, in which
//! order, in which process or shard: this is what gives the same numbers in
//! one process or many, for any `--jobs`, and common random numbers across
//! scenarios (docs/model.md §6): scenarios that share a noise source ask for the
//! same stream and so see the same draws.
//!
//! Noise is drawn as standard normals and scaled by the model's sigma, so
//! the low and the high noise model of docs/model.md §2 see the same underlying
//! draws too.

use rand::SeedableRng;
pub use rand_chacha::ChaCha8Rng;

/// Stream tags: one per kind of randomness. Never renumber (it changes every
/// result); add new tags at the end.
#[repr(u64)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// Mobility: initial placement, vehicle types, desired speeds.
    Mobility = 1,
    /// CAV selection and ego selection (docs/model.md §1).
    Selection = 2,
    /// Sensor measurement noise, per perceiving vehicle (docs/model.md §2).
    SensingNoise = 3,
    /// GNSS error, per vehicle (docs/model.md §4.2).
    Gnss = 4,
    /// Packet losses, per transmitter (docs/model.md §4.3).
    PacketLoss = 5,
    /// SUMO's own seed for a run's window.
    Sumo = 6,
    /// Anything a test or a benchmark needs.
    Test = 99,
}

/// SplitMix64 finaliser: a bijective 64-bit mix with good avalanche.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 64-bit seed of `(run_seed, stream, entity)`.
pub fn derive_seed(run_seed: u64, stream: Stream, entity: u64) -> u64 {
    mix64(mix64(mix64(run_seed) ^ stream as u64) ^ entity)
}

/// The generator of `(run_seed, stream, entity)` at `tick`: ChaCha8 keyed by
/// [`derive_seed`], on ChaCha stream `tick`.
pub fn stream_rng(run_seed: u64, stream: Stream, entity: u64, tick: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(run_seed, stream, entity));
    rng.set_stream(tick);
    rng
}

/// The seed of run `run` of a campaign started with `campaign_seed`.
pub fn run_seed(campaign_seed: u64, run: u64) -> u64 {
    mix64(campaign_seed ^ mix64(run))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn same_key_same_draws_other_key_other_draws() {
        let a: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream_rng(7, Stream::Gnss, 3, 10), |r, _: u64| {
                Some(r.random())
            })
            .collect();
        let b: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream_rng(7, Stream::Gnss, 3, 10), |r, _: u64| {
                Some(r.random())
            })
            .collect();
        assert_eq!(a, b);
        for other in [
            stream_rng(8, Stream::Gnss, 3, 10),
            stream_rng(7, Stream::SensingNoise, 3, 10),
            stream_rng(7, Stream::Gnss, 4, 10),
            stream_rng(7, Stream::Gnss, 3, 11),
        ] {
            let mut o = other;
            let first: u64 = o.random();
            assert_ne!(first, a[0]);
        }
    }

    #[test]
    fn run_seeds_differ() {
        let s: std::collections::HashSet<u64> = (0..1000).map(|r| run_seed(1, r)).collect();
        assert_eq!(s.len(), 1000);
    }
}
