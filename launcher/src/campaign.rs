//! One run of the study: one mobility, one ego, one CAV set, every requested
//! scenario on it with common random numbers (docs/model.md §6).
//!
//! Sharing: the visibility of a tick is computed once; sensing (with the
//! CAVs' own fusion) once per noise level; then each scenario runs its own
//! channel (ideal or lossy, exact or noisy GNSS), the ego's fusion and the
//! evaluation. Scenarios that agree on a noise source draw the same numbers
//! because every draw is keyed by (run seed, stream, entity, tick)
//! (`v2x_common::rng`), not by the order of computation. O1 and V1 have no
//! sensing noise: they are computed once and reported under every noise
//! label.

use std::sync::Arc;

use anyhow::{Context, Result, bail};
use ipc_types::{FusedList, GroundTruthFrame, TrackList, TruthLabels};

use channel::ChannelModel;
use sensing::noise::TickDraws;
use sensing::{ShardSpec, Visibility, VisibilityEngine};

use crate::config::{Config, PerceiverSelection};
use crate::scenario::{NoiseLevel, Scenario};
use crate::summary::{
    ClustersBin, Gospa, OarBin, PdrBin, Percentiles, SUMMARY_SCHEMA, ScenarioResult, Summary,
    V2xResult,
};
use channel::pipeline::{CavViews, ChannelStage, exact_fixes_into, fix_of};
use eval::pipeline::{EvalStage, EvalTick, union_labels_into};
use fusion::pipeline::FusionStage;
use sensing::pipeline::{Report, SensingOut, SensingStage, perceivers_near_ego};

/// One computed (scenario, sensing noise) pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Combo {
    /// The scenario.
    pub scenario: Scenario,
    /// Its sensing noise (`None` for O1 and V1).
    pub level: NoiseLevel,
}

/// Everything a run needs that does not change between runs.
pub struct Plan {
    /// The effective configuration.
    pub cfg: Config,
    /// Computed combos.
    pub combos: Vec<Combo>,
    /// Reported rows: (scenario, noise label, combo index).
    pub reports: Vec<(Scenario, NoiseLevel, usize)>,
    /// Sensing noise levels needed.
    pub levels: Vec<NoiseLevel>,
    /// V2X statistics: (noise label, combo index that accumulates them).
    pub v2x: Vec<(NoiseLevel, usize)>,
    /// The configured (lossy) link, built once (the C-V2X table is computed
    /// at start-up, CV2X.md §6).
    pub lossy: Arc<dyn ChannelModel>,
    /// The ideal link.
    pub ideal: Arc<dyn ChannelModel>,
}

impl Plan {
    /// Parses the study section and builds the channel models.
    pub fn new(cfg: &Config) -> Result<Plan> {
        let scenarios = cfg.study.scenarios()?;
        let labels = cfg.study.noise_levels()?;
        let mut combos: Vec<Combo> = Vec::new();
        let mut reports = Vec::new();
        for &sc in &scenarios {
            for &label in &labels {
                let combo = Combo {
                    scenario: sc,
                    level: NoiseLevel::for_scenario(sc, label),
                };
                let idx = match combos.iter().position(|c| *c == combo) {
                    Some(i) => i,
                    None => {
                        combos.push(combo);
                        combos.len() - 1
                    }
                };
                reports.push((sc, label, idx));
            }
        }
        let mut levels: Vec<NoiseLevel> = combos.iter().map(|c| c.level).collect();
        levels.sort();
        levels.dedup();
        // V2X statistics per label from the most realistic V2X scenario
        // requested (V4, else V3, else V2, else V1).
        let mut v2x = Vec::new();
        for &label in &labels {
            for sc in [Scenario::V4, Scenario::V3, Scenario::V2, Scenario::V1] {
                let want = Combo {
                    scenario: sc,
                    level: NoiseLevel::for_scenario(sc, label),
                };
                if let Some(i) = combos.iter().position(|c| *c == want) {
                    v2x.push((label, i));
                    break;
                }
            }
        }
        let link = &cfg.channel.link;
        let beta = match link.beta {
            Some(b) => b,
            None => {
                let density = cfg.world.density_veh_per_km / 1000.0;
                match link.beta_source {
                    channel::config::BetaSource::Density => density,
                    channel::config::BetaSource::Transmitters => density * cfg.world.cav_fraction,
                }
            }
        };
        let lossy: Arc<dyn ChannelModel> =
            Arc::from(channel::channel_from_config(link, beta).context("building the link model")?);
        let mut ideal_cfg = link.clone();
        ideal_cfg.model = channel::config::LinkKind::Ideal;
        let ideal: Arc<dyn ChannelModel> = Arc::from(
            channel::channel_from_config(&ideal_cfg, beta).context("building the ideal link")?,
        );
        if combos.is_empty() {
            bail!("nothing to compute: no scenario x noise combination");
        }
        Ok(Plan {
            cfg: cfg.clone(),
            combos,
            reports,
            levels,
            v2x,
            lossy,
            ideal,
        })
    }
}

/// The accumulators of one run (or of many merged).
#[derive(Clone)]
pub struct RunResult {
    /// Runs merged into this result.
    pub runs: u64,
    /// Per combo.
    pub stages: Vec<eval::ScenarioAccumulator>,
    /// Per entry of [`Plan::v2x`].
    pub v2x: Vec<eval::V2xAccumulator>,
}

impl RunResult {
    /// No runs yet.
    pub fn empty(plan: &Plan) -> RunResult {
        RunResult {
            runs: 0,
            stages: vec![eval::ScenarioAccumulator::default(); plan.combos.len()],
            v2x: vec![eval::V2xAccumulator::default(); plan.v2x.len()],
        }
    }

    /// Adds `other` (runs are merged in run order by the caller).
    pub fn merge(&mut self, other: &RunResult) {
        self.runs += other.runs;
        for (a, b) in self.stages.iter_mut().zip(&other.stages) {
            a.merge(b);
        }
        for (a, b) in self.v2x.iter_mut().zip(&other.v2x) {
            a.merge(b);
        }
    }

    /// The summary of the merged runs.
    pub fn summary(&self, plan: &Plan, cfg: &Config) -> Summary {
        let ecfg = &cfg.eval;
        let finished: Vec<eval::ScenarioMetrics> =
            self.stages.iter().map(|a| a.finish(ecfg)).collect();
        let results = plan
            .reports
            .iter()
            .map(|&(sc, label, idx)| scenario_result(sc, label, &finished[idx]))
            .collect();
        let v2x = plan
            .v2x
            .iter()
            .zip(&self.v2x)
            .map(|(&(label, _), acc)| {
                let m = acc.finish(ecfg);
                V2xResult {
                    noise: label.name().to_string(),
                    cavs_per_object: m.cavs_per_object,
                    cpms_per_object: m.cpms_per_object,
                    pdr: m
                        .pdr
                        .iter()
                        .map(|b| PdrBin {
                            bin_m: b.bin_m,
                            pdr: b.pdr,
                        })
                        .collect(),
                }
            })
            .collect();
        Summary {
            schema: SUMMARY_SCHEMA,
            runs: self.runs,
            seed: cfg.study.seed,
            config: cfg.to_json(),
            results,
            v2x,
            provenance: Default::default(),
        }
    }
}

fn scenario_result(sc: Scenario, label: NoiseLevel, m: &eval::ScenarioMetrics) -> ScenarioResult {
    ScenarioResult {
        scenario: sc.id().to_string(),
        noise: label.name().to_string(),
        oar: m
            .oar
            .iter()
            .map(|b| OarBin {
                bin_m: b.bin_m,
                oar: b.oar,
                oar_unconstrained: b.oar_unconstrained,
                matched: b.matched,
                truth: b.truth,
            })
            .collect(),
        loc_error_m: Percentiles {
            p5: m.loc_error_m.p5,
            p25: m.loc_error_m.p25,
            p50: m.loc_error_m.p50,
            p75: m.loc_error_m.p75,
            p95: m.loc_error_m.p95,
        },
        clusters_per_bin: m.clusters_per_bin,
        clusters_by_bin: m
            .clusters
            .iter()
            .map(|c| ClustersBin {
                bin_m: c.bin_m,
                clusters: c.clusters_per_tick,
            })
            .collect(),
        ghosts_per_tick: m.ghosts_per_tick,
        misses_per_tick: m.misses_per_tick,
        gospa: Gospa {
            total: m.gospa.total,
            localisation: m.gospa.localisation,
            missed: m.gospa.missed,
            false_: m.gospa.false_,
        },
        anees: m.anees,
    }
}

/// Runs one run with seed `seed` (run number `run`) and returns its
/// accumulators: the run's frames first (to choose the perceivers), then
/// tick by tick the visibility and noise draws shared by the levels, each
/// level's sensing, and per combo its channel, the ego's fusion and the
/// evaluation.
pub fn run_one(plan: &Plan, run: u64, seed: u64) -> Result<RunResult> {
    let cfg = &plan.cfg;
    let mut world = world::World::new(&cfg.world, seed).context("world")?;
    let ego_id = world.ego_id();
    let first = world.first_recorded_tick();
    let mut sensing = sensing_stages(plan, seed)?;
    let mut channels = channel_stages(plan, seed)?;
    let like_of = draw_sources(&channels);
    let memoryless_channels = channels.iter().flatten().all(|c| c.is_memoryless());
    let ego_only = ego_only_levels(plan, &sensing);
    let all_v2x = !ego_only.iter().any(|&e| e);
    let noisy_levels = plan
        .levels
        .iter()
        .filter(|&&l| l != NoiseLevel::None)
        .count();
    let mut ego = EgoSide::new(plan)?;
    let mut draws = TickDraws::new();
    let mut exact: Box<ipc_types::GnssFixes> = bytemuck::zeroed_box();
    // The visibility of each frame, its buffers kept (the same result as
    // `Visibility::compute`).
    let mut engine = VisibilityEngine::new(&cfg.sensing).context("visibility")?;
    let mut vis = Visibility::default();
    // Per level: the CAV views as the channel takes them, the allocations
    // kept from tick to tick.
    let mut kept_views: Vec<CavViews<'static>> = Vec::new();

    // The run's frames, computed ahead so that the CAVs whose reports can
    // reach a metric are known before the first tick.
    let frames: Vec<Box<GroundTruthFrame>> = std::iter::from_fn(|| world.next_frame()).collect();
    let select = Perceivers::new(cfg.perceiver_selection(), &frames, ego_id, first);
    for mut gt in frames {
        gt.header.run = run;
        let tick = gt.header.tick;
        engine
            .compute_into(&gt, &select.at(&gt), &mut vis)
            .context("visibility")?;
        let vis = &vis;
        let ego_vis = (!all_v2x).then(|| Visibility {
            tick: vis.tick,
            perceivers: vis.perceiver(ego_id).cloned().into_iter().collect(),
        });
        let vis_of = |k: usize| match &ego_vis {
            Some(e) if ego_only[k] => e,
            _ => vis,
        };
        let warm_up = tick < first;
        // One set of noise draws for every noisy level (common random
        // numbers, docs/model.md §6); `none` draws nothing.
        let shared = (noisy_levels > 1).then(|| {
            draws.fill(seed, vis);
            &draws
        });
        if warm_up && memoryless_channels {
            // Warm-up (docs/model.md §1): only the filters' state carries over;
            // fusion is memoryless (§5) and so are these channels, so
            // nothing else of this tick can reach a recorded tick.
            for (k, (_, s)) in sensing.iter_mut().enumerate() {
                s.advance(&gt, vis_of(k), shared);
            }
            continue;
        }
        // With memoryless channels, a CAV beyond the reach at this tick
        // only advances its filters: its reports cannot reach a metric now
        // and nothing of this tick's output carries over.
        // Such a CAV's own fusion takes only its tracks that can reach the
        // ego's CPM window (`Config::cav_fusion_window_m`).
        let reporting = memoryless_channels.then(|| select.reporting(&gt)).flatten();
        let own_window = cfg.cav_fusion_window_m();
        let reports = |id: u32| {
            let Some(r) = &reporting else {
                return Report::All;
            };
            match (r.binary_search_by_key(&id, |&(v, _)| v), own_window) {
                (Err(_), _) => Report::Skip,
                (Ok(_), None) => Report::All,
                (Ok(k), Some(radius_m)) => Report::Within {
                    centre: r[k].1,
                    radius_m,
                },
            }
        };
        let outs: Vec<(NoiseLevel, &SensingOut)> = sensing
            .iter_mut()
            .enumerate()
            .map(|(k, (l, s))| (*l, s.step_ref_reporting(&gt, vis_of(k), shared, reports)))
            .collect();
        exact_fixes_into(&gt, &mut exact);
        let views = cav_views(&outs, std::mem::take(&mut kept_views));
        for (i, c) in plan.combos.iter().enumerate() {
            let Some(li) = outs.iter().position(|(l, _)| *l == c.level) else {
                continue;
            };
            let (earlier, rest) = channels.split_at_mut(i);
            let like = like_of[i].and_then(|j| earlier[j].as_ref());
            let ch = rest[0].as_mut().map(|ch| match like {
                Some(l) => ch.step_views_like(&gt, ego_id, &views[li], l),
                None => ch.step_views(&gt, ego_id, &views[li]),
            });
            let fixes = ch.map(|o| &*o.fixes).unwrap_or(&*exact);
            let Some(ego_fix) = fix_of(fixes, ego_id).copied() else {
                bail!("run {run} tick {tick}: no GNSS fix for the ego {ego_id}");
            };
            if warm_up {
                // the channel ran for its state; fusion is memoryless
                continue;
            }
            let tick = ComboTick {
                run,
                gt: &gt,
                ego_id,
                ego_fix,
                sensing: outs[li].1,
                channel: ch,
                fixes,
                views: &views[li],
            };
            ego.step(plan, i, &tick)?;
        }
        kept_views = views.into_iter().map(CavViews::recycle).collect();
    }
    Ok(ego.finish(plan))
}

/// One sensing stage per noise level of the plan.
fn sensing_stages(plan: &Plan, seed: u64) -> Result<Vec<(NoiseLevel, SensingStage)>> {
    let cfg = &plan.cfg;
    let raw = cfg.channel.cpm.content == channel::config::Content::Raw;
    let mut sensing = Vec::new();
    for &level in &plan.levels {
        let mut scfg = cfg.sensing.clone();
        scfg.noise = level.into();
        let mut stage = SensingStage::new(
            &scfg,
            &cfg.fusion,
            raw,
            seed,
            ShardSpec { index: 0, count: 1 },
        )?;
        // buffers as many as used (not one per CAV of the fleet)
        stage.set_fleet_pool(false);
        sensing.push((level, stage));
    }
    Ok(sensing)
}

/// One channel per combo that uses V2X (`None` for the others).
fn channel_stages(plan: &Plan, seed: u64) -> Result<Vec<Option<ChannelStage>>> {
    let cfg = &plan.cfg;
    let mut channels = Vec::new();
    for c in &plan.combos {
        channels.push(if c.scenario.uses_v2x() {
            let model = if c.scenario.packet_loss() {
                plan.lossy.clone()
            } else {
                plan.ideal.clone()
            };
            let gnss = c.scenario.gnss_error().then_some(&cfg.channel.gnss);
            let mut ch = ChannelStage::new(seed, gnss, model, &cfg.channel.cpm)?;
            // buffers as many as used (not one per CAV of the fleet)
            ch.set_fleet_pool(false);
            Some(ch)
        } else {
            None
        });
    }
    Ok(channels)
}

/// A combo whose channel draws what an earlier combo's draws (the same
/// scenario at another noise level: same link model and GNSS, docs/model.md
/// §6 common random numbers) takes that tick's fixes and link fates from
/// it instead of drawing them again (same numbers): its index, per combo.
fn draw_sources(channels: &[Option<ChannelStage>]) -> Vec<Option<usize>> {
    (0..channels.len())
        .map(|i| {
            let c = channels[i].as_ref()?;
            (0..i).find(|&j| channels[j].as_ref().is_some_and(|d| c.shares_draws_with(d)))
        })
        .collect()
}

/// Per sensing level: true if none of its combos uses V2X, so it needs no
/// CAV (only the ego's own sensors reach its metrics: onboard-only
/// scenarios, docs/model.md §6).
fn ego_only_levels(plan: &Plan, sensing: &[(NoiseLevel, SensingStage)]) -> Vec<bool> {
    sensing
        .iter()
        .map(|(l, _)| {
            !plan
                .combos
                .iter()
                .any(|c| c.level == *l && c.scenario.uses_v2x())
        })
        .collect()
}

/// Per level: the CAV views as the channel takes them, in `kept`'s
/// allocations.
fn cav_views<'a>(
    outs: &[(NoiseLevel, &'a SensingOut)],
    mut kept: Vec<CavViews<'static>>,
) -> Vec<CavViews<'a>> {
    kept.resize_with(outs.len(), CavViews::default);
    let mut views: Vec<CavViews> = kept.into_iter().map(CavViews::recycle).collect();
    for ((_, s), v) in outs.iter().zip(views.iter_mut()) {
        for c in &s.cavs {
            v.push(c.host_id, c.lists.iter().map(|l| &**l), c.labels.iter());
        }
    }
    views
}

/// What one combo's fusion and evaluation take at one recorded tick.
struct ComboTick<'a> {
    run: u64,
    gt: &'a GroundTruthFrame,
    ego_id: u32,
    ego_fix: ipc_types::GnssFix,
    /// The combo's sensing level's output.
    sensing: &'a SensingOut,
    /// The combo's channel output (`None` without V2X).
    channel: Option<&'a channel::pipeline::ChannelOut>,
    /// The fixes in use (the channel's, else the exact ones).
    fixes: &'a ipc_types::GnssFixes,
    /// The CAV views of the combo's level.
    views: &'a CavViews<'a>,
}

/// The ego's side of a run: one fusion stage (memoryless, reused by every
/// combo), one evaluation per combo, and their buffers.
struct EgoSide {
    fusion: FusionStage,
    fused: Box<FusedList>,
    evals: Vec<EvalStage>,
    /// Per CAV view: the union of its lists' labels (each a fixed-size
    /// message of tens of KiB, boxed so that growing the vector moves
    /// pointers, not messages).
    #[allow(clippy::vec_box)]
    unions: Vec<Box<TruthLabels>>,
    union_ids: Vec<u32>,
}

impl EgoSide {
    fn new(plan: &Plan) -> Result<EgoSide> {
        let mut fusion = FusionStage::new(&plan.cfg.fusion)?;
        fusion.set_cpm_window(plan.cfg.cpm_window_m());
        Ok(EgoSide {
            fusion,
            fused: bytemuck::zeroed_box(),
            evals: (0..plan.combos.len())
                .map(|i| EvalStage::new(plan.v2x.iter().any(|&(_, k)| k == i)))
                .collect(),
            unions: Vec::new(),
            union_ids: Vec::new(),
        })
    }

    /// Combo `i` at one recorded tick: the ego's fusion of its onboard
    /// lists and the CPMs it received, the capacity check, the evaluation.
    fn step(&mut self, plan: &Plan, i: usize, t: &ComboTick) -> Result<()> {
        let cfg = &plan.cfg;
        let c = &plan.combos[i];
        let (tick, time) = (t.gt.header.tick, t.gt.header.sim_time_s);
        let ego_id = t.ego_id;
        let onboard: Vec<&TrackList> = t.sensing.ego.iter().map(|o| &*o.list).collect();
        let cpms: Vec<&ipc_types::Cpm> = t
            .channel
            .map(|o| o.delivered.iter().map(|d| &*d.cpm).collect())
            .unwrap_or_default();
        self.fusion.step(
            tick,
            time,
            ego_id,
            &t.ego_fix,
            &onboard,
            &cpms,
            &mut self.fused,
        );
        check_capacity(cfg, c, t.run, tick, &onboard, &cpms, &self.fused)?;
        let onboard_l: Vec<(&TrackList, &TruthLabels)> = t
            .sensing
            .ego
            .iter()
            .map(|o| (&*o.list, &*o.labels))
            .collect();
        let cpms_l: Vec<(&ipc_types::Cpm, &TruthLabels)> = t
            .channel
            .map(|o| o.delivered.iter().map(|d| (&*d.cpm, &*d.labels)).collect())
            .unwrap_or_default();
        let n_unions = if self.evals[i].v2x.is_some() {
            t.views.len()
        } else {
            0
        };
        while self.unions.len() < n_unions {
            self.unions.push(bytemuck::zeroed_box());
        }
        for (k, u) in self.unions.iter_mut().enumerate().take(n_unions) {
            union_labels_into(t.views.get(k).2, u, &mut self.union_ids);
        }
        let union_refs: Vec<&TruthLabels> = self.unions[..n_unions].iter().map(|l| &**l).collect();
        self.evals[i].step(
            &cfg.eval,
            &EvalTick {
                gt: t.gt,
                fused: &self.fused,
                onboard: &onboard_l,
                cpms: &cpms_l,
                fixes: t.fixes,
                links: t.channel.map(|o| &*o.links),
                cav_view_labels: &union_refs,
                uses_v2x: c.scenario.uses_v2x(),
            },
        );
        Ok(())
    }

    /// The run's accumulators.
    fn finish(mut self, plan: &Plan) -> RunResult {
        let mut result = RunResult::empty(plan);
        result.runs = 1;
        for (k, &(_, c)) in plan.v2x.iter().enumerate() {
            if let Some(v) = &self.evals[c].v2x {
                result.v2x[k] = v.clone();
            }
        }
        for (i, e) in self.evals.iter_mut().enumerate() {
            result.stages[i] = std::mem::take(&mut e.scenario);
        }
        result
    }
}

/// The CAVs a run simulates ([`PerceiverSelection`]).
enum Perceivers {
    /// At each tick, those within the radius (0: every CAV).
    Radius(f64),
    /// For the whole run, these ids (sorted, the ego among them), chosen
    /// with this reach.
    Fixed(Vec<u32>, f64),
}

impl Perceivers {
    /// The selection of one run from its frames: with a reach, the ego
    /// and every CAV that comes within it of the ego at a recorded tick
    /// (tick >= `first`). Such a CAV is simulated from the first sensed
    /// tick, so its trackers hold the same history as with every CAV
    /// simulated; any other CAV's reports stay farther from the evaluated
    /// region than a gate or a match reaches (`Config::perceiver_reach_m`).
    fn new(
        sel: PerceiverSelection,
        frames: &[Box<GroundTruthFrame>],
        ego: u32,
        first: u64,
    ) -> Self {
        let reach = match sel {
            PerceiverSelection::Radius(r) => return Perceivers::Radius(r),
            PerceiverSelection::Reach(r) => r,
        };
        let mut ids = vec![ego];
        for gt in frames.iter().filter(|gt| gt.header.tick >= first) {
            let Some(e) = gt.vehicles().iter().find(|v| v.id == ego) else {
                continue;
            };
            ids.extend(
                gt.vehicles()
                    .iter()
                    .filter(|v| v.is_cav() && (v.x - e.x).hypot(v.y - e.y) <= reach)
                    .map(|v| v.id),
            );
        }
        ids.sort_unstable();
        ids.dedup();
        Perceivers::Fixed(ids, reach)
    }

    /// With a reach, the perceivers of one frame within it of the ego (the
    /// others' reports cannot reach a metric at this tick), sorted by id,
    /// each with the ego's true position relative to it (m); `None` (all
    /// report) with a radius.
    fn reporting(&self, gt: &GroundTruthFrame) -> Option<Vec<(u32, [f64; 2])>> {
        let Perceivers::Fixed(ids, reach) = self else {
            return None;
        };
        let e = gt.vehicles().iter().find(|v| v.is_ego())?;
        let mut near: Vec<(u32, [f64; 2])> = gt
            .vehicles()
            .iter()
            .filter(|v| (v.x - e.x).hypot(v.y - e.y) <= *reach)
            .filter(|v| ids.binary_search(&v.id).is_ok())
            .map(|v| (v.id, [e.x - v.x, e.y - v.y]))
            .collect();
        near.sort_unstable_by_key(|&(id, _)| id);
        Some(near)
    }

    /// The perceivers of one frame, sorted by id.
    fn at(&self, gt: &GroundTruthFrame) -> Vec<u32> {
        match self {
            Perceivers::Radius(r) => perceivers_near_ego(gt, *r),
            Perceivers::Fixed(ids, _) => {
                let mut all = perceivers_near_ego(gt, 0.0);
                all.retain(|id| ids.binary_search(id).is_ok());
                all
            }
        }
    }
}

/// Fails the run when a message of the tick dropped content for lack of
/// room (the fixed capacities of `ipc_types`), instead of evaluating a
/// silently truncated list: the ego's fused list (`MAX_CLUSTERS` objects,
/// `MAX_MEMBERS` member tracks), its onboard track lists (`MAX_TRACKS`)
/// and, unless `channel.cpm.max_objects` caps them on purpose, the CPMs it
/// receives. The error names the keys that set the load.
fn check_capacity(
    cfg: &Config,
    c: &Combo,
    run: u64,
    tick: u64,
    onboard: &[&TrackList],
    cpms: &[&ipc_types::Cpm],
    fused: &FusedList,
) -> Result<()> {
    let at = || {
        format!(
            "run {run} tick {tick}, {} at noise {}",
            c.scenario.id(),
            c.level.name()
        )
    };
    let load = "world.density_veh_per_km, study.perceiver_radius_m, sensing.range_m";
    if fused.overflow > 0 {
        bail!(
            "{}: the ego's fused list needs more than ipc_types::MAX_CLUSTERS = {} objects \
             or MAX_MEMBERS = {} member tracks ({} objects dropped); lower the load ({load})",
            at(),
            ipc_types::MAX_CLUSTERS,
            ipc_types::MAX_MEMBERS,
            fused.overflow
        );
    }
    if let Some(l) = onboard.iter().find(|l| l.overflow > 0) {
        bail!(
            "{}: an onboard track list of the ego needs more than ipc_types::MAX_TRACKS = {} \
             tracks ({} dropped); lower the load ({load})",
            at(),
            ipc_types::MAX_TRACKS,
            l.overflow
        );
    }
    if cfg.channel.cpm.max_objects >= ipc_types::MAX_TRACKS
        && let Some(m) = cpms.iter().find(|m| m.overflow > 0)
    {
        bail!(
            "{}: a CPM needs more than ipc_types::MAX_TRACKS = {} objects ({} dropped); \
             lower the load ({load}) or cap channel.cpm.max_objects",
            at(),
            ipc_types::MAX_TRACKS,
            m.overflow
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame of tick `tick` with vehicles `(id, flags, x)` on one lane.
    fn frame(tick: u64, vehicles: &[(u32, u32, f64)]) -> Box<GroundTruthFrame> {
        let mut f: Box<GroundTruthFrame> = bytemuck::zeroed_box();
        f.header.tick = tick;
        f.count = vehicles.len() as u32;
        for (slot, &(id, flags, x)) in f.vehicles.iter_mut().zip(vehicles) {
            slot.id = id;
            slot.flags = flags;
            slot.x = x;
        }
        f
    }

    /// The reach selection keeps, for every tick, the ego and each CAV
    /// that is within the reach of the ego at some recorded tick, even
    /// at ticks where it is farther; a CAV near only during the warm-up,
    /// a CAV never near and a plain vehicle are left out.
    #[test]
    fn reach_selection_keeps_every_cav_that_comes_near_at_a_recorded_tick() {
        use ipc_types::{FLAG_CAV, FLAG_EGO};
        let (ego, cav) = (FLAG_EGO | FLAG_CAV, FLAG_CAV);
        // ids: 1 ego at 0; 2 approaches (near only at the last tick);
        // 3 near only during the warm-up (tick 0); 4 never near; 5 near but
        // not a CAV.
        let frames = vec![
            frame(
                0,
                &[
                    (1, ego, 0.0),
                    (2, cav, 900.0),
                    (3, cav, 50.0),
                    (4, cav, 2000.0),
                    (5, 0, 10.0),
                ],
            ),
            frame(
                1,
                &[
                    (1, ego, 0.0),
                    (2, cav, 800.0),
                    (3, cav, 600.0),
                    (4, cav, 2000.0),
                    (5, 0, 10.0),
                ],
            ),
            frame(
                2,
                &[
                    (1, ego, 0.0),
                    (2, cav, 90.0),
                    (3, cav, 700.0),
                    (4, cav, 1999.0),
                    (5, 0, 10.0),
                ],
            ),
        ];
        let sel = Perceivers::new(PerceiverSelection::Reach(100.0), &frames, 1, 1);
        for f in &frames {
            assert_eq!(sel.at(f), vec![1, 2], "tick {}", f.header.tick);
        }
        // A per-tick radius follows each tick instead.
        let r = Perceivers::new(PerceiverSelection::Radius(100.0), &frames, 1, 1);
        assert_eq!(r.at(&frames[0]), vec![1, 3]);
        assert_eq!(r.at(&frames[2]), vec![1, 2]);
        let every = Perceivers::new(PerceiverSelection::Radius(0.0), &frames, 1, 1);
        assert_eq!(every.at(&frames[1]), vec![1, 2, 3, 4]);
    }

    /// Onboard-only levels sense only the ego (exact): O1/O2 computed in a
    /// study of only onboard scenarios equal the same combos in the full
    /// study, accumulator for accumulator.
    #[test]
    fn onboard_only_study_equals_its_rows_of_the_full_study() {
        let mut cfg = Config::default();
        cfg.world.record_s = 1.0;
        let full = Plan::new(&cfg).unwrap();
        cfg.study.scenarios = vec![Scenario::O1, Scenario::O2];
        let onboard = Plan::new(&cfg).unwrap();
        let a = run_one(&full, 0, 11).unwrap();
        let b = run_one(&onboard, 0, 11).unwrap();
        let mut compared = 0;
        for (k, c) in onboard.combos.iter().enumerate() {
            let j = full.combos.iter().position(|d| d == c).unwrap();
            assert_eq!(a.stages[j], b.stages[k], "{c:?}");
            assert_ne!(b.stages[k], eval::ScenarioAccumulator::default());
            compared += 1;
        }
        assert_eq!(compared, 3, "O1 once, O2 at low and high");
    }
}
