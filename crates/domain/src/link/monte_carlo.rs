//! Monte Carlo estimate of P(‖Δ‖ ≤ ρ): the paper's ground truth (Section V.A, 1000 samples).

use nalgebra::Vector2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::{RelativeGaussian, eigen_sorted};

/// Fraction of `samples` draws of Δ that fall within ρ; seeded ChaCha8, so reproducible on
/// every platform. Δ = μ + V·diag(√λ)·z, with λ clamped at 0 so that rank-deficient Σ works.
pub fn monte_carlo_probability(
    relative: &RelativeGaussian,
    range: f64,
    samples: u32,
    seed: u64,
) -> f64 {
    if samples == 0 {
        return 0.0;
    }
    let (l, v) = eigen_sorted(&relative.covariance);
    let scale = Vector2::new(l[0].max(0.0).sqrt(), l[1].max(0.0).sqrt());
    let transform = v * nalgebra::Matrix2::from_diagonal(&scale);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let range_sq = range * range;
    let mut inside = 0u32;
    for _ in 0..samples {
        let z = Vector2::new(
            StandardNormal.sample(&mut rng),
            StandardNormal.sample(&mut rng),
        );
        let delta = relative.mean + transform * z;
        if delta.norm_squared() <= range_sq {
            inside += 1;
        }
    }
    f64::from(inside) / f64::from(samples)
}
