//! Pins each decision taken where Algorithm 1 is loose (`docs/algorithm1.md`, D1–D6).

use clamp_domain::link::{
    Method, Regulation, RelativeGaussian, exact_probability, paper_probability, predict_relative,
    series_probability, three_delta_band_of,
};
use nalgebra::{Matrix2, Vector2};

fn relative(mean: [f64; 2], cov: [f64; 3]) -> RelativeGaussian {
    RelativeGaussian {
        mean: Vector2::new(mean[0], mean[1]),
        covariance: Matrix2::new(cov[0], cov[1], cov[1], cov[2]),
    }
}

/// Brute force: distances from the origin to 100 000 points of the Mahalanobis-3 ellipse
/// boundary, built from a Cholesky factor (independent of the code's eigen-decomposition).
fn brute_force_band(r: &RelativeGaussian) -> (f64, f64) {
    let chol = r.covariance.cholesky().expect("positive definite").l();
    let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
    for i in 0..100_000 {
        let t = f64::from(i) * std::f64::consts::TAU / 100_000.0;
        let d = (r.mean + chol * Vector2::new(t.cos(), t.sin()) * 3.0).norm();
        lo = lo.min(d);
        hi = hi.max(d);
    }
    (lo, hi)
}

#[test]
fn d1_three_delta_band_is_nearest_and_farthest_distance_to_the_3_sigma_ellipse() {
    let r = relative([4.0, 1.0], [0.5, 0.1, 0.3]);
    let (lo, hi) = three_delta_band_of(&r);
    let (blo, bhi) = brute_force_band(&r);
    assert!(
        (lo - blo).abs() < 1e-6 && (hi - bhi).abs() < 1e-6,
        "{lo} {hi} vs {blo} {bhi}"
    );
    let paper = |rho: f64| paper_probability(&r, rho, 150);
    assert_eq!(paper(lo - 1e-6).regulation, Regulation::ThreeDeltaLow);
    assert_eq!(paper(lo - 1e-6).probability, 0.0);
    assert_eq!(paper(hi + 1e-6).regulation, Regulation::ThreeDeltaHigh);
    assert_eq!(paper(hi + 1e-6).probability, 1.0);
    assert_ne!(paper(0.5 * (lo + hi)).regulation, Regulation::ThreeDeltaLow);
}

#[test]
fn d1_origin_inside_the_ellipse_gives_no_lower_cut() {
    let r = relative([0.3, 0.0], [1.0, 0.0, 1.0]);
    let (lo, hi) = three_delta_band_of(&r);
    assert_eq!(lo, 0.0);
    assert!((hi - 3.3).abs() < 1e-9, "{hi}");
}

#[test]
fn d2_ace_expands_sigma_by_one_over_lambda_min_and_moves_rho_by_eq_17() {
    // λ = {0.04, 0.09}: co = 25, ρ_new = (1 − 5)·d + 5ρ.
    let r = relative([3.0, 0.0], [0.04, 0.0, 0.09]);
    let rho = 3.1;
    let outcome = paper_probability(&r, rho, 150);
    assert_eq!(outcome.regulation, Regulation::None);
    let expanded = RelativeGaussian {
        mean: r.mean,
        covariance: r.covariance * 25.0,
    };
    let rho_new = (1.0 - 5.0) * 3.0 + 5.0 * rho;
    let by_hand = series_probability(&expanded, rho_new, 150).raw;
    let raw = outcome.raw_series.expect("series summed");
    assert!(
        (raw - by_hand).abs() <= 1e-12 * by_hand.abs().max(1.0),
        "{raw} vs {by_hand}"
    );
}

#[test]
fn d3_line_24_is_read_as_y_equal_rho_new_squared() {
    // λ_min > 1, so co = 1 and ρ_new = ρ: Algorithm 1 is then eq. (10) at y = ρ², which
    // agrees with the exact value; the literal ρ^{r+1} (y = ρ) would not.
    let r = relative([2.0, 1.0], [1.5, 0.2, 2.0]);
    let rho = 3.0;
    let outcome = paper_probability(&r, rho, 150);
    let exact = exact_probability(&r, rho);
    assert_eq!(outcome.regulation, Regulation::None);
    assert!(
        (outcome.probability - exact).abs() < 1e-9,
        "{outcome:?} vs {exact}"
    );
    let literal = series_probability(&r, rho.sqrt(), 150).raw;
    assert!((literal - exact).abs() > 0.1, "{literal} vs {exact}");
}

#[test]
fn d4_non_positive_rho_new_gives_series_value_zero() {
    // λ_min ≈ 0.26: √co ≈ 1.96, ρ_new = (1 − 1.96)·4.12 + 1.96·2 < 0, inside the 3δ band.
    let r = relative([4.0, 1.0], [0.5, 0.1, 0.3]);
    let outcome = paper_probability(&r, 2.0, 150);
    assert_eq!(outcome.regulation, Regulation::None);
    assert_eq!(outcome.raw_series, Some(0.0));
    assert_eq!(outcome.probability, 0.0);
}

#[test]
fn d5_singular_sigma_inside_the_band_returns_the_degenerate_exact_value() {
    // Rank 1: Δ varies only along y; the line x = 1 crosses the disk of radius 2.
    let r = relative([1.0, 0.5], [0.0, 0.0, 1.0]);
    let outcome = paper_probability(&r, 2.0, 150);
    assert_eq!(outcome.regulation, Regulation::SingularCovariance);
    assert_eq!(outcome.raw_series, None);
    // Closed form: P(|y| ≤ √3) for y ~ N(0.5, 1), from erf values computed independently.
    let expected = 0.5
        * (libm::erf((3f64.sqrt() - 0.5) / 2f64.sqrt())
            - libm::erf((-3f64.sqrt() - 0.5) / 2f64.sqrt()));
    assert!((outcome.probability - expected).abs() < 1e-14);
    // The raw series is undefined there (eq. 7 needs Σ^{−½}).
    assert!(series_probability(&r, 2.0, 150).raw.is_nan());
}

#[test]
fn d6_saltation_sets_one_for_negative_series_past_the_mean_distance() {
    let r = relative([4.0, 3.0], [4.0, 1.2, 2.0]);
    let outcome = paper_probability(&r, 5.5, 10);
    assert_eq!(outcome.regulation, Regulation::Saltation);
    assert!(outcome.raw_series.expect("summed") < 0.0);
    assert_eq!(outcome.probability, 1.0);
    // Below the mean distance a negative series value is clamped to 0 instead.
    let below = paper_probability(&r, 4.9, 10);
    if below.raw_series.is_some_and(|v| v < 0.0) {
        assert_eq!(below.regulation, Regulation::None);
        assert_eq!(below.probability, 0.0);
    }
}

#[test]
fn paper_reports_its_regulation_through_predict() {
    let r = relative([4.0, 3.0], [4.0, 1.2, 2.0]);
    let p = predict_relative(&r, 5.5, Method::Paper { degree: 10 });
    assert_eq!(p.regulation, Some(Regulation::Saltation));
    assert_eq!(p.mean_distance, 5.0);
    let p = predict_relative(&r, 50.0, Method::Paper { degree: 150 });
    assert_eq!(p.regulation, Some(Regulation::ThreeDeltaHigh));
    assert_eq!(p.raw_series, None);
}
