//! proto ↔ domain. Requests are parsed into domain types that can only be valid ("parse,
//! don't validate"): every check happens here, once, naming the field path; nothing below
//! re-checks. Absent-field rules are documented in `docs/service.md`.

use std::collections::HashSet;

use nalgebra::{DMatrix, DVector, Matrix2, SymmetricEigen, Vector2};

use crate::belief::{Anchor, Robot, Role, TeamBelief};
use crate::link::{self, DEFAULT_MONTE_CARLO_SAMPLES, DEFAULT_SERIES_DEGREE, Method, NodeBelief};
use crate::measurement::MeasurementModel;
use crate::planner::{self, Plan, PlanOptions, PlanningProblem, Policy, TieBreak};
use crate::proto::clamp_v1 as pb;

use super::config::Limits;
use super::errors::ServiceError;

type Result<T> = std::result::Result<T, ServiceError>;

/// Relative tolerance for symmetry and semi-definiteness of caller-supplied covariances:
/// rounding in the caller's own arithmetic, not a licence for wrong matrices.
const MATRIX_TOLERANCE: f64 = 1e-9;
/// Relative-position measurement noise when the request leaves it absent (m²).
pub const DEFAULT_RELATIVE_POSITION_NOISE: f64 = 0.01;
/// Range measurement noise variance when the request sends 0 (m²).
pub const DEFAULT_RANGE_NOISE_VARIANCE: f64 = 0.01;

/// A validated PredictConnectivity request.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictInput {
    pub queries: Vec<link::LinkQuery>,
    pub method: Method,
}

/// A validated PlanFollowers request.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanInput {
    pub problem: PlanningProblem,
    pub options: PlanOptions,
}

// ---------------------------------------------------------------- field paths

/// A field path such as `links[3].a.covariance`, built on the stack as the checks descend and
/// formatted only when one of them fails: a valid 1000-link request used to format some
/// twenty path strings per link (≈ 2 µs per link, more than decoding it).
#[derive(Debug, Clone, Copy)]
enum Path<'a> {
    Root(&'static str),
    Field(&'a Path<'a>, &'static str),
    Index(&'a Path<'a>, usize),
}

impl<'a> Path<'a> {
    fn field(&'a self, name: &'static str) -> Path<'a> {
        Path::Field(self, name)
    }

    fn index(&'a self, index: usize) -> Path<'a> {
        Path::Index(self, index)
    }
}

impl std::fmt::Display for Path<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Path::Root(name) => f.write_str(name),
            Path::Field(parent, name) => write!(f, "{parent}.{name}"),
            Path::Index(parent, index) => write!(f, "{parent}[{index}]"),
        }
    }
}

fn invalid(path: Path<'_>, reason: impl Into<String>) -> ServiceError {
    ServiceError::invalid(path.to_string(), reason)
}

// ---------------------------------------------------------------- scalars, vectors, matrices

fn finite(path: Path<'_>, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(invalid(path, format!("must be finite (got {value})")))
    }
}

fn positive_range(path: Path<'_>, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(invalid(
            path,
            format!("must be finite and > 0 (got {value})"),
        ))
    }
}

fn vec2(path: Path<'_>, v: &pb::Vec2) -> Result<Vector2<f64>> {
    Ok(Vector2::new(
        finite(path.field("x"), v.x)?,
        finite(path.field("y"), v.y)?,
    ))
}

fn required_vec2(path: Path<'_>, v: Option<&pb::Vec2>) -> Result<Vector2<f64>> {
    match v {
        Some(v) => vec2(path, v),
        None => Err(invalid(path, "required")),
    }
}

/// Absent means zero (a control that does not move, a noise-free node).
fn optional_vec2(path: Path<'_>, v: Option<&pb::Vec2>) -> Result<Vector2<f64>> {
    v.map_or(Ok(Vector2::zeros()), |v| vec2(path, v))
}

/// A symmetric positive semi-definite 2×2; absent means zero.
fn cov2(path: Path<'_>, c: Option<&pb::Cov2>) -> Result<Matrix2<f64>> {
    let Some(c) = c else {
        return Ok(Matrix2::zeros());
    };
    let m = Matrix2::new(
        finite(path.field("xx"), c.xx)?,
        finite(path.field("xy"), c.xy)?,
        c.xy,
        finite(path.field("yy"), c.yy)?,
    );
    psd2(path, &m)?;
    Ok(m)
}

fn psd2(path: Path<'_>, m: &Matrix2<f64>) -> Result<()> {
    link::check_covariance(m).map_err(|e| invalid(path, e.to_string()))
}

fn mat2(path: Path<'_>, m: &pb::Mat2) -> Result<Matrix2<f64>> {
    Ok(Matrix2::new(
        finite(path.field("xx"), m.xx)?,
        finite(path.field("xy"), m.xy)?,
        finite(path.field("yx"), m.yx)?,
        finite(path.field("yy"), m.yy)?,
    ))
}

fn limit(path: Path<'_>, name: &'static str, max: usize, got: usize) -> Result<()> {
    if got > max {
        Err(ServiceError::LimitExceeded {
            path: path.to_string(),
            limit: name,
            max: max as u64,
            got: got as u64,
        })
    } else {
        Ok(())
    }
}

/// prost keeps unknown enum numbers as plain `i32`: they are rejected, not defaulted.
fn enumeration<E: TryFrom<i32>>(path: Path<'_>, value: i32) -> Result<E> {
    E::try_from(value).map_err(|_| invalid(path, format!("unknown enum value {value}")))
}

// ---------------------------------------------------------------- prediction method

fn method(
    method_field: &'static str,
    method: i32,
    series_degree: u32,
    monte_carlo_samples: u32,
    seed: u64,
    limits: &Limits,
) -> Result<Method> {
    let method: pb::PredictionMethod = enumeration(Path::Root(method_field), method)?;
    let degree = if series_degree == 0 {
        DEFAULT_SERIES_DEGREE
    } else {
        series_degree
    };
    let samples = if monte_carlo_samples == 0 {
        DEFAULT_MONTE_CARLO_SAMPLES
    } else {
        monte_carlo_samples
    };
    limit(
        Path::Root("series_degree"),
        "max_series_degree",
        limits.max_series_degree as usize,
        degree as usize,
    )?;
    limit(
        Path::Root("monte_carlo_samples"),
        "max_monte_carlo_samples",
        limits.max_monte_carlo_samples as usize,
        samples as usize,
    )?;
    Ok(match method {
        pb::PredictionMethod::Unspecified | pb::PredictionMethod::Exact => Method::Exact,
        pb::PredictionMethod::Paper => Method::Paper { degree },
        pb::PredictionMethod::Series => Method::Series { degree },
        pb::PredictionMethod::MonteCarlo => Method::MonteCarlo { samples, seed },
        pb::PredictionMethod::MeanDistance => Method::MeanDistance,
    })
}

// ---------------------------------------------------------------- PredictConnectivity

fn node(path: Path<'_>, node: Option<&pb::NodeState>) -> Result<NodeBelief> {
    let Some(node) = node else {
        return Err(invalid(path, "required"));
    };
    Ok(NodeBelief {
        mean: required_vec2(path.field("mean"), node.mean.as_ref())?,
        covariance: cov2(path.field("covariance"), node.covariance.as_ref())?,
        control: optional_vec2(path.field("control"), node.control.as_ref())?,
        motion_noise: cov2(path.field("motion_noise"), node.motion_noise.as_ref())?,
    })
}

fn link_query(index: usize, query: &pb::LinkQuery) -> Result<link::LinkQuery> {
    let links = Path::Root("links");
    let path = links.index(index);
    let a = node(path.field("a"), query.a.as_ref())?;
    let b = node(path.field("b"), query.b.as_ref())?;
    let range = positive_range(path.field("range"), query.range)?;
    let cross_path = path.field("cross_covariance");
    let cross_covariance = query
        .cross_covariance
        .as_ref()
        .map(|m| mat2(cross_path, m))
        .transpose()?;
    let query = link::LinkQuery {
        a,
        b,
        cross_covariance,
        range,
    };
    if cross_covariance.is_some() {
        // Cov(a − b) = Σa⁺ + Σb⁺ − C − Cᵀ must itself be a covariance; otherwise the cross term
        // is inconsistent with the nodes' own covariances.
        let delta = query.relative().covariance;
        link::check_covariance(&delta).map_err(|e| {
            invalid(
                cross_path,
                format!("inconsistent with a and b: the covariance of a - b is {e}"),
            )
        })?;
    }
    Ok(query)
}

/// Validates a PredictConnectivity request.
pub fn predict_input(
    request: &pb::PredictConnectivityRequest,
    limits: &Limits,
) -> Result<PredictInput> {
    limit(
        Path::Root("links"),
        "max_links",
        limits.max_links,
        request.links.len(),
    )?;
    let method = method(
        "method",
        request.method,
        request.series_degree,
        request.monte_carlo_samples,
        request.seed,
        limits,
    )?;
    let queries = request
        .links
        .iter()
        .enumerate()
        .map(|(i, q)| link_query(i, q))
        .collect::<Result<Vec<_>>>()?;
    Ok(PredictInput { queries, method })
}

fn regulation(regulation: Option<link::Regulation>) -> pb::Regulation {
    match regulation {
        None => pb::Regulation::Unspecified,
        Some(link::Regulation::None) => pb::Regulation::None,
        Some(link::Regulation::ThreeDeltaLow) => pb::Regulation::ThreeDeltaLow,
        Some(link::Regulation::ThreeDeltaHigh) => pb::Regulation::ThreeDeltaHigh,
        Some(link::Regulation::Saltation) => pb::Regulation::Saltation,
        Some(link::Regulation::SingularCovariance) => pb::Regulation::SingularCovariance,
    }
}

/// Encodes predictions, one per query in order.
pub fn predict_response(predictions: &[link::LinkPrediction]) -> pb::PredictConnectivityResponse {
    pb::PredictConnectivityResponse {
        links: predictions
            .iter()
            .map(|p| pb::LinkPrediction {
                probability: p.probability,
                mean_distance: p.mean_distance,
                regulation: regulation(p.regulation) as i32,
                raw_series: p.raw_series,
            })
            .collect(),
    }
}

// ---------------------------------------------------------------- PlanFollowers

fn role(path: Path<'_>, value: i32) -> Result<Role> {
    match enumeration::<pb::Role>(path, value)? {
        pb::Role::Leader => Ok(Role::Leader),
        pb::Role::Follower => Ok(Role::Follower),
        pb::Role::Unspecified => Err(invalid(
            path,
            "must be ROLE_LEADER or ROLE_FOLLOWER (got ROLE_UNSPECIFIED)",
        )),
    }
}

fn unique_id<'a>(path: Path<'_>, id: &'a str, seen: &mut HashSet<&'a str>) -> Result<()> {
    if id.is_empty() {
        return Err(invalid(path, "must not be empty"));
    }
    if !seen.insert(id) {
        return Err(invalid(
            path,
            format!("duplicate id {id:?} (ids are unique among robots and anchors)"),
        ));
    }
    Ok(())
}

/// The 2n×2n joint covariance, row-major: finite, symmetric, positive semi-definite.
fn joint_covariance(values: &[f64], robots: usize) -> Result<DMatrix<f64>> {
    let dim = 2 * robots;
    if values.len() != dim * dim {
        return Err(ServiceError::invalid(
            "covariance",
            format!(
                "expected {} values for {robots} robots, got {}",
                dim * dim,
                values.len()
            ),
        ));
    }
    for (i, &v) in values.iter().enumerate() {
        finite(Path::Root("covariance").index(i), v)?;
    }
    let m = DMatrix::from_row_slice(dim, dim, values);
    let scale = m.amax().max(1.0);
    for r in 0..dim {
        for c in r + 1..dim {
            if (m[(r, c)] - m[(c, r)]).abs() > MATRIX_TOLERANCE * scale {
                return Err(ServiceError::invalid(
                    "covariance",
                    format!(
                        "not symmetric (row {r} column {c} is {}, row {c} column {r} is {})",
                        m[(r, c)],
                        m[(c, r)]
                    ),
                ));
            }
        }
    }
    let m = (&m + m.transpose()) * 0.5;
    let eigenvalues = SymmetricEigen::new(m.clone()).eigenvalues;
    let smallest = eigenvalues.min();
    if smallest < -MATRIX_TOLERANCE * scale {
        return Err(ServiceError::invalid(
            "covariance",
            format!("not positive semi-definite (smallest eigenvalue {smallest})"),
        ));
    }
    Ok(m)
}

fn measurement_model(request: &pb::PlanFollowersRequest) -> Result<MeasurementModel> {
    match enumeration::<pb::MeasurementModel>(
        Path::Root("measurement_model"),
        request.measurement_model,
    )? {
        pb::MeasurementModel::Unspecified | pb::MeasurementModel::RelativePosition => {
            let noise = match &request.relative_position_noise {
                None => Matrix2::identity() * DEFAULT_RELATIVE_POSITION_NOISE,
                Some(noise) => {
                    let m = cov2(Path::Root("relative_position_noise"), Some(noise))?;
                    // The EKF update inverts R (eq. 5): a singular noise is not a sensor.
                    let (l, _) = link::eigen_sorted(&m);
                    if l[0] <= 0.0 {
                        return Err(ServiceError::invalid(
                            "relative_position_noise",
                            format!("must be positive definite (eigenvalues {}, {})", l[1], l[0]),
                        ));
                    }
                    m
                }
            };
            Ok(MeasurementModel::RelativePosition { noise })
        }
        pb::MeasurementModel::Range => {
            let v = request.range_noise_variance;
            let noise_variance = if v == 0.0 {
                DEFAULT_RANGE_NOISE_VARIANCE
            } else {
                positive_range(Path::Root("range_noise_variance"), v)?
            };
            Ok(MeasurementModel::Range { noise_variance })
        }
    }
}

fn unit_interval(path: Path<'_>, value: Option<f64>, default: f64, upper: f64) -> Result<f64> {
    match value {
        None => Ok(default),
        Some(v) if v.is_finite() && (0.0..upper).contains(&v) => Ok(v),
        Some(v) => Err(invalid(
            path,
            format!("must be finite and in [0, {upper}) (got {v})"),
        )),
    }
}

/// Validates a PlanFollowers request.
pub fn plan_input(request: &pb::PlanFollowersRequest, limits: &Limits) -> Result<PlanInput> {
    limit(
        Path::Root("robots"),
        "max_robots",
        limits.max_robots,
        request.robots.len(),
    )?;
    limit(
        Path::Root("anchors"),
        "max_anchors",
        limits.max_anchors,
        request.anchors.len(),
    )?;
    limit(
        Path::Root("follower_actions"),
        "max_actions",
        limits.max_actions,
        request.follower_actions.len(),
    )?;

    let mut seen = HashSet::new();
    let mut robots = Vec::with_capacity(request.robots.len());
    let mut mean = DVector::zeros(2 * request.robots.len());
    for (i, robot) in request.robots.iter().enumerate() {
        let robots_path = Path::Root("robots");
        let path = robots_path.index(i);
        unique_id(path.field("id"), &robot.id, &mut seen)?;
        let role = role(path.field("role"), robot.role)?;
        let position = required_vec2(path.field("mean"), robot.mean.as_ref())?;
        mean[2 * i] = position.x;
        mean[2 * i + 1] = position.y;
        let motion_noise = cov2(path.field("motion_noise"), robot.motion_noise.as_ref())?;
        let control = optional_vec2(path.field("control"), robot.control.as_ref())?;
        robots.push(Robot {
            id: robot.id.clone(),
            role,
            motion_noise,
            // Followers' moves are what is planned: a sent control is ignored (documented).
            control: if role == Role::Leader {
                control
            } else {
                Vector2::zeros()
            },
        });
    }
    if !robots.iter().any(|r| r.role == Role::Leader) {
        return Err(ServiceError::invalid(
            "robots",
            "no leader (at least one robot needs ROLE_LEADER)",
        ));
    }
    if !robots.iter().any(|r| r.role == Role::Follower) {
        return Err(ServiceError::invalid(
            "robots",
            "no follower (at least one robot needs ROLE_FOLLOWER)",
        ));
    }

    let mut anchors = Vec::with_capacity(request.anchors.len());
    for (i, anchor) in request.anchors.iter().enumerate() {
        let anchors_path = Path::Root("anchors");
        let path = anchors_path.index(i);
        unique_id(path.field("id"), &anchor.id, &mut seen)?;
        anchors.push(Anchor {
            id: anchor.id.clone(),
            position: required_vec2(path.field("position"), anchor.position.as_ref())?,
        });
    }

    let covariance = joint_covariance(&request.covariance, robots.len())?;
    let range = positive_range(Path::Root("range"), request.range)?;
    let model = measurement_model(request)?;

    let follower_actions = if request.follower_actions.is_empty() {
        planner::default_follower_actions()
    } else {
        request
            .follower_actions
            .iter()
            .enumerate()
            .map(|(i, a)| vec2(Path::Root("follower_actions").index(i), a))
            .collect::<Result<Vec<_>>>()?
    };

    let method = method(
        "prediction_method",
        request.prediction_method,
        request.series_degree,
        request.monte_carlo_samples,
        request.seed,
        limits,
    )?;
    let policy = match enumeration::<pb::PlanningPolicy>(Path::Root("policy"), request.policy)? {
        pb::PlanningPolicy::Unspecified | pb::PlanningPolicy::ExpectedCost => Policy::ExpectedCost,
        pb::PlanningPolicy::MeanDistance => Policy::MeanDistance,
    };
    let tie_break = match enumeration::<pb::TieBreak>(Path::Root("tie_break"), request.tie_break)? {
        pb::TieBreak::Unspecified | pb::TieBreak::First => TieBreak::First,
        pb::TieBreak::Random => TieBreak::Random { seed: request.seed },
    };
    let defaults = PlanOptions::default();
    let options = PlanOptions {
        policy,
        method,
        assume_independent: request.assume_independent,
        epsilon: unit_interval(
            Path::Root("epsilon"),
            request.epsilon,
            defaults.epsilon,
            0.5,
        )?,
        delta: unit_interval(Path::Root("delta"), request.delta, defaults.delta, 1.0)?,
        state_budget: budget(request.state_budget, defaults.state_budget),
        action_budget: budget(request.action_budget, defaults.action_budget),
        tie_break,
    };

    Ok(PlanInput {
        problem: PlanningProblem {
            team: TeamBelief {
                robots,
                anchors,
                mean,
                covariance,
            },
            range,
            model,
            follower_actions,
        },
        options,
    })
}

/// 0 means the default; anything above `usize::MAX` saturates (32-bit targets).
fn budget(value: u64, default: usize) -> usize {
    if value == 0 {
        default
    } else {
        usize::try_from(value).unwrap_or(usize::MAX)
    }
}

fn node_id(team: &TeamBelief, index: usize) -> String {
    let n = team.robots.len();
    if index < n {
        team.robots[index].id.clone()
    } else {
        team.anchors
            .get(index - n)
            .map_or_else(|| format!("#{index}"), |a| a.id.clone())
    }
}

/// Encodes a plan: ids instead of indices, one command per follower in request order.
pub fn plan_response(team: &TeamBelief, plan: &Plan) -> pb::PlanFollowersResponse {
    pb::PlanFollowersResponse {
        commands: plan
            .follower_controls
            .iter()
            .map(|(i, u)| pb::FollowerCommand {
                robot_id: node_id(team, *i),
                control: Some(pb::Vec2 { x: u.x, y: u.y }),
            })
            .collect(),
        expected_cost: plan.expected_cost,
        expected_cost_lower: plan.cost_lower,
        expected_cost_upper: plan.cost_upper,
        cost_exact: plan.cost_exact,
        actions_exhaustive: plan.actions_exhaustive,
        states_evaluated: plan.states_evaluated,
        actions_evaluated: plan.actions_evaluated,
        links: plan
            .links
            .iter()
            .map(|l| pb::PlannedLink {
                node_a: node_id(team, l.a),
                node_b: node_id(team, l.b),
                probability: l.probability,
                mean_distance: l.mean_distance,
            })
            .collect(),
        tied_actions: plan.tied_actions,
    }
}
