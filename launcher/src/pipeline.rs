//! One run of one scenario through the stages in one process (docs/model.md §8:
//! "the same stage code also runs in one process over in-memory channels").
//!
//! - sequential: the campaign's [`run_one`] on a plan of one scenario;
//! - threaded: world, sensing, channel, fusion and eval each on a thread,
//!   passing ipc-types messages over crossbeam channels, as the stage
//!   processes do over iceoryx2.
//!
//! Both call the same stage steps (`<stage>::pipeline`) in the same order
//! with the same seeds, so they give the same numbers (tested), and so does
//! the multi-process pipeline.

use std::sync::Arc;

use anyhow::{Context, Result, anyhow};
use crossbeam::channel::bounded;
use ipc_types::{FusedList, GroundTruthFrame, TrackList, TruthLabels};

use channel::pipeline::{ChannelOut, ChannelStage, ViewRef, exact_fixes, fix_of};
use eval::pipeline::{EvalStage, EvalTick, union_labels};
use fusion::pipeline::FusionStage;
use sensing::pipeline::{SensingOut, SensingStage, perceivers_near_ego};
use sensing::{ShardSpec, Visibility};

use crate::campaign::{Plan, RunResult, run_one};
use crate::config::Config;
use crate::scenario::{NoiseLevel, Scenario};
use crate::summary::{Provenance, Summary};

/// Queue depth between two stage threads (ticks in flight).
const DEPTH: usize = 4;

/// The configuration of a one-scenario run: `cfg` with `study.scenarios`
/// and `study.noise` narrowed to `scenario` and `label`.
pub fn single_scenario_config(cfg: &Config, scenario: Scenario, label: NoiseLevel) -> Config {
    let mut c = cfg.clone();
    c.study.scenarios = vec![scenario];
    c.study.noise = vec![label];
    c.study.runs = 1;
    // The stage processes read the radius as a number.
    c.study.perceiver_radius_m = Some(cfg.perceiver_radius_m());
    c
}

/// One run of `scenario` at `label` with run seed `cfg.study.seed`, in one
/// process (`v2xfuse run --in-process`); `threaded` runs each stage on its
/// own thread (`--threads`).
pub fn run_in_process(
    cfg: &Config,
    scenario: Scenario,
    label: NoiseLevel,
    threaded: bool,
) -> Result<Summary> {
    let cfg = single_scenario_config(cfg, scenario, label);
    let plan = Plan::new(&cfg)?;
    let seed = cfg.study.seed;
    let started = std::time::Instant::now();
    let result = if threaded {
        run_threaded(&plan, scenario, label, seed)?
    } else {
        run_one(&plan, 0, seed)?
    };
    let mut s = result.summary(&plan, &cfg);
    s.provenance = Provenance {
        version: env!("CARGO_PKG_VERSION").to_string(),
        jobs: if threaded { 5 } else { 1 },
        elapsed_s: started.elapsed().as_secs_f64(),
        mode: if threaded { "threads" } else { "in-process" }.into(),
        supervision: None,
    };
    Ok(s)
}

type Gt = Arc<GroundTruthFrame>;

/// The stages on five threads over crossbeam channels.
fn run_threaded(
    plan: &Plan,
    scenario: Scenario,
    label: NoiseLevel,
    seed: u64,
) -> Result<RunResult> {
    let cfg = &plan.cfg;
    let level = NoiseLevel::for_scenario(scenario, label);
    let mut world = world::World::new(&cfg.world, seed).context("world")?;
    let first = world.first_recorded_tick();
    let ego_id = world.ego_id();

    let (gt_s_tx, gt_s_rx) = bounded::<Gt>(DEPTH);
    let (gt_c_tx, gt_c_rx) = bounded::<Gt>(DEPTH);
    let (gt_e_tx, gt_e_rx) = bounded::<Gt>(DEPTH);
    let (s_c_tx, s_c_rx) = bounded::<Arc<SensingOut>>(DEPTH);
    let (s_f_tx, s_f_rx) = bounded::<Arc<SensingOut>>(DEPTH);
    let (s_e_tx, s_e_rx) = bounded::<Arc<SensingOut>>(DEPTH);
    let (c_f_tx, c_f_rx) = bounded::<Arc<ChannelOut>>(DEPTH);
    let (c_e_tx, c_e_rx) = bounded::<Arc<ChannelOut>>(DEPTH);
    let (f_e_tx, f_e_rx) = bounded::<Box<FusedList>>(DEPTH);

    let mut sensing = {
        let mut scfg = cfg.sensing.clone();
        scfg.noise = level.into();
        let raw = cfg.channel.cpm.content == channel::config::Content::Raw;
        SensingStage::new(
            &scfg,
            &cfg.fusion,
            raw,
            seed,
            ShardSpec { index: 0, count: 1 },
        )?
    };
    let mut channel_stage = if scenario.uses_v2x() {
        let model = if scenario.packet_loss() {
            plan.lossy.clone()
        } else {
            plan.ideal.clone()
        };
        let gnss = scenario.gnss_error().then_some(&cfg.channel.gnss);
        Some(ChannelStage::new(seed, gnss, model, &cfg.channel.cpm)?)
    } else {
        None
    };
    let mut fusion = FusionStage::new(&cfg.fusion)?;
    let mut eval_stage = EvalStage::new(scenario.uses_v2x());

    std::thread::scope(|s| -> Result<RunResult> {
        // World.
        let world_h = s.spawn(move || {
            while let Some(mut gt) = world.next_frame() {
                gt.header.run = 0;
                let gt: Gt = Arc::from(gt);
                for tx in [&gt_s_tx, &gt_c_tx, &gt_e_tx] {
                    if tx.send(gt.clone()).is_err() {
                        return;
                    }
                }
            }
        });
        // Sensing (with the CAVs' own fusion).
        let sensing_h = s.spawn(move || -> Result<()> {
            for gt in gt_s_rx {
                let perceivers = perceivers_near_ego(&gt, cfg.perceiver_radius_m());
                let vis =
                    Visibility::compute(&cfg.sensing, &gt, &perceivers).context("visibility")?;
                let out = Arc::new(sensing.step(&gt, &vis));
                for tx in [&s_c_tx, &s_f_tx, &s_e_tx] {
                    tx.send(out.clone())
                        .map_err(|_| anyhow!("sensing: consumer gone"))?;
                }
            }
            Ok(())
        });
        // Channel.
        let channel_h = s.spawn(move || -> Result<()> {
            for gt in gt_c_rx {
                let so = s_c_rx
                    .recv()
                    .map_err(|_| anyhow!("channel: sensing gone"))?;
                let out = match &mut channel_stage {
                    Some(ch) => {
                        let views: Vec<ViewRef> = so
                            .cavs
                            .iter()
                            .map(|c| ViewRef {
                                host_id: c.host_id,
                                lists: c.lists.iter().map(|l| &**l).collect(),
                                labels: c.labels.iter().collect(),
                            })
                            .collect();
                        ch.step(&gt, ego_id, &views)
                    }
                    None => ChannelOut {
                        fixes: exact_fixes(&gt),
                        delivered: Vec::new(),
                        links: bytemuck::zeroed_box(),
                    },
                };
                let out = Arc::new(out);
                for tx in [&c_f_tx, &c_e_tx] {
                    tx.send(out.clone())
                        .map_err(|_| anyhow!("channel: consumer gone"))?;
                }
            }
            Ok(())
        });
        // Fusion (the ego's).
        let fusion_h = s.spawn(move || -> Result<()> {
            for so in s_f_rx {
                let co = c_f_rx.recv().map_err(|_| anyhow!("fusion: channel gone"))?;
                let tick = co.fixes.header.tick;
                let t = co.fixes.header.sim_time_s;
                let ego_fix = *fix_of(&co.fixes, ego_id)
                    .ok_or_else(|| anyhow!("tick {tick}: no GNSS fix for the ego {ego_id}"))?;
                let onboard: Vec<&TrackList> = so.ego.iter().map(|o| &*o.list).collect();
                let cpms: Vec<&ipc_types::Cpm> = co.delivered.iter().map(|d| &*d.cpm).collect();
                let mut fused: Box<FusedList> = bytemuck::zeroed_box();
                fusion.step(tick, t, ego_id, &ego_fix, &onboard, &cpms, &mut fused);
                f_e_tx
                    .send(fused)
                    .map_err(|_| anyhow!("fusion: eval gone"))?;
            }
            Ok(())
        });
        // Evaluation, here on the calling thread.
        for gt in gt_e_rx {
            let so = s_e_rx.recv().map_err(|_| anyhow!("eval: sensing gone"))?;
            let co = c_e_rx.recv().map_err(|_| anyhow!("eval: channel gone"))?;
            let fused = f_e_rx.recv().map_err(|_| anyhow!("eval: fusion gone"))?;
            if gt.header.tick < first {
                continue;
            }
            let onboard: Vec<(&TrackList, &TruthLabels)> =
                so.ego.iter().map(|o| (&*o.list, &*o.labels)).collect();
            let cpms: Vec<(&ipc_types::Cpm, &TruthLabels)> =
                co.delivered.iter().map(|d| (&*d.cpm, &*d.labels)).collect();
            let unions: Vec<Box<TruthLabels>> = if eval_stage.v2x.is_some() {
                so.cavs
                    .iter()
                    .map(|c| union_labels(&c.labels.iter().collect::<Vec<_>>()))
                    .collect()
            } else {
                Vec::new()
            };
            let union_refs: Vec<&TruthLabels> = unions.iter().map(|l| &**l).collect();
            eval_stage.step(
                &cfg.eval,
                &EvalTick {
                    gt: &gt,
                    fused: &fused,
                    onboard: &onboard,
                    cpms: &cpms,
                    fixes: &co.fixes,
                    links: scenario.uses_v2x().then_some(&*co.links),
                    cav_view_labels: &union_refs,
                    uses_v2x: scenario.uses_v2x(),
                },
            );
        }
        world_h
            .join()
            .map_err(|_| anyhow!("world thread panicked"))?;
        for (name, h) in [
            ("sensing", sensing_h),
            ("channel", channel_h),
            ("fusion", fusion_h),
        ] {
            h.join().map_err(|_| anyhow!("{name} thread panicked"))??;
        }
        let mut result = RunResult::empty(plan);
        result.runs = 1;
        result.stages[0] = std::mem::take(&mut eval_stage.scenario);
        if let Some(v) = eval_stage.v2x.take() {
            for (k, _) in plan.v2x.iter().enumerate() {
                result.v2x[k] = v.clone();
            }
        }
        Ok(result)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn threaded_equals_sequential_equals_campaign() {
        let mut cfg = Config::default();
        cfg.world.record_s = 3.0;
        cfg.study.seed = 42;
        for (sc, label) in [
            (Scenario::V4, NoiseLevel::High),
            (Scenario::O2, NoiseLevel::Low),
        ] {
            let a = run_in_process(&cfg, sc, label, false).unwrap();
            let b = run_in_process(&cfg, sc, label, true).unwrap();
            assert_eq!(a.results, b.results, "{sc:?}");
            assert_eq!(a.v2x, b.v2x, "{sc:?}");
            assert!(a.results[0].oar.iter().any(|b| b.truth > 0));
        }
    }
}
