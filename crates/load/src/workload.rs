//! What the load generator sends: seeded, pre-built requests for each RPC.
//!
//! Requests are built once before the run and cycled through, so that the client spends its
//! CPU on the wire, not on random numbers (client and server share the same cores in the
//! benchmarks).

use std::fmt;
use std::str::FromStr;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use clamp_domain::{belief, table1};

use clamp_api::pb::{
    Anchor, Cov2, LinkQuery, NodeState, PlanFollowersRequest, PredictConnectivityRequest,
    PredictionMethod, Robot, Role, Vec2,
};

/// Distinct requests pre-built per workload; workers cycle through them.
const POOL_SIZE: usize = 16;

/// The RPC under load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rpc {
    /// `clamp.v1.PlannerService/PredictConnectivity`.
    PredictConnectivity,
    /// `clamp.v1.PlannerService/PlanFollowers`.
    PlanFollowers,
    /// `grpc.health.v1.Health/Check` for the whole server: the empty-RPC baseline.
    Health,
}

impl Rpc {
    /// The name used on the command line and in summaries.
    pub fn name(self) -> &'static str {
        match self {
            Rpc::PredictConnectivity => "predict-connectivity",
            Rpc::PlanFollowers => "plan-followers",
            Rpc::Health => "health",
        }
    }
}

impl fmt::Display for Rpc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The team planned by `PlanFollowers`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Team {
    /// The paper's Table I: anchor A = (0, 0); r1 = (0, 3) the leader, r2 = (3, 5) and
    /// r3 = (4, 2) followers; rho = 5 m, covariance 0.1 I, Q = 0.04 I.
    Paper,
    /// A seeded random team of this many robots (at least 2) around one anchor.
    Generated(usize),
}

/// The largest generated team (the server's own default limit is 32 robots): beyond it a
/// request would only measure the refusal, at the cost of building it.
pub const MAX_TEAM: usize = 1000;
/// The most links per generated PredictConnectivity request: the server's default limit.
/// The 16 requests are built before the run, so this also bounds the generator's memory
/// (~18 MB per 100,000-link request on the wire, a few times that as messages).
pub const MAX_LINKS: usize = 100_000;

impl FromStr for Team {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("paper") {
            return Ok(Team::Paper);
        }
        match s.parse::<usize>() {
            Ok(n) if (2..=MAX_TEAM).contains(&n) => Ok(Team::Generated(n)),
            _ => Err(format!(
                "team must be `paper` or a robot count from 2 to {MAX_TEAM}, not `{s}`"
            )),
        }
    }
}

impl fmt::Display for Team {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Team::Paper => f.write_str("paper"),
            Team::Generated(n) => write!(f, "{n}"),
        }
    }
}

/// The pre-built requests of one run.
#[derive(Debug, Clone)]
pub enum Workload {
    PredictConnectivity(Vec<PredictConnectivityRequest>),
    PlanFollowers(Vec<PlanFollowersRequest>),
    Health,
}

impl Workload {
    /// Builds the requests for `rpc`: `links` links per PredictConnectivity request computed
    /// with `method`, or `team` for PlanFollowers; deterministic given `seed`.
    pub fn build(rpc: Rpc, links: usize, method: PredictionMethod, team: Team, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        match rpc {
            Rpc::PredictConnectivity => Workload::PredictConnectivity(
                (0..POOL_SIZE)
                    .map(|_| PredictConnectivityRequest {
                        links: (0..links).map(|_| random_link(&mut rng)).collect(),
                        method: method as i32,
                        seed: rng.random(),
                        ..Default::default()
                    })
                    .collect(),
            ),
            Rpc::PlanFollowers => Workload::PlanFollowers(match team {
                Team::Paper => vec![paper_team()],
                Team::Generated(n) => (0..POOL_SIZE)
                    .map(|_| generated_team(n, &mut rng))
                    .collect(),
            }),
            Rpc::Health => Workload::Health,
        }
    }

    /// The same PlanFollowers requests, each with the planning-time budget `budget`; other
    /// workloads are returned as they are.
    pub fn with_planning_time(self, budget: std::time::Duration) -> Self {
        match self {
            Workload::PlanFollowers(pool) => Workload::PlanFollowers(
                pool.into_iter()
                    .map(|request| PlanFollowersRequest {
                        planning_time: Some(prost_types::Duration {
                            seconds: budget.as_secs().min(i64::MAX as u64) as i64,
                            nanos: budget.subsec_nanos() as i32,
                        }),
                        ..request
                    })
                    .collect(),
            ),
            other => other,
        }
    }

    /// The same PlanFollowers requests looking `horizon` steps ahead (each leader keeps its
    /// `control` at every step); other workloads are returned as they are.
    pub fn with_horizon(self, horizon: u32) -> Self {
        match self {
            Workload::PlanFollowers(pool) => Workload::PlanFollowers(
                pool.into_iter()
                    .map(|request| PlanFollowersRequest { horizon, ..request })
                    .collect(),
            ),
            other => other,
        }
    }

    /// The same PredictConnectivity requests with their links sent as `link_columns` (the
    /// compact wire form); other workloads are returned as they are.
    pub fn columnar(self) -> Self {
        match self {
            Workload::PredictConnectivity(pool) => Workload::PredictConnectivity(
                pool.into_iter()
                    .map(|request| PredictConnectivityRequest {
                        link_columns: Some(clamp_api::convert::client::columnar_links(
                            &request.links,
                        )),
                        links: Vec::new(),
                        ..request
                    })
                    .collect(),
            ),
            other => other,
        }
    }

    /// Work items in one request (links for PredictConnectivity), for the items/s figure.
    pub fn items_per_request(&self) -> Option<(&'static str, usize)> {
        match self {
            Workload::PredictConnectivity(pool) => pool.first().map(|r| {
                let columns = r.link_columns.as_ref().map_or(0, |c| c.range.len());
                ("links", r.links.len() + columns)
            }),
            _ => None,
        }
    }
}

fn vec2(x: f64, y: f64) -> Option<Vec2> {
    Some(Vec2 { x, y })
}

fn isotropic(variance: f64) -> Option<Cov2> {
    Some(Cov2 {
        xx: variance,
        xy: 0.0,
        yy: variance,
    })
}

/// A random SPD covariance with standard deviations in [0.05, 0.7] m and correlation in
/// (-0.8, 0.8): the spread of beliefs a fleet actually holds after some EKF steps.
fn random_covariance(rng: &mut impl Rng) -> Cov2 {
    let sx: f64 = rng.random_range(0.05..0.7);
    let sy: f64 = rng.random_range(0.05..0.7);
    let rho: f64 = rng.random_range(-0.8..0.8);
    Cov2 {
        xx: sx * sx,
        xy: rho * sx * sy,
        yy: sy * sy,
    }
}

/// A move of at most 1 m in any direction (the paper's action length).
fn random_control(rng: &mut impl Rng) -> Vec2 {
    let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let length: f64 = rng.random_range(0.0..=1.0);
    Vec2 {
        x: length * angle.cos(),
        y: length * angle.sin(),
    }
}

/// A link between two nodes whose distance is spread around the range (where predictions are
/// hard and the series needs its regulations), one node in five being an anchor.
fn random_link(rng: &mut impl Rng) -> LinkQuery {
    let range: f64 = rng.random_range(3.0..10.0);
    let distance: f64 = range * rng.random_range(0.3..1.7);
    let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let ax: f64 = rng.random_range(-50.0..50.0);
    let ay: f64 = rng.random_range(-50.0..50.0);
    let a_is_anchor = rng.random_bool(0.2);
    let a = NodeState {
        mean: vec2(ax, ay),
        covariance: Some(if a_is_anchor {
            Cov2::default()
        } else {
            random_covariance(rng)
        }),
        control: Some(if a_is_anchor {
            Vec2::default()
        } else {
            random_control(rng)
        }),
        motion_noise: if a_is_anchor {
            Some(Cov2::default())
        } else {
            isotropic(rng.random_range(0.01..0.1))
        },
    };
    let b = NodeState {
        mean: vec2(ax + distance * angle.cos(), ay + distance * angle.sin()),
        covariance: Some(random_covariance(rng)),
        control: Some(random_control(rng)),
        motion_noise: isotropic(rng.random_range(0.01..0.1)),
    };
    LinkQuery {
        a: Some(a),
        b: Some(b),
        range,
        cross_covariance: None,
    }
}

/// The paper's team (Section V, Table I). The leader heads 1 m towards the opposite
/// diagonal corner of a 10 m x 10 m field.
pub fn paper_team() -> PlanFollowersRequest {
    let step = table1::leader_step();
    let robots = table1::ROBOTS
        .iter()
        .map(|&(id, role, [x, y])| match role {
            belief::Role::Leader => robot(id, Role::Leader, x, y, (step.x, step.y)),
            belief::Role::Follower => robot(id, Role::Follower, x, y, (0.0, 0.0)),
        })
        .collect();
    team_request(robots, table1::RANGE)
}

/// `n` robots spread over a disc, the first third (at least one) leaders, every robot
/// within a few metres of a neighbour so that the link states matter.
fn generated_team(n: usize, rng: &mut impl Rng) -> PlanFollowersRequest {
    let leaders = (n / 3).max(1);
    let radius = 2.0 * (n as f64).sqrt() + 2.0;
    let robots = (0..n)
        .map(|i| {
            let role = if i < leaders {
                Role::Leader
            } else {
                Role::Follower
            };
            let control = if role == Role::Leader {
                let c = random_control(rng);
                (c.x, c.y)
            } else {
                (0.0, 0.0)
            };
            let x = rng.random_range(-radius..radius);
            let y = rng.random_range(-radius..radius);
            robot(&format!("r{}", i + 1), role, x, y, control)
        })
        .collect();
    team_request(robots, 5.0)
}

fn robot(id: &str, role: Role, x: f64, y: f64, control: (f64, f64)) -> Robot {
    Robot {
        id: id.to_owned(),
        role: role as i32,
        mean: vec2(x, y),
        motion_noise: isotropic(0.04),
        control: vec2(control.0, control.1),
        ..Robot::default()
    }
}

/// A request with anchor A at the origin and joint covariance 0.1 I.
fn team_request(robots: Vec<Robot>, range: f64) -> PlanFollowersRequest {
    let dim = 2 * robots.len();
    let mut covariance = vec![0.0; dim * dim];
    for i in 0..dim {
        covariance[i * dim + i] = 0.1;
    }
    PlanFollowersRequest {
        robots,
        anchors: vec![Anchor {
            id: table1::ANCHOR.0.to_owned(),
            position: vec2(table1::ANCHOR.1[0], table1::ANCHOR.1[1]),
        }],
        covariance,
        range,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_team_matches_table_one_distances() {
        let request = paper_team();
        let mut nodes = vec![(0.0, 0.0)];
        nodes.extend(request.robots.iter().map(|r| {
            let m = r.mean.unwrap();
            (m.x, m.y)
        }));
        let distance = |i: usize, j: usize| {
            let (a, b): ((f64, f64), (f64, f64)) = (nodes[i], nodes[j]);
            (a.0 - b.0).hypot(a.1 - b.1)
        };
        // Table I: {A,r1} {A,r2} {A,r3} {r1,r2} {r1,r3} {r2,r3}.
        let table = [3.0, 5.83, 4.47, 3.61, 4.12, 3.16];
        let pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
        for ((i, j), expected) in pairs.into_iter().zip(table) {
            assert!((distance(i, j) - expected).abs() < 0.005, "{i}-{j}");
        }
        assert_eq!(request.covariance.len(), 36);
        assert_eq!(request.range, 5.0);
    }

    #[test]
    fn a_horizon_reaches_every_plan_request_only() {
        let plans = Workload::build(
            Rpc::PlanFollowers,
            0,
            PredictionMethod::Exact,
            Team::Generated(4),
            3,
        )
        .with_horizon(3);
        let Workload::PlanFollowers(pool) = plans else {
            panic!("not a plan workload")
        };
        assert!(!pool.is_empty() && pool.iter().all(|r| r.horizon == 3));
        let links = Workload::build(
            Rpc::PredictConnectivity,
            5,
            PredictionMethod::Exact,
            Team::Paper,
            3,
        )
        .with_horizon(3);
        assert!(matches!(links, Workload::PredictConnectivity(_)));
    }

    #[test]
    fn workloads_are_deterministic_given_a_seed() {
        let build = |seed| {
            Workload::build(
                Rpc::PredictConnectivity,
                10,
                PredictionMethod::Exact,
                Team::Paper,
                seed,
            )
        };
        let (Workload::PredictConnectivity(a), Workload::PredictConnectivity(b)) =
            (build(7), build(7))
        else {
            panic!("wrong workload");
        };
        assert_eq!(a, b);
        let Workload::PredictConnectivity(c) = build(8) else {
            panic!("wrong workload");
        };
        assert_ne!(a, c);
    }

    #[test]
    fn random_links_are_valid_queries() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let link = random_link(&mut rng);
            assert!(link.range > 0.0);
            for node in [link.a.unwrap(), link.b.unwrap()] {
                let c = node.covariance.unwrap();
                assert!(c.xx >= 0.0 && c.yy >= 0.0 && c.xx * c.yy - c.xy * c.xy >= 0.0);
                let u = node.control.unwrap();
                assert!(u.x.hypot(u.y) <= 1.0 + 1e-12);
            }
        }
    }

    #[test]
    fn team_parses_paper_or_count() {
        assert_eq!("paper".parse::<Team>(), Ok(Team::Paper));
        assert_eq!("6".parse::<Team>(), Ok(Team::Generated(6)));
        assert!("1".parse::<Team>().is_err());
        assert!("many".parse::<Team>().is_err());
        assert_eq!("1000".parse::<Team>(), Ok(Team::Generated(MAX_TEAM)));
        let too_many = "1001".parse::<Team>().unwrap_err();
        assert!(too_many.contains("from 2 to 1000"), "{too_many}");
    }
}
