//! Expected cost over link states (eq. 20) with fixing, ordered enumeration and bounds.
//!
//! The state distribution is the product of the per-link marginals (eq. 18). Links with
//! min(p, 1 − p) < ε are fixed at their likelier value; the remaining k uncertain links are
//! enumerated. When all 2^k states fit the budget they are walked depth first, one Kalman
//! update per present link ([`enumerate_depth_first`]); otherwise they are enumerated as
//! "flips" away from the most likely state (the mode), in non-increasing
//! order of probability. A state's cost comes from the mode's posterior by a Woodbury
//! correction of size Σ rows over the flipped links: adding an absent link adds HᵀR⁻¹H,
//! removing a present one subtracts it, so P_F = P − P Hᵀ (D + H P Hᵀ)⁻¹ H P with
//! D = diag(+R added, −R removed), and only the leaders' trace is needed.
//!
//! With every link certainly present or absent there is one state, and its cost is
//! answered directly (one factorisation).
//!
//! Bounds: the cost is monotone (a link only adds information), so every state's cost lies
//! in [C_all, C_none] (all possible links present / none). The mass left unexplored —
//! the ε-fixed links' deviations plus the unenumerated uncertain states — is bounded by
//! those two costs, which makes [lower, upper] rigorous (up to rounding).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::DMatrix;

use super::bound_tree::{Refinement, TreeLink, TreeProblem};
use super::cost::PredictedPrior;
use super::kalman::{CovarianceUpdate, leader_cost};
use super::outcome::{
    CostEstimate, Enumerated, PlanError, beyond, enumerated_estimate, is_uncertain_probability,
    within,
};
use super::problem::StateOptions;
use super::state_walk::walk_states;
use crate::cancel::{Cancel, Interrupted};
use crate::measurement::LinkJacobian;

/// Up to this many uncertain links the 2^k states are enumerated (cheap exactness).
pub(super) const ENUMERATE_MAX_LINKS: usize = 6;

struct Uncertain {
    link: usize,
    mode_present: bool,
    /// p_flip / p_mode ∈ (0, 1].
    ratio: f64,
    /// −ln(ratio) ≥ 0: the enumeration order key.
    weight: f64,
    rows: usize,
    /// Offset of this link's rows in the stacked H of the uncertain links.
    offset: usize,
}

/// A subset of flips (indices into the uncertain links sorted by weight), min-heap entry.
struct Entry {
    weight: f64,
    flips: Vec<u32>,
}

impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Entry {
    // Reversed: BinaryHeap is a max-heap, we pop the lightest (most probable) first;
    // equal weights are broken by the flip list, so the order is deterministic.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .weight
            .total_cmp(&self.weight)
            .then_with(|| other.flips.cmp(&self.flips))
    }
}

/// Expected cost (eq. 20) of one joint action given each link's Jacobian and probability.
/// This is the part of the planner that does not care how probabilities were obtained.
pub fn expected_cost(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    expected_cost_below(prior, links, probabilities, options, None, cancel)
}

/// [`expected_cost`] that may stop refining (`pruned = true`) once its lower bound exceeds
/// `bar` beyond the tie tolerance: the caller only needs to know the action is worse. A
/// single link state (every p is 0 or 1) is never pruned: its exact cost costs no more than
/// the bound would.
///
/// The k uncertain links' 2^k states are enumerated when k ≤ `ENUMERATE_MAX_LINKS` (all
/// of them, δ ignored, up to the budget), or when δ = 0 and 2^k fits the state budget; otherwise the bound tree (`bound_tree.rs`)
/// refines until its width is ≤ δ·(C_none − C_all) — never wider than leaving mass δ
/// unexplored would allow — or the budget (tree nodes) is spent.
pub fn expected_cost_below(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    bar: Option<f64>,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    estimate_below(prior, links, probabilities, options, bar, None, cancel)
        .map(CostEstimate::non_negative)
}

/// What screened candidates that differ only in some followers' moves share: the root's
/// sequential upper bound over the links those moves leave unchanged
/// ([`TreeProblem::share_root_prefix`]). Its owner keeps it only while the unmoved
/// followers' actions stay the same (measured: that run was most of a 48-node search).
pub(super) struct SharedPrefix {
    /// Per link: an end is a moved robot.
    pub moved: Vec<bool>,
    /// The root's covariance after the unmoved links, once a candidate has computed it.
    pub start: Option<DMatrix<f64>>,
}

/// [`expected_cost_below`] for a screened candidate (`options.screen`) that shares
/// `shared` with its siblings.
pub(super) fn screened_cost_below(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    bar: Option<f64>,
    shared: &mut SharedPrefix,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    debug_assert!(options.screen, "only a root is shared");
    estimate_below(
        prior,
        links,
        probabilities,
        options,
        bar,
        Some(shared),
        cancel,
    )
    .map(CostEstimate::non_negative)
}

fn estimate_below(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    bar: Option<f64>,
    mut shared: Option<&mut SharedPrefix>,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    assert_eq!(links.len(), probabilities.len(), "one probability per link");
    let epsilon = options.epsilon.max(0.0);
    let branchable = links
        .iter()
        .zip(probabilities)
        .filter(|(j, p)| is_uncertain(j, **p, epsilon))
        .count();
    let deterministic = links.iter().zip(probabilities).all(|(j, &p)| {
        let p = crate::link::clamp_probability(p);
        j.rows == 0 || p == 0.0 || p == 1.0
    });
    if deterministic
        && let Some(information) = prior.information()
        && let Some(cost) = jensen_bound(information, prior, links, probabilities)
    {
        // One link state (every link certainly present or absent, as under the baseline's
        // mean distances): Jensen's bound is its cost. Measured: the enumeration's four
        // factorisations for it were 15 % of a 48-node plan.
        return Ok(CostEstimate::exact(cost, 1));
    }
    let budget = options.state_budget.max(1) as u64;
    let fits = branchable < 63 && (1u64 << branchable) <= budget;
    let enumerate = branchable <= ENUMERATE_MAX_LINKS || (fits && options.delta <= 0.0);
    if let Some(bar) = bar
        && let Some(information) = prior.information()
        && let Some(jensen) = jensen_bound(information, prior, links, probabilities)
        && beyond(jensen, bar)
    {
        // The cheapest rigorous answer first: one factorisation settles most of the actions
        // a search compares (all of them on its first pass, where the bar is −∞).
        return Ok(CostEstimate {
            expected: jensen,
            lower: jensen,
            upper: prior.leader_trace(&prior.covariance).max(jensen),
            exact: false,
            states_evaluated: 0,
            unexplored_mass: 1.0,
            uncertain_links: branchable,
            pruned: true,
            budget_exhausted: false,
        });
    }
    if enumerate && let Some(bar) = bar {
        // Before enumerating 2^k states for a caller that only needs to know whether the
        // action can beat `bar`: the bound tree's root bounds are rigorous, so an action
        // whose lower bound is already beyond the bar is answered as pruned at once.
        let screen = StateOptions {
            screen: true,
            ..*options
        };
        if let Some(root) = tree_estimate(
            prior,
            links,
            probabilities,
            &screen,
            Some(bar),
            shared.as_deref_mut(),
            cancel,
        )? && root.pruned
        {
            return Ok(root);
        }
    }
    if !enumerate
        && let Some(estimate) = tree_estimate(
            prior,
            links,
            probabilities,
            options,
            bar,
            shared.filter(|_| options.screen),
            cancel,
        )?
    {
        return Ok(estimate);
    }
    // Few uncertain links: all 2^k states (no δ cut), within the budget.
    if fits
        && let Some(estimate) = enumerate_depth_first(prior, links, probabilities, epsilon, cancel)?
    {
        return Ok(estimate);
    }
    let options = if branchable <= ENUMERATE_MAX_LINKS {
        StateOptions {
            delta: 0.0,
            ..*options
        }
    } else {
        *options
    };
    enumerate_states(prior, links, probabilities, &options, cancel)
}

/// A link whose state is enumerated or branched on: it carries information and its
/// min(p, 1 − p) is positive and at least ε (the others are fixed at their likelier value).
fn is_uncertain(jac: &LinkJacobian, p: f64, epsilon: f64) -> bool {
    jac.rows > 0 && is_uncertain_probability(crate::link::clamp_probability(p), epsilon)
}

/// (C_all, C_none): the costs with every informative link present and with none, between
/// which every state's cost lies (monotonicity).
fn cost_range(prior: &PredictedPrior, links: &[LinkJacobian]) -> Result<(f64, f64), PlanError> {
    let cost_all = prior
        .cost(links.iter().filter(|j| j.rows > 0))
        .map_err(PlanError::Numerical)?;
    Ok((cost_all, prior.leader_trace(&prior.covariance)))
}

/// Jensen's lower bound f(Λ̄) on the expected cost, Λ̄ = Λ_prior + Σ p_l J_l the mean
/// information (f(Λ) = tr_L Λ⁻¹ is convex), or `None` on a numerical failure. Looser than
/// the bound tree's root (docs/planner.md), but one factorisation.
fn jensen_bound(
    information: &DMatrix<f64>,
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
) -> Option<f64> {
    let mut mean = information.clone();
    for (jac, &p) in links.iter().zip(probabilities) {
        let p = crate::link::clamp_probability(p);
        if jac.rows > 0 && p > 0.0 && !jac.add_information(&mut mean, p) {
            return None;
        }
    }
    leader_cost(mean, &prior.leader_coords)
}

/// The bound tree's estimate, or `None` on a numerical failure (the caller enumerates).
fn tree_estimate(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    bar: Option<f64>,
    shared: Option<&mut SharedPrefix>,
    cancel: &Cancel,
) -> Result<Option<CostEstimate>, PlanError> {
    let Some(information) = prior.information() else {
        return Ok(None);
    };
    let epsilon = options.epsilon.max(0.0);
    let mut base = information.clone();
    let mut certain_rows = 0;
    let mut tree_links = Vec::new();
    // Per tree link: moved (when shared); a certain moved link changes the base, which
    // the shared prefix starts from.
    let mut moved = Vec::new();
    let mut moved_certain = false;
    if let Some(shared) = &shared {
        debug_assert_eq!(shared.moved.len(), links.len(), "one flag per link");
    }
    for (index, (jac, &p)) in links.iter().zip(probabilities).enumerate() {
        let p = crate::link::clamp_probability(p);
        if jac.rows == 0 || p == 0.0 {
            continue;
        }
        let Some(block) = jac.information_block() else {
            return Ok(None);
        };
        let is_moved = shared.as_ref().map(|s| s.moved[index]);
        if p == 1.0 {
            jac.add_information(&mut base, 1.0);
            certain_rows += jac.rows;
            moved_certain |= is_moved == Some(true);
            continue;
        }
        moved.extend(is_moved);
        let q = p.min(1.0 - p);
        tree_links.push(TreeLink {
            jacobian: *jac,
            information: block,
            probability: p,
            branchable: q >= epsilon,
        });
    }
    // base⁻¹ by Kalman updates while the certain links' rows are few (2d² against ~d³ per
    // row; measured: the factorisation was 12 % of a 48-node range search, whose layouts
    // have a few certain links). With many, or if an update fails, the base is factorised.
    let base_inverse = if certain_rows <= prior.covariance.nrows() / 2 {
        certain_posterior(prior, links, probabilities)
    } else {
        None
    };
    let Some(mut problem) = TreeProblem::new(base, base_inverse, &prior.leader_coords, tree_links)
    else {
        return Ok(None);
    };
    if let Some(shared) = shared.filter(|_| !moved_certain)
        && problem
            .share_root_prefix(&moved, &mut shared.start)
            .is_none()
    {
        return Ok(None);
    }
    // The target needs C_all (one more factorisation); a screened root has no use for it.
    let target_width = if options.screen {
        0.0
    } else {
        let cost_none = prior.leader_trace(&prior.covariance);
        let mut all = information.clone();
        for jac in links.iter().zip(probabilities).filter_map(|(j, &p)| {
            (j.rows > 0 && crate::link::clamp_probability(p) > 0.0).then_some(j)
        }) {
            jac.add_information(&mut all, 1.0);
        }
        let Some(cost_all) = leader_cost(all, &prior.leader_coords) else {
            return Ok(None);
        };
        options.delta.max(0.0) * (cost_none - cost_all).max(0.0)
    };
    let rules = Refinement {
        target_width,
        node_budget: if options.screen {
            1
        } else {
            options.state_budget.max(1) as u64
        },
        bar,
        stop_at: options.stop_at,
        threads: if options.screen { 1 } else { options.threads },
        per_leader: !options.screen,
        interval_tolerance: if options.screen {
            0.0
        } else {
            options.interval_tolerance.max(0.0)
        },
    };
    let Some(result) = problem.refine(&rules, cancel)? else {
        return Ok(None);
    };
    Ok(Some(CostEstimate {
        expected: within(result.estimate, result.lower, result.upper),
        lower: result.lower,
        upper: result.upper,
        // As for the enumeration: every leaf complete and no ε-link's deviation bounded.
        exact: result.complete && result.unexplored_mass == 0.0,
        states_evaluated: result.nodes,
        unexplored_mass: result.unexplored_mass,
        uncertain_links: problem.branchable(),
        pruned: result.pruned,
        budget_exhausted: result.out_of_time,
    }))
}

/// The prior covariance after a Kalman update per certain (p = 1) informative link: the
/// inverse of the prior information plus theirs. `None` if an update is not positive
/// definite.
fn certain_posterior(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
) -> Option<DMatrix<f64>> {
    let mut covariance = prior.covariance.clone();
    let mut update = CovarianceUpdate::new(covariance.nrows());
    links
        .iter()
        .zip(probabilities)
        .filter(|(jac, p)| jac.rows > 0 && crate::link::clamp_probability(**p) == 1.0)
        .try_for_each(|(jac, _)| update.apply(&mut covariance, jac, 1.0))?;
    Some(covariance)
}

/// Every state of the k uncertain links, depth first ([`walk_states`]): a state's posterior
/// follows from its parent's by one Kalman update of the covariance (the link made present),
/// so the 2^k states cost under 2^k updates of d² work and no solve. The Woodbury form of
/// [`enumerate_states`] needs a solve and a gather per state, which dominates for the few
/// links of a small team. ε-fixed links sit at their likelier value, as there.
/// `None` when an update is not positive definite (the Woodbury enumeration decides).
fn enumerate_depth_first(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    epsilon: f64,
    cancel: &Cancel,
) -> Result<Option<CostEstimate>, PlanError> {
    let numerical = PlanError::Numerical;
    let mut fixed_log_mode = 0.0; // Σ ln(1 − q) over ε-fixed links
    let mut fixed_present = Vec::new();
    let mut uncertain: Vec<(&LinkJacobian, f64)> = Vec::new();
    for (jac, &p) in links.iter().zip(probabilities) {
        let p = crate::link::clamp_probability(p);
        if jac.rows == 0 {
            continue;
        }
        if is_uncertain(jac, p, epsilon) {
            uncertain.push((jac, p));
        } else {
            fixed_log_mode += (-p.min(1.0 - p)).ln_1p();
            if p >= 0.5 {
                fixed_present.push(jac);
            }
        }
    }
    let (cost_all, cost_none) = cost_range(prior, links)?;
    let start = prior.posterior(fixed_present).map_err(numerical)?;
    let jacobians: Vec<&LinkJacobian> = uncertain.iter().map(|(j, _)| *j).collect();
    let (mut weighted, mut explored, mut visited) = (0.0, 0.0, 0u64);
    // The mass multiplied in link order, as a walk carrying it down would.
    let mut sum = |state: usize, cost: f64| -> Result<(), Interrupted> {
        visited += 1;
        if visited.is_multiple_of(4096) {
            cancel.check()?;
        }
        let mass: f64 = uncertain
            .iter()
            .enumerate()
            .map(|(i, &(_, p))| if state >> i & 1 == 1 { p } else { 1.0 - p })
            .product();
        weighted += mass * within(cost, cost_all, cost_none);
        explored += mass;
        Ok(())
    };
    if walk_states(prior, start, &jacobians, &mut sum)?.is_none() || !weighted.is_finite() {
        return Ok(None);
    }
    let fixed_mode_mass = fixed_log_mode.exp();
    Ok(Some(enumerated_estimate(
        Enumerated {
            out_of_time: false,
            weighted: fixed_mode_mass * weighted,
            explored: fixed_mode_mass * explored,
            missing: -fixed_log_mode.exp_m1(),
            exact: true,
            states: 1u64 << uncertain.len(),
            uncertain_links: uncertain.len(),
        },
        cost_all,
        cost_none,
    )))
}

/// The ordered enumeration of link states (module docs).
fn enumerate_states(
    prior: &PredictedPrior,
    links: &[LinkJacobian],
    probabilities: &[f64],
    options: &StateOptions,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    assert_eq!(links.len(), probabilities.len(), "one probability per link");
    let numerical = PlanError::Numerical;
    let epsilon = options.epsilon.max(0.0);

    let mut fixed_log_mode = 0.0; // Σ ln(1 − q) over fixed links
    let mut mode_present: Vec<bool> = vec![false; links.len()];
    let mut uncertain: Vec<Uncertain> = Vec::new();
    for (l, (jac, &p)) in links.iter().zip(probabilities).enumerate() {
        let p = crate::link::clamp_probability(p);
        mode_present[l] = p >= 0.5;
        if jac.rows == 0 {
            continue; // no information: every state costs the same with or without it
        }
        let q = p.min(1.0 - p);
        if !is_uncertain(jac, p, epsilon) {
            fixed_log_mode += (-q).ln_1p();
        } else {
            let ratio = q / (1.0 - q);
            uncertain.push(Uncertain {
                link: l,
                mode_present: mode_present[l],
                ratio,
                weight: -ratio.ln(),
                rows: jac.rows,
                offset: 0,
            });
        }
    }
    // Most uncertain first; ties by link order.
    uncertain.sort_by(|x, y| x.weight.total_cmp(&y.weight).then(x.link.cmp(&y.link)));
    let mut rows_total = 0;
    for u in &mut uncertain {
        u.offset = rows_total;
        rows_total += u.rows;
    }
    let fixed_mode_mass = fixed_log_mode.exp();
    let fixed_neglected = -fixed_log_mode.exp_m1();

    let (cost_all, cost_none) = cost_range(prior, links)?;
    let p_mode = prior
        .posterior(
            links
                .iter()
                .zip(&mode_present)
                .filter(|(_, m)| **m)
                .map(|(j, _)| j),
        )
        .map_err(numerical)?;
    let cost_mode = within(prior.leader_trace(&p_mode), cost_all, cost_none);

    // Stacked H_U P_mode (rows_total × dim), W = H_U P H_Uᵀ, V = H_U P Lᵀ.
    let dim = prior.covariance.nrows();
    let mut hp = DMatrix::zeros(rows_total, dim);
    for u in &uncertain {
        hp.rows_mut(u.offset, u.rows)
            .copy_from(&links[u.link].times(&p_mode));
    }
    let mut w = DMatrix::zeros(rows_total, rows_total);
    let hp_t = hp.transpose();
    for u in &uncertain {
        let block = links[u.link].times(&hp_t);
        w.rows_mut(u.offset, u.rows).copy_from(&block);
    }
    let lc = &prior.leader_coords;
    let v = DMatrix::from_fn(rows_total, lc.len(), |r, c| hp[(r, lc[c])]);

    let uncertain_mode_mass: f64 = uncertain.iter().map(|u| 1.0 / (1.0 + u.ratio)).product();
    let mut solver = SmallSolver::default();
    let mut state_cost = |flips: &[u32]| -> Result<f64, PlanError> {
        let cost = solver.woodbury_cost(cost_mode, &uncertain, links, flips, &w, &v);
        let cost = match cost {
            Some(c) if c.is_finite() => c,
            // Ill-conditioned correction: recompute this state from scratch.
            _ => {
                let mut present = mode_present.clone();
                for &f in flips {
                    let l = uncertain[f as usize].link;
                    present[l] = !present[l];
                }
                prior
                    .cost(
                        links
                            .iter()
                            .zip(&present)
                            .filter(|(_, m)| **m)
                            .map(|(j, _)| j),
                    )
                    .map_err(numerical)?
            }
        };
        Ok(within(cost, cost_all, cost_none))
    };

    let mut explored = 0.0; // uncertain-state mass explored
    let mut weighted = 0.0; // Σ mass·cost over the explored uncertain states
    let mut states: u64 = 1;
    explored += uncertain_mode_mass;
    weighted += uncertain_mode_mass * cost_mode;
    let mut heap = BinaryHeap::new();
    if !uncertain.is_empty() {
        heap.push(Entry {
            weight: uncertain[0].weight,
            flips: vec![0],
        });
    }
    let unexplored = |explored: f64| fixed_neglected + fixed_mode_mass * (1.0 - explored).max(0.0);
    let budget = options.state_budget.max(1) as u64;
    let mut out_of_time = false;
    while unexplored(explored) > options.delta && states < budget {
        if states.is_multiple_of(256) {
            cancel.check()?;
            if options.out_of_time() {
                out_of_time = !heap.is_empty();
                break;
            }
        }
        let Some(entry) = heap.pop() else { break };
        let mass = uncertain_mode_mass
            * entry
                .flips
                .iter()
                .map(|&f| uncertain[f as usize].ratio)
                .product::<f64>();
        let cost = state_cost(&entry.flips)?;
        explored += mass;
        weighted += mass * cost;
        states += 1;
        // Successors (each subset generated once, never lighter than its parent):
        // append the next index, or replace the last one by it.
        let last = *entry.flips.last().expect("non-empty") as usize;
        if last + 1 < uncertain.len() {
            let next = uncertain[last + 1].weight;
            let mut extended = entry.flips.clone();
            extended.push((last + 1) as u32);
            heap.push(Entry {
                weight: entry.weight + next,
                flips: extended,
            });
            let mut replaced = entry.flips;
            *replaced.last_mut().expect("non-empty") = (last + 1) as u32;
            heap.push(Entry {
                weight: entry.weight - uncertain[last].weight + next,
                flips: replaced,
            });
        }
    }
    let exact = heap.is_empty();
    let missing = if exact {
        fixed_neglected
    } else {
        unexplored(explored)
    };
    Ok(enumerated_estimate(
        Enumerated {
            out_of_time,
            weighted: fixed_mode_mass * weighted,
            explored: fixed_mode_mass * explored,
            missing,
            exact,
            states,
            uncertain_links: uncertain.len(),
        },
        cost_all,
        cost_none,
    ))
}

/// Reused buffers for the per-state Woodbury solve (no allocation per state).
#[derive(Default)]
struct SmallSolver {
    m: Vec<f64>,
    x: Vec<f64>,
    index: Vec<usize>,
}

impl SmallSolver {
    /// C_mode − tr(V_Fᵀ (D_F + W_FF)⁻¹ V_F), or `None` if the system is (near) singular.
    fn woodbury_cost(
        &mut self,
        cost_mode: f64,
        uncertain: &[Uncertain],
        links: &[LinkJacobian],
        flips: &[u32],
        w: &DMatrix<f64>,
        v: &DMatrix<f64>,
    ) -> Option<f64> {
        self.index.clear();
        let mut sign_rows: Vec<(usize, f64, usize, usize)> = Vec::with_capacity(flips.len());
        for &f in flips {
            let u = &uncertain[f as usize];
            let sign = if u.mode_present { -1.0 } else { 1.0 };
            sign_rows.push((self.index.len(), sign, u.rows, u.link));
            self.index.extend(u.offset..u.offset + u.rows);
        }
        let r = self.index.len();
        let c = v.ncols();
        self.m.clear();
        self.m.resize(r * r, 0.0);
        self.x.clear();
        self.x.resize(r * c, 0.0);
        for (i, &gi) in self.index.iter().enumerate() {
            for (j, &gj) in self.index.iter().enumerate() {
                self.m[i * r + j] = w[(gi, gj)];
            }
            for k in 0..c {
                self.x[i * c + k] = v[(gi, k)];
            }
        }
        for &(at, sign, rows, link) in &sign_rows {
            let noise = links[link].noise;
            for i in 0..rows {
                for j in 0..rows {
                    self.m[(at + i) * r + at + j] += sign * noise[(i, j)];
                }
            }
        }
        let scale = self.m.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        solve_in_place(&mut self.m, &mut self.x, r, c, scale)?;
        let mut reduction = 0.0;
        for (i, &gi) in self.index.iter().enumerate() {
            for k in 0..c {
                reduction += v[(gi, k)] * self.x[i * c + k];
            }
        }
        Some(cost_mode - reduction)
    }
}

/// Gaussian elimination with partial pivoting: M X = B (M r×r, B r×c, row-major), X in `b`.
fn solve_in_place(m: &mut [f64], b: &mut [f64], r: usize, c: usize, scale: f64) -> Option<()> {
    let tiny = 1e-14 * scale.max(f64::MIN_POSITIVE);
    for col in 0..r {
        let pivot =
            (col..r).max_by(|&i, &j| m[i * r + col].abs().total_cmp(&m[j * r + col].abs()))?;
        let p = m[pivot * r + col].abs();
        if p.is_nan() || p <= tiny {
            return None;
        }
        if pivot != col {
            for k in 0..r {
                m.swap(col * r + k, pivot * r + k);
            }
            for k in 0..c {
                b.swap(col * c + k, pivot * c + k);
            }
        }
        let d = m[col * r + col];
        for row in (col + 1)..r {
            let f = m[row * r + col] / d;
            if f == 0.0 {
                continue;
            }
            for k in col..r {
                m[row * r + k] -= f * m[col * r + k];
            }
            for k in 0..c {
                b[row * c + k] -= f * b[col * c + k];
            }
        }
    }
    for col in (0..r).rev() {
        let d = m[col * r + col];
        for k in 0..c {
            let mut s = b[col * c + k];
            for j in (col + 1)..r {
                s -= m[col * r + j] * b[j * c + k];
            }
            b[col * c + k] = s / d;
        }
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::MeasurementModel;
    use nalgebra::{Matrix2, Vector2};

    /// Both measurement models, with correlated relative-position noise.
    fn models() -> [MeasurementModel; 2] {
        [
            MeasurementModel::RelativePosition {
                noise: Matrix2::new(0.02, 0.004, 0.004, 0.03),
            },
            MeasurementModel::Range {
                noise_variance: 0.01,
            },
        ]
    }

    /// The two full enumerations — depth-first Kalman updates and the ordered Woodbury
    /// flips — are different algorithms for the same 2^k-state sum: they agree to rounding,
    /// with and without ε-fixed links, for both measurement models.
    #[test]
    fn depth_first_and_ordered_enumerations_agree() {
        let positions = [
            Vector2::new(0.0, 3.0),
            Vector2::new(3.0, 5.0),
            Vector2::new(4.0, 2.0),
        ];
        let anchors = [Vector2::new(0.0, 0.0), Vector2::new(5.0, 5.0)];
        let mut covariance = DMatrix::from_fn(6, 6, |i, j| if i == j { 0.14 } else { 0.0 });
        for (i, j) in [(0, 2), (1, 3), (2, 4), (0, 5)] {
            covariance[(i, j)] = 0.03;
            covariance[(j, i)] = 0.03;
        }
        let prior = PredictedPrior::new(covariance, [0, 2]);
        for model in models() {
            let mut links = Vec::new();
            for a in 0..3 {
                for b in a + 1..3 {
                    links.push(model.jacobian(a, Some(b), positions[a], positions[b]));
                }
                for anchor in anchors {
                    links.push(model.jacobian(a, None, positions[a], anchor));
                }
            }
            // The second set fixes two links at 1e-6 of their other state (ε = 1e-3): both
            // enumerations bound that mass instead of summing it, so neither is exact.
            for (probabilities, exact) in [
                (
                    vec![0.3, 0.55, 0.92, 0.08, 0.5, 0.71, 0.2, 0.97, 0.64],
                    true,
                ),
                (
                    vec![0.3, 1.0 - 1e-6, 0.92, 1e-6, 0.5, 0.0, 0.2, 1.0, 0.64],
                    false,
                ),
            ] {
                let options = StateOptions {
                    epsilon: 1e-3,
                    delta: 0.0,
                    state_budget: usize::MAX,
                    screen: false,
                    stop_at: None,
                    threads: 1,
                    interval_tolerance: 0.0,
                };
                let cancel = Cancel::never();
                let walk =
                    enumerate_depth_first(&prior, &links, &probabilities, options.epsilon, &cancel)
                        .unwrap()
                        .expect("positive definite updates");
                let ordered =
                    enumerate_states(&prior, &links, &probabilities, &options, &cancel).unwrap();
                assert_eq!((walk.exact, ordered.exact), (exact, exact), "{model:?}");
                assert_eq!(walk.states_evaluated, ordered.states_evaluated);
                assert_eq!(walk.uncertain_links, ordered.uncertain_links);
                for (x, y) in [
                    (walk.expected, ordered.expected),
                    (walk.lower, ordered.lower),
                    (walk.upper, ordered.upper),
                    (walk.unexplored_mass, ordered.unexplored_mass),
                ] {
                    assert!(
                        (x - y).abs() <= 1e-12 * y.abs().max(1.0),
                        "{model:?}: {x} vs {y}"
                    );
                }
            }
        }
    }

    /// Four robots and two anchors in a row 2.5 m apart (14 links, 5 of them robot 1's): the
    /// prior, each link's ends (robot a, other end b, the anchors as 4 and 5) and the links.
    fn chain(model: MeasurementModel) -> (PredictedPrior, Vec<(usize, usize)>, Vec<LinkJacobian>) {
        let node = |i: usize| Vector2::new(2.5 * i as f64, 0.3 * (i % 2) as f64);
        let mut covariance = DMatrix::from_fn(8, 8, |i, j| if i == j { 0.2 } else { 0.0 });
        for (i, j) in [(0, 2), (3, 5), (4, 6)] {
            covariance[(i, j)] = 0.04;
            covariance[(j, i)] = 0.04;
        }
        let prior = PredictedPrior::new(covariance, [0, 3]);
        let mut ends = Vec::new();
        let mut links = Vec::new();
        for a in 0..4 {
            for b in a + 1..6 {
                ends.push((a, b));
                let other = (b < 4).then_some(b);
                links.push(model.jacobian(a, other, node(a), node(b)));
            }
        }
        (prior, ends, links)
    }

    /// Screened roots that share the sequential bound's run over the unmoved links: candidates
    /// that differ only in robot 1's links reuse the run the first one made, and each answer
    /// is the one a fresh run gives and brackets the exact expectation (all 2^k states). A
    /// candidate whose moved link is certain does not share (its base differs), and the one
    /// after it reuses the run again. With one certain unmoved link the base inverse comes
    /// from Kalman updates; with five (more rows than d/2 in both models), from a
    /// factorisation.
    #[test]
    fn shared_prefix_roots_equal_fresh_ones_and_bracket_the_exact_cost() {
        for model in models() {
            let (prior, ends, links) = chain(model);
            let moved: Vec<bool> = ends.iter().map(|&(a, b)| a == 1 || b == 1).collect();
            let one_certain = [0.9, 0.4, 0.7, 1.0, 0.3, 0.6, 0.2, 0.5, 0.8];
            let five_certain = [1.0, 1.0, 0.7, 1.0, 0.3, 1.0, 1.0, 0.5, 0.8];
            let candidates = [
                [0.35, 0.8, 0.45, 0.6, 0.25],
                [0.75, 0.2, 0.55, 0.05, 0.9],
                [1.0, 0.5, 0.3, 0.7, 0.15],
                [0.15, 0.65, 0.9, 0.35, 0.5],
            ];
            let screen = StateOptions {
                epsilon: 0.0,
                delta: 0.0,
                state_budget: 1,
                screen: true,
                stop_at: None,
                threads: 1,
                interval_tolerance: 0.0,
            };
            let exhaustive = StateOptions {
                state_budget: usize::MAX,
                screen: false,
                ..screen
            };
            let cancel = Cancel::never();
            for unmoved in [one_certain, five_certain] {
                let mut shared = SharedPrefix {
                    moved: moved.clone(),
                    start: None,
                };
                for (k, moved_p) in candidates.iter().enumerate() {
                    let (mut u, mut m) = (unmoved.iter(), moved_p.iter());
                    let probabilities: Vec<f64> = moved
                        .iter()
                        .map(|&is_moved| *if is_moved { m.next() } else { u.next() }.unwrap())
                        .collect();
                    let run = |shared: &mut SharedPrefix| {
                        screened_cost_below(
                            &prior,
                            &links,
                            &probabilities,
                            &screen,
                            None,
                            shared,
                            &cancel,
                        )
                        .unwrap()
                    };
                    let reused = run(&mut shared);
                    assert!(
                        shared.start.is_some(),
                        "the first candidate runs the prefix"
                    );
                    let fresh = run(&mut SharedPrefix {
                        moved: moved.clone(),
                        start: None,
                    });
                    assert_eq!(reused, fresh, "{model:?} {unmoved:?} candidate {k}");
                    let exact = expected_cost(&prior, &links, &probabilities, &exhaustive, &cancel)
                        .unwrap();
                    assert!(exact.exact && !reused.exact, "{model:?} candidate {k}");
                    assert!(
                        reused.lower <= exact.expected * (1.0 + 1e-12)
                            && exact.expected <= reused.upper * (1.0 + 1e-12),
                        "{model:?} candidate {k}: {exact:?} outside {reused:?}"
                    );
                }
            }
        }
    }

    /// Every link certainly present or absent (the baseline's mean distances): one state,
    /// answered exactly by Jensen's bound, equal to that state's Kalman posterior (the
    /// depth-first walk) to rounding, for both models and with or without a bar.
    #[test]
    fn a_single_link_state_is_answered_exactly() {
        for model in models() {
            let (prior, _, links) = chain(model);
            let probabilities: Vec<f64> = (0..links.len())
                .map(|l| if l % 3 == 0 { 0.0 } else { 1.0 })
                .collect();
            let options = StateOptions {
                epsilon: 1e-9,
                delta: 1e-4,
                state_budget: 4096,
                screen: true,
                stop_at: None,
                threads: 1,
                interval_tolerance: 0.0,
            };
            let cancel = Cancel::never();
            let walk = enumerate_depth_first(&prior, &links, &probabilities, 0.0, &cancel)
                .unwrap()
                .expect("positive definite updates");
            for bar in [None, Some(0.0), Some(f64::NEG_INFINITY)] {
                let one =
                    expected_cost_below(&prior, &links, &probabilities, &options, bar, &cancel)
                        .unwrap();
                assert!(
                    one.exact && !one.pruned && one.states_evaluated == 1,
                    "{one:?}"
                );
                assert_eq!((one.lower, one.upper), (one.expected, one.expected));
                assert!(
                    (one.expected - walk.expected).abs() <= 1e-12 * walk.expected,
                    "{model:?}: {one:?} vs {walk:?}"
                );
            }
        }
    }

    /// The base inverse by Kalman updates is the inverse of the base information (prior
    /// plus the certain links), to rounding, for both models and one to five certain links.
    #[test]
    fn the_certain_links_posterior_inverts_the_base() {
        for model in models() {
            let (prior, _, links) = chain(model);
            for certain in 1..=5 {
                let probabilities: Vec<f64> = (0..links.len())
                    .map(|l| {
                        if l % 3 == 0 && l / 3 < certain {
                            1.0
                        } else {
                            0.5
                        }
                    })
                    .collect();
                let mut base = prior.information().expect("an SPD prior").clone();
                for (jac, _) in links.iter().zip(&probabilities).filter(|(_, p)| **p == 1.0) {
                    jac.add_information(&mut base, 1.0);
                }
                let updated = certain_posterior(&prior, &links, &probabilities).unwrap();
                let inverted = base.try_inverse().expect("an SPD base");
                let error = (&updated - &inverted).abs().max();
                assert!(
                    error <= 1e-12 * inverted.abs().max(),
                    "{model:?}, {certain} certain: {error:e}"
                );
                assert!(updated != prior.covariance, "the updates changed it");
            }
        }
    }
}
