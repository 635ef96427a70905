//! Plans from priors at the edge of what validation accepts (found by the request fuzzer,
//! docs/service.md#fuzzing): rank-deficient and tolerance-indefinite joint covariances. Every
//! one is a valid belief, so the planner answers with finite, non-negative costs.

use clamp_domain::belief::Role;
use clamp_domain::cancel::Cancel;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{PlanOptions, PlanningProblem, default_follower_actions, plan};
use nalgebra::{DMatrix, Matrix2};

use crate::support::team;

fn problem(covariance: DMatrix<f64>, model: MeasurementModel, range: f64) -> PlanningProblem {
    let mut team = team(
        &[(0.0, 0.0, Role::Leader), (0.0, 0.0, Role::Follower)],
        &[],
        0.0,
        0.0,
    );
    team.covariance = covariance;
    PlanningProblem {
        team,
        range,
        model,
        follower_actions: default_follower_actions(),
    }
}

/// A rank-1 joint covariance (two robots perfectly correlated along one direction) with
/// motion noise on the leader only: P⁺ is singular but Cholesky may still factor it with
/// pivots of rounding size, and its "inverse" (~1e17) made every information-form update
/// fail as "covariance not positive definite". The covariance-form update is exact here.
#[test]
fn a_rank_one_prior_with_a_noiseless_follower_is_planned() {
    // Exactly as the fuzzer sent it (request plan:2915 of seed 1, shrunk).
    #[rustfmt::skip]
    let covariance = DMatrix::from_row_slice(4, 4, &[
        0.07696294907072938, -0.007585048570419438, -0.08651355945751663, 0.0019093059193747652,
        -0.007585048570419438, 0.0007475410247435924, 0.00852630464929395, -0.00018817077969475584,
        -0.08651355945751663, 0.00852630464929395, 0.09724933958976649, -0.0021462385884747615,
        0.0019093059193747652, -0.00018817077969475584, -0.0021462385884747615, 4.736628647648791e-5,
    ]);
    for model in [
        MeasurementModel::Range {
            noise_variance: 0.01,
        },
        MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.01,
        },
    ] {
        let mut problem = problem(covariance.clone(), model, 8.72);
        problem.team.robots[0].motion_noise = Matrix2::new(
            0.06897275364711716,
            -0.04914763911680863,
            -0.04914763911680863,
            0.03729137466747899,
        );
        let plan = plan(&problem, &PlanOptions::default(), &Cancel::never())
            .unwrap_or_else(|e| panic!("{model:?}: {e}"));
        let (lower, expected, upper) = (plan.cost_lower, plan.expected_cost, plan.cost_upper);
        assert!(lower.is_finite() && upper.is_finite(), "{plan:?}");
        assert!(
            0.0 <= lower && lower <= expected && expected <= upper,
            "{plan:?}"
        );
        // No link can be informative beyond the leader's own prior block.
        let prior_trace = problem.team.covariance[(0, 0)]
            + problem.team.covariance[(1, 1)]
            + 0.06897275364711716
            + 0.03729137466747899;
        assert!(upper <= prior_trace * (1.0 + 1e-12), "{plan:?}");
    }
}

/// Zero variances with an asymmetric entry of 1e-12, inside validation's relative
/// tolerance: symmetrised, the matrix has an eigenvalue of −5e-13. Such a belief is PSD up to
/// the caller's rounding, and no trace of a covariance is negative: the costs were −2.5e-23.
#[test]
fn a_prior_indefinite_within_the_tolerance_has_no_negative_cost() {
    let mut covariance = DMatrix::zeros(4, 4);
    covariance[(0, 2)] = 0.5e-12;
    covariance[(2, 0)] = 0.5e-12;
    let problem = problem(
        covariance,
        MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.01,
        },
        3.6e-150,
    );
    let plan = plan(&problem, &PlanOptions::default(), &Cancel::never()).expect("plan");
    let (lower, expected, upper) = (plan.cost_lower, plan.expected_cost, plan.cost_upper);
    assert!(0.0 <= lower, "{plan:?}");
    assert!(lower <= expected && expected <= upper, "{plan:?}");
}

/// A range sensor of variance 1e-300 m²: after one link's update the belief is singular along
/// that link to rounding, so the next link's innovation variance h P hᵀ + r came out
/// negative and the plan was refused as "covariance not positive definite". The computed
/// h P hᵀ is the quadratic form of a covariance, ≥ 0, so S ≥ r > 0 always.
#[test]
fn a_nearly_noiseless_range_sensor_is_planned() {
    #[rustfmt::skip]
    let covariance = DMatrix::from_row_slice(6, 6, &[
        0.4382138166854896, -0.013899029387965035, 0.0, 0.0, 0.0, 0.0,
        -0.013899029387965035, 0.41525548839769394, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.2672976519318884, -0.04736712924986779, 0.0, 0.0,
        0.0, 0.0, -0.04736712924986779, 0.28521493191620445, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.2864239770579792, 0.017842063975887022,
        0.0, 0.0, 0.0, 0.0, 0.017842063975887022, 0.2718677501872007,
    ]);
    let mut team = team(
        &[
            (0.0, 0.0, Role::Leader),
            (0.0, 0.0, Role::Follower),
            (0.0, 0.0, Role::Follower),
        ],
        &[],
        0.0,
        0.0,
    );
    team.covariance = covariance;
    let problem = PlanningProblem {
        team,
        range: 3.51804268278422,
        model: MeasurementModel::Range {
            noise_variance: 1e-300,
        },
        follower_actions: default_follower_actions(),
    };
    let plan = plan(&problem, &PlanOptions::default(), &Cancel::never()).expect("plan");
    let (lower, expected, upper) = (plan.cost_lower, plan.expected_cost, plan.cost_upper);
    assert!(
        0.0 <= lower && lower <= expected && expected <= upper,
        "{plan:?}"
    );
    assert!(
        upper <= 0.4382138166854896 + 0.41525548839769394,
        "{plan:?}"
    );
}
