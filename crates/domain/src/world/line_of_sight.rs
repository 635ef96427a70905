//! P(within range AND line of sight) under Gaussian beliefs (`docs/planner.md`, "Line of
//! sight").
//!
//! Clear case: let E_x be node x's 7-σ ellipse {Mahalanobis distance ≤ 7} after the move,
//! inside the disk of radius r_x = 7·√λ_max(Σ_x⁺). Every segment from a point of E_a to a
//! point of E_b lies within max(r_a, r_b) of the segment between the predicted means. If no
//! obstacle comes that close, the link is blocked only when a node leaves its ellipse, so
//! 0 ≤ P_disk − P_los ≤ P(p_a ∉ E_a) + P(p_b ∉ E_b) ≤ 2·e^(−49/2) = 4.6e-11: the disk
//! probability is returned as it is (under Exact, within 1e-10 + 4.6e-11).
//!
//! Otherwise the blocked-and-in-range mass B = P(‖Δ‖ ≤ ρ ∧ segment blocked) is estimated from
//! [`LOS_SAMPLES`] seeded joint draws of (p_a⁺, p_b⁺) (cross-covariance included) and
//! subtracted from the method's disk probability: P_los = P_disk − B̂, standard error
//! √(B̂(1 − B̂)/N) ≤ 0.0078 (a control variate: the disk part stays exact, only the blocked
//! part is sampled). Only obstacles within the ellipses' reach are tested per draw (the
//! others can block only with probability ≤ 4.6e-11).

use nalgebra::{Matrix2, Matrix4, SymmetricEigen, Vector2, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::polygon::Polygon;
use super::workspace::Workspace;
use crate::link::{self, LinkPrediction, LinkQuery, Method};

/// When a link exists.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LinkModel {
    /// Within range ρ (eq. 3): the paper's model.
    #[default]
    Disk,
    /// Within range and the segment between the two true positions meets no obstacle.
    LineOfSight,
}

/// Joint draws per link when an obstacle is near (standard error ≤ 0.5/√4096 ≈ 0.0078).
pub const LOS_SAMPLES: u32 = 4096;

/// Radius of the neighbourhood, in standard deviations, beyond which obstacles are ignored.
pub const CLEAR_SIGMAS: f64 = 7.0;

/// The bound on P_disk − P_los when no obstacle is within [`CLEAR_SIGMAS`]: 2·e^(−k²/2).
pub fn clear_case_bound() -> f64 {
    2.0 * (-0.5 * CLEAR_SIGMAS * CLEAR_SIGMAS).exp()
}

/// A line-of-sight prediction and how it was made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SightPrediction {
    /// The prediction (probability of range and sight).
    pub prediction: LinkPrediction,
    /// Standard error of the sampled part (0 in the clear case or for the closed forms).
    pub standard_error: f64,
    /// Some obstacle was near: the blocked mass was sampled.
    pub sampled: bool,
}

/// Predicts a link under `model` in `workspace`: [`link::predict`] under [`LinkModel::Disk`]
/// or without obstacles; otherwise as the module describes, `seed` seeding the draws
/// (a [`Method::MonteCarlo`] link samples range and sight jointly with its own seed and
/// sample count; [`Method::MeanDistance`] asks whether the predicted means are within range
/// and see each other).
pub fn predict_in(
    query: &LinkQuery,
    workspace: &Workspace,
    model: LinkModel,
    method: Method,
    seed: u64,
) -> LinkPrediction {
    sight_prediction(query, workspace, model, method, seed).prediction
}

/// [`predict_in`] with the standard error and whether the blocked mass was sampled.
pub fn sight_prediction(
    query: &LinkQuery,
    workspace: &Workspace,
    model: LinkModel,
    method: Method,
    seed: u64,
) -> SightPrediction {
    let mut prediction = link::predict(query, method);
    let plain = SightPrediction {
        prediction,
        standard_error: 0.0,
        sampled: false,
    };
    if model == LinkModel::Disk || workspace.obstacles.is_empty() {
        return plain;
    }
    let (mean_a, mean_b) = (query.a.predicted_mean(), query.b.predicted_mean());
    if method == Method::MeanDistance {
        if !workspace.segment_clear(mean_a, mean_b) {
            prediction.probability = 0.0;
        }
        return SightPrediction {
            prediction,
            ..plain
        };
    }
    let reach = |c: &Matrix2<f64>| CLEAR_SIGMAS * largest_eigenvalue(c).max(0.0).sqrt();
    let reach = reach(&query.a.predicted_covariance()).max(reach(&query.b.predicted_covariance()));
    let near: Vec<&Polygon> = workspace
        .obstacles
        .iter()
        .filter(|o| o.segment_distance(mean_a, mean_b) <= reach)
        .collect();
    if near.is_empty() {
        return plain;
    }
    let sampler = JointSampler::new(query);
    let range_sq = query.range * query.range;
    let (samples, seed) = match method {
        Method::MonteCarlo { samples, seed } => (samples, seed),
        _ => (LOS_SAMPLES, seed),
    };
    if samples == 0 {
        return plain;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut in_range, mut blocked) = (0u32, 0u32);
    for _ in 0..samples {
        let (a, b) = sampler.draw(&mut rng);
        if (a - b).norm_squared() <= range_sq {
            in_range += 1;
            if near.iter().any(|o| o.meets_segment(a, b)) {
                blocked += 1;
            }
        }
    }
    let n = f64::from(samples);
    let (probability, standard_error) = match method {
        Method::MonteCarlo { .. } => {
            let p = f64::from(in_range - blocked) / n;
            (p, (p * (1.0 - p) / n).sqrt())
        }
        _ => {
            let b = f64::from(blocked) / n;
            (prediction.probability - b, (b * (1.0 - b) / n).sqrt())
        }
    };
    prediction.probability = link::clamp_probability(probability);
    SightPrediction {
        prediction,
        standard_error,
        sampled: true,
    }
}

fn largest_eigenvalue(m: &Matrix2<f64>) -> f64 {
    let (l, _) = link::eigen_sorted(m);
    l[1]
}

/// Draws (p_a⁺, p_b⁺) from their joint Gaussian: x = μ + V·diag(√λ)·z with the 4 × 4
/// covariance [[Σa⁺, C], [Cᵀ, Σb⁺]] (λ clamped at 0: anchors and rank-deficient beliefs).
struct JointSampler {
    mean: Vector4<f64>,
    transform: Matrix4<f64>,
}

impl JointSampler {
    fn new(query: &LinkQuery) -> Self {
        let (ma, mb) = (query.a.predicted_mean(), query.b.predicted_mean());
        let (sa, sb) = (
            query.a.predicted_covariance(),
            query.b.predicted_covariance(),
        );
        let c = query.cross_covariance.unwrap_or_else(Matrix2::zeros);
        let mut cov = Matrix4::zeros();
        cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&sa);
        cov.fixed_view_mut::<2, 2>(2, 2).copy_from(&sb);
        cov.fixed_view_mut::<2, 2>(0, 2).copy_from(&c);
        cov.fixed_view_mut::<2, 2>(2, 0).copy_from(&c.transpose());
        let cov = (cov + cov.transpose()) * 0.5;
        let eigen = SymmetricEigen::new(cov);
        let scale = eigen.eigenvalues.map(|l| l.max(0.0).sqrt());
        Self {
            mean: Vector4::new(ma.x, ma.y, mb.x, mb.y),
            transform: eigen.eigenvectors * Matrix4::from_diagonal(&scale),
        }
    }

    fn draw(&self, rng: &mut ChaCha8Rng) -> (Vector2<f64>, Vector2<f64>) {
        let z = Vector4::from_fn(|_, _| StandardNormal.sample(rng));
        let x = self.mean + self.transform * z;
        (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::NodeBelief;

    fn v(x: f64, y: f64) -> Vector2<f64> {
        Vector2::new(x, y)
    }

    fn node(x: f64, y: f64, var: f64) -> NodeBelief {
        NodeBelief {
            mean: v(x, y),
            covariance: Matrix2::identity() * var,
            control: Vector2::zeros(),
            motion_noise: Matrix2::zeros(),
        }
    }

    fn wall(x0: f64, y0: f64, x1: f64, y1: f64) -> Workspace {
        Workspace {
            boundary: None,
            obstacles: vec![Polygon::rectangle(v(x0, y0), v(x1, y1)).unwrap()],
        }
    }

    fn query(a: NodeBelief, b: NodeBelief) -> LinkQuery {
        LinkQuery {
            a,
            b,
            cross_covariance: None,
            range: 5.0,
        }
    }

    #[test]
    fn disk_and_far_obstacles_leave_the_disk_probability_bit_for_bit() {
        let q = query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1));
        let disk = link::predict(&q, Method::Exact);
        let far = wall(1.0, 20.0, 2.0, 30.0);
        for (workspace, model) in [
            (&far, LinkModel::LineOfSight),
            (&wall(1.0, -1.0, 2.0, 1.0), LinkModel::Disk),
        ] {
            let p = sight_prediction(&q, workspace, model, Method::Exact, 1);
            assert_eq!(p.prediction, disk);
            assert!(!p.sampled);
        }
        assert!(clear_case_bound() < 5e-11);
    }

    #[test]
    fn a_wall_between_the_nodes_blocks_the_link() {
        // Means 3 m apart, σ = 0.1 m; a wall across the whole segment.
        let q = query(node(0.0, 0.0, 0.01), node(3.0, 0.0, 0.01));
        let blocked = sight_prediction(
            &q,
            &wall(1.4, -10.0, 1.6, 10.0),
            LinkModel::LineOfSight,
            Method::Exact,
            1,
        );
        assert!(blocked.sampled);
        assert!(blocked.prediction.probability < 1e-9, "{blocked:?}");
        // Mean distance only: blocked too; a wall beside the segment does not block it.
        let mean = predict_in(
            &q,
            &wall(1.4, -10.0, 1.6, 10.0),
            LinkModel::LineOfSight,
            Method::MeanDistance,
            0,
        );
        assert_eq!(mean.probability, 0.0);
        let beside = predict_in(
            &q,
            &wall(1.4, 0.5, 1.6, 10.0),
            LinkModel::LineOfSight,
            Method::MeanDistance,
            0,
        );
        assert_eq!(beside.probability, 1.0);
    }

    /// Grazing: a wall whose end is at the segment, half of the draws blocked. The estimate
    /// agrees with an independent 10⁵-draw joint Monte Carlo within 4 standard errors of both.
    #[test]
    fn a_grazing_wall_blocks_about_half() {
        let q = query(node(0.0, 0.0, 0.04), node(3.0, 0.0, 0.04));
        let w = wall(1.4, 0.0, 1.6, 10.0);
        let p = sight_prediction(&q, &w, LinkModel::LineOfSight, Method::Exact, 3);
        let truth = sight_prediction(
            &q,
            &w,
            LinkModel::LineOfSight,
            Method::MonteCarlo {
                samples: 100_000,
                seed: 99,
            },
            0,
        );
        assert!(p.sampled && truth.sampled);
        let tolerance = 4.0 * (p.standard_error + truth.standard_error);
        let (estimate, reference) = (p.prediction.probability, truth.prediction.probability);
        assert!((0.3..0.7).contains(&reference), "{reference}");
        assert!(
            (estimate - reference).abs() < tolerance,
            "{estimate} vs {reference} ± {tolerance}"
        );
    }
}
