//! The client side of the contract: domain → request, response → domain. The server side
//! ([`super`]) validates what these build, so they do not re-validate; the round-trip tests
//! below hold the two sides to each other.

use nalgebra::Vector2;

use clamp_domain::belief::{Role, TeamBelief};
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    HorizonObjective, HorizonOptions, HorizonPlan, Plan, PlanOptions, PlanWorld, PlannedLink,
    PlanningProblem, Policy, TieBreak,
};
use clamp_domain::world::{LinkModel, Polygon, Workspace};

use crate::pb;

/// A domain request the API cannot carry.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The proto has one seed for Monte Carlo and the tie-break.
    #[error("Monte Carlo and tie-break seeds differ; the API carries one seed")]
    SeedsDiffer,
}

pub(crate) fn vec2(v: Vector2<f64>) -> pb::Vec2 {
    pb::Vec2 { x: v.x, y: v.y }
}

pub(crate) fn cov2(m: &nalgebra::Matrix2<f64>) -> pb::Cov2 {
    pb::Cov2 {
        xx: m[(0, 0)],
        xy: m[(0, 1)],
        yy: m[(1, 1)],
    }
}

fn polygon(p: &Polygon) -> pb::Polygon {
    pb::Polygon {
        vertices: p.vertices().iter().map(|&v| vec2(v)).collect(),
    }
}

/// The `Workspace` message of `workspace` (`None` for the empty plane).
pub fn workspace_message(workspace: &Workspace) -> Option<pb::Workspace> {
    (!workspace.is_empty()).then(|| pb::Workspace {
        boundary: workspace.boundary.as_ref().map(polygon),
        obstacles: workspace.obstacles.iter().map(polygon).collect(),
    })
}

/// The `LinkModel` enum value of `model`.
pub fn link_model_value(model: LinkModel) -> i32 {
    let value = match model {
        LinkModel::Disk => pb::LinkModel::Disk,
        LinkModel::LineOfSight => pb::LinkModel::LineOfSight,
    };
    value as i32
}

/// The `PlanFollowers` request that carries `problem` and `options` exactly.
pub fn plan_request(
    problem: &PlanningProblem,
    options: &PlanOptions,
) -> Result<pb::PlanFollowersRequest, EncodeError> {
    plan_request_in(problem, &PlanWorld::default(), options)
}

/// [`plan_request`] in `world`: the workspace, the link model, per-robot actions and ranges.
pub fn plan_request_in(
    problem: &PlanningProblem,
    world: &PlanWorld,
    options: &PlanOptions,
) -> Result<pb::PlanFollowersRequest, EncodeError> {
    let team = &problem.team;
    let dim = team.covariance.nrows();
    let mut request = pb::PlanFollowersRequest {
        robots: team
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| pb::Robot {
                id: r.id.clone(),
                role: match r.role {
                    Role::Leader => pb::Role::Leader,
                    Role::Follower => pb::Role::Follower,
                } as i32,
                mean: Some(vec2(team.position(i))),
                motion_noise: Some(cov2(&r.motion_noise)),
                control: Some(vec2(r.control)),
                controls: Vec::new(),
                actions: world
                    .robot_actions
                    .get(i)
                    .and_then(Option::as_ref)
                    .map_or_else(Vec::new, |own| own.iter().map(|&u| vec2(u)).collect()),
                range: world.robot_ranges.get(i).copied().flatten(),
            })
            .collect(),
        anchors: team
            .anchors
            .iter()
            .map(|a| pb::Anchor {
                id: a.id.clone(),
                position: Some(vec2(a.position)),
            })
            .collect(),
        // Row-major, as the proto says (nalgebra stores columns).
        covariance: (0..dim)
            .flat_map(|r| (0..dim).map(move |c| (r, c)))
            .map(|(r, c)| team.covariance[(r, c)])
            .collect(),
        range: problem.range,
        follower_actions: problem.follower_actions.iter().map(|&u| vec2(u)).collect(),
        assume_independent: options.assume_independent,
        epsilon: Some(options.epsilon),
        delta: Some(options.delta),
        interval_tolerance: Some(options.interval_tolerance),
        state_budget: options.state_budget as u64,
        action_budget: options.action_budget as u64,
        policy: match options.policy {
            Policy::ExpectedCost => pb::PlanningPolicy::ExpectedCost,
            Policy::MeanDistance => pb::PlanningPolicy::MeanDistance,
        } as i32,
        workspace: workspace_message(&world.workspace),
        link_model: link_model_value(world.link_model),
        ..Default::default()
    };
    match problem.model {
        MeasurementModel::RelativePosition { noise } => {
            request.measurement_model = pb::MeasurementModel::RelativePosition as i32;
            request.relative_position_noise = Some(cov2(&noise));
        }
        MeasurementModel::Range { noise_variance } => {
            request.measurement_model = pb::MeasurementModel::Range as i32;
            request.range_noise_variance = noise_variance;
        }
    }
    let mut seed = None;
    request.prediction_method = match options.method {
        Method::Exact => pb::PredictionMethod::Exact,
        Method::Paper { degree } => {
            request.series_degree = degree;
            pb::PredictionMethod::Paper
        }
        Method::Series { degree } => {
            request.series_degree = degree;
            pb::PredictionMethod::Series
        }
        Method::MonteCarlo { samples, seed: s } => {
            request.monte_carlo_samples = samples;
            seed = Some(s);
            pb::PredictionMethod::MonteCarlo
        }
        Method::MeanDistance => pb::PredictionMethod::MeanDistance,
    } as i32;
    request.tie_break = match options.tie_break {
        TieBreak::First => pb::TieBreak::First,
        TieBreak::Random { seed: s } => {
            if seed.is_some_and(|m| m != s) {
                // The proto has one seed for both; refuse rather than plan something else.
                return Err(EncodeError::SeedsDiffer);
            }
            seed = Some(s);
            pb::TieBreak::Random
        }
    } as i32;
    request.seed = seed.unwrap_or(0);
    request.planning_time = options.planning_time.map(|budget| prost_types::Duration {
        seconds: budget.as_secs().min(i64::MAX as u64) as i64,
        nanos: budget.subsec_nanos() as i32,
    });
    Ok(request)
}

/// The `PlanFollowers` request that looks `leader_controls.len()` steps ahead: each leader's
/// move per step (`leader_controls[t][k]`, the k-th leader's at step t) as its `controls`,
/// and the pruning of `horizon_options`. `branch_and_bound` is not carried: the service
/// always bounds.
pub fn plan_request_ahead(
    problem: &PlanningProblem,
    world: &PlanWorld,
    options: &PlanOptions,
    leader_controls: &[Vec<Vector2<f64>>],
    horizon_options: &HorizonOptions,
) -> Result<pb::PlanFollowersRequest, EncodeError> {
    let mut request = plan_request_in(problem, world, options)?;
    let horizon = leader_controls.len();
    request.horizon = u32::try_from(horizon).unwrap_or(u32::MAX);
    request.horizon_prune_probability = Some(horizon_options.prune_below);
    request.horizon_objective = match horizon_options.objective {
        HorizonObjective::FinalTrace => pb::HorizonObjective::FinalTrace,
        HorizonObjective::SumOfTraces => pb::HorizonObjective::SumOfTraces,
    } as i32;
    let leaders = problem.team.robots.iter().enumerate();
    for (k, (i, _)) in leaders.filter(|(_, r)| r.role == Role::Leader).enumerate() {
        request.robots[i].controls = leader_controls
            .iter()
            .filter_map(|step| step.get(k).map(|&u| vec2(u)))
            .collect();
    }
    Ok(request)
}

/// The H-step plan of a `PlanFollowers` response (its first step as [`plan_from_response`]).
pub fn horizon_plan_from_response(
    team: &TeamBelief,
    response: &pb::PlanFollowersResponse,
) -> Result<HorizonPlan, String> {
    Ok(HorizonPlan {
        plan: plan_from_response(team, response)?,
        horizon: response.horizon as usize,
        nodes_expanded: response.nodes_expanded,
        actions_pruned: response.actions_pruned,
    })
}

fn node_index(team: &TeamBelief, id: &str) -> Result<usize, String> {
    let n = team.robots.len();
    team.robots
        .iter()
        .position(|r| r.id == id)
        .or_else(|| team.anchors.iter().position(|a| a.id == id).map(|i| n + i))
        .ok_or_else(|| format!("response names unknown node {id:?}"))
}

/// The domain plan of a `PlanFollowers` response to a request about `team`. The API does
/// not carry `unexplored_mass` and `uncertain_links`: they come back as 0 (see
/// [`wire_view`]).
pub fn plan_from_response(
    team: &TeamBelief,
    response: &pb::PlanFollowersResponse,
) -> Result<Plan, String> {
    let vector = |v: &Option<pb::Vec2>| {
        v.as_ref()
            .map_or(Vector2::zeros(), |v| Vector2::new(v.x, v.y))
    };
    Ok(Plan {
        follower_controls: response
            .commands
            .iter()
            .map(|c| Ok((node_index(team, &c.robot_id)?, vector(&c.control))))
            .collect::<Result<_, String>>()?,
        feasible_actions: response
            .commands
            .iter()
            .map(|c| c.feasible_actions as usize)
            .collect(),
        expected_cost: response.expected_cost,
        cost_lower: response.expected_cost_lower,
        cost_upper: response.expected_cost_upper,
        cost_exact: response.cost_exact,
        actions_exhaustive: response.actions_exhaustive,
        states_evaluated: response.states_evaluated,
        actions_evaluated: response.actions_evaluated,
        links: response
            .links
            .iter()
            .map(|l| {
                Ok(PlannedLink {
                    a: node_index(team, &l.node_a)?,
                    b: node_index(team, &l.node_b)?,
                    probability: l.probability,
                    mean_distance: l.mean_distance,
                })
            })
            .collect::<Result<_, String>>()?,
        tied_actions: response.tied_actions,
        budget_exhausted: response.budget_exhausted,
        unexplored_mass: 0.0,
        uncertain_links: 0,
    })
}

/// What of a plan crosses the wire: `plan` with the fields the API does not carry zeroed,
/// for comparing an in-process plan with a remote one.
pub fn wire_view(plan: &Plan) -> Plan {
    Plan {
        unexplored_mass: 0.0,
        uncertain_links: 0,
        ..plan.clone()
    }
}

/// Every column of a `LinkColumns` message with its field name, in proto order: `range`,
/// node `a`'s ten (mean x, y; covariance xx, xy, yy; control x, y; motion noise xx, xy, yy),
/// node `b`'s ten, then the four cross-covariance columns.
pub fn columns_mut(c: &mut pb::LinkColumns) -> [(&'static str, &mut Vec<f64>); 25] {
    [
        ("range", &mut c.range),
        ("a_mean_x", &mut c.a_mean_x),
        ("a_mean_y", &mut c.a_mean_y),
        ("a_covariance_xx", &mut c.a_covariance_xx),
        ("a_covariance_xy", &mut c.a_covariance_xy),
        ("a_covariance_yy", &mut c.a_covariance_yy),
        ("a_control_x", &mut c.a_control_x),
        ("a_control_y", &mut c.a_control_y),
        ("a_motion_noise_xx", &mut c.a_motion_noise_xx),
        ("a_motion_noise_xy", &mut c.a_motion_noise_xy),
        ("a_motion_noise_yy", &mut c.a_motion_noise_yy),
        ("b_mean_x", &mut c.b_mean_x),
        ("b_mean_y", &mut c.b_mean_y),
        ("b_covariance_xx", &mut c.b_covariance_xx),
        ("b_covariance_xy", &mut c.b_covariance_xy),
        ("b_covariance_yy", &mut c.b_covariance_yy),
        ("b_control_x", &mut c.b_control_x),
        ("b_control_y", &mut c.b_control_y),
        ("b_motion_noise_xx", &mut c.b_motion_noise_xx),
        ("b_motion_noise_xy", &mut c.b_motion_noise_xy),
        ("b_motion_noise_yy", &mut c.b_motion_noise_yy),
        ("cross_covariance_xx", &mut c.cross_covariance_xx),
        ("cross_covariance_xy", &mut c.cross_covariance_xy),
        ("cross_covariance_yx", &mut c.cross_covariance_yx),
        ("cross_covariance_yy", &mut c.cross_covariance_yy),
    ]
}

/// The columnar form of `links` (the `LinkColumns` message): every column full length, absent
/// fields as zeros; the cross-covariance columns only if some link has one.
pub fn columnar_links(links: &[pb::LinkQuery]) -> pb::LinkColumns {
    let mut c = pb::LinkColumns::default();
    let any_cross = links.iter().any(|l| l.cross_covariance.is_some());
    for link in links {
        let mut values = vec![link.range];
        for node in [&link.a, &link.b] {
            let node = node.unwrap_or_default();
            let (mean, cov) = (
                node.mean.unwrap_or_default(),
                node.covariance.unwrap_or_default(),
            );
            let (control, noise) = (
                node.control.unwrap_or_default(),
                node.motion_noise.unwrap_or_default(),
            );
            values.extend([mean.x, mean.y, cov.xx, cov.xy, cov.yy, control.x, control.y]);
            values.extend([noise.xx, noise.xy, noise.yy]);
        }
        if any_cross {
            let m = link.cross_covariance.unwrap_or_default();
            values.extend([m.xx, m.xy, m.yx, m.yy]);
        }
        // In columns_mut's order; without cross-covariances the last four stay empty.
        for ((_, column), value) in columns_mut(&mut c).into_iter().zip(values) {
            column.push(value);
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert::{horizon_response, plan_input, plan_response};
    use crate::limits::Limits;
    use clamp_domain::table1;
    use nalgebra::Matrix2;

    /// The columnar form of a batch decodes to the same link queries as the nested form, with
    /// and without cross-covariances.
    #[test]
    fn columnar_links_decode_like_the_nested_ones() {
        use crate::convert::predict_input;
        let node = |x: f64, y: f64, v: f64| pb::NodeState {
            mean: Some(pb::Vec2 { x, y }),
            covariance: Some(pb::Cov2 {
                xx: v,
                xy: 0.01,
                yy: 2.0 * v,
            }),
            control: Some(pb::Vec2 { x: 0.3, y: -0.4 }),
            motion_noise: Some(pb::Cov2 {
                xx: 0.04,
                xy: 0.0,
                yy: 0.05,
            }),
        };
        let mut links: Vec<pb::LinkQuery> = (0..5)
            .map(|i| pb::LinkQuery {
                a: Some(node(i as f64, 1.0, 0.1)),
                b: Some(node(0.0, i as f64, 0.2)),
                range: 3.0 + i as f64,
                cross_covariance: None,
            })
            .collect();
        // An anchor-like node: mean only.
        links[1].b = Some(pb::NodeState {
            mean: Some(pb::Vec2 { x: 2.0, y: 2.0 }),
            ..Default::default()
        });
        for cross in [false, true] {
            if cross {
                links[3].cross_covariance = Some(pb::Mat2 {
                    xx: 0.01,
                    xy: 0.0,
                    yx: 0.0,
                    yy: 0.01,
                });
            }
            let nested = pb::PredictConnectivityRequest {
                links: links.clone(),
                ..Default::default()
            };
            let columnar = pb::PredictConnectivityRequest {
                link_columns: Some(columnar_links(&links)),
                ..Default::default()
            };
            let limits = Limits::default();
            let (nested, columnar) = (
                predict_input(&nested, &limits).unwrap(),
                predict_input(&columnar, &limits).unwrap(),
            );
            // Columns cannot leave one link's cross-covariance out when another has one: they
            // carry zeros, which is what an absent one means (independent nodes).
            let mut expected = nested.queries.clone();
            if cross {
                for query in &mut expected {
                    query
                        .cross_covariance
                        .get_or_insert_with(nalgebra::Matrix2::zeros);
                }
            }
            assert_eq!(expected, columnar.queries, "cross = {cross}");
            assert!(columnar.columnar && !nested.columnar);
        }
    }

    fn problem(range_model: bool) -> PlanningProblem {
        let model = if range_model {
            MeasurementModel::Range {
                noise_variance: 0.02,
            }
        } else {
            MeasurementModel::RelativePosition {
                noise: Matrix2::new(0.01, 0.002, 0.002, 0.03),
            }
        };
        table1::problem(0.01, model)
    }

    #[test]
    fn request_decodes_on_the_server_to_the_same_problem_and_options() {
        for range_model in [false, true] {
            for options in [
                PlanOptions::default(),
                PlanOptions {
                    policy: Policy::MeanDistance,
                    method: Method::Paper { degree: 120 },
                    assume_independent: true,
                    tie_break: TieBreak::Random { seed: 9 },
                    interval_tolerance: 0.0,
                    ..PlanOptions::default()
                },
            ] {
                let problem = problem(range_model);
                let request = plan_request(&problem, &options).unwrap();
                let decoded = plan_input(&request, &Limits::default()).unwrap();
                assert_eq!(decoded.problem, problem);
                assert_eq!(decoded.options, options);
            }
        }
    }

    #[test]
    fn response_decodes_to_the_plan_it_encodes() {
        let problem = problem(false);
        let plan = Plan {
            follower_controls: vec![(1, Vector2::new(0.0, 1.0)), (2, Vector2::new(-1.0, 0.0))],
            feasible_actions: vec![5, 3],
            expected_cost: 0.1,
            cost_lower: 0.09,
            cost_upper: 0.11,
            cost_exact: false,
            actions_exhaustive: true,
            states_evaluated: 7,
            actions_evaluated: 25,
            links: vec![PlannedLink {
                a: 0,
                b: 3,
                probability: 0.5,
                mean_distance: 4.0,
            }],
            tied_actions: 2,
            budget_exhausted: true,
            unexplored_mass: 1e-6,
            uncertain_links: 1,
        };
        let response = plan_response(&problem.team, &plan);
        assert_eq!(
            plan_from_response(&problem.team, &response).unwrap(),
            wire_view(&plan)
        );
    }

    /// A look-ahead request decodes to its leader controls per step and its pruning; its
    /// response to the counters it encodes.
    #[test]
    fn a_horizon_round_trips() {
        let problem = problem(true);
        let steps = vec![
            vec![Vector2::new(0.7, 0.7)],
            vec![Vector2::new(0.5, -0.2)],
            vec![Vector2::new(0.0, 1.0)],
        ];
        let horizon_options = HorizonOptions {
            objective: HorizonObjective::SumOfTraces,
            prune_below: 0.01,
            ..HorizonOptions::default()
        };
        let options = PlanOptions::default();
        let request = plan_request_ahead(
            &problem,
            &PlanWorld::default(),
            &options,
            &steps,
            &horizon_options,
        )
        .unwrap();
        let decoded = plan_input(&request, &Limits::default()).unwrap();
        assert_eq!(decoded.horizon, 3);
        assert_eq!(decoded.leader_controls, steps);
        assert_eq!(decoded.horizon_options, horizon_options);
        assert_eq!(decoded.problem.team.robots[0].control, steps[0][0]);
        assert_eq!(decoded.options, options);

        let plan = HorizonPlan {
            plan: Plan {
                follower_controls: vec![(1, Vector2::new(0.0, 1.0)), (2, Vector2::zeros())],
                feasible_actions: vec![5, 5],
                expected_cost: 0.2,
                cost_lower: 0.19,
                cost_upper: 0.21,
                cost_exact: false,
                actions_exhaustive: true,
                states_evaluated: 700,
                actions_evaluated: 2500,
                links: vec![],
                tied_actions: 1,
                budget_exhausted: false,
                unexplored_mass: 0.0,
                uncertain_links: 0,
            },
            horizon: 3,
            nodes_expanded: 90,
            actions_pruned: 12,
        };
        let response = horizon_response(&problem.team, &plan);
        assert_eq!(
            horizon_plan_from_response(&problem.team, &response).unwrap(),
            plan
        );
    }

    /// A map, line of sight, a follower's own actions and ranges survive the round trip.
    #[test]
    fn a_world_decodes_on_the_server_to_the_same_world() {
        let problem = problem(false);
        let v = Vector2::new;
        let world = PlanWorld {
            workspace: Workspace {
                boundary: Some(Polygon::rectangle(v(-10.0, -10.0), v(10.0, 10.0)).unwrap()),
                obstacles: vec![
                    Polygon::new(vec![v(1.0, 1.0), v(2.0, 1.0), v(1.5, 2.0)]).unwrap(),
                    Polygon::rectangle(v(-6.0, 0.5), v(-5.5, 1.5)).unwrap(),
                ],
            },
            link_model: LinkModel::LineOfSight,
            robot_actions: vec![None, Some(vec![v(0.5, 0.0), v(0.0, 0.0)]), None],
            robot_ranges: vec![Some(4.0), None, Some(6.5)],
        };
        let request = plan_request_in(&problem, &world, &PlanOptions::default()).unwrap();
        let decoded = plan_input(&request, &Limits::default()).unwrap();
        assert_eq!(decoded.problem, problem);
        assert_eq!(decoded.world, world);
        // The default world sends nothing new.
        let plain = plan_request(&problem, &PlanOptions::default()).unwrap();
        assert_eq!(plain.workspace, None);
        assert_eq!(
            plan_input(&plain, &Limits::default()).unwrap().world,
            PlanWorld {
                robot_actions: vec![None; 3],
                robot_ranges: vec![None; 3],
                ..PlanWorld::default()
            }
        );
    }

    #[test]
    fn conflicting_seeds_are_refused() {
        let options = PlanOptions {
            method: Method::MonteCarlo {
                samples: 10,
                seed: 1,
            },
            tie_break: TieBreak::Random { seed: 2 },
            ..PlanOptions::default()
        };
        assert!(plan_request(&problem(false), &options).is_err());
    }
}
