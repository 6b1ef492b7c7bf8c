//! The channel process's per-tick library calls allocate nothing in the
//! steady state (issue 16, part 6): on the default world with the real
//! sensing stage upstream, after a warm-up of 30 ticks, 30 more ticks of
//! exactly what the channel process calls — the CAV views gathered in a
//! [`CavViews`] kept from tick to tick, [`ChannelStage::step_views`]
//! towards the ego, and [`exact_fixes_into`] (the no-V2X scenarios) — are
//! counted by a counting global allocator and must make no allocation.
//! Covered: the ideal link with exact fixes, the C-V2X link with
//! Gauss-Markov GNSS and the ETSI rules, raw content with i.i.d. GNSS.
//!
//! The count is process-wide, so this file holds this one test.
//!
//! Checked to fail: a `std::hint::black_box(Vec::<u8>::with_capacity(8))`
//! put at the top of the step (`ChannelStage::step_inner`) made it fail
//! with "ideal/exact: 30 allocations in 30 steady-state ticks".

use std::alloc::System;
use std::sync::Arc;

use channel::config::{Content, CpmConfig, GnssConfig, GnssKind, Inclusion, LinkConfig, LinkKind};
use channel::pipeline::{CavViews, ChannelStage, exact_fixes_into};
use ipc_types::GnssFixes;
use sensing::pipeline::{SensingStage, perceivers_near_ego};
use sensing::{SensingConfig, ShardSpec, Visibility, VisibilityEngine};
use stats_alloc::{INSTRUMENTED_SYSTEM, StatsAlloc};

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
fn steady_state_channel_allocates_nothing() {
    let wcfg = world::WorldConfig::default();
    let fcfg = fusion::FusionConfig::default();
    let beta = wcfg.density_veh_per_km / 1000.0;
    let link = |model| {
        let cfg = LinkConfig {
            model,
            ..Default::default()
        };
        Arc::from(channel::channel_from_config(&cfg, beta).unwrap())
    };
    let cases = [
        (
            "ideal/exact",
            LinkKind::Ideal,
            None,
            Inclusion::All,
            Content::Fused,
        ),
        (
            "cv2x/gauss-markov/etsi",
            LinkKind::Cv2xMode4,
            Some(GnssKind::GaussMarkov),
            Inclusion::Etsi,
            Content::Fused,
        ),
        (
            "cv2x/iid/raw",
            LinkKind::Cv2xMode4,
            Some(GnssKind::Iid),
            Inclusion::All,
            Content::Raw,
        ),
    ];
    for (name, kind, gnss, inclusion, content) in cases {
        let seed = 5;
        let scfg = SensingConfig {
            noise: sensing::NoiseModel::High,
            ..Default::default()
        };
        let raw = content == Content::Raw;
        let cpm = CpmConfig {
            inclusion,
            content,
            ..Default::default()
        };
        let gnss = gnss.map(|model| GnssConfig {
            model,
            ..Default::default()
        });
        let mut world = world::World::new(&wcfg, seed).unwrap();
        let mut sensing = SensingStage::new(&scfg, &fcfg, raw, seed, ShardSpec::ALL).unwrap();
        let mut engine = VisibilityEngine::new(&scfg).unwrap();
        let mut vis = Visibility::default();
        let mut stage = ChannelStage::new(seed, gnss.as_ref(), link(kind), &cpm).unwrap();
        let mut kept: CavViews<'static> = CavViews::default();
        let mut exact: Box<GnssFixes> = bytemuck::zeroed_box();
        let (mut counted, mut delivered) = (0usize, 0usize);
        for tick in 0..WARM_UP + COUNTED {
            let gt = world.next_frame().expect("a frame");
            let near = perceivers_near_ego(&gt, 1200.0);
            engine.compute_into(&gt, &near, &mut vis).unwrap();
            let so = sensing.step_ref(&gt, &vis);
            let before = allocations();
            let mut views = std::mem::take(&mut kept).recycle();
            for c in &so.cavs {
                views.push(c.host_id, c.lists.iter().map(|l| &**l), c.labels.iter());
            }
            let out = stage.step_views(&gt, gt.ego_id, &views);
            exact_fixes_into(&gt, &mut exact);
            let n_delivered = out.delivered.len();
            kept = views.recycle();
            let n = allocations() - before;
            if tick >= WARM_UP {
                counted += n;
                delivered += n_delivered;
            }
        }
        assert_eq!(
            counted, 0,
            "{name}: {counted} allocations in {COUNTED} steady-state ticks"
        );
        assert!(
            delivered > 500,
            "{name}: a realistic load: {delivered} CPMs"
        );
    }
}
