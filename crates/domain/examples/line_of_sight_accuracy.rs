//! The line-of-sight probability (`world::sight_prediction`, Exact method) against an
//! independent Monte Carlo ground truth: 4 · 10⁶ joint draws per case (Cholesky of the 4 × 4
//! covariance, Liang–Barsky clipping of each segment against the axis-aligned walls: none
//! of the service's geometry). Prints the table of `docs/planner.md`.
//!
//! cargo run --release -p clamp-domain --example line_of_sight_accuracy [-- SAMPLES]

use std::time::Instant;

use clamp_domain::link::{LinkQuery, Method, NodeBelief};
use clamp_domain::world::{LinkModel, Polygon, Workspace, sight_prediction};
use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

type Wall = ([f64; 2], [f64; 2]);

struct Case {
    name: &'static str,
    query: LinkQuery,
    walls: Vec<Wall>,
}

fn node(x: f64, y: f64, variance: f64) -> NodeBelief {
    NodeBelief {
        mean: Vector2::new(x, y),
        covariance: Matrix2::identity() * variance,
        control: Vector2::zeros(),
        motion_noise: Matrix2::identity() * 0.04,
    }
}

fn query(a: NodeBelief, b: NodeBelief, range: f64) -> LinkQuery {
    LinkQuery {
        a,
        b,
        cross_covariance: None,
        range,
    }
}

fn cases() -> Vec<Case> {
    let anchor = NodeBelief::fixed(Vector2::new(0.0, 0.0));
    let mut correlated = query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0);
    correlated.cross_covariance = Some(Matrix2::identity() * 0.06);
    vec![
        Case {
            name: "clear (wall 3 m off, beyond 7 σ)",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.0, 3.0], [2.0, 4.0])],
        },
        Case {
            name: "near, clear (wall 1.5 m off)",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.0, 1.5], [2.0, 4.0])],
        },
        Case {
            name: "grazing (wall ends on the segment)",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.4, 0.0], [1.6, 5.0])],
        },
        Case {
            name: "grazing, 0.3 m past the segment",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.4, -0.3], [1.6, 5.0])],
        },
        Case {
            name: "blocked (wall across)",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.4, -5.0], [1.6, 5.0])],
        },
        Case {
            name: "door (0.8 m gap in a wall)",
            query: query(node(0.0, 0.0, 0.1), node(3.0, 0.0, 0.1), 5.0),
            walls: vec![([1.4, -5.0], [1.6, -0.4]), ([1.4, 0.4], [1.6, 5.0])],
        },
        Case {
            name: "anchor, grazing",
            query: query(anchor, node(3.0, 1.0, 0.2), 5.0),
            walls: vec![([1.4, 0.5], [1.6, 5.0])],
        },
        Case {
            name: "correlated robots, grazing",
            query: correlated,
            walls: vec![([1.4, 0.0], [1.6, 5.0])],
        },
        Case {
            name: "at the range's edge, grazing",
            query: query(node(0.0, 0.0, 0.1), node(4.8, 0.0, 0.1), 5.0),
            walls: vec![([2.3, 0.0], [2.5, 5.0])],
        },
    ]
}

/// The closed segment [p, q] meets the closed box [lo, hi] (Liang–Barsky).
fn segment_meets_box(p: Vector2<f64>, q: Vector2<f64>, lo: [f64; 2], hi: [f64; 2]) -> bool {
    let d = q - p;
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for axis in 0..2 {
        if d[axis] == 0.0 {
            if p[axis] < lo[axis] || p[axis] > hi[axis] {
                return false;
            }
            continue;
        }
        let (mut a, mut b) = (
            (lo[axis] - p[axis]) / d[axis],
            (hi[axis] - p[axis]) / d[axis],
        );
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// P(within range and clear) from `samples` joint draws; with its standard error.
fn ground_truth(case: &Case, samples: u64, seed: u64) -> (f64, f64) {
    let q = &case.query;
    let (sa, sb) = (q.a.predicted_covariance(), q.b.predicted_covariance());
    let c = q.cross_covariance.unwrap_or_else(Matrix2::zeros);
    let mut cov = Matrix4::zeros();
    cov.fixed_view_mut::<2, 2>(0, 0).copy_from(&sa);
    cov.fixed_view_mut::<2, 2>(2, 2).copy_from(&sb);
    cov.fixed_view_mut::<2, 2>(0, 2).copy_from(&c);
    cov.fixed_view_mut::<2, 2>(2, 0).copy_from(&c.transpose());
    // A tiny ridge: an anchor's block is zero.
    let l = (cov + Matrix4::identity() * 1e-300)
        .cholesky()
        .map(|c| c.l())
        .unwrap_or_else(|| {
            // Anchor: zero rows; factor the robot block alone.
            let mut l = Matrix4::zeros();
            let block = if sa.norm() == 0.0 { (2, sb) } else { (0, sa) };
            let f = block.1.cholesky().expect("a robot's covariance").l();
            l.fixed_view_mut::<2, 2>(block.0, block.0).copy_from(&f);
            l
        });
    let (ma, mb) = (q.a.predicted_mean(), q.b.predicted_mean());
    let mean = Vector4::new(ma.x, ma.y, mb.x, mb.y);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut hits = 0u64;
    for _ in 0..samples {
        let z = Vector4::from_fn(|_, _| StandardNormal.sample(&mut rng));
        let x = mean + l * z;
        let (a, b) = (Vector2::new(x[0], x[1]), Vector2::new(x[2], x[3]));
        if (a - b).norm() <= q.range
            && !case
                .walls
                .iter()
                .any(|&(lo, hi)| segment_meets_box(a, b, lo, hi))
        {
            hits += 1;
        }
    }
    let p = hits as f64 / samples as f64;
    (p, (p * (1.0 - p) / samples as f64).sqrt())
}

fn main() {
    let samples: u64 = std::env::args()
        .nth(1)
        .map_or(4_000_000, |s| s.parse().expect("a sample count"));
    println!(
        "| case | sampled | P_disk | estimate ± s.e. | truth ({samples:.0e} draws) ± s.e. | error | error / s.e. | µs |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for case in cases() {
        let workspace = Workspace {
            boundary: None,
            obstacles: case
                .walls
                .iter()
                .map(|&(lo, hi)| Polygon::rectangle(lo.into(), hi.into()).unwrap())
                .collect(),
        };
        let disk = clamp_domain::link::predict(&case.query, Method::Exact).probability;
        let predict = |seed| {
            sight_prediction(
                &case.query,
                &workspace,
                LinkModel::LineOfSight,
                Method::Exact,
                seed,
            )
        };
        let repeats = 20;
        let start = Instant::now();
        for seed in 1..=repeats {
            std::hint::black_box(predict(seed));
        }
        let micros = start.elapsed().as_secs_f64() * 1e6 / repeats as f64;
        // Seed 0 is judged (a fixed choice, not the best of several).
        let estimate = predict(0);
        let (truth, truth_se) = ground_truth(&case, samples, 12_345);
        let error = estimate.prediction.probability - truth;
        let se = (estimate.standard_error.powi(2) + truth_se.powi(2)).sqrt();
        println!(
            "| {} | {} | {:.6} | {:.6} ± {:.6} | {:.6} ± {:.6} | {:+.2e} | {:+.2} | {:.0} |",
            case.name,
            estimate.sampled,
            disk,
            estimate.prediction.probability,
            estimate.standard_error,
            truth,
            truth_se,
            error,
            if se > 0.0 { error / se } else { 0.0 },
            micros,
        );
    }
}
