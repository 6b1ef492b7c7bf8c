//! The shard's messages: one sensor's track list and truth labels, in
//! message buffers reused from tick to tick.

use ipc_types::{FrameHeader, GroundTruthFrame, PositionFrame, SourceKind, TrackList, TruthLabels};

use super::SensorOutput;

/// Completes one sensor's list and labels (`kept` of `emitted` tracks
/// written) and appends them to `out`.
pub(super) fn finish_output(
    out: &mut Vec<SensorOutput>,
    host: u32,
    sensor: u32,
    mut list: Box<TrackList>,
    mut labels: Box<TruthLabels>,
    kept: usize,
    emitted: usize,
) {
    list.count = kept as u32;
    list.overflow = (emitted - kept) as u32;
    labels.count = kept as u32;
    out.push(SensorOutput {
        host_id: host,
        sensor,
        list,
        labels,
    });
}

/// The track list and labels of `host`'s sensor `sensor` at `gt`'s tick,
/// headers and frame set, reusing a buffer of `spare` when it has one
/// (contents beyond the new count are the caller's to overwrite or clear).
pub(super) fn output_buffers(
    spare: &mut Vec<SensorOutput>,
    gt: &GroundTruthFrame,
    host: u32,
    sensor: u32,
) -> (Box<TrackList>, Box<TruthLabels>) {
    let mut header = FrameHeader::new(
        SourceKind::OnboardSensor,
        host,
        gt.header.tick,
        gt.header.sim_time_s,
    );
    header.sensor_index = sensor;
    header.run = gt.header.run;
    let (mut list, mut labels) = match spare.pop() {
        Some(o) => (o.list, o.labels),
        None => (
            bytemuck::zeroed_box::<TrackList>(),
            bytemuck::zeroed_box::<TruthLabels>(),
        ),
    };
    list.header = header;
    list.host_id = host;
    list.frame = PositionFrame::HostRelative as u32;
    labels.header = header;
    (list, labels)
}
