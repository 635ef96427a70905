//! The CLAMP-LF loop: leaders head for their goal, a planner moves the followers, the world
//! moves everyone with noise, the robots' EKF predicts and updates with what was measured.

use std::time::Duration;

use nalgebra::{DMatrix, DVector, Vector2};

use clamp_domain::belief::{Anchor, Robot, Role, TeamBelief};
use clamp_domain::cancel::Cancel;
use clamp_domain::ekf::{self, EkfError};
use clamp_domain::planner::{
    HorizonOptions, HorizonPlan, Plan, PlanError, PlanOptions, PlanWorld, PlanningProblem,
    default_follower_actions,
};

use super::scenario::{NodeRole, Scenario, vector};
use super::world::{World, sample_gaussian};

/// Who answers "where should the followers go?": the in-process planner or a server.
pub trait PlannerBackend {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError>;

    /// [`Self::plan`] in `world` (a map, a link model). A back end that cannot carry a world
    /// refuses one rather than plan without it.
    fn plan_in(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        if *world == PlanWorld::default() {
            self.plan(problem, options)
        } else {
            Err(BackendError::Remote(
                "this planner back end cannot plan in a map".into(),
            ))
        }
    }

    /// The followers' first joint action looking `leader_controls.len()` steps ahead
    /// ([`clamp_domain::planner::plan_horizon_in`]); `leader_controls[t]` are the leaders'
    /// moves at step t. A back end that cannot look ahead refuses.
    fn plan_ahead(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
        leader_controls: &[Vec<Vector2<f64>>],
        horizon_options: &HorizonOptions,
    ) -> Result<HorizonPlan, BackendError> {
        let _ = (problem, world, options, leader_controls, horizon_options);
        Err(BackendError::Remote(
            "this planner back end cannot look ahead".into(),
        ))
    }
}

/// Why a backend gave no plan.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// A remote back end's failure (transport or status), as text: the domain knows no gRPC.
    #[error("remote planner: {0}")]
    Remote(String),
}

/// The planner of this process ([`clamp_domain::planner::plan`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct InProcess;

impl PlannerBackend for InProcess {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        Ok(clamp_domain::planner::plan(
            problem,
            options,
            &Cancel::never(),
        )?)
    }

    fn plan_in(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        Ok(clamp_domain::planner::plan_in(
            problem,
            world,
            options,
            &Cancel::never(),
        )?)
    }

    fn plan_ahead(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
        leader_controls: &[Vec<Vector2<f64>>],
        horizon_options: &HorizonOptions,
    ) -> Result<HorizonPlan, BackendError> {
        Ok(clamp_domain::planner::plan_horizon_in(
            problem,
            world,
            leader_controls,
            leader_controls.len(),
            options,
            horizon_options,
            &Cancel::never(),
        )?)
    }
}

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("planning step {step}: {source}")]
    Backend { step: usize, source: BackendError },
    #[error("filter at step {step}: {source}")]
    Filter { step: usize, source: EkfError },
    #[error("step {step}: the plan has no command for follower {robot}")]
    MissingCommand { step: usize, robot: usize },
}

/// What happened in one step (or the initial state, step 0, without plan).
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    pub step: usize,
    /// Every robot's control of this step (zero at step 0).
    pub controls: Vec<Vector2<f64>>,
    /// The plan that moved the followers; `None` at step 0.
    pub plan: Option<Plan>,
    /// True robot positions after the move.
    pub truth: Vec<Vector2<f64>>,
    /// The robots' estimated positions after the update.
    pub estimate: Vec<Vector2<f64>>,
    /// Σ over leaders of trace(P_leader) after the update (the cost of eq. 19).
    pub leader_trace: f64,
    /// The whole covariance is finite and positive definite (Cholesky succeeds).
    pub covariance_positive_definite: bool,
    /// Links truly present after the move (those that were measured).
    pub links: Vec<(usize, usize)>,
}

/// A run: its records, step 0 first.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// Robot ids in state order, then anchor ids (node numbering of `links`).
    pub node_ids: Vec<String>,
    pub steps: Vec<StepRecord>,
}

impl RunRecord {
    /// The leaders' trace(P) after the last step.
    pub fn final_leader_trace(&self) -> f64 {
        self.steps.last().map_or(f64::NAN, |s| s.leader_trace)
    }
}

/// A run in progress.
#[derive(Debug, Clone)]
pub struct Simulation {
    world: World,
    belief: TeamBelief,
    problem_template: PlanningProblem,
    /// The map and the planner's link model (default: the paper's plane).
    plan_world: PlanWorld,
    options: PlanOptions,
    goal: Vector2<f64>,
    leader_speed: f64,
    /// Steps the followers' planner looks ahead (1: the OS-MDP), and how it prunes.
    horizon: usize,
    horizon_options: HorizonOptions,
    steps: usize,
    step: usize,
    node_ids: Vec<String>,
}

impl Simulation {
    /// The world at its initial positions and the robots' initial belief: estimates drawn
    /// from N(truth, P₀) so that the filter starts consistent.
    pub fn new(scenario: &Scenario) -> Self {
        let robots: Vec<_> = scenario.robots().collect();
        let anchors: Vec<_> = scenario.anchors().collect();
        let n = robots.len();
        let model = scenario.measurement.model();
        let truth: Vec<_> = robots.iter().map(|r| vector(r.position)).collect();
        let world = World::new(
            truth.clone(),
            anchors.iter().map(|a| vector(a.position)).collect(),
            robots.iter().map(|r| scenario.motion_noise_of(r)).collect(),
            scenario.range,
            model,
            scenario.seed,
        );
        // Validated with the scenario: the map's polygons build.
        let map = scenario
            .map
            .as_ref()
            .and_then(|m| m.workspace().ok())
            .unwrap_or_default();
        let world = world.in_map(map.clone());
        let plan_world = PlanWorld {
            workspace: map,
            link_model: scenario
                .map
                .as_ref()
                .map_or_else(Default::default, |m| m.planner_link_model.model()),
            ..PlanWorld::default()
        };
        let mut rng = World::initial_estimate_rng(scenario.seed);
        let mut mean = DVector::zeros(2 * n);
        let mut covariance = DMatrix::zeros(2 * n, 2 * n);
        for (i, robot) in robots.iter().enumerate() {
            let p0 = scenario.initial_covariance_of(robot);
            let estimate = truth[i] + sample_gaussian(&p0, &mut rng);
            mean.fixed_rows_mut::<2>(2 * i).copy_from(&estimate);
            covariance
                .fixed_view_mut::<2, 2>(2 * i, 2 * i)
                .copy_from(&p0);
        }
        let belief = TeamBelief {
            robots: robots
                .iter()
                .map(|r| Robot {
                    id: r.id.clone(),
                    role: if r.role == NodeRole::Leader {
                        Role::Leader
                    } else {
                        Role::Follower
                    },
                    motion_noise: scenario.motion_noise_of(r),
                    control: Vector2::zeros(),
                })
                .collect(),
            anchors: anchors
                .iter()
                .map(|a| Anchor {
                    id: a.id.clone(),
                    position: vector(a.position),
                })
                .collect(),
            mean,
            covariance,
        };
        let options = PlanOptions {
            policy: scenario.policy,
            method: scenario.method.method(),
            assume_independent: !scenario.correlated_links,
            tie_break: scenario.tie_break,
            planning_time: scenario.planning_time.map(Duration::from_secs_f64),
            ..PlanOptions::default()
        };
        let problem_template = PlanningProblem {
            team: belief.clone(),
            range: scenario.range,
            model,
            follower_actions: default_follower_actions(),
        };
        let node_ids = robots
            .iter()
            .chain(anchors.iter())
            .map(|node| node.id.clone())
            .collect();
        Self {
            world,
            belief,
            problem_template,
            plan_world,
            options,
            goal: vector(scenario.leader_goal),
            leader_speed: scenario.leader_speed,
            horizon: scenario.horizon.max(1),
            horizon_options: HorizonOptions {
                objective: scenario.horizon_objective.objective(),
                prune_below: scenario
                    .horizon_prune_probability
                    .unwrap_or(HorizonOptions::for_horizon(scenario.horizon).prune_below),
                ..HorizonOptions::for_horizon(scenario.horizon)
            },
            steps: scenario.steps,
            step: 0,
            node_ids,
        }
    }

    pub fn belief(&self) -> &TeamBelief {
        &self.belief
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn options(&self) -> &PlanOptions {
        &self.options
    }

    /// The state before any move (step 0).
    pub fn initial_record(&self) -> StepRecord {
        self.record(vec![Vector2::zeros(); self.belief.robot_count()], None)
    }

    /// A leader's own control: straight toward the goal from where it believes it is,
    /// `leader_speed` long, shorter on arrival.
    fn leader_control(&self, leader: usize) -> Vector2<f64> {
        self.control_from(self.belief.position(leader))
    }

    /// The move toward the goal from `position`, `leader_speed` long, shorter on arrival.
    fn control_from(&self, position: Vector2<f64>) -> Vector2<f64> {
        let to_goal = self.goal - position;
        let distance = to_goal.norm();
        if distance <= self.leader_speed {
            to_goal
        } else {
            to_goal * (self.leader_speed / distance)
        }
    }

    /// The leaders' moves over the next `horizon` steps, step-major (`[t][k]`: the k-th
    /// leader's at step t): each heads for the goal from where its moves so far take its
    /// current estimate, as it will at each of those steps if nothing surprises it.
    fn leader_plan(&self, horizon: usize) -> Vec<Vec<Vector2<f64>>> {
        let mut positions: Vec<_> = self
            .belief
            .leaders()
            .map(|i| self.belief.position(i))
            .collect();
        (0..horizon)
            .map(|_| {
                positions
                    .iter_mut()
                    .map(|p| {
                        let u = self.control_from(*p);
                        *p += u;
                        u
                    })
                    .collect()
            })
            .collect()
    }

    /// The problem the followers' planner is asked at the current step.
    pub fn planning_problem(&mut self) -> PlanningProblem {
        let leaders: Vec<_> = self.belief.leaders().collect();
        for leader in leaders {
            self.belief.robots[leader].control = self.leader_control(leader);
        }
        PlanningProblem {
            team: self.belief.clone(),
            ..self.problem_template.clone()
        }
    }

    /// One step: plan, move the world, predict, measure, update.
    pub fn step(&mut self, backend: &mut dyn PlannerBackend) -> Result<StepRecord, SimError> {
        let step = self.step + 1;
        let problem = self.planning_problem();
        let plan = if self.horizon > 1 {
            backend
                .plan_ahead(
                    &problem,
                    &self.plan_world,
                    &self.options,
                    &self.leader_plan(self.horizon),
                    &self.horizon_options,
                )
                .map(|ahead| ahead.plan)
        } else {
            backend.plan_in(&problem, &self.plan_world, &self.options)
        }
        .map_err(|source| SimError::Backend { step, source })?;
        let mut controls: Vec<_> = self.belief.robots.iter().map(|r| r.control).collect();
        for follower in self.belief.followers().collect::<Vec<_>>() {
            controls[follower] = plan
                .follower_controls
                .iter()
                .find(|(i, _)| *i == follower)
                .map(|(_, u)| *u)
                .ok_or(SimError::MissingCommand {
                    step,
                    robot: follower,
                })?;
        }
        self.world.step(&controls);
        let filter = |source| SimError::Filter { step, source };
        ekf::predict(&mut self.belief, &controls).map_err(filter)?;
        let readings = self.world.measure();
        ekf::update(&mut self.belief, &self.problem_template.model, &readings).map_err(filter)?;
        for robot in &mut self.belief.robots {
            robot.control = Vector2::zeros();
        }
        self.step = step;
        Ok(self.record(controls, Some(plan)))
    }

    /// Runs the remaining steps, calling `on_step` after each (step 0 included).
    pub fn run(
        mut self,
        backend: &mut dyn PlannerBackend,
        mut on_step: impl FnMut(&StepRecord),
    ) -> Result<RunRecord, SimError> {
        let mut steps = Vec::with_capacity(self.steps + 1);
        let initial = self.initial_record();
        on_step(&initial);
        steps.push(initial);
        while self.step < self.steps {
            let record = self.step(backend)?;
            on_step(&record);
            steps.push(record);
        }
        Ok(RunRecord {
            node_ids: self.node_ids,
            steps,
        })
    }

    fn record(&self, controls: Vec<Vector2<f64>>, plan: Option<Plan>) -> StepRecord {
        let n = self.belief.robot_count();
        let leader_trace = self
            .belief
            .leaders()
            .map(|l| self.belief.block(l, l).trace())
            .sum();
        let covariance_positive_definite = self.belief.covariance.iter().all(|v| v.is_finite())
            && self.belief.covariance.clone().cholesky().is_some();
        StepRecord {
            step: self.step,
            controls,
            plan,
            truth: self.world.robot_positions().to_vec(),
            estimate: (0..n).map(|i| self.belief.position(i)).collect(),
            leader_trace,
            covariance_positive_definite,
            links: self.world.present_links(),
        }
    }
}

/// Runs a whole scenario.
pub fn run(
    scenario: &Scenario,
    backend: &mut dyn PlannerBackend,
    on_step: impl FnMut(&StepRecord),
) -> Result<RunRecord, SimError> {
    Simulation::new(scenario).run(backend, on_step)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::MeasurementSpec;
    use clamp_domain::planner::Plan;

    /// Every follower stays put; records the problems it was asked.
    #[derive(Default)]
    struct Stay {
        asked: Vec<PlanningProblem>,
    }

    impl PlannerBackend for Stay {
        fn plan(
            &mut self,
            problem: &PlanningProblem,
            _: &PlanOptions,
        ) -> Result<Plan, BackendError> {
            self.asked.push(problem.clone());
            Ok(Plan {
                follower_controls: problem
                    .team
                    .followers()
                    .map(|f| (f, Vector2::zeros()))
                    .collect(),
                feasible_actions: problem.team.followers().map(|_| 1).collect(),
                expected_cost: 0.0,
                cost_lower: 0.0,
                cost_upper: 0.0,
                cost_exact: true,
                actions_exhaustive: true,
                states_evaluated: 0,
                actions_evaluated: 1,
                links: Vec::new(),
                tied_actions: 1,
                unexplored_mass: 0.0,
                uncertain_links: 0,
                budget_exhausted: false,
            })
        }
    }

    fn scenario(seed: u64, range_model: bool) -> Scenario {
        let measurement = if range_model {
            MeasurementSpec::Range {
                noise_variance: 0.01,
            }
        } else {
            MeasurementSpec::RelativePosition {
                noise: [[0.01, 0.0], [0.0, 0.01]],
            }
        };
        Scenario {
            seed,
            steps: 8,
            ..Scenario::table_one(measurement)
        }
    }

    #[test]
    fn same_seed_gives_the_same_run_and_another_seed_does_not() {
        for range_model in [false, true] {
            let a = run(&scenario(3, range_model), &mut Stay::default(), |_| {}).unwrap();
            let b = run(&scenario(3, range_model), &mut Stay::default(), |_| {}).unwrap();
            let c = run(&scenario(4, range_model), &mut Stay::default(), |_| {}).unwrap();
            assert_eq!(a, b);
            assert_ne!(a.steps.last().unwrap().truth, c.steps.last().unwrap().truth);
        }
    }

    #[test]
    fn leader_heads_for_its_goal_one_metre_at_a_time() {
        let mut backend = Stay::default();
        let s = scenario(1, false);
        let record = run(&s, &mut backend, |_| {}).unwrap();
        assert_eq!(backend.asked.len(), s.steps);
        for (problem, step) in backend.asked.iter().zip(&record.steps[1..]) {
            let u = problem.team.robots[0].control;
            assert!((u.norm() - 1.0).abs() < 1e-12, "{u}");
            let to_goal = vector(s.leader_goal) - problem.team.position(0);
            assert!((u.normalize() - to_goal.normalize()).norm() < 1e-12);
            assert_eq!(step.controls[0], u);
            assert_eq!(step.controls[1], Vector2::zeros());
        }
    }

    #[test]
    fn followers_that_stay_lose_the_leader_and_its_uncertainty_grows() {
        // r1 walks away from the anchor and the static followers: once its links are gone
        // its trace grows by at most trace(Q) = 0.08 per step (less only through the
        // followers' updates, via cross-covariances), and P stays positive definite.
        let s = Scenario {
            steps: 12,
            ..scenario(2, false)
        };
        let record = run(&s, &mut Stay::default(), |_| {}).unwrap();
        let last = &record.steps[12];
        let before = &record.steps[11];
        assert!(last.links.iter().all(|&(a, _)| a != 0), "{:?}", last.links);
        let growth = last.leader_trace - before.leader_trace;
        assert!(growth > 0.07 && growth <= 0.08 + 1e-12, "{growth}");
        assert!(record.steps.iter().all(|s| s.covariance_positive_definite));
        // At step 0 the leader sees the anchor and r2 and r3: measured links shrink P.
        assert!(record.steps[1].leader_trace < 0.02 + 0.08);
    }

    #[test]
    fn in_process_runs_repeat_and_followers_do_what_was_planned() {
        for range_model in [false, true] {
            let s = Scenario {
                steps: 5,
                ..scenario(8, range_model)
            };
            let a = run(&s, &mut InProcess, |_| {}).unwrap();
            let b = run(&s, &mut InProcess, |_| {}).unwrap();
            assert_eq!(a, b);
            for step in &a.steps[1..] {
                let plan = step.plan.as_ref().unwrap();
                assert_eq!(plan.follower_controls.len(), 2);
                for &(f, u) in &plan.follower_controls {
                    assert_eq!(step.controls[f], u);
                }
                assert!(step.covariance_positive_definite);
            }
        }
    }
}
