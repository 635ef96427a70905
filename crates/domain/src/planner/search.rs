//! Joint-action search: exhaustive in enumeration order, or coordinate descent.
//!
//! Enumeration order: lexicographic over the followers in robot order (the first follower
//! is the most significant digit), each follower's actions in the given order. With the
//! default actions, "all North" comes first and "all Stay" last. Followers may have
//! different numbers of actions (`radix[f]` for follower f): a mixed-radix count.
//!
//! Ties are decided by [`super::outcome`]'s tolerance; [`choose`] breaks them.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smallvec::SmallVec;

use super::outcome::{CostEstimate, PlanError, beyond, ties};
use super::problem::TieBreak;

/// Most coordinate-descent sweeps over the followers per seed.
pub(super) const MAX_SWEEPS: usize = 32;

/// A joint action (one action index per follower) as a memo key: inline up to four
/// followers, so a search of a small team allocates no key per action.
pub(super) type Joint = SmallVec<[usize; 4]>;

/// Most joint actions given a dense slot each (the service's action budget is at most 15,625).
pub(super) const DENSE_MAX_SLOTS: usize = 1 << 16;

/// The estimates evaluated so far, by joint action.
pub(super) enum Seen {
    /// Every joint action has a slot, in enumeration order (slot = the joint action read as
    /// a mixed-radix number, digit f in base `radix[f]`, first follower most significant): for the exhaustive
    /// search, which visits them all, index arithmetic instead of a tree of keys (measured:
    /// the tree's inserts were 2.5 % of a paper-team plan's server CPU).
    Dense {
        radix: Vec<usize>,
        slots: Vec<Option<CostEstimate>>,
        filled: usize,
    },
    /// The joint actions a descent visits, a vanishing part of all of them.
    Sparse(BTreeMap<Joint, CostEstimate>),
}

impl Seen {
    fn slot(radix: &[usize], joint: &[usize]) -> usize {
        joint
            .iter()
            .zip(radix)
            .fold(0, |slot, (&a, &base)| slot * base + a)
    }

    pub(super) fn get(&self, joint: &[usize]) -> Option<&CostEstimate> {
        match self {
            Seen::Dense { radix, slots, .. } => slots[Self::slot(radix, joint)].as_ref(),
            Seen::Sparse(map) => map.get(joint),
        }
    }

    fn insert(&mut self, joint: &[usize], estimate: CostEstimate) {
        match self {
            Seen::Dense {
                radix,
                slots,
                filled,
            } => {
                let slot = &mut slots[Self::slot(radix, joint)];
                *filled += usize::from(slot.is_none());
                *slot = Some(estimate);
            }
            Seen::Sparse(map) => {
                map.insert(Joint::from_slice(joint), estimate);
            }
        }
    }

    /// Joint actions evaluated.
    pub(super) fn len(&self) -> usize {
        match self {
            Seen::Dense { filled, .. } => *filled,
            Seen::Sparse(map) => map.len(),
        }
    }

    /// Every evaluated estimate, in enumeration order.
    pub(super) fn estimates(&self) -> Box<dyn Iterator<Item = &CostEstimate> + '_> {
        match self {
            Seen::Dense { slots, .. } => Box::new(slots.iter().flatten()),
            Seen::Sparse(map) => Box::new(map.values()),
        }
    }

    /// Every evaluated joint action and its estimate, in enumeration order.
    pub(super) fn iter(&self) -> Box<dyn Iterator<Item = (Joint, &CostEstimate)> + '_> {
        match self {
            Seen::Dense { radix, slots, .. } => {
                let radix = &radix[..];
                Box::new(
                    slots
                        .iter()
                        .enumerate()
                        .filter_map(move |(slot, estimate)| {
                            let estimate = estimate.as_ref()?;
                            let mut joint: Joint = smallvec::smallvec![0; radix.len()];
                            let mut rest = slot;
                            for (a, &base) in joint.iter_mut().zip(radix).rev() {
                                *a = rest % base;
                                rest /= base;
                            }
                            Some((joint, estimate))
                        }),
                )
            }
            Seen::Sparse(map) => Box::new(map.iter().map(|(joint, e)| (joint.clone(), e))),
        }
    }
}

/// Evaluates joint actions (memoised), in any order. The evaluator gets a bar: it may stop
/// refining (a `pruned` estimate) once the action's lower bound is [`beyond`] it; and the
/// followers whose moves are being tried (`movers`, empty if none): candidates with the same
/// movers and the same other actions may share work. Shared work may make an estimate's
/// upper bound depend on the movers it was first priced for; the memo keeps that first
/// answer (deterministic, and rigorous either way).
pub(super) struct Memo<F> {
    pub evaluate: F,
    pub seen: Seen,
    /// The planning-time budget's end: no new joint action is evaluated after it (at least
    /// one always is, so that there is an answer).
    pub stop_at: Option<Instant>,
    /// The search stopped because the budget ran out.
    pub out_of_time: bool,
}

impl<F> Memo<F>
where
    F: FnMut(&[usize], Option<f64>, &[usize]) -> Result<CostEstimate, PlanError>,
{
    /// For a search that visits few of the joint actions.
    pub(super) fn new(evaluate: F) -> Self {
        Self {
            evaluate,
            seen: Seen::Sparse(BTreeMap::new()),
            stop_at: None,
            out_of_time: false,
        }
    }

    /// For the exhaustive search over all Π radix[f] joint actions: dense up to
    /// [`DENSE_MAX_SLOTS`] of them (a few MB), sparse beyond (the action budget of a direct
    /// caller may allow more than should be allocated at once).
    pub(super) fn for_exhaustive(evaluate: F, radix: &[usize]) -> Self {
        let total = joint_count(radix).filter(|&total| total <= DENSE_MAX_SLOTS);
        let Some(total) = total else {
            return Self::new(evaluate);
        };
        Self {
            evaluate,
            seen: Seen::Dense {
                radix: radix.to_vec(),
                slots: vec![None; total],
                filled: 0,
            },
            stop_at: None,
            out_of_time: false,
        }
    }

    /// Stops the search at the planning-time budget's end.
    pub(super) fn until(mut self, stop_at: Option<Instant>) -> Self {
        self.stop_at = stop_at;
        self
    }

    /// The budget has run out (and something has been evaluated): the search stops here.
    fn time_is_up(&mut self) -> bool {
        if !self.out_of_time
            && self.seen.len() > 0
            && self.stop_at.is_some_and(|at| Instant::now() >= at)
        {
            self.out_of_time = true;
        }
        self.out_of_time
    }

    /// The estimate of `joint`, refined at least until it is final or beyond `bar`
    /// (`None`: final), tried as a move of `movers`.
    pub(super) fn get(
        &mut self,
        joint: &[usize],
        bar: Option<f64>,
        movers: &[usize],
    ) -> Result<CostEstimate, PlanError> {
        if let Some(hit) = self.seen.get(joint) {
            // A pruned estimate only answers a question it already settles.
            if !hit.pruned || bar.is_some_and(|b| beyond(hit.lower, b)) {
                return Ok(*hit);
            }
        }
        let fresh = (self.evaluate)(joint, bar, movers)?;
        self.seen.insert(joint, fresh);
        Ok(fresh)
    }

    /// Every joint action: first each one's cheapest bounds (the evaluator's answer to a bar
    /// of −∞: Jensen's lower bound in the planner), then in order of lower bound each
    /// one is refined against the best upper bound so far; once a lower bound is beyond it,
    /// no later action (larger lower bound) can beat or tie the best and the rest stay
    /// pruned. Safe for the argmin and for the tie set (overlapping intervals are refined).
    pub(super) fn exhaustive(&mut self, radix: &[usize]) -> Result<(), PlanError> {
        let followers = radix.len();
        let mut joint: Joint = smallvec::smallvec![0; followers];
        // The least first-pass upper bound: the best action costs at most this.
        let mut best_upper = f64::INFINITY;
        'enumerate: loop {
            if self.time_is_up() {
                return Ok(());
            }
            let root = self.get(&joint, Some(f64::NEG_INFINITY), &[])?;
            best_upper = best_upper.min(root.upper);
            // Increment the last digit first: lexicographic order.
            let mut f = followers;
            loop {
                if f == 0 {
                    break 'enumerate;
                }
                f -= 1;
                joint[f] += 1;
                if joint[f] < radix[f] {
                    break;
                }
                joint[f] = 0;
            }
        }
        // A final (unpruned) estimate is never refined again: when every first answer is
        // final (the shared state table's are), the second pass would only look them up.
        if self.seen.estimates().all(|e| !e.pruned) {
            return Ok(());
        }
        // The first answers are what the memo holds now.
        let mut all: Vec<(f64, Joint)> = self.seen.iter().map(|(j, e)| (e.lower, j)).collect();
        all.sort_by(|x, y| x.0.total_cmp(&y.0).then_with(|| x.1.cmp(&y.1)));
        for (lower, joint) in all {
            if beyond(lower, best_upper) || self.time_is_up() {
                break;
            }
            let estimate = self.get(&joint, Some(best_upper), &[])?;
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
    pub(super) fn descend(
        &mut self,
        start: &[usize],
        radix: &[usize],
    ) -> Result<Vec<usize>, PlanError> {
        let mut current = start.to_vec();
        let mut current_cost = self.get(&current, None, &[])?;
        for _ in 0..MAX_SWEEPS {
            let mut changed = false;
            for f in 0..current.len() {
                let mut best = (current[f], current_cost);
                for a in 0..radix[f] {
                    if self.time_is_up() {
                        return Ok(current);
                    }
                    let mut candidate = current.clone();
                    candidate[f] = a;
                    // Refined only until it is known not to beat the best so far.
                    let estimate = self.get(&candidate, Some(best.1.upper), &[f])?;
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

/// Pairs of followers `(f, g)`, f < g, nearest first (by their mean positions): the pairs
/// most likely to have to move together come first in [`Memo::polish_pairs`].
pub(super) fn pairs_nearest_first(positions: &[nalgebra::Vector2<f64>]) -> Vec<(usize, usize)> {
    let mut pairs: Vec<(f64, usize, usize)> = (0..positions.len())
        .flat_map(|f| (f + 1..positions.len()).map(move |g| (f, g)))
        .map(|(f, g)| ((positions[f] - positions[g]).norm(), f, g))
        .collect();
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    pairs.into_iter().map(|(_, f, g)| (f, g)).collect()
}

impl<F> Memo<F>
where
    F: FnMut(&[usize], Option<f64>, &[usize]) -> Result<CostEstimate, PlanError>,
{
    /// Pairwise moves from `start` (a coordinate-descent optimum): two followers change action
    /// at once, which no single best response finds when they must move together (a relay
    /// pair that only helps when both close in). The pairs in the given order; each candidate
    /// is refined only until it is known not to beat the current action (most are settled by
    /// their cheapest bound); a strict improvement moves there and descends again. Stops when
    /// a pass over the pairs improves nothing, or after `budget` new evaluations.
    pub(super) fn polish_pairs(
        &mut self,
        start: &[usize],
        radix: &[usize],
        pairs: &[(usize, usize)],
        budget: usize,
    ) -> Result<Vec<usize>, PlanError> {
        let mut current = start.to_vec();
        let mut current_cost = self.get(&current, None, &[])?;
        let limit = self.seen.len().saturating_add(budget);
        loop {
            let mut improved = false;
            for &(f, g) in pairs {
                let (held_f, held_g) = (current[f], current[g]);
                'pair: for a in (0..radix[f]).filter(|&a| a != held_f) {
                    for b in (0..radix[g]).filter(|&b| b != held_g) {
                        if self.seen.len() >= limit || self.time_is_up() {
                            return Ok(current);
                        }
                        let mut candidate = current.clone();
                        candidate[f] = a;
                        candidate[g] = b;
                        let estimate = self.get(&candidate, Some(current_cost.upper), &[f, g])?;
                        let cost = estimate.expected;
                        if !estimate.pruned
                            && cost < current_cost.expected
                            && !ties(cost, current_cost.expected)
                        {
                            current = self.descend(&candidate, radix)?;
                            current_cost = self.get(&current, None, &[])?;
                            improved = true;
                            break 'pair;
                        }
                    }
                }
            }
            if !improved {
                return Ok(current);
            }
        }
    }
}

/// Π radix[f], the number of joint actions (`None` past `usize`).
pub(super) fn joint_count(radix: &[usize]) -> Option<usize> {
    radix
        .iter()
        .try_fold(1usize, |total, &base| total.checked_mul(base))
}

/// The chosen joint action among the evaluated ones, its estimate, and how many tied with
/// it. Pruned estimates are left out: their lower bound is beyond a final estimate's upper
/// bound.
pub(super) fn choose(seen: &Seen, tie_break: TieBreak) -> (Vec<usize>, CostEstimate, u32) {
    // A search cut short by its time budget may hold pruned estimates only (the exhaustive
    // search's first pass): then the choice is among them, by their estimates.
    let final_only = seen.estimates().any(|e| !e.pruned);
    let candidate = |e: &CostEstimate| !(final_only && e.pruned);
    let min = seen
        .estimates()
        .filter(|e| candidate(e))
        .map(|e| e.expected)
        .fold(f64::INFINITY, f64::min);
    // `iter` is in enumeration order.
    let tied: Vec<(Joint, CostEstimate)> = seen
        .iter()
        .filter(|(_, e)| candidate(e) && ties(e.expected, min))
        .map(|(k, e)| (k, *e))
        .collect();
    let pick = match tie_break {
        TieBreak::First => 0,
        TieBreak::Random { seed } => ChaCha8Rng::seed_from_u64(seed).random_range(0..tied.len()),
    };
    let (joint, estimate) = &tied[pick];
    (joint.to_vec(), *estimate, tied.len() as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(expected: f64) -> CostEstimate {
        CostEstimate::exact(expected, 1)
    }

    /// A cost with ties: three followers, three actions, cost depends on the action sum only.
    fn cost(joint: &[usize]) -> Result<CostEstimate, PlanError> {
        let sum: usize = joint.iter().sum();
        Ok(estimate((sum as f64 - 3.0).abs()))
    }

    #[test]
    fn dense_and_sparse_memos_agree_on_order_choice_and_ties() {
        let mut dense = Memo::for_exhaustive(|j: &[usize], _, _: &[usize]| cost(j), &[3, 3, 3]);
        let mut sparse = Memo::new(|j: &[usize], _, _: &[usize]| cost(j));
        assert!(matches!(dense.seen, Seen::Dense { .. }));
        // The sparse memo is filled in reverse order: its iteration must not depend on it.
        let mut all = Vec::new();
        dense.exhaustive(&[3, 3, 3]).unwrap();
        for (joint, _) in dense.seen.iter() {
            all.push(joint);
        }
        for joint in all.iter().rev() {
            sparse.get(joint, None, &[]).unwrap();
        }
        assert_eq!(dense.seen.len(), 27);
        assert_eq!(sparse.seen.len(), 27);
        let dense_order: Vec<_> = dense.seen.iter().map(|(j, e)| (j, *e)).collect();
        let sparse_order: Vec<_> = sparse.seen.iter().map(|(j, e)| (j, *e)).collect();
        assert_eq!(dense_order, sparse_order);
        // Enumeration order: lexicographic, first follower most significant.
        assert_eq!(dense_order[0].0.as_slice(), &[0, 0, 0]);
        assert_eq!(dense_order[5].0.as_slice(), &[0, 1, 2]);
        assert_eq!(dense_order[26].0.as_slice(), &[2, 2, 2]);
        for tie_break in [TieBreak::First, TieBreak::Random { seed: 7 }] {
            let (a, b) = (
                choose(&dense.seen, tie_break),
                choose(&sparse.seen, tie_break),
            );
            assert_eq!(a, b);
        }
        // Sum 3 over three actions in {0, 1, 2}: 7 tied joint actions, the first is (0, 1, 2).
        let (first, best, tied) = choose(&dense.seen, TieBreak::First);
        assert_eq!((first, best.expected, tied), (vec![0, 1, 2], 0.0, 7));
    }

    /// Two followers who only help when both move (a relay pair): from (0, 0) every single
    /// move is worse, so the descent stays; the pairwise pass finds (1, 1), then descends from
    /// it to the optimum (1, 2), and respects its evaluation budget.
    #[test]
    fn pairwise_moves_find_what_single_moves_cannot() {
        let relay = |j: &[usize], _: Option<f64>, _: &[usize]| {
            Ok(estimate(match (j[0], j[1]) {
                (0, 0) => 1.0,
                (1, 1) => 0.5,
                (1, 2) => 0.25,
                _ => 2.0,
            }))
        };
        let mut memo = Memo::new(relay);
        assert_eq!(memo.descend(&[0, 0], &[3, 3]).unwrap(), vec![0, 0]);
        let polished = memo.polish_pairs(&[0, 0], &[3, 3], &[(0, 1)], 100).unwrap();
        assert_eq!(polished, vec![1, 2]);
        assert_eq!(choose(&memo.seen, TieBreak::First).0, vec![1, 2]);
        // With no new evaluation allowed, the start stays.
        let mut memo = Memo::new(relay);
        memo.descend(&[0, 0], &[3, 3]).unwrap();
        assert_eq!(
            memo.polish_pairs(&[0, 0], &[3, 3], &[(0, 1)], 0).unwrap(),
            vec![0, 0]
        );
    }

    #[test]
    fn pairs_are_nearest_first() {
        use nalgebra::Vector2;
        let positions = [
            Vector2::new(0.0, 0.0),
            Vector2::new(10.0, 0.0),
            Vector2::new(1.0, 0.0),
        ];
        assert_eq!(
            pairs_nearest_first(&positions),
            vec![(0, 2), (1, 2), (0, 1)]
        );
    }

    #[test]
    fn too_many_joint_actions_for_dense_slots_fall_back_to_a_map() {
        let memo = Memo::for_exhaustive(|j: &[usize], _, _: &[usize]| cost(j), &[2; 17]);
        assert!(matches!(memo.seen, Seen::Sparse(_)));
        let memo = Memo::for_exhaustive(|j: &[usize], _, _: &[usize]| cost(j), &[25; 64]);
        assert!(matches!(memo.seen, Seen::Sparse(_)));
    }

    /// Followers with 3, 1 and 2 actions: 6 joint actions, each visited once, in
    /// lexicographic order, and the dense and sparse memos agree.
    #[test]
    fn mixed_radix_joint_actions_are_enumerated_once_in_order() {
        let radix = [3, 1, 2];
        let mut dense = Memo::for_exhaustive(|j: &[usize], _, _: &[usize]| cost(j), &radix);
        dense.exhaustive(&radix).unwrap();
        let order: Vec<Vec<usize>> = dense.seen.iter().map(|(j, _)| j.to_vec()).collect();
        assert_eq!(
            order,
            vec![
                vec![0, 0, 0],
                vec![0, 0, 1],
                vec![1, 0, 0],
                vec![1, 0, 1],
                vec![2, 0, 0],
                vec![2, 0, 1]
            ]
        );
        let mut sparse = Memo::new(|j: &[usize], _, _: &[usize]| cost(j));
        let end = sparse.descend(&[0, 0, 0], &radix).unwrap();
        // Descent never leaves the radix: the second follower stays at its only action.
        assert_eq!(end[1], 0);
        assert!(end[0] < 3 && end[2] < 2);
        assert_eq!(joint_count(&radix), Some(6));
    }
}
