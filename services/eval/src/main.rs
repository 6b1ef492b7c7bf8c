//! `v2xfuse-eval`: the evaluation stage process (docs/model.md §7, §8) around
//! [`eval::pipeline::EvalStage::step`]. Reads ground truth, every shard's
//! ego lists and labels and CAV-view labels, the delivered CPMs and their
//! labels, the GNSS fixes, the link reports and the fused list; a tick is
//! complete when every shard, the channel and fusion have published their
//! markers. Records the end-to-end latency (world publish, or the scheduled
//! time in real time, to the fused list's receipt). At its end it writes
//! `<out>/eval-accumulators.json` (the serde form of the accumulators,
//! [`EvalOutput`]), which the launcher turns into `summary.json` with the
//! campaign's code. See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::Parser;
use eval::pipeline::{EvalStage, EvalTick, union_labels_into};
use ipc_types::{
    Cpm, FusedList, GnssFixes, GroundTruthFrame, LinkReport, MAX_TRACKS, MAX_VEHICLES, SourceKind,
    Stage, TrackList, TruthLabels,
};
use stage_runtime::fusion_process::recycle;
use stage_runtime::latency::Metric;
use stage_runtime::{DoneInbox, Inbox, Input, ScenarioFlags, StageArgs, StageRuntime};
use transport::now_ns;

/// The evaluation stage process.
#[derive(Parser, Debug)]
#[command(
    name = "v2xfuse-eval",
    version,
    about = "v2xfuse evaluation stage process"
)]
struct Args {
    #[command(flatten)]
    common: StageArgs,
    /// First tick evaluated (the world's first recorded tick).
    #[arg(long, default_value_t = 0)]
    first_recorded_tick: u64,
}

/// What the eval process writes at its end.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct EvalOutput {
    /// Scenario id.
    pub scenario: String,
    /// Ticks received (warm-up included).
    pub ticks: u64,
    /// Scenario metrics.
    pub scenario_acc: eval::ScenarioAccumulator,
    /// V2X statistics (V2X scenarios).
    pub v2x_acc: Option<eval::V2xAccumulator>,
}

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_runtime::stage::exit(run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let first = args.first_recorded_tick;
    let mut rt = StageRuntime::start(Stage::Eval, args.common)?;
    rt.latency.skip_below_tick = 0;
    let ecfg: eval::EvalConfig = rt.cfg.section("eval")?;
    let flags = ScenarioFlags::from_id(&rt.args.scenario)?;
    let mut stage = EvalStage::new(flags.uses_v2x);
    // Room for localisation errors up to the road's length, the largest a
    // labelled input can be off: recording them allocates nothing.
    let road_m = rt.cfg.f64("world.road_length_m")?;
    stage.scenario.reserve_loc_errors_up_to(road_m);

    let t = rt.topics.clone();
    let shards = rt.args.shards;
    let mut gt_in = Inbox::<GroundTruthFrame>::open(&rt.ep, &t.ground_truth())?;
    let (mut lists_in, mut lab_in, mut vlab_in, mut sdone) = (vec![], vec![], vec![], vec![]);
    for i in 0..shards {
        lists_in.push(Inbox::<TrackList>::open(&rt.ep, &t.ego_tracks(i))?);
        lab_in.push(Inbox::<TruthLabels>::open(&rt.ep, &t.ego_labels(i))?);
        vlab_in.push(Inbox::<TruthLabels>::open(&rt.ep, &t.view_labels(i))?);
        sdone.push(DoneInbox::open(&rt.ep, &t.done(Stage::Sensing, i))?);
    }
    let mut cpms_in = Inbox::<Cpm>::open(&rt.ep, &t.cpms())?;
    let mut clab_in = Inbox::<TruthLabels>::open(&rt.ep, &t.cpm_labels())?;
    let mut gnss_in = Inbox::<GnssFixes>::open(&rt.ep, &t.gnss())?;
    let mut links_in = Inbox::<LinkReport>::open(&rt.ep, &t.links())?;
    let mut fused_in = Inbox::<FusedList>::open(&rt.ep, &t.fused())?;
    let mut cdone = DoneInbox::open(&rt.ep, &t.done(Stage::Channel, 0))?;
    let mut fdone = DoneInbox::open(&rt.ep, &t.done(Stage::Fusion, 0))?;
    // Per-tick buffers, kept across ticks (the steady state allocates
    // nothing): the pairings of the inputs read in place, and one union of
    // labels per CAV.
    let mut onboard_store: Vec<(&TrackList, &TruthLabels)> = Vec::with_capacity(64);
    let mut cpm_store: Vec<(&Cpm, &TruthLabels)> = Vec::with_capacity(MAX_VEHICLES);
    let mut vlab_store: Vec<&TruthLabels> = Vec::with_capacity(4 * MAX_VEHICLES);
    let mut group_store: Vec<&TruthLabels> = Vec::with_capacity(16);
    let mut union_store: Vec<&TruthLabels> = Vec::with_capacity(MAX_VEHICLES);
    let mut unions: Vec<Box<TruthLabels>> = Vec::with_capacity(MAX_VEHICLES);
    let mut union_ids: Vec<u32> = Vec::with_capacity(4 * MAX_TRACKS);
    rt.ready()?;

    let mut next = 0u64;
    let mut ticks = 0u64;
    loop {
        let sched = gt_in
            .first_tick()
            .and_then(|k| gt_in.peek(k))
            .map_or(0, |g| g.header.scheduled_ns);
        let deadline = rt.wait_deadline(sched);
        if !rt.wait(deadline)? {
            break;
        }
        // Markers first: a marker's data were queued before it was sent,
        // so draining the data after the markers never misses any.
        cdone.drain(next)?;
        fdone.drain(next)?;
        for d in sdone.iter_mut() {
            d.drain(next)?;
        }
        gt_in.drain(next)?;
        cpms_in.drain(next)?;
        clab_in.drain(next)?;
        gnss_in.drain(next)?;
        links_in.drain(next)?;
        fused_in.drain(next)?;
        for i in 0..shards as usize {
            lists_in[i].drain(next)?;
            lab_in[i].drain(next)?;
            vlab_in[i].drain(next)?;
        }
        while let Some(tick) = gt_in.first_tick() {
            let all = cdone.get(tick).is_some()
                && fdone.get(tick).is_some()
                && sdone.iter().all(|d| d.get(tick).is_some());
            let sched = gt_in.peek(tick).map_or(0, |g| g.header.scheduled_ns);
            if !all && !rt.past_deadline(sched) {
                break;
            }
            next = tick + 1;
            ticks += 1;
            if gt_in.take(tick).is_empty() {
                continue;
            }
            let mut completed = cdone.received_ns(tick).max(fdone.received_ns(tick));
            for d in sdone.iter_mut() {
                completed = completed.max(d.received_ns(tick));
                d.consume(tick);
            }
            cdone.consume(tick);
            fdone.consume(tick);
            for i in 0..shards as usize {
                lists_in[i].take(tick);
                lab_in[i].take(tick);
                vlab_in[i].take(tick);
            }
            cpms_in.take(tick);
            clab_in.take(tick);
            gnss_in.take(tick);
            links_in.take(tick);
            fused_in.take(tick);
            let Some(gt) = gt_in.current().first() else {
                continue;
            };
            let completed = completed.max(gt.received_ns());
            // The inputs in place, in the campaign's order (sensor index,
            // transmitter id, host id: unique, so an unstable sort).
            let mut onboard: Vec<(&TrackList, &TruthLabels)> =
                recycle(std::mem::take(&mut onboard_store));
            let mut view_labels: Vec<&TruthLabels> = recycle(std::mem::take(&mut vlab_store));
            for i in 0..shards as usize {
                onboard.extend(
                    lists_in[i]
                        .current()
                        .iter()
                        .zip(lab_in[i].current())
                        .map(|(l, b)| (&**l, &**b)),
                );
                view_labels.extend(vlab_in[i].current().iter().map(|l| &**l));
            }
            onboard.sort_unstable_by_key(|(l, _)| l.header.sensor_index);
            let mut cpm_pairs: Vec<(&Cpm, &TruthLabels)> = recycle(std::mem::take(&mut cpm_store));
            cpm_pairs.extend(
                cpms_in
                    .current()
                    .iter()
                    .zip(clab_in.current())
                    .map(|(c, l)| (&**c, &**l)),
            );
            cpm_pairs.sort_unstable_by_key(|(c, _)| c.transmitter_id);
            view_labels.sort_unstable_by_key(|l| (l.header.source_id, l.header.sensor_index));
            let start = now_ns();
            let incomplete = !all;
            if let (Some(fixes), Some(fused)) =
                (gnss_in.current().first(), fused_in.current().first())
            {
                rt.latency.record(
                    Metric::EndToEnd,
                    tick,
                    rt.reference_ns(&gt.header),
                    fused.received_ns(),
                );
                if tick >= first {
                    // One union per CAV (labels grouped by host id).
                    let mut n_unions = 0;
                    if stage.v2x.is_some() {
                        // One union buffer per vehicle of the frame, the
                        // bound of the CAV views, grown once (not one per
                        // new CAV as CAVs come into range).
                        let bound = gt.vehicles().len();
                        if unions.len() < bound {
                            unions.resize_with(bound, bytemuck::zeroed_box);
                        }
                        for group in
                            view_labels.chunk_by(|a, b| a.header.source_id == b.header.source_id)
                        {
                            if unions.len() == n_unions {
                                unions.push(bytemuck::zeroed_box());
                            }
                            let mut g: Vec<&TruthLabels> =
                                recycle(std::mem::take(&mut group_store));
                            g.extend(group.iter().copied());
                            union_labels_into(&g, &mut unions[n_unions], &mut union_ids);
                            group_store = recycle(g);
                            n_unions += 1;
                        }
                    }
                    let mut union_refs: Vec<&TruthLabels> =
                        recycle(std::mem::take(&mut union_store));
                    union_refs.extend(unions[..n_unions].iter().map(|l| &**l));
                    stage.step(
                        &ecfg,
                        &EvalTick {
                            gt,
                            fused,
                            onboard: &onboard,
                            cpms: &cpm_pairs,
                            fixes,
                            links: if flags.uses_v2x {
                                links_in.current().first().map(|l| &**l)
                            } else {
                                None
                            },
                            cav_view_labels: &union_refs,
                            uses_v2x: flags.uses_v2x,
                        },
                    );
                    union_store = recycle(union_refs);
                }
            } else {
                rt.stats.incomplete_ticks += u64::from(!incomplete);
            }
            let end = now_ns();
            let (header, ego_id) = (gt.header, gt.ego_id);
            onboard_store = recycle(onboard);
            cpm_store = recycle(cpm_pairs);
            vlab_store = recycle(view_labels);
            gt_in.release();
            for i in 0..shards as usize {
                lists_in[i].release();
                lab_in[i].release();
                vlab_in[i].release();
            }
            cpms_in.release();
            clab_in.release();
            gnss_in.release();
            links_in.release();
            fused_in.release();
            rt.finish_tick(
                tick,
                &header,
                SourceKind::Eval,
                ego_id,
                incomplete,
                completed,
                start,
                end,
                &[],
            )?;
        }
    }
    let out = EvalOutput {
        scenario: flags.id.to_string(),
        ticks,
        scenario_acc: std::mem::take(&mut stage.scenario),
        v2x_acc: stage.v2x.take(),
    };
    let p = rt.args.out.join("eval-accumulators.json");
    std::fs::create_dir_all(&rt.args.out)?;
    std::fs::write(&p, serde_json::to_vec(&out)?)
        .with_context(|| format!("writing {}", p.display()))?;
    rt.stats.late_inputs = gt_in.late + cpms_in.late + fused_in.late + gnss_in.late;
    let mut inputs: Vec<&dyn Input> = vec![
        &gt_in, &cpms_in, &clab_in, &gnss_in, &links_in, &fused_in, &cdone, &fdone,
    ];
    for i in 0..shards as usize {
        inputs.extend([
            &lists_in[i] as &dyn Input,
            &lab_in[i],
            &vlab_in[i],
            &sdone[i],
        ]);
    }
    rt.write_reports(&inputs)?;
    Ok(())
}
