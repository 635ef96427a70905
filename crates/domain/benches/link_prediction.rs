//! Time per link for Exact, Paper (150), Series (150) and Monte Carlo (1000) on the Fig. 4
//! links (Table I positions, fixed controls, Q = diag(0.04, 0.04), ρ = 5).
//!
//! cargo bench -p clamp-domain --bench link_prediction -- --warm-up-time 1 --measurement-time 3

use std::hint::black_box;

use clamp_domain::link::{LinkPrediction, LinkQuery, Method, NodeBelief, predict_batch};
use clamp_domain::table1;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Matrix2, Vector2};

fn figure_four_links() -> Vec<LinkQuery> {
    let robot = |i: usize| Vector2::from(table1::ROBOTS[i].2);
    let positions = [
        Vector2::from(table1::ANCHOR.1),
        robot(0),
        robot(1),
        robot(2),
    ];
    let controls = [
        Vector2::zeros(),
        Vector2::new(0.6, -0.3),
        Vector2::new(-0.4, -0.5),
        Vector2::new(0.2, 0.7),
    ];
    let noise = Matrix2::from_diagonal(&Vector2::new(0.04, 0.04));
    let nodes: Vec<NodeBelief> = positions
        .iter()
        .zip(&controls)
        .enumerate()
        .map(|(i, (&mean, &control))| {
            if i == 0 {
                NodeBelief::fixed(mean)
            } else {
                NodeBelief {
                    mean,
                    covariance: Matrix2::zeros(),
                    control,
                    motion_noise: noise,
                }
            }
        })
        .collect();
    let mut links = Vec::new();
    for i in 0..4 {
        for j in i + 1..4 {
            links.push(LinkQuery {
                a: nodes[i],
                b: nodes[j],
                cross_covariance: None,
                range: 5.0,
            });
        }
    }
    links
}

/// Links whose mean distance lies within ±1.5 σ of ρ, anisotropic and correlated: every
/// method has to do its full work here (no 3δ or tail early exit).
fn boundary_links() -> Vec<LinkQuery> {
    (0..16)
        .map(|i| {
            let t = f64::from(i);
            let angle = 0.4 * t;
            let distance = 5.0 + 0.5 * (0.7 * t).sin();
            let covariance = Matrix2::new(0.12 + 0.01 * t, 0.03, 0.03, 0.08);
            LinkQuery {
                a: NodeBelief {
                    mean: Vector2::new(distance * angle.cos(), distance * angle.sin()),
                    covariance,
                    control: Vector2::new(0.3, -0.2),
                    motion_noise: Matrix2::from_diagonal(&Vector2::new(0.04, 0.04)),
                },
                b: NodeBelief {
                    mean: Vector2::zeros(),
                    covariance: covariance * 0.5,
                    control: Vector2::new(0.3, -0.2),
                    motion_noise: Matrix2::from_diagonal(&Vector2::new(0.04, 0.04)),
                },
                cross_covariance: None,
                range: 5.0,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    bench_set(c, "link_prediction", &figure_four_links());
    bench_set(c, "link_prediction_boundary", &boundary_links());
}

fn bench_set(c: &mut Criterion, group_name: &str, links: &[LinkQuery]) {
    let mut out: Vec<LinkPrediction> = Vec::with_capacity(links.len());
    let mut group = c.benchmark_group(group_name);
    group.throughput(Throughput::Elements(links.len() as u64));
    for (name, method) in [
        ("exact", Method::Exact),
        ("paper_deg150", Method::Paper { degree: 150 }),
        ("series_deg150", Method::Series { degree: 150 }),
        (
            "monte_carlo_1000",
            Method::MonteCarlo {
                samples: 1000,
                seed: 1,
            },
        ),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| predict_batch(black_box(links), method, &mut out))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
