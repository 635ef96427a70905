//! Every link state's cost once per plan, shared by all joint actions, when no link's
//! Jacobian depends on the action.
//!
//! A state's cost (eq. 19) depends on the prior P⁺ and on which links are present: under
//! the relative-position model (eq. 22) H does not depend on the predicted means, and P⁺
//! does not depend on the followers' moves (docs/planner.md, "Model"). So all 2^L link
//! states cost the same under every joint action; only their probabilities (eq. 18) change.
//! The table holds the 2^L costs, built once by a depth-first walk (one Kalman update per
//! present link, [`walk_states`], which the per-action enumeration uses too), and a joint
//! action's expected cost (eq. 20) is the multilinear contraction of the table with its
//! link probabilities: 2^L − 1 multiply-adds over every state, no δ cut and no bounds to
//! refine. ε-links are fixed as in the per-action path, so both paths give the same answer
//! to rounding.

use super::cost::PredictedPrior;
use super::outcome::{
    CostEstimate, Enumerated, enumerated_estimate, is_uncertain_probability, within,
};
use super::problem::StateOptions;
use super::state_walk::walk_states;
use crate::measurement::LinkJacobian;

/// Most informative links for a table (2^8 = 256 states): beyond, the table's 2^L updates
/// cost more than the search's per-action screening saves.
pub(super) const TABLE_MAX_LINKS: usize = 8;

/// The costs of all 2^L states of a team's informative links.
pub struct StateCostTable {
    /// Indices (into the link list) of the informative links: bit i of a state is link
    /// `links[i]` present.
    links: Vec<usize>,
    /// costs[s] for every state s ∈ 0..2^L.
    costs: Vec<f64>,
    /// The contraction's work buffers (no allocation per joint action): the half-size
    /// partial sums and the probabilities with the ε-links fixed.
    scratch: Vec<f64>,
    fixed: Vec<f64>,
}

impl StateCostTable {
    /// The table for `jacobians` (one per link, the same under every joint action), or `None`
    /// when there are more than `TABLE_MAX_LINKS` informative links or a Kalman update is
    /// not positive definite (the caller then evaluates each action on its own).
    pub fn build(prior: &PredictedPrior, jacobians: &[LinkJacobian]) -> Option<Self> {
        let links: Vec<usize> = (0..jacobians.len())
            .filter(|&l| jacobians[l].rows > 0)
            .collect();
        if links.len() > TABLE_MAX_LINKS {
            return None;
        }
        let informative: Vec<&LinkJacobian> = links.iter().map(|&l| &jacobians[l]).collect();
        let mut costs = vec![0.0; 1 << informative.len()];
        let mut fill = |state: usize, cost: f64| -> Result<(), std::convert::Infallible> {
            costs[state] = cost;
            Ok(())
        };
        match walk_states(prior, prior.covariance.clone(), &informative, &mut fill) {
            Ok(Some(())) => {}
            Ok(None) => return None,
            Err(never) => match never {},
        }
        // Monotone in the links (each adds information): clamp rounding into
        // [C_all, C_none] so that every expectation stays inside them too.
        let (all, none) = (costs[costs.len() - 1], costs[0]);
        if !(all.is_finite() && none.is_finite() && all <= none) {
            return None;
        }
        for c in &mut costs {
            if !c.is_finite() {
                return None;
            }
            *c = within(*c, all, none);
        }
        Some(Self {
            scratch: Vec::with_capacity(costs.len() / 2),
            fixed: Vec::with_capacity(links.len()),
            links,
            costs,
        })
    }

    /// Number of states (2^L) whose cost the table holds.
    pub fn states(&self) -> u64 {
        self.costs.len() as u64
    }

    /// The expected cost (eq. 20) under `probabilities` (one per link, in link order), with
    /// the per-action path's semantics (`states.rs`): a link with min(p, 1 − p) < ε is fixed
    /// at its likelier state and its deviation mass m goes into the interval
    /// [(1 − m)·V + m·C_all, (1 − m)·V + m·C_none]; every other state is summed exactly.
    pub fn expected(&mut self, probabilities: &[f64], options: &StateOptions) -> CostEstimate {
        self.estimate(probabilities, options).non_negative()
    }

    fn estimate(&mut self, probabilities: &[f64], options: &StateOptions) -> CostEstimate {
        let epsilon = options.epsilon.max(0.0);
        let mut fixed_log_mode = 0.0; // Σ ln(1 − q) over the ε-fixed links
        let mut uncertain_links = 0;
        let mut p = std::mem::take(&mut self.fixed);
        p.clear();
        for &l in &self.links {
            let pl = crate::link::clamp_probability(probabilities[l]);
            if is_uncertain_probability(pl, epsilon) {
                uncertain_links += 1;
                p.push(pl);
            } else {
                let q = pl.min(1.0 - pl);
                if q > 0.0 {
                    fixed_log_mode += (-q).ln_1p();
                }
                p.push(if pl >= 0.5 { 1.0 } else { 0.0 });
            }
        }
        let value = contract(&self.costs, &mut self.scratch, &p);
        self.fixed = p;
        // The uncertain states' masses sum to 1: scaled by the ε-links' mode mass, the sums
        // are those of the per-action enumeration, and so is the interval built from them.
        let kept = fixed_log_mode.exp();
        let (all, none) = (self.costs[self.costs.len() - 1], self.costs[0]);
        enumerated_estimate(
            Enumerated {
                out_of_time: false,
                weighted: kept * value,
                explored: kept,
                missing: -fixed_log_mode.exp_m1(),
                exact: true,
                states: self.states(),
                uncertain_links,
            },
            all,
            none,
        )
    }
}

/// Σ_s P(s) costs[s] for independent links present with probabilities `p` (table bit
/// order). Sums out the highest link first: T'[s] = (1 − p) T[s] + p T[s + half]. Each
/// entry is a convex combination of costs (no cancellation), and p ∈ {0, 1} picks one
/// state's cost bit for bit (the baseline's ties stay exact).
fn contract(costs: &[f64], scratch: &mut Vec<f64>, p: &[f64]) -> f64 {
    let Some(top) = p.len().checked_sub(1) else {
        return costs[0];
    };
    let half = costs.len() / 2;
    let pt = p[top];
    scratch.clear();
    scratch.extend(
        costs[..half]
            .iter()
            .zip(&costs[half..])
            .map(|(absent, present)| (1.0 - pt) * absent + pt * present),
    );
    for i in (0..top).rev() {
        let (pi, half) = (p[i], 1 << i);
        let (low, high) = scratch.split_at_mut(half);
        for (absent, present) in low.iter_mut().zip(&high[..half]) {
            *absent = (1.0 - pi) * *absent + pi * present;
        }
    }
    scratch[0]
}
