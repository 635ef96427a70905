//! `Exact` against the independent high-precision reference set
//! `../shared/cases/link_cases.json` (computed outside this repository).

use std::path::PathBuf;

use clamp_domain::link::{RelativeGaussian, exact_probability};
use nalgebra::{Matrix2, Vector2};
use serde::Deserialize;

#[derive(Deserialize)]
struct CaseFile {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    id: u32,
    category: String,
    mu: [f64; 2],
    sigma: [[f64; 2]; 2],
    rho: f64,
    p_exact: f64,
    p_exact_str: String,
    q_exact_str: String,
}

fn cases() -> Vec<Case> {
    // A copy of the project's shared reference file (32-digit values computed independently),
    // kept in the repository so that CI always runs these tests.
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/link_cases.json");
    let text = std::fs::read_to_string(&path).expect("tests/data/link_cases.json is readable");
    serde_json::from_str::<CaseFile>(&text)
        .expect("link_cases.json parses")
        .cases
}

#[test]
fn exact_matches_every_reference_case_to_1e_10() {
    let cases = cases();
    assert!(!cases.is_empty());
    let mut worst = (0.0_f64, 0_u32);
    let mut failures = Vec::new();
    for case in &cases {
        let relative = RelativeGaussian {
            mean: Vector2::new(case.mu[0], case.mu[1]),
            covariance: Matrix2::new(
                case.sigma[0][0],
                case.sigma[0][1],
                case.sigma[1][0],
                case.sigma[1][1],
            ),
        };
        let p = exact_probability(&relative, case.rho);
        // The decimal strings carry 25 digits; near 1 compare the complement, whose string
        // keeps digits that the f64 p_exact rounds away.
        let p_ref: f64 = case.p_exact_str.parse().expect("p_exact_str is a number");
        let q_ref: f64 = case.q_exact_str.parse().expect("q_exact_str is a number");
        assert!(
            (p_ref - case.p_exact).abs() <= 1e-15,
            "case {} strings",
            case.id
        );
        let error = if p_ref > 0.5 {
            ((1.0 - p) - q_ref).abs()
        } else {
            (p - p_ref).abs()
        };
        if error > worst.0 {
            worst = (error, case.id);
        }
        if error.is_nan() || error > 1e-10 {
            failures.push(format!(
                "case {} ({}): p = {p:e}, reference {p_ref:e}, error {error:e}",
                case.id, case.category
            ));
        }
    }
    println!(
        "{} cases, worst absolute error {:e} (case {})",
        cases.len(),
        worst.0,
        worst.1
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
