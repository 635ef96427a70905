//! [`plan_horizon`]: the followers' first joint action of least expected cost over H steps,
//! by expectimax over link states (issue 26; the OS-MDP of eqs. 18–20 is its H = 1).
//!
//! Semantics. Step t = 0, …, H − 1 from a belief b_t (mean μ, covariance P):
//!
//! 1. the followers take a joint action a_t, the leaders their step-t control
//!    (`leader_controls[t]`), and the belief is predicted as the one-step planner does:
//!    μ⁺ = μ + u, P⁺ = P + blockdiag(Qᵢ) (eq. 21);
//! 2. the link state s_t is random: every link independent given b_t and a_t, with the
//!    probability the [`LinkPredictor`] computes from the belief before the move (eqs. 18,
//!    20), exactly as in [`crate::planner::plan`];
//! 3. the belief is updated with s_t's measurements: P ← (P⁺⁻¹ + Σ_{l ∈ s_t} Hₗᵀ Rₗ⁻¹ Hₗ)⁻¹
//!    (eq. 19, the EKF covariance update, Jacobians at μ⁺). **Decision:** the means stay at
//!    their predicted values μ⁺. The measured values are unknown at planning time and their
//!    expected innovation is zero; carrying the means along the mean path is the certainty-
//!    equivalent choice (it ignores how the spread of the future means would change the next
//!    links' probabilities and, for range links, their Jacobians);
//! 4. the next joint action is chosen optimally for that belief.
//!
//! The value is V_H(b) = tr_L(P) (the leaders' block, the cost of eq. 19) and
//! V_t(b) = min_a Σ_s p(s | b, a) V_{t+1}(update(b, a, s)): for H = 1 exactly eq. 20. The last
//! step, V_{H−1}, is the one-step planner's expectation itself (`states.rs` or the shared
//! state table, with its ε-fixing of links and its rigorous interval); the steps before it
//! enumerate link states here.
//!
//! Pruning and bounds. At a step before the last, a link with p < ε is taken absent and one
//! with p > 1 − ε present (`PlanOptions::epsilon`, as the one-step planner fixes them), and
//! the states where one of them is otherwise are bounded as pruned ones are. A link state
//! whose probability is below
//! [`HorizonOptions::prune_below`] is not expanded (every state below a prefix of the link
//! enumeration whose mass is below it: each of them is lighter still); its mass m enters the
//! interval as [m·V_floor, m·V_ceiling], rigorous because the covariance recursion is monotone
//! in the PSD order (a measurement only adds information; P ⪯ P' stays ordered through a
//! prediction and a Kalman update):
//!
//! - V_ceiling = tr_L(P⁺) + k·Σ_{leaders} tr Qᵢ, no link ever measured again (k steps left);
//! - V_floor = tr_L of P⁺ updated with every link of this step that has p > 0, then k times
//!   predicted and updated with every possible link of the team, a range link replaced by a
//!   relative-position link of noise σ²I (its information uuᵀ/σ² ⪯ I/σ²), whatever the
//!   future actions, probabilities and means.
//!
//! Each node's value is an interval [min_a lower_a, min_a upper_a] around the chosen action's
//! estimate; the answer is the chosen first action with its own interval, exact when no state
//! was pruned and every value below it was exact (a node's minimum is exact when its chosen
//! action's value is and every other action's is exact or bounded below by the chosen one's
//! upper bound: an ε-fixed link of a losing action does not make the minimum inexact). With
//! [`HorizonOptions::branch_and_bound`], an action whose floor is beyond (the tie tolerance)
//! the least upper bound found so far at its node is skipped: it cannot be optimal.
//!
//! Actions at every step: every follower's moves feasible from its (predicted) mean, all
//! joint actions, in lexicographic order; ties go to the first (`TieBreak::First`, whatever
//! `PlanOptions::tie_break`). A node with more joint actions than `PlanOptions::action_budget`
//! is [`PlanError::TooManyJointActions`]: the H-step search is exhaustive only.
//!
//! Planning time. Once `PlanOptions::planning_time` has passed, every link state not yet
//! expanded is dropped as a pruned one is (its mass bounded by the floor and the ceiling), and
//! a node evaluates no further joint action: its value's lower end becomes the least of its
//! evaluated actions' and the node's own floor (every action's value is above it), so every
//! interval stays rigorous. The root answers with the best first action evaluated so far
//! (`HorizonPlan::budget_exhausted`). `cancel` is checked per joint action and per link state.

use std::time::Instant;

use nalgebra::{DMatrix, Matrix2, Vector2};

use super::cost::PredictedPrior;
use super::kalman::CovarianceUpdate;
use super::links::{LinkPredictor, possible_links};
use super::outcome::{CostEstimate, Plan, PlanError, PlannedLink, beyond, ties, within};
use super::plan::{self as one_step, Prepared};
use super::problem::{PlanOptions, PlanWorld, PlanningProblem, StateOptions};
use super::search::joint_count;
use crate::belief::{Role, TeamBelief};
use crate::cancel::Cancel;
use crate::ekf;
use crate::measurement::{LinkJacobian, MeasurementModel};

/// What the H-step planner minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HorizonObjective {
    /// The expected leaders' trace after the H-th step (issue 26's objective).
    #[default]
    FinalTrace,
    /// The expected sum of the leaders' traces after each of the H steps: a receding-horizon
    /// planner re-plans every step, and a final-step cost alone lets it put off the gain
    /// (docs/planner.md, "Looking ahead").
    SumOfTraces,
}

/// Options of the H-step planner beyond [`PlanOptions`]; [`Default`]: exact (no pruning),
/// branch and bound on, the final trace minimised.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HorizonOptions {
    /// What is minimised.
    pub objective: HorizonObjective,
    /// Link states of a step before the last whose probability is below this are not expanded;
    /// their mass is bounded (module docs). 0: every state of non-zero probability.
    pub prune_below: f64,
    /// Skip an action whose rigorous floor is beyond the best upper bound at its node.
    pub branch_and_bound: bool,
}

impl HorizonOptions {
    /// The service's default for `horizon` steps (paper team, docs/planner.md): exact up to
    /// H = 2 (22 ms); states below 1e-3 bounded at H = 3 (0.45 s instead of 16 s exact, the
    /// same first action on 8 of 8 varied teams) and below 1e-2 from H = 4 (19 s).
    pub fn for_horizon(horizon: usize) -> Self {
        Self {
            prune_below: match horizon {
                0..=2 => 0.0,
                3 => 1e-3,
                _ => 1e-2,
            },
            ..Self::default()
        }
    }
}

impl Default for HorizonOptions {
    fn default() -> Self {
        Self {
            objective: HorizonObjective::FinalTrace,
            prune_below: 0.0,
            branch_and_bound: true,
        }
    }
}

/// The H-step planner's answer and what it did to get it.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonPlan {
    /// The first step as a [`Plan`]: the first joint action, its feasible move counts and
    /// links, and, in its cost fields, the expected trace of the leaders' covariance after H
    /// steps (taking that action, then acting optimally: module docs) with its rigorous
    /// interval. `states_evaluated` counts link states at every step (the last step's as the
    /// one-step planner counts them), `actions_evaluated` joint actions at every node, skipped
    /// ones included; `tied_actions`, `unexplored_mass` and `uncertain_links` are the first
    /// step's.
    pub plan: Plan,
    /// H, the number of steps looked ahead.
    pub horizon: usize,
    /// Beliefs whose actions were evaluated (the root included).
    pub nodes_expanded: u64,
    /// Joint actions skipped by branch and bound (floor beyond the best upper bound).
    pub actions_pruned: u64,
}

/// [`plan_horizon_in`] in the paper's world ([`PlanWorld::default`]).
pub fn plan_horizon(
    problem: &PlanningProblem,
    leader_controls: &[Vec<Vector2<f64>>],
    horizon: usize,
    options: &PlanOptions,
    horizon_options: &HorizonOptions,
    cancel: &Cancel,
) -> Result<HorizonPlan, PlanError> {
    plan_horizon_in(
        problem,
        &PlanWorld::default(),
        leader_controls,
        horizon,
        options,
        horizon_options,
        cancel,
    )
}

/// The followers' first joint action over `horizon` ≥ 1 steps (module docs), in `world`.
/// `leader_controls[t][k]` is the k-th leader's (robot order) move at step t, one list per
/// step; it replaces the leaders' `control` in the problem's team (for H = 1 pass those to get
/// [`crate::planner::plan_in`]'s answer).
pub fn plan_horizon_in(
    problem: &PlanningProblem,
    world: &PlanWorld,
    leader_controls: &[Vec<Vector2<f64>>],
    horizon: usize,
    options: &PlanOptions,
    horizon_options: &HorizonOptions,
    cancel: &Cancel,
) -> Result<HorizonPlan, PlanError> {
    let invalid = |m: &str| Err(PlanError::InvalidProblem(m.to_string()));
    if horizon == 0 {
        return invalid("horizon must be ≥ 1");
    }
    if leader_controls.len() != horizon {
        return invalid("one list of leader controls per step of the horizon");
    }
    let leaders = problem.team.leaders().count();
    if leader_controls.iter().any(|step| step.len() != leaders) {
        return invalid("one control per leader at every step");
    }
    if leader_controls
        .iter()
        .flatten()
        .any(|u| !u.iter().all(|v| v.is_finite()))
    {
        return invalid("non-finite leader control");
    }
    let prune_below = horizon_options.prune_below;
    if !(prune_below.is_finite() && (0.0..1.0).contains(&prune_below)) {
        return invalid("prune_below must be in [0, 1)");
    }
    let stop_at = options
        .planning_time
        .and_then(|budget| Instant::now().checked_add(budget));
    let team = &problem.team;
    let leader_noise: f64 = team
        .robots
        .iter()
        .filter(|r| r.role == Role::Leader)
        .map(|r| r.motion_noise.trace())
        .sum();
    let mut search = Search {
        problem,
        world,
        leader_controls,
        horizon,
        options,
        horizon_options,
        state_options: StateOptions {
            epsilon: options.epsilon,
            delta: options.delta,
            state_budget: options.state_budget,
            screen: false,
            stop_at: None,
            threads: options.threads,
            interval_tolerance: options.interval_tolerance,
        },
        cancel,
        dominating: dominating_links(team.robot_count(), team.anchors.len(), &problem.model),
        leader_noise,
        counters: Counters::default(),
        stop_at,
        out_of_time: false,
    };
    let root = search.node(with_controls(team.clone(), leader_controls, 0), 0)?;
    let first = root.root.unwrap_or_default();
    let chosen = root.chosen;
    Ok(HorizonPlan {
        plan: Plan {
            follower_controls: root.controls,
            feasible_actions: first.feasible_actions,
            expected_cost: chosen.expected,
            cost_lower: chosen.lower,
            cost_upper: chosen.upper,
            cost_exact: chosen.exact,
            actions_exhaustive: !search.out_of_time,
            states_evaluated: search.counters.states,
            actions_evaluated: search.counters.actions,
            links: first.links,
            tied_actions: first.tied_actions,
            unexplored_mass: chosen.unexplored_mass,
            uncertain_links: chosen.uncertain_links,
            budget_exhausted: search.out_of_time,
        },
        horizon,
        nodes_expanded: search.counters.nodes,
        actions_pruned: search.counters.pruned,
    })
}

/// An expected cost with its rigorous interval.
#[derive(Debug, Clone, Copy)]
struct Value {
    expected: f64,
    lower: f64,
    upper: f64,
    exact: bool,
    /// This step's link-state mass not expanded (ε-fixed, pruned or out of time).
    unexplored_mass: f64,
    /// This step's links whose state was enumerated.
    uncertain_links: u32,
}

impl Value {
    fn of(estimate: &CostEstimate) -> Self {
        Self {
            expected: estimate.expected,
            lower: estimate.lower,
            upper: estimate.upper,
            exact: estimate.exact && !estimate.budget_exhausted,
            unexplored_mass: estimate.unexplored_mass,
            uncertain_links: estimate.uncertain_links as u32,
        }
    }
}

/// A node's answer: its value V_t (an interval over its actions) and its chosen action.
struct NodeValue {
    value: Value,
    chosen: Value,
    controls: Vec<(usize, Vector2<f64>)>,
    /// At the root only: what the first step's [`Plan`] reports beyond the value.
    root: Option<FirstStep>,
}

/// The root's feasible move counts, the chosen action's links and the actions tied with it.
#[derive(Default)]
struct FirstStep {
    feasible_actions: Vec<usize>,
    links: Vec<PlannedLink>,
    tied_actions: u32,
}

#[derive(Default)]
struct Counters {
    nodes: u64,
    states: u64,
    actions: u64,
    pruned: u64,
}

struct Search<'a> {
    problem: &'a PlanningProblem,
    world: &'a PlanWorld,
    leader_controls: &'a [Vec<Vector2<f64>>],
    horizon: usize,
    options: &'a PlanOptions,
    horizon_options: &'a HorizonOptions,
    state_options: StateOptions,
    cancel: &'a Cancel,
    /// Every possible link with at least its real information (the floor's future steps).
    dominating: Vec<LinkJacobian>,
    /// Σ over the leaders of tr Qᵢ: the ceiling's growth per step.
    leader_noise: f64,
    counters: Counters,
    /// When the planning-time budget runs out (module docs).
    stop_at: Option<Instant>,
    /// The budget has run out (latched: once out, every later check is too).
    out_of_time: bool,
}

/// A bound on the leaders' traces from a step to the last: the last one and their sum.
#[derive(Debug, Clone, Copy)]
struct Bound {
    last: f64,
    sum: f64,
}

/// The link states of one joint action at a step before the last (what the enumeration needs).
struct Branching<'b> {
    /// The uncertain links (0 < p < 1), with their probabilities.
    uncertain: &'b [(LinkJacobian, f64)],
    /// The belief after the move, whose covariance each state replaces.
    moved: &'b TeamBelief,
    step: usize,
    /// The leaders' coordinates in the covariance.
    leader_coords: &'b [usize],
}

impl Branching<'_> {
    fn leader_trace(&self, covariance: &DMatrix<f64>) -> f64 {
        self.leader_coords.iter().map(|&c| covariance[(c, c)]).sum()
    }
}

/// Sums over the expanded link states.
#[derive(Default)]
struct Sums {
    weighted: f64,
    lower: f64,
    upper: f64,
    explored: f64,
    dropped: f64,
    exact: bool,
}

impl Search<'_> {
    /// V_t of `team` (its leaders' controls those of step `step`) and its chosen action.
    fn node(&mut self, team: TeamBelief, step: usize) -> Result<NodeValue, PlanError> {
        self.counters.nodes += 1;
        let problem = PlanningProblem {
            team,
            range: self.problem.range,
            model: self.problem.model,
            follower_actions: self.problem.follower_actions.clone(),
        };
        let Prepared {
            followers,
            lists,
            radix,
            ranges,
        } = one_step::prepare(&problem, self.world)?;
        self.cancel.check()?;
        let total = joint_count(&radix);
        if total.is_none_or(|total| total > self.options.action_budget) {
            return Err(PlanError::TooManyJointActions {
                joint_actions: total.map_or(u64::MAX, |t| t as u64),
                budget: self.options.action_budget,
            });
        }
        let team = &problem.team;
        let prior = PredictedPrior::new(ekf::predicted_covariance(team), team.leaders());
        let mut predictor = LinkPredictor::in_world(
            team,
            problem.model,
            ranges,
            one_step::method(self.options),
            self.options.assume_independent,
            lists.clone(),
            one_step::sight(self.world),
        );
        let remaining = self.horizon - 1 - step;
        let mut table = if remaining == 0 {
            let sweep = radix.iter().sum();
            one_step::shared_state_table(&problem, self.options, &prior, &predictor, sweep)
        } else {
            None
        };
        if let Some(table) = &table {
            self.counters.states += table.states();
        }
        let mut evaluated: Vec<(Vec<usize>, Value)> = Vec::new();
        let mut best_upper = f64::INFINITY;
        let mut joint = vec![0; radix.len()];
        let mut complete = true;
        loop {
            self.cancel.check()?;
            if !evaluated.is_empty() && self.expired() {
                complete = false;
                break;
            }
            self.counters.actions += 1;
            let bar = (self.horizon_options.branch_and_bound && best_upper.is_finite())
                .then_some(best_upper);
            let value = if remaining == 0 {
                let estimate = match &mut table {
                    Some(table) => {
                        let probabilities = predictor.joint_probabilities(&joint, self.cancel)?;
                        table.expected(probabilities, &self.state_options)
                    }
                    None => one_step::evaluate_joint_below(
                        &mut predictor,
                        &prior,
                        &joint,
                        &self.state_options,
                        bar,
                        self.cancel,
                    )?,
                };
                if table.is_none() {
                    self.counters.states += estimate.states_evaluated;
                }
                (!estimate.pruned).then(|| Value::of(&estimate))
            } else {
                self.expand(team, &mut predictor, &prior, &joint, step, bar)?
            };
            match value {
                Some(value) => {
                    best_upper = best_upper.min(value.upper);
                    evaluated.push((joint.clone(), value));
                }
                None => self.counters.pruned += 1,
            }
            if !next_joint(&mut joint, &radix) {
                break;
            }
        }
        // The least expected cost, the first of those tied with it (as `search::choose`).
        let min = evaluated
            .iter()
            .map(|(_, v)| v.expected)
            .fold(f64::INFINITY, f64::min);
        let (chosen_joint, chosen) = evaluated
            .iter()
            .find(|(_, v)| ties(v.expected, min))
            .cloned()
            .expect("the first joint action is never pruned (no bar yet)");
        let value = Value {
            expected: chosen.expected,
            // An action not evaluated for want of time is bounded below by the node's floor.
            lower: evaluated
                .iter()
                .map(|(_, v)| v.lower)
                .chain((!complete).then(|| self.node_floor(&prior, remaining)))
                .fold(f64::INFINITY, f64::min),
            upper: evaluated
                .iter()
                .map(|(_, v)| v.upper)
                .fold(f64::INFINITY, f64::min),
            // The minimum is exact when the chosen action's value is and every other action
            // is exact too or cannot be below it (its lower bound is at or above the chosen
            // one's upper bound).
            exact: complete
                && chosen.exact
                && evaluated
                    .iter()
                    .all(|(_, v)| v.exact || v.lower >= chosen.upper),
            ..chosen
        };
        let controls = followers
            .iter()
            .zip(&chosen_joint)
            .zip(&lists)
            .map(|((&i, &a), list)| (i, list[a]))
            .collect();
        let root = (step == 0).then(|| FirstStep {
            feasible_actions: radix.clone(),
            links: one_step::planned_links(&mut predictor, &chosen_joint),
            tied_actions: evaluated
                .iter()
                .filter(|(_, v)| ties(v.expected, min))
                .count() as u32,
        });
        Ok(NodeValue {
            value: Value {
                expected: within(value.expected, value.lower, value.upper),
                ..value
            },
            chosen,
            controls,
            root,
        })
    }

    /// The planning-time budget has run out (checked once per link state and joint action:
    /// a clock read is far cheaper than either).
    fn expired(&mut self) -> bool {
        if !self.out_of_time
            && let Some(stop_at) = self.stop_at
        {
            self.out_of_time = Instant::now() >= stop_at;
        }
        self.out_of_time
    }

    /// A lower bound on every action's value at a node `remaining` steps before the last:
    /// its predicted prior updated with every link at its dominating information at this
    /// step and each later one.
    fn node_floor(&self, prior: &PredictedPrior, remaining: usize) -> f64 {
        self.objective_of(self.floor(
            &prior.covariance,
            &self.dominating,
            remaining,
            &prior.leader_coords,
        ))
    }

    /// The part of a trace sequence's bound the objective counts.
    fn objective_of(&self, bound: Bound) -> f64 {
        match self.horizon_options.objective {
            HorizonObjective::FinalTrace => bound.last,
            HorizonObjective::SumOfTraces => bound.sum,
        }
    }

    /// Σ_s p(s | b, a) V_{t+1}(update(b, a, s)) for the joint action `joint` at a step
    /// before the last, or `None` when its floor is beyond `bar` (branch and bound).
    fn expand(
        &mut self,
        team: &TeamBelief,
        predictor: &mut LinkPredictor<'_>,
        prior: &PredictedPrior,
        joint: &[usize],
        step: usize,
        bar: Option<f64>,
    ) -> Result<Option<Value>, PlanError> {
        let remaining = self.horizon - 1 - step;
        let (jacobians, probabilities) = predictor.joint_outcomes(joint, self.cancel)?;
        // As the one-step planner does (`PlanOptions::epsilon`), a link with p < ε is taken
        // absent and one with p > 1 − ε present; the states where one of them is otherwise
        // (mass 1 − `fixed`) are bounded by the floor and the ceiling, not expanded.
        let epsilon = self.options.epsilon;
        let mut certain = Vec::new();
        let mut uncertain = Vec::new();
        let mut possible = Vec::new();
        let mut fixed = 1.0;
        for (jac, &p) in jacobians.iter().zip(probabilities) {
            let p = crate::link::clamp_probability(p);
            if jac.rows == 0 || p == 0.0 {
                continue;
            }
            possible.push(*jac);
            if p < epsilon {
                fixed *= 1.0 - p;
            } else if p == 1.0 || p > 1.0 - epsilon {
                fixed *= p;
                certain.push(*jac);
            } else {
                uncertain.push((*jac, p));
            }
        }
        let floor = self.floor(
            &prior.covariance,
            &possible,
            remaining,
            &prior.leader_coords,
        );
        let floor = self.objective_of(floor);
        if let Some(bar) = bar
            && beyond(floor, bar)
        {
            return Ok(None);
        }
        // No link measured again: the trace grows by the leaders' noise at every step.
        let unmeasured = prior.leader_trace(&prior.covariance);
        let ceiling = self.objective_of(Bound {
            last: unmeasured + remaining as f64 * self.leader_noise,
            sum: (0..=remaining)
                .map(|j| unmeasured + j as f64 * self.leader_noise)
                .sum(),
        });
        let mut moved = with_controls(team.clone(), self.leader_controls, step + 1);
        for i in 0..team.robot_count() {
            let u = predictor.control(i, joint);
            moved.mean[2 * i] += u.x;
            moved.mean[2 * i + 1] += u.y;
        }
        let mut start = prior.covariance.clone();
        let mut update = CovarianceUpdate::new(start.nrows());
        for jac in &certain {
            update
                .apply(&mut start, jac, 1.0)
                .ok_or(PlanError::Numerical(ekf::EkfError::NotPositiveDefinite))?;
        }
        let branching = Branching {
            uncertain: &uncertain,
            moved: &moved,
            step,
            leader_coords: &prior.leader_coords,
        };
        let mut sums = Sums {
            exact: true,
            ..Sums::default()
        };
        sums.dropped = 1.0 - fixed;
        self.states(&branching, 0, start, fixed, &mut update, &mut sums)?;
        let lower = sums.lower + sums.dropped * floor;
        let upper = sums.upper + sums.dropped * ceiling;
        let (lower, upper) = (lower.min(upper), lower.max(upper));
        let expected = if sums.explored > 0.0 {
            within(sums.weighted / sums.explored, lower, upper)
        } else {
            0.5 * (lower + upper)
        };
        Ok(Some(Value {
            expected,
            lower,
            upper,
            exact: sums.exact && sums.dropped == 0.0,
            unexplored_mass: sums.dropped,
            uncertain_links: uncertain.len() as u32,
        }))
    }

    /// The states of the uncertain links `depth..` below a prefix of mass `mass` whose
    /// covariance is `covariance`: each expanded one recurses into V_{t+1}; a prefix whose
    /// mass is below the pruning threshold is dropped whole.
    fn states(
        &mut self,
        branching: &Branching<'_>,
        depth: usize,
        covariance: DMatrix<f64>,
        mass: f64,
        update: &mut CovarianceUpdate,
        sums: &mut Sums,
    ) -> Result<(), PlanError> {
        if mass < self.horizon_options.prune_below || self.expired() {
            sums.dropped += mass;
            return Ok(());
        }
        let Some(&(jac, p)) = branching.uncertain.get(depth) else {
            self.cancel.check()?;
            self.counters.states += 1;
            // The trace after this step's update counts too when the traces are summed.
            let stage = match self.horizon_options.objective {
                HorizonObjective::FinalTrace => 0.0,
                HorizonObjective::SumOfTraces => branching.leader_trace(&covariance),
            };
            let mut next = branching.moved.clone();
            next.covariance = covariance;
            let child = self.node(next, branching.step + 1)?.value;
            sums.weighted += mass * (stage + child.expected);
            sums.lower += mass * (stage + child.lower);
            sums.upper += mass * (stage + child.upper);
            sums.explored += mass;
            sums.exact &= child.exact;
            return Ok(());
        };
        // Present first, then absent (the order of `state_walk`).
        let mut present = covariance.clone();
        update
            .apply(&mut present, &jac, 1.0)
            .ok_or(PlanError::Numerical(ekf::EkfError::NotPositiveDefinite))?;
        self.states(branching, depth + 1, present, mass * p, update, sums)?;
        self.states(
            branching,
            depth + 1,
            covariance,
            mass * (1.0 - p),
            update,
            sums,
        )
    }

    /// A lower bound on V_{t+1} of every state of this step: `prior` updated with every
    /// `possible` link, then `remaining` steps of prediction and an update with every link of
    /// the team at its dominating information (module docs). 0 on a numerical failure (every
    /// cost is a trace of a covariance, ≥ 0).
    fn floor(
        &self,
        prior: &DMatrix<f64>,
        possible: &[LinkJacobian],
        remaining: usize,
        leader_coords: &[usize],
    ) -> Bound {
        let zero = Bound {
            last: 0.0,
            sum: 0.0,
        };
        let mut p = prior.clone();
        let mut update = CovarianceUpdate::new(p.nrows());
        let mut all = |p: &mut DMatrix<f64>, links: &[LinkJacobian]| {
            links.iter().all(|jac| update.apply(p, jac, 1.0).is_some())
        };
        let trace = |p: &DMatrix<f64>| -> f64 {
            leader_coords
                .iter()
                .map(|&c| p[(c, c)])
                .sum::<f64>()
                .max(0.0)
        };
        if !all(&mut p, possible) {
            return zero;
        }
        let mut sum = trace(&p);
        for _ in 0..remaining {
            for (i, robot) in self.problem.team.robots.iter().enumerate() {
                let mut view = p.fixed_view_mut::<2, 2>(2 * i, 2 * i);
                view += robot.motion_noise;
            }
            if !all(&mut p, &self.dominating) {
                return zero;
            }
            sum += trace(&p);
        }
        Bound {
            last: trace(&p),
            sum,
        }
    }
}

/// `team` with its leaders' controls those of step `step` (zero past the horizon's last step)
/// and its followers' zero.
fn with_controls(
    mut team: TeamBelief,
    leader_controls: &[Vec<Vector2<f64>>],
    step: usize,
) -> TeamBelief {
    let mut leader = 0;
    for robot in &mut team.robots {
        robot.control = match robot.role {
            Role::Leader => {
                let u = leader_controls
                    .get(step)
                    .map_or_else(Vector2::zeros, |step| step[leader]);
                leader += 1;
                u
            }
            Role::Follower => Vector2::zeros(),
        };
    }
    team
}

/// Every possible link of a team with at least the information a real one can carry: the
/// relative-position links themselves (their Jacobian does not depend on the means), and for
/// range links a relative-position link of noise σ²I (uuᵀ/σ² ⪯ I/σ² for a unit u).
fn dominating_links(robots: usize, anchors: usize, model: &MeasurementModel) -> Vec<LinkJacobian> {
    possible_links(robots, anchors)
        .into_iter()
        .map(|spec| {
            let b = (spec.b < robots).then_some(spec.b);
            match *model {
                MeasurementModel::RelativePosition { .. } => {
                    model.jacobian(spec.a, b, Vector2::zeros(), Vector2::zeros())
                }
                MeasurementModel::Range { noise_variance } => LinkJacobian {
                    a: spec.a,
                    b,
                    rows: 2,
                    coeff: Matrix2::identity(),
                    noise: Matrix2::identity() * noise_variance,
                },
            }
        })
        .collect()
}

/// The next joint action in lexicographic order (the last follower fastest, as the one-step
/// exhaustive search), or `false` after the last.
fn next_joint(joint: &mut [usize], radix: &[usize]) -> bool {
    for f in (0..joint.len()).rev() {
        joint[f] += 1;
        if joint[f] < radix[f] {
            return true;
        }
        joint[f] = 0;
    }
    false
}
