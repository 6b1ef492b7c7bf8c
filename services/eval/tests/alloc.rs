//! The evaluation process's per-tick library calls allocate nothing in
//! the steady state (issue 16, part 6): on the default world with the real
//! sensing, channel and fusion stages upstream (C-V2X link, i.i.d. GNSS),
//! after a warm-up of 30 ticks, 30 more ticks of exactly what the
//! evaluation process calls — one [`union_labels_into`] per CAV view into
//! label buffers and an id scratch kept by the caller, then
//! [`EvalStage::step`] with the V2X statistics (the caller's vectors of
//! references kept in `RefBuf`s) — are counted by a counting global
//! allocator and must make no allocation.
//!
//! The count is process-wide, so this file holds this one test.
//!
//! Shown to fail: before the union label buffers were sized to the frame
//! (one new box per CAV coming into range) it counted 4 allocations in its
//! 30 ticks, and 1066 when the unconstrained assignment's solvers built
//! their matrices per call.

use std::alloc::System;
use std::sync::Arc;

use channel::config::{CpmConfig, GnssConfig, LinkConfig};
use channel::pipeline::{CavViews, ChannelStage, fix_of};
use eval::pipeline::{EvalStage, EvalTick, union_labels_into};
use fusion::pipeline::FusionStage;
use ipc_types::{Cpm, FusedList, TrackList, TruthLabels};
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
fn steady_state_eval_allocates_nothing() {
    let wcfg = world::WorldConfig::default();
    let beta = wcfg.density_veh_per_km / 1000.0;
    let model: Arc<dyn channel::ChannelModel> =
        Arc::from(channel::channel_from_config(&LinkConfig::default(), beta).unwrap());
    let fcfg = fusion::FusionConfig::default();
    let ecfg = eval::EvalConfig::default();
    let seed = 11;
    let scfg = SensingConfig {
        noise: sensing::NoiseModel::High,
        ..Default::default()
    };
    let mut world = world::World::new(&wcfg, seed).unwrap();
    let mut sensing = SensingStage::new(&scfg, &fcfg, false, seed, ShardSpec::ALL).unwrap();
    let mut engine = VisibilityEngine::new(&scfg).unwrap();
    let mut vis = Visibility::default();
    let gnss = GnssConfig::default();
    let mut channel = ChannelStage::new(seed, Some(&gnss), model, &CpmConfig::default()).unwrap();
    let mut views: CavViews<'static> = CavViews::default();
    let mut fusion = FusionStage::new(&fcfg).unwrap();
    let mut onboard_refs: RefBuf<&'static TrackList> = RefBuf::default();
    let mut cpm_refs: RefBuf<&'static Cpm> = RefBuf::default();
    let mut fused: Box<FusedList> = bytemuck::zeroed_box();
    // The evaluation process's own buffers.
    let mut stage = EvalStage::new(true);
    let mut onboard_buf: RefBuf<(&'static TrackList, &'static TruthLabels)> = RefBuf::default();
    let mut cpms_buf: RefBuf<(&'static Cpm, &'static TruthLabels)> = RefBuf::default();
    let mut unions: Vec<Box<TruthLabels>> = Vec::new();
    let mut union_ids: Vec<u32> = Vec::new();
    let mut union_refs: RefBuf<&'static TruthLabels> = RefBuf::default();
    let (mut counted, mut ticks) = (0usize, 0usize);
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
        let Some(ego_fix) = fix_of(&co.fixes, gt.ego_id).copied() else {
            views = v.recycle();
            continue;
        };
        let mut onboard: Vec<&TrackList> = onboard_refs.take();
        let mut cpms: Vec<&Cpm> = cpm_refs.take();
        onboard.extend(so.ego.iter().map(|o| &*o.list));
        cpms.extend(co.delivered.iter().map(|d| &*d.cpm));
        let (tk, t) = (gt.header.tick, gt.header.sim_time_s);
        fusion.step(tk, t, gt.ego_id, &ego_fix, &onboard, &cpms, &mut fused);
        onboard_refs.put(onboard);
        cpm_refs.put(cpms);
        // Counted: what the evaluation process does with its inputs.
        let before = allocations();
        // As the process does: one union buffer per vehicle of the frame
        // (the bound of the views), grown when the frame grows.
        if unions.len() < gt.vehicles().len() {
            unions.resize_with(gt.vehicles().len(), bytemuck::zeroed_box);
        }
        for (i, u) in unions.iter_mut().enumerate().take(v.len()) {
            union_labels_into(v.get(i).2, u, &mut union_ids);
        }
        let mut refs: Vec<&TruthLabels> = union_refs.take();
        refs.extend(unions[..v.len()].iter().map(|u| &**u));
        let mut onboard_l: Vec<(&TrackList, &TruthLabels)> = onboard_buf.take();
        onboard_l.extend(so.ego.iter().map(|o| (&*o.list, &*o.labels)));
        let mut cpms_l: Vec<(&Cpm, &TruthLabels)> = cpms_buf.take();
        cpms_l.extend(co.delivered.iter().map(|d| (&*d.cpm, &*d.labels)));
        stage.step(
            &ecfg,
            &EvalTick {
                gt: &gt,
                fused: &fused,
                onboard: &onboard_l,
                cpms: &cpms_l,
                fixes: &co.fixes,
                links: Some(&co.links),
                cav_view_labels: &refs,
                uses_v2x: true,
            },
        );
        onboard_buf.put(onboard_l);
        cpms_buf.put(cpms_l);
        union_refs.put(refs);
        let n = allocations() - before;
        views = v.recycle();
        if tick >= WARM_UP {
            counted += n;
            ticks += 1;
        }
    }
    assert_eq!(
        counted, 0,
        "{counted} allocations in {COUNTED} steady-state ticks"
    );
    assert_eq!(ticks, COUNTED as usize);
}
