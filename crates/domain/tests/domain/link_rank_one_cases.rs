//! `Exact` at rank-1 and near-rank-1 covariances against the high-precision reference set
//! `crates/domain/tests/data/link_rank_one_cases.json`, written by
//! `scripts/rank1_reference_cases.py` (mpmath, 50 digits: the closed form Φ(z₂) − Φ(z₁) for
//! rank 1, two independent quadratures otherwise). Every case within 1e-10 absolute.
//!
//! cargo test -p clamp-domain --test domain link_rank_one_cases -- --nocapture

use std::collections::BTreeMap;
use std::path::PathBuf;

use clamp_domain::link::{RelativeGaussian, exact_probability};
use nalgebra::{Matrix2, Vector2};
use serde::Deserialize;

#[derive(Deserialize)]
struct CaseFile {
    cases: Vec<Case>,
}

/// The inputs are decimal strings that round-trip binary64 exactly, parsed with Rust's
/// correctly rounded `str::parse` (so the test sees the very numbers the reference used).
#[derive(Deserialize)]
struct Case {
    id: u32,
    category: String,
    mu: [String; 2],
    sigma: [[String; 2]; 2],
    rho: String,
    ratio: String,
    p_exact_str: String,
    q_exact_str: String,
}

fn number(s: &str) -> f64 {
    s.parse().unwrap_or_else(|_| panic!("{s:?} is a number"))
}

fn cases() -> Vec<Case> {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/link_rank_one_cases.json");
    let text = std::fs::read_to_string(&path).expect("tests/data/link_rank_one_cases.json");
    serde_json::from_str::<CaseFile>(&text)
        .expect("link_rank_one_cases.json parses")
        .cases
}

#[test]
fn exact_matches_every_rank_one_reference_case_to_1e_10() {
    let cases = cases();
    assert!(cases.len() >= 200, "only {} cases", cases.len());
    let mut worst = (0.0_f64, 0_u32);
    let mut by_category: BTreeMap<String, (usize, f64)> = BTreeMap::new();
    let mut failures = Vec::new();
    for case in &cases {
        let relative = RelativeGaussian {
            mean: Vector2::new(number(&case.mu[0]), number(&case.mu[1])),
            covariance: Matrix2::new(
                number(&case.sigma[0][0]),
                number(&case.sigma[0][1]),
                number(&case.sigma[1][0]),
                number(&case.sigma[1][1]),
            ),
        };
        let rho = number(&case.rho);
        let p = exact_probability(&relative, rho);
        let p_ref = number(&case.p_exact_str);
        let q_ref = number(&case.q_exact_str);
        // Near 1 compare the complement, whose string keeps the digits that p loses.
        let error = if p_ref > 0.5 {
            ((1.0 - p) - q_ref).abs()
        } else {
            (p - p_ref).abs()
        };
        if error > worst.0 || error.is_nan() {
            worst = (error, case.id);
        }
        let entry = by_category.entry(case.category.clone()).or_default();
        entry.0 += 1;
        entry.1 = entry.1.max(error);
        if error.is_nan() || error > 1e-10 {
            failures.push(format!(
                "case {} ({}, λ_min/λ_max {}): p = {p:e}, reference {p_ref:e}, error {error:e}",
                case.id, case.category, case.ratio
            ));
        }
    }
    for (category, (count, max)) in &by_category {
        println!("{category:28} {count:4} cases, worst {max:.2e}");
    }
    println!(
        "{} cases, worst absolute error {:e} (case {}), {} above 1e-10",
        cases.len(),
        worst.0,
        worst.1,
        failures.len()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// P is invariant under (μ, Σ, ρ) → (kμ, k²Σ, kρ). With k = 2^±400 (exact in binary64) every
/// case lands where squaring a length over- or underflows, which Exact must rescale away: the
/// same 1e-10 against the same references.
#[test]
fn exact_matches_the_rank_one_cases_at_extreme_scales() {
    let mut worst = 0.0_f64;
    for exponent in [400, -400] {
        let k = 2f64.powi(exponent);
        for case in &cases() {
            let covariance = Matrix2::new(
                number(&case.sigma[0][0]),
                number(&case.sigma[0][1]),
                number(&case.sigma[1][0]),
                number(&case.sigma[1][1]),
            ) * k
                * k;
            let relative = RelativeGaussian {
                mean: Vector2::new(number(&case.mu[0]), number(&case.mu[1])) * k,
                covariance,
            };
            let p = exact_probability(&relative, number(&case.rho) * k);
            let p_ref = number(&case.p_exact_str);
            let error = if p_ref > 0.5 {
                ((1.0 - p) - number(&case.q_exact_str)).abs()
            } else {
                (p - p_ref).abs()
            };
            assert!(
                error <= 1e-10,
                "case {} at scale 2^{exponent}: p = {p:e}, reference {p_ref:e}",
                case.id
            );
            worst = worst.max(error);
        }
    }
    println!("at scales 2^±400: worst absolute error {worst:e}");
}
