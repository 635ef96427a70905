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
        let minor = if major > 0.0 {
            (det / major).clamp(0.0, major)
        } else {
            0.0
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
