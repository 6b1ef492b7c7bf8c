//! Output: the fused clusters of `Fusion::out` written into the ipc-types
//! messages in place (a fused object list with member references, or a
//! vehicle's own track list), over capacity the clusters nearest to the
//! vehicle; the member lists that map outputs back to inputs.

use ipc_types::{
    FrameHeader, FusedList, FusedObject, MAX_CLUSTERS, MAX_MEMBERS, MAX_TRACKS, MemberRef,
    NO_TRUTH, PositionFrame, SourceKind, Track, TrackList, TruthLabels,
};

use super::{FuseResult, FusedCluster, Fusion, InputRef, OutCluster};

/// For each output track, its input tracks (canonical order).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClusterMembers {
    offsets: Vec<u32>,
    entries: Vec<InputRef>,
}

impl ClusterMembers {
    /// Number of output tracks described.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }
    /// True if no output track is described.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The input tracks of output track `k`.
    pub fn of(&self, k: usize) -> &[InputRef] {
        &self.entries[self.offsets[k] as usize..self.offsets[k + 1] as usize]
    }

    /// The truth label of each output track by majority over its members'
    /// labels (`labels[i]` labels `lists[i]`); ties go to the smallest truth
    /// id, so a real vehicle wins over [`NO_TRUTH`]. Writes `out` (count and
    /// ids; the header is left to the caller).
    pub fn majority_labels(&self, labels: &[&TruthLabels], out: &mut TruthLabels) {
        let n = self.len().min(MAX_TRACKS);
        let label_of = |r: &InputRef| {
            labels
                .get(r.list as usize)
                .and_then(|l| l.labels().get(r.index as usize).copied())
                .unwrap_or(NO_TRUTH)
        };
        for k in 0..n {
            // The usual cluster: every member carries one label, the
            // majority (and the only candidate) without counting.
            let members = self.of(k);
            if let Some(first) = members.first().map(label_of)
                && members[1..].iter().all(|r| label_of(r) == first)
            {
                out.truth_ids[k] = first;
                continue;
            }
            // Votes counted in place (a cluster has a handful of members;
            // no allocation): the most votes, ties to the smallest id.
            let mut best: Option<(u32, u32)> = None;
            for (i, r) in members.iter().enumerate() {
                let id = label_of(r);
                if members[..i].iter().any(|q| label_of(q) == id) {
                    continue;
                }
                let votes = members[i..].iter().filter(|q| label_of(q) == id).count() as u32;
                best = match best {
                    Some((b, bv)) if bv > votes || (bv == votes && b < id) => Some((b, bv)),
                    _ => Some((id, votes)),
                };
            }
            out.truth_ids[k] = best.map(|b| b.0).unwrap_or(NO_TRUTH);
        }
        for id in out.truth_ids[n..].iter_mut() {
            *id = 0;
        }
        out.count = n as u32;
    }
}

impl Fusion {
    fn member_ref(&self, i: u32) -> MemberRef {
        let it = &self.items[i as usize];
        let k = self.src_keys[it.src as usize];
        MemberRef {
            source_kind: k.kind,
            source_id: k.id,
            sub_source: k.sub,
            track_id: it.track_id,
        }
    }

    /// Over capacity (more than `MAX_CLUSTERS` clusters or `MAX_MEMBERS`
    /// members): which clusters to keep. A fixed-size object list keeps
    /// what matters most to the vehicle, the objects nearest to it
    /// (`ego_pos`, fusion frame): clusters by increasing distance (ties by
    /// index), each taken if it still fits; the rest are counted in
    /// `overflow`. Written in the usual (canonical) order.
    fn nearest_that_fit(&self, ego_pos: [f64; 2]) -> Vec<bool> {
        let d2 = |c: &OutCluster| {
            let (dx, dy) = (c.state[0] - ego_pos[0], c.state[1] - ego_pos[1]);
            dx * dx + dy * dy
        };
        let mut order: Vec<usize> = (0..self.out.len()).collect();
        order.sort_by(|&a, &b| {
            d2(&self.out[a])
                .total_cmp(&d2(&self.out[b]))
                .then(a.cmp(&b))
        });
        let mut keep = vec![false; self.out.len()];
        let (mut count, mut members) = (0usize, 0usize);
        for k in order {
            let len = self.out[k].len as usize;
            if count < MAX_CLUSTERS && members + len <= MAX_MEMBERS {
                keep[k] = true;
                count += 1;
                members += len;
            }
        }
        keep
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn write_fused_list(
        &mut self,
        host: u32,
        tick: u64,
        sim_time_s: f64,
        frame: PositionFrame,
        origin: [f64; 2],
        ego_pos: [f64; 2],
        out: &mut FusedList,
    ) {
        let old_count = (out.count as usize).min(MAX_CLUSTERS);
        let old_members = (out.member_count as usize).min(MAX_MEMBERS);
        out.header = FrameHeader::new(SourceKind::Fusion, host, tick, sim_time_s);
        out.host_id = host;
        out.frame = frame as u32;
        out._pad = 0;
        out.origin = origin;
        let mut count = 0usize;
        let mut members = 0usize;
        let mut overflow = 0u32;
        let total: usize = self.out.iter().map(|c| c.len as usize).sum();
        let keep = if self.out.len() > MAX_CLUSTERS || total > MAX_MEMBERS {
            self.nearest_that_fit(ego_pos)
        } else {
            Vec::new()
        };
        for (k, c) in self.out.iter().enumerate() {
            let len = c.len as usize;
            if (!keep.is_empty() && !keep[k])
                || count >= MAX_CLUSTERS
                || members + len > MAX_MEMBERS
            {
                overflow += 1;
                continue;
            }
            for (k, &i) in self.cl_members[c.start as usize..c.start as usize + len]
                .iter()
                .enumerate()
            {
                out.members[members + k] = self.member_ref(i);
            }
            out.objects[count] = FusedObject {
                cluster_id: count as u32,
                member_offset: members as u32,
                member_count: len as u32,
                _pad: 0,
                state: c.state,
                cov: c.cov,
            };
            count += 1;
            members += len;
        }
        for o in out.objects[count..old_count.max(count)].iter_mut() {
            *o = bytemuck::Zeroable::zeroed();
        }
        for m in out.members[members..old_members.max(members)].iter_mut() {
            *m = bytemuck::Zeroable::zeroed();
        }
        out.count = count as u32;
        out.member_count = members as u32;
        out.overflow = overflow;
        out.counters = self.counters;
    }

    /// Writes `self.out` as a track list; returns the number written.
    pub(super) fn write_track_list(
        &mut self,
        host: u32,
        tick: u64,
        sim_time_s: f64,
        out: &mut TrackList,
    ) -> usize {
        let old = (out.count as usize).min(MAX_TRACKS);
        out.header = FrameHeader::new(SourceKind::Fusion, host, tick, sim_time_s);
        out.host_id = host;
        out.frame = PositionFrame::HostRelative as u32;
        let n = self.out.len().min(MAX_TRACKS);
        for (k, c) in self.out[..n].iter().enumerate() {
            out.tracks[k] = Track {
                track_id: k as u32,
                sub_source: 0,
                state: c.state,
                cov: c.cov,
                time_s: sim_time_s,
            };
        }
        for t in out.tracks[n..old.max(n)].iter_mut() {
            *t = bytemuck::Zeroable::zeroed();
        }
        out.count = n as u32;
        out.overflow = (self.out.len() - n) as u32;
        n
    }

    /// The input tracks of each of the first `n` clusters into `members`.
    pub(super) fn write_members(&self, n: usize, members: &mut ClusterMembers) {
        members.offsets.clear();
        members.entries.clear();
        members.offsets.push(0);
        for c in &self.out[..n] {
            for &i in &self.cl_members[c.start as usize..(c.start + c.len) as usize] {
                members.entries.push(self.items[i as usize].input);
            }
            members.offsets.push(members.entries.len() as u32);
        }
    }

    /// The clusters with their member references, counters and reasons.
    pub(super) fn fuse_result(&self) -> FuseResult {
        let clusters = self
            .out
            .iter()
            .map(|c| FusedCluster {
                state: c.state,
                cov: c.cov,
                members: self.cl_members[c.start as usize..(c.start + c.len) as usize]
                    .iter()
                    .map(|&i| self.member_ref(i))
                    .collect(),
            })
            .collect();
        FuseResult {
            clusters,
            counters: self.counters,
            reasons: self.reasons,
        }
    }
}
