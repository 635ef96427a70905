//! Planner back ends used only by the reproduction: the A-optimality baseline with its ties
//! broken by the expected trace, and a wrapper that counts how Algorithm 1 decided the links
//! the planner is asked about.

use std::collections::BTreeMap;

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use clamp_domain::cancel::Cancel;
use clamp_domain::link::{LinkQuery, Method, NodeBelief, Regulation, predict};
use clamp_domain::planner::{
    LinkPredictor, Plan, PlanOptions, PlanningProblem, PredictedPrior, StateOptions, TieBreak,
    evaluate_joint, possible_links,
};

use crate::{BackendError, InProcess, PlannerBackend};

/// The planner's tie tolerance (relative), as in `clamp_domain::planner` (`ties`).
const TIE_TOLERANCE: f64 = 1e-12;

fn ties(a: f64, b: f64) -> bool {
    (a - b).abs() <= TIE_TOLERANCE * a.abs().max(b.abs())
}

/// A-optimality [30] whose ties are broken by something meaningful: among the joint actions
/// of least mean-distance cost (links present iff the predicted mean distance is ≤ ρ), the one
/// of least *expected* leader trace, with link probabilities by the exact method (the OS-MDP's
/// cost, eq. 20). Remaining ties follow `options.tie_break`. Exhaustive over the joint actions
/// (25 for the paper's team).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct TieBrokenBaseline;

impl PlannerBackend for TieBrokenBaseline {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        let team = &problem.team;
        let followers: Vec<usize> = team.followers().collect();
        let k = problem.follower_actions.len();
        let joints: Vec<Vec<usize>> = (0..k.pow(followers.len() as u32))
            .map(|mut index| {
                // Enumeration order of the planner: the first follower's action varies slowest.
                let mut joint = vec![0; followers.len()];
                for slot in joint.iter_mut().rev() {
                    *slot = index % k;
                    index /= k;
                }
                joint
            })
            .collect();
        let prior = PredictedPrior::new(
            clamp_domain::ekf::predicted_covariance(team),
            team.leaders(),
        );
        let state_options = StateOptions {
            epsilon: options.epsilon,
            delta: options.delta,
            state_budget: options.state_budget,
            screen: false,
            stop_at: None,
            threads: 1,
            interval_tolerance: 0.0,
        };
        let cancel = Cancel::never();
        let costs = |method: Method, candidates: &[usize]| -> Result<Vec<f64>, BackendError> {
            let mut predictor = LinkPredictor::new(
                team,
                problem.model,
                problem.range,
                method,
                options.assume_independent,
                &problem.follower_actions,
            );
            candidates
                .iter()
                .map(|&j| {
                    Ok(
                        evaluate_joint(&mut predictor, &prior, &joints[j], &state_options, &cancel)
                            .map_err(BackendError::Plan)?
                            .expected,
                    )
                })
                .collect()
        };
        let all: Vec<usize> = (0..joints.len()).collect();
        let baseline = costs(Method::MeanDistance, &all)?;
        let least = baseline.iter().copied().fold(f64::INFINITY, f64::min);
        let tied: Vec<usize> = all
            .into_iter()
            .filter(|&j| ties(baseline[j], least))
            .collect();
        let expected = costs(Method::Exact, &tied)?;
        let best = expected.iter().copied().fold(f64::INFINITY, f64::min);
        let still_tied: Vec<usize> = (0..tied.len())
            .filter(|&t| ties(expected[t], best))
            .collect();
        let pick = match options.tie_break {
            TieBreak::First => 0,
            TieBreak::Random { seed } => {
                ChaCha8Rng::seed_from_u64(seed).random_range(0..still_tied.len())
            }
        };
        let chosen = tied[still_tied[pick]];
        let cost = baseline[chosen];
        Ok(Plan {
            follower_controls: followers
                .iter()
                .zip(&joints[chosen])
                .map(|(&i, &a)| (i, problem.follower_actions[a]))
                .collect(),
            // No workspace in the reproduction: every move is feasible.
            feasible_actions: vec![problem.follower_actions.len(); followers.len()],
            expected_cost: cost,
            cost_lower: cost,
            cost_upper: cost,
            cost_exact: true,
            actions_exhaustive: true,
            states_evaluated: 0,
            actions_evaluated: (joints.len() + tied.len()) as u64,
            links: Vec::new(),
            // The baseline's own ties: what the expected trace had to decide.
            tied_actions: tied.len() as u32,
            unexplored_mass: 0.0,
            uncertain_links: 0,
            budget_exhausted: false,
        })
    }
}

/// How Algorithm 1 decided the link predictions of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct RegulationCounts {
    /// Distinct link predictions (link × difference of the two ends' moves, per step).
    pub predictions: u64,
    pub three_delta_low: u64,
    pub three_delta_high: u64,
    /// The (ACE) series value was used and lay in [0, 1].
    pub series: u64,
    /// The series value lay outside [0, 1] and was clamped (`docs/algorithm1.md`, D6).
    pub clamped: u64,
    /// Lines 28–30.
    pub saltation: u64,
    pub singular: u64,
    /// The series had no float64 value (D7).
    pub series_error: u64,
}

impl RegulationCounts {
    pub(super) fn add(&mut self, other: &Self) {
        self.predictions += other.predictions;
        self.three_delta_low += other.three_delta_low;
        self.three_delta_high += other.three_delta_high;
        self.series += other.series;
        self.clamped += other.clamped;
        self.saltation += other.saltation;
        self.singular += other.singular;
        self.series_error += other.series_error;
    }
}

/// Counts, per planning step, how Algorithm 1 of `degree` decides every distinct link
/// prediction the planner can ask for — each possible link under each difference of its two
/// ends' moves, the relative Gaussian the planner's link cache is keyed by — then plans with
/// the in-process planner. The count is of what the planner *may* evaluate; the plan itself
/// is the planner's.
#[derive(Debug, Clone, Default)]
pub(super) struct CountingRegulations {
    pub degree: u32,
    pub counts: RegulationCounts,
}

impl PlannerBackend for CountingRegulations {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        self.count(problem, options.assume_independent);
        InProcess.plan(problem, options)
    }
}

impl CountingRegulations {
    fn count(&mut self, problem: &PlanningProblem, independent: bool) {
        let team = &problem.team;
        let n = team.robot_count();
        let controls = |node: usize| -> Vec<Vector2<f64>> {
            if node >= n {
                vec![Vector2::zeros()]
            } else if team.robots[node].role == clamp_domain::belief::Role::Follower {
                problem.follower_actions.clone()
            } else {
                vec![team.robots[node].control]
            }
        };
        let belief = |node: usize, control: Vector2<f64>| {
            if node >= n {
                NodeBelief::fixed(team.anchors[node - n].position)
            } else {
                NodeBelief {
                    mean: team.position(node),
                    covariance: team.block(node, node),
                    control,
                    motion_noise: team.robots[node].motion_noise,
                }
            }
        };
        for spec in possible_links(n, team.anchors.len()) {
            // Δ depends on the moves only through u_a − u_b: one prediction per difference.
            let mut seen: BTreeMap<(u64, u64), ()> = BTreeMap::new();
            for ua in controls(spec.a) {
                for ub in controls(spec.b) {
                    let d = ua - ub;
                    if seen.insert((d.x.to_bits(), d.y.to_bits()), ()).is_some() {
                        continue;
                    }
                    let query = LinkQuery {
                        a: belief(spec.a, ua),
                        b: belief(spec.b, ub),
                        cross_covariance: (spec.b < n && !independent)
                            .then(|| team.block(spec.a, spec.b)),
                        range: problem.range,
                    };
                    let p = predict(
                        &query,
                        Method::Paper {
                            degree: self.degree,
                        },
                    );
                    let c = &mut self.counts;
                    c.predictions += 1;
                    if p.series_error.is_some() {
                        c.series_error += 1;
                    }
                    match p.regulation {
                        Some(Regulation::ThreeDeltaLow) => c.three_delta_low += 1,
                        Some(Regulation::ThreeDeltaHigh) => c.three_delta_high += 1,
                        Some(Regulation::Saltation) => c.saltation += 1,
                        Some(Regulation::SingularCovariance) => c.singular += 1,
                        Some(Regulation::None) | None => {
                            if p.raw_series.is_some_and(|r| !(0.0..=1.0).contains(&r)) {
                                c.clamped += 1;
                            } else {
                                c.series += 1;
                            }
                        }
                    }
                }
            }
        }
    }
}
