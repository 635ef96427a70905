//! Exact P(‖X‖ ≤ ρ) for X ~ N₂(μ, Σ), Σ positive semi-definite.
//!
//! In the eigenbasis of Σ the coordinates are independent: y₁ ~ N(m₁, λ₁) (the smaller
//! variance) and y₂ ~ N(m₂, λ₂). Then
//!
//!   P = ∫ φ₁(y₁) · P(|y₂| ≤ h(y₁)) dy₁,   h = √(ρ² − y₁²),
//!
//! and the inner probability is a difference of normal CDFs evaluated with `erfc`. The outer
//! integral runs over the *smaller*-variance coordinate, restricted to m₁ ± 9σ₁: the density
//! is then fully resolved by the window however near-singular Σ is, and the inner factor
//! varies on the scale σ₂ ≥ σ₁. Rank 1 and rank 0 have closed forms. Before that general
//! method, a χ² tail exit settles far links, and two checked fast paths over the tangential
//! coordinate try the well-conditioned near-boundary ones (Gauss–Hermite when narrow, the
//! nested trapezoid rule over the disk's angle when wide). See `docs/exact-method.md` for the
//! choice of method and the error analysis.

use super::RelativeGaussian;
use super::eigen2::Eigen2;
use super::normal_tail::{upper_tail, upper_tails};

/// Outer window half-width in σ₁: the mass outside is 2·Q(9) ≈ 2.3e-19.
const WINDOW_SIGMAS: f64 = 9.0;
/// Early-exit radius in σ_max: exp(−7.5²/2) ≈ 6.6e-13 bounds the neglected probability.
const TAIL_SIGMAS: f64 = 7.5;
/// Absolute error budget of the adaptive quadrature (sum of |K15 − G7| estimates).
const QUADRATURE_TOLERANCE: f64 = 1e-13;
/// Interval capacity of the adaptive quadrature (fixed-size, so no allocation).
const MAX_INTERVALS: usize = 192;
const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// P(‖Δ‖ ≤ ρ) to ≤ 1e-10 absolute error (validated on `../shared/cases/link_cases.json`).
///
/// Non-finite input gives NaN (a caller bug made visible; `predict_relative` maps it to 0).
/// ρ < 0 gives 0. Eigenvalues below zero (rounding in a PSD input) count as zero.
pub fn exact_probability(relative: &RelativeGaussian, range: f64) -> f64 {
    let mean = relative.mean;
    let cov = relative.covariance;
    if !range.is_finite() || mean.iter().chain(cov.iter()).any(|v| !v.is_finite()) {
        return f64::NAN;
    }
    if range < 0.0 {
        return 0.0;
    }
    let eig = Eigen2::of(&cov);
    if eig.major <= 0.0 {
        // Rank 0: Δ is the point μ.
        return if mean.x.hypot(mean.y) <= range {
            1.0
        } else {
            0.0
        };
    }
    let s2 = eig.major.sqrt();
    // Rigorous early exits: ‖Δ − μ‖² ≤ λ_max·χ²₂, so P(‖Δ − μ‖ ≥ t) ≤ exp(−t²/(2λ_max)).
    // With t = TAIL_SIGMAS·σ_max that is ≤ 1e-12, far inside the 1e-10 budget; most links of
    // a real team (mean distance several σ away from ρ) end here without any quadrature.
    let distance = mean.x.hypot(mean.y);
    let tail = TAIL_SIGMAS * s2;
    if distance + tail <= range {
        return 1.0;
    }
    if distance - tail >= range {
        return 0.0;
    }
    // The exits above are safe at any magnitude (no squares); what follows squares lengths.
    if let Some(scaled) = unit_scaled(relative, range) {
        // P is invariant under (μ, Σ, ρ) → (kμ, k²Σ, kρ); k a power of two, so exact. The
        // scaled problem's largest length is in [2⁻³⁰, 2²⁴] (the clamp at the extremes of
        // float64), inside the limits: this recursion is one level deep.
        return exact_probability(&scaled.0, scaled.1);
    }
    if eig.minor <= 0.0 {
        // Rank 1: y₁ = m₁ surely, so the probability is that of y₂ on the chord: the closed
        // form Φ(z₂) − Φ(z₁) between the roots of the quadratic ‖μ + y u‖² = ρ², from the
        // cancellation-free geometry of [`Frame`].
        let frame = Frame::new(&eig, &mean, range);
        return frame.chord_probability(0.0, s2);
    }
    // Well-conditioned links near the boundary (the common hard case of a real team) first try
    // the cheap tangential Gauss–Hermite rule; it falls back when its check fails.
    if eig.major <= FAST_PATH_MAX_CONDITION * eig.minor
        && let Some(tangential) = Tangential::new(&mean, &cov, distance)
    {
        // Narrow links whose Hermite check fails (mostly nearly wide ones, 8–12 s_a < ρ, whose
        // chord ends come within reach) take the trapezoid before the adaptive quadrature.
        let hermite = if 8.0 * tangential.s_a < range {
            tangential.hermite(range)
        } else {
            None
        };
        if let Some(p) = hermite.or_else(|| tangential.trapezoid(range)) {
            return p;
        }
    }
    eigenbasis_quadrature(&eig, &Frame::new(&eig, &mean, range))
}

/// Lengths beyond this (or, all of them, below its inverse) are rescaled by
/// [`unit_scaled`]: the slow paths square them (ρ² − ‖μ‖², the determinant), which must
/// neither overflow nor underflow.
const SCALE_LIMIT: f64 = 1e120;

/// The problem scaled by a power of two k, (kμ, k²Σ, kρ), so that its largest length
/// L = max(ρ, |μ_x|, |μ_y|, √max|Σ_ij|) is in [1, 2), when L is beyond [`SCALE_LIMIT`] or
/// below its inverse; `None` otherwise (the common case: a few comparisons). The test and the
/// scaling measure the same L, so a scaled problem is never scaled again: with a cheaper test
/// on the diagonal alone, a tiny ρ with an off-diagonal-only Σ (indefinite, within
/// validation's absolute tolerance) was rescaled to itself forever and overflowed the
/// server's stack (found by the request fuzzer). Parts below 2⁻¹⁰⁷⁴ of the largest after
/// scaling flush to 0: a relative size far below the input's own rounding.
#[inline(always)]
fn unit_scaled(relative: &RelativeGaussian, range: f64) -> Option<(RelativeGaussian, f64)> {
    let (mean, cov) = (relative.mean, relative.covariance);
    // L > limit iff a length > limit or max|Σ_ij| > limit²; L < 1/limit likewise (no square
    // of a length, which could underflow).
    let length = range.max(mean.x.abs()).max(mean.y.abs());
    let entry = cov.amax();
    const LIMIT_SQUARED: f64 = SCALE_LIMIT * SCALE_LIMIT;
    let big = length > SCALE_LIMIT || entry > LIMIT_SQUARED;
    let small =
        length < 1.0 / SCALE_LIMIT && entry < 1.0 / LIMIT_SQUARED && (length > 0.0 || entry > 0.0);
    if big || small {
        Some(scaled_to_unit(relative, range))
    } else {
        None
    }
}

/// The scaling of [`unit_scaled`], out of line (rare).
#[cold]
#[inline(never)]
fn scaled_to_unit(relative: &RelativeGaussian, range: f64) -> (RelativeGaussian, f64) {
    let (mean, cov) = (relative.mean, relative.covariance);
    let largest = range
        .max(mean.x.abs())
        .max(mean.y.abs())
        .max(cov.amax().sqrt());
    // 2^−e with e the binary exponent of the largest length (clamped to the normal range).
    let exponent = libm::ilogb(largest).clamp(-1000, 1000);
    let k = libm::ldexp(1.0, -exponent);
    (
        RelativeGaussian {
            mean: relative.mean * k,
            // k² may be out of range by itself: multiply twice.
            covariance: relative.covariance * k * k,
        },
        range * k,
    )
}

/// The general method: adaptive G7K15 over the minor-axis coordinate (λ₁ > 0), in the offset
/// δ = y₁ − m₁ from the mean (see [`Frame`]: the chord is computed from ρ − m₁ and ρ² − ‖μ‖²
/// directly, so that a near-singular Σ whose major axis runs along the circle keeps its
/// accuracy).
fn eigenbasis_quadrature(eig: &Eigen2, frame: &Frame) -> f64 {
    let s1 = eig.minor.sqrt();
    let s2 = eig.major.sqrt();
    let inv_two_var1 = 0.5 / eig.minor;
    let density_scale = FRAC_1_SQRT_2PI / s1;
    if !(inv_two_var1.is_finite() && density_scale.is_finite())
        || frame.point_mass_error_bound(s1, s2) <= POINT_MASS_TOLERANCE
    {
        // σ₁ so small that y₁ = m₁ is a point mass to within the bound (or λ₁ subnormal,
        // where the density's scale overflows): the rank-1 closed form.
        return frame.chord_probability(0.0, s2);
    }
    let problem = Outer {
        frame: *frame,
        inv_two_var1,
        density_scale,
        s2,
    };
    // δ ∈ [−9σ₁, 9σ₁] ∩ [−ρ − m₁, ρ − m₁] (y₁ ∈ [−ρ, ρ]).
    let lo = (-WINDOW_SIGMAS * s1).max(frame.left());
    let hi = (WINDOW_SIGMAS * s1).min(frame.gap);
    if lo >= hi {
        // The disk lies beyond 9σ₁ of the mean along the minor axis: P < Q(9) ≈ 1.1e-19.
        return 0.0;
    }
    problem.integrate(lo, hi).clamp(0.0, 1.0)
}

/// Largest error bound at which [`eigenbasis_quadrature`] takes y₁ = m₁ as a point mass.
const POINT_MASS_TOLERANCE: f64 = 1e-15;

/// The link in Σ's eigenbasis, reflected so that the mean's coordinates m₁ (minor axis) and
/// m₂ (major axis) are ≥ 0 (the disk is symmetric under both reflections), with the
/// quantities that cancel computed without cancellation.
///
/// Why: when the major axis runs along the circle (a rank-1 or near-rank-1 Σ whose spread is
/// tangential, with m₁ ≈ ρ), the chord y₂ ∈ [−h, h], h² = ρ² − y₁², is short, and P depends on
/// ρ − m₁ on the scale σ₂²/ρ: with ρ = 50, σ₂ = 5e-3 and P ≈ 0.5, ρ − m₁ ≈ 1e-7, so the
/// rounding of m₁ = μ·n (ε‖μ‖ ≈ 1e-14 absolute) is a 1e-7 relative error of ρ − m₁ and a
/// 4e-8 error of P (1e-4 seen where the line only just misses or touches the circle). Here
/// nothing is taken as a difference of rounded coordinates:
/// - c = ρ² − ‖μ‖² in double-double (FMA products, compensated sums) from the inputs
///   themselves: to ~ε|c|;
/// - ρ² − m₁² = c + m₂² (exact identity; m₂ is small exactly when it matters, its rounding
///   enters as 2m₂·δm₂) and ρ − m₁ = (ρ² − m₁²)/(ρ + m₁);
/// - the quadrature runs over the offset δ = y₁ − m₁ (so y₁ = m₁ + δ is never rounded), with
///   ρ − y₁ = (ρ − m₁) − δ and h² − m₂² = c − δ(2m₁ + δ);
/// - the chord's near end h − m₂ = (h² − m₂²)/(h + m₂) when that is the more accurate of the
///   two forms (it removes the ε‖μ‖/σ₂ floor of the radial case too).
#[derive(Clone, Copy)]
struct Frame {
    m1: f64,
    m2: f64,
    range: f64,
    /// ρ² − ‖μ‖².
    c: f64,
    /// ρ − m₁ (negative when the minor-axis coordinate of the mean lies beyond the circle).
    gap: f64,
}

impl Frame {
    fn new(eig: &Eigen2, mean: &nalgebra::Vector2<f64>, range: f64) -> Self {
        let (m1, m2) = eig.coordinates(mean);
        let (m1, m2) = (m1.abs(), m2.abs());
        let c = range_squared_minus_norm_squared(range, mean.x, mean.y);
        let d1 = m2.mul_add(m2, c);
        let sum = range + m1;
        let gap = if sum > 0.0 { d1 / sum } else { 0.0 };
        Self {
            m1,
            m2,
            range,
            c,
            gap,
        }
    }

    /// δ at y₁ = −ρ.
    fn left(&self) -> f64 {
        -(self.range + self.m1)
    }

    /// A rigorous bound on |P − P(|y₂| ≤ h(m₁))| for y₁ ~ N(m₁, σ₁²): the interval
    /// probability is (2φ(0)/σ₂)-Lipschitz in h, and h(y) = √max(0, ρ² − y²) is Hölder-½,
    /// |h(m₁ + δ) − h(m₁)| ≤ √(|δ|(2m₁ + |δ|)), so by Jensen the error is at most
    /// (0.8/σ₂)·√(2m₁·E|δ| + E δ²) = (0.8/σ₂)·√(1.6 m₁σ₁ + σ₁²).
    fn point_mass_error_bound(&self, s1: f64, s2: f64) -> f64 {
        0.8 / s2 * (1.6 * self.m1 * s1 + s1 * s1).sqrt()
    }

    /// P(|y₂| ≤ h) at y₁ = m₁ + δ from the half chord h (≥ 0) and
    /// h² − m₂² = c − δ(2m₁ + δ), y₂ ~ N(m₂, s₂²). `h` comes from the caller's
    /// parametrisation of y₁ (see [`Map`]).
    fn interval(&self, delta: f64, h: f64, s2: f64) -> f64 {
        IntervalTails::combine_plan(self.tails(delta, h, 1.0 / s2))
    }

    /// The tail arguments of [`Self::interval`], given 1/s₂.
    fn tails(&self, delta: f64, h: f64, inv_s2: f64) -> IntervalTails {
        let sum = h + self.m2;
        let near = if sum > 0.0 {
            let h2_minus_m2 = (-delta).mul_add(2.0f64.mul_add(self.m1, delta), self.c);
            // The quotient's rounding is ~ε(|c| + |δ(2m₁ + δ)|)/(h + m₂), the difference's
            // ~ε(h + m₂) (and m₂'s own rounding): take the quotient when it is the smaller.
            if self.c.abs() + (delta * 2.0f64.mul_add(self.m1, delta)).abs() <= sum * sum {
                h2_minus_m2 / sum
            } else {
                h - self.m2
            }
        } else {
            0.0
        };
        // y₂ ∈ [−h, h], mean m₂ ≥ 0: lower bound −(h + m₂)/s₂ ≤ 0, upper (h − m₂)/s₂.
        IntervalTails::from_bounds(-sum * inv_s2, near * inv_s2)
    }

    /// P(|y₂| ≤ h(m₁ + δ)) with the half chord from ρ − y₁ = gap − δ, ρ + y₁ = ρ + m₁ + δ:
    /// the rank-1 closed form at δ = 0.
    fn chord_probability(&self, delta: f64, s2: f64) -> f64 {
        let h_sq = (self.gap - delta) * (self.range + self.m1 + delta);
        if h_sq.is_nan() || h_sq < 0.0 {
            // The line y₁ = m₁ + δ misses the disk (or touches it: a null set).
            return 0.0;
        }
        self.interval(delta, h_sq.sqrt(), s2)
    }
}

/// ρ² − x² − y² with the three squares exact (FMA) and the sums compensated: to about
/// ε·|result| + 4ε²·(ρ² + x² + y²) instead of the naive ε·(ρ² + x² + y²).
fn range_squared_minus_norm_squared(range: f64, x: f64, y: f64) -> f64 {
    let two_product = |a: f64| {
        let p = a * a;
        (p, a.mul_add(a, -p))
    };
    let two_sum = |a: f64, b: f64| {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    };
    let (r2, r2_low) = two_product(range);
    let (x2, x2_low) = two_product(x);
    let (y2, y2_low) = two_product(y);
    let (s1, e1) = two_sum(r2, -x2);
    let (s2, e2) = two_sum(s1, -y2);
    s2 + (((e1 + e2) + r2_low) - (x2_low + y2_low))
}

/// Largest λ_max/λ_min for which the Gauss–Hermite fast path is tried: beyond it the
/// conditional law across the tangent is so narrow that the rule's check would fail anyway.
const FAST_PATH_MAX_CONDITION: f64 = 1e4;
/// The fast path accepts when its two rules agree to this (absolute; the budget is 1e-10).
const FAST_PATH_AGREEMENT: f64 = 1e-12;
/// Orders of the Gauss–Hermite rules of the fast path: 12 against 16 first, and only when those
/// disagree 16 against 24.
const HERMITE_FIRST: usize = 12;
const HERMITE_SECOND: usize = 16;
const HERMITE_THIRD: usize = 24;

/// Fast paths: split Δ into a tangential coordinate a (perpendicular to μ, so E[a] = 0) and
/// the radial b. Then P = E_a[P(|b| ≤ √(ρ² − a²) | a)] with b | a Gaussian (regression on a).
struct Tangential {
    s_a: f64,
    slope: f64,
    s_b: f64,
    distance: f64,
}

impl Tangential {
    /// `None` when the split is degenerate (then the adaptive quadrature decides).
    fn new(
        mean: &nalgebra::Vector2<f64>,
        cov: &nalgebra::Matrix2<f64>,
        distance: f64,
    ) -> Option<Self> {
        let (ux, uy) = if distance > 0.0 {
            (mean.x / distance, mean.y / distance)
        } else {
            (1.0, 0.0)
        };
        // Tangent w = (−u_y, u_x).
        let (sxx, sxy, syy) = (cov[(0, 0)], 0.5 * (cov[(0, 1)] + cov[(1, 0)]), cov[(1, 1)]);
        let var_a = uy * uy * sxx - 2.0 * ux * uy * sxy + ux * ux * syy;
        let var_b = ux * ux * sxx + 2.0 * ux * uy * sxy + uy * uy * syy;
        let cov_ab = -ux * uy * sxx + (ux * ux - uy * uy) * sxy + ux * uy * syy;
        if !(var_a > 0.0 && var_b > 0.0) {
            return None;
        }
        let slope = cov_ab / var_a;
        let var_b_given_a = var_b - cov_ab * slope;
        if var_b_given_a <= var_b * 1e-8 {
            return None;
        }
        Some(Self {
            s_a: var_a.sqrt(),
            slope,
            s_b: var_b_given_a.sqrt(),
            distance,
        })
    }

    /// Narrow links (8 s_a < ρ): the outer expectation over a ~ N(0, s_a²) as a Gauss–Hermite
    /// sum. Near ρ along the radial direction, which is where links are uncertain, the
    /// integrand is smooth across the whole Gaussian (the circle's ends ±ρ lie beyond 8 s_a,
    /// Gaussian mass there < 1.3e-15, so the square-root singularity of the chord at ±ρ does
    /// not reach the integrand where it has weight), so 12–24 nodes reach 1e-13; two rules of
    /// different order must agree to [`FAST_PATH_AGREEMENT`] (see [`HermiteRules::checked`]),
    /// otherwise `None` sends the link on (to the trapezoid, then the adaptive quadrature).
    /// 28 or 52 integrand evaluations instead of ~300.
    fn hermite(&self, range: f64) -> Option<f64> {
        let rules = hermite_rules();
        let integrand = |nodes: &[f64], values: &mut [f64]| {
            let mut intervals = [[0.0; 2]; HERMITE_THIRD];
            for (interval, &t) in intervals.iter_mut().zip(nodes) {
                let a = self.s_a * t;
                let half_chord = ((range - a) * (range + a)).max(0.0).sqrt();
                *interval = [half_chord, self.distance + self.slope * a];
            }
            interval_probabilities(&mut intervals[..nodes.len()], self.s_b, values);
        };
        // Without regression on a (isotropic Σ, or Σ's axes along μ: the paper's teams) the
        // integrand is even in a, bit for bit: the half chord depends on a² through a
        // commutative product and the mean is distance + 0·a.
        rules.checked(integrand, self.slope == 0.0)
    }

    /// Wide links (8 s_a ≥ ρ, where the Gaussian in a reaches the chord's ends), and narrow
    /// ones whose Hermite check failed: integrate over the disk itself with a = ρ sin θ, so
    /// the half chord is ρ cos θ and the square root is gone: P = ∫_{−π/2}^{π/2} φ(ρ sin θ; s_a)
    /// · P(|b| ≤ ρ cos θ | a) · ρ cos θ dθ. The integrand is a smooth function of (sin θ, cos θ),
    /// even in cos θ (half chord times an interval probability that is odd in the half chord),
    /// so it extends to a smooth periodic function on the whole circle and vanishes at ±π/2:
    /// the trapezoid rule converges exponentially (see [`nested_trapezoid`]). Levels are only
    /// compared once the node spacing is at most 2 s_a/ρ, twice the Gaussian's width in θ near
    /// θ = 0: coarser levels can miss the Gaussian between their nodes and agree falsely (seen
    /// on narrow links: 1.5e-11 errors without this). `None` when it has not converged (the
    /// adaptive quadrature decides).
    fn trapezoid(&self, range: f64) -> Option<f64> {
        let density = FRAC_1_SQRT_2PI / self.s_a;
        let inv_two_var = 0.5 / (self.s_a * self.s_a);
        let max_spacing = 2.0 * self.s_a / range;
        // The nodes ±θ share the half chord and the Gaussian weight. Nodes whose weight is
        // negligible are left out of the batch (value 0).
        nested_trapezoid(max_spacing, |nodes: &[(f64, f64)], values: &mut [f64]| {
            let mut intervals = [[0.0; 2]; 2 * TRAPEZOID_BATCH];
            let mut weights = [(0, 0.0); TRAPEZOID_BATCH];
            let mut live = 0;
            for (k, &(sin, cos)) in nodes.iter().enumerate() {
                values[k] = 0.0;
                let a = range * sin;
                let exponent = a * a * inv_two_var;
                if exponent > WEIGHT_EXPONENT_CUTOFF {
                    continue;
                }
                let half_chord = range * cos;
                let shift = self.slope * a;
                weights[live] = (k, density * (-exponent).exp() * half_chord);
                intervals[2 * live] = [half_chord, self.distance + shift];
                intervals[2 * live + 1] = [half_chord, self.distance - shift];
                live += 1;
            }
            let mut p = [0.0; 2 * TRAPEZOID_BATCH];
            interval_probabilities(&mut intervals[..2 * live], self.s_b, &mut p[..2 * live]);
            for (&(k, weight), pair) in weights[..live].iter().zip(p.chunks_exact(2)) {
                values[k] = weight * (pair[0] + pair[1]);
            }
        })
        .map(|p| p.clamp(0.0, 1.0))
    }
}

/// Node pairs per batch of [`nested_trapezoid`]: two intervals each, one
/// [`interval_probabilities`] batch.
const TRAPEZOID_BATCH: usize = INTERVAL_BATCH / 2;
const _: () = assert!(HERMITE_THIRD <= INTERVAL_BATCH);

/// Finest level of [`nested_trapezoid`]: at most this many intervals over [−π/2, π/2].
const TRAPEZOID_MAX_INTERVALS: usize = 512;
/// Coarsest level of [`nested_trapezoid`].
const TRAPEZOID_FIRST_INTERVALS: usize = 8;
/// Points whose Gaussian weight exponent exceeds this (weight e^{−40} ≈ 4.2e-18 of the peak)
/// are skipped without evaluating `erfc`.
const WEIGHT_EXPONENT_CUTOFF: f64 = 40.0;

/// ∫_{−π/2}^{π/2} f(sin θ, cos θ) dθ for an f that vanishes at θ = ±π/2 and extends to a smooth
/// periodic function of θ (f(s, −c) = f(s, c) makes g(π − θ) = g(θ)). For such an f the
/// trapezoid rule h·Σ_{k=1}^{M−1} f(θ_k), θ_k = −π/2 + k h, h = π/M, is the full circle's
/// trapezoid rule halved and converges exponentially in M (Trefethen & Weideman, SIAM Rev.
/// 2014), and doubling M reuses every previous point: starting at M = 8, the levels are doubled
/// until two consecutive ones agree to [`FAST_PATH_AGREEMENT`] (with exponential convergence
/// the finer level is then far more accurate than the difference), the coarser of the two
/// having a spacing h ≤ `max_spacing`; `None` if that has not happened at
/// [`TRAPEZOID_MAX_INTERVALS`]. The nodes ±θ are taken together: `pairs(nodes, values)` sets
/// `values[k]` to f(s, c) + f(−s, c) for each `nodes[k]` = (s, c) = (sin θ, cos θ), s ≥ 0 (they
/// share cos θ, and the caller shares more; 8–11 % faster on the wide links of the load mix),
/// at most [`TRAPEZOID_BATCH`] nodes a call so that the caller can batch its `erfc` calls. The
/// nodes' sines and cosines come from a table.
fn nested_trapezoid(max_spacing: f64, pairs: impl Fn(&[(f64, f64)], &mut [f64])) -> Option<f64> {
    let table = circle_table();
    let half_circle = TRAPEZOID_MAX_INTERVALS / 2;
    // Σ pair(θ_j) over the finest-level node indices j = first, first + step, … < M/2
    // (θ_j < 0, mirrored by M − j), [`TRAPEZOID_BATCH`] pairs a call, summed in index order.
    let level_sum = |first: usize, step: usize| {
        let (mut total, mut j) = (0.0, first);
        while j < half_circle {
            let n = (half_circle - j).div_ceil(step).min(TRAPEZOID_BATCH);
            let mut nodes = [(0.0, 0.0); TRAPEZOID_BATCH];
            for (k, node) in nodes[..n].iter_mut().enumerate() {
                *node = table[TRAPEZOID_MAX_INTERVALS - (j + k * step)];
            }
            let mut values = [0.0; TRAPEZOID_BATCH];
            pairs(&nodes[..n], &mut values[..n]);
            values[..n].iter().for_each(|v| total += v);
            j += n * step;
        }
        total
    };
    let mut intervals = TRAPEZOID_FIRST_INTERVALS;
    let mut stride = TRAPEZOID_MAX_INTERVALS / intervals;
    // The first level: the centre θ = 0 (once) and the pairs k, M − k.
    let mut centre = [0.0];
    pairs(&[(0.0, 1.0)], &mut centre);
    let mut sum = 0.5 * centre[0] + level_sum(stride, stride);
    let mut previous = sum * std::f64::consts::PI / intervals as f64;
    // |T(M/2) − T(M/4)| of the previous doubling, once levels are resolved.
    let mut previous_difference: Option<f64> = None;
    while intervals < TRAPEZOID_MAX_INTERVALS {
        let resolved = std::f64::consts::PI / intervals as f64 <= max_spacing;
        // The new points are the midpoints of the current level, in mirrored pairs.
        let half = stride / 2;
        sum += level_sum(half, stride);
        intervals *= 2;
        stride = half;
        let current = sum * std::f64::consts::PI / intervals as f64;
        let difference = (current - previous).abs();
        if resolved {
            if difference <= FAST_PATH_AGREEMENT {
                return Some(current);
            }
            // Exponential convergence, error(M) ≈ C e^{−αM}: each doubling at least squares
            // the error (relative to C), so with d₁ = |T(M/2) − T(M/4)| ≈ error(M/4) and
            // d₂ = |T(M) − T(M/2)| ≈ error(M/2), error(M) ≲ d₂²/d₁ (an overestimate: the
            // ratio error(M)/error(M/2) is smaller than error(M/2)/error(M/4)). Accepted only
            // once convergence is plain (d₂ < d₁/10) and the estimate is 10× below the
            // agreement tolerance. On the load mix's 5803 trapezoid links: 69 instead of 85
            // intervals on average, worst difference from the adaptive quadrature unchanged.
            if let Some(d1) = previous_difference
                && difference < 0.1 * d1
                && difference * difference <= TRAPEZOID_EXTRAPOLATED_ERROR * d1
            {
                return Some(current);
            }
            previous_difference = Some(difference);
        }
        previous = current;
    }
    None
}

/// Largest error estimate d₂²/d₁ at which [`nested_trapezoid`] accepts a level before two
/// consecutive ones agree to [`FAST_PATH_AGREEMENT`].
const TRAPEZOID_EXTRAPOLATED_ERROR: f64 = 1e-13;

/// (sin θ_j, cos θ_j) at θ_j = −π/2 + jπ/[`TRAPEZOID_MAX_INTERVALS`], j = 0…M (computed once).
fn circle_table() -> &'static [(f64, f64); TRAPEZOID_MAX_INTERVALS + 1] {
    static TABLE: std::sync::OnceLock<[(f64, f64); TRAPEZOID_MAX_INTERVALS + 1]> =
        std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut table = [(0.0, 0.0); TRAPEZOID_MAX_INTERVALS + 1];
        for (j, entry) in table.iter_mut().enumerate() {
            // θ_j + π/2 = jπ/M: sin θ_j = −cos(jπ/M), cos θ_j = sin(jπ/M).
            let (s, c) =
                (std::f64::consts::PI * j as f64 / TRAPEZOID_MAX_INTERVALS as f64).sin_cos();
            *entry = (-c, s);
        }
        // Exact ends (cos ±π/2 = 0) and centre (θ = 0).
        table[0] = (-1.0, 0.0);
        table[TRAPEZOID_MAX_INTERVALS] = (1.0, 0.0);
        table[TRAPEZOID_MAX_INTERVALS / 2] = (0.0, 1.0);
        table
    })
}

/// An N-point quadrature rule Σ w_k f(x_k).
struct QuadratureRule<const N: usize> {
    nodes: [f64; N],
    weights: [f64; N],
}

impl<const N: usize> QuadratureRule<N> {
    /// Gauss–Hermite for E[f(Z)], Z ~ N(0, 1) (nodes ascending, weights summing to 1). Nodes
    /// by Newton's method on the orthonormal Hermite recurrence, from the classical
    /// asymptotic starting guesses (Numerical Recipes' `gauher`), then mapped from the weight
    /// e^{−x²} to the standard normal (t = √2·x, weights / √π). Allocation-free: it runs once,
    /// lazily, inside `predict_batch` (see [`hermite_rules`]).
    fn hermite() -> Self {
        const PI_M4: f64 = 0.751_125_544_464_942_5; // π^(−1/4)
        let n = N;
        let mut x = [0.0_f64; N];
        let mut w = [0.0_f64; N];
        let mut z = 0.0_f64;
        for i in 0..n.div_ceil(2) {
            z = match i {
                0 => {
                    let m = (2 * n + 1) as f64;
                    m.sqrt() - 1.855_75 * m.powf(-1.0 / 6.0)
                }
                1 => z - 1.14 * (n as f64).powf(0.426) / z,
                2 => 1.86 * z - 0.86 * x[0],
                3 => 1.91 * z - 0.91 * x[1],
                _ => 2.0 * z - x[i - 2],
            };
            let mut derivative = 1.0;
            for _ in 0..100 {
                let (mut p1, mut p2) = (PI_M4, 0.0);
                for j in 1..=n {
                    let p3 = p2;
                    p2 = p1;
                    let jf = j as f64;
                    p1 = z * (2.0 / jf).sqrt() * p2 - ((jf - 1.0) / jf).sqrt() * p3;
                }
                derivative = (2.0 * n as f64).sqrt() * p2;
                let step = p1 / derivative;
                z -= step;
                if step.abs() <= 1e-15 * z.abs().max(1.0) {
                    break;
                }
            }
            x[i] = z;
            x[n - 1 - i] = -z;
            w[i] = 2.0 / (derivative * derivative);
            w[n - 1 - i] = w[i];
        }
        let total: f64 = w.iter().sum();
        let mut rule = Self {
            nodes: [0.0; N],
            weights: [0.0; N],
        };
        // Newton ran from the largest node down: store ascending.
        for k in 0..n {
            rule.nodes[k] = std::f64::consts::SQRT_2 * x[n - 1 - k];
            rule.weights[k] = w[n - 1 - k] / total;
        }
        rule
    }

    /// Σ w_k f(x_k), with f given as `f(nodes, values)` (all nodes in one call, so that it
    /// can batch its `erfc` calls). For an even f (`even`: f(−x) = f(x)) only the
    /// non-negative half of the nodes, with doubled weights (the middle node's excepted):
    /// the nodes and weights are exactly symmetric (see [`Self::hermite`]), so that is the
    /// same sum with half the evaluations.
    fn integrate(&self, f: impl Fn(&[f64], &mut [f64]), even: bool) -> f64 {
        let first = if even { N / 2 } else { 0 };
        let mut values = [0.0; N];
        f(&self.nodes[first..], &mut values[first..]);
        (first..N)
            .map(|k| {
                let w = if even && 2 * k + 1 != N {
                    2.0 * self.weights[k]
                } else {
                    self.weights[k]
                };
                w * values[k]
            })
            .sum()
    }
}

/// Three Gauss–Hermite rules of increasing order: the agreement of two is the fast path's error
/// check.
struct HermiteRules {
    first: QuadratureRule<HERMITE_FIRST>,
    second: QuadratureRule<HERMITE_SECOND>,
    third: QuadratureRule<HERMITE_THIRD>,
}

impl HermiteRules {
    /// The 16-node value when the 12- and 16-node rules agree to [`FAST_PATH_AGREEMENT`], else
    /// the 24-node value when it agrees with the 16-node one, else `None`. On the load
    /// generator's mix the first pair settles 71 % of the narrow links, and the cascade
    /// accepts the same links as the 16/24 pair alone did (2287 of 2567), as accurately (worst
    /// 3.5e-13 from the adaptive quadrature either way), with 35 instead of 40 evaluations on
    /// average. (14/20 or 16/20 first would accept more but came within 9.4e-13 and 1.2e-12 of
    /// the reference: orders that close make a weak check.)
    /// `even`: f(−x) = f(x) exactly, so each rule needs only its non-negative nodes.
    fn checked(&self, f: impl Fn(&[f64], &mut [f64]), even: bool) -> Option<f64> {
        let first = self.first.integrate(&f, even);
        let second = self.second.integrate(&f, even);
        if (first - second).abs() <= FAST_PATH_AGREEMENT {
            return Some(second.clamp(0.0, 1.0));
        }
        let third = self.third.integrate(&f, even);
        ((second - third).abs() <= FAST_PATH_AGREEMENT).then(|| third.clamp(0.0, 1.0))
    }
}

fn hermite_rules() -> &'static HermiteRules {
    static RULES: std::sync::OnceLock<HermiteRules> = std::sync::OnceLock::new();
    RULES.get_or_init(|| HermiteRules {
        first: QuadratureRule::hermite(),
        second: QuadratureRule::hermite(),
        third: QuadratureRule::hermite(),
    })
}

/// Beyond this many σ a tail, Q(9) ≈ 1.13e-19, is left out of an interval's probability: a
/// 1e-19 absolute error against the 1e-10 budget, and one `erfc` less on most scalar
/// evaluations (near the circle the interval's far end lies ~2ρ/σ away; on the trapezoid's
/// outer nodes, where the half chord is short, often the near end too). In a batch the tail
/// is evaluated at +∞ instead, where erfc is exactly 0: the same value.
const TAIL_CUTOFF_SIGMAS: f64 = 9.0;

/// How P(−h ≤ Y ≤ h), Y ~ N(m, s²), s > 0, is taken from two upper tails without
/// cancellation. With a = (−h − m)/s ≤ b = (h − m)/s, t₁ = min(|a|, |b|) and t₂ = max(|a|, |b|):
/// Q(t₁) − Q(t₂) when the interval lies on one side of the mean (0 ≤ a or b ≤ 0), else
/// 1 − Q(t₁) − Q(t₂) (`straddles`). A tail beyond [`TAIL_CUTOFF_SIGMAS`] has t = +∞. Written
/// without branches (min, max, selects), so that a batch's loop has none to mispredict.
#[derive(Clone, Copy)]
struct IntervalTails {
    t1: f64,
    t2: f64,
    straddles: bool,
}

impl IntervalTails {
    /// For the interval of half-width h around 0 and Y ~ N(m, s²), given as 1/s.
    fn new(h: f64, m: f64, inv_s: f64) -> Self {
        Self::from_bounds((-h - m) * inv_s, (h - m) * inv_s)
    }

    /// For the standardised interval [a, b], a ≤ b.
    fn from_bounds(a: f64, b: f64) -> Self {
        let cut = |t: f64| {
            if t > TAIL_CUTOFF_SIGMAS {
                f64::INFINITY
            } else {
                t
            }
        };
        let (a_abs, b_abs) = (a.abs(), b.abs());
        Self {
            t1: cut(a_abs.min(b_abs)),
            t2: cut(a_abs.max(b_abs)),
            straddles: a < 0.0 && b > 0.0,
        }
    }

    /// The probability from the two tails Q(t₁), Q(t₂).
    fn combine(straddles: bool, q1: f64, q2: f64) -> f64 {
        if straddles { 1.0 - q1 - q2 } else { q1 - q2 }
    }

    /// The probability, evaluating the tails one at a time.
    fn combine_plan(self) -> f64 {
        Self::combine(self.straddles, tail(self.t1), tail(self.t2))
    }
}

/// Q(t), 0 at t = +∞ without calling `erfc`.
fn tail(t: f64) -> f64 {
    if t == f64::INFINITY {
        0.0
    } else {
        upper_tail(t)
    }
}

/// P(−h ≤ Y ≤ h) for Y ~ N(m, s²), s ≥ 0, without cancellation (see [`IntervalTails`]); a
/// tail beyond [`TAIL_CUTOFF_SIGMAS`] counts as 0 (absolute error < 2.3e-19). The scalar
/// form of [`interval_probabilities`] (the eigenbasis quadrature has its own,
/// [`Frame::interval`]); the unit tests use it.
#[cfg(test)]
fn interval_probability(h: f64, m: f64, s: f64) -> f64 {
    if s == 0.0 {
        return if m.abs() <= h { 1.0 } else { 0.0 };
    }
    IntervalTails::new(h, m, 1.0 / s).combine_plan()
}

/// Most intervals [`interval_probabilities`] takes at once (a Hermite rule's nodes, a
/// trapezoid level's node pairs in chunks).
const INTERVAL_BATCH: usize = 32;

/// P(−h ≤ Y ≤ h), Y ~ N(m, s²), of each [h, m] in `intervals` (at most [`INTERVAL_BATCH`]) with
/// the common s > 0, into `out`: the tails of all of them in one [`upper_tails`] batch.
/// `intervals` is the scratch: each [h, m] is overwritten by its two tails, so that no
/// zero-filled tail buffer is needed (a 512-byte memset per call was ~2 % of a paper-team
/// plan's server CPU).
fn interval_probabilities(intervals: &mut [[f64; 2]], s: f64, out: &mut [f64]) {
    debug_assert!(s > 0.0 && intervals.len() <= INTERVAL_BATCH);
    let inv_s = 1.0 / s;
    let mut straddles = [false; INTERVAL_BATCH];
    for (pair, straddle) in intervals.iter_mut().zip(&mut straddles) {
        let plan = IntervalTails::new(pair[0], pair[1], inv_s);
        (*pair, *straddle) = ([plan.t1, plan.t2], plan.straddles);
    }
    upper_tails(intervals.as_flattened_mut());
    for ((p, &straddle), pair) in out.iter_mut().zip(&straddles).zip(intervals.iter()) {
        *p = IntervalTails::combine(straddle, pair[0], pair[1]);
    }
}

/// The outer integral's data: the offset δ = y₁ − m₁ ~ N(0, λ₁), inner y₂ ~ N(m₂, s₂²), in
/// the cancellation-free geometry of [`Frame`].
struct Outer {
    frame: Frame,
    inv_two_var1: f64,
    density_scale: f64,
    s2: f64,
}

/// How a piece of the outer interval is parametrised. Near y₁ = ±ρ, h = √(ρ² − y₁²) has a
/// square-root endpoint singularity; y₁ = ±(ρ − u²) makes the integrand smooth in u.
#[derive(Clone, Copy)]
enum Map {
    /// The variable is δ itself; h² = (ρ − m₁ − δ)(ρ + m₁ + δ).
    Direct,
    /// y₁ = ρ − u², i.e. δ = (ρ − m₁) − u²; h = u√(2ρ − u²).
    NearRight,
    /// y₁ = −ρ + u², i.e. δ = u² − (ρ + m₁); h = u√(2ρ − u²).
    NearLeft,
}

#[derive(Clone, Copy)]
struct Piece {
    a: f64,
    b: f64,
    map: Map,
    value: f64,
    error: f64,
}

impl Outer {
    /// Integrand in δ with the inner half-chord h already known.
    fn integrand(&self, delta: f64, half_chord: f64) -> f64 {
        let density = self.density_scale * (-delta * delta * self.inv_two_var1).exp();
        if density == 0.0 {
            return 0.0;
        }
        density * self.frame.interval(delta, half_chord, self.s2)
    }

    /// Integrand in the piece's own variable t (δ for Direct, u for the endpoint maps).
    fn mapped(&self, map: Map, t: f64) -> f64 {
        let frame = &self.frame;
        let rho = frame.range;
        match map {
            Map::Direct => {
                let h_sq = (frame.gap - t) * (rho + frame.m1 + t);
                self.integrand(t, h_sq.max(0.0).sqrt())
            }
            Map::NearRight | Map::NearLeft => {
                let u2 = t * t;
                let delta = if matches!(map, Map::NearRight) {
                    frame.gap - u2
                } else {
                    u2 + frame.left()
                };
                let h = t * (2.0 * rho - u2).max(0.0).sqrt();
                2.0 * t * self.integrand(delta, h)
            }
        }
    }

    fn piece(&self, a: f64, b: f64, map: Map) -> Piece {
        let (value, error) = gauss_kronrod_15(|t| self.mapped(map, t), a, b);
        Piece {
            a,
            b,
            map,
            value,
            error,
        }
    }

    /// The piece [c, d] of δ in its best parametrisation: an endpoint map when the piece lies
    /// on one side of y₁ = 0 and is closer to y₁ = ±ρ than it is wide.
    fn initial_piece(&self, c: f64, d: f64) -> Piece {
        let frame = &self.frame;
        let zero = -frame.m1;
        if c >= zero && frame.gap - d < d - c {
            // u runs from √(ρ − y₁(d)) to √(ρ − y₁(c)); orientation is preserved up to sign,
            // so integrate in increasing u (dy₁ = −2u du flips the limits back).
            self.piece(
                (frame.gap - d).max(0.0).sqrt(),
                (frame.gap - c).max(0.0).sqrt(),
                Map::NearRight,
            )
        } else if d <= zero && c - frame.left() < d - c {
            self.piece(
                (c - frame.left()).max(0.0).sqrt(),
                (d - frame.left()).max(0.0).sqrt(),
                Map::NearLeft,
            )
        } else {
            self.piece(c, d, Map::Direct)
        }
    }

    /// ∫_lo^hi of the integrand over δ: split at the density peak δ = 0, at y₁ = 0 (sides of
    /// the endpoint maps) and at the kinks y₁ = ±√(ρ² − m₂²) where the inner probability
    /// switches on, then global adaptive G7K15 bisection of the worst piece until the summed
    /// error estimate is within the budget. Everything lives in fixed-size arrays.
    fn integrate(&self, lo: f64, hi: f64) -> f64 {
        let frame = &self.frame;
        let mut cuts = [0.0_f64; 6];
        let mut n_cuts = 0;
        // Kinks: y₁² = ρ² − m₂² = c + m₁², in δ: k − m₁ = c/(k + m₁) and −k − m₁.
        let (kink_right, kink_left) = if frame.m2 < frame.range {
            let k = frame.m1.mul_add(frame.m1, frame.c).max(0.0).sqrt();
            let sum = k + frame.m1;
            (if sum > 0.0 { frame.c / sum } else { 0.0 }, -sum)
        } else {
            (f64::NAN, f64::NAN)
        };
        for cut in [0.0, -frame.m1, kink_right, kink_left] {
            if cut > lo && cut < hi {
                cuts[n_cuts] = cut;
                n_cuts += 1;
            }
        }
        let cuts = &mut cuts[..n_cuts];
        cuts.sort_unstable_by(f64::total_cmp);

        let mut pieces = [Piece {
            a: 0.0,
            b: 0.0,
            map: Map::Direct,
            value: 0.0,
            error: 0.0,
        }; MAX_INTERVALS];
        let mut count = 0;
        let mut start = lo;
        for &end in cuts.iter().chain(std::iter::once(&hi)) {
            if end > start {
                pieces[count] = self.initial_piece(start, end);
                count += 1;
            }
            start = end;
        }
        loop {
            let (mut worst, mut total_error) = (0, 0.0);
            for (i, p) in pieces[..count].iter().enumerate() {
                total_error += p.error;
                if p.error > pieces[worst].error {
                    worst = i;
                }
            }
            if total_error <= QUADRATURE_TOLERANCE || count + 1 > MAX_INTERVALS {
                break;
            }
            let p = pieces[worst];
            let mid = 0.5 * (p.a + p.b);
            if mid <= p.a || mid >= p.b {
                // Cannot split further in f64; accept this piece's estimate.
                pieces[worst].error = 0.0;
                continue;
            }
            pieces[worst] = self.piece(p.a, mid, p.map);
            pieces[count] = self.piece(mid, p.b, p.map);
            count += 1;
        }
        pieces[..count].iter().map(|p| p.value).sum()
    }
}

/// Gauss–Kronrod 15-point nodes (positive half) and weights, with the embedded 7-point Gauss
/// weights (QUADPACK qk15).
const XGK: [f64; 8] = [
    0.991_455_371_120_812_6,
    0.949_107_912_342_758_5,
    0.864_864_423_359_769_1,
    0.741_531_185_599_394_4,
    0.586_087_235_467_691_1,
    0.405_845_151_377_397_2,
    0.207_784_955_007_898_5,
    0.0,
];
const WGK: [f64; 8] = [
    0.022_935_322_010_529_22,
    0.063_092_092_629_978_55,
    0.104_790_010_322_250_2,
    0.140_653_259_715_525_9,
    0.169_004_726_639_267_9,
    0.190_350_578_064_785_4,
    0.204_432_940_075_298_9,
    0.209_482_141_084_727_8,
];
/// Gauss weights of the nodes XGK[1], XGK[3], XGK[5], XGK[7].
const WG: [f64; 4] = [
    0.129_484_966_168_869_7,
    0.279_705_391_489_276_7,
    0.381_830_050_505_118_9,
    0.417_959_183_673_469_4,
];

/// (Kronrod estimate, |Kronrod − Gauss|) of ∫_a^b f.
fn gauss_kronrod_15(f: impl Fn(f64) -> f64, a: f64, b: f64) -> (f64, f64) {
    let centre = 0.5 * (a + b);
    let half = 0.5 * (b - a);
    let fc = f(centre);
    let mut kronrod = WGK[7] * fc;
    let mut gauss = WG[3] * fc;
    for j in 0..7 {
        let dx = half * XGK[j];
        let sum = f(centre - dx) + f(centre + dx);
        kronrod += WGK[j] * sum;
        if j % 2 == 1 {
            gauss += WG[j / 2] * sum;
        }
    }
    (kronrod * half, ((kronrod - gauss) * half).abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};

    /// A tiny ρ with a Σ whose only entries are off the diagonal (±1e-100 eigenvalues;
    /// validation's absolute tolerance accepts such a matrix): the old scale test looked at
    /// the diagonal only and rescaled the problem to itself until the stack overflowed.
    /// Negative eigenvalues count as zero: y ~ N(0, 1e-100) along (1, 1)/√2, so
    /// P(|y| ≤ 1e-200) ≈ 2·1e-200 / (√(2π)·1e-50) ≈ 8e-151.
    #[test]
    fn scaling_terminates_for_off_diagonal_covariances() {
        for (c, range) in [
            (1e-100, 1e-200),
            (1e-250, 1e-130),
            (1e200, 1e130),
            (1e-300, 0.0),
        ] {
            let relative = RelativeGaussian {
                mean: Vector2::zeros(),
                covariance: Matrix2::new(0.0, c, c, 0.0),
            };
            let p = exact_probability(&relative, range);
            let z = range / c.sqrt();
            let expected = (z * (2.0 / std::f64::consts::PI).sqrt()).min(1.0);
            assert!((0.0..=1.0).contains(&p), "{c}, {range}: {p}");
            assert!(
                (p - expected).abs() <= 1e-10 + 1e-6 * expected,
                "{c}, {range}: {p} vs {expected}"
            );
        }
    }

    /// A batch integrand (`f(nodes, values)`) from a pointwise one.
    fn pointwise<T: Copy>(f: impl Fn(T) -> f64) -> impl Fn(&[T], &mut [f64]) {
        move |nodes, values| {
            for (value, &node) in values.iter_mut().zip(nodes) {
                *value = f(node);
            }
        }
    }

    /// An N-point Gauss–Hermite rule is exact for polynomials of degree ≤ 2N − 1: the normal
    /// moments E[Z^{2k}] = (2k − 1)!!.
    #[test]
    fn hermite_rules_integrate_normal_moments_exactly() {
        let rules = hermite_rules();
        let moment = |power: i32| pointwise(move |t: f64| t.powi(power));
        let mut double_factorial = 1.0;
        for k in 0..20 {
            if k > 0 {
                double_factorial *= f64::from(2 * k - 1);
            }
            let power = 2 * k;
            let tolerance = 1e-13 * double_factorial.max(1.0);
            let odd = rules.third.integrate(moment(power + 1), false);
            assert!(odd.abs() <= tolerance, "odd moment {}: {odd}", power + 1);
            let third = rules.third.integrate(moment(power), false);
            assert!(
                (third - double_factorial).abs() <= tolerance,
                "E[Z^{power}] = {third}"
            );
            if power < 2 * HERMITE_SECOND as i32 {
                let second = rules.second.integrate(moment(power), false);
                assert!(
                    (second - double_factorial).abs() <= tolerance,
                    "16-node E[Z^{power}] = {second}"
                );
            }
            if power < 2 * HERMITE_FIRST as i32 {
                let first = rules.first.integrate(moment(power), false);
                assert!(
                    (first - double_factorial).abs() <= tolerance,
                    "12-node E[Z^{power}] = {first}"
                );
            }
        }
    }

    /// A fast path's value against the adaptive quadrature (a different algorithm with its own
    /// error control): within 1e-12, far inside the 1e-10 budget.
    fn assert_agrees_with_adaptive(
        case: u32,
        fast: f64,
        mean: &Vector2<f64>,
        cov: &Matrix2<f64>,
        range: f64,
    ) {
        let eig = Eigen2::of(cov);
        let slow = eigenbasis_quadrature(&eig, &Frame::new(&eig, mean, range));
        assert!(
            (fast - slow).abs() <= 1e-12,
            "case {case}: fast {fast}, adaptive {slow}"
        );
    }

    /// The narrow-link fast paths (Hermite, and the trapezoid that is tried when Hermite's
    /// check fails), where they accept, agree with the adaptive quadrature (a different
    /// algorithm with its own error control) far inside the 1e-10 budget. Cases: means near
    /// the circle in every direction, correlated covariances of several shapes and scales.
    #[test]
    fn tangential_hermite_agrees_with_adaptive_quadrature() {
        let (mut accepted, mut trapezoid_accepted) = (0, 0);
        for i in 0..400 {
            let t = f64::from(i);
            let range = 0.5 + (t * 0.37).rem_euclid(20.0);
            let angle = t * 0.61;
            let scale = range * (0.01 + 0.09 * (t * 0.13).sin().abs());
            let distance = range + scale * 3.0 * (t * 0.29).sin();
            let mean = Vector2::new(distance * angle.cos(), distance * angle.sin());
            let (a, c) = (1.0 + 0.9 * (t * 0.7).sin(), 1.0 + 0.9 * (t * 1.3).cos());
            let b = 0.8 * (a * c).sqrt() * (t * 0.23).sin();
            let cov = Matrix2::new(a, b, b, c) * (scale * scale);
            let Some(tangential) =
                Tangential::new(&mean, &cov, distance).filter(|t| 8.0 * t.s_a < range)
            else {
                continue;
            };
            if let Some(fast) = tangential.trapezoid(range) {
                trapezoid_accepted += 1;
                assert_agrees_with_adaptive(i, fast, &mean, &cov, range);
            }
            let Some(fast) = tangential.hermite(range) else {
                continue;
            };
            accepted += 1;
            assert_agrees_with_adaptive(i, fast, &mean, &cov, range);
        }
        // Coverage guard: the eccentric half of these cases legitimately falls back.
        assert!(accepted >= 200, "fast path accepted only {accepted} of 400");
        // The trapezoid (tried when Hermite fails) gives up on the narrowest links, whose
        // Gaussian in θ needs more than 512 intervals (337 of 400 accepted when written).
        assert!(
            trapezoid_accepted >= 300,
            "trapezoid accepted only {trapezoid_accepted} of 400"
        );
    }

    /// Isotropic links (the paper's teams) have no regression of b on a: Hermite then sums
    /// half the nodes. The half sums match the full ones to rounding, for every rule, and the
    /// accepted values match the adaptive quadrature.
    #[test]
    fn isotropic_links_take_the_even_hermite_rule() {
        let rules = hermite_rules();
        let mut accepted = 0;
        for i in 0..200 {
            let t = f64::from(i);
            let range = 1.0 + (t * 0.37).rem_euclid(9.0);
            let sigma = range * (0.02 + 0.1 * (t * 0.13).sin().abs());
            let distance = range + sigma * 4.0 * (t * 0.29).sin();
            let angle = t * 0.61;
            let mean = Vector2::new(distance * angle.cos(), distance * angle.sin());
            let cov = Matrix2::identity() * (sigma * sigma);
            let tangential = Tangential::new(&mean, &cov, distance).expect("full rank");
            assert_eq!(tangential.slope, 0.0, "case {i}");
            let f = |x: f64| {
                let a = tangential.s_a * x;
                let half_chord = ((range - a) * (range + a)).max(0.0).sqrt();
                interval_probability(half_chord, tangential.distance, tangential.s_b)
            };
            let f = pointwise(f);
            for (full, even) in [
                (
                    rules.first.integrate(&f, false),
                    rules.first.integrate(&f, true),
                ),
                (
                    rules.second.integrate(&f, false),
                    rules.second.integrate(&f, true),
                ),
                (
                    rules.third.integrate(&f, false),
                    rules.third.integrate(&f, true),
                ),
            ] {
                assert!((full - even).abs() <= 1e-15, "case {i}: {full} {even}");
            }
            if let Some(fast) = tangential.hermite(range) {
                accepted += 1;
                assert_agrees_with_adaptive(i, fast, &mean, &cov, range);
            }
        }
        assert!(accepted >= 150, "even rule accepted only {accepted} of 200");
    }

    /// The wide-link fast path, where it accepts, agrees with the adaptive quadrature far
    /// inside the 1e-10 budget: the load generator's mix (ranges 3–10 m, distances 0.3–1.7 ρ,
    /// per-axis σ up to 1 m, correlations up to ±0.8), where 8 s_a ≥ ρ.
    #[test]
    fn tangential_trapezoid_agrees_with_adaptive_quadrature_on_wide_links() {
        let (mut wide, mut accepted) = (0, 0);
        for i in 0..600 {
            let t = f64::from(i);
            let range = 3.0 + (t * 0.37).rem_euclid(7.0);
            let angle = t * 0.61;
            let distance = range * (0.3 + 1.4 * (t * 0.29).sin().abs());
            let mean = Vector2::new(distance * angle.cos(), distance * angle.sin());
            let sx = 0.07 + 0.93 * (t * 0.7).sin().abs();
            let sy = 0.07 + 0.93 * (t * 1.3).cos().abs();
            let b = 0.8 * (t * 0.23).sin() * sx * sy;
            let cov = Matrix2::new(sx * sx, b, b, sy * sy);
            let Some(tangential) = Tangential::new(&mean, &cov, distance) else {
                continue;
            };
            if 8.0 * tangential.s_a < range {
                continue;
            }
            wide += 1;
            let Some(fast) = tangential.trapezoid(range) else {
                continue;
            };
            accepted += 1;
            assert_agrees_with_adaptive(i, fast, &mean, &cov, range);
        }
        assert!(wide >= 150, "only {wide} wide cases");
        // Coverage guard (222 of 222 when written; the Gauss–Legendre pair it replaced took
        // 189): links whose inner transition is too sharp for 512 intervals would fall back.
        assert!(
            20 * accepted >= 19 * wide,
            "wide fast path accepted {accepted} of {wide}"
        );
    }

    /// ∫_{−π/2}^{π/2} cos²θ · e^{c sin θ} dθ = π I₁(c)/c: a smooth periodic integrand that
    /// vanishes at ±π/2, like the wide path's; the nested trapezoid converges and is accurate.
    #[test]
    fn nested_trapezoid_integrates_a_periodic_function() {
        for c in [0.5_f64, 2.0, 5.0, -8.0] {
            // I₁(c) = Σ (c/2)^{2k+1} / (k! (k+1)!).
            let (mut term, mut bessel) = (c / 2.0, 0.0);
            for k in 0..80 {
                bessel += term;
                let k = f64::from(k);
                term *= (c / 2.0) * (c / 2.0) / ((k + 1.0) * (k + 2.0));
            }
            let expected = std::f64::consts::PI * bessel / c;
            let value = nested_trapezoid(
                1.0,
                pointwise(|(sin, cos): (f64, f64)| {
                    cos * cos * ((c * sin).exp() + (-c * sin).exp())
                }),
            )
            .expect("converges");
            assert!(
                (value - expected).abs() <= 1e-13 * expected,
                "c = {c}: {value} vs {expected}"
            );
        }
    }

    #[test]
    fn kronrod_rule_integrates_degree_22_polynomials_exactly() {
        for degree in 0..=22 {
            let (value, _) = gauss_kronrod_15(|x| x.powi(degree), 0.0, 1.0);
            let expected = 1.0 / f64::from(degree + 1);
            assert!((value - expected).abs() < 1e-15, "degree {degree}: {value}");
        }
    }

    #[test]
    fn gauss_rule_integrates_degree_13_polynomials_exactly() {
        for degree in 0..=13 {
            let (kronrod, error) = gauss_kronrod_15(|x| x.powi(degree), -1.0, 1.0);
            assert!(error < 1e-15, "degree {degree}: {kronrod} ± {error}");
        }
    }
}
