//! Paper fidelity: the Fig. 4 experiment (Table I, Section V.A) and the Fig. 2 failure modes of
//! the raw series that Algorithm 1 repairs. Set-up choices are in `docs/algorithm1.md`.

use clamp_domain::link::{
    LinkQuery, Method, NodeBelief, Regulation, RelativeGaussian, exact_probability, link_seed,
    predict, predict_relative, series_probability,
};
use clamp_domain::table1;
use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Table I positions: anchor A and robots r1, r2, r3.
fn table_one() -> [Vector2<f64>; 4] {
    let robot = |i: usize| Vector2::from(table1::ROBOTS[i].2);
    [
        Vector2::from(table1::ANCHOR.1),
        robot(0),
        robot(1),
        robot(2),
    ]
}

#[test]
fn table_one_positions_reproduce_the_published_distances() {
    let p = table_one();
    let pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
    let published = [3.0, 5.83, 4.47, 3.61, 4.12, 3.16];
    for ((i, j), d) in pairs.into_iter().zip(published) {
        assert!(((p[i] - p[j]).norm() - d).abs() < 0.005, "{i}-{j}");
    }
}

/// Fig. 4: 200 random controls (length < 1 m) for the three robots, Q = diag(0.04, 0.04),
/// robots' prior Σ = 0 (only motion noise, as in the paper's set-up), anchor Σ = 0, ρ = 5,
/// truth from 1000-sample Monte Carlo per link. Returns (max |Paper − MC|, max |Paper − Exact|).
fn figure_four_errors() -> (f64, f64, [usize; 4]) {
    let positions = table_one();
    let noise = Matrix2::from_diagonal(&Vector2::new(0.04, 0.04));
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut vs_monte_carlo, mut vs_exact) = (0.0_f64, 0.0_f64);
    let mut fired = [0_usize; 4];
    for control in 0..200_u64 {
        let mut nodes = [NodeBelief::fixed(positions[0]); 4];
        for (node, &position) in nodes.iter_mut().zip(&positions).skip(1) {
            let heading = rng.random::<f64>() * std::f64::consts::TAU;
            let length = rng.random::<f64>();
            *node = NodeBelief {
                mean: position,
                covariance: Matrix2::zeros(),
                control: Vector2::new(heading.cos(), heading.sin()) * length,
                motion_noise: noise,
            };
        }
        let mut link = 0;
        for i in 0..4 {
            for j in i + 1..4 {
                let query = LinkQuery {
                    a: nodes[i],
                    b: nodes[j],
                    cross_covariance: None,
                    range: 5.0,
                };
                let paper = predict(&query, Method::Paper { degree: 150 });
                let truth = predict(
                    &query,
                    Method::MonteCarlo {
                        samples: 1000,
                        seed: link_seed(control, link),
                    },
                );
                let exact = predict(&query, Method::Exact);
                vs_monte_carlo = vs_monte_carlo.max((paper.probability - truth.probability).abs());
                vs_exact = vs_exact.max((paper.probability - exact.probability).abs());
                fired[match paper.regulation {
                    Some(Regulation::None) => 0,
                    Some(Regulation::ThreeDeltaLow) => 1,
                    Some(Regulation::ThreeDeltaHigh) => 2,
                    _ => 3,
                }] += 1;
                link += 1;
            }
        }
    }
    (vs_monte_carlo, vs_exact, fired)
}

#[test]
fn paper_error_against_monte_carlo_stays_within_seven_percent_on_figure_four() {
    let (vs_monte_carlo, vs_exact, fired) = figure_four_errors();
    println!(
        "Fig. 4: max |Paper − MC| = {vs_monte_carlo:.4}, max |Paper − Exact| = {vs_exact:.4}, \
         regulation none/low/high/other = {fired:?}"
    );
    assert!(vs_monte_carlo <= 0.07, "{vs_monte_carlo}");
    // The series path must actually be exercised, not only the 3δ shortcuts.
    assert!(fired[0] > 100, "{fired:?}");
    // Paper is a few percent off the exact value: the error is the method's, not MC noise.
    assert!(vs_exact > 0.01 && vs_exact < 0.05, "{vs_exact}");
}

/// Fig. 2 set-up (not fully given in the paper): node 1 at (0, 0) with Σ₁, node 2 at (4, 3)
/// with Σ₂ (mean distance 5); Case 2 divides both covariances by ten.
fn figure_two(case: u32) -> RelativeGaussian {
    let sigma1 = Matrix2::new(0.5, 0.2, 0.2, 0.3);
    let sigma2 = Matrix2::new(0.4, -0.1, -0.1, 0.6);
    let scale = if case == 1 { 1.0 } else { 0.1 };
    RelativeGaussian {
        mean: Vector2::new(4.0, 3.0),
        covariance: (sigma1 + sigma2) * scale,
    }
}

fn rho_grid() -> impl Iterator<Item = f64> {
    (1..=40).map(|i| 0.25 * f64::from(i))
}

#[test]
fn series_alone_blows_up_past_the_inflection_point_in_case_one() {
    let relative = figure_two(1);
    // Accurate below the inflection point ...
    for rho in [3.0, 5.0, 6.0] {
        let raw = series_probability(&relative, rho, 150).raw;
        assert!(
            (raw - exact_probability(&relative, rho)).abs() < 1e-6,
            "ρ {rho}: {raw}"
        );
    }
    // ... and far outside [0, 1] beyond it, growing with ρ.
    let raw9 = series_probability(&relative, 9.0, 150).raw;
    let raw10 = series_probability(&relative, 10.0, 150).raw;
    assert!(
        raw9.abs() > 10.0 && raw10.abs() > 1e5 * raw9.abs(),
        "{raw9} {raw10}"
    );
}

#[test]
fn series_alone_fails_on_the_increasing_surface_for_the_ten_times_smaller_case_two() {
    let relative = figure_two(2);
    for degree in [50, 100, 150] {
        // On the increasing surface (ρ around the mean distance 5) the raw series is nowhere
        // near a probability, whatever the degree.
        for rho in [4.5, 5.0, 5.5] {
            let raw = series_probability(&relative, rho, degree).raw;
            assert!(!(-1.0..=2.0).contains(&raw), "deg {degree}, ρ {rho}: {raw}");
        }
    }
}

#[test]
fn paper_repairs_both_figure_two_cases() {
    for case in [1, 2] {
        let relative = figure_two(case);
        let mut worst = 0.0_f64;
        for rho in rho_grid() {
            let paper = predict_relative(&relative, rho, Method::Paper { degree: 150 });
            worst = worst.max((paper.probability - exact_probability(&relative, rho)).abs());
        }
        println!("Fig. 2 case {case}: max |Paper − Exact| = {worst:.4}");
        assert!(worst < 0.03, "case {case}: {worst}");
    }
}
