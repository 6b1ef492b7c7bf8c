//! `v2xfuse-fusion`: the ego's fusion as a process (docs/model.md §5, §8): the
//! shared fusion process loop (`stage_runtime::fusion_process`) around
//! [`fusion::pipeline::FusionStage::step`], writing the fused list in place
//! in shared memory. The `[fusion]` section of the configuration selects
//! the algorithms; `--association NAME` / `--fuser NAME` override it (stage
//! swap by argument). See docs/pipeline.md.

use std::process::ExitCode;

use anyhow::{Context, Result};
use fusion::config::{Association, FuserKind, LatePolicy, Temporal};
use fusion::pipeline::FusionStage;
use stage_runtime::StageArgs;
use stage_runtime::config::FullConfig;
use stage_runtime::fusion_process::LateUse;

/// The fusion process's own arguments.
#[derive(clap::Args, Debug)]
struct FusionArgs {
    /// Association algorithm, overriding `fusion.association`.
    #[arg(long)]
    association: Option<Association>,
    /// Fusion rule, overriding `fusion.fusion`.
    #[arg(long)]
    fuser: Option<FuserKind>,
}

#[global_allocator]
static ALLOC: stage_runtime::alloc::CountingAllocator = stage_runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    stage_runtime::stage_main(
        "v2xfuse-fusion",
        "v2xfuse fusion stage process (the ego's)",
        run,
    )
}

fn run(common: StageArgs, args: FusionArgs) -> Result<()> {
    let cfg = FullConfig::read(&common.config)?;
    let mut fcfg: fusion::FusionConfig = cfg.section("fusion")?;
    if let Some(a) = args.association {
        fcfg.association = a;
    }
    if let Some(f) = args.fuser {
        fcfg.fusion = f;
    }
    fcfg.validate().context("in [fusion]")?;
    let mut stage = FusionStage::new(&fcfg).context("fusion stage")?;
    // Late inputs reach the step only where it predicts them (docs/model.md
    // §5.1); otherwise the loop drops them.
    let late = LateUse {
        keep: fcfg.temporal == Temporal::Timestamp && fcfg.late_policy == LatePolicy::Predict,
        max_age_ticks: (fcfg.late_max_age_s / ipc_types::TICK_S + 1e-9).floor() as u64,
    };
    stage_runtime::fusion_process::run(common, late, |i, out| {
        stage.step(
            i.tick,
            i.sim_time_s,
            i.ego_id,
            i.ego_fix,
            i.onboard,
            i.cpms,
            out,
        )
    })
}
