//! Deterministic teams for the planner's benches, the scaling example and other crates'
//! tests: the paper's team and generated teams on a jittered grid.

pub mod fleet_bench;

use crate::belief::{Anchor, Robot, Role, TeamBelief};
use crate::link::Method;
use crate::measurement::MeasurementModel;
use crate::planner::{PlanOptions, PlanningProblem, default_follower_actions};
use crate::table1;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

/// The paper's Table I team ([`crate::table1`]) as the benches plan it: P = 0.1 I per robot,
/// relative-position noise 0.05 I, and the leader's move (0.7, 0.7), the move every
/// generated team's leaders make (the figures in `docs/benchmarks.md` were taken with it).
pub fn paper_team() -> PlanningProblem {
    let mut problem = table1::problem(
        0.1,
        MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.05,
        },
    );
    problem.team.robots[0].control = Vector2::new(0.7, 0.7);
    problem
}

/// (leaders, followers, anchors) per team size of the scaling table.
pub const SIZES: [(usize, usize, usize); 5] =
    [(1, 2, 1), (2, 3, 3), (2, 5, 5), (3, 6, 7), (4, 8, 8)];

/// A team of the given composition on a jittered grid with 3.5 m spacing (each node has a
/// few neighbours within ρ = 5, diagonals near ρ), deterministic. Roles cycle anchor,
/// leader, follower over the grid. Robot variances 0.1–0.5 m², correlated by distance.
pub fn scaled_team(leaders: usize, followers: usize, anchors: usize) -> PlanningProblem {
    scaled_team_with(leaders, followers, anchors, 3.5, 0x2545_f491_4f6c_dd1d)
}

/// [`scaled_team`] with another grid spacing (denser teams have more uncertain links) and
/// another jitter seed.
pub fn scaled_team_with(
    leaders: usize,
    followers: usize,
    anchors: usize,
    spacing: f64,
    seed: u64,
) -> PlanningProblem {
    let total = leaders + followers + anchors;
    let side = (total as f64).sqrt().ceil() as usize;
    let mut state = seed.max(1);
    let mut jitter = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % 1000) as f64 / 1000.0 - 0.5
    };
    let mut robot_points = Vec::new();
    let mut roles = Vec::new();
    let mut anchor_points = Vec::new();
    let (mut l, mut f, mut a) = (0, 0, 0);
    for k in 0..total {
        let (i, j) = (k % side, k / side);
        let p = (
            spacing * i as f64 + 1.5 * jitter(),
            spacing * j as f64 + 1.5 * jitter(),
        );
        let want = [k % 3, (k + 1) % 3, (k + 2) % 3];
        for kind in want {
            match kind {
                0 if a < anchors => {
                    anchor_points.push(p);
                    a += 1;
                }
                1 if l < leaders => {
                    robot_points.push(p);
                    roles.push(Role::Leader);
                    l += 1;
                }
                2 if f < followers => {
                    robot_points.push(p);
                    roles.push(Role::Follower);
                    f += 1;
                }
                _ => continue,
            }
            break;
        }
    }
    let mut problem = build(&robot_points, &roles, &anchor_points);
    let variances: Vec<f64> = (0..robot_points.len())
        .map(|_| 0.3 + 0.4 * jitter())
        .collect();
    problem.team.covariance = correlated_covariance(&robot_points, &variances);
    problem
}

/// Σ = S (0.7 I + 0.3 K) S per axis, K_ij = exp(−d_ij / 5 m) (a positive definite kernel),
/// S = diag(σ_i): cooperative localization correlates nearby robots.
fn correlated_covariance(points: &[(f64, f64)], variances: &[f64]) -> DMatrix<f64> {
    let n = points.len();
    DMatrix::from_fn(2 * n, 2 * n, |r, c| {
        let (i, j) = (r / 2, c / 2);
        if r % 2 != c % 2 {
            return 0.0;
        }
        let d = ((points[i].0 - points[j].0).powi(2) + (points[i].1 - points[j].1).powi(2)).sqrt();
        let k = if i == j { 1.0 } else { 0.3 * (-d / 5.0).exp() };
        k * (variances[i] * variances[j]).sqrt()
    })
}

fn build(robots: &[(f64, f64)], roles: &[Role], anchors: &[(f64, f64)]) -> PlanningProblem {
    let n = robots.len();
    let team = TeamBelief {
        robots: roles
            .iter()
            .enumerate()
            .map(|(i, &role)| Robot {
                id: format!("r{i}"),
                role,
                motion_noise: Matrix2::identity() * 0.04,
                control: if role == Role::Leader {
                    Vector2::new(0.7, 0.7)
                } else {
                    Vector2::zeros()
                },
            })
            .collect(),
        anchors: anchors
            .iter()
            .enumerate()
            .map(|(i, &(x, y))| Anchor {
                id: format!("a{i}"),
                position: Vector2::new(x, y),
            })
            .collect(),
        mean: DVector::from_iterator(2 * n, robots.iter().flat_map(|&(x, y)| [x, y])),
        covariance: DMatrix::identity(2 * n, 2 * n) * 0.1,
    };
    PlanningProblem {
        team,
        range: 5.0,
        model: MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.05,
        },
        follower_actions: default_follower_actions(),
    }
}

/// Options of the benches: the defaults (exact link probabilities, default budgets).
pub fn bench_options() -> PlanOptions {
    PlanOptions {
        method: Method::Exact,
        ..PlanOptions::default()
    }
}

/// The fleet benchmark's team sizes (leaders, followers, anchors): 20, 32 and 48 nodes, the
/// last with 32 robots (the service's default robot limit).
pub const FLEET_SIZES: [(usize, usize, usize); 3] = [(4, 8, 8), (6, 14, 12), (8, 24, 16)];

/// A random fleet layout nobody tuned the planner to: the nodes on a jittered square grid
/// whose spacing is drawn from 2.5–4 m (ρ = 5 m), roles shuffled over the grid, robot
/// standard deviations 0.1–0.5 m with random cross-correlations, Q = 0.04 I, the five 1 m
/// actions, every leader heading 1 m in a random direction. Deterministic in `seed`.
pub fn fleet_team(
    leaders: usize,
    followers: usize,
    anchors: usize,
    model: MeasurementModel,
    seed: u64,
) -> PlanningProblem {
    use rand::seq::SliceRandom;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let total = leaders + followers + anchors;
    let side = (total as f64).sqrt().ceil() as usize;
    let spacing = rng.random_range(2.5..=4.0);
    let mut cells: Vec<usize> = (0..side * side).collect();
    cells.shuffle(&mut rng);
    let mut point = |cell: usize| {
        let jitter = 0.3 * spacing;
        (
            spacing * (cell % side) as f64 + rng.random_range(-jitter..=jitter),
            spacing * (cell / side) as f64 + rng.random_range(-jitter..=jitter),
        )
    };
    let anchor_points: Vec<(f64, f64)> = cells[..anchors].iter().map(|&c| point(c)).collect();
    let robot_points: Vec<(f64, f64)> = cells[anchors..total].iter().map(|&c| point(c)).collect();
    let mut roles: Vec<Role> = (0..leaders + followers)
        .map(|i| {
            if i < leaders {
                Role::Leader
            } else {
                Role::Follower
            }
        })
        .collect();
    roles.shuffle(&mut rng);
    let mut problem = build(&robot_points, &roles, &anchor_points);
    problem.model = model;
    for robot in &mut problem.team.robots {
        if robot.role == Role::Leader {
            let angle = rng.random_range(0.0..std::f64::consts::TAU);
            robot.control = Vector2::new(angle.cos(), angle.sin());
        }
    }
    // Σ = S C S with C a random correlation matrix (a Gram matrix of random vectors plus a
    // ridge, normalised to a unit diagonal) and S = diag(σ) per coordinate.
    let n = 2 * robot_points.len();
    let sigma: Vec<f64> = (0..robot_points.len())
        .flat_map(|_| {
            let s = rng.random_range(0.1..=0.5);
            [s, s]
        })
        .collect();
    let factors: DMatrix<f64> = DMatrix::from_fn(n, 3, |_, _| StandardNormal.sample(&mut rng));
    let gram: DMatrix<f64> = &factors * factors.transpose() * 0.3 + DMatrix::identity(n, n);
    let correlation = DMatrix::from_fn(n, n, |i, j| {
        gram[(i, j)] / (gram[(i, i)] * gram[(j, j)]).sqrt()
    });
    problem.team.covariance =
        DMatrix::from_fn(n, n, |i, j| sigma[i] * correlation[(i, j)] * sigma[j]);
    problem
}

/// The two measurement models of the fleet benchmark: relative position with 0.01 I noise
/// (eq. 22) and range with variance 0.01 (eq. 23).
pub fn fleet_models() -> [(&'static str, MeasurementModel); 2] {
    [
        (
            "linear",
            MeasurementModel::RelativePosition {
                noise: Matrix2::identity() * 0.01,
            },
        ),
        (
            "range",
            MeasurementModel::Range {
                noise_variance: 0.01,
            },
        ),
    ]
}
