//! The series methods (SERIES, PAPER) never report a NaN or ±∞ `raw_series`: a sum without a
//! finite float64 value is a typed `series_error` instead, and the probability stays in
//! [0, 1] (`docs/algorithm1.md`, D7).
//!
//! cargo test -p clamp-domain --test domain link_series_finite -- --nocapture

use clamp_domain::link::{
    LinkPrediction, LinkQuery, Method, NodeBelief, Regulation, SeriesError, exact_probability,
    predict,
};
use nalgebra::{Matrix2, Rotation2, Vector2};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn node(mean: [f64; 2], covariance: Matrix2<f64>, motion_noise: Matrix2<f64>) -> NodeBelief {
    NodeBelief {
        mean: Vector2::from(mean),
        covariance,
        control: Vector2::zeros(),
        motion_noise,
    }
}

/// Σ = R(θ)·diag(λ₁, λ₂)·R(θ)ᵀ.
fn covariance(l1: f64, l2: f64, angle: f64) -> Matrix2<f64> {
    let r = Rotation2::new(angle).into_inner();
    r * Matrix2::from_diagonal(&Vector2::new(l1, l2)) * r.transpose()
}

/// The contract of a series-based prediction: a probability in [0, 1]; `raw_series` finite
/// when present; a series that was summed has exactly one of `raw_series` and
/// `series_error`; a regulation that returned before summing has neither.
fn check_contract(method: Method, p: &LinkPrediction) -> Result<(), String> {
    if !(0.0..=1.0).contains(&p.probability) {
        return Err(format!("{method:?}: probability {}", p.probability));
    }
    if let Some(raw) = p.raw_series
        && !raw.is_finite()
    {
        return Err(format!("{method:?}: raw_series {raw}"));
    }
    let summed = match method {
        Method::Series { .. } => true,
        Method::Paper { .. } => {
            matches!(p.regulation, Some(Regulation::None | Regulation::Saltation))
        }
        _ => false,
    };
    if summed != (p.raw_series.is_some() != p.series_error.is_some())
        || (!summed && p.raw_series.is_some())
    {
        return Err(format!(
            "{method:?}: regulation {:?}, raw_series {:?}, series_error {:?}",
            p.regulation, p.raw_series, p.series_error
        ));
    }
    if p.raw_series.is_some() && p.series_error.is_some() {
        return Err(format!("{method:?}: both raw_series and series_error"));
    }
    Ok(())
}

/// |a − b| = 0.1, ρ = 1, both covariances 1e-300·I: the determinant of Σ = 2e-300·I (4e-600)
/// underflowed, so Σ looked singular and SERIES gave raw NaN, probability 0. Now λ_min is
/// 2e-300 and the truncated sum is summed: every one of its 151 terms is below
/// exp(−2.4e297) (the factor c₀ = e^{−‖μ‖²/(2λ)}/(2λ)), so the sum is 0 in float64, which is
/// what SERIES(150) is. (Its infinite sum is 1; reaching it would take ~1e298 terms: the
/// truncation's failure, as in Fig. 2H, not a float64 one.)
#[test]
fn series_with_a_tiny_isotropic_covariance_is_a_finite_sum() {
    let tiny = Matrix2::identity() * 1e-300;
    let query = LinkQuery {
        a: node([0.0, 0.0], tiny, Matrix2::zeros()),
        b: node([0.1, 0.0], tiny, Matrix2::zeros()),
        cross_covariance: None,
        range: 1.0,
    };
    let method = Method::Series { degree: 150 };
    let p = predict(&query, method);
    check_contract(method, &p).unwrap();
    assert_eq!(p.series_error, None);
    assert_eq!(p.raw_series, Some(0.0));
    assert_eq!(p.probability, 0.0);
    assert_eq!(predict(&query, Method::Exact).probability, 1.0);
}

/// A near-singular motion noise (λ_min/λ_max = 1e-12): ACE's co = 1/λ_min = 1e12 moves ρ to
/// ρ_new ≈ 5e5, and the truncated sum at y = ρ_new² is ~e^3000: beyond float64. It used to
/// come out as raw ±∞; now it is `OutOfRange` with its sign and log-magnitude (here
/// +exp(3225)), and Algorithm 1's probability, which lines 28–30 take from the sign (here
/// clamped to 1), is kept.
#[test]
fn paper_with_a_near_singular_motion_noise_reports_an_out_of_range_sum() {
    let query = LinkQuery {
        a: node([0.0, 0.0], Matrix2::zeros(), covariance(1e-12, 1.0, 0.3)),
        b: NodeBelief::fixed(Vector2::new(5.0, 0.0)),
        cross_covariance: None,
        range: 5.5,
    };
    let method = Method::Paper { degree: 150 };
    let p = predict(&query, method);
    println!("{p:?}");
    check_contract(method, &p).unwrap();
    assert_eq!(p.raw_series, None);
    match p.series_error {
        Some(SeriesError::OutOfRange { ln_abs, .. }) => {
            assert!(ln_abs.is_finite() && ln_abs > 709.0, "{ln_abs}");
        }
        other => panic!("expected OutOfRange, got {other:?}"),
    }
    let message = p.series_error.unwrap().to_string();
    assert!(message.contains("beyond float64 range"), "{message}");
}

/// SERIES on a singular Σ: eq. (7) is undefined, which is now said, not a NaN raw value.
#[test]
fn series_on_a_singular_covariance_is_an_error() {
    let query = LinkQuery {
        a: node(
            [1.0, 0.5],
            Matrix2::new(0.0, 0.0, 0.0, 1.0),
            Matrix2::zeros(),
        ),
        b: NodeBelief::fixed(Vector2::zeros()),
        cross_covariance: None,
        range: 2.0,
    };
    let method = Method::Series { degree: 150 };
    let p = predict(&query, method);
    check_contract(method, &p).unwrap();
    assert_eq!(p.series_error, Some(SeriesError::SingularCovariance));
    assert_eq!(p.raw_series, None);
}

/// A random valid request (finite means, controls, ranges > 0, PSD covariances of any scale,
/// rank 0–2 and nearly singular), as the service's validation admits them.
fn random_query(rng: &mut impl Rng) -> LinkQuery {
    let eigenvalue = |rng: &mut dyn rand::RngCore| -> f64 {
        match rng.random_range(0..10) {
            0 => 0.0,
            1 => 10f64.powf(rng.random_range(-300.0..-100.0)),
            _ => 10f64.powf(rng.random_range(-8.0..4.0)),
        }
    };
    let cov = |rng: &mut ChaCha8Rng| {
        let l2 = eigenvalue(rng);
        let l1 = match rng.random_range(0..4) {
            0 => l2 * 10f64.powf(rng.random_range(-17.0..-6.0)),
            _ => eigenvalue(rng),
        };
        covariance(l1, l2, rng.random_range(0.0..std::f64::consts::PI))
    };
    let mut rng = ChaCha8Rng::seed_from_u64(rng.random());
    let scale = 10f64.powf(rng.random_range(-2.0..4.0));
    let mut mean =
        || Vector2::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale;
    let (ma, mb, ua) = (mean(), mean(), mean() * 0.1);
    let mut rng = ChaCha8Rng::seed_from_u64(ma.x.to_bits() ^ mb.y.to_bits());
    let a = NodeBelief {
        mean: ma,
        covariance: cov(&mut rng),
        control: ua,
        motion_noise: cov(&mut rng),
    };
    let b = NodeBelief {
        mean: mb,
        covariance: cov(&mut rng),
        control: Vector2::zeros(),
        motion_noise: cov(&mut rng),
    };
    let distance = (ma + ua - mb).norm();
    let range = (distance * 10f64.powf(rng.random_range(-0.5..0.5))).max(1e-3);
    LinkQuery {
        a,
        b,
        cross_covariance: None,
        range,
    }
}

/// 20 000 seeded random valid requests through SERIES and PAPER at random degrees: no NaN or
/// ±∞ raw value, every probability in [0, 1]; prints how often each error occurs.
#[test]
fn random_valid_requests_never_report_a_non_finite_raw_series() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut counts = std::collections::BTreeMap::<String, usize>::new();
    let mut failures = Vec::new();
    let n = 20_000;
    for i in 0..n {
        let query = random_query(&mut rng);
        let degree = rng.random_range(1..=300);
        for method in [Method::Series { degree }, Method::Paper { degree }] {
            let p = predict(&query, method);
            if let Err(e) = check_contract(method, &p) {
                failures.push(format!("request {i}: {e}: {query:?}"));
            }
            let name = match method {
                Method::Series { .. } => "series",
                _ => "paper",
            };
            let kind = match p.series_error {
                None => "finite or regulated".to_owned(),
                Some(SeriesError::OutOfRange { .. }) => "out of range".to_owned(),
                Some(e) => format!("{e:?}"),
            };
            *counts.entry(format!("{name}: {kind}")).or_default() += 1;
        }
        let exact = exact_probability(&query.relative(), query.range);
        if !(0.0..=1.0).contains(&exact) {
            failures.push(format!("request {i}: exact {exact}: {query:?}"));
        }
    }
    for (kind, count) in &counts {
        println!("{kind:40} {count:6} of {n}");
    }
    assert!(
        failures.is_empty(),
        "{}",
        failures[..failures.len().min(10)].join("\n")
    );
}

fn eigenvalue_strategy() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(0.0),
        1 => (-300.0..-100.0f64).prop_map(|e| 10f64.powf(e)),
        6 => (-8.0..4.0f64).prop_map(|e| 10f64.powf(e)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// The same contract under proptest's shrinking, on the relative Gaussian's ingredients.
    #[test]
    fn series_methods_keep_the_contract(
        (l2, log_ratio, near_singular, l1_free, angle) in (
            eigenvalue_strategy(), -17.0..-6.0f64, any::<bool>(), eigenvalue_strategy(),
            0.0..std::f64::consts::PI,
        ),
        (noise2, noise_ratio, noise_angle) in (eigenvalue_strategy(), -16.0..0.0f64, 0.0..3.2f64),
        (mx, my, log_scale) in (-1.0..1.0f64, -1.0..1.0f64, -2.0..4.0f64),
        log_range_factor in -0.5..0.5f64,
        degree in 1u32..=300,
    ) {
        let l1 = if near_singular { l2 * 10f64.powf(log_ratio) } else { l1_free };
        let scale = 10f64.powf(log_scale);
        let mean = [mx * scale, my * scale];
        let distance = (mx * mx + my * my).sqrt() * scale;
        let query = LinkQuery {
            a: node(
                mean,
                covariance(l1, l2, angle),
                covariance(noise2 * 10f64.powf(noise_ratio), noise2, noise_angle),
            ),
            b: NodeBelief::fixed(Vector2::zeros()),
            cross_covariance: None,
            range: (distance * 10f64.powf(log_range_factor)).max(1e-3),
        };
        for method in [Method::Series { degree }, Method::Paper { degree }] {
            let p = predict(&query, method);
            prop_assert!(check_contract(method, &p).is_ok(), "{:?}", check_contract(method, &p));
        }
    }
}
