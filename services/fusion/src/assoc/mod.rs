//! Track-to-track association (docs/model.md §5.2): one interface, several
//! algorithms, chosen by name through [`from_name`].
//!
//! Every associator receives the tracks in canonical order (sorted by
//! source key, then track id; see the crate doc), grouped by source with
//! increasing source index, and labels each with a cluster. Being a function
//! of the canonical list only, the result does not depend on input order.
//!
//! Adding an algorithm: one file implementing [`Associator`] plus one line in
//! [`from_name`].

mod greedy;
mod greedy_consistent;
mod greedy_ref;
mod sequential;

pub use greedy::Greedy;
pub use greedy_consistent::GreedyConsistent;
#[doc(hidden)]
pub use greedy_ref::GreedyReference;
pub use sequential::{Sequential, SolverKind, auction_assign};

use crate::config::CandidateSearch;
use crate::error::FusionError;
use crate::gate::{AssocItem, Gate};

/// What every associator is given besides the tracks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AssocContext {
    /// The gate.
    pub gate: Gate,
    /// Candidate search (sweep, or all pairs for the baseline).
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
}

/// Registered association names.
pub const NAMES: [&str; 4] = ["greedy", "hungarian", "auction", "greedy-consistent"];

/// The associators that work on track pairs alone (any gate, the
/// `mahalanobis4` one included).
pub const PAIR_NAMES: [&str; 2] = ["greedy", "greedy-consistent"];

/// The association algorithm named `name`.
pub fn from_name(name: &str) -> Result<Box<dyn Associator>, FusionError> {
    Ok(match name {
        "greedy" => Box::new(Greedy::default()),
        "hungarian" => Box::new(Sequential::new(SolverKind::Hungarian)),
        "auction" => Box::new(Sequential::new(SolverKind::Auction)),
        "greedy-consistent" => Box::new(GreedyConsistent::default()),
        _ => {
            return Err(FusionError::UnknownName {
                key: "fusion.association",
                value: name.to_string(),
                valid: NAMES.join(", "),
            });
        }
    })
}

/// The association named `name` on the previous (reference) implementation
/// where one exists (`greedy`), for the equivalence test and the benchmark
/// baseline.
#[doc(hidden)]
pub fn reference_from_name(name: &str) -> Result<Box<dyn Associator>, FusionError> {
    match name {
        "greedy" => Ok(Box::new(GreedyReference::default())),
        _ => from_name(name),
    }
}

#[cfg(test)]
mod proptests;
