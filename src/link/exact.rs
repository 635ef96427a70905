//! Exact P(‖X‖ ≤ ρ) for X ~ N₂(μ, Σ), Σ positive semi-definite.

use super::RelativeGaussian;

/// P(‖Δ‖ ≤ ρ) to ≤ 1e-10 absolute error.
pub fn exact_probability(relative: &RelativeGaussian, range: f64) -> f64 {
    let _ = (relative, range);
    todo!("exact method: link-prediction issue")
}
