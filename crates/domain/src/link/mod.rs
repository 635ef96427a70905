//! Link connectivity prediction (paper Sections II–III, Algorithm 1).
//!
//! Two nodes with Gaussian position beliefs each make a planned move with Gaussian motion
//! noise; they are connected iff their true distance is at most ρ (eq. 3). With
//! Δ = p₁ − p₂ ~ N₂(μ, Σ), P(connected) = P(‖Δ‖² ≤ ρ²) (eq. 9).
//!
//! Every method returns a probability in [0, 1] and never panics on finite, validated input.

mod eigen2;
mod exact;
mod monte_carlo;
mod normal_tail;
mod paper;
mod series;

use nalgebra::{Matrix2, SymmetricEigen, Vector2};

pub use exact::exact_probability;
pub use monte_carlo::monte_carlo_probability;
pub use paper::{PaperOutcome, THREE_DELTA_RADIUS, paper_probability, three_delta_band_of};
pub use series::{MAX_SERIES_DEGREE, SeriesError, SeriesValue, series_probability};

/// Default series degree for [`Method::Paper`] and [`Method::Series`] (paper Section V.B).
pub const DEFAULT_SERIES_DEGREE: u32 = 150;
/// Default Monte Carlo sample count (paper Section V.A ground truth).
pub const DEFAULT_MONTE_CARLO_SAMPLES: u32 = 1000;

/// One node's belief before its move, and the move (Algorithm 1 inputs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeBelief {
    /// Position mean before the move (m).
    pub mean: Vector2<f64>,
    /// Position covariance before the move; zero for an anchor.
    pub covariance: Matrix2<f64>,
    /// Planned move u (m); zero for an anchor.
    pub control: Vector2<f64>,
    /// Motion-noise covariance Q of the move.
    pub motion_noise: Matrix2<f64>,
}

impl NodeBelief {
    /// A node that does not move and has no uncertainty (an anchor).
    pub fn fixed(position: Vector2<f64>) -> Self {
        Self {
            mean: position,
            covariance: Matrix2::zeros(),
            control: Vector2::zeros(),
            motion_noise: Matrix2::zeros(),
        }
    }

    /// Predicted mean after the move, μ⁺ = μ + u (Algorithm 1, line 1).
    pub fn predicted_mean(&self) -> Vector2<f64> {
        self.mean + self.control
    }

    /// Predicted covariance after the move, Σ⁺ = Σ + Q (Algorithm 1, lines 2–3).
    pub fn predicted_covariance(&self) -> Matrix2<f64> {
        self.covariance + self.motion_noise
    }
}

/// A pair of nodes and a range: the question "connected after the move?".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkQuery {
    /// The first node.
    pub a: NodeBelief,
    /// The second node.
    pub b: NodeBelief,
    /// Cov(p_a, p_b) before the move; `None` means independent (the paper's assumption).
    /// Motion noise is independent across nodes, so the move leaves it unchanged.
    pub cross_covariance: Option<Matrix2<f64>>,
    /// Range ρ > 0.
    pub range: f64,
}

impl LinkQuery {
    /// The distribution of Δ = p_a⁺ − p_b⁺ (Algorithm 1, lines 4–5, with correlation):
    /// mean μ_a⁺ − μ_b⁺, covariance Σ_a⁺ + Σ_b⁺ − Σ_ab − Σ_abᵀ.
    pub fn relative(&self) -> RelativeGaussian {
        let mut covariance = self.a.predicted_covariance() + self.b.predicted_covariance();
        if let Some(cross) = self.cross_covariance {
            covariance -= cross + cross.transpose();
        }
        RelativeGaussian {
            mean: self.a.predicted_mean() - self.b.predicted_mean(),
            covariance: symmetrize(covariance),
        }
    }
}

/// Δ ~ N₂(mean, covariance), the relative position of two nodes after the move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeGaussian {
    /// Mean μ_a⁺ − μ_b⁺ (m).
    pub mean: Vector2<f64>,
    /// Symmetric positive semi-definite.
    pub covariance: Matrix2<f64>,
}

impl RelativeGaussian {
    /// Distance between the predicted means. The sum of squares (`norm()`) overflowed to
    /// +inf once the distance passed ~1.34e154 (and lost tiny distances to underflow): where
    /// it would, the scaled `hypot` computes it; elsewhere the square root of the sum of
    /// squares is kept, so that ordinary answers (and `reproduce`'s files) do not change in
    /// their last bit.
    pub fn mean_distance(&self) -> f64 {
        let squared = self.mean.norm_squared();
        if squared.is_finite() && squared >= f64::MIN_POSITIVE {
            squared.sqrt()
        } else {
            self.mean.x.hypot(self.mean.y)
        }
    }
}

/// How to compute P(connected).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// P(‖Δ‖ ≤ ρ) to ≤ 1e-10 absolute error (see `docs/exact-method.md`).
    #[default]
    Exact,
    /// The paper's Algorithm 1 as published (see `docs/algorithm1.md`).
    Paper {
        /// Series degree `deg` of eq. (10); the paper uses 150.
        degree: u32,
    },
    /// The raw truncated Provost–Mathai sum, eq. (10), clamped to [0, 1]; degree at most
    /// [`MAX_SERIES_DEGREE`] (larger is clamped). A sum without a finite f64 value (singular
    /// Σ, |F| beyond f64 range, or not computable in f64) is reported in
    /// [`LinkPrediction::series_error`] (probability 0 for singular Σ and not computable, the
    /// clamped sign for out of range).
    Series {
        /// Series degree `deg` of eq. (10).
        degree: u32,
    },
    /// Seeded Monte Carlo over the Δ distribution (the paper's ground truth).
    MonteCarlo {
        /// Number of samples of Δ.
        samples: u32,
        /// Seed of the sample stream.
        seed: u64,
    },
    /// 1 if ‖μ_a⁺ − μ_b⁺‖ ≤ ρ else 0: the A-optimality baseline's view of a link.
    MeanDistance,
}

/// Which regulation of Algorithm 1 decided a [`Method::Paper`] value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Regulation {
    /// The (ACE-expanded) series value was used, clamped to [0, 1].
    None,
    /// ρ below the 3δ area: 0 (line 8).
    ThreeDeltaLow,
    /// ρ beyond the 3δ area: 1 (line 11).
    ThreeDeltaHigh,
    /// Negative series value with ρ past the mean distance: 1 (line 29).
    Saltation,
    /// Σ singular inside the 3δ band, where eq. (7) and ACE (co = 1/λ_min) are undefined:
    /// the degenerate Gaussian's exact closed form was returned (`docs/algorithm1.md`, D5).
    SingularCovariance,
}

/// One link's prediction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkPrediction {
    /// P(connected) in [0, 1].
    pub probability: f64,
    /// ‖μ_a⁺ − μ_b⁺‖.
    pub mean_distance: f64,
    /// For [`Method::Paper`]: the regulation that decided the value.
    pub regulation: Option<Regulation>,
    /// For [`Method::Paper`] and [`Method::Series`]: the series value before clamping, always
    /// finite (`None` when a regulation returned before the series was summed, or when
    /// `series_error` says why the sum has no finite f64 value).
    pub raw_series: Option<f64>,
    /// For [`Method::Paper`] and [`Method::Series`]: the series was to be summed but has no
    /// finite float64 value (never a NaN or ±∞ in `raw_series`). The prediction then rests on
    /// a number float64 cannot hold: a caller serving it should refuse the link instead
    /// (the service answers INVALID_ARGUMENT naming the link).
    pub series_error: Option<SeriesError>,
}

/// Predicts one link.
pub fn predict(query: &LinkQuery, method: Method) -> LinkPrediction {
    predict_relative(&query.relative(), query.range, method)
}

/// Predicts one link from the distribution of Δ directly.
pub fn predict_relative(relative: &RelativeGaussian, range: f64, method: Method) -> LinkPrediction {
    let mean_distance = relative.mean_distance();
    let mut prediction = LinkPrediction {
        probability: 0.0,
        mean_distance,
        regulation: None,
        raw_series: None,
        series_error: None,
    };
    prediction.probability = match method {
        Method::Exact => exact_probability(relative, range),
        Method::Paper { degree } => {
            let outcome = paper_probability(relative, range, degree);
            prediction.regulation = Some(outcome.regulation);
            prediction.raw_series = outcome.raw_series;
            prediction.series_error = outcome.series_error;
            outcome.probability
        }
        Method::Series { degree } => {
            let value = series_probability(relative, range, degree);
            match value.finite() {
                Ok(raw) => prediction.raw_series = Some(raw),
                Err(error) => prediction.series_error = Some(error),
            }
            value.clamped()
        }
        Method::MonteCarlo { samples, seed } => {
            monte_carlo_probability(relative, range, samples, seed)
        }
        Method::MeanDistance => {
            if mean_distance <= range {
                1.0
            } else {
                0.0
            }
        }
    };
    // Last line of defence for the [0, 1] contract: a NaN can only come from a bug, and
    // must not leak out as a probability.
    prediction.probability = clamp_probability(prediction.probability);
    prediction
}

/// Predicts many links; `out` is cleared and filled in query order. Per link this allocates
/// nothing, so a caller that reuses `out` runs the batch allocation-free. Monte Carlo link `i`
/// uses the stream seeded by [`link_seed`]`(seed, i)` so results do not depend on batching.
pub fn predict_batch(queries: &[LinkQuery], method: Method, out: &mut Vec<LinkPrediction>) {
    out.clear();
    out.reserve(queries.len());
    out.extend(queries.iter().enumerate().map(|(i, query)| {
        let method = match method {
            Method::MonteCarlo { samples, seed } => Method::MonteCarlo {
                samples,
                seed: link_seed(seed, i as u64),
            },
            other => other,
        };
        predict(query, method)
    }));
}

/// The Monte Carlo seed of link `index` in a batch seeded with `seed` (SplitMix64 mixing,
/// so neighbouring links get unrelated streams).
pub fn link_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed ^ index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Clamps to [0, 1]; NaN becomes 0.
pub fn clamp_probability(p: f64) -> f64 {
    if p.is_nan() { 0.0 } else { p.clamp(0.0, 1.0) }
}

/// (M + Mᵀ)/2: removes rounding asymmetry before an eigen-decomposition.
pub fn symmetrize(m: Matrix2<f64>) -> Matrix2<f64> {
    (m + m.transpose()) * 0.5
}

/// Eigenvalues (ascending) and unit eigenvectors (columns, same order) of a symmetric 2×2.
pub fn eigen_sorted(m: &Matrix2<f64>) -> (Vector2<f64>, Matrix2<f64>) {
    let eig = SymmetricEigen::new(symmetrize(*m));
    let (l, v) = (eig.eigenvalues, eig.eigenvectors);
    if l[0] <= l[1] {
        (l, v)
    } else {
        (
            Vector2::new(l[1], l[0]),
            Matrix2::from_columns(&[v.column(1).into_owned(), v.column(0).into_owned()]),
        )
    }
}

/// Why a 2×2 matrix is not a valid covariance.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CovarianceError {
    /// An entry is NaN or infinite.
    #[error("must be finite")]
    NotFinite,
    /// The off-diagonal entries differ by more than rounding.
    #[error("not symmetric (xy {xy}, yx {yx})")]
    NotSymmetric {
        /// Entry (0, 1).
        xy: f64,
        /// Entry (1, 0).
        yx: f64,
    },
    /// An eigenvalue is below −1e-12·max(1, ‖m‖); the eigenvalues, larger first.
    #[error("not positive semi-definite (eigenvalues {0}, {1})")]
    NotPositiveSemiDefinite(f64, f64),
}

/// Checks that `m` is a finite, symmetric, positive semi-definite 2×2 matrix. Eigenvalues down
/// to −1e-12·max(1, ‖m‖) count as zero: rounding in a caller's own covariance arithmetic.
pub fn check_covariance(m: &Matrix2<f64>) -> Result<(), CovarianceError> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(CovarianceError::NotFinite);
    }
    let scale = m.abs().max().max(1.0);
    if (m[(0, 1)] - m[(1, 0)]).abs() > 1e-12 * scale {
        return Err(CovarianceError::NotSymmetric {
            xy: m[(0, 1)],
            yx: m[(1, 0)],
        });
    }
    let (l, _) = eigen_sorted(m);
    if l[0] < -1e-12 * scale {
        return Err(CovarianceError::NotPositiveSemiDefinite(l[1], l[0]));
    }
    Ok(())
}
