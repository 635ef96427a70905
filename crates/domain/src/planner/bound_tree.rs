//! Branch and bound over the uncertain links' states: rigorous bounds per subtree.
//!
//! A tree node fixes the states of some uncertain links; its mass is the product of those
//! links' state probabilities. Every other link (the node's *remaining* links R, including
//! the ε-links that are never branched on) is bounded in closed form. With Λ_F the node's
//! information (prior, certain links, fixed-present links), J_l = H_lᵀR_l⁻¹H_l,
//! f(Λ) = tr(E_Lᵀ Λ⁻¹ E_L) (the leaders' trace, eq. 19), v_l = p_l(1 − p_l) and
//! Λ̄ = Λ_F + Σ_R p_l J_l the mean information:
//!
//! - **Lower (second order).** For Λ = Λ̄ + Δ, Δ = Σ_R (b_l − p_l) J_l, the exact identity
//!   Λ⁻¹ = Λ̄⁻¹ − Λ̄⁻¹ΔΛ̄⁻¹ + Λ̄⁻¹ΔΛ⁻¹ΔΛ̄⁻¹ holds. The middle term has zero mean; every
//!   state has Λ ≤ Λ_hi = Λ_F + Σ_R J_l, so Λ⁻¹ ≥ Λ_hi⁻¹ and, with independent links
//!   (eq. 18), E[f | node] ≥ f(Λ̄) + Σ_R v_l tr(E_Lᵀ Λ̄⁻¹ J_l Λ_hi⁻¹ J_l Λ̄⁻¹ E_L). This is
//!   the Jensen bound f(Λ̄) (convexity) plus a non-negative second-order term.
//! - **Upper (sequential fixed gains).** The posterior of every state is the best linear
//!   estimate, so its covariance is below that of any estimator whose gains are fixed in
//!   advance. The remaining links in order of p descending, each applied if present with
//!   the Kalman gain of the expected covariance so far, give an expected error covariance
//!   in closed form ([`TreeProblem::sequential_upper`]): E[f | node] ≤ its leaders' trace,
//!   exact when every remaining link is certain. A descent's screened candidates take the
//!   moved followers' links last and share the run over the others
//!   ([`TreeProblem::share_root_prefix`]). (Gains fixed once for all links, with the
//!   noise inflated by Λ_F⁻¹, and the second-order identity with Λ⁻¹ ≤ Λ_F⁻¹ are valid too
//!   and cost no d² update per link, but at the root of a 48-node fleet layout they were
//!   1.5–1.7× and 3.5–4× the lower bound, where this one was 4–12 % above it.)
//! - **Estimate.** The second-order Taylor value, f(Λ̄) + Σ_R v_l tr(E_Lᵀ Λ̄⁻¹ J_l Λ̄⁻¹
//!   J_l Λ̄⁻¹ E_L), clamped into [lower, upper].
//!
//! The three second-order sums differ only in the middle matrix (Λ_hi⁻¹, Λ̄⁻¹, Λ_F⁻¹), and
//! their per-link difference (term with Λ_F⁻¹ − term with Λ_hi⁻¹) times √v_l says how much
//! of the node's width link l causes: each node is split on its own widest branchable link.
//!
//! The tree is refined best-first: the leaf with the largest mass × (upper − lower) is split
//! until Σ mass·(upper − lower) ≤ the target, the node budget is reached, no leaf can be
//! split, or (pruning) the lower bound already exceeds a caller's bar.
//!
//! **One tree per leader.** The cost is a sum over leaders, E(Σ_i f_i) = Σ_i E(f_i), so
//! each leader's trace f_i can have a tree of its own, and the bounds add up. A leader's
//! width comes mostly from the few uncertain links near it, while a tree over the whole trace
//! has to branch on every leader's links at once. So a refinement (not a screened root)
//! grows one tree per leader when there are several, with one best-first heap over all
//! their leaves and one node budget. Each tree is *local*: the robots within
//! [`MIN_NEIGHBOURHOOD_HOPS`] branchable links of its leader, in their own coordinates. The
//! links outside enter once, in closed form: at their mean in the lower bound's base
//! (Jensen over them, then the Schur complement onto the neighbourhood), and through the
//! sequential bound in the upper bound's start (a fixed-gain estimator may take its links
//! in any order). A local leaf therefore bounds rather than being exact, and what the
//! outside links lose no branching wins back: a neighbourhood grows hop by hop while its
//! root's lower bound is further below the whole team's than [`OUTSIDE_SHARE`] of the
//! leader's part of the interval the refinement aims at. On the 48-node fleet layouts
//! (8 leaders, ~200 uncertain links), 512 nodes gave a range-model interval of 1.25 %
//! (0.96 % with every tree over the whole team) instead of 5.1 % for one tree
//! (docs/planner.md).

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::Instant;

use nalgebra::{DMatrix, Matrix2, Vector2};

use super::kalman::{CovarianceUpdate, leader_cost, relative_block, spd_inverse};
use super::outcome::{PlanError, beyond, within};
use crate::cancel::Cancel;
use crate::measurement::LinkJacobian;

/// One link that carries information and has a probability strictly inside (0, 1).
#[derive(Clone)]
pub(super) struct TreeLink {
    pub jacobian: LinkJacobian,
    /// Cᵀ R⁻¹ C, added at the (a,a), (b,b), −(a,b), −(b,a) blocks.
    pub information: Matrix2<f64>,
    pub probability: f64,
    /// May be branched on (false: an ε-link, always bounded).
    pub branchable: bool,
}

impl TreeLink {
    /// The relative block of the lower bound's middle matrix (Λ̄ + (1 − 2p) J_l)⁻¹ from
    /// S, that of Λ̄⁻¹: S (I + c J S)⁻¹ with c = 1 − 2p (Woodbury). `None` if singular.
    fn lower_middle(&self, s_mean: Matrix2<f64>) -> Option<Matrix2<f64>> {
        let c = 1.0 - 2.0 * self.probability;
        let inflate = Matrix2::identity() + self.information * s_mean * c;
        Some(s_mean * inflate.try_inverse()?)
    }
}

/// What the tree needs besides its links.
pub(super) struct TreeProblem {
    /// Prior information plus the links certainly present (p = 1); of a leader's local
    /// problem, its neighbourhood's information with every outside link at its mean.
    base: DMatrix<f64>,
    /// The coordinates whose trace is the cost.
    leader_coords: Vec<usize>,
    links: Vec<TreeLink>,
    /// The sequential upper bound's order: links with p ≥ [`SEQUENTIAL_MIN_PROBABILITY`] by
    /// p descending (ties by index), the same for every node; a shared root's moved links
    /// last ([`Self::share_root_prefix`]).
    sequence: Vec<usize>,
    /// base⁻¹: a node's Λ_F⁻¹ follows from it by one Kalman update per fixed-present link.
    /// Of a local problem, the sequential bound's covariance after the outside links: where
    /// the upper bound starts (no longer base⁻¹).
    base_inverse: DMatrix<f64>,
    /// Π max(p, 1 − p) over the links a local problem leaves outside (1: none).
    outside_keep: f64,
    /// A leader's local problem: its leaves bound the outside links instead of being exact.
    local: bool,
    /// The root's sequential bound shared with sibling candidates ([`Self::share_root_prefix`]):
    /// how many entries of `sequence` it has run, and the covariance after them.
    root_prefix: Option<(usize, DMatrix<f64>)>,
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
    /// Stopped because the planning-time budget ran out.
    pub out_of_time: bool,
}

/// Stop rules of one refinement.
pub(super) struct Refinement {
    pub target_width: f64,
    pub node_budget: u64,
    pub bar: Option<f64>,
    /// The planning-time budget's end: refinement stops there with the bounds it has.
    pub stop_at: Option<Instant>,
    /// Threads: with two or more, each split's two children are priced at once.
    pub threads: usize,
    /// One tree per leader (module docs) when the budget allows.
    pub per_leader: bool,
    /// Refinement also stops once the width is at most this fraction of the lower bound.
    pub interval_tolerance: f64,
}

/// A leader's local problem holds at least the robots within this many branchable links of
/// it. One hop lost too much (48-node range layout: 5.5 % at 4096 nodes, against 0.31 % with
/// every robot); two kept most of it (0.70 %) in 22–44 of the 64 dimensions.
const MIN_NEIGHBOURHOOD_HOPS: usize = 2;

/// A neighbourhood grows by a hop while the links it leaves outside cost its root's lower
/// bound (against the root's lower bound over the whole team) more than this share of the
/// leader's part of the interval the refinement aims at (the tolerance, or δ's target).
/// Those links enter every leaf in closed form, so branching never wins back what they
/// lose. Measured on 40 held-out 48-node range layouts: two ended at 1.23 % and 1.59 % with
/// two hops always; with this rule every one reached 1 %, with 25 % fewer states evaluated
/// (a share of 0.25 still left one at 1.08 %; both with the split score of the time).
const OUTSIDE_SHARE: f64 = 0.1;

/// Nodes per leader a budget needs before the refinement grows one tree per leader: their
/// roots alone cost one node each.
const PER_LEADER_MIN_NODES: u64 = 4;

/// Links less likely than this are left out of the sequential upper bound. Still rigorous
/// (an estimator may ignore a measurement), and such a link moves the bound by about p times
/// its information's worth. On the fleet layouts, these links are a third of the bound's
/// sequence, and each costs a d² update: leaving them out made a 48-node plan 20–30 % faster,
/// and every interval was the same to four digits (`examples/planner_fleet.rs`).
const SEQUENTIAL_MIN_PROBABILITY: f64 = 1e-6;

/// Smallest state dimension (2 × robots, of the largest tree) at which a refinement splits
/// its work over two threads: there a node costs ≥ ~100 µs (d³ factorisations, d² per
/// sequential update), against tens of µs on this VM to hand a node to the helper and back.
/// At 16 the 20-node fleet layouts' local trees (d ≈ 16–24) ran slower on two threads.
const PARALLEL_MIN_DIM: usize = 32;

/// The (link, present) pairs a node fixes.
type Fixed = Vec<(usize, bool)>;

/// A node to price on the helper thread: its tree and its fixed links.
type Job = (usize, Fixed);

/// Prices a split's two children: on the caller's thread alone, or the second one on a
/// helper thread started at the first split (a refinement that never splits starts none).
struct ChildPricer<'scope, 'env> {
    forest: &'env [TreeProblem],
    scope: Option<&'scope std::thread::Scope<'scope, 'env>>,
    helper: Option<(Sender<Job>, Receiver<Option<Bounds>>)>,
}

impl<'scope, 'env> ChildPricer<'scope, 'env> {
    fn price(
        &mut self,
        tree: usize,
        on: &[(usize, bool)],
        off: &[(usize, bool)],
    ) -> [Option<Bounds>; 2] {
        let forest = self.forest;
        let evaluate = |fixed: &[(usize, bool)]| forest[tree].evaluate(fixed);
        let Some(scope) = self.scope else {
            return [evaluate(on), evaluate(off)];
        };
        let (jobs, answers) = self.helper.get_or_insert_with(|| {
            let (jobs, inbox) = channel::<Job>();
            let (outbox, answers) = channel();
            scope.spawn(move || {
                for (tree, fixed) in inbox {
                    if outbox.send(forest[tree].evaluate(&fixed)).is_err() {
                        break;
                    }
                }
            });
            (jobs, answers)
        });
        if jobs.send((tree, off.to_vec())).is_err() {
            return [evaluate(on), evaluate(off)];
        }
        let on_bounds = evaluate(on);
        // The same function of the same inputs on either thread: identical bounds.
        let off_bounds = answers.recv().unwrap_or_else(|_| evaluate(off));
        [on_bounds, off_bounds]
    }
}

/// One node's bounds and the link it would be split on (`None`: nothing left to branch).
#[derive(Clone, Copy)]
struct Bounds {
    lower: f64,
    upper: f64,
    estimate: f64,
    split: Option<usize>,
}

struct Node {
    /// Index into the refinement's forest: the tree this node is in.
    tree: usize,
    /// (link, present) for every link this node fixes.
    fixed: Vec<(usize, bool)>,
    mass: f64,
    bounds: Bounds,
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

impl TreeProblem {
    /// `None` if the base information is not positive definite. `base_inverse`, when the
    /// caller already has it (the prior covariance), saves the factorisation.
    pub(super) fn new(
        base: DMatrix<f64>,
        base_inverse: Option<DMatrix<f64>>,
        leader_coords: &[usize],
        links: Vec<TreeLink>,
    ) -> Option<Self> {
        let mut sequence: Vec<usize> = (0..links.len())
            .filter(|&l| links[l].probability >= SEQUENTIAL_MIN_PROBABILITY)
            .collect();
        sequence.sort_by(|x, y| {
            links[*y]
                .probability
                .total_cmp(&links[*x].probability)
                .then(x.cmp(y))
        });
        let base_inverse = match base_inverse {
            Some(inverse) => inverse,
            None => spd_inverse(base.clone())?,
        };
        Some(Self {
            base,
            leader_coords: leader_coords.to_vec(),
            links,
            sequence,
            base_inverse,
            outside_keep: 1.0,
            local: false,
            root_prefix: None,
        })
    }

    /// Candidate actions that differ only in some followers' moves leave every other link as
    /// it is: those links go first in the sequential bound (by p descending, as before) and
    /// the moved robots' links (`moved`, per link) last, so the root's run over the first
    /// part is the same for all of them. `start` holds it: computed here if empty, reused if
    /// not (the caller keeps it only while the unmoved links, base and base⁻¹ are the same).
    /// Still rigorous: a fixed-gain estimator may take its links in any order. `None` if an
    /// update is not positive definite.
    pub(super) fn share_root_prefix(
        &mut self,
        moved: &[bool],
        start: &mut Option<DMatrix<f64>>,
    ) -> Option<()> {
        // A stable sort keeps the p-descending order within each part.
        self.sequence.sort_by_key(|&l| moved[l]);
        let unmoved = self.sequence.iter().take_while(|&&l| !moved[l]).count();
        let prefix = match start {
            Some(prefix) => prefix.clone(),
            None => {
                let mut e = self.base_inverse.clone();
                let mut update = CovarianceUpdate::new(e.nrows());
                for &l in &self.sequence[..unmoved] {
                    let t = &self.links[l];
                    update.apply(&mut e, &t.jacobian, t.probability)?;
                }
                start.insert(e).clone()
            }
        };
        self.root_prefix = Some((unmoved, prefix));
        Some(())
    }

    fn add(&self, lambda: &mut DMatrix<f64>, link: usize, weight: f64) {
        let t = &self.links[link];
        t.jacobian.add_block(lambda, t.information * weight);
    }

    /// The number of links that may be branched on.
    pub(super) fn branchable(&self) -> usize {
        self.links.iter().filter(|t| t.branchable).count()
    }

    /// A node's bounds (module docs), or `None` on a numerical failure.
    fn evaluate(&self, fixed: &[(usize, bool)]) -> Option<Bounds> {
        let leader_coords = &self.leader_coords;
        let mut free = vec![true; self.links.len()];
        let mut lambda_fixed = self.base.clone();
        for &(l, on) in fixed {
            free[l] = false;
            if on {
                self.add(&mut lambda_fixed, l, 1.0);
            }
        }
        let remaining: Vec<usize> = (0..self.links.len()).filter(|&l| free[l]).collect();
        if remaining.is_empty() && self.local {
            // Every local link fixed: Jensen over the outside links below, the sequential
            // bound's covariance after them (and the present local links) above.
            let lower = leader_cost(lambda_fixed, leader_coords)?;
            let p_fixed = self.fixed_covariance(fixed)?;
            let upper = leader_coords
                .iter()
                .map(|&c| p_fixed[(c, c)])
                .sum::<f64>()
                .max(lower);
            return upper.is_finite().then_some(Bounds {
                lower,
                upper,
                estimate: lower,
                split: None,
            });
        }
        if remaining.is_empty() {
            let exact = leader_cost(lambda_fixed, leader_coords)?;
            return Some(Bounds {
                lower: exact,
                upper: exact,
                estimate: exact,
                split: None,
            });
        }
        let mut mean_information = lambda_fixed.clone();
        for &l in &remaining {
            self.add(&mut mean_information, l, self.links[l].probability);
        }
        let p_fixed = self.fixed_covariance(fixed)?;
        let p_mean = spd_inverse(mean_information.clone())?;
        let jensen: f64 = leader_coords.iter().map(|&c| p_mean[(c, c)]).sum();
        let (mut low, mut mid) = (0.0, 0.0);
        let mut variational = mean_information.clone();
        let mut split: Option<(f64, usize)> = None;
        for &l in &remaining {
            let t = &self.links[l];
            let v = t.probability * (1.0 - t.probability);
            if v == 0.0 {
                continue;
            }
            // tr(E_Lᵀ Λ̄⁻¹ J_l X J_l Λ̄⁻¹ E_L) = tr(X_rel W), W = Σ_c (J y_c)(J y_c)ᵀ, y_c the
            // relative coordinate of the leader column c of Λ̄⁻¹.
            let j = &t.jacobian;
            let mut w = Matrix2::zeros();
            for &c in leader_coords {
                let mut y = Vector2::new(p_mean[(2 * j.a, c)], p_mean[(2 * j.a + 1, c)]);
                if let Some(b) = j.b {
                    y -= Vector2::new(p_mean[(2 * b, c)], p_mean[(2 * b + 1, c)]);
                }
                let x = t.information * y;
                w += x * x.transpose();
            }
            let term = |s: Matrix2<f64>| (s * w).trace().max(0.0);
            let s_mean = relative_block(&p_mean, j);
            let s_low = t.lower_middle(s_mean)?;
            // The decoupled term is valid with S_c alone; taking the smaller of it and the
            // Taylor term only weakens that fallback (the joint bound below dominates) but
            // keeps the split proxy from favouring p > ½ links (measured: the range-model
            // 20-node row ends at 0.97 % instead of 1.02 % within the budget).
            let (lo, me) = (term(s_low).min(term(s_mean)), term(s_mean));
            let jsj = t.information * s_low * t.information;
            j.add_block(&mut variational, -(jsj + jsj.transpose()) * (0.5 * v));
            low += v * lo;
            mid += v * me;
            if t.branchable {
                // How much of the width this link causes: its variance times the difference
                // between knowing nothing more (Λ_F⁻¹) and the lower bound's middle matrix,
                // weighted by p³ for the upper bound. That bound takes the links by p
                // descending, and a likely link's unknown state spoils the fixed gains of
                // every link after it: splitting on it fixes them all. Measured on a 32-node
                // range layout, among the 24 best-scored links the split with this score
                // closed 74 % of what the best of them did, against 19 % with √v alone, the
                // previous score; on 80 fleet layouts it took 1–28 % fewer states (p² and
                // p⁴ between the two, p⁶ worse: docs/planner.md).
                let width = v * t.probability.powi(3) * (term(relative_block(&p_fixed, j)) - lo);
                if split.is_none_or(|(best, _)| width > best) {
                    split = Some((width, l));
                }
            }
        }
        let decoupled = jensen + low;
        let joint = leader_cost(variational, leader_coords).unwrap_or(decoupled);
        let lower = decoupled.max(joint);
        let upper = match &self.root_prefix {
            Some((done, start)) if fixed.is_empty() => {
                self.sequential_upper(start.clone(), &free, *done)?
            }
            _ => self.sequential_upper(p_fixed, &free, 0)?,
        }
        .max(lower);
        let estimate = within(jensen + mid, lower, upper);
        (lower.is_finite() && upper.is_finite()).then_some(Bounds {
            lower,
            upper,
            estimate,
            split: split.map(|(_, l)| l),
        })
    }

    /// The covariance a node's upper bound starts from: base⁻¹ (of a local problem, the
    /// sequential bound's start) after a Kalman update per fixed-present link, d² each
    /// rather than a d³ factorisation. `None` if an update is not positive definite.
    fn fixed_covariance(&self, fixed: &[(usize, bool)]) -> Option<DMatrix<f64>> {
        let mut p_fixed = self.base_inverse.clone();
        let mut update = CovarianceUpdate::new(p_fixed.nrows());
        for &(l, on) in fixed {
            if on {
                update.apply(&mut p_fixed, &self.links[l].jacobian, 1.0)?;
            }
        }
        Some(p_fixed)
    }

    /// Sequential fixed gains: the remaining links in order of p descending, each with the
    /// gain K_l = Ē H_lᵀ(H_l Ē H_lᵀ + R_l)⁻¹ of the expected covariance Ē so far, applied if
    /// the link is present. The gains do not depend on the states, and each link's state is
    /// independent of the error before it, so the expected error covariance follows exactly
    /// Ē ← Ē − p_l Ē H_lᵀ(H_l Ē H_lᵀ + R_l)⁻¹ H_l Ē; every state's posterior is below it.
    /// Links with p < [`SEQUENTIAL_MIN_PROBABILITY`] are left out (an estimator may ignore a
    /// measurement).
    /// `e` is the covariance after the first `from` entries of the sequence.
    fn sequential_upper(&self, mut e: DMatrix<f64>, free: &[bool], from: usize) -> Option<f64> {
        let mut update = CovarianceUpdate::new(e.nrows());
        for l in self.sequence[from..].iter().copied().filter(|&l| free[l]) {
            let t = &self.links[l];
            update.apply(&mut e, &t.jacobian, t.probability)?;
        }
        let cost: f64 = self.leader_coords.iter().map(|&c| e[(c, c)]).sum();
        cost.is_finite().then_some(cost)
    }

    /// Refines the tree from its root; `None` on a numerical failure (caller falls back).
    /// With several leaders and `rules.per_leader`, one local tree per leader instead
    /// ([`Self::per_leader`]). The same nodes in the same order whatever `rules.threads`:
    /// only where the two children of a split are priced differs.
    pub(super) fn refine(
        &self,
        rules: &Refinement,
        cancel: &Cancel,
    ) -> Result<Option<TreeResult>, PlanError> {
        let leaders = (self.leader_coords.len() / 2) as u64;
        let per_leader = if rules.per_leader
            && leaders > 1
            && rules.node_budget >= PER_LEADER_MIN_NODES * leaders
        {
            match self.per_leader(rules) {
                Some(forest) => forest,
                None => return Ok(None),
            }
        } else {
            Vec::new()
        };
        // Empty: one tree (also when the planning time ran out while setting up the leaders'
        // problems, each a factorisation and a sequential run at the team's dimension).
        let (forest, roots) = if per_leader.is_empty() {
            match self.evaluate(&[]) {
                Some(root) => (Vec::new(), vec![root]),
                None => return Ok(None),
            }
        } else {
            per_leader.into_iter().unzip()
        };
        let forest = if forest.is_empty() {
            std::slice::from_ref(self)
        } else {
            &forest[..]
        };
        let dim = forest.iter().map(|t| t.base.nrows()).max().unwrap_or(0);
        if rules.threads < 2 || dim < PARALLEL_MIN_DIM {
            let mut pricer = ChildPricer {
                forest,
                scope: None,
                helper: None,
            };
            return refine_forest(forest, roots, rules, cancel, &mut pricer);
        }
        std::thread::scope(|scope| {
            let mut pricer = ChildPricer {
                forest,
                scope: Some(scope),
                helper: None,
            };
            // Dropping the pricer closes the helper's queue, which ends it.
            refine_forest(forest, roots, rules, cancel, &mut pricer)
        })
    }

    /// One problem per leader (module docs), each with its root's bounds; empty if the
    /// planning time runs out before they are all set up (the caller then grows one tree).
    /// `None` on a numerical failure.
    fn per_leader(&self, rules: &Refinement) -> Option<Vec<(TreeProblem, Bounds)>> {
        let out_of_time = || rules.stop_at.is_some_and(|at| Instant::now() >= at);
        if out_of_time() {
            return Some(Vec::new());
        }
        let leaders = self.leader_coords.len() / 2;
        let whole_lowers = self.whole_team_lowers()?;
        let mut forest = Vec::with_capacity(leaders);
        for (coords, whole_lower) in self.leader_coords.chunks(2).zip(whole_lowers) {
            if out_of_time() {
                return Some(Vec::new());
            }
            // What the outside links may cost: a share of the leader's part of the interval
            // the refinement stops at (tolerance or δ's target).
            let allowed = OUTSIDE_SHARE
                * (rules.interval_tolerance * whole_lower).max(rules.target_width / leaders as f64);
            forest.push(self.leader_problem(coords, whole_lower, allowed)?);
        }
        Some(forest)
    }

    /// The leader's problem and its root's bounds: the leader and the robots within
    /// [`MIN_NEIGHBOURHOOD_HOPS`] branchable links of it, one hop more while the root's lower
    /// bound is more than `allowed` below `whole_lower` (until no robot is added). A
    /// neighbourhood of more than two thirds of the team is the whole team: the leader's
    /// trace over this problem, exact leaves and no factorisation more.
    fn leader_problem(
        &self,
        coords: &[usize],
        whole_lower: f64,
        allowed: f64,
    ) -> Option<(TreeProblem, Bounds)> {
        let team = self.base.nrows() / 2;
        let mut robots = vec![coords[0] / 2];
        for hop in 1.. {
            let grown = self.grow(&robots);
            let stalled = grown == robots;
            robots = grown;
            if hop < MIN_NEIGHBOURHOOD_HOPS && !stalled {
                continue;
            }
            if 3 * robots.len() > 2 * team {
                break;
            }
            let local = self.local_problem(coords, &robots)?;
            let root = local.evaluate(&[])?;
            if stalled || whole_lower - root.lower <= allowed {
                return Some((local, root));
            }
        }
        let whole = TreeProblem {
            base: self.base.clone(),
            leader_coords: coords.to_vec(),
            links: self.links.clone(),
            sequence: self.sequence.clone(),
            base_inverse: self.base_inverse.clone(),
            outside_keep: 1.0,
            local: false,
            root_prefix: None,
        };
        let root = whole.evaluate(&[])?;
        Some((whole, root))
    }

    /// Each leader's lower bound at the root over the whole team: the joint (variational)
    /// bound, or Jensen's if its matrix is numerically not positive definite. One inverse
    /// of the mean information and one of the variational matrix serve every leader.
    fn whole_team_lowers(&self) -> Option<Vec<f64>> {
        let mut mean = self.base.clone();
        for l in 0..self.links.len() {
            self.add(&mut mean, l, self.links[l].probability);
        }
        let p_mean = spd_inverse(mean.clone())?;
        let mut variational = mean;
        for t in &self.links {
            let v = t.probability * (1.0 - t.probability);
            let s_low = t.lower_middle(relative_block(&p_mean, &t.jacobian))?;
            let jsj = t.information * s_low * t.information;
            t.jacobian
                .add_block(&mut variational, -(jsj + jsj.transpose()) * (0.5 * v));
        }
        let joint = spd_inverse(variational);
        let trace = |p: &DMatrix<f64>, coords: &[usize]| coords.iter().map(|&c| p[(c, c)]).sum();
        Some(
            self.leader_coords
                .chunks(2)
                .map(|coords| {
                    let jensen: f64 = trace(&p_mean, coords);
                    joint
                        .as_ref()
                        .map_or(jensen, |p| jensen.max(trace(p, coords)))
                })
                .collect(),
        )
    }

    /// `robots` (sorted) and the robots one branchable link from them.
    fn grow(&self, robots: &[usize]) -> Vec<usize> {
        let mut next = robots.to_vec();
        for t in self.links.iter().filter(|t| t.branchable) {
            let j = &t.jacobian;
            if let Some(b) = j.b {
                if robots.contains(&j.a) {
                    next.push(b);
                }
                if robots.contains(&b) {
                    next.push(j.a);
                }
            }
        }
        next.sort_unstable();
        next.dedup();
        next
    }

    /// The leader's local problem over `robots` (sorted), with every link among them (and
    /// their anchors); the links outside enter the lower bound's base at their mean (Jensen)
    /// and the upper bound's start through the sequential bound, both once. `None` on a
    /// numerical failure.
    fn local_problem(&self, coords: &[usize], robots: &[usize]) -> Option<TreeProblem> {
        let local_index = |robot: usize| robots.binary_search(&robot).ok();
        let inside = |t: &TreeLink| {
            local_index(t.jacobian.a).is_some()
                && t.jacobian.b.is_none_or(|b| local_index(b).is_some())
        };
        // The lower bound's base: the outside links at their mean, then the Schur complement
        // onto the neighbourhood's coordinates (the block of the inverse, inverted).
        let mut mean = self.base.clone();
        let mut outside_keep = 1.0;
        for t in self.links.iter().filter(|t| !inside(t)) {
            t.jacobian
                .add_block(&mut mean, t.information * t.probability);
            outside_keep *= t.probability.max(1.0 - t.probability);
        }
        let local_coords: Vec<usize> = robots.iter().flat_map(|&r| [2 * r, 2 * r + 1]).collect();
        let n = local_coords.len();
        let block =
            |m: &DMatrix<f64>| DMatrix::from_fn(n, n, |i, k| m[(local_coords[i], local_coords[k])]);
        let base = spd_inverse(block(&spd_inverse(mean)?))?;
        // The upper bound's start: the sequential bound over the outside links.
        let mut start = self.base_inverse.clone();
        let mut update = CovarianceUpdate::new(start.nrows());
        for &l in &self.sequence {
            let t = &self.links[l];
            if !inside(t) {
                update.apply(&mut start, &t.jacobian, t.probability)?;
            }
        }
        let links: Vec<TreeLink> = self
            .links
            .iter()
            .filter(|t| inside(t))
            .map(|t| {
                let mut local = t.clone();
                local.jacobian.a = local_index(t.jacobian.a).expect("inside");
                local.jacobian.b = t.jacobian.b.and_then(local_index);
                local
            })
            .collect();
        let at = 2 * local_index(coords[0] / 2).expect("the leader is local");
        let mut problem = TreeProblem::new(base, Some(block(&start)), &[at, at + 1], links)?;
        problem.outside_keep = outside_keep;
        problem.local = true;
        Some(problem)
    }
}

/// Refines the trees of `forest` together from their roots: one best-first heap over all
/// their leaves and one node budget; their costs add up.
fn refine_forest(
    forest: &[TreeProblem],
    roots: Vec<Bounds>,
    rules: &Refinement,
    cancel: &Cancel,
    pricer: &mut ChildPricer<'_, '_>,
) -> Result<Option<TreeResult>, PlanError> {
    let mut nodes = Vec::new();
    let mut heap = BinaryHeap::new();
    let (mut sum_lower, mut sum_upper) = (0.0, 0.0);
    for (tree, root) in roots.into_iter().enumerate() {
        if root.split.is_some() {
            heap.push(Key(root.upper - root.lower, nodes.len()));
        }
        sum_lower += root.lower;
        sum_upper += root.upper;
        nodes.push(Node {
            tree,
            fixed: Vec::new(),
            mass: 1.0,
            bounds: root,
        });
    }
    let mut evaluated = nodes.len() as u64;
    let mut pruned = false;
    let mut out_of_time = false;
    // A target below the running sums' rounding means "expand completely".
    let exhaust = rules.target_width <= 1e-14 * sum_upper.abs();
    loop {
        // Beyond the bar first: the caller learns the action cannot win.
        if let Some(bar) = rules.bar
            && beyond(sum_lower, bar)
        {
            pruned = true;
            break;
        }
        let width = sum_upper - sum_lower;
        if !exhaust
            && (width <= rules.target_width || width <= rules.interval_tolerance * sum_lower)
        {
            break;
        }
        if evaluated + 2 > rules.node_budget.max(1) {
            break;
        }
        if evaluated % 64 == 1 {
            cancel.check()?;
        }
        // Every node: a node costs microseconds, reading the clock tens of nanoseconds.
        if rules.stop_at.is_some_and(|at| Instant::now() >= at) {
            out_of_time = !heap.is_empty();
            break;
        }
        let Some(Key(_, index)) = heap.pop() else {
            break;
        };
        // The parent leaves the leaves: mass 0, its fixed links moved to its children.
        let parent = &mut nodes[index];
        let (tree, mass, bounds) = (parent.tree, parent.mass, parent.bounds);
        let parent_fixed = std::mem::take(&mut parent.fixed);
        parent.mass = 0.0;
        let Some(link) = bounds.split else {
            continue;
        };
        sum_lower -= mass * bounds.lower;
        sum_upper -= mass * bounds.upper;
        let p = forest[tree].links[link].probability;
        let children = [true, false].map(|on| {
            let mut fixed = parent_fixed.clone();
            fixed.push((link, on));
            fixed
        });
        let priced = pricer.price(tree, &children[0], &children[1]);
        for ((on, fixed), bounds) in [true, false].into_iter().zip(children).zip(priced) {
            let Some(bounds) = bounds else {
                return Ok(None);
            };
            let mass = mass * if on { p } else { 1.0 - p };
            sum_lower += mass * bounds.lower;
            sum_upper += mass * bounds.upper;
            if bounds.split.is_some() {
                heap.push(Key(mass * (bounds.upper - bounds.lower), nodes.len()));
            }
            nodes.push(Node {
                tree,
                fixed,
                mass,
                bounds,
            });
        }
        evaluated += 2;
    }
    // Final sums over the leaves (the running sums drift by rounding). A leaf's links left
    // unbranched: its ε-links, and a local tree's outside links.
    let keep: Vec<f64> = forest
        .iter()
        .map(|problem| {
            problem.outside_keep
                * problem
                    .links
                    .iter()
                    .filter(|t| !t.branchable)
                    .map(|t| t.probability.max(1.0 - t.probability))
                    .product::<f64>()
        })
        .collect();
    let (mut lower, mut upper, mut estimate) = (0.0, 0.0, 0.0);
    // Each tree covers every link state once: its unexplored mass is its own; the
    // refinement reports the largest.
    let mut unexplored = vec![0.0; forest.len()];
    let mut complete = true;
    for n in nodes.iter().filter(|n| n.mass > 0.0) {
        lower += n.mass * n.bounds.lower;
        upper += n.mass * n.bounds.upper;
        estimate += n.mass * n.bounds.estimate;
        if n.bounds.split.is_some() {
            complete = false;
            unexplored[n.tree] += n.mass;
        } else {
            unexplored[n.tree] += n.mass * (1.0 - keep[n.tree]);
        }
    }
    let upper = upper.max(lower);
    let unexplored = unexplored.into_iter().fold(0.0, f64::max);
    Ok(Some(TreeResult {
        lower,
        upper,
        estimate: within(estimate, lower, upper),
        nodes: evaluated,
        complete,
        unexplored_mass: unexplored.clamp(0.0, 1.0),
        pruned,
        out_of_time,
    }))
}
