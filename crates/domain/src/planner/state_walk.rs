//! The depth-first walk over every state of a few links, one Kalman update per present
//! link: the enumeration's exact path and the shared state table are both built on it.

use nalgebra::DMatrix;

use super::cost::PredictedPrior;
use super::kalman::{CovarianceUpdate, leader_reduction};
use crate::measurement::LinkJacobian;

/// Visits every state of `links` depth first from the covariance `start` (the state with
/// none of them present), calling `leaf(state, cost)` with the leaders' cost (eq. 19) of
/// each; bit i of `state` is link i present. Each state's covariance follows from its
/// parent's by one Kalman update (the link made present), so the 2^k states cost
/// 2^(k−1) − 1 updates and no solve (the last link's two states share one covariance, by its
/// trace reduction), present before absent at every level. `Ok(None)` when an update is not
/// positive definite; a `leaf` error stops the walk (e.g. a cancellation).
pub(super) fn walk_states<E>(
    prior: &PredictedPrior,
    start: DMatrix<f64>,
    links: &[&LinkJacobian],
    leaf: &mut dyn FnMut(usize, f64) -> Result<(), E>,
) -> Result<Option<()>, E> {
    let dim = start.nrows();
    let mut walk = Walk {
        links,
        levels: vec![start; links.len() + 1],
        update: CovarianceUpdate::new(dim),
        prior,
        leaf,
    };
    match walk.visit(0, 0, 0) {
        Ok(()) => Ok(Some(())),
        Err(Stop::Numerical) => Ok(None),
        Err(Stop::Leaf(e)) => Err(e),
    }
}

/// Why a walk stopped early.
enum Stop<E> {
    /// An update was not positive definite.
    Numerical,
    Leaf(E),
}

/// The depth-first walk of [`walk_states`].
struct Walk<'a, E> {
    links: &'a [&'a LinkJacobian],
    /// levels[i]: the covariance of a state whose deepest present link is at depth i − 1.
    levels: Vec<DMatrix<f64>>,
    update: CovarianceUpdate,
    prior: &'a PredictedPrior,
    leaf: &'a mut dyn FnMut(usize, f64) -> Result<(), E>,
}

impl<E> Walk<'_, E> {
    /// Visits the states below `depth` (bits `depth..` of `state` still clear) from the
    /// covariance in `levels[source]`.
    fn visit(&mut self, depth: usize, source: usize, state: usize) -> Result<(), Stop<E>> {
        let Some(&jac) = self.links.get(depth) else {
            // No link at all.
            let cost = self.prior.leader_trace(&self.levels[source]);
            return (self.leaf)(state, cost).map_err(Stop::Leaf);
        };
        if depth + 1 == self.links.len() {
            // The last link: both states' costs from the one covariance, no update.
            let absent = self.prior.leader_trace(&self.levels[source]);
            let reduction = leader_reduction(&self.levels[source], jac, &self.prior.leader_coords)
                .ok_or(Stop::Numerical)?;
            (self.leaf)(state | 1 << depth, absent - reduction).map_err(Stop::Leaf)?;
            return (self.leaf)(state, absent).map_err(Stop::Leaf);
        }
        // Present: the slot below is free (deeper writes go further down).
        let (above, below) = self.levels.split_at_mut(depth + 1);
        below[0]
            .as_mut_slice()
            .copy_from_slice(above[source].as_slice());
        self.update
            .apply(&mut below[0], jac, 1.0)
            .ok_or(Stop::Numerical)?;
        self.visit(depth + 1, depth + 1, state | 1 << depth)?;
        self.visit(depth + 1, source, state)
    }
}
