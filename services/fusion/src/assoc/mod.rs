//! Track-to-track association (docs/model.md §5.2): one interface, several
//! algorithms, built from the configuration's [`Association`] by [`build`].
//!
//! Every associator receives the tracks in canonical order (sorted by
//! source key, then track id; see the crate doc), grouped by source with
//! increasing source index, and labels each with a cluster. Being a function
//! of the canonical list only, the result does not depend on input order.
//!
//! Adding an algorithm: one file implementing [`Associator`], one variant of
//! [`Association`] and one line in [`build`].

mod greedy;
mod greedy_consistent;
#[cfg(any(test, feature = "testing"))]
mod greedy_ref;
mod sequential;

pub use greedy::Greedy;
pub use greedy_consistent::GreedyConsistent;
#[cfg(any(test, feature = "testing"))]
pub use greedy_ref::{GreedyReference, candidate_pairs_reference};
pub use sequential::{Sequential, SolverKind, auction_assign};

use crate::config::Association;
use crate::gate::{AssocItem, CandidateSearch, Gate};

/// What every associator is given besides the tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssocContext {
    /// The gate.
    pub gate: Gate,
    /// Candidate search (the sweep; all pairs for the baseline and tests).
    pub search: CandidateSearch,
}

/// A track-to-track association algorithm.
pub trait Associator: Send + std::fmt::Debug {
    /// Registry name.
    fn name(&self) -> &'static str;
    /// Labels every item with a cluster in `labels` (resized to
    /// `items.len()`); returns the number of clusters. Labels are dense
    /// (0..count) in any order; no cluster may hold two items of one source
    /// or items of incompatible classes.
    fn associate(
        &mut self,
        items: &[AssocItem],
        ctx: &AssocContext,
        labels: &mut Vec<u32>,
    ) -> usize;
    /// Are the clusters exactly those of docs/model.md §5.2's greedy with
    /// merging, with no further rule? Then the stage may answer an own
    /// fusion of identical or aligned sensor lists without calling
    /// [`Associator::associate`] (its shortcuts reproduce that rule's answer
    /// and nothing else).
    fn plain_greedy(&self) -> bool {
        false
    }
}

/// The association algorithm of `kind`.
pub fn build(kind: Association) -> Box<dyn Associator> {
    match kind {
        Association::Greedy => Box::new(Greedy::default()),
        Association::Hungarian => Box::new(Sequential::new(SolverKind::Hungarian)),
        Association::Auction => Box::new(Sequential::new(SolverKind::Auction)),
        Association::GreedyConsistent => Box::new(GreedyConsistent::default()),
    }
}

/// The plain implementation of `kind` where one exists (`greedy`), else
/// [`build`]'s: the oracle of the equivalence tests and the benchmark
/// baseline.
#[cfg(any(test, feature = "testing"))]
pub fn build_reference(kind: Association) -> Box<dyn Associator> {
    match kind {
        Association::Greedy => Box::new(GreedyReference::default()),
        _ => build(kind),
    }
}

#[cfg(test)]
mod proptests;
