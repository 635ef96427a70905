//! Property tests of the link-prediction methods (proptest; case counts kept small so the file
//! runs in seconds in the debug profile).

use clamp_domain::link::{
    LinkQuery, Method, NodeBelief, RelativeGaussian, exact_probability, monte_carlo_probability,
    predict, predict_relative,
};
use nalgebra::{Matrix2, Rotation2, Vector2};
use proptest::prelude::*;

/// Σ = R(θ)·diag(λ₁, λ₂)·R(θ)ᵀ.
fn covariance(l1: f64, l2: f64, angle: f64) -> Matrix2<f64> {
    let r = Rotation2::new(angle).into_inner();
    r * Matrix2::from_diagonal(&Vector2::new(l1, l2)) * r.transpose()
}

/// A log-uniform positive number in [10^lo, 10^hi], or exactly 0 (rank deficiency).
fn eigenvalue(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(0.0),
        6 => (lo..hi).prop_map(|e: f64| 10f64.powf(e)),
    ]
}

fn nasty_relative() -> impl Strategy<Value = (RelativeGaussian, f64)> {
    (
        eigenvalue(-8.0, 6.0),
        eigenvalue(-8.0, 6.0),
        0.0..std::f64::consts::PI,
        (-3.0..6.0f64, -3.0..6.0f64),
        (0.0..std::f64::consts::TAU),
        -6.0..6.0f64,
    )
        .prop_map(|(l1, l2, angle, (log_mx, log_my), mean_angle, log_rho)| {
            let distance = 10f64.powf(log_mx) - 10f64.powf(log_my).min(1e-3);
            let mean = Vector2::new(mean_angle.cos(), mean_angle.sin()) * distance;
            (
                RelativeGaussian {
                    mean,
                    covariance: covariance(l1, l2, angle),
                },
                10f64.powf(log_rho),
            )
        })
}

fn all_methods() -> [Method; 6] {
    [
        Method::Exact,
        Method::Paper { degree: 150 },
        Method::Series { degree: 150 },
        Method::Series { degree: 20 },
        Method::MonteCarlo {
            samples: 200,
            seed: 3,
        },
        Method::MeanDistance,
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn every_method_returns_a_probability_on_nasty_inputs((relative, rho) in nasty_relative()) {
        for method in all_methods() {
            let p = predict_relative(&relative, rho, method).probability;
            prop_assert!((0.0..=1.0).contains(&p), "{method:?}: {p}");
        }
    }

    #[test]
    fn exact_is_non_decreasing_in_range(
        (relative, rho) in nasty_relative(),
        factor in 1.0..3.0f64,
    ) {
        let p1 = exact_probability(&relative, rho);
        let p2 = exact_probability(&relative, rho * factor);
        prop_assert!(p1 <= p2 + 1e-12, "P({rho}) = {p1} > P({}) = {p2}", rho * factor);
    }

    #[test]
    fn exact_is_invariant_to_rotating_translating_and_swapping_nodes(
        (l1, l2, angle) in (1e-3..2.0f64, 1e-3..2.0f64, 0.0..3.2f64),
        (k1, k2, angle2) in (0.0..1.0f64, 1e-3..1.0f64, 0.0..3.2f64),
        (ax, ay, bx, by) in (-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64),
        (turn, tx, ty) in (0.0..std::f64::consts::TAU, -50.0..50.0f64, -50.0..50.0f64),
        rho in 0.1..10.0f64,
    ) {
        let node = |mean: Vector2<f64>, cov: Matrix2<f64>| NodeBelief {
            mean,
            covariance: cov,
            control: Vector2::new(0.3, -0.2),
            motion_noise: Matrix2::from_diagonal(&Vector2::new(0.04, 0.01)),
        };
        let a = node(Vector2::new(ax, ay), covariance(l1, l2, angle));
        let b = node(Vector2::new(bx, by), covariance(k1, k2, angle2));
        let query = LinkQuery { a, b, cross_covariance: None, range: rho };
        let p = predict(&query, Method::Exact).probability;

        let r = Rotation2::new(turn).into_inner();
        let t = Vector2::new(tx, ty);
        let moved = |n: NodeBelief| NodeBelief {
            mean: r * n.mean + t,
            covariance: r * n.covariance * r.transpose(),
            control: r * n.control,
            motion_noise: r * n.motion_noise * r.transpose(),
        };
        let transformed = LinkQuery { a: moved(a), b: moved(b), ..query };
        let swapped = LinkQuery { a: b, b: a, ..query };
        let p_transformed = predict(&transformed, Method::Exact).probability;
        let p_swapped = predict(&swapped, Method::Exact).probability;
        prop_assert!((p - p_transformed).abs() < 1e-10, "{p} vs rotated {p_transformed}");
        prop_assert!((p - p_swapped).abs() < 1e-12, "{p} vs swapped {p_swapped}");
    }
}

proptest! {
    // 10⁶ samples cost ~4 s per case in the debug profile: six cases.
    #![proptest_config(ProptestConfig::with_cases(6))]

    #[test]
    fn exact_agrees_with_million_sample_monte_carlo_within_5_standard_errors(
        (l1, l2, angle) in (-2.0..0.7f64, -2.0..0.7f64, 0.0..3.2f64),
        (distance, direction) in (0.0..6.0f64, 0.0..std::f64::consts::TAU),
        rho in 0.3..8.0f64,
        seed in any::<u64>(),
    ) {
        const SAMPLES: u32 = 1_000_000;
        let relative = RelativeGaussian {
            mean: Vector2::new(direction.cos(), direction.sin()) * distance,
            covariance: covariance(10f64.powf(l1), 10f64.powf(l2), angle),
        };
        let p = exact_probability(&relative, rho);
        let mc = monte_carlo_probability(&relative, rho, SAMPLES, seed);
        let n = f64::from(SAMPLES);
        // Standard error from the exact p, floored at one sample's worth.
        let se = (p * (1.0 - p) / n).sqrt().max(1.0 / n);
        prop_assert!((p - mc).abs() <= 5.0 * se, "exact {p}, Monte Carlo {mc}, se {se}");
    }
}
