//! The fusion stage step for the ego frame with all V2X inputs (the
//! machinery of `bin/fusion.rs`, shared): the ego's real fusion input at a
//! recorded tick of a built-in run, and `fuse_ego` timed on it.

use fusion::{EgoInput, Fusion, FusionConfig};
use hdrhistogram::Histogram;
use ipc_types::{Cpm, FusedList, TrackList};

/// The ego's fusion input of one tick of a simulated run (built-in world,
/// default configuration, scenario V4: sensing noise `noise`, C-V2X
/// losses, GNSS error), the recorded tick whose input is nearest 700
/// tracks among the first 20: what `v2xfuse study` hands the fusion stage.
pub struct StudyFrame {
    /// The ego's onboard sensor lists.
    pub onboard: Vec<Box<TrackList>>,
    /// The CPMs delivered to the ego.
    pub cpms: Vec<Box<Cpm>>,
    /// Tick.
    pub tick: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Ego vehicle id.
    pub ego_id: u32,
    /// The ego's GNSS fix.
    pub ego_fix: [f64; 2],
    /// GNSS sigma, m.
    pub gnss_sigma_m: f64,
}

/// Builds the [`StudyFrame`] of a run with `seed` at sensing noise `noise`.
pub fn study_frame(seed: u64, noise: &str) -> Result<StudyFrame, String> {
    use std::sync::Arc;
    let wcfg = world::WorldConfig::default();
    let scfg = sensing::SensingConfig {
        noise: noise.parse().map_err(|e| format!("noise {noise}: {e}"))?,
        ..Default::default()
    };
    let ccfg = channel::ChannelConfig::default();
    let fcfg = FusionConfig::default();
    let mut world = world::World::new(&wcfg, seed).map_err(|e| e.to_string())?;
    let ego_id = world.ego_id();
    let first = world.first_recorded_tick();
    let mut sens = sensing::pipeline::SensingStage::new(
        &scfg,
        &fcfg,
        false,
        seed,
        sensing::ShardSpec { index: 0, count: 1 },
    )
    .map_err(|e| e.to_string())?;
    let beta = wcfg.density_veh_per_km / 1000.0;
    let link: Arc<dyn channel::link::ChannelModel> =
        Arc::from(channel::link::channel_from_config(&ccfg.link, beta).map_err(|e| e.to_string())?);
    let mut chan = channel::pipeline::ChannelStage::new(seed, Some(&ccfg.gnss), link, &ccfg.cpm)
        .map_err(|e| e.to_string())?;
    let mut best: Option<(usize, StudyFrame)> = None;
    while let Some(gt) = world.next_frame() {
        let tick = gt.header.tick;
        if tick >= first + 20 {
            break;
        }
        let perceivers = sensing::pipeline::perceivers_near_ego(&gt, 1200.0);
        let vis =
            sensing::Visibility::compute(&scfg, &gt, &perceivers).map_err(|e| e.to_string())?;
        let out = sens.step_ref(&gt, &vis);
        let views: Vec<channel::pipeline::ViewRef> = out
            .cavs
            .iter()
            .map(|c| channel::pipeline::ViewRef {
                host_id: c.host_id,
                lists: c.lists.iter().map(|l| &**l).collect(),
                labels: Vec::new(),
            })
            .collect();
        let ch = chan.step_ref(&gt, ego_id, &views);
        if tick < first {
            continue;
        }
        let fix = channel::pipeline::fix_of(&ch.fixes, ego_id).ok_or("no ego fix")?;
        let onboard: Vec<Box<TrackList>> = out.ego.iter().map(|o| o.list.clone()).collect();
        let cpms: Vec<Box<Cpm>> = ch.delivered.iter().map(|d| d.cpm.clone()).collect();
        let n = onboard.iter().map(|l| l.count as usize).sum::<usize>()
            + cpms.iter().map(|c| c.count as usize).sum::<usize>();
        if best
            .as_ref()
            .is_none_or(|(b, _)| n.abs_diff(700) < b.abs_diff(700))
        {
            best = Some((
                n,
                StudyFrame {
                    onboard,
                    cpms,
                    tick,
                    sim_time_s: gt.header.sim_time_s,
                    ego_id,
                    ego_fix: [fix.x, fix.y],
                    gnss_sigma_m: fix.sigma,
                },
            ));
        }
    }
    best.map(|b| b.1).ok_or_else(|| "no recorded tick".into())
}

impl StudyFrame {
    /// Tracks in the frame (onboard + CPM objects).
    pub fn tracks(&self) -> usize {
        self.onboard.iter().map(|l| l.count as usize).sum::<usize>()
            + self.cpms.iter().map(|c| c.count as usize).sum::<usize>()
    }
}

/// CPU time this thread has run, ns (`/proc/thread-self/schedstat`; 0
/// elsewhere): a mean per call from it is not inflated by preemption.
pub fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// `fuse_ego` (default configuration: greedy + ci) on `frame`, `calls`
/// timed calls after 40 warm-up ones: wall time per call (ns) and the
/// thread's CPU time per call (us, mean).
pub fn time_fuse_ego(frame: &StudyFrame, calls: usize) -> (Histogram<u64>, f64) {
    let onboard: Vec<&TrackList> = frame.onboard.iter().map(|l| &**l).collect();
    let cpms: Vec<&Cpm> = frame.cpms.iter().map(|c| &**c).collect();
    let input = EgoInput {
        tick: frame.tick,
        sim_time_s: frame.sim_time_s,
        ego_id: frame.ego_id,
        ego_fix: frame.ego_fix,
        ego_velocity: [0.0, 0.0],
        gnss_sigma_m: frame.gnss_sigma_m,
        onboard: &onboard,
        cpms: &cpms,
    };
    let mut stage = Fusion::new(&FusionConfig::default()).expect("default fusion config is valid");
    let mut out = bytemuck::zeroed_box::<FusedList>();
    let mut h = crate::floor::new_histogram();
    let mut cpu0 = 0;
    for it in 0..(40 + calls) {
        if it == 40 {
            cpu0 = thread_cpu_ns();
        }
        let t0 = transport::now_ns();
        stage.fuse_ego(&input, &mut out);
        let ns = transport::now_ns() - t0;
        if it >= 40 {
            h.record(ns.max(1)).expect("in range");
        }
    }
    let cpu_us = (thread_cpu_ns() - cpu0) as f64 / calls.max(1) as f64 / 1000.0;
    (h, cpu_us)
}
