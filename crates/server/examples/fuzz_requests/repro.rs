//! The minimal request of every defect the fuzzer found (hand-minimised from its shrunk
//! examples), for `--repro` and the smoke test `the_defects_found_stay_fixed`: each is sent
//! through the handlers and checked like a fuzzed request. All are fixed today (most by the
//! magnitude envelope, `clamp_api::convert::MAX_MAGNITUDE`); they stay as regression checks.

use clamp_api::pb;
use clamp_server::{PlannerService, ServeConfig};

use crate::generate::AnyRequest;
use crate::run::{self, Config, Extras};

/// One open defect: the violation kind its request breaks, what is wrong, the request, and
/// the differential checks that reveal it.
struct Repro {
    kind: &'static str,
    what: &'static str,
    request: fn() -> AnyRequest,
    extras: Extras,
}

fn v(x: f64, y: f64) -> Option<pb::Vec2> {
    Some(pb::Vec2 { x, y })
}

fn cov(xx: f64, xy: f64, yy: f64) -> Option<pb::Cov2> {
    Some(pb::Cov2 { xx, xy, yy })
}

fn node(mean: (f64, f64), covariance: Option<pb::Cov2>) -> Option<pb::NodeState> {
    Some(pb::NodeState {
        mean: v(mean.0, mean.1),
        covariance,
        control: None,
        motion_noise: None,
    })
}

fn link(a: Option<pb::NodeState>, b: Option<pb::NodeState>, range: f64) -> pb::LinkQuery {
    pb::LinkQuery {
        a,
        b,
        range,
        cross_covariance: None,
    }
}

fn predict(links: Vec<pb::LinkQuery>) -> AnyRequest {
    AnyRequest::Predict(pb::PredictConnectivityRequest {
        links,
        method: pb::PredictionMethod::Exact as i32,
        ..Default::default()
    })
}

fn robot(id: &str, role: pb::Role, mean: (f64, f64)) -> pb::Robot {
    pb::Robot {
        id: id.to_owned(),
        role: role as i32,
        mean: v(mean.0, mean.1),
        motion_noise: None,
        control: None,
        ..Default::default()
    }
}

/// A leader at the origin and a follower at `follower`, joint covariance `diagonal` · I (or
/// `covariance` when given).
fn pair(follower: (f64, f64), covariance: Vec<f64>) -> pb::PlanFollowersRequest {
    pb::PlanFollowersRequest {
        robots: vec![
            robot("leader", pb::Role::Leader, (0.0, 0.0)),
            robot("follower", pb::Role::Follower, follower),
        ],
        covariance,
        range: 5.0,
        ..Default::default()
    }
}

fn diagonal(n: usize, values: &[f64]) -> Vec<f64> {
    let dim = 2 * n;
    let mut m = vec![0.0; dim * dim];
    for i in 0..dim {
        m[i * dim + i] = values[i % values.len()];
    }
    m
}

const REPROS: &[Repro] = &[
    Repro {
        kind: "internal",
        what: "PlanFollowers panics (INTERNAL) in f64::clamp(lower, upper) when rounding puts \
               the cost interval's lower end one ulp above its upper end \
               (planner::outcome::enumerated_estimate, planner::states::enumerate_depth_first)",
        request: || {
            let mut r = pair(
                (0.0, -0.0273),
                vec![
                    0.2, -0.07, 0.0, 0.0, //
                    -0.07, 0.27, 0.0, 0.0, //
                    0.0, 0.0, 0.2, 0.17, //
                    0.0, 0.0, 0.17, 0.33,
                ],
            );
            r.robots[1].motion_noise = cov(0.0, 0.0, 1e15);
            r.measurement_model = pb::MeasurementModel::Range as i32;
            r.range = 5.05;
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "error_path_not_a_field",
        what: "PlanFollowers accepts a PSD joint covariance with entries near 1e300 at \
               validation, then the planner refuses it as `request: covariance not positive \
               definite`: no field path, and the matrix is positive definite",
        request: || {
            let mut r = pair(
                (0.0, 0.0),
                diagonal(2, &[3.6e299, 2.0e299, 2.6e299, 3.4e299]),
            );
            r.range = 8.7e150;
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "cost_negative",
        what: "a negative variance (-1e15) is accepted because the PSD tolerance is relative \
               to the matrix's largest entry (1e100): the plan's expected cost is about -1.9e87",
        request: || {
            let mut r = pair((3.9, 0.0), diagonal(2, &[0.15]));
            r.robots[0].motion_noise = cov(1e100, 0.0, -1e15);
            r.measurement_model = pb::MeasurementModel::Range as i32;
            r.range = 1e300;
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "cost_not_finite",
        what: "finite variances whose sum passes f64::MAX are accepted: the plan answers OK \
               with expected_cost = +inf",
        request: || {
            // The fuzzer's shrunk example (#8062 of seed 1), rounded.
            let mut r = pair((0.0, -2.9364019376671216e154), Vec::new());
            r.robots
                .insert(0, robot("leader2", pb::Role::Leader, (0.0, 0.0)));
            r.covariance = vec![
                5.7e307, 2.4e305, 0.0, 0.0, 0.0, 0.0, //
                2.4e305, 5.3e307, 0.0, 0.0, 0.0, 0.0, //
                0.0, 0.0, 5.3e307, -1.3e307, 0.0, 0.0, //
                0.0, 0.0, -1.3e307, 4.6e307, 0.0, 0.0, //
                0.0, 0.0, 0.0, 0.0, 4.5e307, -5.9e306, //
                0.0, 0.0, 0.0, 0.0, -5.9e306, 5.1e307,
            ];
            r.anchors = vec![pb::Anchor {
                id: "anchor".into(),
                position: v(1.863599775990995e154, 5.847751117680936e154),
            }];
            r.range = 4.849858109096938e154;
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "scale_invariance",
        what: "EXACT answers 0 for Δ ~ N(0, diag(1e308, 0)) within ρ = 1e155 (ρ = 10 σ: the \
               probability is 1 to 1e-22); scaled by 2^-200 it answers 1",
        request: || {
            predict(vec![link(
                node((0.0, 0.0), cov(1e308, 0.0, 0.0)),
                node((0.0, 0.0), None),
                1e155,
            )])
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: Some(-200),
        },
    },
    Repro {
        kind: "forms_disagree",
        what: "a link whose Cov(a - b) is finite (9e307) is answered in the nested form and \
               refused in the columnar form (`the covariance of a - b is not finite (its sum \
               overflows)`), because there a zero cross-covariance column is sent for it",
        request: || {
            let mut with_cross = link(node((0.0, 0.0), None), node((0.0, 0.0), None), 1.0);
            with_cross.cross_covariance = Some(pb::Mat2::default());
            predict(vec![
                with_cross,
                link(
                    node((0.0, 0.0), cov(5e307, 0.0, 0.0)),
                    node((0.0, 0.0), cov(4e307, 0.0, 0.0)),
                    1e155,
                ),
            ])
        },
        extras: Extras {
            recheck: false,
            forms: true,
            scale: None,
        },
    },
    Repro {
        kind: "exact_cost_not_a_point",
        what: "cost_exact = true with an interval [5e112, 1e200] (a motion noise of 1e200 on a \
               leader, SERIES)",
        request: || {
            let mut r = pair((0.0, 2.58), diagonal(5, &[0.42, 0.22, 0.52, 0.53, 0.34]));
            r.robots
                .push(robot("leader2", pb::Role::Leader, (0.0, 0.0)));
            r.robots[2].motion_noise = cov(1e200, 0.0, 0.0);
            r.robots.push(robot("f2", pb::Role::Follower, (0.0, 0.0)));
            r.robots.push(robot("f3", pb::Role::Follower, (0.0, -5.82)));
            r.anchors = vec![
                pb::Anchor {
                    id: "a1".into(),
                    position: v(-5.94, 0.0),
                },
                pb::Anchor {
                    id: "a2".into(),
                    position: v(-6.22, 0.0),
                },
            ];
            r.range = 6.79;
            r.prediction_method = pb::PredictionMethod::Series as i32;
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "mean_distance_beyond_f64",
        what: "finite means 2e308 apart are accepted: mean_distance = +inf (the distance has no \
               f64 value; refuse, or document +inf)",
        request: || {
            predict(vec![link(
                node((-1e308, 0.0), None),
                node((1e308, 0.0), None),
                1.0,
            )])
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
    Repro {
        kind: "link_mean_distance_beyond_f64",
        what: "the same in a plan: a follower at y = -1.8e308 and an anchor at x = 1e308 give \
               a planned link with mean_distance = +inf",
        request: || {
            let mut r = pair((0.0, -1.7e308), diagonal(2, &[0.3]));
            r.anchors = vec![pb::Anchor {
                id: "anchor".into(),
                position: v(1e308, 0.0),
            }];
            AnyRequest::Plan(r)
        },
        extras: Extras {
            recheck: false,
            forms: false,
            scale: None,
        },
    },
];

/// Sends every repro; the report and the number still open.
pub(crate) fn run(config: &Config) -> (String, usize) {
    let (out, open) = run::with_runtime(config, async {
        let service = PlannerService::new(&ServeConfig::default());
        let mut out = String::new();
        let mut open = 0;
        for repro in REPROS {
            let request = (repro.request)();
            let (answer, violations) = run::evaluate(&service, &request, repro.extras).await;
            let hit = violations.iter().find(|v| v.kind == repro.kind);
            open += usize::from(hit.is_some());
            out.push_str(&format!(
                "{} {}: {}\n  request: {request:?}\n  answer: {}\n  {}\n\n",
                if hit.is_some() { "OPEN " } else { "fixed" },
                repro.kind,
                repro.what,
                run::answer_summary(&answer),
                hit.map_or_else(
                    || format!("no {} violation any more", repro.kind),
                    |v| format!("violation: {}", v.detail)
                ),
            ));
        }
        out.push_str(&format!("{open} of {} still open\n", REPROS.len()));
        (out, open)
    });
    (out + &run::panics_seen(), open)
}
