//! Accurate eigen-decomposition of a symmetric 2×2 covariance.

use nalgebra::{Matrix2, Vector2};

/// Eigen-decomposition of [[a, b], [b, c]] that keeps the small eigenvalue to full relative
/// accuracy: λ_max from the trace (no cancellation for PSD input), λ_min = det/λ_max with the
/// determinant from Kahan's fused difference of products (a backward-stable solver would
/// only give λ_min to ε·λ_max absolute, i.e. 1e-4 relative at condition number 1e12).
/// The axes are only computed when asked for ([`Self::coordinates`]): the tail exit and the
/// tangential fast paths, which settle most links, need the eigenvalues alone (an `atan2`
/// and a `sincos` less per link: 3.6 % of Exact's instructions on the load mix).
pub(super) struct Eigen2 {
    pub minor: f64,
    pub major: f64,
    /// The matrix [[a, b], [b, c]], for the axes.
    a: f64,
    b: f64,
    c: f64,
}

impl Eigen2 {
    pub(super) fn new(a: f64, b: f64, c: f64) -> Self {
        let half_trace = 0.5 * (a + c);
        let radius = (0.5 * (a - c)).hypot(b);
        let major = (half_trace + radius).max(0.0);
        let det = difference_of_products(a, c, b, b);
        // `major` is never NaN (`max(0.0)` maps NaN to 0).
        let minor = if major <= 0.0 {
            0.0
        } else if det_is_safe(det) {
            (det / major).clamp(0.0, major)
        } else {
            minor_at_unit_scale(a, b, c, major)
        };
        Self {
            minor,
            major,
            a,
            b,
            c,
        }
    }
}

/// Whether |det| lies in [2^−960, 2^960) (about 1e-289 to 1e289), from its exponent bits (one
/// comparison): outside it the determinant is recomputed at unit scale (see
/// [`Eigen2::new`]): below, the products of entries may have lost bits to underflow (or it is
/// 0, or NaN's exponent); above, they may have overflowed.
#[inline(always)]
fn det_is_safe(det: f64) -> bool {
    const LOW: u64 = 1023 - 960;
    const HIGH: u64 = 1023 + 960;
    let biased_exponent = (det.to_bits() >> 52) & 0x7ff;
    biased_exponent.wrapping_sub(LOW) < HIGH - LOW
}

/// λ_min = det/λ_max when the determinant (a product of entries) under- or overflowed, or
/// is 0: entries near 1e-300 made an isotropic Σ look singular (λ_min = 0), entries near
/// 1e200 gave NaN. Recomputed on the matrix scaled by a power of two (exact) to unit size.
/// Out of line: rare, and it kept [`Eigen2::new`] from being inlined into its callers (+50
/// instructions per link on the Fig. 4 bench).
#[cold]
#[inline(never)]
fn minor_at_unit_scale(a: f64, b: f64, c: f64, major: f64) -> f64 {
    let scale = unit_power_of_two(a.abs().max(b.abs()).max(c.abs()));
    let det = difference_of_products(a * scale, c * scale, b * scale, b * scale);
    (det / (major * scale) / scale).clamp(0.0, major)
}

/// A power of two 2^k with 2^k·x in [1, 2) for a finite x > 0 (1 for 0, and clamped to the
/// normal range, so that scaling is exact).
fn unit_power_of_two(x: f64) -> f64 {
    if !(x > 0.0 && x.is_finite()) {
        return 1.0;
    }
    let exponent = if x.is_normal() {
        ((x.to_bits() >> 52) & 0x7ff) as i64 - 1023
    } else {
        -1023
    };
    let k = (-exponent).clamp(-1022, 1023);
    f64::from_bits(((k + 1023) as u64) << 52)
}

/// a·b − c·d to within ~1.5 ulp of the result (Kahan's algorithm with FMA).
fn difference_of_products(a: f64, b: f64, c: f64, d: f64) -> f64 {
    let cd = c * d;
    let cd_error = (-c).mul_add(d, cd);
    a.mul_add(b, -cd) + cd_error
}

impl Eigen2 {
    /// Of a covariance matrix (off-diagonal averaged).
    pub(super) fn of(cov: &Matrix2<f64>) -> Self {
        Self::new(cov[(0, 0)], 0.5 * (cov[(0, 1)] + cov[(1, 0)]), cov[(1, 1)])
    }

    /// Coordinates of `v` along the (minor, major) axes: the major axis is at angle
    /// ½·atan2(2b, a − c), (cos, sin), and the minor one is (−sin, cos).
    pub(super) fn coordinates(&self, v: &Vector2<f64>) -> (f64, f64) {
        let (sin, cos) = (0.5 * (2.0 * self.b).atan2(self.a - self.c)).sin_cos();
        (-sin * v.x + cos * v.y, cos * v.x + sin * v.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Entries near the ends of the f64 range: the determinant is taken at unit scale.
    #[test]
    fn eigen_survives_tiny_and_huge_entries() {
        for scale in [1e-300, 1e-160, 1e160, 1e300] {
            let eig = Eigen2::new(2.0 * scale, 0.5 * scale, 1.0 * scale);
            // Eigenvalues of [[2, 0.5], [0.5, 1]]: 1.5 ± √0.5.
            let (minor, major) = (1.5 - 0.5f64.sqrt(), 1.5 + 0.5f64.sqrt());
            assert!(
                (eig.major / scale - major).abs() < 1e-14,
                "{scale}: {}",
                eig.major
            );
            assert!(
                (eig.minor / scale - minor).abs() < 1e-14,
                "{scale}: {}",
                eig.minor
            );
        }
        assert_eq!(Eigen2::new(1e-300, 1e-300, 1e-300).minor, 0.0);
        assert_eq!(Eigen2::new(0.0, 0.0, 0.0).minor, 0.0);
    }

    #[test]
    fn eigen_keeps_relative_accuracy_of_tiny_eigenvalue() {
        // Rotation by 30° of diag(1e-12, 1): entries carry the tiny eigenvalue only in the
        // determinant, which the fused difference of products keeps.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let (l1, l2) = (1e-12, 1.0);
        let a = l1 * s * s + l2 * c * c;
        let b = (l2 - l1) * s * c;
        let d = l1 * c * c + l2 * s * s;
        let eig = Eigen2::new(a, b, d);
        // The stored entries are rounded, so compare with the determinant of the stored
        // matrix in exact arithmetic: a·d − b² to within the entries' rounding (ε·1 each).
        assert!((eig.major - 1.0).abs() < 1e-15);
        assert!((eig.minor - 1e-12).abs() < 1e-15, "{}", eig.minor);
    }
}
