//! The truncated Provost–Mathai series, eq. (10) with (7)–(8), p = 2, A = I.
//!
//! F(y) = Σ_{k=0}^{deg} (−1)^k c_k y^{1+k} / Γ(k+2), with
//! c₀ = exp(−½Σb_j²) Π(2λ_j)^{−½}, c_k = (1/k) Σ_{r<k} d_{k−r} c_r,
//! d_k = ½ Σ_j (1 − k b_j²)(2λ_j)^{−k}, b = Pᵀ Σ^{−½} μ.
//!
//! Evaluated without IEEE overflow, so that any divergence is the truncation's:
//! - scaled coefficients c̃_k = c_k s^k / c₀ with s = 2λ_min obey the same recursion with
//!   d̃_k = ½ Σ_j (1 − k b_j²)(λ_min/λ_j)^k, which stays polynomial in k;
//! - c̃_k is still factorial-like in k for a far mean (large b), so it is carried as a
//!   mantissa and a binary exponent (an unlimited-range float);
//! - each term is assembled as a log-magnitude, ln c₀ + ln|c̃_k| + k ln(y/s) + ln y − lnΓ(k+2),
//!   and the alternating sum is taken relative to the largest term.
//!
//! - ln c₀ = −½Σb_j² − ½Σ ln 2λ_j, which can be huge (−1e297 for ‖μ‖ = 0.1 at Σ = 1e-300·I),
//!   is a common factor: the terms are compared and summed relative to each other without it
//!   and it is added to the log-magnitude at the end (it used to swamp the terms' differences,
//!   so that the alternating sum was taken of equal, meaningless magnitudes).
//!
//! What remains is f64 rounding of the alternating sum, ≈ ε · max|term|.
//!
//! A sum that f64 cannot hold is reported as a [`SeriesError`], never as a silent NaN or ±∞:
//! a singular Σ (eq. 7 undefined), a sum beyond f64 range (|F| > f64::MAX; its sign and
//! log-magnitude are kept), or an intermediate beyond f64 range (b_j² = m_j²/λ_j or the
//! recursion's products overflow: no value).

use super::RelativeGaussian;
use super::eigen2::Eigen2;

/// Largest degree summed; larger requests are clamped (the coefficient arrays live on the
/// stack so that a batch allocates nothing).
pub const MAX_SERIES_DEGREE: u32 = 1000;

/// A truncated series value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesValue {
    /// The truncated sum itself; may lie far outside [0, 1] (Fig. 2E–H). Finite exactly when
    /// `error` is `None`; otherwise ±∞ when the sum's magnitude exceeds f64 range (its natural
    /// log is in `ln_abs`), NaN when Σ is singular, where b = PᵀΣ^{−½}μ and c₀ in eq. (7) are
    /// undefined, or when the sum is not computable in f64.
    pub raw: f64,
    /// ln|raw|, finite even when `raw` overflowed (−∞ for 0, NaN when there is no value).
    pub ln_abs: f64,
    /// Why `raw` is not a finite number, if it is not.
    pub error: Option<SeriesError>,
}

impl SeriesValue {
    /// The raw value clamped to [0, 1] (NaN → 0).
    pub fn clamped(&self) -> f64 {
        super::clamp_probability(self.raw)
    }

    /// The raw value if it is a finite number, else why not.
    pub fn finite(&self) -> Result<f64, SeriesError> {
        match self.error {
            None => Ok(self.raw),
            Some(error) => Err(error),
        }
    }

    fn failed(error: SeriesError) -> Self {
        Self {
            raw: f64::NAN,
            ln_abs: f64::NAN,
            error: Some(error),
        }
    }

    fn zero() -> Self {
        Self {
            raw: 0.0,
            ln_abs: f64::NEG_INFINITY,
            error: None,
        }
    }
}

/// Why a truncated series (eq. 10) has no finite float64 value: [`Method::Series`] and
/// [`Method::Paper`] report it in [`LinkPrediction::series_error`] instead of a NaN or ±∞
/// `raw_series`.
///
/// [`Method::Series`]: super::Method::Series
/// [`Method::Paper`]: super::Method::Paper
/// [`LinkPrediction::series_error`]: super::LinkPrediction::series_error
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SeriesError {
    /// Σ is singular: b = PᵀΣ^{−½}μ and c₀ in eq. (7) are undefined (the series does not
    /// exist).
    SingularCovariance,
    /// The truncated sum is finite but its magnitude exceeds f64::MAX: it is
    /// ±exp(`ln_abs`).
    OutOfRange {
        /// ln|F|, > ln(f64::MAX) ≈ 709.78.
        ln_abs: f64,
        /// F < 0.
        negative: bool,
    },
    /// An intermediate of the sum exceeds f64 range (b_j² = m_j²/λ_j, the mean's squared
    /// Mahalanobis coordinate, or the coefficient recursion's products): the sum has no
    /// float64 value.
    NotComputable,
}

impl std::fmt::Display for SeriesError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::SingularCovariance => write!(
                f,
                "the series is undefined for a singular covariance (eq. 7 needs its inverse \
                 square root)"
            ),
            Self::OutOfRange { ln_abs, negative } => write!(
                f,
                "the truncated series is {}exp({ln_abs:.1}), beyond float64 range",
                if *negative { "-" } else { "" }
            ),
            Self::NotComputable => write!(
                f,
                "the series is not computable in float64 for this covariance (the mean's \
                 squared Mahalanobis length or the coefficients exceed float64 range)"
            ),
        }
    }
}

impl std::error::Error for SeriesError {}

/// Eq. (10) summed to `degree` (at most [`MAX_SERIES_DEGREE`]) at y = ρ².
pub fn series_probability(relative: &RelativeGaussian, range: f64, degree: u32) -> SeriesValue {
    let eig = Eigen2::of(&relative.covariance);
    if !range.is_finite() || !relative.mean.iter().all(|v| v.is_finite()) {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    if eig.minor.is_nan() || eig.minor <= 0.0 {
        return SeriesValue::failed(SeriesError::SingularCovariance);
    }
    let (m1, m2) = eig.coordinates(&relative.mean);
    let lambda = [eig.minor, eig.major];
    let b = [m1 / eig.minor.sqrt(), m2 / eig.major.sqrt()];
    truncated_sum(lambda, b, range * range, degree)
}

/// Eq. (10) for eigenvalues `lambda` (λ[0] = λ_min > 0), non-centrality `b`, at `y`.
pub(super) fn truncated_sum(lambda: [f64; 2], b: [f64; 2], y: f64, degree: u32) -> SeriesValue {
    if y.is_nan() {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    if y <= 0.0 {
        // Every term carries y^{1+k}: the sum at y = 0 is exactly 0 (and F is a CDF of Y ≥ 0).
        return SeriesValue::zero();
    }
    if !lambda.iter().all(|l| *l > 0.0) {
        return SeriesValue::failed(SeriesError::SingularCovariance);
    }
    if !lambda.iter().all(|l| l.is_finite()) {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    let degree = degree.min(MAX_SERIES_DEGREE) as usize;
    let lambda_min = lambda[0].min(lambda[1]);
    let ratio = [lambda_min / lambda[0], lambda_min / lambda[1]];
    let b_sq = [b[0] * b[0], b[1] * b[1]];
    if !(b_sq.iter().all(|v| v.is_finite()) && y.is_finite()) {
        return SeriesValue::failed(SeriesError::NotComputable);
    }

    // d̃_k, k = 1..=degree.
    let mut d = [0.0_f64; MAX_SERIES_DEGREE as usize + 1];
    let mut power = [1.0_f64; 2];
    for (k, dk) in d.iter_mut().enumerate().take(degree + 1).skip(1) {
        power[0] *= ratio[0];
        power[1] *= ratio[1];
        let kf = k as f64;
        *dk = 0.5 * ((1.0 - kf * b_sq[0]) * power[0] + (1.0 - kf * b_sq[1]) * power[1]);
    }

    // c̃_k = mantissa_k · 2^exponent_k, c̃₀ = 1.
    let mut mantissa = [0.0_f64; MAX_SERIES_DEGREE as usize + 1];
    let mut exponent = [0_i32; MAX_SERIES_DEGREE as usize + 1];
    mantissa[0] = 1.0;
    let mut max_exponent = 0_i32;
    for k in 1..=degree {
        let mut sum = 0.0;
        for r in 0..k {
            if mantissa[r] != 0.0 {
                sum += d[k - r] * mantissa[r] * pow2(exponent[r] - max_exponent);
            }
        }
        if !sum.is_finite() {
            return SeriesValue::failed(SeriesError::NotComputable);
        }
        let (m, e) = libm::frexp(sum / k as f64);
        mantissa[k] = m;
        exponent[k] = if m == 0.0 { 0 } else { e + max_exponent };
        if m != 0.0 {
            max_exponent = max_exponent.max(exponent[k]);
        }
    }

    // Log-magnitudes of the terms (−1)^k c_k y^{1+k}/Γ(k+2), relative to the common factor
    // c₀ (added back at the end: it can be far larger than the terms' differences).
    let ln_c0 =
        -0.5 * (b_sq[0] + b_sq[1]) - 0.5 * ((2.0 * lambda[0]).ln() + (2.0 * lambda[1]).ln());
    if !ln_c0.is_finite() {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    let ln_y = y.ln();
    let ln_y_over_s = ln_y - (2.0 * lambda_min).ln();
    let mut ln_terms = [f64::NEG_INFINITY; MAX_SERIES_DEGREE as usize + 1];
    let mut ln_gamma = 0.0; // lnΓ(k+2) = ln (k+1)!
    let mut ln_max = f64::NEG_INFINITY;
    for k in 0..=degree {
        ln_gamma += ((k + 1) as f64).ln();
        if mantissa[k] != 0.0 {
            let ln_ck = mantissa[k].abs().ln() + f64::from(exponent[k]) * std::f64::consts::LN_2;
            ln_terms[k] = ln_ck + k as f64 * ln_y_over_s + ln_y - ln_gamma;
            ln_max = ln_max.max(ln_terms[k]);
        }
    }
    if ln_max == f64::NEG_INFINITY {
        return SeriesValue::zero();
    }
    if !ln_max.is_finite() {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    let mut scaled = 0.0;
    for k in 0..=degree {
        if mantissa[k] != 0.0 {
            let sign = if k % 2 == 0 { 1.0 } else { -1.0 } * mantissa[k].signum();
            scaled += sign * (ln_terms[k] - ln_max).exp();
        }
    }
    if scaled == 0.0 {
        return SeriesValue::zero();
    }
    if !scaled.is_finite() {
        return SeriesValue::failed(SeriesError::NotComputable);
    }
    let ln_abs = scaled.abs().ln() + ln_max + ln_c0;
    // exp overflows to +∞ past f64::MAX: then the value is kept as its sign and log-magnitude.
    let raw = scaled.signum() * ln_abs.exp();
    let error = (!raw.is_finite()).then_some(SeriesError::OutOfRange {
        ln_abs,
        negative: scaled < 0.0,
    });
    SeriesValue { raw, ln_abs, error }
}

/// 2^n as f64; 0 below the normal range (such a term is < 2^−1022 of the largest, far
/// below the sum's rounding).
fn pow2(n: i32) -> f64 {
    if n < -1022 {
        0.0
    } else {
        f64::from_bits(((n + 1023) as u64) << 52)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    #[test]
    fn central_isotropic_series_is_the_exponential_cdf() {
        // μ = 0, Σ = σ²I: Y/σ² ~ χ²₂, P(Y ≤ y) = 1 − exp(−y/(2σ²)), an independent closed form.
        let relative = RelativeGaussian {
            mean: Vector2::zeros(),
            covariance: Matrix2::identity() * 0.5,
        };
        for rho in [0.1, 0.5, 1.0, 2.0] {
            let value = series_probability(&relative, rho, 150).raw;
            let expected = 1.0 - (-rho * rho).exp();
            assert!(
                (value - expected).abs() < 1e-12,
                "ρ {rho}: {value} vs {expected}"
            );
        }
    }

    #[test]
    fn pow2_matches_powi() {
        for n in [-1022, -100, -1, 0, 1, 100, 1023] {
            assert_eq!(pow2(n), 2f64.powi(n));
        }
    }
}
