//! Writes the fixtures of the C++ client's tests (`clients/cpp/tests/`): a fixed set of
//! PredictConnectivity and PlanFollowers requests with the answers the server must give them,
//! computed here in process by the same conversions and domain functions the server's
//! handlers call (`clamp_api::convert`, `clamp_server::predict_links`,
//! `clamp_domain::planner::plan`), and bad requests with the status code and message the
//! server answers them with. `scripts/test` runs it before the C++ tests:
//!
//! ```text
//! cargo run --locked -p clamp-server --example write_client_fixtures -- target/cpp-client/fixtures
//! ```
//!
//! Into DIR it writes `manifest.txt` (what the tests read first: the `--max-links` the test
//! server must run with, then one line per case, `KIND NAME`) and per case
//! `NAME.request.binpb` (the request, binary protobuf) with either `NAME.response.binpb` (the
//! expected response) or `NAME.status.txt` (the expected gRPC code name on the first line,
//! the message on the second). Nothing here is committed: the answers always come from the
//! current Rust code.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clamp_api::convert::{self, RequestError};
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_domain::cancel::Cancel;
use clamp_load::{Rpc, Team, Workload};
use prost::Message;

/// The `--max-links` the C++ tests start their server with (written into the manifest), low
/// enough that an over-limit request stays small.
const MAX_LINKS: usize = 600;

fn limits() -> Limits {
    Limits {
        max_links: MAX_LINKS,
        ..Limits::DEFAULT
    }
}

struct Writer {
    dir: PathBuf,
    manifest: String,
}

impl Writer {
    fn new(dir: PathBuf) -> Self {
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
        let mut manifest = String::from(
            "# written by crates/server/examples/write_client_fixtures.rs; do not edit\n",
        );
        writeln!(manifest, "max_links {MAX_LINKS}").unwrap();
        Self { dir, manifest }
    }

    fn write(&self, name: &str, bytes: &[u8]) {
        let path = self.dir.join(name);
        std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
    }

    fn case(&mut self, kind: &str, name: &str) {
        assert!(
            !self.manifest.contains(&format!(" {name}\n")),
            "duplicate case {name}"
        );
        writeln!(self.manifest, "{kind} {name}").unwrap();
    }

    fn status(&self, name: &str, error: &RequestError) {
        let code = match error {
            RequestError::Invalid { .. } => "INVALID_ARGUMENT",
            RequestError::LimitExceeded { .. } => "RESOURCE_EXHAUSTED",
        };
        self.write(
            &format!("{name}.status.txt"),
            format!("{code}\n{error}\n").as_bytes(),
        );
    }

    /// A valid PredictConnectivity request and the server's answer to it.
    fn predict(&mut self, name: &str, request: &pb::PredictConnectivityRequest) {
        let input = convert::predict_input(request, &limits())
            .unwrap_or_else(|e| panic!("{name} must be valid: {e}"));
        let predictions =
            clamp_server::predict_links(&input.queries, input.method, &Cancel::never(), 1)
                .expect("never cancelled");
        // As the handler: a SERIES link without a float64 sum makes the request a refusal.
        if let Err(error) = convert::series_refusal(&predictions, input.method, input.columnar) {
            self.case("predict_error", name);
            self.write(&format!("{name}.request.binpb"), &request.encode_to_vec());
            self.status(name, &error);
            return;
        }
        let response = convert::predict_response(&predictions, input.columnar, input.method);
        self.case("predict", name);
        self.write(&format!("{name}.request.binpb"), &request.encode_to_vec());
        self.write(&format!("{name}.response.binpb"), &response.encode_to_vec());
    }

    /// The same links as `predict`, sent as `link_columns`.
    fn predict_both_forms(&mut self, name: &str, request: &pb::PredictConnectivityRequest) {
        self.predict(&format!("{name}_nested"), request);
        self.predict(&format!("{name}_columnar"), &columnar(request.clone()));
    }

    /// A PredictConnectivity request the server refuses, and how.
    fn predict_error(&mut self, name: &str, request: &pb::PredictConnectivityRequest) {
        let error = convert::predict_input(request, &limits())
            .err()
            .unwrap_or_else(|| panic!("{name} must be refused"));
        self.case("predict_error", name);
        self.write(&format!("{name}.request.binpb"), &request.encode_to_vec());
        self.status(name, &error);
    }

    /// A valid PlanFollowers request and the server's plan for it.
    fn plan(&mut self, name: &str, request: &pb::PlanFollowersRequest) {
        let input = convert::plan_input(request, &limits())
            .unwrap_or_else(|e| panic!("{name} must be valid: {e}"));
        let plan = clamp_domain::planner::plan(&input.problem, &input.options, &Cancel::never())
            .unwrap_or_else(|e| panic!("{name} must plan: {e:?}"));
        let response = convert::plan_response(&input.problem.team, &plan);
        self.case("plan", name);
        self.write(&format!("{name}.request.binpb"), &request.encode_to_vec());
        self.write(&format!("{name}.response.binpb"), &response.encode_to_vec());
    }

    /// A PlanFollowers request the server refuses, and how.
    fn plan_error(&mut self, name: &str, request: &pb::PlanFollowersRequest) {
        let error = convert::plan_input(request, &limits())
            .err()
            .unwrap_or_else(|| panic!("{name} must be refused"));
        self.case("plan_error", name);
        self.write(&format!("{name}.request.binpb"), &request.encode_to_vec());
        self.status(name, &error);
    }

    fn finish(self) -> usize {
        self.write("manifest.txt", self.manifest.as_bytes());
        self.manifest
            .lines()
            .filter(|l| !l.starts_with('#'))
            .count()
            - 1
    }
}

fn vec2(x: f64, y: f64) -> Option<pb::Vec2> {
    Some(pb::Vec2 { x, y })
}

fn cov2(xx: f64, xy: f64, yy: f64) -> Option<pb::Cov2> {
    Some(pb::Cov2 { xx, xy, yy })
}

fn node(mean: (f64, f64), covariance: f64, control: (f64, f64), noise: f64) -> pb::NodeState {
    pb::NodeState {
        mean: vec2(mean.0, mean.1),
        covariance: cov2(covariance, 0.0, covariance),
        control: vec2(control.0, control.1),
        motion_noise: cov2(noise, 0.0, noise),
    }
}

fn anchor(x: f64, y: f64) -> pb::NodeState {
    pb::NodeState {
        mean: vec2(x, y),
        ..Default::default()
    }
}

fn link(a: pb::NodeState, b: pb::NodeState, range: f64) -> pb::LinkQuery {
    pb::LinkQuery {
        a: Some(a),
        b: Some(b),
        range,
        cross_covariance: None,
    }
}

fn columnar(request: pb::PredictConnectivityRequest) -> pb::PredictConnectivityRequest {
    pb::PredictConnectivityRequest {
        link_columns: Some(convert::client::columnar_links(&request.links)),
        links: Vec::new(),
        ..request
    }
}

/// Hand-made links around the paper's Table I team: the leader r1 at (0, 3) moving 1 m
/// towards (10, 10) against the anchor and both followers, a correlated pair, an anchor-anchor
/// link, a rank-one covariance on the boundary, links far inside and far outside the range.
fn table_one_links() -> Vec<pb::LinkQuery> {
    let step = (0.6, 0.8);
    let leader = node((0.0, 3.0), 0.05, step, 0.04);
    let mut correlated = link(
        pb::NodeState {
            mean: vec2(0.0, 0.0),
            covariance: cov2(0.3, 0.1, 0.2),
            control: vec2(0.5, -0.5),
            motion_noise: cov2(0.04, 0.01, 0.05),
        },
        pb::NodeState {
            mean: vec2(3.0, 1.0),
            covariance: cov2(0.25, -0.05, 0.4),
            control: vec2(0.0, 0.0),
            motion_noise: cov2(0.04, 0.0, 0.04),
        },
        3.2,
    );
    correlated.cross_covariance = Some(pb::Mat2 {
        xx: 0.12,
        xy: 0.02,
        yx: 0.0,
        yy: 0.1,
    });
    vec![
        link(leader, anchor(0.0, 0.0), 5.0),
        link(leader, node((3.0, 5.0), 0.05, (0.0, 0.0), 0.04), 5.0),
        link(leader, node((4.0, 2.0), 0.05, (1.0, 0.0), 0.04), 5.0),
        correlated,
        link(anchor(0.0, 0.0), anchor(4.0, 3.0), 5.0),
        link(
            pb::NodeState {
                mean: vec2(0.0, 0.0),
                covariance: cov2(0.2, 0.0, 0.0),
                ..Default::default()
            },
            anchor(2.0, 0.0),
            2.0,
        ),
        link(
            node((0.0, 0.0), 0.2, (0.0, 0.0), 0.0),
            anchor(0.5, -0.2),
            4.5,
        ),
        link(
            node((0.0, 0.0), 0.2, (0.0, 0.0), 0.0),
            anchor(9.0, 0.0),
            4.5,
        ),
    ]
}

fn predict_request(
    links: Vec<pb::LinkQuery>,
    method: pb::PredictionMethod,
) -> pb::PredictConnectivityRequest {
    pb::PredictConnectivityRequest {
        links,
        method: method as i32,
        ..Default::default()
    }
}

/// The load generator's seeded links (distances spread around the range, one node in five an
/// anchor): enough links that the server splits the batch over its cores.
fn random_links(count: usize, seed: u64) -> Vec<pb::LinkQuery> {
    let Workload::PredictConnectivity(pool) = Workload::build(
        Rpc::PredictConnectivity,
        count,
        pb::PredictionMethod::Exact,
        Team::Paper,
        seed,
    ) else {
        unreachable!("asked for PredictConnectivity")
    };
    pool.into_iter().next().expect("a pool of requests").links
}

fn predict_cases(w: &mut Writer) {
    use pb::PredictionMethod as M;
    w.predict_both_forms(
        "exact_table1",
        &predict_request(table_one_links(), M::Exact),
    );
    w.predict_both_forms(
        "unspecified_method_is_exact",
        &predict_request(table_one_links(), M::Unspecified),
    );
    w.predict_both_forms(
        "paper_degree_150",
        &pb::PredictConnectivityRequest {
            series_degree: 150,
            ..predict_request(table_one_links(), M::Paper)
        },
    );
    w.predict_both_forms(
        "series_default_degree",
        &predict_request(table_one_links(), M::Series),
    );
    w.predict_both_forms(
        "series_degree_40",
        &pb::PredictConnectivityRequest {
            series_degree: 40,
            ..predict_request(table_one_links(), M::Series)
        },
    );
    w.predict_both_forms(
        "monte_carlo_seeded",
        &pb::PredictConnectivityRequest {
            monte_carlo_samples: 2000,
            seed: 7,
            ..predict_request(table_one_links(), M::MonteCarlo)
        },
    );
    w.predict_both_forms(
        "mean_distance",
        &predict_request(table_one_links(), M::MeanDistance),
    );
    w.predict_both_forms("empty", &predict_request(Vec::new(), M::Exact));
    w.predict_both_forms(
        "random_600_exact",
        &predict_request(random_links(MAX_LINKS, 1), M::Exact),
    );
    w.predict_both_forms(
        "random_600_paper",
        &predict_request(random_links(MAX_LINKS, 2), M::Paper),
    );
}

fn predict_error_cases(w: &mut Writer) {
    use pb::PredictionMethod as M;
    let bad_link = |edit: &dyn Fn(&mut pb::LinkQuery)| {
        let mut links = table_one_links();
        edit(&mut links[1]);
        predict_request(links, M::Exact)
    };
    let nan_mean = bad_link(&|l| l.a.as_mut().unwrap().mean.as_mut().unwrap().x = f64::NAN);
    w.predict_error("nan_mean", &nan_mean);
    w.predict_error("nan_mean_columnar", &columnar(nan_mean));
    let negative_range = bad_link(&|l| l.range = -5.0);
    w.predict_error("negative_range", &negative_range);
    w.predict_error("negative_range_columnar", &columnar(negative_range));
    w.predict_error(
        "infinite_control",
        &bad_link(&|l| l.b.as_mut().unwrap().control = vec2(f64::INFINITY, 0.0)),
    );
    let not_psd = bad_link(&|l| l.b.as_mut().unwrap().covariance = cov2(0.1, 0.5, 0.1));
    w.predict_error("covariance_not_psd", &not_psd);
    w.predict_error("covariance_not_psd_columnar", &columnar(not_psd));
    w.predict_error(
        "cross_covariance_inconsistent",
        &bad_link(&|l| {
            l.cross_covariance = Some(pb::Mat2 {
                xx: 1.0,
                xy: 0.0,
                yx: 0.0,
                yy: 1.0,
            })
        }),
    );
    w.predict_error(
        "unknown_method",
        &pb::PredictConnectivityRequest {
            method: 42,
            ..predict_request(table_one_links(), M::Exact)
        },
    );
    let mut short_column = columnar(predict_request(table_one_links(), M::Exact));
    short_column.link_columns.as_mut().unwrap().b_mean_y.pop();
    w.predict_error("column_too_short", &short_column);
    let too_many = predict_request(random_links(MAX_LINKS + 1, 3), M::Exact);
    w.predict_error("too_many_links", &too_many);
    w.predict_error("too_many_links_columnar", &columnar(too_many));
    w.predict_error(
        "series_degree_over_limit",
        &pb::PredictConnectivityRequest {
            series_degree: Limits::DEFAULT.max_series_degree + 1,
            ..predict_request(table_one_links(), M::Paper)
        },
    );
    w.predict_error(
        "monte_carlo_samples_over_limit",
        &pb::PredictConnectivityRequest {
            monte_carlo_samples: Limits::DEFAULT.max_monte_carlo_samples + 1,
            ..predict_request(table_one_links(), M::MonteCarlo)
        },
    );
}

/// A joint covariance with cross terms for the paper's team (robots r1, r2, r3), SPD: what
/// the team's EKF holds after a few relative measurements.
fn correlated_covariance() -> Vec<f64> {
    // L Lᵀ with a lower-triangular L of positive diagonal.
    let l = [
        [0.30, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.05, 0.28, 0.0, 0.0, 0.0, 0.0],
        [0.10, 0.02, 0.25, 0.0, 0.0, 0.0],
        [0.00, 0.08, 0.04, 0.27, 0.0, 0.0],
        [0.06, -0.03, 0.05, 0.01, 0.22, 0.0],
        [-0.02, 0.07, 0.00, 0.05, 0.03, 0.24],
    ];
    let mut out = vec![0.0; 36];
    for i in 0..6 {
        for j in 0..6 {
            out[i * 6 + j] = (0..6).map(|k| l[i][k] * l[j][k]).sum();
        }
    }
    out
}

fn plan_cases(w: &mut Writer) {
    use pb::{MeasurementModel as Model, PlanningPolicy as Policy, PredictionMethod as M};
    let paper = clamp_load::workload::paper_team;
    w.plan("paper_team_exact", &paper());
    w.plan(
        "paper_team_paper_method",
        &pb::PlanFollowersRequest {
            prediction_method: M::Paper as i32,
            series_degree: 150,
            ..paper()
        },
    );
    w.plan(
        "paper_team_mean_distance_range_model",
        &pb::PlanFollowersRequest {
            policy: Policy::MeanDistance as i32,
            measurement_model: Model::Range as i32,
            range_noise_variance: 0.02,
            ..paper()
        },
    );
    w.plan(
        "paper_team_range_model_expected_cost",
        &pb::PlanFollowersRequest {
            measurement_model: Model::Range as i32,
            ..paper()
        },
    );
    w.plan(
        "paper_team_custom_actions_and_noise",
        &pb::PlanFollowersRequest {
            follower_actions: vec![
                pb::Vec2 { x: 0.5, y: 0.5 },
                pb::Vec2 { x: -0.5, y: 0.0 },
                pb::Vec2 { x: 0.0, y: 0.0 },
            ],
            relative_position_noise: cov2(0.02, 0.005, 0.03),
            measurement_model: Model::RelativePosition as i32,
            epsilon: Some(1e-6),
            delta: Some(1e-3),
            ..paper()
        },
    );
    w.plan(
        "paper_team_monte_carlo_random_tie",
        &pb::PlanFollowersRequest {
            prediction_method: M::MonteCarlo as i32,
            monte_carlo_samples: 500,
            seed: 11,
            tie_break: pb::TieBreak::Random as i32,
            state_budget: 512,
            ..paper()
        },
    );
    w.plan(
        "paper_team_correlated",
        &pb::PlanFollowersRequest {
            covariance: correlated_covariance(),
            ..paper()
        },
    );
    w.plan(
        "paper_team_correlated_assume_independent",
        &pb::PlanFollowersRequest {
            covariance: correlated_covariance(),
            assume_independent: true,
            ..paper()
        },
    );
    w.plan(
        "paper_team_coordinate_descent",
        &pb::PlanFollowersRequest {
            action_budget: 10,
            ..paper()
        },
    );
    let Workload::PlanFollowers(teams) =
        Workload::build(Rpc::PlanFollowers, 0, M::Exact, Team::Generated(4), 5)
    else {
        unreachable!("asked for PlanFollowers")
    };
    w.plan("generated_4_robots", &teams[0]);
}

fn plan_error_cases(w: &mut Writer) {
    use pb::Role;
    let paper = clamp_load::workload::paper_team;
    let mut nan_mean = paper();
    nan_mean.robots[0].mean = vec2(f64::NAN, 3.0);
    w.plan_error("nan_robot_mean", &nan_mean);
    w.plan_error(
        "negative_team_range",
        &pb::PlanFollowersRequest {
            range: -5.0,
            ..paper()
        },
    );
    let mut unknown_role = paper();
    unknown_role.robots[1].role = 9;
    w.plan_error("unknown_role", &unknown_role);
    w.plan_error(
        "unknown_measurement_model",
        &pb::PlanFollowersRequest {
            measurement_model: 7,
            ..paper()
        },
    );
    w.plan_error(
        "unknown_policy",
        &pb::PlanFollowersRequest {
            policy: 5,
            ..paper()
        },
    );
    let mut unspecified_role = paper();
    unspecified_role.robots[2].role = Role::Unspecified as i32;
    w.plan_error("unspecified_role", &unspecified_role);
    let mut no_follower = paper();
    for robot in &mut no_follower.robots {
        robot.role = Role::Leader as i32;
    }
    w.plan_error("no_follower", &no_follower);
    let mut duplicate = paper();
    duplicate.anchors[0].id = "r2".into();
    w.plan_error("duplicate_ids", &duplicate);
    let mut wrong_size = paper();
    wrong_size.covariance.pop();
    w.plan_error("covariance_wrong_size", &wrong_size);
    let mut asymmetric = paper();
    asymmetric.covariance[1] = 0.05;
    w.plan_error("covariance_not_symmetric", &asymmetric);
    w.plan_error(
        "epsilon_out_of_range",
        &pb::PlanFollowersRequest {
            epsilon: Some(0.7),
            ..paper()
        },
    );
    w.plan_error(
        "too_many_actions",
        &pb::PlanFollowersRequest {
            follower_actions: (0..=Limits::DEFAULT.max_actions)
                .map(|i| pb::Vec2 {
                    x: i as f64 * 0.1,
                    y: 0.0,
                })
                .collect(),
            ..paper()
        },
    );
    w.plan_error(
        "state_budget_over_limit",
        &pb::PlanFollowersRequest {
            state_budget: Limits::DEFAULT.max_state_budget as u64 + 1,
            ..paper()
        },
    );
    let mut crowd = paper();
    let template = crowd.robots[2].clone();
    crowd
        .robots
        .extend((0..Limits::DEFAULT.max_robots).map(|i| pb::Robot {
            id: format!("f{i}"),
            ..template.clone()
        }));
    w.plan_error("too_many_robots", &crowd);
}

fn main() {
    let dir = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new("target/cpp-client/fixtures").to_path_buf());
    let mut writer = Writer::new(dir.clone());
    predict_cases(&mut writer);
    predict_error_cases(&mut writer);
    plan_cases(&mut writer);
    plan_error_cases(&mut writer);
    let cases = writer.finish();
    println!("{cases} client fixtures in {}", dir.display());
}
