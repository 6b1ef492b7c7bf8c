//! The sensing process's per-tick library calls allocate nothing in the
//! steady state (issue 16, part 6): after a warm-up of 30 ticks of the
//! default world, 30 more ticks of exactly what the sensing process calls —
//! [`VisibilityEngine::compute_into`] into a kept `Visibility`, then
//! [`SensingStage::step_ref`] — are counted by a counting global allocator
//! and must make no allocation (nor reallocation). Fused and raw CPM
//! content, the three noise levels and a shard of two are covered.
//!
//! The count is process-wide, so this file holds this one test (the
//! harness runs it alone; nothing else allocates meanwhile).
//!
//! Checked to fail: with a buffer of the pair search re-made on every
//! call (a slip made while writing this: `PairScratch::presize` reserved
//! the group buffer that `candidate_pairs` lends out), it failed with
//! "noise high, raw false, ShardSpec { index: 0, count: 1 }: 2 allocations
//! in 30 steady-state ticks"; the former per-tick `Visibility::compute`
//! and the `BTreeMap` of host states allocated on every tick.

use ipc_types::GroundTruthFrame;
use sensing::pipeline::SensingStage;
use sensing::{NoiseModel, SensingConfig, ShardSpec, Visibility, VisibilityEngine};
use stats_alloc::{INSTRUMENTED_SYSTEM, StatsAlloc};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Allocations and reallocations so far (process-wide).
fn allocations() -> usize {
    let s = GLOBAL.stats();
    s.allocations + s.reallocations
}

/// The process's perceiver set (the ego and the CAVs within `radius_m`,
/// of this shard), into a kept vector.
fn perceivers_into(gt: &GroundTruthFrame, radius_m: f64, shard: ShardSpec, out: &mut Vec<u32>) {
    out.clear();
    out.extend(
        sensing::pipeline::perceivers_near_ego(gt, radius_m)
            .into_iter()
            .filter(|&id| shard.contains(id)),
    );
}

const WARM_UP: u64 = 30;
const COUNTED: u64 = 30;

#[test]
fn steady_state_sensing_allocates_nothing() {
    let wcfg = world::WorldConfig::default();
    let fcfg = fusion::FusionConfig::default();
    let radius = 1200.0; // the study's default perceiver radius
    let half = ShardSpec { index: 1, count: 2 };
    for (noise, raw, shard) in [
        (NoiseModel::High, false, ShardSpec::ALL),
        (NoiseModel::Low, true, ShardSpec::ALL),
        (NoiseModel::None, false, ShardSpec::ALL),
        (NoiseModel::High, false, half),
    ] {
        let seed = 7;
        let scfg = SensingConfig {
            noise,
            ..Default::default()
        };
        let mut world = world::World::new(&wcfg, seed).unwrap();
        let mut stage = SensingStage::new(&scfg, &fcfg, raw, seed, shard).unwrap();
        let mut engine = VisibilityEngine::new(&scfg).unwrap();
        let mut vis = Visibility::default();
        let mut near = Vec::new();
        let (mut counted, mut tracks) = (0usize, 0usize);
        for tick in 0..WARM_UP + COUNTED {
            let gt = world.next_frame().expect("a frame");
            perceivers_into(&gt, radius, shard, &mut near);
            let before = allocations();
            engine.compute_into(&gt, &near, &mut vis).unwrap();
            let out = stage.step_ref(&gt, &vis);
            let n = allocations() - before;
            tracks += out.ego.iter().map(|o| o.list.count as usize).sum::<usize>();
            tracks += out
                .cavs
                .iter()
                .map(|c| c.lists[0].count as usize)
                .sum::<usize>();
            if tick >= WARM_UP {
                counted += n;
            }
        }
        assert_eq!(
            counted, 0,
            "noise {noise}, raw {raw}, {shard:?}: {counted} allocations in {COUNTED} steady-state ticks"
        );
        assert!(tracks > 10_000, "a realistic load: {tracks} tracks");
    }
}
