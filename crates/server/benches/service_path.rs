//! The service path of one request outside the transport, stage by stage, on the load
//! generator's own requests (`clamp-planner load`): protobuf decode, validation/conversion to
//! domain types, compute, response encode. Shows what the server spends per call besides the
//! math (docs/benchmarks.md, "Where the time goes").

use std::hint::black_box;

use clamp_api::convert;
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_domain::link::{self, LinkPrediction};
use clamp_load::{Rpc, Team, Workload};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use prost::Message;

fn predict_request(method: pb::PredictionMethod) -> pb::PredictConnectivityRequest {
    match Workload::build(Rpc::PredictConnectivity, 1000, method, Team::Paper, 1) {
        Workload::PredictConnectivity(pool) => pool[0].clone(),
        _ => unreachable!("asked for PredictConnectivity"),
    }
}

fn predict_connectivity(c: &mut Criterion) {
    let limits = Limits::DEFAULT;
    let request = predict_request(pb::PredictionMethod::Exact);
    let bytes = request.encode_to_vec();
    let input = convert::predict_input(&request, &limits).expect("valid request");
    let mut predictions: Vec<LinkPrediction> = Vec::with_capacity(1000);
    link::predict_batch(&input.queries, input.method, &mut predictions);
    let response = convert::predict_response(&predictions, false, input.method);
    let response_bytes = response.encode_to_vec();

    let mut group = c.benchmark_group("service_predict_1000");
    group.throughput(Throughput::Elements(1000));
    group.bench_function("client_encode_request", |b| {
        b.iter(|| black_box(&request).encode_to_vec())
    });
    group.bench_function("decode_request", |b| {
        b.iter(|| pb::PredictConnectivityRequest::decode(black_box(&bytes[..])).unwrap())
    });
    group.bench_function("convert_request", |b| {
        b.iter(|| convert::predict_input(black_box(&request), &limits).unwrap())
    });
    let columnar = pb::PredictConnectivityRequest {
        link_columns: Some(clamp_api::convert::client::columnar_links(&request.links)),
        links: Vec::new(),
        ..request.clone()
    };
    let columnar_bytes = columnar.encode_to_vec();
    group.bench_function("client_encode_request_columnar", |b| {
        b.iter(|| black_box(&columnar).encode_to_vec())
    });
    group.bench_function("decode_request_columnar", |b| {
        b.iter(|| pb::PredictConnectivityRequest::decode(black_box(&columnar_bytes[..])).unwrap())
    });
    group.bench_function("convert_request_columnar", |b| {
        b.iter(|| convert::predict_input(black_box(&columnar), &limits).unwrap())
    });
    group.bench_function("convert_and_encode_response_columnar", |b| {
        b.iter(|| {
            convert::predict_response(black_box(&predictions), true, input.method).encode_to_vec()
        })
    });
    group.bench_function("compute_exact", |b| {
        b.iter(|| link::predict_batch(black_box(&input.queries), input.method, &mut predictions))
    });
    // The same batch on two threads as the server computes it (blocks of links claimed from a
    // shared counter): how much of the second core a big batch gets on this machine.
    group.bench_function("compute_exact_two_threads", |b| {
        b.iter(|| {
            clamp_server::predict_links(
                black_box(&input.queries),
                input.method,
                &clamp_domain::cancel::Cancel::never(),
                2,
            )
        })
    });
    group.bench_function("compute_mean_distance", |b| {
        b.iter(|| {
            link::predict_batch(
                black_box(&input.queries),
                link::Method::MeanDistance,
                &mut predictions,
            )
        })
    });
    group.bench_function("convert_and_encode_response", |b| {
        b.iter(|| {
            convert::predict_response(black_box(&predictions), false, input.method).encode_to_vec()
        })
    });
    group.bench_function("client_decode_response", |b| {
        b.iter(|| pb::PredictConnectivityResponse::decode(black_box(&response_bytes[..])).unwrap())
    });
    group.finish();
}

fn plan_followers(c: &mut Criterion) {
    let limits = Limits::DEFAULT;
    let request = clamp_load::workload::paper_team();
    let bytes = request.encode_to_vec();
    let mut group = c.benchmark_group("service_plan_paper");
    group.bench_function("decode_request", |b| {
        b.iter(|| pb::PlanFollowersRequest::decode(black_box(&bytes[..])).unwrap())
    });
    group.bench_function("convert_request", |b| {
        b.iter(|| convert::plan_input(black_box(&request), &limits).unwrap())
    });
    group.finish();
}

criterion_group!(benches, predict_connectivity, plan_followers);
criterion_main!(benches);
