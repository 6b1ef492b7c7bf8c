//! Track-to-track fusion (docs/model.md §5.3): one interface, several rules,
//! built from the configuration's [`FuserKind`] by [`build`].
//!
//! A fuser receives the tracks of one cluster (two or more; one-track
//! clusters pass through without it), each with a symmetric positive-definite
//! covariance, and returns the fused state and covariance, or `None` if the
//! computation broke down numerically (the caller then falls back to the
//! member with the smallest position trace and counts it).
//!
//! Adding a rule: one file implementing [`Fuser`], one variant of
//! [`FuserKind`] and one line in [`build`].

mod ci;
mod fast_ci;
mod split_ci;
mod weighted_average;

#[cfg(any(test, feature = "testing"))]
pub use ci::reference::CiReference;
pub use ci::{Ci, CiCriterion, ci_combine, ci_weights_simplex, ci_weights_two};
pub use fast_ci::FastCi;
pub use split_ci::SplitCi;
pub use weighted_average::WeightedAverage;

use crate::config::{FuserKind, FusionConfig};
use crate::linalg::{M4, V4};

/// One track entering fusion: state [x, y, vx, vy] and its covariance
/// (symmetric positive definite, row-major).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseInput {
    /// State.
    pub state: V4,
    /// Covariance.
    pub cov: M4,
}

/// A track-to-track fusion rule.
pub trait Fuser: Send + std::fmt::Debug {
    /// Registry name.
    fn name(&self) -> &'static str;
    /// Fuses `tracks` (at least two) into one state and covariance; `None`
    /// on numerical breakdown.
    fn fuse(&mut self, tracks: &[FuseInput]) -> Option<(V4, M4)>;
    /// [`Fuser::fuse`] of the tracks `all[i]`, `i` in `members` (in that
    /// order), without gathering them first where the rule can: the stage
    /// keeps its tracks in one list and fuses each cluster from it. The
    /// default gathers them.
    fn fuse_members(&mut self, all: &[FuseInput], members: &[u32]) -> Option<(V4, M4)> {
        let tracks: Vec<FuseInput> = members.iter().map(|&i| all[i as usize]).collect();
        self.fuse(&tracks)
    }
    /// Calls so far that ended in a closed-form answer and calls that ran
    /// an iterative optimiser (diagnostics: the CI family's face check;
    /// (0, 0) for rules without an optimiser).
    fn paths(&self) -> (u64, u64) {
        (0, 0)
    }
    /// Does the rule read each track's reference position (the GNSS fix
    /// that placed it)? Then the stage calls [`Fuser::set_references`]
    /// before fusing a call's clusters.
    fn uses_references(&self) -> bool {
        false
    }
    /// The reference position id of every track of the call (`refs[i]`
    /// for `all[i]` of [`Fuser::fuse_members`]) and the GNSS variance per
    /// axis of one fix, m^2 (0 when GNSS error is off).
    fn set_references(&mut self, _refs: &[u32], _gnss_var: f64) {}
}

/// The fusion rule of `kind`, with the optimiser settings of `cfg`.
pub fn build(kind: FuserKind, cfg: &FusionConfig) -> Box<dyn Fuser> {
    let ci = |c| Ci::new(c, cfg.ci_tolerance, cfg.ci_max_iterations);
    match kind {
        FuserKind::Ci => Box::new(ci(CiCriterion::TracePosition)),
        FuserKind::CiFullTrace => Box::new(ci(CiCriterion::TraceFull)),
        FuserKind::CiDet => Box::new(ci(CiCriterion::Determinant)),
        FuserKind::FastCi => Box::new(FastCi::default()),
        FuserKind::WeightedAverage => Box::new(WeightedAverage),
        FuserKind::SplitCi => Box::new(SplitCi::new(ci(CiCriterion::TracePosition))),
    }
}

/// The plain implementation of `kind` where one exists (the CI family),
/// else [`build`]'s: the oracle of the equivalence tests and the benchmark
/// baseline.
#[cfg(any(test, feature = "testing"))]
pub fn build_reference(kind: FuserKind, cfg: &FusionConfig) -> Box<dyn Fuser> {
    let ci = |c| Box::new(CiReference::new(c, cfg.ci_tolerance, cfg.ci_max_iterations));
    match kind {
        FuserKind::Ci => ci(CiCriterion::TracePosition),
        FuserKind::CiFullTrace => ci(CiCriterion::TraceFull),
        FuserKind::CiDet => ci(CiCriterion::Determinant),
        _ => build(kind, cfg),
    }
}
