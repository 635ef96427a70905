//! Joint-action search: exhaustive in enumeration order, or coordinate descent.
//!
//! Enumeration order: lexicographic over the followers in robot order (the first follower
//! is the most significant digit), each follower's actions in the given order. With the
//! default actions, "all North" comes first and "all Stay" last.
//!
//! Ties: two expected costs tie when |a − b| ≤ 1e-12 · max(|a|, |b|). The A-optimality
//! baseline's ties are exact (identical link sets give bitwise-identical costs); the
//! tolerance only absorbs rounding in the OS-MDP's sums.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smallvec::SmallVec;

use super::states::CostEstimate;
use super::{PlanError, TieBreak};

/// Relative tolerance under which two expected costs tie.
pub const TIE_TOLERANCE: f64 = 1e-12;

/// Most coordinate-descent sweeps over the followers per seed.
pub const MAX_SWEEPS: usize = 32;

pub fn ties(a: f64, b: f64) -> bool {
    if !(a.is_finite() && b.is_finite()) {
        return a == b;
    }
    (a - b).abs() <= TIE_TOLERANCE * a.abs().max(b.abs())
}

/// `lower` is above `bar` beyond the tie tolerance: an action with this lower bound can
/// neither beat nor tie one whose cost is ≤ `bar`.
pub fn beyond(lower: f64, bar: f64) -> bool {
    lower > bar && !ties(lower, bar)
}

/// A joint action (one action index per follower) as a memo key: inline up to four
/// followers, so a search of a small team allocates no key per action.
pub type Joint = SmallVec<[usize; 4]>;

/// Evaluates joint actions (memoised), in any order. The evaluator gets a bar: it may stop
/// refining (a `pruned` estimate) once the action's lower bound is [`beyond`] it.
pub struct Memo<F> {
    pub evaluate: F,
    pub seen: BTreeMap<Joint, CostEstimate>,
}

impl<F> Memo<F>
where
    F: FnMut(&[usize], Option<f64>) -> Result<CostEstimate, PlanError>,
{
    pub fn new(evaluate: F) -> Self {
        Self {
            evaluate,
            seen: BTreeMap::new(),
        }
    }

    /// The estimate of `joint`, refined at least until it is final or beyond `bar`
    /// (`None`: final).
    pub fn get(&mut self, joint: &[usize], bar: Option<f64>) -> Result<CostEstimate, PlanError> {
        if let Some(hit) = self.seen.get(joint) {
            // A pruned estimate only answers a question it already settles.
            if !hit.pruned || bar.is_some_and(|b| beyond(hit.lower, b)) {
                return Ok(*hit);
            }
        }
        let fresh = (self.evaluate)(joint, bar)?;
        self.seen.insert(Joint::from_slice(joint), fresh);
        Ok(fresh)
    }

    /// Every joint action: first each one's cheapest bounds (the evaluator's answer to a bar
    /// of −∞: Jensen's lower bound in the planner), then in order of lower bound each
    /// one is refined against the best upper bound so far; once a lower bound is beyond it,
    /// no later action (larger lower bound) can beat or tie the best and the rest stay
    /// pruned. Safe for the argmin and for the tie set (overlapping intervals are refined).
    pub fn exhaustive(&mut self, followers: usize, actions: usize) -> Result<(), PlanError> {
        let mut joint: Joint = smallvec::smallvec![0; followers];
        let mut all = Vec::new();
        // The least first-pass upper bound: the best action costs at most this.
        let mut best_upper = f64::INFINITY;
        'enumerate: loop {
            let root = self.get(&joint, Some(f64::NEG_INFINITY))?;
            best_upper = best_upper.min(root.upper);
            all.push((root.lower, joint.clone()));
            // Increment the last digit first: lexicographic order.
            let mut f = followers;
            loop {
                if f == 0 {
                    break 'enumerate;
                }
                f -= 1;
                joint[f] += 1;
                if joint[f] < actions {
                    break;
                }
                joint[f] = 0;
            }
        }
        all.sort_by(|x, y| x.0.total_cmp(&y.0).then_with(|| x.1.cmp(&y.1)));
        for (lower, joint) in all {
            if beyond(lower, best_upper) {
                break;
            }
            let estimate = self.get(&joint, Some(best_upper))?;
            if !estimate.pruned {
                best_upper = best_upper.min(estimate.upper);
            }
        }
        Ok(())
    }

    /// Coordinate descent (iterated best response): each follower in robot order moves to
    /// its best action with the others held, until a sweep changes nothing. A move needs a
    /// strict improvement beyond the tie tolerance; among equally good moves the first
    /// action in order wins.
    pub fn descend(&mut self, start: &[usize], actions: usize) -> Result<Vec<usize>, PlanError> {
        let mut current = start.to_vec();
        let mut current_cost = self.get(&current, None)?;
        for _ in 0..MAX_SWEEPS {
            let mut changed = false;
            for f in 0..current.len() {
                let mut best = (current[f], current_cost);
                for a in 0..actions {
                    let mut candidate = current.clone();
                    candidate[f] = a;
                    // Refined only until it is known not to beat the best so far.
                    let estimate = self.get(&candidate, Some(best.1.upper))?;
                    let cost = estimate.expected;
                    if !estimate.pruned && cost < best.1.expected && !ties(cost, best.1.expected) {
                        best = (a, estimate);
                    }
                }
                if best.0 != current[f] {
                    current[f] = best.0;
                    current_cost = best.1;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        Ok(current)
    }
}

/// The chosen joint action among the evaluated ones, and how many tied with it. Pruned
/// estimates are left out: their lower bound is beyond a final estimate's upper bound.
pub fn choose(seen: &BTreeMap<Joint, CostEstimate>, tie_break: TieBreak) -> (Vec<usize>, u32) {
    let min = seen
        .values()
        .filter(|e| !e.pruned)
        .map(|e| e.expected)
        .fold(f64::INFINITY, f64::min);
    let mut tied: Vec<&Joint> = seen
        .iter()
        .filter(|(_, e)| !e.pruned && ties(e.expected, min))
        .map(|(k, _)| k)
        .collect();
    tied.sort(); // enumeration order
    let pick = match tie_break {
        TieBreak::First => 0,
        TieBreak::Random { seed } => ChaCha8Rng::seed_from_u64(seed).random_range(0..tied.len()),
    };
    (tied[pick].to_vec(), tied.len() as u32)
}
