//! The robots' world over the wire: feasible moves in a workspace, line-of-sight links,
//! robots' own actions and ranges, and every validation error's code and field path.

use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_server::config::ServeConfig;
use tonic::Code;

use crate::common::*;

fn v(x: f64, y: f64) -> pb::Vec2 {
    pb::Vec2 { x, y }
}

fn rectangle(x0: f64, y0: f64, x1: f64, y1: f64) -> pb::Polygon {
    pb::Polygon {
        vertices: vec![v(x0, y0), v(x1, y0), v(x1, y1), v(x0, y1)],
    }
}

fn with_obstacles(obstacles: Vec<pb::Polygon>) -> Option<pb::Workspace> {
    Some(pb::Workspace {
        boundary: None,
        obstacles,
    })
}

fn command<'a>(response: &'a pb::PlanFollowersResponse, id: &str) -> &'a pb::FollowerCommand {
    response
        .commands
        .iter()
        .find(|c| c.robot_id == id)
        .expect("a command per follower")
}

fn control(command: &pb::FollowerCommand) -> (f64, f64) {
    let c = command.control.as_ref().expect("a control");
    (c.x, c.y)
}

fn planned_link(response: &pb::PlanFollowersResponse, a: &str, b: &str) -> f64 {
    response
        .links
        .iter()
        .find(|l| l.node_a == a && l.node_b == b)
        .expect("every possible link is reported")
        .probability
}

fn assert_refused(
    result: Result<impl std::fmt::Debug, tonic::Status>,
    code: Code,
    message_starts: &str,
) {
    let status = result.expect_err("the request must be refused");
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().starts_with(message_starts),
        "message {:?} does not start with {message_starts:?}",
        status.message()
    );
}

/// r2 at (3, 5) walled in on the north, east and west: only South and Stay are feasible,
/// and it is never sent through a wall, under either policy; r3 keeps its five moves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_boxed_follower_is_never_sent_through_a_wall() {
    let server = TestServer::start().await;
    let walls = vec![
        rectangle(2.0, 5.5, 4.0, 5.7),
        rectangle(3.5, 4.2, 3.7, 5.5),
        rectangle(2.3, 4.2, 2.5, 5.5),
    ];
    for policy in [
        pb::PlanningPolicy::ExpectedCost,
        pb::PlanningPolicy::MeanDistance,
    ] {
        let mut request = paper_plan_request();
        request.policy = policy as i32;
        request.workspace = with_obstacles(walls.clone());
        let response = server.plan(request).await.expect("planned");
        let r2 = command(&response, "r2");
        assert_eq!(r2.feasible_actions, 2);
        assert!(
            [(0.0, -1.0), (0.0, 0.0)].contains(&control(r2)),
            "{policy:?}: {:?}",
            control(r2)
        );
        assert_eq!(command(&response, "r3").feasible_actions, 5);
    }
    // Without the walls every follower has its five moves.
    let free = server.plan(paper_plan_request()).await.expect("planned");
    assert!(free.commands.iter().all(|c| c.feasible_actions == 5));
    server.stop().await;
}

/// The move the unbounded plan chooses for a follower, once the boundary cuts its end point
/// off (a slot into a non-convex outline), is no longer chosen, and the new one stays on the
/// map.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn off_map_moves_are_never_chosen() {
    let server = TestServer::start().await;
    let free = server.plan(paper_plan_request()).await.expect("planned");
    let robots: Vec<[f64; 2]> = (0..3).map(robot_position).collect();
    let mut tested = 0;
    for (i, id) in [(1, "r2"), (2, "r3")] {
        let (ux, uy) = control(command(&free, id));
        if (ux, uy) == (0.0, 0.0) {
            continue;
        }
        let [px, py] = robots[i];
        let (dx, dy) = (px + ux, py + uy);
        // The outline of [-20, 20]² with a 1 m wide slot from its bottom edge up to 0.5 m
        // above the chosen end point.
        let (sx0, sx1, sy) = (dx - 0.5, dx + 0.5, dy + 0.5);
        let in_slot = |x: f64, y: f64| (sx0..=sx1).contains(&x) && y <= sy;
        if robots.iter().any(|&[x, y]| in_slot(x, y)) {
            continue;
        }
        let outline = pb::Polygon {
            vertices: vec![
                v(-20.0, -20.0),
                v(sx0, -20.0),
                v(sx0, sy),
                v(sx1, sy),
                v(sx1, -20.0),
                v(20.0, -20.0),
                v(20.0, 20.0),
                v(-20.0, 20.0),
            ],
        };
        let mut request = paper_plan_request();
        request.workspace = Some(pb::Workspace {
            boundary: Some(outline),
            obstacles: Vec::new(),
        });
        let bounded = server.plan(request).await.expect("planned");
        let (bx, by) = control(command(&bounded, id));
        assert!(!in_slot(px + bx, py + by), "{id} sent off the map");
        assert_ne!((bx, by), (ux, uy), "{id}");
        assert_eq!(command(&bounded, id).feasible_actions, 4, "{id}");
        tested += 1;
    }
    assert!(tested > 0, "the unbounded plan moves a follower: {free:?}");
    server.stop().await;
}

/// A wall between the anchor and r1 blocks their link under LINE_OF_SIGHT (probability ~0,
/// against ~1 under DISK); without obstacles, or under DISK, answers are bit for bit today's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wall_blocks_line_of_sight_links() {
    let server = TestServer::start().await;
    let wall = rectangle(-2.0, 1.4, 2.0, 1.6);
    let disk = server
        .predict(predict_request(
            paper_links(PAPER_CONTROLS),
            pb::PredictionMethod::Exact,
        ))
        .await
        .expect("predicted");
    // Link 0 is A–r1 (Table I's order).
    assert!(disk.links[0].probability > 0.99, "{:?}", disk.links[0]);
    let mut sight = predict_request(paper_links(PAPER_CONTROLS), pb::PredictionMethod::Exact);
    sight.link_model = pb::LinkModel::LineOfSight as i32;
    sight.workspace = with_obstacles(vec![wall.clone()]);
    let blocked = server.predict(sight.clone()).await.expect("predicted");
    assert!(
        blocked.links[0].probability < 1e-3,
        "{:?}",
        blocked.links[0]
    );
    // r1–r2 and r2–r3 are far from the wall: unchanged, bit for bit.
    for i in [3, 5] {
        assert_eq!(blocked.links[i], disk.links[i], "link {i}");
    }
    // The columnar form answers the same.
    let mut columnar = sight.clone();
    columnar.link_columns = Some(clamp_api::convert::client::columnar_links(&sight.links));
    columnar.links.clear();
    let columns = server.predict(columnar).await.expect("predicted");
    let columns = columns.prediction_columns.expect("columns");
    for (i, link) in blocked.links.iter().enumerate() {
        assert_eq!(columns.probability[i], link.probability, "link {i}");
    }
    // DISK with the wall, and LINE_OF_SIGHT without obstacles: today's answer.
    let mut disk_with_wall = sight.clone();
    disk_with_wall.link_model = pb::LinkModel::Disk as i32;
    let mut sight_without = sight.clone();
    sight_without.workspace = None;
    for request in [disk_with_wall, sight_without] {
        assert_eq!(server.predict(request).await.expect("predicted"), disk);
    }
    // The planner sees the same: A–r1 blocked in its predicted links.
    let mut plan = paper_plan_request();
    plan.link_model = pb::LinkModel::LineOfSight as i32;
    plan.workspace = with_obstacles(vec![wall]);
    let planned = server.plan(plan).await.expect("planned");
    assert!(planned_link(&planned, "r1", "A") < 1e-3);
    let free = server.plan(paper_plan_request()).await.expect("planned");
    assert!(planned_link(&free, "r1", "A") > 0.99);
    server.stop().await;
}

/// A follower's own actions replace the shared set (its command is one of them, its count
/// reported); a robot's own range makes its links' range the smaller of the two ends'.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_have_their_own_actions_and_ranges() {
    let server = TestServer::start().await;
    let mut request = paper_plan_request();
    let own = [v(0.5, 0.0), v(0.0, 0.5), v(0.0, 0.0)];
    request.robots[1].actions = own.to_vec();
    request.robots[0].range = Some(2.0);
    request.robots[2].range = Some(8.0);
    let response = server.plan(request).await.expect("planned");
    let r2 = command(&response, "r2");
    assert_eq!(r2.feasible_actions, 3);
    assert!(own.iter().any(|a| (a.x, a.y) == control(r2)));
    assert_eq!(command(&response, "r3").feasible_actions, 5);
    // r1–A: range min(2, 5) = 2 after r1's move (0.6, 0.8); the same link predicted alone.
    let mut link = paper_links(PAPER_CONTROLS)[0];
    assert_eq!(
        link.b.as_ref().unwrap().mean,
        vec2(0.0, 3.0),
        "link 0 is A–r1"
    );
    link.range = 2.0;
    let alone = server
        .predict(predict_request(vec![link], pb::PredictionMethod::Exact))
        .await
        .expect("predicted");
    let planned = planned_link(&response, "r1", "A");
    assert!(planned < 0.1, "{planned}");
    assert!((planned - alone.links[0].probability).abs() < 1e-14);
    // r3–A: min(8, 5) = 5, the request's range: r3's larger radio does not reach further.
    let base = server.plan(paper_plan_request()).await.expect("planned");
    if control(command(&base, "r3")) == control(command(&response, "r3")) {
        assert_eq!(
            planned_link(&base, "r3", "A"),
            planned_link(&response, "r3", "A")
        );
    }
    server.stop().await;
}

/// Every validation error of the world: INVALID_ARGUMENT with its field path and reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn world_validation_names_the_field() {
    let server = TestServer::start().await;
    let plan_with = |edit: &dyn Fn(&mut pb::PlanFollowersRequest)| {
        let mut request = paper_plan_request();
        edit(&mut request);
        request
    };
    let cases: Vec<(pb::PlanFollowersRequest, &str)> = vec![
        (
            plan_with(&|r| {
                r.workspace = Some(pb::Workspace {
                    boundary: Some(pb::Polygon {
                        vertices: vec![v(0.0, 0.0), v(1.0, 0.0)],
                    }),
                    obstacles: Vec::new(),
                })
            }),
            "workspace.boundary.vertices: a polygon needs at least 3 vertices (got 2)",
        ),
        (
            plan_with(&|r| {
                r.workspace = with_obstacles(vec![pb::Polygon {
                    vertices: vec![v(0.0, 0.0), v(f64::NAN, 1.0), v(1.0, 1.0)],
                }])
            }),
            "workspace.obstacles[0].vertices[1].x: must be finite (got NaN)",
        ),
        (
            plan_with(&|r| {
                r.workspace = with_obstacles(vec![
                    rectangle(8.0, 8.0, 9.0, 9.0),
                    pb::Polygon {
                        vertices: vec![v(6.0, 6.0), v(7.0, 7.0), v(7.0, 6.0), v(6.0, 7.0)],
                    },
                ])
            }),
            "workspace.obstacles[1]: not simple: edges 0 and 2 intersect",
        ),
        (
            plan_with(&|r| {
                r.workspace = Some(pb::Workspace {
                    boundary: Some(rectangle(-1.0, -1.0, 4.5, 4.5)),
                    obstacles: Vec::new(),
                })
            }),
            "robots[1].mean: outside workspace.boundary",
        ),
        (
            plan_with(&|r| r.workspace = with_obstacles(vec![rectangle(3.5, 1.5, 4.5, 2.5)])),
            "robots[2].mean: inside workspace.obstacles[0]",
        ),
        (
            plan_with(&|r| {
                r.workspace = with_obstacles(vec![
                    rectangle(8.0, 8.0, 9.0, 9.0),
                    rectangle(-0.5, -0.5, 0.5, 0.5),
                ])
            }),
            "anchors[0].position: inside workspace.obstacles[1]",
        ),
        (
            // r2 at (3, 5) in a cell of 0.8 m: every 1 m move meets a wall, and Stay is not
            // among its own actions.
            plan_with(&|r| {
                r.robots[1].actions = vec![v(0.0, 1.0), v(1.0, 0.0)];
                r.workspace = with_obstacles(vec![
                    rectangle(2.0, 5.4, 4.0, 5.6),
                    rectangle(3.4, 4.0, 3.6, 5.4),
                ]);
            }),
            "robots[1]: follower \"r2\" has no feasible move: each of its 2 candidate moves",
        ),
        (
            plan_with(&|r| r.robots[0].range = Some(0.0)),
            "robots[0].range: must be finite, > 0 and at most 1e12 (got 0)",
        ),
        (
            plan_with(&|r| r.robots[2].actions = vec![v(0.0, 0.0), v(f64::INFINITY, 0.0)]),
            "robots[2].actions[1].x: must be finite (got inf)",
        ),
        (
            plan_with(&|r| r.link_model = 7),
            "link_model: unknown enum value 7",
        ),
    ];
    for (request, message) in cases {
        assert_refused(server.plan(request).await, Code::InvalidArgument, message);
    }
    // PredictConnectivity: a node inside an obstacle, nested and columnar.
    let mut request = predict_request(paper_links(PAPER_CONTROLS), pb::PredictionMethod::Exact);
    request.workspace = with_obstacles(vec![rectangle(-0.5, -0.5, 0.5, 0.5)]);
    assert_refused(
        server.predict(request.clone()).await,
        Code::InvalidArgument,
        "links[0].a.mean: inside workspace.obstacles[0]",
    );
    request.link_columns = Some(clamp_api::convert::client::columnar_links(&request.links));
    request.links.clear();
    assert_refused(
        server.predict(request).await,
        Code::InvalidArgument,
        "link_columns.a_mean[0]: inside workspace.obstacles[0]",
    );
    let mut request = predict_request(paper_links(PAPER_CONTROLS), pb::PredictionMethod::Exact);
    request.link_model = 3;
    assert_refused(
        server.predict(request).await,
        Code::InvalidArgument,
        "link_model: unknown enum value 3",
    );
    server.stop().await;
}

/// `--max-polygon-vertices`, `--max-obstacles` and `max_actions` on a robot's own actions.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn world_limits_are_resource_exhausted() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_polygon_vertices: 4,
            max_obstacles: 1,
            max_actions: 3,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let mut request = paper_plan_request();
    request.follower_actions = vec![v(0.0, 1.0), v(0.0, 0.0)];
    let pentagon = pb::Polygon {
        vertices: vec![
            v(-10.0, -10.0),
            v(10.0, -10.0),
            v(10.0, 10.0),
            v(0.0, 12.0),
            v(-10.0, 10.0),
        ],
    };
    let mut too_many_vertices = request.clone();
    too_many_vertices.workspace = Some(pb::Workspace {
        boundary: Some(pentagon),
        obstacles: Vec::new(),
    });
    assert_refused(
        server.plan(too_many_vertices).await,
        Code::ResourceExhausted,
        "workspace.boundary.vertices: 5 exceeds the limit max_polygon_vertices = 4",
    );
    let mut too_many_obstacles = request.clone();
    too_many_obstacles.workspace = with_obstacles(vec![
        rectangle(8.0, 8.0, 9.0, 9.0),
        rectangle(-8.0, 8.0, -7.0, 9.0),
    ]);
    assert_refused(
        server.plan(too_many_obstacles.clone()).await,
        Code::ResourceExhausted,
        "workspace.obstacles: 2 exceeds the limit max_obstacles = 1",
    );
    let mut predict = predict_request(paper_links(PAPER_CONTROLS), pb::PredictionMethod::Exact);
    predict.workspace = too_many_obstacles.workspace.clone();
    assert_refused(
        server.predict(predict).await,
        Code::ResourceExhausted,
        "workspace.obstacles: 2 exceeds the limit max_obstacles = 1",
    );
    let mut too_many_actions = request.clone();
    too_many_actions.robots[2].actions = vec![v(0.0, 0.0); 4];
    assert_refused(
        server.plan(too_many_actions).await,
        Code::ResourceExhausted,
        "robots[2].actions: 4 exceeds the limit max_actions = 3",
    );
    // At the limits: planned.
    request.workspace = with_obstacles(vec![rectangle(8.0, 8.0, 9.0, 9.0)]);
    request.robots[2].actions = vec![v(0.0, 0.0); 3];
    assert!(server.plan(request).await.is_ok());
    server.stop().await;
}
