//! `v2xfuse-fusion-passthrough`: a second fusion binary that speaks
//! ipc-types, for stage swaps (docs/pipeline.md): no association, every
//! input track becomes a fused object of its own, placed in the road frame
//! (onboard tracks at the ego's fix + r, CPM objects at the transmitter's
//! reference position + r, docs/model.md §5.1). It shows that a fleet file can
//! point `fusion` at another executable; its results differ from real
//! fusion (more clusters, the same objects counted several times).

use std::process::ExitCode;

use ipc_types::{
    FrameHeader, FusedObject, MAX_CLUSTERS, MemberRef, PositionFrame, SourceKind, Track,
};
use stage_runtime::{NoArgs, StageArgs};

fn main() -> ExitCode {
    stage_runtime::stage_main(
        "v2xfuse-fusion-passthrough",
        "pass-through fusion (no association), for stage-swap tests",
        run,
    )
}

fn run(common: StageArgs, _: NoArgs) -> anyhow::Result<()> {
    stage_runtime::fusion_process::run(common, Default::default(), |i, out| {
        out.header = FrameHeader::new(SourceKind::Fusion, i.ego_id, i.tick, i.sim_time_s);
        out.host_id = i.ego_id;
        out.frame = PositionFrame::Absolute as u32;
        let mut push = |origin: [f64; 2], kind: SourceKind, source_id: u32, t: &Track| {
            let n = out.count as usize;
            if n >= MAX_CLUSTERS {
                out.overflow += 1;
                return;
            }
            let mut state = t.state;
            state[0] += origin[0];
            state[1] += origin[1];
            out.objects[n] = FusedObject {
                cluster_id: n as u32,
                member_offset: n as u32,
                member_count: 1,
                _pad: 0,
                state,
                cov: t.cov,
            };
            out.members[n] = MemberRef {
                source_kind: kind as u32,
                source_id,
                sub_source: t.sub_source,
                track_id: t.track_id,
            };
            out.count += 1;
            out.member_count += 1;
        };
        let ego = [i.ego_fix.x, i.ego_fix.y];
        for l in i.onboard {
            for t in l.tracks() {
                push(ego, SourceKind::OnboardSensor, l.header.sensor_index, t);
            }
        }
        for c in i.cpms {
            for t in c.objects() {
                push(c.reference_position, SourceKind::Cpm, c.transmitter_id, t);
            }
        }
        out.counters.input_sources = (i.onboard.len() + i.cpms.len()) as u32;
        out.counters.clusters = out.count;
    })
}
