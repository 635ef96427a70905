//! The truncated series, eq. (10), summed in arbitrary precision (`dashu-float`): the
//! reference that separates truncation from float64 cancellation in Fig. 2.
//!
//! The terms are those of the domain's `series_probability` — the same λ, b (from the same
//! float64 eigen-decomposition) and the same recursion (7)–(8) — but every coefficient,
//! power and partial sum is carried with [`PRECISION`] bits, so the alternating sum loses
//! nothing to cancellation. Only the common factor c₀ = exp(−½Σb_j²) Π(2λ_j)^{−½} is taken in
//! float64: a product, which costs one rounding, not a cancellation.

use dashu_float::FBig;

use clamp_domain::link::{RelativeGaussian, eigen_sorted};

/// Bits of mantissa. Fig. 2's largest term is ~1e16 (Case 1, degree 150, ρ = 10) to ~1e150
/// (Case 2) times the sum, so 2048 bits leave > 1500 bits after the worst cancellation; the
/// test `high_precision_sum_does_not_depend_on_the_precision` checks 1024 against 2048.
pub(super) const PRECISION: usize = 2048;

type Big = FBig;

fn big(v: f64, precision: usize) -> Big {
    Big::try_from(v)
        .expect("a finite float64")
        .with_precision(precision)
        .value()
}

/// The series' coefficients for one relative Gaussian, independent of ρ.
pub(super) struct HighPrecisionSeries {
    /// c̃_k = c_k / c₀, k = 0..=degree.
    scaled: Vec<Big>,
    /// ln c₀ (float64).
    ln_c0: f64,
    precision: usize,
}

impl HighPrecisionSeries {
    /// Coefficients up to `degree` for Δ ~ `relative` (Σ positive definite).
    pub(super) fn new(relative: &RelativeGaussian, degree: usize, precision: usize) -> Self {
        let (lambda, axes) = eigen_sorted(&relative.covariance);
        let m = axes.transpose() * relative.mean;
        let b: Vec<f64> = (0..2).map(|j| m[j] / lambda[j].sqrt()).collect();
        let ln_c0 = -0.5 * b.iter().map(|v| v * v).sum::<f64>()
            - 0.5 * (0..2).map(|j| (2.0 * lambda[j]).ln()).sum::<f64>();
        let one = big(1.0, precision);
        let half = big(0.5, precision);
        let inverse: Vec<Big> = (0..2)
            .map(|j| &one / big(2.0 * lambda[j], precision))
            .collect();
        let b_squared: Vec<Big> = b
            .iter()
            .map(|&v| {
                let v = big(v, precision);
                &v * &v
            })
            .collect();
        // d_k = ½ Σ_j (1 − k b_j²)(2λ_j)^{−k}, eq. (8).
        let mut powers = inverse.clone();
        let mut d = vec![Big::ZERO; degree + 1];
        for (k, dk) in d.iter_mut().enumerate().skip(1) {
            let kk = big(k as f64, precision);
            let mut sum = Big::ZERO;
            for j in 0..2 {
                sum += (&one - &kk * &b_squared[j]) * &powers[j];
                powers[j] = &powers[j] * &inverse[j];
            }
            *dk = &half * sum;
        }
        // c̃_k = (1/k) Σ_{r<k} d_{k−r} c̃_r, eq. (7) divided by c₀.
        let mut scaled = vec![one.clone()];
        for k in 1..=degree {
            let mut sum = Big::ZERO;
            for (r, c) in scaled.iter().enumerate() {
                sum += &d[k - r] * c;
            }
            scaled.push(sum / big(k as f64, precision));
        }
        Self {
            scaled,
            ln_c0,
            precision,
        }
    }

    /// Eq. (10) at y = ρ² summed to `degree` (≤ the degree built for).
    pub(super) fn sum(&self, range: f64, degree: usize) -> f64 {
        let y = big(range * range, self.precision);
        // y^{1+k} / Γ(k+2), updated term by term.
        let mut power = y.clone();
        let mut total = Big::ZERO;
        for (k, c) in self.scaled.iter().enumerate().take(degree + 1) {
            if k > 0 {
                power = &power * &y / big((k + 1) as f64, self.precision);
            }
            let term = c * &power;
            if k % 2 == 0 {
                total += term;
            } else {
                total -= term;
            }
        }
        total.to_f64().value() * self.ln_c0.exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clamp_domain::link::{Method, predict_relative};

    use crate::reproduce::fig2::relative;

    fn rhos() -> impl Iterator<Item = f64> {
        (1..=200).map(|i| i as f64 * 0.05)
    }

    /// Fig. 2, Case 1: the same 150 terms summed without cancellation stay within 1e-6 of the
    /// exact probability (itself ≤ 1e-10 off) for every ρ up to 10 m, where the float64 sum
    /// is off by far more: the float64 divergence is rounding, not truncation.
    #[test]
    fn degree_150_in_high_precision_agrees_with_exact_up_to_rho_10() {
        let rel = relative(1.0);
        let series = HighPrecisionSeries::new(&rel, 150, PRECISION);
        let mut worst_float64: f64 = 0.0;
        for rho in rhos() {
            let exact = predict_relative(&rel, rho, Method::Exact).probability;
            let high = series.sum(rho, 150);
            assert!(
                (high - exact).abs() < 1e-6,
                "rho {rho}: high precision {high}, exact {exact}"
            );
            let float64 = predict_relative(&rel, rho, Method::Series { degree: 150 })
                .raw_series
                .unwrap_or(f64::INFINITY);
            worst_float64 = worst_float64.max((float64 - exact).abs());
        }
        assert!(worst_float64 > 0.1, "float64 worst error {worst_float64}");
    }

    /// A low degree diverges in high precision too: there the divergence is truncation.
    #[test]
    fn degree_20_diverges_in_high_precision_too() {
        let rel = relative(1.0);
        let series = HighPrecisionSeries::new(&rel, 20, PRECISION);
        let exact = predict_relative(&rel, 8.0, Method::Exact).probability;
        let float64 = predict_relative(&rel, 8.0, Method::Series { degree: 20 })
            .raw_series
            .unwrap();
        let high = series.sum(8.0, 20);
        assert!((high - exact).abs() > 1.0, "{high} against {exact}");
        assert!((high - float64).abs() < 1e-9 * high.abs().max(1.0));
    }

    #[test]
    fn high_precision_sum_does_not_depend_on_the_precision() {
        for scale in [1.0, 0.1] {
            let rel = relative(scale);
            let a = HighPrecisionSeries::new(&rel, 150, PRECISION);
            let b = HighPrecisionSeries::new(&rel, 150, PRECISION / 2);
            for rho in rhos() {
                let (x, y) = (a.sum(rho, 150), b.sum(rho, 150));
                assert!(
                    (x - y).abs() <= 1e-12 * x.abs().max(1.0),
                    "scale {scale}, rho {rho}: {x} against {y}"
                );
            }
        }
    }
}
