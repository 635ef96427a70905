//! The true world: where the robots really are, which links really exist, what the sensors
//! really read. Nothing here is known to the robots' filter.

use nalgebra::{Matrix2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use clamp_domain::ekf::Measurement;
use clamp_domain::link::eigen_sorted;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::world::Workspace;

/// A node of the world: robots are `0..n`, anchors `n..n+o` (the planner's numbering).
pub(crate) type NodeIndex = usize;

/// Independent random streams, so that changing how often one is drawn from (e.g. more
/// links present) does not shift the others.
#[derive(Debug, Clone, Copy)]
enum Stream {
    InitialEstimate = 1,
    Motion = 2,
    Measurement = 3,
}

/// A seeded ChaCha8 stream for one purpose of one run.
fn stream(seed: u64, which: Stream) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(clamp_domain::link::link_seed(seed, which as u64))
}

/// Draws from N(0, covariance); a positive semi-definite `covariance` may be singular.
pub(crate) fn sample_gaussian(covariance: &Matrix2<f64>, rng: &mut ChaCha8Rng) -> Vector2<f64> {
    let (l, v) = eigen_sorted(covariance);
    let z: Vector2<f64> = Vector2::new(StandardNormal.sample(rng), StandardNormal.sample(rng));
    v * Vector2::new(l[0].max(0.0).sqrt() * z[0], l[1].max(0.0).sqrt() * z[1])
}

/// The truth and its noise sources.
#[derive(Debug, Clone)]
pub struct World {
    robots: Vec<Vector2<f64>>,
    anchors: Vec<Vector2<f64>>,
    motion_noise: Vec<Matrix2<f64>>,
    range: f64,
    model: MeasurementModel,
    motion_rng: ChaCha8Rng,
    measurement_rng: ChaCha8Rng,
    /// The map: it confines moves and blocks links (empty: the paper's plane).
    map: Workspace,
}

impl World {
    /// A world whose robots start at `robots` with motion noise `motion_noise` (one each).
    pub fn new(
        robots: Vec<Vector2<f64>>,
        anchors: Vec<Vector2<f64>>,
        motion_noise: Vec<Matrix2<f64>>,
        range: f64,
        model: MeasurementModel,
        seed: u64,
    ) -> Self {
        assert_eq!(robots.len(), motion_noise.len(), "one Q per robot");
        Self {
            robots,
            anchors,
            motion_noise,
            range,
            model,
            motion_rng: stream(seed, Stream::Motion),
            measurement_rng: stream(seed, Stream::Measurement),
            map: Workspace::default(),
        }
    }

    /// The same world in `map`: a move whose segment leaves the boundary or meets an
    /// obstacle is stopped where it started (the robot bumps and stays), and a link needs
    /// line of sight.
    pub fn in_map(mut self, map: Workspace) -> Self {
        self.map = map;
        self
    }

    /// The stream of the robots' initial estimation errors for a run seeded with `seed`.
    pub fn initial_estimate_rng(seed: u64) -> ChaCha8Rng {
        stream(seed, Stream::InitialEstimate)
    }

    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    /// True position of node `i` (robot or anchor).
    pub fn position(&self, i: NodeIndex) -> Vector2<f64> {
        if i < self.robots.len() {
            self.robots[i]
        } else {
            self.anchors[i - self.robots.len()]
        }
    }

    /// True robot positions, in robot order.
    pub fn robot_positions(&self) -> &[Vector2<f64>] {
        &self.robots
    }

    /// Eq. (21): p ← p + u + w, w ~ N(0, Qᵢ), one control per robot.
    pub fn step(&mut self, controls: &[Vector2<f64>]) {
        assert_eq!(controls.len(), self.robots.len(), "one control per robot");
        for ((p, u), q) in self.robots.iter_mut().zip(controls).zip(&self.motion_noise) {
            // The noise is drawn whether or not the move is stopped: the streams stay aligned.
            let to = *p + u + sample_gaussian(q, &mut self.motion_rng);
            if self.map.is_empty() || self.map.move_feasible(*p, to) {
                *p = to;
            }
        }
    }

    /// Links whose true distance is ≤ ρ (eqs. 3–4), robot–robot and robot–anchor, in the
    /// planner's pair order (a < b, lexicographic).
    pub fn present_links(&self) -> Vec<(NodeIndex, NodeIndex)> {
        let n = self.robots.len();
        let total = n + self.anchors.len();
        (0..n)
            .flat_map(|a| (a + 1..total).map(move |b| (a, b)))
            .filter(|&(a, b)| {
                let (pa, pb) = (self.position(a), self.position(b));
                (pa - pb).norm() <= self.range
                    && (self.map.obstacles.is_empty() || self.map.segment_clear(pa, pb))
            })
            .collect()
    }

    /// One reading per present link, by eq. (22) or (23); a range sits in `value.x`.
    pub fn measure(&mut self) -> Vec<Measurement> {
        let links = self.present_links();
        links
            .into_iter()
            .map(|(a, b)| {
                let delta = self.position(a) - self.position(b);
                let value = match self.model {
                    MeasurementModel::RelativePosition { noise } => {
                        delta + sample_gaussian(&noise, &mut self.measurement_rng)
                    }
                    MeasurementModel::Range { noise_variance } => {
                        let v: f64 = StandardNormal.sample(&mut self.measurement_rng);
                        Vector2::new(delta.norm() + noise_variance.sqrt() * v, 0.0)
                    }
                };
                Measurement { a, b, value }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(seed: u64) -> World {
        World::new(
            vec![
                Vector2::new(0.0, 3.0),
                Vector2::new(3.0, 5.0),
                Vector2::new(9.0, 9.0),
            ],
            vec![Vector2::new(0.0, 0.0)],
            vec![Matrix2::identity() * 0.04; 3],
            5.0,
            MeasurementModel::RelativePosition {
                noise: Matrix2::identity() * 0.01,
            },
            seed,
        )
    }

    #[test]
    fn links_follow_true_distance_only() {
        let w = world(1);
        // r0–r1 3.61 m, r0–A 3 m, r1–A 5.83 m, r2 is far from everyone.
        assert_eq!(w.present_links(), vec![(0, 1), (0, 3)]);
    }

    #[test]
    fn readings_exist_only_for_present_links_and_are_near_the_truth() {
        let mut w = world(2);
        let readings = w.measure();
        let pairs: Vec<_> = readings.iter().map(|r| (r.a, r.b)).collect();
        assert_eq!(pairs, w.present_links());
        for r in &readings {
            let truth = w.position(r.a) - w.position(r.b);
            // 0.1 m standard deviation: 1 m is a 10σ bound.
            assert!((r.value - truth).norm() < 1.0, "{r:?}");
        }
    }

    #[test]
    fn same_seed_same_world_other_seed_other_noise() {
        let controls = [Vector2::new(1.0, 0.0); 3];
        let (mut a, mut b, mut c) = (world(5), world(5), world(6));
        for _ in 0..5 {
            a.step(&controls);
            b.step(&controls);
            c.step(&controls);
        }
        assert_eq!(a.robot_positions(), b.robot_positions());
        assert_eq!(a.measure(), b.measure());
        assert_ne!(a.robot_positions(), c.robot_positions());
    }

    #[test]
    fn motion_noise_has_the_scenario_variance() {
        // 4000 draws of N(0, 0.04 I): the sample variance is within 0.04 ± 10% (≈ 5σ).
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let q = Matrix2::identity() * 0.04;
        let n = 4000;
        let var_x: f64 = (0..n)
            .map(|_| sample_gaussian(&q, &mut rng)[0].powi(2))
            .sum::<f64>()
            / f64::from(n);
        assert!((var_x - 0.04).abs() < 0.004, "{var_x}");
    }

    #[test]
    fn a_map_stops_moves_into_walls_and_blocks_links() {
        use clamp_domain::world::Polygon;
        // A wall between r0 (0, 3) and the anchor, and east of r1 (3, 5).
        let map = Workspace {
            boundary: None,
            obstacles: vec![
                Polygon::rectangle(Vector2::new(-1.0, 1.4), Vector2::new(1.0, 1.6)).unwrap(),
                Polygon::rectangle(Vector2::new(3.4, 4.0), Vector2::new(3.6, 6.0)).unwrap(),
            ],
        };
        let mut w = world(1).in_map(map);
        // r0–A blocked by the wall; r0–r1 still present.
        assert_eq!(w.present_links(), vec![(0, 1)]);
        let before = w.robot_positions()[1];
        w.step(&[Vector2::zeros(), Vector2::new(2.0, 0.0), Vector2::zeros()]);
        assert_eq!(w.robot_positions()[1], before, "stopped by the wall");
    }
}
