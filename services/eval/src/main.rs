//! `v2xfuse-eval`: the evaluation stage process (docs/model.md §7, §8) around
//! [`eval::pipeline::EvalStage::step`]. Reads ground truth, every shard's
//! ego lists and labels and CAV-view labels, the delivered CPMs and their
//! labels, the GNSS fixes, the link reports and the fused list; a tick is
//! complete when every shard, the channel and fusion have published their
//! markers (`stage_runtime::gather`). Records the end-to-end latency (world
//! publish, or the scheduled time in real time, to the fused list's
//! receipt). At its end it writes `<out>/eval-accumulators.json`
//! ([`EvalOutput`]), which the launcher turns into `summary.json` with the
//! campaign's code. See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::Result;
use eval::pipeline::{EvalOutput, EvalStage, EvalTick, union_labels_into};
use ipc_types::{
    Cpm, FusedList, GnssFixes, GroundTruthFrame, LinkReport, MAX_TRACKS, MAX_VEHICLES, SourceKind,
    Stage, TrackList, TruthLabels,
};
use stage_runtime::latency::Metric;
use stage_runtime::{Admitted, Inbox, Input, StageArgs, StageRuntime, TickGate, stage_main};
use transport::{TransportError, now_ns};
use v2x_common::reuse::RefBuf;

/// The evaluation process's own arguments.
#[derive(clap::Args, Debug)]
struct EvalArgs {
    /// First tick evaluated (the world's first recorded tick).
    #[arg(long, default_value_t = 0)]
    first_recorded_tick: u64,
}

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_main("v2xfuse-eval", "v2xfuse evaluation stage process", run)
}

fn run(common: StageArgs, args: EvalArgs) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::Eval, common)?;
    rt.latency.skip_below_tick = 0;
    let ecfg: eval::EvalConfig = rt.cfg.section("eval")?;
    let scenario = rt.args.scenario;
    let mut stage = EvalStage::new(scenario.uses_v2x());
    // Room for localisation errors up to the road's length, the largest a
    // labelled input can be off: recording them allocates nothing.
    stage
        .scenario
        .reserve_loc_errors_up_to(rt.cfg.f64("world.road_length_m")?);
    let mut inputs = Inputs::open(&rt)?;
    let t = &rt.topics;
    let markers = [t.done(Stage::Channel, 0), t.done(Stage::Fusion, 0)];
    let sensing = (0..rt.args.shards).map(|i| t.done(Stage::Sensing, i));
    let mut gate = TickGate::open(&rt.ep, markers.into_iter().chain(sensing))?;
    let mut bufs = Buffers::default();
    rt.ready()?;

    let mut ticks = 0u64;
    while gate.wait(&mut rt, inputs.gt.first_scheduled_ns(), |next| {
        inputs.drain(next)
    })? {
        while let Some(tick) = inputs.gt.first_tick() {
            let Some(adm) = gate.admit(&rt, tick, inputs.gt.first_scheduled_ns()) else {
                break;
            };
            ticks += 1;
            let evaluated = tick >= args.first_recorded_tick;
            evaluate(
                &mut rt,
                &mut stage,
                &ecfg,
                &mut inputs,
                &mut bufs,
                adm,
                evaluated,
            )?;
        }
    }
    EvalOutput {
        scenario,
        ticks,
        scenario_acc: std::mem::take(&mut stage.scenario),
        v2x_acc: stage.v2x.take(),
    }
    .write(&rt.args.out)?;
    rt.stats.late_inputs = inputs.late();
    let mut report = inputs.report();
    report.extend(gate.inputs());
    rt.write_reports(&report)?;
    Ok(())
}

/// The data topics of the process (the markers are in its [`TickGate`]).
struct Inputs {
    gt: Inbox<GroundTruthFrame>,
    /// Per sensing shard: the ego's lists, their labels, the CAV views'
    /// labels.
    lists: Vec<Inbox<TrackList>>,
    labels: Vec<Inbox<TruthLabels>>,
    view_labels: Vec<Inbox<TruthLabels>>,
    cpms: Inbox<Cpm>,
    cpm_labels: Inbox<TruthLabels>,
    gnss: Inbox<GnssFixes>,
    links: Inbox<LinkReport>,
    fused: Inbox<FusedList>,
}

impl Inputs {
    fn open(rt: &StageRuntime) -> Result<Inputs, TransportError> {
        let (t, ep, n) = (&rt.topics, &rt.ep, rt.args.shards);
        Ok(Inputs {
            gt: Inbox::open(ep, &t.ground_truth())?,
            lists: Inbox::open_shards(ep, n, |i| t.ego_tracks(i))?,
            labels: Inbox::open_shards(ep, n, |i| t.ego_labels(i))?,
            view_labels: Inbox::open_shards(ep, n, |i| t.view_labels(i))?,
            cpms: Inbox::open(ep, &t.cpms())?,
            cpm_labels: Inbox::open(ep, &t.cpm_labels())?,
            gnss: Inbox::open(ep, &t.gnss())?,
            links: Inbox::open(ep, &t.links())?,
            fused: Inbox::open(ep, &t.fused())?,
        })
    }

    /// Takes every queued message (older than `next`: late, dropped).
    fn drain(&mut self, next: u64) -> Result<(), TransportError> {
        self.gt.drain(next)?;
        self.cpms.drain(next)?;
        self.cpm_labels.drain(next)?;
        self.gnss.drain(next)?;
        self.links.drain(next)?;
        self.fused.drain(next)?;
        for i in 0..self.lists.len() {
            self.lists[i].drain(next)?;
            self.labels[i].drain(next)?;
            self.view_labels[i].drain(next)?;
        }
        Ok(())
    }

    /// Holds the messages of `tick` (see [`Inbox::take`]).
    fn take(&mut self, tick: u64) {
        self.gt.take(tick);
        for i in 0..self.lists.len() {
            self.lists[i].take(tick);
            self.labels[i].take(tick);
            self.view_labels[i].take(tick);
        }
        self.cpms.take(tick);
        self.cpm_labels.take(tick);
        self.gnss.take(tick);
        self.links.take(tick);
        self.fused.take(tick);
    }

    /// Returns the messages held to their publishers.
    fn release(&mut self) {
        self.gt.release();
        for i in 0..self.lists.len() {
            self.lists[i].release();
            self.labels[i].release();
            self.view_labels[i].release();
        }
        self.cpms.release();
        self.cpm_labels.release();
        self.gnss.release();
        self.links.release();
        self.fused.release();
    }

    /// Late inputs of the topics that drive the evaluation.
    fn late(&self) -> u64 {
        self.gt.late + self.cpms.late + self.fused.late + self.gnss.late
    }

    fn report(&self) -> Vec<&dyn Input> {
        let mut v: Vec<&dyn Input> = vec![
            &self.gt,
            &self.cpms,
            &self.cpm_labels,
            &self.gnss,
            &self.links,
            &self.fused,
        ];
        for i in 0..self.lists.len() {
            v.extend([
                &self.lists[i] as &dyn Input,
                &self.labels[i],
                &self.view_labels[i],
            ]);
        }
        v
    }
}

/// Per-tick buffers kept across ticks (the steady state allocates
/// nothing): the pairings of the inputs read in place, and one union of
/// labels per CAV.
struct Buffers {
    onboard: RefBuf<(&'static TrackList, &'static TruthLabels)>,
    cpms: RefBuf<(&'static Cpm, &'static TruthLabels)>,
    view_labels: RefBuf<&'static TruthLabels>,
    union_refs: RefBuf<&'static TruthLabels>,
    // Boxed: a `TruthLabels` is a large fixed-layout message; growing the
    // vector moves pointers, not messages.
    #[allow(clippy::vec_box)]
    unions: Vec<Box<TruthLabels>>,
    union_ids: Vec<u32>,
}

impl Default for Buffers {
    fn default() -> Self {
        let mut b = Buffers {
            onboard: RefBuf::default(),
            cpms: RefBuf::default(),
            view_labels: RefBuf::default(),
            union_refs: RefBuf::default(),
            unions: Vec::with_capacity(MAX_VEHICLES),
            union_ids: Vec::with_capacity(4 * MAX_TRACKS),
        };
        b.onboard
            .put(Vec::<(&TrackList, &TruthLabels)>::with_capacity(64));
        b.cpms
            .put(Vec::<(&Cpm, &TruthLabels)>::with_capacity(MAX_VEHICLES));
        b.view_labels
            .put(Vec::<&TruthLabels>::with_capacity(4 * MAX_VEHICLES));
        b.union_refs
            .put(Vec::<&TruthLabels>::with_capacity(MAX_VEHICLES));
        b
    }
}

/// Evaluates the admitted tick (adds it to the accumulators if
/// `evaluated`, i.e. recorded), releases its inputs and finishes it.
fn evaluate(
    rt: &mut StageRuntime,
    stage: &mut EvalStage,
    ecfg: &eval::EvalConfig,
    inputs: &mut Inputs,
    bufs: &mut Buffers,
    adm: Admitted,
    evaluated: bool,
) -> Result<()> {
    let tick = adm.tick;
    inputs.take(tick);
    let Some(gt) = inputs.gt.current().first() else {
        return Ok(());
    };
    let completed = adm.completed_ns.max(gt.received_ns());
    let incomplete = !adm.complete;
    let (onboard, cpms, view_labels) = ordered_inputs(inputs, bufs);
    let start = now_ns();
    if let (Some(fixes), Some(fused)) = (
        inputs.gnss.current().first(),
        inputs.fused.current().first(),
    ) {
        let reference = rt.reference_ns(&gt.header);
        rt.latency
            .record(Metric::EndToEnd, tick, reference, fused.received_ns());
        if evaluated {
            let uses_v2x = rt.args.scenario.uses_v2x();
            let n_unions = if stage.v2x.is_some() {
                unions_per_cav(bufs, &view_labels, gt.vehicles().len())
            } else {
                0
            };
            let mut union_refs: Vec<&TruthLabels> = bufs.union_refs.take();
            union_refs.extend(bufs.unions[..n_unions].iter().map(|l| &**l));
            let links = inputs.links.current().first().map(|l| &**l);
            stage.step(
                ecfg,
                &EvalTick {
                    gt,
                    fused,
                    onboard: &onboard,
                    cpms: &cpms,
                    fixes,
                    links: if uses_v2x { links } else { None },
                    cav_view_labels: &union_refs,
                    uses_v2x,
                },
            );
            bufs.union_refs.put(union_refs);
        }
    } else {
        rt.stats.incomplete_ticks += u64::from(!incomplete);
    }
    let end = now_ns();
    let (header, ego_id) = (gt.header, gt.ego_id);
    bufs.onboard.put(onboard);
    bufs.cpms.put(cpms);
    bufs.view_labels.put(view_labels);
    inputs.release();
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
    )
}

/// The tick's inputs in place, in the campaign's order: onboard lists by
/// sensor index, CPMs by transmitter id, CAV-view labels by host id and
/// sensor (all unique, so an unstable sort).
#[allow(clippy::type_complexity)]
fn ordered_inputs<'a>(
    inputs: &'a Inputs,
    bufs: &mut Buffers,
) -> (
    Vec<(&'a TrackList, &'a TruthLabels)>,
    Vec<(&'a Cpm, &'a TruthLabels)>,
    Vec<&'a TruthLabels>,
) {
    let mut onboard: Vec<(&TrackList, &TruthLabels)> = bufs.onboard.take();
    let mut view_labels: Vec<&TruthLabels> = bufs.view_labels.take();
    for i in 0..inputs.lists.len() {
        onboard.extend(
            inputs.lists[i]
                .current()
                .iter()
                .zip(inputs.labels[i].current())
                .map(|(l, b)| (&**l, &**b)),
        );
        view_labels.extend(inputs.view_labels[i].current().iter().map(|l| &**l));
    }
    onboard.sort_unstable_by_key(|(l, _)| l.header.sensor_index);
    let mut cpms: Vec<(&Cpm, &TruthLabels)> = bufs.cpms.take();
    cpms.extend(
        inputs
            .cpms
            .current()
            .iter()
            .zip(inputs.cpm_labels.current())
            .map(|(c, l)| (&**c, &**l)),
    );
    cpms.sort_unstable_by_key(|(c, _)| c.transmitter_id);
    view_labels.sort_unstable_by_key(|l| (l.header.source_id, l.header.sensor_index));
    (onboard, cpms, view_labels)
}

/// One union of labels per CAV (the view labels grouped by host id) into
/// `bufs.unions`; returns how many. The buffers grow once to one per
/// vehicle of the frame (`vehicles`), the bound of the CAV views, not one
/// per new CAV as CAVs come into range.
fn unions_per_cav(bufs: &mut Buffers, view_labels: &[&TruthLabels], vehicles: usize) -> usize {
    if bufs.unions.len() < vehicles {
        bufs.unions.resize_with(vehicles, bytemuck::zeroed_box);
    }
    let mut n = 0;
    for group in view_labels.chunk_by(|a, b| a.header.source_id == b.header.source_id) {
        if bufs.unions.len() == n {
            bufs.unions.push(bytemuck::zeroed_box());
        }
        union_labels_into(group, &mut bufs.unions[n], &mut bufs.union_ids);
        n += 1;
    }
    n
}
