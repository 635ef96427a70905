//! Measurement models: relative position (eq. 22, Jacobian eq. 24) and range (eq. 23,
//! Jacobian eq. 25), for robot–robot and robot–anchor links.

use nalgebra::{DMatrix, Matrix2, Vector2};

/// Which sensor the team carries, with its noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MeasurementModel {
    /// z = p_i − p_j + v, v ~ N(0, noise) (eq. 22).
    RelativePosition {
        /// Noise covariance R (2×2, m²), symmetric positive definite.
        noise: Matrix2<f64>,
    },
    /// z = ‖p_i − p_j‖ + v, v ~ N(0, noise_variance) (eq. 23).
    Range {
        /// Noise variance R (m²), > 0.
        noise_variance: f64,
    },
}

/// Below this predicted distance (relative to max(1, distance scale)) the range Jacobian
/// (eq. 25) is undefined: the link is treated as carrying no information (see
/// `docs/planner.md`). Conservative: it can only overstate the posterior uncertainty.
pub const DEGENERATE_RANGE_DISTANCE: f64 = 1e-9;

/// The linearised measurement of one link: H has `rows` rows, `coeff` (rows × 2, the top
/// `rows` rows used) at robot `a`'s columns and `−coeff` at robot `b`'s columns; `b = None`
/// is an anchor (known position, no state). `rows = 0`: no information.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkJacobian {
    /// The robot whose columns 2a, 2a+1 hold `coeff`.
    pub a: usize,
    /// The robot whose columns hold `−coeff`, or `None` for an anchor.
    pub b: Option<usize>,
    /// Rows of H: 2 (relative position), 1 (range) or 0 (degenerate range link).
    pub rows: usize,
    /// The block of H at robot `a`: I (eq. 24), or the unit direction (μ_a − μ_b)/‖μ_a − μ_b‖
    /// in the first row (eq. 25).
    pub coeff: Matrix2<f64>,
    /// Measurement noise (rows × rows, top-left block used).
    pub noise: Matrix2<f64>,
}

impl MeasurementModel {
    /// Rows of one link's measurement: 2 for relative position (eq. 22), 1 for range (eq. 23).
    pub fn rows(&self) -> usize {
        match self {
            Self::RelativePosition { .. } => 2,
            Self::Range { .. } => 1,
        }
    }

    /// H does not depend on the means (eq. 24), so a link's Jacobian is the same under every
    /// joint action.
    pub fn is_linear(&self) -> bool {
        matches!(self, Self::RelativePosition { .. })
    }

    /// The Jacobian of the link a–b linearised at the means `mean_a`, `mean_b` (eq. 24/25).
    /// For range, coinciding means leave the direction undefined: no information.
    pub fn jacobian(
        &self,
        a: usize,
        b: Option<usize>,
        mean_a: Vector2<f64>,
        mean_b: Vector2<f64>,
    ) -> LinkJacobian {
        match *self {
            Self::RelativePosition { noise } => LinkJacobian {
                a,
                b,
                rows: 2,
                coeff: Matrix2::identity(),
                noise,
            },
            Self::Range { noise_variance } => {
                let delta = mean_a - mean_b;
                let distance = delta.norm();
                if distance.is_nan() || distance <= DEGENERATE_RANGE_DISTANCE {
                    return LinkJacobian {
                        a,
                        b,
                        rows: 0,
                        coeff: Matrix2::zeros(),
                        noise: Matrix2::identity(),
                    };
                }
                // ∂‖p_a − p_b‖/∂p_a = +u (and −u for b). Eq. (25) prints the opposite sign
                // (h⁰_i = −(p_i − p_j)/d): harmless, the filter and the cost use only
                // HᵀR⁻¹H, and the EKF's innovation uses our (correct) sign consistently.
                let u = delta / distance;
                LinkJacobian {
                    a,
                    b,
                    rows: 1,
                    coeff: Matrix2::new(u.x, u.y, 0.0, 0.0),
                    noise: Matrix2::new(noise_variance, 0.0, 0.0, 1.0),
                }
            }
        }
    }

    /// The predicted measurement h(p) at the given positions (eq. 22/23), as `rows` values.
    pub fn predict(&self, p_a: Vector2<f64>, p_b: Vector2<f64>) -> Vector2<f64> {
        match self {
            Self::RelativePosition { .. } => p_a - p_b,
            Self::Range { .. } => Vector2::new((p_a - p_b).norm(), 0.0),
        }
    }
}

impl LinkJacobian {
    /// (H M) for a matrix M with 2n rows: `rows` × M.ncols().
    pub fn times(&self, m: &DMatrix<f64>) -> DMatrix<f64> {
        let cols = m.ncols();
        let mut out = DMatrix::zeros(self.rows, cols);
        for r in 0..self.rows {
            for c in 0..cols {
                let mut v = self.coeff[(r, 0)] * m[(2 * self.a, c)]
                    + self.coeff[(r, 1)] * m[(2 * self.a + 1, c)];
                if let Some(b) = self.b {
                    v -=
                        self.coeff[(r, 0)] * m[(2 * b, c)] + self.coeff[(r, 1)] * m[(2 * b + 1, c)];
                }
                out[(r, c)] = v;
            }
        }
        out
    }

    /// The dense H (rows × dim).
    pub fn dense(&self, dim: usize) -> DMatrix<f64> {
        let mut h = DMatrix::zeros(self.rows, dim);
        for r in 0..self.rows {
            for k in 0..2 {
                h[(r, 2 * self.a + k)] += self.coeff[(r, k)];
                if let Some(b) = self.b {
                    h[(r, 2 * b + k)] -= self.coeff[(r, k)];
                }
            }
        }
        h
    }

    /// The noise block actually used (rows × rows).
    pub fn noise_block(&self) -> DMatrix<f64> {
        DMatrix::from_fn(self.rows, self.rows, |i, j| self.noise[(i, j)])
    }

    /// The link's information Cᵀ R⁻¹ C (2×2), added with sign ± at the (a,a), (b,b), (a,b),
    /// (b,a) blocks of the information matrix. `None` if the noise is not positive definite.
    pub fn information_block(&self) -> Option<Matrix2<f64>> {
        match self.rows {
            0 => Some(Matrix2::zeros()),
            1 => {
                let s = self.noise[(0, 0)];
                if s.is_nan() || s <= 0.0 {
                    return None;
                }
                let c = Vector2::new(self.coeff[(0, 0)], self.coeff[(0, 1)]);
                Some(c * c.transpose() / s)
            }
            _ => {
                let chol = self.noise.cholesky()?;
                let x = chol.solve(&self.coeff);
                Some(self.coeff.transpose() * x)
            }
        }
    }

    /// Adds `sign` × Hᵀ R⁻¹ H to the information matrix `y`. `false` if the noise is not PD.
    pub fn add_information(&self, y: &mut DMatrix<f64>, sign: f64) -> bool {
        let Some(j) = self.information_block() else {
            return false;
        };
        self.add_block(y, j * sign);
        true
    }

    /// Adds `block` (a 2×2 matrix in the link's relative coordinate p_a − p_b) to `y` at the
    /// (a,a), (b,b), −(a,b), −(b,a) blocks: Tᵀ·block·T for the link's selector T.
    pub fn add_block(&self, y: &mut DMatrix<f64>, block: Matrix2<f64>) {
        let a = 2 * self.a;
        let mut add = |r: usize, c: usize, m: Matrix2<f64>| {
            let mut view = y.fixed_view_mut::<2, 2>(r, c);
            view += m;
        };
        add(a, a, block);
        if let Some(b) = self.b {
            let b = 2 * b;
            add(b, b, block);
            add(a, b, -block);
            add(b, a, -block);
        }
    }
}
