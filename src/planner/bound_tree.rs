//! Branch and bound over the uncertain links' states: rigorous bounds per subtree.
//!
//! A tree node fixes the states of the first `depth` links of the branching order; its mass
//! is the product of those links' state probabilities. Every other link (the node's
//! *remaining* links R, including the ε-links that are never branched on) is bounded:
//!
//! - **Lower (Jensen).** The cost f(Λ) = tr(E_Lᵀ Λ⁻¹ E_L) is convex in the information
//!   matrix Λ (Λ ↦ Λ⁻¹ is operator convex on positive definite matrices) and Λ is affine in
//!   the links' indicator variables, so E[f | node] ≥ f(Λ_F + Σ_R p_l J_l), J_l = HᵀR⁻¹H.
//! - **Upper (monotone chains).** More links never increase f. Sort the remaining likely
//!   links A (p ≥ ½) by p descending and split the probability space by the first absent
//!   one: on "A₁..A_{i−1} present, A_i absent" the cost is ≤ f(Λ_F + J(A_{<i})). On "all of
//!   A present" split again by the first *present* unlikely link B_j (B by p descending):
//!   cost ≤ f(Λ_F + J(A) + J_j); if none is present the state is exactly F + A. The events
//!   partition the space, so the sum of probability × bound is a rigorous upper bound.
//!
//! The tree is refined best-first: the leaf with the largest mass × (upper − lower) is split
//! on its next link until Σ mass·(upper − lower) ≤ the target, the node budget is reached,
//! or (pruning) the lower bound already exceeds a caller's bar. The point estimate is
//! Σ mass × Jensen value (the lower bound: the Jensen gap is second order in the remaining
//! links' spread, the chains' slack first order).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::{DMatrix, Matrix2};

use super::PlanError;
use crate::cancel::Cancel;
use crate::measurement::LinkJacobian;

/// One link that carries information and has non-zero probability.
pub(super) struct TreeLink {
    pub jacobian: LinkJacobian,
    /// Cᵀ R⁻¹ C, added at the (a,a), (b,b), −(a,b), −(b,a) blocks.
    pub information: Matrix2<f64>,
    pub probability: f64,
    /// Position in the branching order, `usize::MAX` if never branched on (ε-link).
    pub rank: usize,
}

/// What the tree needs besides its links.
pub(super) struct TreeProblem<'a> {
    /// Prior information plus the links certainly present (p = 1).
    pub base: DMatrix<f64>,
    pub leader_coords: &'a [usize],
    pub links: Vec<TreeLink>,
    /// Link indices (into `links`) in branching order.
    pub order: Vec<usize>,
}

/// Where refinement stopped.
pub(super) struct TreeResult {
    pub lower: f64,
    pub upper: f64,
    pub estimate: f64,
    pub nodes: u64,
    /// Every leaf has all branchable links fixed.
    pub complete: bool,
    /// Mass of the leaves with branchable links left, plus the ε-links' deviation mass.
    pub unexplored_mass: f64,
    /// Stopped because the lower bound exceeded the bar.
    pub pruned: bool,
}

/// Stop rules of one refinement.
pub(super) struct Refinement {
    pub target_width: f64,
    pub node_budget: u64,
    pub bar: Option<f64>,
}

struct Node {
    present: Vec<bool>,
    mass: f64,
    lower: f64,
    upper: f64,
}

/// Max-heap key: mass × width, then the node index (deterministic order).
struct Key(f64, usize);
impl PartialEq for Key {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Key {}
impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Key {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0
            .total_cmp(&other.0)
            .then_with(|| other.1.cmp(&self.1))
    }
}

/// Trace of the leaders' block of Λ⁻¹, or `None` if Λ is not positive definite.
pub(super) fn leader_cost(lambda: DMatrix<f64>, leader_coords: &[usize]) -> Option<f64> {
    let chol = lambda.cholesky()?;
    let l = chol.l_dirty();
    let d = l.nrows();
    let mut y = vec![0.0; d];
    let mut total = 0.0;
    // (Λ⁻¹)_cc = ‖L⁻¹ e_c‖²: one forward substitution per leader coordinate.
    for &c in leader_coords {
        y.iter_mut().for_each(|v| *v = 0.0);
        for i in c..d {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[(i, k)] * y[k];
            }
            y[i] = s / l[(i, i)];
        }
        total += y[c..].iter().map(|v| v * v).sum::<f64>();
    }
    total.is_finite().then_some(total)
}

impl TreeProblem<'_> {
    fn add(&self, lambda: &mut DMatrix<f64>, link: usize, weight: f64) {
        let t = &self.links[link];
        let j = t.information * weight;
        let a = 2 * t.jacobian.a;
        let mut add = |r: usize, c: usize, m: Matrix2<f64>| {
            let mut view = lambda.fixed_view_mut::<2, 2>(r, c);
            view += m;
        };
        add(a, a, j);
        if let Some(b) = t.jacobian.b {
            let b = 2 * b;
            add(b, b, j);
            add(a, b, -j);
            add(b, a, -j);
        }
    }

    /// Branchable links (rank 0 on entry) by p(1 − p) × their effect at the root: the
    /// leader-trace reduction of adding the link to the Jensen covariance.
    pub fn branching_order(&self) -> Option<Vec<usize>> {
        let mut lambda = self.base.clone();
        for l in 0..self.links.len() {
            self.add(&mut lambda, l, self.links[l].probability);
        }
        let p = lambda.cholesky()?.inverse();
        let mut scored = Vec::new();
        for (l, t) in self.links.iter().enumerate() {
            if t.rank == 0 {
                let q = t.probability * (1.0 - t.probability);
                scored.push((q * self.reduction(&p, &t.jacobian)?, l));
            }
        }
        scored.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        Some(scored.into_iter().map(|(_, l)| l).collect())
    }

    fn remaining(&self, depth: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.links.len()).filter(move |&l| self.links[l].rank >= depth)
    }

    /// The Jensen lower bound and the fixed-gain upper bound of a node (module docs):
    /// with P̄ = (Λ_F + Σ_R p J)⁻¹ and the gains K_l = P̄ H_lᵀ R_l⁻¹ applied to whichever
    /// links are present, E[error covariance] = P̄ + Σ_R p(1−p) K_l H_l P_F H_lᵀ K_lᵀ, and the
    /// optimal posterior of every state is below that linear estimator's error covariance.
    fn jensen_and_gain_upper(
        &self,
        lambda_fixed: &DMatrix<f64>,
        depth: usize,
    ) -> Option<(f64, f64)> {
        let mut lambda = lambda_fixed.clone();
        for l in self.remaining(depth) {
            self.add(&mut lambda, l, self.links[l].probability);
        }
        let d = lambda.nrows();
        let selector = DMatrix::from_fn(d, self.leader_coords.len(), |r, c| {
            if self.leader_coords[c] == r { 1.0 } else { 0.0 }
        });
        let pe = lambda.cholesky()?.solve(&selector); // P̄ E_L
        let lower: f64 = self
            .leader_coords
            .iter()
            .enumerate()
            .map(|(c, &r)| pe[(r, c)])
            .sum();
        let p_fixed = lambda_fixed.clone().cholesky()?.inverse();
        let mut extra = 0.0;
        for l in self.remaining(depth) {
            let t = &self.links[l];
            let q = t.probability * (1.0 - t.probability);
            if q == 0.0 {
                continue;
            }
            let j = &t.jacobian;
            let a = 2 * j.a;
            let block = |r: usize, c: usize| p_fixed.fixed_view::<2, 2>(r, c).into_owned();
            let mut pd = block(a, a);
            if let Some(b) = j.b {
                let b = 2 * b;
                pd += block(b, b) - block(a, b) - block(b, a);
            }
            let (c, r_inv) = if j.rows == 1 {
                (
                    Matrix2::new(j.coeff[(0, 0)], j.coeff[(0, 1)], 0.0, 0.0),
                    Matrix2::new(1.0 / j.noise[(0, 0)], 0.0, 0.0, 0.0),
                )
            } else {
                (j.coeff, j.noise.try_inverse()?)
            };
            let m = r_inv * (c * pd * c.transpose()) * r_inv;
            let mut term = 0.0;
            for col in 0..self.leader_coords.len() {
                let mut v = nalgebra::Vector2::new(pe[(a, col)], pe[(a + 1, col)]);
                if let Some(b) = j.b {
                    v -= nalgebra::Vector2::new(pe[(2 * b, col)], pe[(2 * b + 1, col)]);
                }
                let x = c * v;
                term += x.dot(&(m * x));
            }
            extra += q * term.max(0.0);
        }
        let upper = lower + extra;
        (lower.is_finite() && upper.is_finite()).then_some((lower, upper))
    }

    /// The monotone-chain upper bound of a node (module docs).
    fn chain_upper(&self, lambda_fixed: &DMatrix<f64>, depth: usize) -> Option<f64> {
        let chol = lambda_fixed.clone().cholesky()?;
        let mut p = chol.inverse();
        let trace = |p: &DMatrix<f64>| self.leader_coords.iter().map(|&c| p[(c, c)]).sum::<f64>();
        let mut cost = trace(&p);
        let mut likely: Vec<usize> = self
            .remaining(depth)
            .filter(|&l| self.links[l].probability >= 0.5)
            .collect();
        let mut unlikely: Vec<usize> = self
            .remaining(depth)
            .filter(|&l| self.links[l].probability < 0.5)
            .collect();
        let by_p_desc = |x: &usize, y: &usize| {
            self.links[*y]
                .probability
                .total_cmp(&self.links[*x].probability)
                .then(x.cmp(y))
        };
        likely.sort_by(by_p_desc);
        unlikely.sort_by(by_p_desc);
        let mut upper = 0.0;
        let mut all_present = 1.0;
        for &l in &likely {
            let t = &self.links[l];
            upper += all_present * (1.0 - t.probability) * cost;
            all_present *= t.probability;
            // P ← P − (HP)ᵀ (H P Hᵀ + R)⁻¹ (HP).
            let hp = t.jacobian.times(&p);
            let mut s = t.jacobian.times(&hp.transpose());
            s += t.jacobian.noise_block();
            let gain = s.cholesky()?.solve(&hp);
            p -= hp.transpose() * gain;
            cost = trace(&p);
        }
        // All likely present: split by the first present unlikely link.
        let mut none_present = 1.0;
        let mut tail = 0.0;
        for &l in &unlikely {
            let t = &self.links[l];
            // Below 1e-12 the reduction is not worth computing: cost ≥ cost − reduction.
            let with = if t.probability < 1e-12 {
                cost
            } else {
                cost - self.reduction(&p, &t.jacobian)?
            };
            tail += none_present * t.probability * with;
            none_present *= 1.0 - t.probability;
        }
        tail += none_present * cost;
        upper += all_present * tail;
        upper.is_finite().then_some(upper)
    }

    /// Leader-trace reduction of adding one link to covariance `p`:
    /// Σ_c (HP)_{:,c}ᵀ (H P Hᵀ + R)⁻¹ (HP)_{:,c} over the leader coordinates c, from the
    /// 2×2 blocks of P at the link's two ends (no allocation).
    fn reduction(&self, p: &DMatrix<f64>, j: &LinkJacobian) -> Option<f64> {
        let a = 2 * j.a;
        let block = |r: usize, c: usize| p.fixed_view::<2, 2>(r, c).into_owned();
        let mut pd = block(a, a);
        if let Some(b) = j.b {
            let b = 2 * b;
            pd += block(b, b) - block(a, b) - block(b, a);
        }
        let c = if j.rows == 1 {
            Matrix2::new(j.coeff[(0, 0)], j.coeff[(0, 1)], 0.0, 0.0)
        } else {
            j.coeff
        };
        let mut s = c * pd * c.transpose() + j.noise;
        if j.rows == 1 {
            // Unused second row: identity keeps S invertible and adds nothing.
            s[(0, 1)] = 0.0;
            s[(1, 0)] = 0.0;
            s[(1, 1)] = 1.0;
        }
        let s_inv = s.try_inverse()?;
        let mut total = 0.0;
        for &col in self.leader_coords {
            let mut v = nalgebra::Vector2::new(p[(a, col)], p[(a + 1, col)]);
            if let Some(b) = j.b {
                v -= nalgebra::Vector2::new(p[(2 * b, col)], p[(2 * b + 1, col)]);
            }
            let hp = c * v;
            total += hp.dot(&(s_inv * hp));
        }
        total.is_finite().then_some(total.max(0.0))
    }

    fn evaluate(&self, present: &[bool]) -> Option<(f64, f64)> {
        let depth = present.len();
        let mut lambda = self.base.clone();
        for (i, &on) in present.iter().enumerate() {
            if on {
                self.add(&mut lambda, self.order[i], 1.0);
            }
        }
        if self.remaining(depth).next().is_none() {
            let exact = leader_cost(lambda, self.leader_coords)?;
            return Some((exact, exact));
        }
        let (lower, gain_upper) = self.jensen_and_gain_upper(&lambda, depth)?;
        let upper = gain_upper.min(self.chain_upper(&lambda, depth)?);
        Some((lower, upper.max(lower)))
    }

    /// Refines the tree from its root; `None` on a numerical failure (caller falls back).
    pub fn refine(
        &self,
        rules: &Refinement,
        cancel: &Cancel,
    ) -> Result<Option<TreeResult>, PlanError> {
        let branchable = self.order.len();
        let Some((lower, upper)) = self.evaluate(&[]) else {
            return Ok(None);
        };
        let mut nodes = vec![Node {
            present: Vec::new(),
            mass: 1.0,
            lower,
            upper,
        }];
        let mut evaluated = 1u64;
        let mut heap = BinaryHeap::new();
        if branchable > 0 {
            heap.push(Key(upper - lower, 0));
        }
        let (mut sum_lower, mut sum_upper) = (lower, upper);
        let mut pruned = false;
        // A target below the running sums' rounding means "expand completely".
        let exhaust = rules.target_width <= 1e-14 * upper.abs();
        loop {
            if !exhaust && sum_upper - sum_lower <= rules.target_width {
                break;
            }
            if let Some(bar) = rules.bar
                && sum_lower > bar
                && !super::search::ties(sum_lower, bar)
            {
                pruned = true;
                break;
            }
            if evaluated + 2 > rules.node_budget.max(1) {
                break;
            }
            let Some(Key(_, index)) = heap.pop() else {
                break;
            };
            if evaluated % 64 == 1 {
                cancel.check()?;
            }
            let parent = std::mem::replace(
                &mut nodes[index],
                Node {
                    present: Vec::new(),
                    mass: 0.0,
                    lower: 0.0,
                    upper: 0.0,
                },
            );
            sum_lower -= parent.mass * parent.lower;
            sum_upper -= parent.mass * parent.upper;
            let link = &self.links[self.order[parent.present.len()]];
            for on in [true, false] {
                let mut present = parent.present.clone();
                present.push(on);
                let Some((lower, upper)) = self.evaluate(&present) else {
                    return Ok(None);
                };
                let p = if on {
                    link.probability
                } else {
                    1.0 - link.probability
                };
                let mass = parent.mass * p;
                sum_lower += mass * lower;
                sum_upper += mass * upper;
                if present.len() < branchable {
                    heap.push(Key(mass * (upper - lower), nodes.len()));
                }
                nodes.push(Node {
                    present,
                    mass,
                    lower,
                    upper,
                });
            }
            evaluated += 2;
        }
        // Final sums over the leaves (the running sums drift by rounding).
        let eps_keep: f64 = self
            .links
            .iter()
            .filter(|t| t.rank == usize::MAX)
            .map(|t| t.probability.max(1.0 - t.probability))
            .product();
        let (mut lower, mut upper, mut unexplored) = (0.0, 0.0, 0.0);
        let mut complete = true;
        for n in nodes.iter().filter(|n| n.mass > 0.0) {
            lower += n.mass * n.lower;
            upper += n.mass * n.upper;
            if n.present.len() < branchable {
                complete = false;
                unexplored += n.mass;
            } else {
                unexplored += n.mass * (1.0 - eps_keep);
            }
        }
        let upper = upper.max(lower);
        Ok(Some(TreeResult {
            lower,
            upper,
            estimate: lower,
            nodes: evaluated,
            complete,
            unexplored_mass: unexplored.clamp(0.0, 1.0),
            pruned,
        }))
    }
}
