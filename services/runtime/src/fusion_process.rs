//! The process loop of a fusion stage, shared by `v2xfuse-fusion` and any
//! other fusion binary that speaks ipc-types (the stage-swap test's
//! pass-through): it gathers the ego's inputs of a tick and hands them to a
//! step function that writes the fused list in place in shared memory.
//!
//! Inputs: every shard's `ego_tracks/<i>` and `done/sensing/<i>`,
//! `delivered_cpms`, `gnss`, `done/channel`. A tick is complete when every
//! shard and the channel have published their markers (the data precede
//! them). Onboard lists are sorted by sensor index and CPMs by transmitter
//! id, the order of the campaign. Output: `fused`, then `done/fusion` with
//! the counts `[fused lists]`.

use anyhow::{Result, bail};
use ipc_types::{Cpm, FusedList, GnssFix, GnssFixes, MAX_VEHICLES, SourceKind, Stage, TrackList};
use transport::{Message, now_ns};

use v2x_common::reuse::recycle;

use crate::gather::TickGate;
use crate::inbox::{Inbox, Input, Item};
use crate::stage::{StageRuntime, stamp};
use crate::{StageArgs, topics};

/// The inputs of one tick of the ego's fusion.
#[derive(Debug)]
pub struct FusionInputs<'a> {
    /// Tick.
    pub tick: u64,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// The ego's id.
    pub ego_id: u32,
    /// The ego's GNSS fix.
    pub ego_fix: &'a GnssFix,
    /// Onboard lists, by sensor index.
    pub onboard: &'a [&'a TrackList],
    /// Received CPMs, by transmitter id.
    pub cpms: &'a [&'a Cpm],
}

/// What the loop does with inputs that arrive after their tick was
/// finished (real time: after the deadline; or a lagging producer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LateUse {
    /// Keep them and hand each source's newest one to the next tick that
    /// has no fresh input from that source (the step predicts it to the
    /// tick: fusion `temporal = timestamp`, `late_policy = predict`,
    /// docs/model.md §5.1). Off: dropped (counted).
    pub keep: bool,
    /// Oldest kept input used, in ticks before the tick being fused.
    pub max_age_ticks: u64,
}

/// Late inputs kept per source (CPM transmitter, onboard sensor): the
/// newest message of each, in place (`M` is a received sample, or a box in
/// tests).
#[derive(Debug)]
pub struct LateHold<M> {
    by_source: Vec<(u32, M)>,
}

impl<M> Default for LateHold<M> {
    fn default() -> Self {
        LateHold {
            by_source: Vec::new(),
        }
    }
}

impl<M> LateHold<M>
where
    M: core::ops::Deref,
    M::Target: transport::Message,
{
    /// Room for `n` sources without allocating later.
    pub fn with_capacity(n: usize) -> Self {
        LateHold {
            by_source: Vec::with_capacity(n),
        }
    }

    /// Keeps `msg` of source `key` unless a newer (or equal) tick is held.
    pub fn add(&mut self, key: u32, msg: M) {
        let tick = msg.header().tick;
        match self.by_source.iter_mut().find(|(k, _)| *k == key) {
            Some((_, h)) if h.header().tick >= tick => {}
            Some((_, h)) => *h = msg,
            None => self.by_source.push((key, msg)),
        }
    }

    /// For `tick`: moves into `out` the held messages of the sources not in
    /// `fresh` and at most `max_age` ticks older than `tick`. Every held
    /// message is used at most once; those of sources with a fresh input,
    /// or too old, are discarded. Returns the number moved.
    pub fn take_for(&mut self, tick: u64, fresh: &[u32], max_age: u64, out: &mut Vec<M>) -> usize {
        let before = out.len();
        for (k, m) in self.by_source.drain(..) {
            let t = m.header().tick;
            if !fresh.contains(&k) && t < tick && tick - t <= max_age {
                out.push(m);
            }
        }
        out.len() - before
    }

    /// Number of sources held.
    pub fn len(&self) -> usize {
        self.by_source.len()
    }

    /// Nothing held.
    pub fn is_empty(&self) -> bool {
        self.by_source.is_empty()
    }
}

/// Runs the fusion process loop with `step` until stopped; `late` says
/// what becomes of late inputs. The inputs of a tick are read in place in
/// shared memory and the fused list is written in place into its loan;
/// the steady-state loop allocates nothing.
pub fn run(
    args: StageArgs,
    late: LateUse,
    mut step: impl FnMut(&FusionInputs, &mut FusedList),
) -> Result<()> {
    let mut rt = StageRuntime::start(Stage::Fusion, args)?;
    let t = rt.topics.clone();
    let shards = rt.args.shards;
    let mut lists_in = Inbox::<TrackList>::open_shards(&rt.ep, shards, |i| t.ego_tracks(i))?;
    // Markers: the channel's (topic 0) and every shard's.
    let channel_done = std::iter::once(t.done(Stage::Channel, 0));
    let sensing_done = (0..shards).map(|i| t.done(Stage::Sensing, i));
    let mut gate = TickGate::open(&rt.ep, channel_done.chain(sensing_done))?;
    let mut cpms_in = Inbox::<Cpm>::open(&rt.ep, &t.cpms())?;
    let mut gnss_in = Inbox::<GnssFixes>::open(&rt.ep, &t.gnss())?;
    let mut fused_pub =
        topics::open::<FusedList>(&rt.ep, &t.fused())?.quiet_publisher(Some(Stage::Fusion))?;
    cpms_in.keep_late(late.keep);
    for l in lists_in.iter_mut() {
        l.keep_late(late.keep);
    }
    let cap = MAX_VEHICLES;
    let mut held_cpms = LateHold::<Item<Cpm>>::with_capacity(cap);
    let mut held_lists = LateHold::<Item<TrackList>>::with_capacity(cap);
    let mut used_cpms: Vec<Item<Cpm>> = Vec::with_capacity(cap);
    let mut used_lists: Vec<Item<TrackList>> = Vec::with_capacity(cap);
    let mut fresh: Vec<u32> = Vec::with_capacity(cap);
    let mut onboard_store: Vec<&TrackList> = Vec::with_capacity(cap);
    let mut cpm_store: Vec<&Cpm> = Vec::with_capacity(cap);
    rt.ready()?;

    while gate.wait(&mut rt, gate.marked_scheduled_ns(), |next| {
        cpms_in.drain(next)?;
        gnss_in.drain(next)?;
        lists_in
            .iter_mut()
            .try_for_each(|l| l.drain(next).map(drop))
    })? {
        // The oldest tick any marker announces.
        while let Some(tick) = gate.first_marked() {
            let Some(adm) = gate.admit(&rt, tick, gate.marked_scheduled_ns()) else {
                break;
            };
            // The channel's marker, else the first shard's.
            let Some((reference, ego_id)) = gate.markers().next().map(|d| (d.header, d.ego_id))
            else {
                break;
            };
            let (all, completed) = (adm.complete, adm.completed_ns);
            let fix = gnss_in
                .take(tick)
                .first()
                .and_then(|g| g.fixes().iter().find(|f| f.vehicle_id == ego_id).copied());
            for l in lists_in.iter_mut() {
                l.take(tick);
            }
            cpms_in.take(tick);
            used_cpms.clear();
            used_lists.clear();
            if late.keep {
                // Late inputs (taken after `take`, which moves the older
                // pending ones there): each source's newest, where this
                // tick has nothing fresh from it.
                for i in cpms_in.take_late() {
                    held_cpms.add(i.transmitter_id, i);
                }
                for l in lists_in.iter_mut() {
                    for i in l.take_late() {
                        held_lists.add(i.header.sensor_index, i);
                    }
                }
                fresh.clear();
                fresh.extend(cpms_in.current().iter().map(|c| c.transmitter_id));
                held_cpms.take_for(tick, &fresh, late.max_age_ticks, &mut used_cpms);
                fresh.clear();
                for l in &lists_in {
                    fresh.extend(l.current().iter().map(|l| l.header.sensor_index));
                }
                held_lists.take_for(tick, &fresh, late.max_age_ticks, &mut used_lists);
                rt.stats.late_used += (used_cpms.len() + used_lists.len()) as u64;
            }
            let Some(fix) = fix else {
                if all {
                    bail!("tick {tick}: no GNSS fix for the ego {ego_id}");
                }
                // Real time, inputs missing at the deadline: no output.
                rt.stats.incomplete_ticks += 1;
                continue;
            };
            let mut onboard: Vec<&TrackList> = recycle(std::mem::take(&mut onboard_store));
            for l in &lists_in {
                onboard.extend(l.current().iter().map(|i| &**i));
            }
            onboard.extend(used_lists.iter().map(|i| &**i));
            // Sensor indices and transmitter ids are unique within a tick:
            // an unstable sort (no allocation) gives the campaign's order.
            onboard.sort_unstable_by_key(|l| l.header.sensor_index);
            let mut cpms: Vec<&Cpm> = recycle(std::mem::take(&mut cpm_store));
            cpms.extend(cpms_in.current().iter().map(|i| &**i));
            cpms.extend(used_cpms.iter().map(|i| &**i));
            cpms.sort_unstable_by_key(|c| c.transmitter_id);
            let inputs = FusionInputs {
                tick,
                sim_time_s: reference.sim_time_s,
                ego_id,
                ego_fix: &fix,
                onboard: &onboard,
                cpms: &cpms,
            };
            let mut times = (0, 0);
            fused_pub.publish_with(|m| {
                let start = now_ns();
                step(&inputs, m);
                let end = now_ns();
                stamp(
                    &mut m.header,
                    &reference,
                    Stage::Fusion,
                    completed,
                    start,
                    end,
                );
                times = (start, end);
            })?;
            onboard_store = recycle(onboard);
            cpm_store = recycle(cpms);
            cpms_in.release();
            for l in lists_in.iter_mut() {
                l.release();
            }
            rt.finish_tick(
                tick,
                &reference,
                SourceKind::Fusion,
                ego_id,
                !all,
                completed,
                times.0,
                times.1,
                &[1],
            )?;
        }
    }
    rt.stats.late_inputs =
        cpms_in.late + gnss_in.late + lists_in.iter().map(|i| i.late).sum::<u64>();
    let mut inputs: Vec<&dyn Input> = vec![&cpms_in, &gnss_in];
    inputs.extend(gate.inputs());
    inputs.extend(lists_in.iter().map(|i| i as &dyn Input));
    rt.write_reports(&inputs)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::FrameHeader;

    fn list(sensor: u32, tick: u64) -> Box<TrackList> {
        let mut l = bytemuck::zeroed_box::<TrackList>();
        l.header = FrameHeader::new(SourceKind::OnboardSensor, 1, tick, tick as f64 * 0.1);
        l.header.sensor_index = sensor;
        l
    }

    #[test]
    fn late_hold_keeps_the_newest_and_uses_each_once() {
        let mut h = LateHold::<Box<TrackList>>::default();
        h.add(3, list(3, 7));
        h.add(3, list(3, 5)); // older: ignored
        h.add(4, list(4, 6));
        h.add(5, list(5, 2)); // too old for tick 8 with max age 5
        assert_eq!(h.len(), 3);
        // Sensor 4 has a fresh list at tick 8: its held one is discarded.
        let mut used = Vec::new();
        h.take_for(8, &[4], 5, &mut used);
        let got: Vec<(u32, u64)> = used
            .iter()
            .map(|l| (l.header.sensor_index, l.header.tick))
            .collect();
        assert_eq!(got, vec![(3, 7)]);
        assert!(h.is_empty(), "every held message is used at most once");
        // Nothing newer than the tick itself is taken as late.
        h.add(6, list(6, 9));
        let mut none = Vec::new();
        assert_eq!(h.take_for(9, &[], 5, &mut none), 0);
    }
}
