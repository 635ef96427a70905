//! A simulation scenario as a file (TOML or JSON): the team, the world's noise, the policy.
//!
//! Parsing checks everything a run relies on ("parse, don't validate"): once a [`Scenario`]
//! is built through [`Scenario::from_toml`], [`Scenario::from_json`] or
//! [`Scenario::validate`], the simulator does not re-check it.

use std::path::Path;

use nalgebra::{Matrix2, Vector2};

use clamp_domain::belief::Role;
use clamp_domain::link::{CovarianceError, DEFAULT_SERIES_DEGREE, Method, check_covariance};
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{HorizonObjective, Policy, TieBreak};
use clamp_domain::table1;
use clamp_domain::world::{LinkModel, Polygon, Workspace};

/// A 2-D vector in a scenario file: `[x, y]`.
pub(crate) type Vec2 = [f64; 2];
/// A 2×2 matrix in a scenario file, row-major: `[[xx, xy], [yx, yy]]`.
pub(crate) type Mat2 = [[f64; 2]; 2];

/// A node's part in the scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeRole {
    /// Known position, never moves.
    Anchor,
    /// Moves straight toward `leader_goal`; its uncertainty is the cost.
    Leader,
    /// Moves as the planner says.
    Follower,
}

/// One node of the team.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub id: String,
    pub role: NodeRole,
    /// True initial position (m).
    pub position: Vec2,
    /// Overrides the scenario's `initial_covariance` for this robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_covariance: Option<Mat2>,
    /// Overrides the scenario's `motion_noise` for this robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion_noise: Option<Mat2>,
}

/// The sensor the team carries (eqs. 22–23) and its noise.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "model", deny_unknown_fields)]
pub enum MeasurementSpec {
    /// z = p_i − p_j + v, v ~ N(0, noise) (eq. 22).
    RelativePosition { noise: Mat2 },
    /// z = ‖p_i − p_j‖ + v, v ~ N(0, noise_variance) (eq. 23).
    Range { noise_variance: f64 },
}

impl MeasurementSpec {
    /// The domain model.
    pub fn model(&self) -> MeasurementModel {
        match *self {
            Self::RelativePosition { noise } => MeasurementModel::RelativePosition {
                noise: matrix(noise),
            },
            Self::Range { noise_variance } => MeasurementModel::Range { noise_variance },
        }
    }
}

/// How the OS-MDP predicts links (a serde mirror of [`Method`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MethodSpec {
    #[default]
    Exact,
    Paper {
        #[serde(default = "default_degree")]
        degree: u32,
    },
    Series {
        #[serde(default = "default_degree")]
        degree: u32,
    },
    MonteCarlo {
        samples: u32,
        seed: u64,
    },
    MeanDistance,
}

fn default_degree() -> u32 {
    DEFAULT_SERIES_DEGREE
}

impl MethodSpec {
    /// The domain method.
    pub fn method(&self) -> Method {
        match *self {
            Self::Exact => Method::Exact,
            Self::Paper { degree } => Method::Paper { degree },
            Self::Series { degree } => Method::Series { degree },
            Self::MonteCarlo { samples, seed } => Method::MonteCarlo { samples, seed },
            Self::MeanDistance => Method::MeanDistance,
        }
    }

    /// A short label for tables and file names.
    pub fn label(&self) -> String {
        match *self {
            Self::Exact => "exact".into(),
            Self::Paper { degree } => format!("paper{degree}"),
            Self::Series { degree } => format!("series{degree}"),
            Self::MonteCarlo { samples, .. } => format!("mc{samples}"),
            Self::MeanDistance => "mean_distance".into(),
        }
    }
}

/// When the planner assumes a link exists (a serde mirror of [`LinkModel`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkModelSpec {
    /// Within range (eq. 3).
    #[default]
    Disk,
    /// Within range and in line of sight.
    LineOfSight,
}

impl LinkModelSpec {
    /// The domain model.
    pub fn model(self) -> LinkModel {
        match self {
            Self::Disk => LinkModel::Disk,
            Self::LineOfSight => LinkModel::LineOfSight,
        }
    }
}

/// A scenario's map. The world confines every robot to it (a true move whose segment leaves
/// the boundary or meets an obstacle is stopped where it started) and a true link needs line
/// of sight; the planner is given the map and `planner_link_model`.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSpec {
    /// The outline, `[[x, y], …]`; absent: unbounded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub boundary: Option<Vec<Vec2>>,
    /// Obstacles (walls), each a simple polygon.
    #[serde(default)]
    pub obstacles: Vec<Vec<Vec2>>,
    /// What the planner assumes of links (the world always needs line of sight).
    #[serde(default)]
    pub planner_link_model: LinkModelSpec,
}

impl MapSpec {
    /// The map as a workspace (valid: checked by [`Scenario::validate`]).
    pub fn workspace(&self) -> Result<Workspace, ScenarioError> {
        let polygon = |what: String, vertices: &[Vec2]| {
            Polygon::new(vertices.iter().map(|&v| vector(v)).collect()).map_err(|e| {
                ScenarioError::OutOfRange {
                    what: format!("{what}: {e}"),
                }
            })
        };
        Ok(Workspace {
            boundary: self
                .boundary
                .as_ref()
                .map(|b| polygon("map.boundary".into(), b))
                .transpose()?,
            obstacles: self
                .obstacles
                .iter()
                .enumerate()
                .map(|(i, o)| polygon(format!("map.obstacles[{i}]"), o))
                .collect::<Result<_, _>>()?,
        })
    }
}

/// A complete simulation scenario.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default)]
    pub name: String,
    /// Anchors, leaders and followers; at least one leader and one follower.
    pub nodes: Vec<NodeSpec>,
    /// Every robot's initial position covariance (m²), unless the node overrides it.
    pub initial_covariance: Mat2,
    /// Every robot's motion noise Q (m² per step, eq. 21), unless the node overrides it.
    pub motion_noise: Mat2,
    pub measurement: MeasurementSpec,
    /// Range ρ (m), eq. (3).
    pub range: f64,
    /// Where every leader heads.
    pub leader_goal: Vec2,
    /// A leader's step length (m); the paper's 1 m.
    #[serde(default = "default_leader_speed")]
    pub leader_speed: f64,
    /// Number of planning steps.
    pub steps: usize,
    #[serde(default)]
    pub policy: Policy,
    /// Link prediction of the OS-MDP (ignored by the mean-distance baseline).
    #[serde(default)]
    pub method: MethodSpec,
    #[serde(default)]
    pub tie_break: TieBreak,
    /// Use the joint belief's cross-covariances when predicting links (the planner's
    /// default); `false` predicts as if robots were independent, as the paper does.
    #[serde(default = "default_true")]
    pub correlated_links: bool,
    /// Seed of every random draw of the run (initial estimate, motion, measurements).
    pub seed: u64,
    /// Planning-time budget per step, in seconds (the planner answers its best plan so far
    /// when it runs out); absent: none. With a budget the plans depend on the machine's
    /// speed, so a run is no longer reproducible bit for bit from its seed.
    #[serde(default)]
    pub planning_time: Option<f64>,
    /// Steps the followers' planner looks ahead (0 or 1: the OS-MDP; the server allows up
    /// to its --max-horizon, 4 by default).
    #[serde(default)]
    pub horizon: usize,
    /// Looking ahead, link states of a step before the last lighter than this are bounded
    /// instead of expanded (`horizon_prune_probability`); absent: the service's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon_prune_probability: Option<f64>,
    /// Looking ahead, what is minimised: `final_trace` (default) or `sum_of_traces`.
    #[serde(default)]
    pub horizon_objective: HorizonObjectiveSpec,
    /// The map; absent: the paper's empty plane.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<MapSpec>,
}

/// What a look-ahead minimises ([`HorizonObjective`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HorizonObjectiveSpec {
    #[default]
    FinalTrace,
    SumOfTraces,
}

impl HorizonObjectiveSpec {
    pub fn objective(self) -> HorizonObjective {
        match self {
            Self::FinalTrace => HorizonObjective::FinalTrace,
            Self::SumOfTraces => HorizonObjective::SumOfTraces,
        }
    }
}

/// The largest `horizon` a scenario may ask for: the service's default `--max-horizon`.
pub(crate) const MAX_HORIZON: usize = 4;

fn default_leader_speed() -> f64 {
    1.0
}

fn default_true() -> bool {
    true
}

/// Why a scenario is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("parsing TOML: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("parsing JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("the scenario has no leader")]
    NoLeader,
    #[error("the scenario has no follower")]
    NoFollower,
    #[error("node id {0:?} is used twice")]
    DuplicateId(String),
    #[error("{what} must be finite")]
    NotFinite { what: String },
    #[error("{what}")]
    OutOfRange { what: String },
    #[error("{what}: {source}")]
    Covariance {
        what: String,
        source: CovarianceError,
    },
    #[error("{what} must be > 0 (got {value})")]
    NotPositive { what: String, value: f64 },
}

impl Scenario {
    /// Reads a `.json` file as JSON and anything else as TOML.
    pub fn from_path(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.display().to_string(),
            source,
        })?;
        if path.extension().is_some_and(|e| e == "json") {
            Self::from_json(&text)
        } else {
            Self::from_toml(&text)
        }
    }

    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let scenario: Self = toml::from_str(text)?;
        scenario.validate()?;
        Ok(scenario)
    }

    pub fn from_json(text: &str) -> Result<Self, ScenarioError> {
        let scenario: Self = serde_json::from_str(text)?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Checks what the simulator relies on.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if !self.nodes.iter().any(|n| n.role == NodeRole::Leader) {
            return Err(ScenarioError::NoLeader);
        }
        if !self.nodes.iter().any(|n| n.role == NodeRole::Follower) {
            return Err(ScenarioError::NoFollower);
        }
        for (i, node) in self.nodes.iter().enumerate() {
            if self.nodes[..i].iter().any(|m| m.id == node.id) {
                return Err(ScenarioError::DuplicateId(node.id.clone()));
            }
            finite(&format!("position of {}", node.id), &node.position)?;
            if let Some(c) = node.initial_covariance {
                covariance(&format!("initial_covariance of {}", node.id), c)?;
            }
            if let Some(c) = node.motion_noise {
                covariance(&format!("motion_noise of {}", node.id), c)?;
            }
        }
        covariance("initial_covariance", self.initial_covariance)?;
        covariance("motion_noise", self.motion_noise)?;
        match self.measurement {
            MeasurementSpec::RelativePosition { noise } => {
                covariance("measurement noise", noise)?;
                let (l, _) = clamp_domain::link::eigen_sorted(&matrix(noise));
                positive("smallest eigenvalue of the measurement noise", l[0])?;
            }
            MeasurementSpec::Range { noise_variance } => {
                positive("measurement noise_variance", noise_variance)?;
            }
        }
        positive("range", self.range)?;
        positive("leader_speed", self.leader_speed)?;
        if let Some(map) = &self.map {
            let workspace = map.workspace()?;
            for node in &self.nodes {
                let p = vector(node.position);
                if let Some(k) = workspace.obstacle_at(p) {
                    return Err(ScenarioError::OutOfRange {
                        what: format!("{} is inside map.obstacles[{k}]", node.id),
                    });
                }
                if node.role != NodeRole::Anchor && !workspace.within_boundary(p) {
                    return Err(ScenarioError::OutOfRange {
                        what: format!("{} is outside map.boundary", node.id),
                    });
                }
            }
        }
        finite("leader_goal", &self.leader_goal)?;
        if let Some(seconds) = self.planning_time {
            // Zero is a budget too (the first joint action, unrefined).
            finite("planning_time", &[seconds])?;
            if !(0.0..=3600.0).contains(&seconds) {
                return Err(ScenarioError::OutOfRange {
                    what: format!("planning_time must be between 0 and 3600 s (got {seconds})"),
                });
            }
        }
        if let Some(p) = self.horizon_prune_probability
            && !(p.is_finite() && (0.0..1.0).contains(&p))
        {
            return Err(ScenarioError::OutOfRange {
                what: format!("horizon_prune_probability must be in [0, 1) (got {p})"),
            });
        }
        if self.horizon > MAX_HORIZON {
            return Err(ScenarioError::OutOfRange {
                what: format!(
                    "horizon must be at most {MAX_HORIZON} (got {})",
                    self.horizon
                ),
            });
        }
        Ok(())
    }

    /// Robots (leaders and followers) in file order; their index is their state index.
    pub fn robots(&self) -> impl Iterator<Item = &NodeSpec> {
        self.nodes.iter().filter(|n| n.role != NodeRole::Anchor)
    }

    /// Anchors in file order.
    pub fn anchors(&self) -> impl Iterator<Item = &NodeSpec> {
        self.nodes.iter().filter(|n| n.role == NodeRole::Anchor)
    }

    /// A robot's initial covariance.
    pub fn initial_covariance_of(&self, node: &NodeSpec) -> Matrix2<f64> {
        matrix(node.initial_covariance.unwrap_or(self.initial_covariance))
    }

    /// A robot's motion noise Q.
    pub fn motion_noise_of(&self, node: &NodeSpec) -> Matrix2<f64> {
        matrix(node.motion_noise.unwrap_or(self.motion_noise))
    }

    /// The paper's Table I team: anchor A = (0, 0), leader r1 = (0, 3), followers r2 = (3, 5)
    /// and r3 = (4, 2), ρ = 5 m, Q = diag(0.04, 0.04); the remaining choices are documented
    /// in `docs/reproduction.md`.
    pub fn table_one(measurement: MeasurementSpec) -> Self {
        let node = |id: &str, role, position| NodeSpec {
            id: id.into(),
            role,
            position,
            initial_covariance: None,
            motion_noise: None,
        };
        let robot = |(id, role, position): (&str, Role, [f64; 2])| {
            let role = match role {
                Role::Leader => NodeRole::Leader,
                Role::Follower => NodeRole::Follower,
            };
            node(id, role, position)
        };
        let q = table1::MOTION_NOISE_VARIANCE;
        Self {
            name: "table1".into(),
            nodes: std::iter::once(node(table1::ANCHOR.0, NodeRole::Anchor, table1::ANCHOR.1))
                .chain(table1::ROBOTS.into_iter().map(robot))
                .collect(),
            initial_covariance: [[0.01, 0.0], [0.0, 0.01]],
            motion_noise: [[q, 0.0], [0.0, q]],
            measurement,
            range: table1::RANGE,
            leader_goal: table1::LEADER_GOAL,
            leader_speed: 1.0,
            steps: 20,
            policy: Policy::ExpectedCost,
            method: MethodSpec::Exact,
            tie_break: TieBreak::First,
            correlated_links: true,
            seed: 1,
            planning_time: None,
            horizon: 1,
            horizon_prune_probability: None,
            horizon_objective: HorizonObjectiveSpec::FinalTrace,
            map: None,
        }
    }
}

/// Row-major array to matrix.
pub(crate) fn matrix(m: Mat2) -> Matrix2<f64> {
    Matrix2::new(m[0][0], m[0][1], m[1][0], m[1][1])
}

/// Array to vector.
pub(crate) fn vector(v: Vec2) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

fn finite(what: &str, v: &[f64]) -> Result<(), ScenarioError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ScenarioError::NotFinite { what: what.into() })
    }
}

fn positive(what: &str, value: f64) -> Result<(), ScenarioError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ScenarioError::NotPositive {
            what: what.into(),
            value,
        })
    }
}

fn covariance(what: &str, m: Mat2) -> Result<(), ScenarioError> {
    check_covariance(&matrix(m)).map_err(|source| ScenarioError::Covariance {
        what: what.into(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
        name = "example"
        initial_covariance = [[0.01, 0.0], [0.0, 0.01]]
        motion_noise = [[0.04, 0.0], [0.0, 0.04]]
        range = 5.0
        leader_goal = [10.0, 10.0]
        steps = 3
        seed = 7
        policy = "mean_distance"
        method = { paper = { degree = 150 } }
        tie_break = { random = { seed = 3 } }
        measurement = { model = "range", noise_variance = 0.01 }

        [[nodes]]
        id = "A"
        role = "anchor"
        position = [0.0, 0.0]

        [[nodes]]
        id = "r1"
        role = "leader"
        position = [0.0, 3.0]

        [[nodes]]
        id = "r2"
        role = "follower"
        position = [3.0, 5.0]
    "#;

    #[test]
    fn toml_scenario_parses_with_every_option() {
        let s = Scenario::from_toml(EXAMPLE).unwrap();
        assert_eq!(s.policy, Policy::MeanDistance);
        assert_eq!(s.method.method(), Method::Paper { degree: 150 });
        assert_eq!(s.tie_break, TieBreak::Random { seed: 3 });
        assert_eq!(s.robots().count(), 2);
        assert_eq!(s.anchors().count(), 1);
        assert!(s.correlated_links);
    }

    #[test]
    fn example_scenarios_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios");
        let mut count = 0;
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let scenario = Scenario::from_path(&path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
            match &scenario.map {
                // Table I's team.
                None => assert_eq!(scenario.robots().count(), 3, "{path:?}"),
                // The building: a larger team among walls.
                Some(map) => {
                    assert!(scenario.robots().count() >= 6, "{path:?}");
                    assert!(map.workspace().unwrap().obstacles.len() >= 10, "{path:?}");
                }
            }
            count += 1;
        }
        assert!(count >= 3);
    }

    #[test]
    fn a_map_must_hold_the_team_and_be_simple() {
        let mut s = Scenario::table_one(MeasurementSpec::Range {
            noise_variance: 0.01,
        });
        let wall = vec![[3.5, 1.5], [4.5, 1.5], [4.5, 2.5], [3.5, 2.5]];
        s.map = Some(MapSpec {
            obstacles: vec![wall],
            ..MapSpec::default()
        });
        let error = s.validate().unwrap_err().to_string();
        assert_eq!(error, "r3 is inside map.obstacles[0]");
        s.map = Some(MapSpec {
            boundary: Some(vec![[-1.0, -1.0], [3.5, -1.0], [3.5, 6.0], [-1.0, 6.0]]),
            ..MapSpec::default()
        });
        assert_eq!(
            s.validate().unwrap_err().to_string(),
            "r3 is outside map.boundary"
        );
        s.map = Some(MapSpec {
            obstacles: vec![vec![[6.0, 6.0], [7.0, 7.0], [7.0, 6.0], [6.0, 7.0]]],
            ..MapSpec::default()
        });
        assert_eq!(
            s.validate().unwrap_err().to_string(),
            "map.obstacles[0]: not simple: edges 0 and 2 intersect"
        );
    }

    #[test]
    fn json_round_trip_keeps_the_scenario() {
        let s = Scenario::table_one(MeasurementSpec::RelativePosition {
            noise: [[0.01, 0.0], [0.0, 0.01]],
        });
        let back = Scenario::from_json(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn scenario_without_follower_is_rejected() {
        let text = EXAMPLE.replace("\"follower\"", "\"leader\"");
        assert!(matches!(
            Scenario::from_toml(&text),
            Err(ScenarioError::NoFollower)
        ));
    }

    #[test]
    fn non_positive_range_and_bad_covariance_are_rejected() {
        let text = EXAMPLE.replace("range = 5.0", "range = 0.0");
        assert!(matches!(
            Scenario::from_toml(&text),
            Err(ScenarioError::NotPositive { .. })
        ));
        let text = EXAMPLE.replace(
            "motion_noise = [[0.04, 0.0], [0.0, 0.04]]",
            "motion_noise = [[0.04, 0.0], [0.0, -0.04]]",
        );
        assert!(matches!(
            Scenario::from_toml(&text),
            Err(ScenarioError::Covariance { .. })
        ));
    }
}
