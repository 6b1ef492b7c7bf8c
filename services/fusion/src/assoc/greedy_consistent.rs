//! Greedy association with merging and representative consistency
//! (`greedy-consistent`; docs/fusion.md, "Representative consistency").
//!
//! As the greedy of docs/model.md §5.2 (pairs by increasing cost, tie rule by
//! canonical indices, one track per source per cluster, the self-report
//! class rule), except that a join or a merge also requires the two
//! clusters' representatives to be a pair inside the gate. A cluster's
//! representative is its member with the smallest position trace (ties to
//! the smaller canonical index), the member CI nearly always keeps; so a
//! track with a wide covariance, gated with two distinct objects, cannot
//! chain them into one cluster. It runs on [`Greedy`]'s code with that
//! rule on ([`Greedy::associate_with`]).

use super::{AssocContext, Associator, Greedy};
use crate::gate::AssocItem;

/// The `greedy-consistent` associator: the greedy plus representative
/// consistency.
#[derive(Debug, Default, Clone)]
pub struct GreedyConsistent(Greedy);

impl Associator for GreedyConsistent {
    fn name(&self) -> &'static str {
        "greedy-consistent"
    }

    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize {
        self.0.associate_with(items, ctx, labels, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{GateKind, GnssTerm};
    use crate::gate::TrackClass;
    use crate::gate::{CandidateSearch, Gate, Mahalanobis4};

    /// A track at (x, y) with speed vx, position variance pv (per axis) and
    /// velocity variance vv, from `source`.
    fn track(x: f64, y: f64, vx: f64, pv: f64, vv: f64, source: u32) -> AssocItem {
        let mut it = AssocItem::planar([x, y], [pv, 0.0, pv], source, TrackClass::Cpm);
        it.vel = [vx, 0.0];
        it.cov = crate::linalg::diag([pv, pv, vv, vv]);
        it.reference = source;
        it
    }

    fn ctx() -> AssocContext {
        AssocContext {
            gate: Gate {
                kind: GateKind::Mahalanobis4,
                m4: Mahalanobis4 {
                    gnss: GnssTerm::None,
                    ..Mahalanobis4::default()
                },
                ..Gate::euclidean(5.0)
            },
            search: CandidateSearch::Sweep,
        }
    }

    /// A and C are distinct vehicles 12 m apart at one speed (tight
    /// tracks); B, from a third source, is a wide track between them, gated
    /// with both. Greedy joins B with C and then A with that cluster
    /// (A-B-C, no source shared); representative consistency refuses the
    /// merge because A and C, the representatives, are not a gated pair.
    #[test]
    fn refuses_a_chain_of_distinct_objects() {
        let items = [
            track(0.0, 0.0, 30.0, 1.0, 0.01, 0),
            track(6.5, 0.0, 30.0, 40.0, 0.01, 1),
            track(12.0, 0.0, 30.0, 1.0, 0.01, 2),
        ];
        let c = ctx();
        assert!(c.gate.cost_items(&items[0], &items[1]).is_some());
        assert!(c.gate.cost_items(&items[1], &items[2]).is_some());
        assert!(c.gate.cost_items(&items[0], &items[2]).is_none());
        let mut labels = Vec::new();
        let n = Greedy::default().associate(&items, &c, &mut labels);
        assert_eq!(n, 1, "greedy chains A-B-C: {labels:?}");
        let n = GreedyConsistent::default().associate(&items, &c, &mut labels);
        assert_eq!(n, 2, "{labels:?}");
        // B (cost to C: 5.5^2 / 41 < 6.5^2 / 41 to A) joins C; A alone.
        assert_eq!(labels[1], labels[2]);
        assert_ne!(labels[0], labels[1]);
    }

    /// Where the representatives are gated the result is the greedy's:
    /// three sources, two objects each, well apart.
    #[test]
    fn equals_greedy_without_chains() {
        let mut items = Vec::new();
        for s in 0..3u32 {
            items.push(track(0.0 + 0.3 * s as f64, 0.0, 30.0, 1.0, 0.01, s));
            items.push(track(40.0 - 0.2 * s as f64, 3.5, 28.0, 1.0, 0.01, s));
        }
        let c = ctx();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let na = Greedy::default().associate(&items, &c, &mut a);
        let nb = GreedyConsistent::default().associate(&items, &c, &mut b);
        assert_eq!((na, nb), (2, 2));
        assert_eq!(a, b);
    }

    /// Group by group (the sweep) equals the global order (all pairs: one
    /// group), on a random scene of 4 lanes, 6 sources, noisy copies.
    #[test]
    fn groups_equal_the_global_order() {
        let mut s = 99u64;
        let mut u = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut items = Vec::new();
        for src in 0..6u32 {
            for obj in 0..80 {
                if u() < 0.3 {
                    continue;
                }
                let x = obj as f64 * 9.0 + (obj % 4) as f64;
                let y = (obj % 4) as f64 * 3.5;
                let v = 25.0 + (obj % 5) as f64 * 0.5;
                let pv = 0.5 + 6.0 * u();
                items.push(track(
                    x + 3.0 * (u() - 0.5),
                    y + 2.0 * (u() - 0.5),
                    v + 0.2 * (u() - 0.5),
                    pv,
                    0.01 + 0.05 * u(),
                    src,
                ));
            }
        }
        let mut c = ctx();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let na = GreedyConsistent::default().associate(&items, &c, &mut a);
        c.search = CandidateSearch::AllPairs;
        let nb = GreedyConsistent::default().associate(&items, &c, &mut b);
        assert!(na < items.len());
        assert_eq!((na, a), (nb, b));
    }

    /// The ego track joins only CPM objects, as in the greedy.
    #[test]
    fn ego_rule() {
        let mut ego = track(0.0, 0.0, 30.0, 1.0, 0.01, 0);
        ego.class = TrackClass::Ego;
        let mut onboard = track(0.2, 0.0, 30.0, 1.0, 0.01, 1);
        onboard.class = TrackClass::Onboard;
        let cpm = track(0.1, 0.0, 30.0, 1.0, 0.01, 2);
        let items = [ego, onboard, cpm];
        let mut labels = Vec::new();
        let n = GreedyConsistent::default().associate(&items, &ctx(), &mut labels);
        assert_eq!(n, 2);
        assert_eq!(labels[0], labels[2]);
        assert_ne!(labels[0], labels[1]);
    }
}
