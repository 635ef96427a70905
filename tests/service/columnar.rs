//! The compact columnar form of PredictConnectivity (`link_columns` → `prediction_columns`)
//! through real gRPC: the same answers as the nested form link by link, for every method and
//! for a batch big enough to be split over threads; malformed columns are INVALID_ARGUMENT
//! naming the column and the link.

use crate::common::*;
use clamp_api::convert::client::columnar_links;
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_load::{Rpc, Team, Workload};
use clamp_server::ServeConfig;
use tonic::Code;

fn columnar(request: &pb::PredictConnectivityRequest) -> pb::PredictConnectivityRequest {
    pb::PredictConnectivityRequest {
        links: Vec::new(),
        link_columns: Some(columnar_links(&request.links)),
        ..request.clone()
    }
}

/// Compares a columnar answer with the nested answer to the same links.
fn assert_same(
    nested: &pb::PredictConnectivityResponse,
    columns: &pb::PredictConnectivityResponse,
    paper: bool,
) {
    assert!(nested.prediction_columns.is_none());
    assert!(
        columns.links.is_empty(),
        "a columnar answer has no nested links"
    );
    let c = columns
        .prediction_columns
        .as_ref()
        .expect("prediction_columns");
    assert_eq!(c.probability.len(), nested.links.len());
    assert_eq!(c.mean_distance.len(), nested.links.len());
    assert_eq!(
        c.regulation.len(),
        if paper { nested.links.len() } else { 0 }
    );
    for (i, link) in nested.links.iter().enumerate() {
        assert_eq!(c.probability[i], link.probability, "link {i}");
        assert_eq!(c.mean_distance[i], link.mean_distance, "link {i}");
        assert!((0.0..=1.0).contains(&c.probability[i]));
        if paper {
            assert_eq!(c.regulation[i], link.regulation, "link {i}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn columns_answer_what_nested_links_answer_for_every_method() {
    let server = TestServer::start().await;
    let mut links = paper_links(PAPER_CONTROLS);
    // One correlated pair, so the cross-covariance columns are exercised too.
    links[3].cross_covariance = Some(pb::Mat2 {
        xx: 0.02,
        xy: 0.01,
        yx: 0.0,
        yy: 0.03,
    });
    for method in [
        pb::PredictionMethod::Exact,
        pb::PredictionMethod::Paper,
        pb::PredictionMethod::Series,
        pb::PredictionMethod::MonteCarlo,
        pb::PredictionMethod::MeanDistance,
    ] {
        let mut request = predict_request(links.clone(), method);
        request.seed = 9;
        request.monte_carlo_samples = 2000;
        let nested = server.predict(request.clone()).await.unwrap();
        let columns = server.predict(columnar(&request)).await.unwrap();
        assert_same(&nested, &columns, method == pb::PredictionMethod::Paper);
    }
    server.stop().await;
}

/// 2000 links of the load generator's mix: the server splits such a batch over threads, the
/// answer must not depend on it (Monte Carlo seeds follow the link index, not the thread).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_big_batch_split_over_threads_answers_like_the_nested_form() {
    let server = TestServer::start().await;
    for method in [
        pb::PredictionMethod::MeanDistance,
        pb::PredictionMethod::MonteCarlo,
    ] {
        let Workload::PredictConnectivity(pool) =
            Workload::build(Rpc::PredictConnectivity, 2000, method, Team::Paper, 5)
        else {
            unreachable!("asked for PredictConnectivity");
        };
        let mut request = pool[0].clone();
        request.monte_carlo_samples = 20;
        let nested = server.predict(request.clone()).await.unwrap();
        let columns = server.predict(columnar(&request)).await.unwrap();
        assert_same(&nested, &columns, false);
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_columns_are_invalid_argument_naming_column_and_link() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_links: 6,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let good = columnar(&predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::Exact,
    ));
    type Mutation = Box<dyn Fn(&mut pb::PredictConnectivityRequest)>;
    fn columns(r: &mut pb::PredictConnectivityRequest) -> &mut pb::LinkColumns {
        r.link_columns.as_mut().unwrap()
    }
    let cases: Vec<(Mutation, Code, Vec<&str>)> = vec![
        (
            Box::new(|r| {
                columns(r).b_mean_y.pop();
            }),
            Code::InvalidArgument,
            vec!["link_columns.b_mean_y: has 5 values for 6 links"],
        ),
        (
            Box::new(|r| columns(r).a_control_x.push(0.0)),
            Code::InvalidArgument,
            vec!["link_columns.a_control_x: has 7 values for 6 links"],
        ),
        (
            Box::new(|r| columns(r).b_mean_x[2] = f64::NAN),
            Code::InvalidArgument,
            vec!["link_columns.b_mean_x[2]: must be finite (got NaN)"],
        ),
        (
            Box::new(|r| columns(r).a_motion_noise_xy[4] = f64::INFINITY),
            Code::InvalidArgument,
            vec!["link_columns.a_motion_noise_xy[4]: must be finite"],
        ),
        (
            // xy² > xx·yy: not a covariance.
            Box::new(|r| columns(r).b_covariance_xy[3] = 0.5),
            Code::InvalidArgument,
            vec!["link_columns.b_covariance[3]: not positive semi-definite"],
        ),
        (
            Box::new(|r| columns(r).range[1] = -5.0),
            Code::InvalidArgument,
            vec!["link_columns.range[1]: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|r| columns(r).cross_covariance_xx = vec![0.0; 6]),
            Code::InvalidArgument,
            vec!["link_columns.cross_covariance: send all four"],
        ),
        (
            Box::new(|r| {
                let c = columns(r);
                c.cross_covariance_xx = vec![0.0, 0.0, 0.0, 5.0, 0.0, 0.0];
                c.cross_covariance_xy = vec![0.0; 6];
                c.cross_covariance_yx = vec![0.0; 6];
                c.cross_covariance_yy = vec![0.0; 6];
            }),
            Code::InvalidArgument,
            vec!["link_columns.cross_covariance[3]: inconsistent with a and b"],
        ),
        (
            Box::new(|r| r.links = paper_links(PAPER_CONTROLS)),
            Code::InvalidArgument,
            vec!["link_columns: send either links or link_columns"],
        ),
        (
            Box::new(|r| {
                let c = columns(r);
                for column in [
                    &mut c.range,
                    &mut c.a_mean_x,
                    &mut c.a_mean_y,
                    &mut c.b_mean_x,
                    &mut c.b_mean_y,
                ] {
                    let first = column[0];
                    column.push(first);
                }
                c.a_covariance_xx.clear();
                c.a_covariance_xy.clear();
                c.a_covariance_yy.clear();
                c.a_control_x.clear();
                c.a_control_y.clear();
                c.a_motion_noise_xx.clear();
                c.a_motion_noise_xy.clear();
                c.a_motion_noise_yy.clear();
                for column in [
                    &mut c.b_covariance_xx,
                    &mut c.b_covariance_xy,
                    &mut c.b_covariance_yy,
                    &mut c.b_control_x,
                    &mut c.b_control_y,
                    &mut c.b_motion_noise_xx,
                    &mut c.b_motion_noise_xy,
                    &mut c.b_motion_noise_yy,
                ] {
                    let first = column[0];
                    column.push(first);
                }
            }),
            Code::ResourceExhausted,
            vec!["link_columns.range: 7 exceeds the limit max_links = 6"],
        ),
    ];
    for (mutate, code, parts) in cases {
        let mut request = good.clone();
        mutate(&mut request);
        let status = server.predict(request).await.expect_err("must be refused");
        assert_eq!(status.code(), code, "{status:?}");
        for part in parts {
            assert!(
                status.message().contains(part),
                "message {:?} lacks {part:?}",
                status.message()
            );
        }
    }
    // Empty optional columns mean zero: anchors only need means and ranges.
    let mut anchors_only = good.clone();
    let c = columns(&mut anchors_only);
    for column in [
        &mut c.a_covariance_xx,
        &mut c.a_covariance_xy,
        &mut c.a_covariance_yy,
        &mut c.a_control_x,
        &mut c.a_control_y,
        &mut c.a_motion_noise_xx,
        &mut c.a_motion_noise_xy,
        &mut c.a_motion_noise_yy,
        &mut c.b_covariance_xx,
        &mut c.b_covariance_xy,
        &mut c.b_covariance_yy,
        &mut c.b_control_x,
        &mut c.b_control_y,
        &mut c.b_motion_noise_xx,
        &mut c.b_motion_noise_xy,
        &mut c.b_motion_noise_yy,
    ] {
        column.clear();
    }
    let answer = server.predict(anchors_only).await.unwrap();
    let p = answer.prediction_columns.unwrap().probability;
    // Point masses: connected iff the mean distance is within range (Table I distances are
    // all within 5 m except A-r2 at 5.83 m, before the moves).
    assert_eq!(p.len(), 6);
    assert!(p.iter().all(|&v| v == 0.0 || v == 1.0), "{p:?}");
    server.stop().await;
}
