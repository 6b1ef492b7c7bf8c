//! The evaluation step as the pipeline runs it (docs/model.md §7-§8): aligns
//! the inputs of the ego's fusion for the localisation error, then feeds the
//! scenario accumulator and, optionally, the V2X statistics.

use ipc_types::{
    Cpm, FusedList, GnssFixes, GroundTruthFrame, LinkReport, MAX_TRACKS, NO_TRUTH, PositionFrame,
    TrackList, TruthLabels,
};

use crate::{
    AlignedTrack, EvalConfig, EvalScratch, ScenarioAccumulator, TickInput, V2xAccumulator,
    V2xScratch,
};

/// Everything the evaluation of one tick looks at.
pub struct EvalTick<'a> {
    /// Ground truth.
    pub gt: &'a GroundTruthFrame,
    /// The ego's fused list.
    pub fused: &'a FusedList,
    /// The ego's onboard lists and their labels.
    pub onboard: &'a [(&'a TrackList, &'a TruthLabels)],
    /// Received CPMs and their labels.
    pub cpms: &'a [(&'a Cpm, &'a TruthLabels)],
    /// GNSS fixes.
    pub fixes: &'a GnssFixes,
    /// Links towards the ego (V2X scenarios).
    pub links: Option<&'a LinkReport>,
    /// Per CAV other than the ego: the truth ids its output contains this
    /// tick (V2X statistics; see [`union_labels`]).
    pub cav_view_labels: &'a [&'a TruthLabels],
    /// Whether the scenario fuses CPMs.
    pub uses_v2x: bool,
}

/// What the eval stage process writes at its end
/// (`<out>/`[`EvalOutput::FILE`]) and the launcher reads back to build
/// `summary.json` with the campaign's code.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct EvalOutput {
    /// The run's scenario.
    pub scenario: v2x_common::scenario::Scenario,
    /// Ticks received (warm-up included).
    pub ticks: u64,
    /// Scenario metrics.
    pub scenario_acc: ScenarioAccumulator,
    /// V2X statistics (V2X scenarios).
    pub v2x_acc: Option<V2xAccumulator>,
}

impl EvalOutput {
    /// The file name in the process's output directory.
    pub const FILE: &'static str = "eval-accumulators.json";

    /// Writes `<dir>/`[`EvalOutput::FILE`] atomically.
    pub fn write(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        use anyhow::Context;
        let p = dir.join(Self::FILE);
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        v2x_common::atomic::write_atomic(&p, &serde_json::to_vec(self)?)
            .with_context(|| format!("writing {}", p.display()))
    }

    /// Reads `<dir>/`[`EvalOutput::FILE`].
    pub fn read(dir: &std::path::Path) -> anyhow::Result<EvalOutput> {
        use anyhow::Context;
        let p = dir.join(Self::FILE);
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
    }
}

/// Metrics of one scenario.
#[derive(Default)]
pub struct EvalStage {
    /// Scenario metrics.
    pub scenario: ScenarioAccumulator,
    /// V2X statistics (only for the stage that owns them).
    pub v2x: Option<V2xAccumulator>,
    aligned: Vec<AlignedTrack>,
    /// The evaluation's per-tick buffers, reused from tick to tick.
    scratch: EvalScratch,
    /// The V2X statistics' per-tick buffers.
    v2x_scratch: V2xScratch,
}

impl EvalStage {
    /// A stage; `with_v2x` also accumulates the V2X statistics.
    pub fn new(with_v2x: bool) -> EvalStage {
        EvalStage {
            v2x: with_v2x.then(V2xAccumulator::default),
            ..Default::default()
        }
    }

    /// Adds one recorded tick.
    pub fn step(&mut self, cfg: &EvalConfig, t: &EvalTick) {
        let Some(ego) = t.gt.vehicles().iter().find(|v| v.is_ego()) else {
            return;
        };
        let ego_id = ego.id;
        let ego_fix = t
            .fixes
            .fixes()
            .iter()
            .find(|f| f.vehicle_id == ego_id)
            .map(|f| [f.x, f.y])
            .unwrap_or([ego.x, ego.y]);
        let relative = t.fused.frame == PositionFrame::EgoRelative as u32;
        // Localisation error before fusion (docs/model.md §7): every input track
        // after alignment (§5.1), self-reports excluded.
        self.aligned.clear();
        let inputs = t
            .onboard
            .iter()
            .map(|(l, _)| l.tracks().len())
            .sum::<usize>()
            + t.cpms.iter().map(|(c, _)| c.objects().len()).sum::<usize>();
        if self.aligned.capacity() < inputs {
            self.aligned.reserve(2 * inputs);
        }
        for (list, labels) in t.onboard {
            let origin = if relative { [0.0, 0.0] } else { ego_fix };
            let ids = labels.labels(); // once per list, not per track
            for (i, tr) in list.tracks().iter().enumerate() {
                let truth_id = ids.get(i).copied().unwrap_or(NO_TRUTH);
                self.aligned.push(AlignedTrack {
                    x: origin[0] + tr.state[0],
                    y: origin[1] + tr.state[1],
                    truth_id,
                });
            }
        }
        for (cpm, labels) in t.cpms {
            let r = cpm.reference_position;
            let origin = if relative {
                [r[0] - ego_fix[0], r[1] - ego_fix[1]]
            } else {
                r
            };
            let ids = labels.labels();
            for (i, tr) in cpm.objects().iter().enumerate() {
                let truth_id = ids.get(i).copied().unwrap_or(NO_TRUTH);
                if truth_id == ego_id {
                    continue;
                }
                self.aligned.push(AlignedTrack {
                    x: origin[0] + tr.state[0],
                    y: origin[1] + tr.state[1],
                    truth_id,
                });
            }
        }
        let tick = TickInput {
            gt: t.gt,
            ego_id,
            fused: t.fused,
            aligned_inputs: &self.aligned,
            uses_v2x: t.uses_v2x,
        };
        self.scenario.add_tick_with(cfg, &tick, &mut self.scratch);
        if let Some(v2x) = &mut self.v2x {
            // `V2xAccumulator::add_tick` on a `V2xTickInput` of these
            // labels and samples, without collecting them.
            let links = t.links.map(|l| l.samples()).unwrap_or_default();
            let counted = v2x.try_add_parts(
                cfg,
                t.gt,
                ego_id,
                t.cav_view_labels.iter().copied(),
                t.cpms.iter().map(|(_, l)| *l),
                links.iter().map(|s| crate::LinkSample {
                    distance_m: s.distance_m,
                    received: s.received == 1,
                }),
                &mut self.v2x_scratch,
            );
            if counted.is_err() {
                v2x.invalid_ticks += 1;
            }
        }
    }
}

/// One label list per CAV: the distinct truth ids of all its lists (so a
/// raw-content CAV counts once per object, like a fused one).
pub fn union_labels(labels: &[&TruthLabels]) -> Box<TruthLabels> {
    let mut out: Box<TruthLabels> = bytemuck::zeroed_box();
    union_labels_into(labels, &mut out, &mut Vec::new());
    out
}

/// [`union_labels`] into caller-owned buffers (reused from tick to tick by
/// the campaign): the same header, count and ids; entries past `count`
/// keep stale data, which no reader looks at.
pub fn union_labels_into(labels: &[&TruthLabels], out: &mut TruthLabels, ids: &mut Vec<u32>) {
    ids.clear();
    // room for this union and a twice larger one: a caller keeping `ids`
    // allocates nothing once warm
    let total: usize = labels.iter().map(|l| l.labels().len()).sum();
    if ids.capacity() < total {
        ids.reserve(2 * total);
    }
    ids.extend(labels.iter().flat_map(|l| l.labels().iter().copied()));
    ids.sort_unstable();
    ids.dedup();
    ids.retain(|&i| i != NO_TRUTH);
    out.header = match labels.first() {
        Some(first) => first.header,
        None => bytemuck::Zeroable::zeroed(),
    };
    let n = ids.len().min(MAX_TRACKS);
    out.truth_ids[..n].copy_from_slice(&ids[..n]);
    out.count = n as u32;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(ids: &[u32], tick: u64) -> Box<TruthLabels> {
        let mut l: Box<TruthLabels> = bytemuck::zeroed_box();
        l.header.tick = tick;
        l.truth_ids[..ids.len()].copy_from_slice(ids);
        l.count = ids.len() as u32;
        l
    }

    /// The union: distinct ids, ascending, `NO_TRUTH` dropped, the first
    /// list's header; a reused (dirty) buffer gives the same as a fresh one.
    #[test]
    fn union_of_lists_and_buffer_reuse() {
        let a = labels(&[7, 3, NO_TRUTH, 9], 4);
        let b = labels(&[3, 12, 7], 5);
        let fresh = union_labels(&[&a, &b]);
        assert_eq!(fresh.labels(), &[3, 7, 9, 12]);
        assert_eq!(fresh.header.tick, 4);
        let mut reused = labels(&[1, 2, 3, 4, 5, 6, 7, 8], 99);
        let mut ids = vec![42; 10];
        union_labels_into(&[&a, &b], &mut reused, &mut ids);
        assert_eq!(reused.labels(), fresh.labels());
        assert_eq!(reused.header, fresh.header);
        union_labels_into(&[], &mut reused, &mut ids);
        assert!(reused.labels().is_empty());
        assert_eq!(reused.header, union_labels(&[]).header);
    }
}
