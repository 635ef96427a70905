//! Planner benches: the paper's team, and scaling over team sizes.
//! `cargo bench --bench planner -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::{SIZES, bench_options, paper_team, scaled_team};
use clamp_domain::planner::plan;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

fn paper(c: &mut Criterion) {
    let problem = paper_team();
    let options = bench_options();
    c.bench_function("plan/paper_team", |b| {
        b.iter(|| plan(black_box(&problem), &options, &Cancel::never()).unwrap())
    });
}

fn scaling(c: &mut Criterion) {
    let mut group = c.benchmark_group("plan/scaling");
    group.sample_size(10);
    let options = bench_options();
    for (l, f, a) in SIZES {
        let problem = scaled_team(l, f, a);
        let label = format!("{}n_{l}L{f}F{a}A", l + f + a);
        group.bench_with_input(BenchmarkId::from_parameter(label), &problem, |b, p| {
            b.iter(|| plan(black_box(p), &options, &Cancel::never()).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, paper, scaling);
criterion_main!(benches);
