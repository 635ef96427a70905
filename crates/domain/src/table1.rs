//! The paper's Table I team (Section V): one anchor A and three robots, the leader r1 and the
//! followers r2, r3, with range ρ = 5 m and motion noise Q = diag(0.04, 0.04). Its six links
//! start at the distances Table I lists: {A,r1} 3, {A,r2} 5.83, {A,r3} 4.47, {r1,r2} 3.61,
//! {r1,r3} 4.12, {r2,r3} 3.16 m.
//!
//! The paper leaves the initial covariance and the measurement noise open: callers choose
//! them (`docs/reproduction.md` lists the choices of the reproduction).

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

use crate::belief::{Anchor, Robot, Role, TeamBelief};
use crate::measurement::MeasurementModel;
use crate::planner::{PlanningProblem, default_follower_actions};

/// Communication and sensing range ρ (m).
pub const RANGE: f64 = 5.0;

/// Each robot's motion-noise variance per axis (Q = diag(0.04, 0.04)).
pub const MOTION_NOISE_VARIANCE: f64 = 0.04;

/// The anchor A: id and position.
pub const ANCHOR: (&str, [f64; 2]) = ("A", [0.0, 0.0]);

/// The robots in order: id, role, initial position.
pub const ROBOTS: [(&str, Role, [f64; 2]); 3] = [
    ("r1", Role::Leader, [0.0, 3.0]),
    ("r2", Role::Follower, [3.0, 5.0]),
    ("r3", Role::Follower, [4.0, 2.0]),
];

/// The leader's goal, the opposite corner of the 10 m × 10 m environment.
pub const LEADER_GOAL: [f64; 2] = [10.0, 10.0];

/// The leader's first move: 1 m straight towards [`LEADER_GOAL`].
pub fn leader_step() -> Vector2<f64> {
    let start = Vector2::from(ROBOTS[0].2);
    (Vector2::from(LEADER_GOAL) - start).normalize()
}

/// The team's belief with every robot at its Table I position, independent isotropic
/// covariances `variance · I`, and the leader about to make [`leader_step`].
pub fn team(variance: f64) -> TeamBelief {
    let robots = ROBOTS
        .iter()
        .map(|&(id, role, _)| Robot {
            id: id.into(),
            role,
            motion_noise: Matrix2::identity() * MOTION_NOISE_VARIANCE,
            control: if role == Role::Leader {
                leader_step()
            } else {
                Vector2::zeros()
            },
        })
        .collect();
    let mean = DVector::from_iterator(6, ROBOTS.iter().flat_map(|r| r.2));
    TeamBelief {
        robots,
        anchors: vec![Anchor {
            id: ANCHOR.0.into(),
            position: Vector2::from(ANCHOR.1),
        }],
        mean,
        covariance: DMatrix::identity(6, 6) * variance,
    }
}

/// [`team`] as a planning problem with the paper's five actions per follower.
pub fn problem(variance: f64, model: MeasurementModel) -> PlanningProblem {
    PlanningProblem {
        team: team(variance),
        range: RANGE,
        model,
        follower_actions: default_follower_actions(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn links_start_at_table_one_distances() {
        let team = team(0.1);
        let node = |i: usize| team.node(i).1;
        // Robots 0..3, then the anchor at 3; Table I's order.
        let pairs = [(3, 0), (3, 1), (3, 2), (0, 1), (0, 2), (1, 2)];
        let table = [3.0, 5.83, 4.47, 3.61, 4.12, 3.16];
        for ((a, b), want) in pairs.into_iter().zip(table) {
            let got = (node(a) - node(b)).norm();
            assert!((got - want).abs() < 5e-3, "{a}-{b}: {got} vs {want}");
        }
    }

    #[test]
    fn the_leader_steps_one_metre_towards_its_goal() {
        let step = leader_step();
        assert!((step.norm() - 1.0).abs() < 1e-12);
        assert!(step.x > 0.0 && step.y > 0.0);
    }
}
