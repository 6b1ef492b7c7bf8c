//! `v2xfuse-channel`: the channel stage process (docs/model.md §4, §8): GNSS
//! fixes of every vehicle, and each CAV's CPM towards the ego through the
//! link model, with [`channel::pipeline::ChannelStage::step`]. Reads
//! `ground_truth` and every shard's `cav_views/<i>` + `truth_labels/views/<i>`
//! (merged and sorted by host id, as the campaign does), waits for every
//! shard's `done/sensing/<i>`; publishes `gnss`, `delivered_cpms` (+
//! `truth_labels/cpms`), `links` (V2X scenarios), then `done/channel` with
//! the counts `[cpms, fixes, links]`. Scenarios without V2X publish exact
//! fixes only. See docs/pipeline.md.

use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, Result};
use channel::ChannelModel;
use channel::config::{BetaSource, LinkKind};
use channel::pipeline::{CavViews, ChannelStage, exact_fixes_into};
use clap::Parser;
use ipc_types::{
    Cpm, FrameHeader, GnssFixes, GroundTruthFrame, LinkReport, MAX_TRACKS, SourceKind, Stage,
    TrackList, TruthLabels,
};
use stage_runtime::fusion_process::recycle;
use stage_runtime::{
    DoneInbox, Inbox, Input, ScenarioFlags, StageArgs, StageRuntime, publish_used, topics,
};
use transport::now_ns;

/// A CPM held back by `--fault lag@T`: the message, its labels, its
/// tick's header and stamps.
type Lagged = (Box<Cpm>, Box<TruthLabels>, FrameHeader, [u64; 3]);

/// The channel stage process.
#[derive(Parser, Debug)]
#[command(
    name = "v2xfuse-channel",
    version,
    about = "v2xfuse channel stage process"
)]
struct Args {
    #[command(flatten)]
    common: StageArgs,
}

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_runtime::stage::exit(run(Args::parse()))
}

fn run(args: Args) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::Channel, args.common)?;
    let ccfg: channel::ChannelConfig = rt.cfg.section("channel")?;
    ccfg.validate().context("in [channel]")?;
    let flags = ScenarioFlags::from_id(&rt.args.scenario)?;
    let seed = rt.cfg.seed()?;
    // The link's beta as the campaign computes it (launcher Plan::new).
    let link = &ccfg.link;
    let beta = match link.beta {
        Some(b) => b,
        None => {
            let density = rt.cfg.f64("world.density_veh_per_km")? / 1000.0;
            match link.beta_source {
                BetaSource::Density => density,
                BetaSource::Transmitters => density * rt.cfg.f64("world.cav_fraction")?,
            }
        }
    };
    let model: Arc<dyn ChannelModel> = if flags.packet_loss {
        Arc::from(channel::channel_from_config(link, beta).context("building the link model")?)
    } else {
        let mut ideal = link.clone();
        ideal.model = LinkKind::Ideal;
        Arc::from(channel::channel_from_config(&ideal, beta).context("building the ideal link")?)
    };
    let mut stage = if flags.uses_v2x {
        let gnss = flags.gnss_error.then_some(&ccfg.gnss);
        Some(ChannelStage::new(seed, gnss, model, &ccfg.cpm)?)
    } else {
        None
    };

    let t = rt.topics.clone();
    let shards = rt.args.shards;
    let mut gt_in = Inbox::<GroundTruthFrame>::open(&rt.ep, &t.ground_truth())?;
    let mut views_in = Vec::new();
    let mut labels_in = Vec::new();
    let mut done_in = Vec::new();
    for i in 0..shards {
        views_in.push(Inbox::<TrackList>::open(&rt.ep, &t.cav_views(i))?);
        labels_in.push(Inbox::<TruthLabels>::open(&rt.ep, &t.view_labels(i))?);
        done_in.push(DoneInbox::open(&rt.ep, &t.done(Stage::Sensing, i))?);
    }
    // Quiet: consumers are woken once per tick by the marker.
    let s = Some(Stage::Channel);
    let mut gnss_pub = topics::open::<GnssFixes>(&rt.ep, &t.gnss())?.quiet_publisher(s)?;
    let mut cpm_pub = topics::open::<Cpm>(&rt.ep, &t.cpms())?.quiet_publisher(s)?;
    let mut cpm_lab = topics::open::<TruthLabels>(&rt.ep, &t.cpm_labels())?.quiet_publisher(s)?;
    let mut links_pub = topics::open::<LinkReport>(&rt.ep, &t.links())?.quiet_publisher(s)?;
    // `--fault lag@T`: from tick T on, each tick's CPMs (and their labels)
    // go out one tick late, before the next tick's outputs, with their own
    // tick's header: a V2X latency of one tick (supervision tests of late
    // inputs, docs/pipeline.md).
    let lag_from = rt.lag_from();
    let mut lagged: Vec<Lagged> = Vec::new();
    let mut exact: Box<GnssFixes> = bytemuck::zeroed_box();
    let mut pairs_store: Vec<(&TrackList, &TruthLabels)> = Vec::with_capacity(4 * MAX_TRACKS);
    let mut views_store: CavViews<'static> = CavViews::default();
    rt.ready()?;

    let mut next = 0u64;
    loop {
        let scheduled = pending_scheduled(&gt_in);
        let deadline = rt.wait_deadline(scheduled);
        if !rt.wait(deadline)? {
            break;
        }
        // Markers first: a marker's data were queued before it was sent,
        // so draining the data after the markers never misses any.
        for d in done_in.iter_mut() {
            d.drain(next)?;
        }
        gt_in.drain(next)?;
        for i in 0..shards as usize {
            views_in[i].drain(next)?;
            labels_in[i].drain(next)?;
        }
        while let Some(tick) = gt_in.first_tick() {
            let all_done = done_in.iter().all(|d| d.get(tick).is_some());
            let sched = pending_scheduled(&gt_in);
            if !all_done && !rt.past_deadline(sched) {
                break;
            }
            if gt_in.take(tick).is_empty() {
                continue;
            }
            next = tick + 1;
            let mut incomplete = !all_done;
            let mut completed = 0;
            for i in 0..shards as usize {
                completed = completed.max(done_in[i].received_ns(tick));
                let lists = views_in[i].take(tick).len();
                let labels = labels_in[i].take(tick).len();
                if let Some(d) = done_in[i].get(tick)
                    && (d.published[1] as usize != lists || lists != labels)
                {
                    incomplete = true;
                }
                done_in[i].consume(tick);
            }
            let Some(gt) = gt_in.current().first() else {
                continue;
            };
            let completed = completed.max(gt.received_ns());
            // Each shard's lists and labels in publication order, paired,
            // read in place; merged order-independently: by host id,
            // sensors in order (ids and indices are unique: unstable sort).
            let mut pairs: Vec<(&TrackList, &TruthLabels)> =
                recycle(std::mem::take(&mut pairs_store));
            for i in 0..shards as usize {
                pairs.extend(
                    views_in[i]
                        .current()
                        .iter()
                        .zip(labels_in[i].current())
                        .map(|(l, b)| (&**l, &**b)),
                );
            }
            pairs.sort_unstable_by_key(|(l, _)| (l.host_id, l.header.sensor_index));
            let start = now_ns();
            let mut views = std::mem::take(&mut views_store).recycle();
            for group in pairs.chunk_by(|a, b| a.0.host_id == b.0.host_id) {
                views.push(
                    group[0].0.host_id,
                    group.iter().map(|p| p.0),
                    group.iter().map(|p| p.1),
                );
            }
            let out = stage.as_mut().map(|s| s.step_views(gt, gt.ego_id, &views));
            if out.is_none() {
                exact_fixes_into(gt, &mut exact);
            }
            let end = now_ns();
            let h = gt.header;
            let times = [completed, start, end];
            let ch = Stage::Channel;
            let fixes = out.map_or(&*exact, |o| &*o.fixes);
            publish_used(&mut gnss_pub, fixes, &h, ch, times)?;
            let mut cpms = 0u32;
            let mut links = 0u32;
            for (c, l, lh, ts) in lagged.drain(..) {
                publish_used(&mut cpm_pub, &c, &lh, ch, ts)?;
                publish_used(&mut cpm_lab, &l, &lh, ch, ts)?;
            }
            if let Some(o) = out {
                for d in &o.delivered {
                    if lag_from.is_some_and(|t| tick >= t) {
                        lagged.push((d.cpm.clone(), d.labels.clone(), h, times));
                        continue;
                    }
                    publish_used(&mut cpm_pub, &d.cpm, &h, ch, times)?;
                    publish_used(&mut cpm_lab, &d.labels, &h, ch, times)?;
                    cpms += 1;
                }
                publish_used(&mut links_pub, &o.links, &h, ch, times)?;
                links = 1;
            }
            let ego_id = gt.ego_id;
            views_store = views.recycle();
            pairs_store = recycle(pairs);
            gt_in.release();
            for i in 0..shards as usize {
                views_in[i].release();
                labels_in[i].release();
            }
            rt.finish_tick(
                tick,
                &h,
                SourceKind::Cpm,
                ego_id,
                incomplete,
                completed,
                start,
                end,
                &[cpms, 1, links],
            )?;
        }
    }
    rt.stats.late_inputs = gt_in.late
        + views_in.iter().map(|i| i.late).sum::<u64>()
        + labels_in.iter().map(|i| i.late).sum::<u64>();
    let mut inputs: Vec<&dyn Input> = vec![&gt_in];
    inputs.extend(views_in.iter().map(|i| i as &dyn Input));
    inputs.extend(labels_in.iter().map(|i| i as &dyn Input));
    inputs.extend(done_in.iter().map(|i| i as &dyn Input));
    rt.write_reports(&inputs)?;
    Ok(())
}

/// The scheduled time of the oldest pending ground-truth frame (0 if none).
fn pending_scheduled(gt: &Inbox<GroundTruthFrame>) -> u64 {
    gt.first_tick()
        .and_then(|t| gt.peek(t))
        .map_or(0, |g| g.header.scheduled_ns)
}
