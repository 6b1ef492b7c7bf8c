//! Property tests for every association algorithm.

use proptest::prelude::*;

use super::*;
use crate::config::GateKind;
use crate::gate::TrackClass;

fn check_invariants(items: &[AssocItem], labels: &[u32], n: usize) -> Result<(), TestCaseError> {
    prop_assert_eq!(labels.len(), items.len());
    let mut seen = vec![Vec::new(); n];
    for (i, &l) in labels.iter().enumerate() {
        prop_assert!((l as usize) < n, "label out of range");
        seen[l as usize].push(i);
    }
    for members in &seen {
        prop_assert!(!members.is_empty(), "empty cluster");
        let mut srcs: Vec<u32> = members.iter().map(|&i| items[i].source).collect();
        srcs.sort();
        let before = srcs.len();
        srcs.dedup();
        prop_assert_eq!(before, srcs.len(), "two tracks of one source in a cluster");
        let ego = members.iter().any(|&i| items[i].class == TrackClass::Ego);
        if ego {
            prop_assert!(
                members
                    .iter()
                    .all(|&i| matches!(items[i].class, TrackClass::Ego | TrackClass::Cpm))
            );
        }
    }
    Ok(())
}

/// Tracks as (source, x, y, var, class) tuples.
fn scene() -> impl Strategy<Value = Vec<(u32, f64, f64, f64, u8)>> {
    prop::collection::vec(
        (0u32..6, 0.0f64..60.0, -6.0f64..6.0, 0.1f64..4.0, 0u8..10),
        1..60,
    )
}

fn scene_items(raw: &[(u32, f64, f64, f64, u8)]) -> Vec<AssocItem> {
    // Canonical order: by source, then by generation order.
    let mut v: Vec<AssocItem> = raw
        .iter()
        .map(|&(s, x, y, var, c)| AssocItem {
            pos: [x, y],
            pos_cov: [var, 0.0, var],
            vel: [0.0; 2],
            cov: [0.0; 16],
            reference: 0,
            source: s,
            class: if s == 0 {
                if c == 0 {
                    TrackClass::Ego
                } else {
                    TrackClass::Onboard
                }
            } else if s >= 3 {
                TrackClass::Cpm
            } else {
                TrackClass::Onboard
            },
        })
        .collect();
    // At most one ego track, alone in its source 0... give the ego its own source.
    let mut ego_seen = false;
    for it in v.iter_mut() {
        if it.class == TrackClass::Ego {
            if ego_seen {
                it.class = TrackClass::Onboard;
            } else {
                ego_seen = true;
                it.source = 100;
            }
        }
    }
    v.sort_by_key(|it| it.source);
    v
}

fn partition(items: &[AssocItem], labels: &[u32]) -> Vec<Vec<(u32, u64, u64)>> {
    let n = labels.iter().map(|&l| l as usize + 1).max().unwrap_or(0);
    let mut groups = vec![Vec::new(); n];
    for (i, &l) in labels.iter().enumerate() {
        groups[l as usize].push((
            items[i].source,
            items[i].pos[0].to_bits(),
            items[i].pos[1].to_bits(),
        ));
    }
    for g in groups.iter_mut() {
        g.sort();
    }
    groups.sort();
    groups
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn invariants_hold_for_every_algorithm(raw in scene(), mahal in any::<bool>()) {
        let items = scene_items(&raw);
        let gate = Gate {
            kind: if mahal { GateKind::Mahalanobis } else { GateKind::Euclidean },
            gate_m: 5.0,
            threshold: crate::config::CHI2_2DF_P99,
            m4: crate::gate::Mahalanobis4::default(),
            self_report_m: crate::config::DEFAULT_SELF_REPORT_RADIUS_M,
        };
        for &kind in Association::ALL {
            let name = kind.as_str();
            let mut a = build(kind);
            let mut labels = Vec::new();
            let ctx = AssocContext { gate, search: CandidateSearch::Sweep };
            let n = a.associate(&items, &ctx, &mut labels);
            check_invariants(&items, &labels, n)?;
            // The sweep and the all-pairs search give the same partition.
            let mut labels2 = Vec::new();
            let ctx2 = AssocContext { gate, search: CandidateSearch::AllPairs };
            a.associate(&items, &ctx2, &mut labels2);
            prop_assert_eq!(partition(&items, &labels), partition(&items, &labels2), "{}", name);
        }
    }
}

/// Objects seen by random subsets of sources with small scatter: most
/// sweep groups then hold distinct sources (greedy's order-free groups),
/// some hold two objects side by side (the sorted path).
fn object_scene() -> impl Strategy<Value = Vec<(u32, f64, f64, f64, u8)>> {
    prop::collection::vec(
        (
            0.0f64..200.0,
            0usize..4,
            prop::collection::vec((any::<bool>(), -1.5f64..1.5, -1.5f64..1.5), 8),
            0u8..10,
        ),
        1..25,
    )
    .prop_map(|objs| {
        let mut raw = Vec::new();
        for (x, lane, seen, c) in objs {
            let y = -5.25 + 3.5 * lane as f64;
            for (s, &(on, dx, dy)) in seen.iter().enumerate() {
                if on {
                    raw.push((s as u32, x + dx, y + dy, 0.5, c));
                }
            }
        }
        raw
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    /// The optimised greedy (grouped sweep, order-free groups, 64-bit
    /// keys) partitions exactly like the reference implementation.
    #[test]
    fn greedy_equals_reference(raw in prop_oneof![scene(), object_scene()], mahal in any::<bool>()) {
        let items = scene_items(&raw);
        let gate = Gate {
            kind: if mahal { GateKind::Mahalanobis } else { GateKind::Euclidean },
            gate_m: 5.0,
            threshold: crate::config::CHI2_2DF_P99,
            m4: crate::gate::Mahalanobis4::default(),
            self_report_m: crate::config::DEFAULT_SELF_REPORT_RADIUS_M,
        };
        let ctx = AssocContext { gate, search: CandidateSearch::Sweep };
        let (mut a, mut b) = (Greedy::default(), GreedyReference::default());
        let (mut la, mut lb) = (Vec::new(), Vec::new());
        let na = a.associate(&items, &ctx, &mut la);
        let nb = b.associate(&items, &ctx, &mut lb);
        prop_assert_eq!(na, nb);
        prop_assert_eq!(partition(&items, &la), partition(&items, &lb));
    }
}
