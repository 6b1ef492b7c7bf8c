//! `v2xfuse-sensing`: one sensing shard as a process (docs/model.md §2-§3, §8):
//! onboard sensing of the shard's perceivers (`id % n == i`) and each CAV's
//! own fusion, through [`sensing::pipeline::SensingStage::step`]. Reads
//! `ground_truth`; publishes the ego's lists on `ego_tracks/<i>` (labels on
//! `truth_labels/ego/<i>`), the CAV views on `cav_views/<i>` (labels on
//! `truth_labels/views/<i>`), then `done/sensing/<i>` with the counts
//! `[ego lists, view lists]`. See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::{Context, Result};
use ipc_types::{GroundTruthFrame, MAX_VEHICLES, SourceKind, Stage, TrackList, TruthLabels};
use sensing::pipeline::{SensingStage, perceivers_near_ego_into};
use sensing::{ShardSpec, Visibility, VisibilityEngine};
use stage_runtime::{Inbox, NoArgs, StageArgs, StageRuntime, publish_used, topics};
use transport::now_ns;

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_runtime::stage_main(
        "v2xfuse-sensing",
        "v2xfuse sensing stage process (one shard)",
        run,
    )
}

fn run(common: StageArgs, _: NoArgs) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::Sensing, common)?;
    let (index, count) = rt.args.shard()?;
    let mut scfg: sensing::SensingConfig = rt.cfg.section("sensing")?;
    scfg.noise = rt
        .args
        .noise
        .parse()
        .with_context(|| format!("--noise {}", rt.args.noise))?;
    let fcfg: fusion::FusionConfig = rt.cfg.section("fusion")?;
    let raw = rt.cfg.str("channel.cpm.content").unwrap_or("fused") == "raw";
    let radius = rt.cfg.f64("study.perceiver_radius_m")?;
    let seed = rt.cfg.seed()?;
    let shard = ShardSpec { index, count };
    let mut stage = SensingStage::new(&scfg, &fcfg, raw, seed, shard).context("sensing stage")?;

    let t = rt.topics.clone();
    let mut gt_in = Inbox::<GroundTruthFrame>::open(&rt.ep, &t.ground_truth())?;
    // Quiet: consumers are woken once per tick by the marker.
    let s = Some(Stage::Sensing);
    let mut ego_pub =
        topics::open::<TrackList>(&rt.ep, &t.ego_tracks(index))?.quiet_publisher(s)?;
    let mut ego_lab =
        topics::open::<TruthLabels>(&rt.ep, &t.ego_labels(index))?.quiet_publisher(s)?;
    let mut view_pub =
        topics::open::<TrackList>(&rt.ep, &t.cav_views(index))?.quiet_publisher(s)?;
    let mut view_lab =
        topics::open::<TruthLabels>(&rt.ep, &t.view_labels(index))?.quiet_publisher(s)?;
    rt.ready()?;

    let mut near: Vec<u32> = Vec::with_capacity(MAX_VEHICLES);
    let mut engine = VisibilityEngine::new(&scfg).context("visibility")?;
    let mut vis = Visibility::default();
    let mut next = 0u64;
    loop {
        let deadline = rt.wait_deadline(0);
        if !rt.wait(deadline)? {
            break;
        }
        gt_in.drain(next)?;
        while let Some(tick) = gt_in.first_tick() {
            let Some(gt) = gt_in.take(tick).first() else {
                continue;
            };
            next = tick + 1;
            let received = gt.received_ns();
            let start = now_ns();
            perceivers_near_ego_into(gt, radius, &mut near);
            near.retain(|&id| shard.contains(id));
            engine
                .compute_into(gt, &near, &mut vis)
                .context("visibility")?;
            let out = stage.step_ref(gt, &vis);
            let end = now_ns();
            let times = [received, start, end];
            // The lists live in the stage's reused buffers (the step the
            // campaign runs); each goes to its loan with one copy of its
            // used part (header and counted entries).
            let h = &gt.header;
            let sens = Stage::Sensing;
            for o in &out.ego {
                publish_used(&mut ego_pub, &o.list, h, sens, times)?;
                publish_used(&mut ego_lab, &o.labels, h, sens, times)?;
            }
            let mut views = 0u32;
            for v in &out.cavs {
                for (list, lab) in v.lists.iter().zip(&v.labels) {
                    publish_used(&mut view_pub, list, h, sens, times)?;
                    publish_used(&mut view_lab, lab, h, sens, times)?;
                    views += 1;
                }
            }
            let header = gt.header;
            let ego_id = gt.ego_id;
            let ego_lists = out.ego.len() as u32;
            gt_in.release();
            rt.finish_tick(
                tick,
                &header,
                SourceKind::OnboardSensor,
                ego_id,
                false,
                received,
                start,
                end,
                &[ego_lists, views],
            )?;
        }
    }
    rt.stats.late_inputs = gt_in.late;
    rt.write_reports(&[&gt_in])?;
    Ok(())
}
