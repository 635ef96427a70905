//! Shared builders and an independent brute-force reference for the planner tests.
#![allow(dead_code)]

use clamp_domain::belief::{Anchor, Robot, Role, TeamBelief};
use clamp_domain::ekf::{link_jacobian, predicted_covariance};
use clamp_domain::measurement::{LinkJacobian, MeasurementModel};
use clamp_domain::planner::possible_links;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

pub(crate) fn team(
    robots: &[(f64, f64, Role)],
    anchors: &[(f64, f64)],
    variance: f64,
    motion: f64,
) -> TeamBelief {
    let n = robots.len();
    TeamBelief {
        robots: robots
            .iter()
            .enumerate()
            .map(|(i, &(_, _, role))| Robot {
                id: format!("r{i}"),
                role,
                motion_noise: Matrix2::identity() * motion,
                control: Vector2::zeros(),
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
        mean: DVector::from_iterator(2 * n, robots.iter().flat_map(|&(x, y, _)| [x, y])),
        covariance: DMatrix::identity(2 * n, 2 * n) * variance,
    }
}

/// Adds a deterministic correlation between robots (keeps the matrix PD).
pub(crate) fn correlate(team: &mut TeamBelief, strength: f64) {
    let d = team.mean.len();
    let a = DMatrix::from_fn(d, d, |i, j| (((i * 7 + j * 3) % 5) as f64 - 2.0) * strength);
    team.covariance = &team.covariance + &a * a.transpose();
}

/// H row block of link a–b written out from eqs. (24)/(25), independent of the crate.
/// `b_pos` is the other end's position, `b_robot` its robot index if it is a robot.
pub(crate) fn dense_h(
    model: &MeasurementModel,
    dim: usize,
    a: usize,
    a_pos: Vector2<f64>,
    b_robot: Option<usize>,
    b_pos: Vector2<f64>,
) -> (DMatrix<f64>, DMatrix<f64>) {
    match *model {
        MeasurementModel::RelativePosition { noise } => {
            let mut h = DMatrix::zeros(2, dim);
            h[(0, 2 * a)] = 1.0;
            h[(1, 2 * a + 1)] = 1.0;
            if let Some(b) = b_robot {
                h[(0, 2 * b)] = -1.0;
                h[(1, 2 * b + 1)] = -1.0;
            }
            (h, DMatrix::from_fn(2, 2, |i, j| noise[(i, j)]))
        }
        MeasurementModel::Range { noise_variance } => {
            let d = a_pos - b_pos;
            let u = d / d.norm();
            let mut h = DMatrix::zeros(1, dim);
            h[(0, 2 * a)] = u.x;
            h[(0, 2 * a + 1)] = u.y;
            if let Some(b) = b_robot {
                h[(0, 2 * b)] = -u.x;
                h[(0, 2 * b + 1)] = -u.y;
            }
            (h, DMatrix::from_element(1, 1, noise_variance))
        }
    }
}

/// Brute force over all 2^L link states: each state's posterior by a full inverse of
/// P⁻¹ + Σ Hᵀ R⁻¹ H, cost = leaders' trace, weighted by Π p / (1 − p).
pub(crate) fn brute_force(
    prior: &DMatrix<f64>,
    leaders: &[usize],
    links: &[(DMatrix<f64>, DMatrix<f64>)],
    probabilities: &[f64],
) -> f64 {
    let info0 = prior.clone().try_inverse().expect("prior invertible");
    let infos: Vec<DMatrix<f64>> = links
        .iter()
        .map(|(h, r)| h.transpose() * r.clone().try_inverse().unwrap() * h)
        .collect();
    let mut total = 0.0;
    for state in 0u64..(1 << links.len()) {
        let mut y = info0.clone();
        let mut mass = 1.0;
        for (l, p) in probabilities.iter().enumerate() {
            if state >> l & 1 == 1 {
                y += &infos[l];
                mass *= p;
            } else {
                mass *= 1.0 - p;
            }
        }
        if mass == 0.0 {
            continue;
        }
        let post = y.try_inverse().expect("posterior invertible");
        let cost: f64 = leaders
            .iter()
            .map(|&i| post[(2 * i, 2 * i)] + post[(2 * i + 1, 2 * i + 1)])
            .sum();
        total += mass * cost;
    }
    total
}

/// The two measurement models the planner tests run: correlated relative-position noise and
/// range.
pub(crate) fn models() -> [MeasurementModel; 2] {
    [
        MeasurementModel::RelativePosition {
            noise: Matrix2::new(0.05, 0.01, 0.01, 0.04),
        },
        MeasurementModel::Range {
            noise_variance: 0.03,
        },
    ]
}

/// The crate's Jacobians of every possible link of `t` at its current means (no move).
pub(crate) fn link_jacobians(t: &TeamBelief, model: &MeasurementModel) -> Vec<LinkJacobian> {
    possible_links(t.robot_count(), t.anchors.len())
        .iter()
        .map(|s| link_jacobian(t, model, s.a, s.b).expect("a possible link"))
        .collect()
}

/// (H, R) of every possible link of `t`, written out by [`dense_h`] (independent of the crate).
pub(crate) fn dense_links(
    t: &TeamBelief,
    model: &MeasurementModel,
) -> Vec<(DMatrix<f64>, DMatrix<f64>)> {
    let n = t.robot_count();
    possible_links(n, t.anchors.len())
        .iter()
        .map(|s| {
            let (b, pb) = t.node(s.b);
            dense_h(model, 2 * n, s.a, t.position(s.a), b, pb)
        })
        .collect()
}

/// Brute-force expected cost of `t` with these per-link probabilities (links in
/// `possible_links` order), from the predicted prior.
pub(crate) fn brute_force_team(t: &TeamBelief, model: &MeasurementModel, probs: &[f64]) -> f64 {
    let leaders: Vec<usize> = t.leaders().collect();
    brute_force(
        &predicted_covariance(t),
        &leaders,
        &dense_links(t, model),
        probs,
    )
}
