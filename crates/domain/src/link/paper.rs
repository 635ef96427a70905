//! The paper's Algorithm 1: truncated series with 3δ regulation, ACE and saltation regulation.
//!
//! Every place where the published algorithm is loose is decided in `docs/algorithm1.md`;
//! the comments marked "Decision" below point there.

use super::eigen2::Eigen2;
use super::series::{SeriesError, truncated_sum};
use super::{Regulation, RelativeGaussian, exact_probability};

/// Mahalanobis radius of the "3δ area" (Decision 1: the 3σ confidence ellipse of Δ).
pub const THREE_DELTA_RADIUS: f64 = 3.0;

/// Algorithm 1's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperOutcome {
    /// In [0, 1].
    pub probability: f64,
    /// The regulation that decided the value.
    pub regulation: Regulation,
    /// The series value before clamping, when the series was summed and its value is a
    /// finite f64 (always finite when present).
    pub raw_series: Option<f64>,
    /// When the series was summed but has no finite f64 value (`raw_series` is then `None`):
    /// why. The probability is still Algorithm 1's (lines 28–30 use only the sign, which an
    /// out-of-range sum keeps), but it rests on a sum that float64 cannot represent.
    pub series_error: Option<SeriesError>,
}

/// Algorithm 1 from line 6 on (the motion update has produced `relative`).
pub fn paper_probability(relative: &RelativeGaussian, range: f64, degree: u32) -> PaperOutcome {
    let eig = Eigen2::of(&relative.covariance);
    let (m1, m2) = eig.coordinates(&relative.mean);
    let mean_distance = relative.mean_distance();

    // Lines 6–12: 3δ regulation.
    let (rho_min, rho_max) = three_delta_band(&eig, m1, m2);
    if range < rho_min {
        return regulated(0.0, Regulation::ThreeDeltaLow);
    }
    if range > rho_max {
        return regulated(1.0, Regulation::ThreeDeltaHigh);
    }

    // Decision 5: singular Σ inside the band: co = 1/λ_min = ∞ and b = PᵀΣ^{−½}μ are
    // undefined, so the published algorithm has no value; we return the degenerate
    // Gaussian's exact (closed-form) probability and say so.
    if eig.minor.is_nan() || eig.minor <= 0.0 {
        return regulated(
            exact_probability(relative, range),
            Regulation::SingularCovariance,
        );
    }

    // Lines 13–18: ACE. Decision 2: co = 1/λ_min (line 13), so the expanded Σ has λ_min = 1;
    // ρ_new from the collinear approximation (17).
    let mut co = 1.0 / eig.minor;
    let rho_new = if co < 1.0 {
        co = 1.0;
        range
    } else {
        (1.0 - co.sqrt()) * mean_distance + co.sqrt() * range
    };

    // Line 19–20: Σ ← co·Σ, so λ ← co·λ and b = PᵀΣ^{−½}μ ← b/√co.
    let lambda = [co * eig.minor, co * eig.major];
    let b = [m1 / lambda[0].sqrt(), m2 / lambda[1].sqrt()];

    // Lines 21–26: eq. (10). Decision 3: line 24's ρ_new^{r+1} is read as y^{1+r} with
    // y = ρ_new², the consistent reading of (6) with p = 2 (Pr(Y ≤ ρ²), eq. 9).
    // Decision 4: ρ_new ≤ 0 (range far below the mean distance with a small λ_min) maps to
    // y = 0, where every term of (10) vanishes: F = 0, the CDF of Y ≥ 0 at 0.
    let y = if rho_new > 0.0 {
        rho_new * rho_new
    } else {
        0.0
    };
    let value = truncated_sum(lambda, b, y, degree);
    let raw = value.raw;
    // Decision 7: a sum beyond f64 range (near-singular Σ: ACE's co = 1/λ_min makes y huge)
    // keeps its sign for lines 28–30, but is reported as `series_error`, not as ±∞.
    let (raw_series, series_error) = match value.finite() {
        Ok(raw) => (Some(raw), None),
        Err(error) => (None, Some(error)),
    };

    // Lines 28–30: saltation regulation. Decision 6: otherwise the value is clamped to [0, 1]
    // (the paper leaves F > 1, and F < 0 with ρ ≤ d_mean, unspecified).
    if raw < 0.0 && range > mean_distance {
        return PaperOutcome {
            probability: 1.0,
            regulation: Regulation::Saltation,
            raw_series,
            series_error,
        };
    }
    PaperOutcome {
        probability: super::clamp_probability(raw),
        regulation: Regulation::None,
        raw_series,
        series_error,
    }
}

fn regulated(probability: f64, regulation: Regulation) -> PaperOutcome {
    PaperOutcome {
        probability,
        regulation,
        raw_series: None,
        series_error: None,
    }
}

/// [ρ_min, ρ_max]: the nearest and farthest distance from the origin to the 3σ ellipse
/// {x : (x−μ)ᵀΣ⁻¹(x−μ) ≤ 9} (Decision 1), ρ_min = 0 when the origin is inside.
pub fn three_delta_band_of(relative: &RelativeGaussian) -> (f64, f64) {
    let eig = Eigen2::of(&relative.covariance);
    let (m1, m2) = eig.coordinates(&relative.mean);
    three_delta_band(&eig, m1, m2)
}

/// `m1`, `m2` are μ's coordinates along the minor and major axes.
fn three_delta_band(eig: &Eigen2, m1: f64, m2: f64) -> (f64, f64) {
    let a1 = THREE_DELTA_RADIUS * eig.minor.max(0.0).sqrt();
    let a2 = THREE_DELTA_RADIUS * eig.major.max(0.0).sqrt();
    // Squared distance from the origin to the boundary point at parameter t.
    let dist_sq = |t: f64| {
        let (s, c) = t.sin_cos();
        (m1 + a1 * c).powi(2) + (m2 + a2 * s).powi(2)
    };
    let inside = if a1 > 0.0 {
        (m1 / a1).powi(2) + (m2 / a2).powi(2) <= 1.0
    } else if a2 > 0.0 {
        m1 == 0.0 && m2.abs() <= a2
    } else {
        m1 == 0.0 && m2 == 0.0
    };
    let farthest = extremum(|t| -dist_sq(t)).sqrt();
    let nearest = if inside {
        0.0
    } else {
        extremum(dist_sq).sqrt()
    };
    (nearest, farthest.max(nearest))
}

/// Global minimum of a smooth 2π-periodic `f` (value returned as |min|): 64 samples, then
/// golden-section search in the bracket around the best sample.
fn extremum(f: impl Fn(f64) -> f64) -> f64 {
    const SAMPLES: usize = 64;
    let step = std::f64::consts::TAU / SAMPLES as f64;
    let mut best = 0;
    let mut best_value = f64::INFINITY;
    for i in 0..SAMPLES {
        let v = f(i as f64 * step);
        if v < best_value {
            best_value = v;
            best = i;
        }
    }
    let (mut lo, mut hi) = ((best as f64 - 1.0) * step, (best as f64 + 1.0) * step);
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = hi - golden * (hi - lo);
    let mut x2 = lo + golden * (hi - lo);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..60 {
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - golden * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + golden * (hi - lo);
            f2 = f(x2);
        }
    }
    best_value.min(f1).min(f2).abs()
}
