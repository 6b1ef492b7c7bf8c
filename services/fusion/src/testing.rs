//! Reference implementations and benchmark baselines (the crate's tests and
//! the `testing` feature only; the stage never uses them): the plain greedy
//! ([`GreedyReference`]), plain CI ([`CiReference`]), the plain stage
//! ([`Fusion::new_reference`]), and the all-pairs candidate search
//! ([`CandidateSearch::AllPairs`], through
//! [`Fusion::with_candidate_search`] or an [`AssocContext`]).

pub use crate::assoc::{AssocContext, GreedyReference, build_reference, candidate_pairs_reference};
pub use crate::fuser::{CiReference, build_reference as build_reference_fuser};
pub use crate::gate::{CandidateSearch, all_pairs};
pub use crate::stage::Fusion;
