//! The fusion process's per-tick library call allocates nothing in the
//! steady state (issue 16, part 6): on the default world with the real
//! sensing and channel stages upstream (C-V2X link, i.i.d. GNSS), after a
//! warm-up of 30 ticks, 30 more ticks of exactly what the fusion process
//! calls — [`FusionStage::step`] (which runs `Fusion::fuse_ego`) on the
//! ego's sensor lists and the delivered CPMs, with the caller's vectors of
//! references kept in `RefBuf`s and one output list — are counted by a
//! counting global allocator and must make no allocation.
//!
//! The count is process-wide, so this file holds this one test.
//!
//! Checked to fail: a `std::hint::black_box(Vec::<u8>::with_capacity(8))`
//! put at the top of `FusionStage::step` made it fail with "default
//! fusion: 30 allocations in 30 steady-state ticks".

use std::alloc::System;
use std::sync::Arc;

use channel::config::{CpmConfig, GnssConfig, LinkConfig};
use channel::pipeline::{CavViews, ChannelStage, fix_of};
use fusion::pipeline::FusionStage;
use ipc_types::{Cpm, FusedList, TrackList};
use sensing::pipeline::{SensingStage, perceivers_near_ego};
use sensing::{SensingConfig, ShardSpec, Visibility, VisibilityEngine};
use stats_alloc::{INSTRUMENTED_SYSTEM, StatsAlloc};
use v2x_common::reuse::RefBuf;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

/// Allocations and reallocations so far (process-wide).
fn allocations() -> usize {
    let s = GLOBAL.stats();
    s.allocations + s.reallocations
}

const WARM_UP: u64 = 30;
const COUNTED: u64 = 30;

#[test]
fn steady_state_fusion_allocates_nothing() {
    let wcfg = world::WorldConfig::default();
    let beta = wcfg.density_veh_per_km / 1000.0;
    let model: Arc<dyn channel::ChannelModel> =
        Arc::from(channel::channel_from_config(&LinkConfig::default(), beta).unwrap());
    for (name, fcfg) in [("default fusion", fusion::FusionConfig::default())] {
        let seed = 9;
        let scfg = SensingConfig {
            noise: sensing::NoiseModel::High,
            ..Default::default()
        };
        let mut world = world::World::new(&wcfg, seed).unwrap();
        let mut sensing = SensingStage::new(&scfg, &fcfg, false, seed, ShardSpec::ALL).unwrap();
        let mut engine = VisibilityEngine::new(&scfg).unwrap();
        let mut vis = Visibility::default();
        let gnss = GnssConfig::default();
        let mut channel =
            ChannelStage::new(seed, Some(&gnss), model.clone(), &CpmConfig::default()).unwrap();
        let mut views: CavViews<'static> = CavViews::default();
        let mut stage = FusionStage::new(&fcfg).unwrap();
        let mut onboard_buf: RefBuf<&'static TrackList> = RefBuf::default();
        let mut cpms_buf: RefBuf<&'static Cpm> = RefBuf::default();
        let mut fused: Box<FusedList> = bytemuck::zeroed_box();
        let (mut counted, mut objects) = (0usize, 0usize);
        for tick in 0..WARM_UP + COUNTED {
            let gt = world.next_frame().expect("a frame");
            let near = perceivers_near_ego(&gt, 1200.0);
            engine.compute_into(&gt, &near, &mut vis).unwrap();
            let so = sensing.step_ref(&gt, &vis);
            let mut v = std::mem::take(&mut views).recycle();
            for c in &so.cavs {
                v.push(c.host_id, c.lists.iter().map(|l| &**l), c.labels.iter());
            }
            let co = channel.step_views(&gt, gt.ego_id, &v);
            views = v.recycle();
            let Some(ego_fix) = fix_of(&co.fixes, gt.ego_id).copied() else {
                continue;
            };
            let before = allocations();
            let mut onboard: Vec<&TrackList> = onboard_buf.take();
            let mut cpms: Vec<&Cpm> = cpms_buf.take();
            onboard.extend(so.ego.iter().map(|o| &*o.list));
            cpms.extend(co.delivered.iter().map(|d| &*d.cpm));
            let (tk, t) = (gt.header.tick, gt.header.sim_time_s);
            stage.step(tk, t, gt.ego_id, &ego_fix, &onboard, &cpms, &mut fused);
            onboard_buf.put(onboard);
            cpms_buf.put(cpms);
            let n = allocations() - before;
            if tick >= WARM_UP {
                counted += n;
                objects += fused.count as usize;
            }
        }
        assert_eq!(
            counted, 0,
            "{name}: {counted} allocations in {COUNTED} steady-state ticks"
        );
        assert!(
            objects > 1000,
            "{name}: a realistic load: {objects} fused objects"
        );
    }
}
