//! `v2xfuse-channel`: the channel stage process (docs/model.md §4, §8): GNSS
//! fixes of every vehicle, and each CAV's CPM towards the ego through the
//! link model, with [`channel::pipeline::ChannelStage::step`]. Reads
//! `ground_truth` and every shard's `cav_views/<i>` + `truth_labels/views/<i>`
//! (merged and sorted by host id, as the campaign does), waits for every
//! shard's `done/sensing/<i>` (`stage_runtime::gather`); publishes `gnss`,
//! `delivered_cpms` (+ `truth_labels/cpms`), `links` (V2X scenarios), then
//! `done/channel` with the counts `[cpms, fixes, links]`. Scenarios without
//! V2X publish exact fixes only. See docs/pipeline.md.

use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, Result};
use channel::ChannelModel;
use channel::config::{BetaSource, LinkKind};
use channel::pipeline::{CavViews, ChannelStage, exact_fixes_into};
use ipc_types::{
    Cpm, FrameHeader, GnssFixes, GroundTruthFrame, LinkReport, MAX_TRACKS, SourceKind, Stage,
    TrackList, TruthLabels,
};
use stage_runtime::{
    Admitted, Inbox, Input, NoArgs, StageArgs, StageRuntime, TickGate, publish_used, stage_main,
    topics,
};
use transport::{Publisher, TransportError, now_ns};
use v2x_common::reuse::RefBuf;

/// A CPM held back by `--fault lag@T`: the message, its labels, its
/// tick's header and stamps.
type Lagged = (Box<Cpm>, Box<TruthLabels>, FrameHeader, [u64; 3]);

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_main("v2xfuse-channel", "v2xfuse channel stage process", run)
}

fn run(common: StageArgs, _: NoArgs) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::Channel, common)?;
    let mut stage = build_stage(&rt)?;
    let mut inputs = Inputs::open(&rt)?;
    let sensing = (0..rt.args.shards).map(|i| rt.topics.done(Stage::Sensing, i));
    let mut gate = TickGate::open(&rt.ep, sensing)?;
    let mut outputs = Outputs::open(&rt)?;
    let mut bufs = Buffers::default();
    rt.ready()?;

    while gate.wait(&mut rt, inputs.gt.first_scheduled_ns(), |next| {
        inputs.drain(next)
    })? {
        while let Some(tick) = inputs.gt.first_tick() {
            let Some(adm) = gate.admit(&rt, tick, inputs.gt.first_scheduled_ns()) else {
                break;
            };
            let counts_ok = inputs.take(tick, &gate);
            step_tick(
                &mut rt,
                stage.as_mut(),
                &mut inputs,
                &mut outputs,
                &mut bufs,
                adm,
                counts_ok,
            )?;
        }
    }
    rt.stats.late_inputs = inputs.late();
    let mut report = inputs.report();
    report.extend(gate.inputs());
    rt.write_reports(&report)?;
    Ok(())
}

/// The channel step of the run's scenario (`None` without V2X: exact fixes
/// only), with the link's beta as the campaign computes it (launcher
/// `Plan::new`) and the ideal link where the scenario has no packet loss.
fn build_stage(rt: &StageRuntime) -> Result<Option<ChannelStage>> {
    let ccfg: channel::ChannelConfig = rt.cfg.section("channel")?;
    ccfg.validate().context("in [channel]")?;
    let scenario = rt.args.scenario;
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
    let model: Arc<dyn ChannelModel> = if scenario.packet_loss() {
        Arc::from(channel::channel_from_config(link, beta).context("building the link model")?)
    } else {
        let mut ideal = link.clone();
        ideal.model = LinkKind::Ideal;
        Arc::from(channel::channel_from_config(&ideal, beta).context("building the ideal link")?)
    };
    if !scenario.uses_v2x() {
        return Ok(None);
    }
    let gnss = scenario.gnss_error().then_some(&ccfg.gnss);
    Ok(Some(ChannelStage::new(
        rt.cfg.seed()?,
        gnss,
        model,
        &ccfg.cpm,
    )?))
}

/// The data topics of the process (the markers are in its [`TickGate`]).
struct Inputs {
    gt: Inbox<GroundTruthFrame>,
    /// Per sensing shard: the CAV views and their labels.
    views: Vec<Inbox<TrackList>>,
    labels: Vec<Inbox<TruthLabels>>,
}

impl Inputs {
    fn open(rt: &StageRuntime) -> Result<Inputs, TransportError> {
        let (t, ep, n) = (&rt.topics, &rt.ep, rt.args.shards);
        Ok(Inputs {
            gt: Inbox::open(ep, &t.ground_truth())?,
            views: Inbox::open_shards(ep, n, |i| t.cav_views(i))?,
            labels: Inbox::open_shards(ep, n, |i| t.view_labels(i))?,
        })
    }

    fn drain(&mut self, next: u64) -> Result<(), TransportError> {
        self.gt.drain(next)?;
        for i in 0..self.views.len() {
            self.views[i].drain(next)?;
            self.labels[i].drain(next)?;
        }
        Ok(())
    }

    /// Holds the messages of `tick`; false if a shard's lists and labels
    /// disagree with each other or with the count its marker announces.
    fn take(&mut self, tick: u64, gate: &TickGate) -> bool {
        self.gt.take(tick);
        let mut ok = true;
        for i in 0..self.views.len() {
            let lists = self.views[i].take(tick).len();
            let labels = self.labels[i].take(tick).len();
            if let Some(d) = gate.marker(i)
                && (d.published[1] as usize != lists || lists != labels)
            {
                ok = false;
            }
        }
        ok
    }

    fn release(&mut self) {
        self.gt.release();
        for i in 0..self.views.len() {
            self.views[i].release();
            self.labels[i].release();
        }
    }

    fn late(&self) -> u64 {
        self.gt.late
            + self.views.iter().map(|i| i.late).sum::<u64>()
            + self.labels.iter().map(|i| i.late).sum::<u64>()
    }

    fn report(&self) -> Vec<&dyn Input> {
        let mut v: Vec<&dyn Input> = vec![&self.gt];
        v.extend(self.views.iter().map(|i| i as &dyn Input));
        v.extend(self.labels.iter().map(|i| i as &dyn Input));
        v
    }
}

/// The output topics (quiet: consumers are woken once per tick by the
/// marker), and the CPMs held back by `--fault lag@T`: from tick T on, each
/// tick's CPMs (and their labels) go out one tick late, before the next
/// tick's outputs, with their own tick's header: a V2X latency of one tick
/// (supervision tests of late inputs, docs/pipeline.md).
struct Outputs {
    gnss: Publisher<GnssFixes>,
    cpms: Publisher<Cpm>,
    cpm_labels: Publisher<TruthLabels>,
    links: Publisher<LinkReport>,
    lag_from: Option<u64>,
    lagged: Vec<Lagged>,
}

impl Outputs {
    fn open(rt: &StageRuntime) -> Result<Outputs> {
        let (t, ep) = (&rt.topics, &rt.ep);
        let s = Some(Stage::Channel);
        Ok(Outputs {
            gnss: topics::open::<GnssFixes>(ep, &t.gnss())?.quiet_publisher(s)?,
            cpms: topics::open::<Cpm>(ep, &t.cpms())?.quiet_publisher(s)?,
            cpm_labels: topics::open::<TruthLabels>(ep, &t.cpm_labels())?.quiet_publisher(s)?,
            links: topics::open::<LinkReport>(ep, &t.links())?.quiet_publisher(s)?,
            lag_from: rt.lag_from(),
            lagged: Vec::new(),
        })
    }
}

/// Per-tick buffers kept across ticks.
struct Buffers {
    exact: Box<GnssFixes>,
    pairs: RefBuf<(&'static TrackList, &'static TruthLabels)>,
    views: CavViews<'static>,
}

impl Default for Buffers {
    fn default() -> Self {
        let mut pairs = RefBuf::default();
        pairs.put(Vec::<(&TrackList, &TruthLabels)>::with_capacity(
            4 * MAX_TRACKS,
        ));
        Buffers {
            exact: bytemuck::zeroed_box(),
            pairs,
            views: CavViews::default(),
        }
    }
}

/// Runs the channel on the admitted tick (its inputs taken), publishes its
/// outputs, releases the inputs and finishes the tick.
fn step_tick(
    rt: &mut StageRuntime,
    stage: Option<&mut ChannelStage>,
    inputs: &mut Inputs,
    outputs: &mut Outputs,
    bufs: &mut Buffers,
    adm: Admitted,
    counts_ok: bool,
) -> Result<()> {
    let tick = adm.tick;
    let Some(gt) = inputs.gt.current().first() else {
        return Ok(());
    };
    let incomplete = !adm.complete || !counts_ok;
    let completed = adm.completed_ns.max(gt.received_ns());
    // Each shard's lists and labels in publication order, paired, read in
    // place; merged order-independently: by host id, sensors in order (ids
    // and indices are unique: unstable sort).
    let mut pairs: Vec<(&TrackList, &TruthLabels)> = bufs.pairs.take();
    for i in 0..inputs.views.len() {
        pairs.extend(
            inputs.views[i]
                .current()
                .iter()
                .zip(inputs.labels[i].current())
                .map(|(l, b)| (&**l, &**b)),
        );
    }
    pairs.sort_unstable_by_key(|(l, _)| (l.host_id, l.header.sensor_index));
    let start = now_ns();
    let mut views = std::mem::take(&mut bufs.views).recycle();
    for group in pairs.chunk_by(|a, b| a.0.host_id == b.0.host_id) {
        views.push(
            group[0].0.host_id,
            group.iter().map(|p| p.0),
            group.iter().map(|p| p.1),
        );
    }
    let out = stage.map(|s| s.step_views(gt, gt.ego_id, &views));
    if out.is_none() {
        exact_fixes_into(gt, &mut bufs.exact);
    }
    let end = now_ns();
    let h = gt.header;
    let times = [completed, start, end];
    let ch = Stage::Channel;
    let fixes = out.as_ref().map_or(&*bufs.exact, |o| &*o.fixes);
    publish_used(&mut outputs.gnss, fixes, &h, ch, times)?;
    let mut cpms = 0u32;
    let mut links = 0u32;
    for (c, l, lh, ts) in outputs.lagged.drain(..) {
        publish_used(&mut outputs.cpms, &c, &lh, ch, ts)?;
        publish_used(&mut outputs.cpm_labels, &l, &lh, ch, ts)?;
    }
    if let Some(o) = out {
        for d in &o.delivered {
            if outputs.lag_from.is_some_and(|t| tick >= t) {
                outputs
                    .lagged
                    .push((d.cpm.clone(), d.labels.clone(), h, times));
                continue;
            }
            publish_used(&mut outputs.cpms, &d.cpm, &h, ch, times)?;
            publish_used(&mut outputs.cpm_labels, &d.labels, &h, ch, times)?;
            cpms += 1;
        }
        publish_used(&mut outputs.links, &o.links, &h, ch, times)?;
        links = 1;
    }
    let ego_id = gt.ego_id;
    bufs.views = views.recycle();
    bufs.pairs.put(pairs);
    inputs.release();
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
    )
}
