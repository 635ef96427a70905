//! Joint-action search: exhaustive in enumeration order, or coordinate descent.
//!
//! Enumeration order: lexicographic over the followers in robot order (the first follower
//! is the most significant digit), each follower's actions in the given order. With the
//! default actions, "all North" comes first and "all Stay" last.
//!
//! Ties: two expected costs tie when |a − b| ≤ 1e-12 · max(|a|, |b|). The A-optimality
//! baseline's ties are exact (identical link sets give bitwise-identical costs); the
//! tolerance only absorbs rounding in the OS-MDP's sums.

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::states::CostEstimate;
use super::{PlanError, TieBreak};

/// Relative tolerance under which two expected costs tie.
pub const TIE_TOLERANCE: f64 = 1e-12;

/// Most coordinate-descent sweeps over the followers per seed.
pub const MAX_SWEEPS: usize = 32;

pub fn ties(a: f64, b: f64) -> bool {
    (a - b).abs() <= TIE_TOLERANCE * a.abs().max(b.abs())
}

/// Evaluates joint actions once each (memoised), in any order.
pub struct Memo<F> {
    pub evaluate: F,
    pub seen: HashMap<Vec<usize>, CostEstimate>,
}

impl<F> Memo<F>
where
    F: FnMut(&[usize]) -> Result<CostEstimate, PlanError>,
{
    pub fn new(evaluate: F) -> Self {
        Self {
            evaluate,
            seen: HashMap::new(),
        }
    }

    pub fn get(&mut self, joint: &[usize]) -> Result<CostEstimate, PlanError> {
        if let Some(hit) = self.seen.get(joint) {
            return Ok(*hit);
        }
        let fresh = (self.evaluate)(joint)?;
        self.seen.insert(joint.to_vec(), fresh);
        Ok(fresh)
    }

    /// Every joint action in enumeration order.
    pub fn exhaustive(&mut self, followers: usize, actions: usize) -> Result<(), PlanError> {
        let mut joint = vec![0usize; followers];
        loop {
            self.get(&joint)?;
            // Increment the last digit first: lexicographic order.
            let mut f = followers;
            loop {
                if f == 0 {
                    return Ok(());
                }
                f -= 1;
                joint[f] += 1;
                if joint[f] < actions {
                    break;
                }
                joint[f] = 0;
            }
        }
    }

    /// Coordinate descent (iterated best response): each follower in robot order moves to
    /// its best action with the others held, until a sweep changes nothing. A move needs a
    /// strict improvement beyond the tie tolerance; among equally good moves the first
    /// action in order wins.
    pub fn descend(&mut self, start: &[usize], actions: usize) -> Result<Vec<usize>, PlanError> {
        let mut current = start.to_vec();
        let mut current_cost = self.get(&current)?.expected;
        for _ in 0..MAX_SWEEPS {
            let mut changed = false;
            for f in 0..current.len() {
                let mut best = (current[f], current_cost);
                for a in 0..actions {
                    let mut candidate = current.clone();
                    candidate[f] = a;
                    let cost = self.get(&candidate)?.expected;
                    if cost < best.1 && !ties(cost, best.1) {
                        best = (a, cost);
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

/// The chosen joint action among the evaluated ones, and how many tied with it.
pub fn choose(seen: &HashMap<Vec<usize>, CostEstimate>, tie_break: TieBreak) -> (Vec<usize>, u32) {
    let min = seen
        .values()
        .map(|e| e.expected)
        .fold(f64::INFINITY, f64::min);
    let mut tied: Vec<&Vec<usize>> = seen
        .iter()
        .filter(|(_, e)| ties(e.expected, min))
        .map(|(k, _)| k)
        .collect();
    tied.sort(); // enumeration order
    let pick = match tie_break {
        TieBreak::First => 0,
        TieBreak::Random { seed } => ChaCha8Rng::seed_from_u64(seed).random_range(0..tied.len()),
    };
    (tied[pick].clone(), tied.len() as u32)
}
