//! proto ↔ domain. Requests are parsed into domain types that can only be valid ("parse,
//! don't validate"): every check happens here, once, naming the field path; nothing below
//! re-checks. Absent-field rules are documented in `docs/service.md`.

pub mod client;

use std::collections::HashSet;
use std::time::Duration;

use nalgebra::{DMatrix, DVector, Matrix2, SymmetricEigen, Vector2};

use crate::limits::Limits;
use crate::pb;
use clamp_domain::belief::{Anchor, Robot, Role, TeamBelief};
use clamp_domain::link::{
    self, DEFAULT_MONTE_CARLO_SAMPLES, DEFAULT_SERIES_DEGREE, Method, NodeBelief,
};
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    self, HorizonObjective, HorizonOptions, HorizonPlan, Plan, PlanOptions, PlanWorld,
    PlanningProblem, Policy, TieBreak,
};
use clamp_domain::world::{LinkModel, Polygon, PolygonError, Workspace};

/// Why a request was refused: the field path and the reason, or the limit it exceeds.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// Malformed input: `path` names the offending field (e.g. `links[3].a.covariance`).
    #[error("{path}: {reason}")]
    Invalid { path: String, reason: String },
    /// The request is larger than a configured limit.
    #[error("{path}: {got} exceeds the limit {limit} = {max}")]
    LimitExceeded {
        path: String,
        limit: &'static str,
        max: u64,
        got: u64,
    },
}

impl RequestError {
    /// `Invalid` at `path` with `reason`.
    pub fn invalid(path: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

type Result<T> = std::result::Result<T, RequestError>;

/// Relative tolerance for symmetry and semi-definiteness of caller-supplied covariances:
/// rounding in the caller's own arithmetic, not a licence for wrong matrices.
const MATRIX_TOLERANCE: f64 = 1e-9;
/// Relative-position measurement noise when the request leaves it absent (m²).
pub const DEFAULT_RELATIVE_POSITION_NOISE: f64 = 0.01;
/// Range measurement noise variance when the request sends 0 (m²).
pub const DEFAULT_RANGE_NOISE_VARIANCE: f64 = 0.01;
/// Largest magnitude of every coordinate, control, action and range (m) and of every
/// covariance, noise and cross-covariance entry (m²) in a request. 10¹² m is seven times the
/// Earth–Sun distance, far past any robot's map and any "unknown" prior (σ = 10⁶ m), yet small
/// enough that no sum, square or product the service forms from such numbers overflows
/// float64: near the largest double, means 2e308 apart had an infinite distance, ρ² and the
/// joint covariance's sums overflowed into infinite or negative costs, and Exact answered 0
/// (docs/service.md, "Numbers").
pub const MAX_MAGNITUDE: f64 = 1e12;

/// A validated PredictConnectivity request.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictInput {
    pub queries: Vec<link::LinkQuery>,
    pub method: Method,
    /// The request sent `link_columns`: answer with `prediction_columns`.
    pub columnar: bool,
    /// Under LINK_MODEL_LINE_OF_SIGHT with obstacles, the workspace whose obstacles block
    /// links; `None`: disk links (today's answer, bit for bit).
    pub sight: Option<Workspace>,
    /// The request's seed: link `i`'s line-of-sight draws use `link_seed(seed, i)`.
    pub seed: u64,
}

/// A validated PlanFollowers request.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanInput {
    pub problem: PlanningProblem,
    pub options: PlanOptions,
    /// The map, link model and per-robot actions and ranges (default: none of them).
    pub world: PlanWorld,
    /// Steps looked ahead, ≥ 1 (1: the one-step planner).
    pub horizon: usize,
    /// Per step of the horizon, each leader's move (robot order); step 0's are also the
    /// leaders' `control` in `problem`.
    pub leader_controls: Vec<Vec<Vector2<f64>>>,
    /// How the look-ahead prunes (used when `horizon` > 1).
    pub horizon_options: HorizonOptions,
}

// ---------------------------------------------------------------- field paths

/// A field path such as `links[3].a.covariance`, built on the stack as the checks descend and
/// formatted only when one of them fails: a valid 1000-link request used to format some
/// twenty path strings per link (≈ 2 µs per link, more than decoding it).
#[derive(Debug, Clone, Copy)]
enum Path<'a> {
    Root(&'static str),
    Field(&'a Path<'a>, &'static str),
    Index(&'a Path<'a>, usize),
}

impl<'a> Path<'a> {
    fn field(&'a self, name: &'static str) -> Path<'a> {
        Path::Field(self, name)
    }

    fn index(&'a self, index: usize) -> Path<'a> {
        Path::Index(self, index)
    }
}

impl std::fmt::Display for Path<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Path::Root(name) => f.write_str(name),
            Path::Field(parent, name) => write!(f, "{parent}.{name}"),
            Path::Index(parent, index) => write!(f, "{parent}[{index}]"),
        }
    }
}

fn invalid(path: Path<'_>, reason: impl Into<String>) -> RequestError {
    RequestError::invalid(path.to_string(), reason)
}

// ---------------------------------------------------------------- numbers in messages

/// A number as every validation message prints it: scientific (`1e300`, `-1.5e-7`) when its
/// magnitude is at least 1e6 or below 1e-4, plain (`-5`, `0.25`) between, and `0`, `NaN`,
/// `inf` as such. `{}` of an f64 prints every digit: 1e300 came out as 301 characters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Compact(pub f64);

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
            write!(f, "{v:e}")
        } else {
            write!(f, "{v}")
        }
    }
}

// ---------------------------------------------------------------- scalars, vectors, matrices

/// Whether `value` is a number the service computes with: finite, |value| ≤ [`MAX_MAGNITUDE`].
fn in_envelope(value: f64) -> bool {
    value.abs() <= MAX_MAGNITUDE
}

/// A coordinate or (co)variance entry: finite and within [`MAX_MAGNITUDE`].
fn finite(path: Path<'_>, value: f64) -> Result<f64> {
    if in_envelope(value) {
        Ok(value)
    } else if value.is_finite() {
        Err(invalid(
            path,
            format!(
                "must be at most {} in magnitude (got {})",
                Compact(MAX_MAGNITUDE),
                Compact(value)
            ),
        ))
    } else {
        Err(invalid(
            path,
            format!("must be finite (got {})", Compact(value)),
        ))
    }
}

/// A range or a noise variance: finite, > 0 and at most [`MAX_MAGNITUDE`].
fn positive_range(path: Path<'_>, value: f64) -> Result<f64> {
    if value > 0.0 && in_envelope(value) {
        Ok(value)
    } else {
        Err(invalid(
            path,
            format!(
                "must be finite, > 0 and at most {} (got {})",
                Compact(MAX_MAGNITUDE),
                Compact(value)
            ),
        ))
    }
}

fn vec2(path: Path<'_>, v: &pb::Vec2) -> Result<Vector2<f64>> {
    Ok(Vector2::new(
        finite(path.field("x"), v.x)?,
        finite(path.field("y"), v.y)?,
    ))
}

fn required_vec2(path: Path<'_>, v: Option<&pb::Vec2>) -> Result<Vector2<f64>> {
    match v {
        Some(v) => vec2(path, v),
        None => Err(invalid(path, "required")),
    }
}

/// Absent means zero (a control that does not move, a noise-free node).
fn optional_vec2(path: Path<'_>, v: Option<&pb::Vec2>) -> Result<Vector2<f64>> {
    v.map_or(Ok(Vector2::zeros()), |v| vec2(path, v))
}

/// A symmetric positive semi-definite 2×2; absent means zero.
fn cov2(path: Path<'_>, c: Option<&pb::Cov2>) -> Result<Matrix2<f64>> {
    let Some(c) = c else {
        return Ok(Matrix2::zeros());
    };
    let m = Matrix2::new(
        finite(path.field("xx"), c.xx)?,
        finite(path.field("xy"), c.xy)?,
        c.xy,
        finite(path.field("yy"), c.yy)?,
    );
    psd2(path, &m)?;
    Ok(m)
}

fn psd2(path: Path<'_>, m: &Matrix2<f64>) -> Result<()> {
    covariance2(m).map_err(|reason| invalid(path, reason))
}

/// The power of two 2⁻ᵉ that brings `amax` (the largest magnitude of a finite matrix) into
/// [1, 4) when it is above 1, else 1. Multiplying by a power of two is exact (bar entries
/// pushed below 2⁻¹⁰²² · amax, far inside any tolerance), so a scaled matrix has the same
/// eigenvalues, symmetry and verdicts as the original, divided by 2ᵉ, and
/// `max(1, scaled amax)` is exactly `max(1, amax)` · 2⁻ᵉ: the tolerances keep their meaning.
/// Unscaled, the products and sums of the checks overflowed near the largest double (a
/// component of −1e308 gave an infinite determinant, then NaN eigenvalues, and was accepted).
fn unit_scale(amax: f64) -> f64 {
    if !(amax.is_finite() && amax > 1.0) {
        return 1.0;
    }
    // A finite amax > 1 is normal, with a biased exponent in 1023..=2046; 2⁻¹⁰²² is the
    // smallest normal power of two, so e stops at 1022 (and the scaled amax below 4).
    let exponent = ((amax.to_bits() >> 52) & 0x7ff).min(2045);
    f64::from_bits((2046 - exponent) << 52)
}

/// Checks that the 2×2 `m` is a finite, symmetric, positive semi-definite matrix within
/// [`link::check_covariance`]'s tolerance, on `m` scaled by [`unit_scale`] so that no step
/// overflows; the reason is in `m`'s own units, numbers [`Compact`].
fn covariance2(m: &Matrix2<f64>) -> std::result::Result<(), String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(covariance_reason(link::CovarianceError::NotFinite, 1.0));
    }
    let unit = unit_scale(m.amax());
    let scaled = m * unit;
    // A finite symmetric 2×2 with non-negative diagonal and determinant is positive
    // semi-definite; rounding in the determinant is far inside the eigenvalue tolerance of
    // `check_covariance`, which decides (and explains) every other case. Skipping its
    // eigen-decomposition for the common valid matrix saves ~0.1 µs per matrix, four per link.
    // Scaled, the entries are below 4: the products cannot overflow.
    let (xx, xy, yx, yy) = (
        scaled[(0, 0)],
        scaled[(0, 1)],
        scaled[(1, 0)],
        scaled[(1, 1)],
    );
    if xy == yx && xx >= 0.0 && yy >= 0.0 && xx * yy - xy * xy >= 0.0 {
        return Ok(());
    }
    link::check_covariance(&scaled).map_err(|e| covariance_reason(e, unit.recip()))
}

/// The message of a [`link::CovarianceError`] found on a matrix scaled by `1 / back`, with
/// its numbers multiplied back into the caller's units and printed [`Compact`].
fn covariance_reason(error: link::CovarianceError, back: f64) -> String {
    match error {
        link::CovarianceError::NotFinite => "must be finite".to_owned(),
        link::CovarianceError::NotSymmetric { xy, yx } => format!(
            "not symmetric (xy {}, yx {})",
            Compact(xy * back),
            Compact(yx * back)
        ),
        link::CovarianceError::NotPositiveSemiDefinite(larger, smaller) => format!(
            "not positive semi-definite (eigenvalues {}, {})",
            Compact(larger * back),
            Compact(smaller * back)
        ),
    }
}

fn mat2(path: Path<'_>, m: &pb::Mat2) -> Result<Matrix2<f64>> {
    Ok(Matrix2::new(
        finite(path.field("xx"), m.xx)?,
        finite(path.field("xy"), m.xy)?,
        finite(path.field("yx"), m.yx)?,
        finite(path.field("yy"), m.yy)?,
    ))
}

fn limit(path: Path<'_>, name: &'static str, max: usize, got: usize) -> Result<()> {
    if got > max {
        Err(RequestError::LimitExceeded {
            path: path.to_string(),
            limit: name,
            max: max as u64,
            got: got as u64,
        })
    } else {
        Ok(())
    }
}

/// prost keeps unknown enum numbers as plain `i32`: they are rejected, not defaulted.
fn enumeration<E: TryFrom<i32>>(path: Path<'_>, value: i32) -> Result<E> {
    E::try_from(value).map_err(|_| invalid(path, format!("unknown enum value {value}")))
}

// ---------------------------------------------------------------- workspace

fn polygon(path: Path<'_>, polygon: Option<&pb::Polygon>, limits: &Limits) -> Result<Polygon> {
    let Some(polygon) = polygon else {
        return Err(invalid(path, "required"));
    };
    let vertices_path = path.field("vertices");
    limit(
        vertices_path,
        "max_polygon_vertices",
        limits.max_polygon_vertices,
        polygon.vertices.len(),
    )?;
    let vertices = collect_n(polygon.vertices.len(), |i| {
        vec2(vertices_path.index(i), &polygon.vertices[i])
    })?;
    Polygon::new(vertices).map_err(|error| match error {
        PolygonError::TooFewVertices(_) => invalid(vertices_path, error.to_string()),
        PolygonError::NotFinite(i) => invalid(vertices_path.index(i), "must be finite"),
        other => invalid(path, other.to_string()),
    })
}

/// The workspace at `root` (absent: the empty plane) and the link model at `model_field`.
fn workspace(
    root: &'static str,
    workspace: Option<&pb::Workspace>,
    limits: &Limits,
) -> Result<Workspace> {
    let Some(w) = workspace else {
        return Ok(Workspace::default());
    };
    let path = Path::Root(root);
    let obstacles_path = path.field("obstacles");
    limit(
        obstacles_path,
        "max_obstacles",
        limits.max_obstacles,
        w.obstacles.len(),
    )?;
    Ok(Workspace {
        boundary: w
            .boundary
            .as_ref()
            .map(|b| polygon(path.field("boundary"), Some(b), limits))
            .transpose()?,
        obstacles: collect_n(w.obstacles.len(), |i| {
            polygon(obstacles_path.index(i), Some(&w.obstacles[i]), limits)
        })?,
    })
}

fn link_model(field: &'static str, value: i32) -> Result<LinkModel> {
    Ok(
        match enumeration::<pb::LinkModel>(Path::Root(field), value)? {
            pb::LinkModel::Unspecified | pb::LinkModel::Disk => LinkModel::Disk,
            pb::LinkModel::LineOfSight => LinkModel::LineOfSight,
        },
    )
}

/// A node's position must not be inside (or on) an obstacle.
fn outside_obstacles(path: Path<'_>, workspace: &Workspace, p: Vector2<f64>) -> Result<()> {
    match workspace.obstacle_at(p) {
        Some(k) => Err(invalid(path, format!("inside workspace.obstacles[{k}]"))),
        None => Ok(()),
    }
}

// ---------------------------------------------------------------- prediction method

fn method(
    method_field: &'static str,
    method: i32,
    series_degree: u32,
    monte_carlo_samples: u32,
    seed: u64,
    limits: &Limits,
) -> Result<Method> {
    let method: pb::PredictionMethod = enumeration(Path::Root(method_field), method)?;
    // Each limit applies only to the methods that use its field (the degree to PAPER and
    // SERIES, the samples to MONTE_CARLO): the others ignore it, so a lowered limit must not
    // refuse them. 0 means the method's default (150, 1000), and the default is held to the
    // limit like a sent value: refused if over it, never lowered to it, so an answer is
    // always computed as asked. The flags refuse a limit below the default at start-up
    // (`limits::parse_max_series_degree`); only a `Limits` built in code gets here with one.
    let degree = || {
        let degree = if series_degree == 0 {
            DEFAULT_SERIES_DEGREE
        } else {
            series_degree
        };
        limit(
            Path::Root("series_degree"),
            "max_series_degree",
            limits.max_series_degree as usize,
            degree as usize,
        )
        .map(|()| degree)
    };
    let samples = || {
        let samples = if monte_carlo_samples == 0 {
            DEFAULT_MONTE_CARLO_SAMPLES
        } else {
            monte_carlo_samples
        };
        limit(
            Path::Root("monte_carlo_samples"),
            "max_monte_carlo_samples",
            limits.max_monte_carlo_samples as usize,
            samples as usize,
        )
        .map(|()| samples)
    };
    Ok(match method {
        pb::PredictionMethod::Unspecified | pb::PredictionMethod::Exact => Method::Exact,
        pb::PredictionMethod::Paper => Method::Paper { degree: degree()? },
        pb::PredictionMethod::Series => Method::Series { degree: degree()? },
        pb::PredictionMethod::MonteCarlo => Method::MonteCarlo {
            samples: samples()?,
            seed,
        },
        pb::PredictionMethod::MeanDistance => Method::MeanDistance,
    })
}

// ---------------------------------------------------------------- PredictConnectivity

fn node(path: Path<'_>, node: Option<&pb::NodeState>) -> Result<NodeBelief> {
    let Some(node) = node else {
        return Err(invalid(path, "required"));
    };
    Ok(NodeBelief {
        mean: required_vec2(path.field("mean"), node.mean.as_ref())?,
        covariance: cov2(path.field("covariance"), node.covariance.as_ref())?,
        control: optional_vec2(path.field("control"), node.control.as_ref())?,
        motion_noise: cov2(path.field("motion_noise"), node.motion_noise.as_ref())?,
    })
}

fn link_query(index: usize, query: &pb::LinkQuery) -> Result<link::LinkQuery> {
    let links = Path::Root("links");
    let path = links.index(index);
    let a = node(path.field("a"), query.a.as_ref())?;
    let b = node(path.field("b"), query.b.as_ref())?;
    let range = positive_range(path.field("range"), query.range)?;
    let cross_path = path.field("cross_covariance");
    let cross_covariance = query
        .cross_covariance
        .as_ref()
        .map(|m| mat2(cross_path, m))
        .transpose()?;
    let query = link::LinkQuery {
        a,
        b,
        cross_covariance,
        range,
    };
    if cross_covariance.is_some() {
        consistent_cross(&query, || cross_path.to_string())?;
    }
    Ok(query)
}

/// Validates a PredictConnectivity request (either form).
pub fn predict_input(
    request: &pb::PredictConnectivityRequest,
    limits: &Limits,
) -> Result<PredictInput> {
    let method = method(
        "method",
        request.method,
        request.series_degree,
        request.monte_carlo_samples,
        request.seed,
        limits,
    )?;
    let model = link_model("link_model", request.link_model)?;
    let map = workspace("workspace", request.workspace.as_ref(), limits)?;
    let (queries, columnar) = if let Some(columns) = &request.link_columns {
        if !request.links.is_empty() {
            return Err(RequestError::invalid(
                "link_columns",
                "send either links or link_columns, not both",
            ));
        }
        (column_queries(columns, limits)?, true)
    } else {
        limit(
            Path::Root("links"),
            "max_links",
            limits.max_links,
            request.links.len(),
        )?;
        let queries = collect_n(request.links.len(), |i| link_query(i, &request.links[i]))?;
        (queries, false)
    };
    if !map.obstacles.is_empty() {
        for (i, query) in queries.iter().enumerate() {
            for (end, node) in [("a", &query.a), ("b", &query.b)] {
                let at = |p| outside_obstacles(p, &map, node.mean);
                if columnar {
                    let parent = Path::Root("link_columns");
                    let field = parent.field(if end == "a" { "a_mean" } else { "b_mean" });
                    at(field.index(i))?;
                } else {
                    let links = Path::Root("links");
                    let link = links.index(i);
                    let node_path = link.field(end);
                    at(node_path.field("mean"))?;
                }
            }
        }
    }
    let sight = (model == LinkModel::LineOfSight && !map.obstacles.is_empty()).then_some(map);
    Ok(PredictInput {
        queries,
        method,
        columnar,
        sight,
        seed: request.seed,
    })
}

/// One validated column of `LinkColumns`: one finite value within [`MAX_MAGNITUDE`] per link.
struct Column<'a> {
    values: &'a [f64],
}

impl<'a> Column<'a> {
    /// A column that must hold one finite value per link (within [`MAX_MAGNITUDE`]). Checked for the whole
    /// column in one pass (a per-value `Result` through every link was a third of the
    /// conversion: 144 → 95 µs per 1000 links); the error names the first bad index.
    fn required(name: &'static str, values: &'a [f64], links: usize) -> Result<Self> {
        if values.len() != links {
            return Err(RequestError::invalid(
                format!("link_columns.{name}"),
                format!(
                    "has {} values for {links} links (link_columns.range has one per link)",
                    values.len()
                ),
            ));
        }
        if let Some(i) = values.iter().position(|&v| !in_envelope(v)) {
            let parent = Path::Root("link_columns");
            let field = parent.field(name);
            finite(field.index(i), values[i])?;
        }
        Ok(Self { values })
    }

    /// A column that holds one value per link or none (zero for every link).
    fn optional(name: &'static str, values: &'a [f64], links: usize) -> Result<Option<Self>> {
        if values.is_empty() {
            Ok(None)
        } else {
            Self::required(name, values, links).map(Some)
        }
    }

    /// Value `i` (finite: checked when the column was taken).
    fn at(&self, i: usize) -> f64 {
        self.values[i]
    }
}

fn value_or_zero(column: &Option<Column<'_>>, i: usize) -> f64 {
    column.as_ref().map_or(0.0, |c| c.at(i))
}

/// The columns of one node (`a_` or `b_` prefixed).
struct NodeColumns<'a> {
    mean: [Column<'a>; 2],
    covariance: [Option<Column<'a>>; 3],
    control: [Option<Column<'a>>; 2],
    motion_noise: [Option<Column<'a>>; 3],
    /// `link_columns.a_covariance`, `link_columns.a_motion_noise` (for PSD errors).
    covariance_name: &'static str,
    motion_noise_name: &'static str,
}

impl NodeColumns<'_> {
    fn node(&self, i: usize) -> Result<NodeBelief> {
        let cov = |c: &[Option<Column<'_>>; 3], name: &'static str| -> Result<Matrix2<f64>> {
            let (xx, xy, yy) = (
                value_or_zero(&c[0], i),
                value_or_zero(&c[1], i),
                value_or_zero(&c[2], i),
            );
            let m = Matrix2::new(xx, xy, xy, yy);
            let parent = Path::Root("link_columns");
            let field = parent.field(name);
            psd2(field.index(i), &m)?;
            Ok(m)
        };
        Ok(NodeBelief {
            mean: Vector2::new(self.mean[0].at(i), self.mean[1].at(i)),
            covariance: cov(&self.covariance, self.covariance_name)?,
            control: Vector2::new(
                value_or_zero(&self.control[0], i),
                value_or_zero(&self.control[1], i),
            ),
            motion_noise: cov(&self.motion_noise, self.motion_noise_name)?,
        })
    }
}

/// Validates `LinkColumns` into queries; paths name the column and the link, e.g.
/// `link_columns.a_covariance_xy[3]` or `link_columns.b_motion_noise[7]`.
fn column_queries(c: &pb::LinkColumns, limits: &Limits) -> Result<Vec<link::LinkQuery>> {
    let n = c.range.len();
    limit(
        Path::Root("link_columns.range"),
        "max_links",
        limits.max_links,
        n,
    )?;
    let a = NodeColumns {
        mean: [
            Column::required("a_mean_x", &c.a_mean_x, n)?,
            Column::required("a_mean_y", &c.a_mean_y, n)?,
        ],
        covariance: [
            Column::optional("a_covariance_xx", &c.a_covariance_xx, n)?,
            Column::optional("a_covariance_xy", &c.a_covariance_xy, n)?,
            Column::optional("a_covariance_yy", &c.a_covariance_yy, n)?,
        ],
        control: [
            Column::optional("a_control_x", &c.a_control_x, n)?,
            Column::optional("a_control_y", &c.a_control_y, n)?,
        ],
        motion_noise: [
            Column::optional("a_motion_noise_xx", &c.a_motion_noise_xx, n)?,
            Column::optional("a_motion_noise_xy", &c.a_motion_noise_xy, n)?,
            Column::optional("a_motion_noise_yy", &c.a_motion_noise_yy, n)?,
        ],
        covariance_name: "a_covariance",
        motion_noise_name: "a_motion_noise",
    };
    let b = NodeColumns {
        mean: [
            Column::required("b_mean_x", &c.b_mean_x, n)?,
            Column::required("b_mean_y", &c.b_mean_y, n)?,
        ],
        covariance: [
            Column::optional("b_covariance_xx", &c.b_covariance_xx, n)?,
            Column::optional("b_covariance_xy", &c.b_covariance_xy, n)?,
            Column::optional("b_covariance_yy", &c.b_covariance_yy, n)?,
        ],
        control: [
            Column::optional("b_control_x", &c.b_control_x, n)?,
            Column::optional("b_control_y", &c.b_control_y, n)?,
        ],
        motion_noise: [
            Column::optional("b_motion_noise_xx", &c.b_motion_noise_xx, n)?,
            Column::optional("b_motion_noise_xy", &c.b_motion_noise_xy, n)?,
            Column::optional("b_motion_noise_yy", &c.b_motion_noise_yy, n)?,
        ],
        covariance_name: "b_covariance",
        motion_noise_name: "b_motion_noise",
    };
    let cross = [
        Column::optional("cross_covariance_xx", &c.cross_covariance_xx, n)?,
        Column::optional("cross_covariance_xy", &c.cross_covariance_xy, n)?,
        Column::optional("cross_covariance_yx", &c.cross_covariance_yx, n)?,
        Column::optional("cross_covariance_yy", &c.cross_covariance_yy, n)?,
    ];
    let cross = match cross {
        [Some(xx), Some(xy), Some(yx), Some(yy)] => Some([xx, xy, yx, yy]),
        [None, None, None, None] => None,
        _ => {
            return Err(RequestError::invalid(
                "link_columns.cross_covariance",
                "send all four cross_covariance columns or none",
            ));
        }
    };
    // `range` defines n; its values are checked per link (finite and > 0).
    let range = &c.range;
    collect_n(n, |i| {
        let query = link::LinkQuery {
            a: a.node(i)?,
            b: b.node(i)?,
            range: {
                let parent = Path::Root("link_columns");
                let field = parent.field("range");
                positive_range(field.index(i), range[i])?
            },
            cross_covariance: cross
                .as_ref()
                .map(|[xx, xy, yx, yy]| Matrix2::new(xx.at(i), xy.at(i), yx.at(i), yy.at(i))),
        };
        if query.cross_covariance.is_some() {
            consistent_cross(&query, || format!("link_columns.cross_covariance[{i}]"))?;
        }
        Ok(query)
    })
}

/// `(0..n).map(item).collect()` into a vector allocated once: collecting `Result`s cannot
/// know the length in advance and grew the ~240 KB of a 1000-link batch by doubling.
fn collect_n<T>(n: usize, mut item: impl FnMut(usize) -> Result<T>) -> Result<Vec<T>> {
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        out.push(item(i)?);
    }
    Ok(out)
}

/// Cov(a − b) = Σa⁺ + Σb⁺ − C − Cᵀ must itself be a covariance; otherwise the cross term is
/// inconsistent with the nodes' own covariances.
fn consistent_cross(query: &link::LinkQuery, path: impl FnOnce() -> String) -> Result<()> {
    // Finite: every entry is within MAX_MAGNITUDE, so Σa⁺ + Σb⁺ − C − Cᵀ cannot overflow.
    let delta = query.relative().covariance;
    covariance2(&delta).map_err(|reason| {
        RequestError::invalid(
            path(),
            format!("inconsistent with a and b: the covariance of a - b is {reason}"),
        )
    })
}

fn regulation(regulation: Option<link::Regulation>) -> pb::Regulation {
    match regulation {
        None => pb::Regulation::Unspecified,
        Some(link::Regulation::None) => pb::Regulation::None,
        Some(link::Regulation::ThreeDeltaLow) => pb::Regulation::ThreeDeltaLow,
        Some(link::Regulation::ThreeDeltaHigh) => pb::Regulation::ThreeDeltaHigh,
        Some(link::Regulation::Saltation) => pb::Regulation::Saltation,
        Some(link::Regulation::SingularCovariance) => pb::Regulation::SingularCovariance,
    }
}

/// SERIES answers with the raw sum, so a link whose sum has no float64 value is refused,
/// naming the link, rather than answered with a NaN or ±inf. (PAPER keeps its probability:
/// Algorithm 1 only uses the sum's sign there, and leaves `raw_series` unset.)
pub fn series_refusal(
    predictions: &[link::LinkPrediction],
    method: Method,
    columnar: bool,
) -> Result<()> {
    if !matches!(method, Method::Series { .. }) {
        return Ok(());
    }
    let Some((i, error)) = predictions
        .iter()
        .enumerate()
        .find_map(|(i, p)| p.series_error.as_ref().map(|e| (i, e)))
    else {
        return Ok(());
    };
    let field = if columnar {
        format!("link_columns.range[{i}]")
    } else {
        format!("links[{i}]")
    };
    Err(RequestError::invalid(
        field,
        format!("the SERIES sum has no float64 value for this link: {error}"),
    ))
}

/// Encodes predictions, one per query in order, in the request's form.
pub fn predict_response(
    predictions: &[link::LinkPrediction],
    columnar: bool,
    method: Method,
) -> pb::PredictConnectivityResponse {
    if columnar {
        let paper = matches!(method, Method::Paper { .. });
        return pb::PredictConnectivityResponse {
            links: Vec::new(),
            prediction_columns: Some(pb::PredictionColumns {
                probability: predictions.iter().map(|p| p.probability).collect(),
                mean_distance: predictions.iter().map(|p| p.mean_distance).collect(),
                regulation: if paper {
                    predictions
                        .iter()
                        .map(|p| regulation(p.regulation) as i32)
                        .collect()
                } else {
                    Vec::new()
                },
            }),
        };
    }
    pb::PredictConnectivityResponse {
        links: predictions
            .iter()
            .map(|p| pb::LinkPrediction {
                probability: p.probability,
                mean_distance: p.mean_distance,
                regulation: regulation(p.regulation) as i32,
                raw_series: p.raw_series,
            })
            .collect(),
        prediction_columns: None,
    }
}

// ---------------------------------------------------------------- PlanFollowers

fn role(path: Path<'_>, value: i32) -> Result<Role> {
    match enumeration::<pb::Role>(path, value)? {
        pb::Role::Leader => Ok(Role::Leader),
        pb::Role::Follower => Ok(Role::Follower),
        pb::Role::Unspecified => Err(invalid(
            path,
            "must be ROLE_LEADER or ROLE_FOLLOWER (got ROLE_UNSPECIFIED)",
        )),
    }
}

fn unique_id<'a>(path: Path<'_>, id: &'a str, seen: &mut HashSet<&'a str>) -> Result<()> {
    if id.is_empty() {
        return Err(invalid(path, "must not be empty"));
    }
    if !seen.insert(id) {
        return Err(invalid(
            path,
            format!("duplicate id {id:?} (ids are unique among robots and anchors)"),
        ));
    }
    Ok(())
}

/// The symmetric `m` itself if it is positive semi-definite, its [`psd_projection`] if its
/// smallest eigenvalue is negative but at least −[`MATRIX_TOLERANCE`] · `scale`, else `Err(smallest eigenvalue)`. A
/// matrix with a Cholesky factor is positive definite up to the factorisation's backward
/// error (~n ε ‖m‖, far inside the tolerance), so it is accepted without the
/// eigen-decomposition (two thirds of the request's conversion, 5 k of a paper-team plan's
/// ~220 k instructions).
fn positive_semi_definite(m: DMatrix<f64>, scale: f64) -> std::result::Result<DMatrix<f64>, f64> {
    if m.clone().cholesky().is_some() {
        return Ok(m);
    }
    // Decomposed scaled by a power of two (exact) so that its largest entry is about 1, with
    // entries below 2⁻¹⁰⁰ of it flushed to zero (a change far inside the tolerance): on
    // entries spanning 1e-154 to 1e-302, nalgebra's eigen-solver returned NaN and infinities.
    let amax = m.amax();
    let k = if amax > 0.0 {
        2f64.powi(-(amax.log2().floor().clamp(-1000.0, 1000.0) as i32))
    } else {
        1.0
    };
    let flush = 2f64.powi(-100);
    let eig = SymmetricEigen::new((&m * k).map(|v| if v.abs() < flush { 0.0 } else { v }));
    let smallest = eig.eigenvalues.min() / k;
    if smallest < -MATRIX_TOLERANCE * scale {
        return Err(smallest);
    }
    // Semi-definite (singular) matrices are kept as sent; only negative eigenvalues go.
    Ok(if smallest >= 0.0 {
        m
    } else {
        psd_projection(eig) / k
    })
}

/// The 2n×2n joint covariance, row-major: finite, symmetric, positive semi-definite (within
/// the tolerance; planned with its projection, [`positive_semi_definite`]).
fn joint_covariance(values: &[f64], robots: usize) -> Result<DMatrix<f64>> {
    let dim = 2 * robots;
    if values.len() != dim * dim {
        return Err(RequestError::invalid(
            "covariance",
            format!(
                "expected {} values for {robots} robots, got {}",
                dim * dim,
                values.len()
            ),
        ));
    }
    for (i, &v) in values.iter().enumerate() {
        finite(Path::Root("covariance").index(i), v)?;
    }
    let m = DMatrix::from_row_slice(dim, dim, values);
    // Checked scaled by a power of two (exact, see `unit_scale`): near the largest double the
    // sums of the symmetrisation overflowed to infinities, the eigenvalues came out NaN and
    // the matrix was accepted, for the planner to refuse without a field path.
    let amax = m.amax();
    let unit = unit_scale(amax);
    let scaled = &m * unit;
    let scale = amax.max(1.0) * unit;
    for r in 0..dim {
        for c in r + 1..dim {
            if (scaled[(r, c)] - scaled[(c, r)]).abs() > MATRIX_TOLERANCE * scale {
                return Err(RequestError::invalid(
                    "covariance",
                    format!(
                        "not symmetric (row {r} column {c} is {}, row {c} column {r} is {})",
                        Compact(m[(r, c)]),
                        Compact(m[(c, r)])
                    ),
                ));
            }
        }
    }
    let symmetric = (&scaled + scaled.transpose()) * 0.5;
    match positive_semi_definite(symmetric, scale) {
        // Unscaled by the same power of two: exact.
        Ok(psd) => Ok(psd / unit),
        Err(smallest) => Err(RequestError::invalid(
            "covariance",
            format!(
                "not positive semi-definite (smallest eigenvalue {})",
                Compact(smallest / unit)
            ),
        )),
    }
}

/// The nearest positive semi-definite matrix (Frobenius norm) to a symmetric matrix given by
/// its eigen-decomposition: the negative eigenvalues set to zero. Validation accepts
/// matrices indefinite up to its tolerance (the caller's rounding); the planner computes with
/// their projection, so that every innovation covariance H P Hᵀ + R stays ⪰ R even when R is
/// smaller than that rounding (the fuzzer found a 1e-301 asymmetry against R = 5e-302 I,
/// refused by the planner as "covariance not positive definite", and costs of −2.5e-23).
fn psd_projection(eig: SymmetricEigen<f64, nalgebra::Dyn>) -> DMatrix<f64> {
    let clamped = eig.eigenvalues.map(|l| l.max(0.0));
    let p = &eig.eigenvectors * DMatrix::from_diagonal(&clamped) * eig.eigenvectors.transpose();
    (&p + p.transpose()) * 0.5
}

/// [`psd_projection`] of a 2×2 that passed [`psd2`]: itself when it is exactly positive
/// semi-definite (symmetric, non-negative diagonal and determinant), the projection of its
/// symmetric part otherwise.
fn nearest_psd2(m: Matrix2<f64>) -> Matrix2<f64> {
    let (xx, xy, yx, yy) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    if xy == yx && xx >= 0.0 && yy >= 0.0 && xx * yy - xy * xy >= 0.0 {
        return m;
    }
    let (l, v) = link::eigen_sorted(&m);
    let p = v * Matrix2::from_diagonal(&l.map(|l| l.max(0.0))) * v.transpose();
    (p + p.transpose()) * 0.5
}

fn measurement_model(request: &pb::PlanFollowersRequest) -> Result<MeasurementModel> {
    let model = enumeration::<pb::MeasurementModel>(
        Path::Root("measurement_model"),
        request.measurement_model,
    )?;
    // Both noises are validated whichever model is chosen (every number in a request is
    // checked, docs/service.md): the unused one was accepted even when infinite or NaN.
    let relative_position_noise =
        relative_position_noise(request.relative_position_noise.as_ref())?;
    let v = request.range_noise_variance;
    let range_noise_variance = if v == 0.0 {
        DEFAULT_RANGE_NOISE_VARIANCE
    } else {
        positive_range(Path::Root("range_noise_variance"), v)?
    };
    Ok(match model {
        pb::MeasurementModel::Unspecified | pb::MeasurementModel::RelativePosition => {
            MeasurementModel::RelativePosition {
                noise: relative_position_noise,
            }
        }
        pb::MeasurementModel::Range => MeasurementModel::Range {
            noise_variance: range_noise_variance,
        },
    })
}

/// `relative_position_noise`: absent means 0.01 I; else finite and positive definite.
fn relative_position_noise(noise: Option<&pb::Cov2>) -> Result<Matrix2<f64>> {
    let Some(noise) = noise else {
        return Ok(Matrix2::identity() * DEFAULT_RELATIVE_POSITION_NOISE);
    };
    let m = cov2(Path::Root("relative_position_noise"), Some(noise))?;
    // The EKF update inverts R (eq. 5): a singular noise is not a sensor. Scaled like the
    // PSD check, so that the eigenvalues of a huge noise do not overflow.
    let unit = unit_scale(m.amax());
    let (l, _) = link::eigen_sorted(&(m * unit));
    if l[0] <= 0.0 {
        return Err(RequestError::invalid(
            "relative_position_noise",
            format!(
                "must be positive definite (eigenvalues {}, {})",
                Compact(l[1] / unit),
                Compact(l[0] / unit)
            ),
        ));
    }
    Ok(m)
}

fn unit_interval(path: Path<'_>, value: Option<f64>, default: f64, upper: f64) -> Result<f64> {
    match value {
        None => Ok(default),
        Some(v) if v.is_finite() && (0.0..upper).contains(&v) => Ok(v),
        Some(v) => Err(invalid(
            path,
            format!(
                "must be finite and in [0, {}) (got {})",
                Compact(upper),
                Compact(v)
            ),
        )),
    }
}

/// A `google.protobuf.Duration` budget: normalised (seconds and nanos of one sign, |nanos| <
/// 10⁹), not negative, at most the server's `max_planning_time`.
fn planning_time(
    value: Option<&prost_types::Duration>,
    limits: &Limits,
) -> Result<Option<Duration>> {
    let Some(value) = value else { return Ok(None) };
    let path = Path::Root("planning_time");
    let max = limits.max_planning_time;
    if value.seconds < 0 || value.nanos < 0 || value.nanos >= 1_000_000_000 {
        return Err(invalid(
            path,
            format!(
                "must be a non-negative duration (got {} s {} ns)",
                value.seconds, value.nanos
            ),
        ));
    }
    let duration = Duration::new(value.seconds as u64, value.nanos as u32);
    if duration > max {
        return Err(invalid(
            path,
            format!("{duration:?} exceeds max_planning_time = {max:?}"),
        ));
    }
    Ok(Some(duration))
}

/// Validates a PlanFollowers request.
pub fn plan_input(request: &pb::PlanFollowersRequest, limits: &Limits) -> Result<PlanInput> {
    limit(
        Path::Root("horizon"),
        "max_horizon",
        limits.max_horizon as usize,
        request.horizon as usize,
    )?;
    let horizon = (request.horizon as usize).max(1);
    limit(
        Path::Root("robots"),
        "max_robots",
        limits.max_robots,
        request.robots.len(),
    )?;
    limit(
        Path::Root("anchors"),
        "max_anchors",
        limits.max_anchors,
        request.anchors.len(),
    )?;
    limit(
        Path::Root("follower_actions"),
        "max_actions",
        limits.max_actions,
        request.follower_actions.len(),
    )?;

    let mut seen = HashSet::new();
    let mut robots = Vec::with_capacity(request.robots.len());
    let mut mean = DVector::zeros(2 * request.robots.len());
    let mut robot_actions = Vec::with_capacity(request.robots.len());
    let mut robot_ranges = Vec::with_capacity(request.robots.len());
    let mut leader_steps: Vec<Vec<Vector2<f64>>> = Vec::new();
    for (i, robot) in request.robots.iter().enumerate() {
        let robots_path = Path::Root("robots");
        let path = robots_path.index(i);
        unique_id(path.field("id"), &robot.id, &mut seen)?;
        let role = role(path.field("role"), robot.role)?;
        let position = required_vec2(path.field("mean"), robot.mean.as_ref())?;
        mean[2 * i] = position.x;
        mean[2 * i + 1] = position.y;
        let motion_noise = nearest_psd2(cov2(
            path.field("motion_noise"),
            robot.motion_noise.as_ref(),
        )?);
        let mut control = optional_vec2(path.field("control"), robot.control.as_ref())?;
        let controls_path = path.field("controls");
        let steps = collect_n(robot.controls.len(), |t| {
            vec2(controls_path.index(t), &robot.controls[t])
        })?;
        if role == Role::Leader {
            if steps.is_empty() {
                leader_steps.push(vec![control; horizon]);
            } else if steps.len() == horizon {
                control = steps[0];
                leader_steps.push(steps);
            } else {
                return Err(invalid(
                    controls_path,
                    format!(
                        "has {} entries; a leader's controls need one per step of the horizon \
                         ({horizon}), or none for `control` at every step",
                        steps.len()
                    ),
                ));
            }
        }
        let actions_path = path.field("actions");
        limit(
            actions_path,
            "max_actions",
            limits.max_actions,
            robot.actions.len(),
        )?;
        // Checked for every robot, kept for followers (a leader's moves are its control).
        robot_actions.push(if robot.actions.is_empty() {
            None
        } else if role == Role::Leader {
            for (j, a) in robot.actions.iter().enumerate() {
                vec2(actions_path.index(j), a)?;
            }
            None
        } else {
            Some(collect_n(robot.actions.len(), |j| {
                vec2(actions_path.index(j), &robot.actions[j])
            })?)
        });
        robot_ranges.push(
            robot
                .range
                .map(|r| positive_range(path.field("range"), r))
                .transpose()?,
        );
        robots.push(Robot {
            id: robot.id.clone(),
            role,
            motion_noise,
            // Followers' moves are what is planned: a sent control is ignored (documented).
            control: if role == Role::Leader {
                control
            } else {
                Vector2::zeros()
            },
        });
    }
    if !robots.iter().any(|r| r.role == Role::Leader) {
        return Err(RequestError::invalid(
            "robots",
            "no leader (at least one robot needs ROLE_LEADER)",
        ));
    }
    if !robots.iter().any(|r| r.role == Role::Follower) {
        return Err(RequestError::invalid(
            "robots",
            "no follower (at least one robot needs ROLE_FOLLOWER)",
        ));
    }

    let mut anchors = Vec::with_capacity(request.anchors.len());
    for (i, anchor) in request.anchors.iter().enumerate() {
        let anchors_path = Path::Root("anchors");
        let path = anchors_path.index(i);
        unique_id(path.field("id"), &anchor.id, &mut seen)?;
        anchors.push(Anchor {
            id: anchor.id.clone(),
            position: required_vec2(path.field("position"), anchor.position.as_ref())?,
        });
    }

    let covariance = joint_covariance(&request.covariance, robots.len())?;
    let range = positive_range(Path::Root("range"), request.range)?;
    let model = measurement_model(request)?;

    let follower_actions = if request.follower_actions.is_empty() {
        planner::default_follower_actions()
    } else {
        request
            .follower_actions
            .iter()
            .enumerate()
            .map(|(i, a)| vec2(Path::Root("follower_actions").index(i), a))
            .collect::<Result<Vec<_>>>()?
    };

    let map = workspace("workspace", request.workspace.as_ref(), limits)?;
    let link_model = link_model("link_model", request.link_model)?;
    for (i, robot) in robots.iter().enumerate() {
        let robots_path = Path::Root("robots");
        let path = robots_path.index(i);
        let p = Vector2::new(mean[2 * i], mean[2 * i + 1]);
        if !map.within_boundary(p) {
            return Err(invalid(path.field("mean"), "outside workspace.boundary"));
        }
        outside_obstacles(path.field("mean"), &map, p)?;
        if robot.role == Role::Follower {
            let candidates = robot_actions[i].as_ref().unwrap_or(&follower_actions);
            if map.feasible_actions(p, candidates).is_empty() {
                return Err(invalid(
                    path,
                    format!(
                        "follower {:?} has no feasible move: each of its {} candidate moves \
                         leaves workspace.boundary or meets an obstacle",
                        robot.id,
                        candidates.len()
                    ),
                ));
            }
        }
    }
    for (i, anchor) in anchors.iter().enumerate() {
        let anchors_path = Path::Root("anchors");
        let path = anchors_path.index(i);
        outside_obstacles(path.field("position"), &map, anchor.position)?;
    }

    let method = method(
        "prediction_method",
        request.prediction_method,
        request.series_degree,
        request.monte_carlo_samples,
        request.seed,
        limits,
    )?;
    let policy = match enumeration::<pb::PlanningPolicy>(Path::Root("policy"), request.policy)? {
        pb::PlanningPolicy::Unspecified | pb::PlanningPolicy::ExpectedCost => Policy::ExpectedCost,
        pb::PlanningPolicy::MeanDistance => Policy::MeanDistance,
    };
    let tie_break = match enumeration::<pb::TieBreak>(Path::Root("tie_break"), request.tie_break)? {
        pb::TieBreak::Unspecified | pb::TieBreak::First => TieBreak::First,
        pb::TieBreak::Random => TieBreak::Random { seed: request.seed },
    };
    let defaults = PlanOptions::default();
    let requested = |v: u64| usize::try_from(v).unwrap_or(usize::MAX);
    limit(
        Path::Root("state_budget"),
        "max_state_budget",
        limits.max_state_budget,
        requested(request.state_budget),
    )?;
    limit(
        Path::Root("action_budget"),
        "max_action_budget",
        limits.max_action_budget,
        requested(request.action_budget),
    )?;
    let options = PlanOptions {
        policy,
        method,
        assume_independent: request.assume_independent,
        epsilon: unit_interval(
            Path::Root("epsilon"),
            request.epsilon,
            defaults.epsilon,
            0.5,
        )?,
        delta: unit_interval(Path::Root("delta"), request.delta, defaults.delta, 1.0)?,
        state_budget: budget(request.state_budget, defaults.state_budget),
        action_budget: budget(request.action_budget, defaults.action_budget),
        tie_break,
        planning_time: planning_time(request.planning_time.as_ref(), limits)?,
        interval_tolerance: unit_interval(
            Path::Root("interval_tolerance"),
            request.interval_tolerance,
            defaults.interval_tolerance,
            1.0,
        )?,
        // The server's to decide (the cores other requests leave free), not the caller's.
        threads: defaults.threads,
    };
    let objective = match enumeration::<pb::HorizonObjective>(
        Path::Root("horizon_objective"),
        request.horizon_objective,
    )? {
        pb::HorizonObjective::Unspecified | pb::HorizonObjective::FinalTrace => {
            HorizonObjective::FinalTrace
        }
        pb::HorizonObjective::SumOfTraces => HorizonObjective::SumOfTraces,
    };
    let horizon_options = HorizonOptions {
        objective,
        prune_below: unit_interval(
            Path::Root("horizon_prune_probability"),
            request.horizon_prune_probability,
            HorizonOptions::for_horizon(horizon).prune_below,
            1.0,
        )?,
        ..HorizonOptions::for_horizon(horizon)
    };
    // Step-major: leader_controls[t][k] is the k-th leader's move at step t.
    let leader_controls = (0..horizon)
        .map(|t| leader_steps.iter().map(|steps| steps[t]).collect())
        .collect();

    Ok(PlanInput {
        problem: PlanningProblem {
            team: TeamBelief {
                robots,
                anchors,
                mean,
                covariance,
            },
            range,
            model,
            follower_actions,
        },
        options,
        world: PlanWorld {
            workspace: map,
            link_model,
            robot_actions,
            robot_ranges,
        },
        horizon,
        leader_controls,
        horizon_options,
    })
}

/// 0 means the default; anything above `usize::MAX` saturates (32-bit targets).
fn budget(value: u64, default: usize) -> usize {
    if value == 0 {
        default
    } else {
        usize::try_from(value).unwrap_or(usize::MAX)
    }
}

fn node_id(team: &TeamBelief, index: usize) -> String {
    let n = team.robots.len();
    if index < n {
        team.robots[index].id.clone()
    } else {
        team.anchors
            .get(index - n)
            .map_or_else(|| format!("#{index}"), |a| a.id.clone())
    }
}

/// Encodes an H-step plan: its first step as [`plan_response`] does, with the look-ahead's
/// counters.
pub fn horizon_response(team: &TeamBelief, plan: &HorizonPlan) -> pb::PlanFollowersResponse {
    pb::PlanFollowersResponse {
        horizon: u32::try_from(plan.horizon).unwrap_or(u32::MAX),
        nodes_expanded: plan.nodes_expanded,
        actions_pruned: plan.actions_pruned,
        ..plan_response(team, &plan.plan)
    }
}

/// Encodes a plan: ids instead of indices, one command per follower in request order.
pub fn plan_response(team: &TeamBelief, plan: &Plan) -> pb::PlanFollowersResponse {
    pb::PlanFollowersResponse {
        commands: plan
            .follower_controls
            .iter()
            .zip(&plan.feasible_actions)
            .map(|((i, u), &feasible)| pb::FollowerCommand {
                robot_id: node_id(team, *i),
                control: Some(pb::Vec2 { x: u.x, y: u.y }),
                feasible_actions: u32::try_from(feasible).unwrap_or(u32::MAX),
            })
            .collect(),
        expected_cost: plan.expected_cost,
        expected_cost_lower: plan.cost_lower,
        expected_cost_upper: plan.cost_upper,
        cost_exact: plan.cost_exact,
        actions_exhaustive: plan.actions_exhaustive,
        states_evaluated: plan.states_evaluated,
        actions_evaluated: plan.actions_evaluated,
        links: plan
            .links
            .iter()
            .map(|l| pb::PlannedLink {
                node_a: node_id(team, l.a),
                node_b: node_id(team, l.b),
                probability: l.probability,
                mean_distance: l.mean_distance,
            })
            .collect(),
        tied_actions: plan.tied_actions,
        budget_exhausted: plan.budget_exhausted,
        horizon: 1,
        nodes_expanded: 1,
        actions_pruned: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The fast accept in `psd2` never accepts a matrix `check_covariance` rejects, and the
    /// two agree on every verdict, including near-singular and indefinite matrices.
    #[test]
    fn fast_psd_check_agrees_with_check_covariance() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let path = Path::Root("m");
        for i in 0..20_000 {
            let a: f64 = rng.random_range(-0.1..2.0);
            let c: f64 = rng.random_range(-0.1..2.0);
            // Correlations around ±1 give determinants around zero.
            let rho: f64 = rng.random_range(-1.02..1.02);
            let b = rho * (a.abs() * c.abs()).sqrt();
            let scale = if i % 3 == 0 { 1e-6 } else { 1.0 };
            let m = Matrix2::new(a * scale, b * scale, b * scale, c * scale);
            assert_eq!(
                psd2(path, &m).is_ok(),
                link::check_covariance(&m).is_ok(),
                "{m:?}"
            );
        }
    }

    /// A tiny joint covariance indefinite within the (absolute) tolerance is projected to a
    /// finite PSD matrix: unscaled, the eigen-decomposition of entries 1e-154 to 1e-302 gave
    /// NaN, and the planner refused the request as `request: non-finite value` (fuzzer,
    /// seed 1, request 819915).
    #[test]
    fn tiny_indefinite_joint_covariances_project_to_finite_matrices() {
        let mut values = vec![0.0; 36];
        values[4] = 1e-154;
        values[30] = 9.657205009013177e-302;
        values[32] = 1.136061285316794e-301;
        values[33] = 9.506316554015024e-303;
        values[34] = 1.4894643522545852e-302;
        let m = joint_covariance(&values, 3).expect("within the tolerance");
        assert!(m.iter().all(|v| v.is_finite()), "{m}");
        assert!(
            SymmetricEigen::new(m.clone() * 1e150).eigenvalues.min() >= -1e-15,
            "{m}"
        );
    }

    /// The Cholesky fast accept in `positive_semi_definite` never accepts a matrix the eigenvalue test
    /// rejects: random 6 × 6 covariances made singular, near-singular and indefinite by shifts
    /// around their smallest eigenvalue, at two scales.
    #[test]
    fn fast_joint_psd_check_agrees_with_the_eigenvalues() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut verdicts = [0usize; 2];
        for i in 0..5_000 {
            let a = DMatrix::<f64>::from_fn(6, 6, |_, _| rng.random_range(-1.0..1.0));
            let base = &a * a.transpose();
            let lowest = SymmetricEigen::new(base.clone()).eigenvalues.min();
            // Scaled and shifted so that the smallest eigenvalue is within ± 3 tolerances of 0.
            let scale = if i % 2 == 0 { 1.0 } else { 1e-4 };
            let singular = (base - DMatrix::identity(6, 6) * lowest) * scale;
            let amax = singular.amax().max(1.0);
            let offset = rng.random_range(-3.0..3.0) * MATRIX_TOLERANCE * amax;
            let m = singular + DMatrix::identity(6, 6) * offset;
            let eigen = SymmetricEigen::new(m.clone()).eigenvalues.min() < -MATRIX_TOLERANCE * amax;
            let verdict = positive_semi_definite(m.clone(), amax);
            assert_eq!(verdict.is_err(), eigen, "{m}");
            // What is accepted is positive semi-definite up to rounding, and close to `m`.
            if let Ok(p) = verdict {
                let lowest = SymmetricEigen::new(p.clone()).eigenvalues.min();
                assert!(lowest >= -1e-14 * amax, "{lowest}");
                assert!(
                    (&p - &m).amax() <= 4.0 * MATRIX_TOLERANCE * amax,
                    "{p} vs {m}"
                );
            }
            verdicts[usize::from(eigen)] += 1;
        }
        // Both verdicts occur.
        assert!(verdicts[0] > 500 && verdicts[1] > 500, "{verdicts:?}");
    }

    #[test]
    fn numbers_in_messages_are_compact() {
        let shown = |v: f64| Compact(v).to_string();
        assert_eq!(shown(1e300), "1e300");
        assert_eq!(shown(-1e308), "-1e308");
        assert_eq!(shown(1e-300), "1e-300");
        assert_eq!(shown(-1.5e-7), "-1.5e-7");
        assert_eq!(shown(1e6), "1e6");
        assert_eq!(shown(999_999.5), "999999.5");
        assert_eq!(shown(1e-4), "0.0001");
        assert_eq!(shown(-5.0), "-5");
        assert_eq!(shown(0.25), "0.25");
        assert_eq!(shown(0.0), "0");
        assert_eq!(shown(f64::NAN), "NaN");
        assert_eq!(shown(f64::NEG_INFINITY), "-inf");
        assert_eq!(shown(f64::MAX), "1.7976931348623157e308");
    }

    /// `unit_scale` brings any finite magnitude above 1 into [1, 4) by an exact power of two.
    #[test]
    fn unit_scale_is_an_exact_power_of_two() {
        for amax in [
            0.0,
            0.5,
            1.0,
            1.5,
            2.0,
            3.9,
            1e6,
            1e154,
            1e300,
            1e308,
            f64::MAX,
        ] {
            let unit = unit_scale(amax);
            let scaled = amax * unit;
            assert_eq!(
                unit.to_bits() & ((1 << 52) - 1),
                0,
                "{amax}: a power of two"
            );
            if amax > 1.0 {
                assert!((1.0..4.0).contains(&scaled), "{amax} -> {scaled}");
                assert_eq!(scaled / unit, amax, "exact");
            } else {
                assert_eq!(unit, 1.0);
            }
        }
        assert_eq!(unit_scale(f64::INFINITY), 1.0);
        assert_eq!(unit_scale(f64::NAN), 1.0);
    }

    /// The PSD check gives the same verdict at every magnitude: the random matrices of
    /// `fast_psd_check_agrees_with_check_covariance` scaled up to the largest double, where
    /// the unscaled arithmetic overflowed (a component of −1e308 was accepted).
    #[test]
    fn psd_verdicts_do_not_depend_on_the_magnitude() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let path = Path::Root("m");
        for _ in 0..5_000 {
            let a: f64 = rng.random_range(-0.1..2.0);
            let c: f64 = rng.random_range(-0.1..2.0);
            let rho: f64 = rng.random_range(-1.02..1.02);
            let b = rho * (a.abs() * c.abs()).sqrt();
            // Largest entry at least 1, where the tolerance is relative (1e-12 · ‖m‖).
            let base = Matrix2::new(a, b, b, c) * 1024.0;
            if base.amax() < 1.0 {
                continue;
            }
            let verdict = psd2(path, &base).is_ok();
            // Powers of two: the scaled matrices are exactly the same matrix.
            for scale in [
                2f64.powi(20),
                2f64.powi(511),
                2f64.powi(900),
                2f64.powi(1012),
            ] {
                let m = base * scale;
                assert!(m.iter().all(|v| v.is_finite()), "{m:?}");
                assert_eq!(psd2(path, &m).is_ok(), verdict, "{base:?} × {scale:e}");
            }
        }
        for bad in [
            Matrix2::new(-1e308, 0.0, 0.0, 0.1),
            Matrix2::new(0.1, -1e308, -1e308, 0.1),
            Matrix2::new(0.1, 1e308, 1e308, 0.1),
            Matrix2::new(-f64::MAX, 0.0, 0.0, -f64::MAX),
            Matrix2::new(1e308, f64::MAX, f64::MAX, 1e308),
        ] {
            let error = psd2(path, &bad).unwrap_err().to_string();
            assert!(
                error.starts_with("m: not positive semi-definite"),
                "{error}"
            );
        }
        for good in [
            Matrix2::new(f64::MAX, 0.0, 0.0, f64::MAX),
            Matrix2::new(f64::MAX, f64::MAX, f64::MAX, f64::MAX),
            Matrix2::new(1e308, -1e308, -1e308, 1e308),
        ] {
            assert_eq!(psd2(path, &good), Ok(()), "{good:?}");
        }
    }

    /// The joint covariance's check does not overflow either, and the matrix it returns is
    /// (m + mᵀ)/2 without the sums' overflow.
    #[test]
    fn joint_covariance_at_the_magnitude_limit() {
        let diagonal = |d: f64| vec![d, 0.0, 0.0, d];
        let error = joint_covariance(&diagonal(-1e308), 1).unwrap_err();
        assert_eq!(
            error.to_string(),
            "covariance[0]: must be at most 1e12 in magnitude (got -1e308)"
        );
        let m = joint_covariance(&[1e12; 4], 1).unwrap();
        assert_eq!(m, DMatrix::from_element(2, 2, 1e12));
        let error = joint_covariance(&[0.1, 1e12, 1e12, 0.1], 1).unwrap_err();
        assert!(
            error
                .to_string()
                .starts_with("covariance: not positive semi-definite (smallest eigenvalue -"),
            "{error}"
        );
        let error = joint_covariance(&[0.1, 1e12, -1e12, 0.1], 1).unwrap_err();
        assert!(error.to_string().contains("not symmetric"), "{error}");
        // A positive definite matrix is kept as sent, symmetrised: the halves of the sum.
        let values = [2.5, 0.3, 0.3 + 1e-12, 7.0];
        let m = joint_covariance(&values, 1).unwrap();
        let plain = DMatrix::from_row_slice(2, 2, &values);
        assert_eq!(m, (&plain + plain.transpose()) * 0.5);
        // One indefinite within the tolerance is planned with its projection.
        let m = joint_covariance(&[1.0, 0.0, 0.0, -1e-10], 1).unwrap();
        assert_eq!(m, DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]));
    }

    /// Every number of a link is inside the envelope, so Cov(a − b) cannot overflow: a node
    /// covariance of 1e308 is refused at its own field (it was refused, or in columns
    /// accepted, only after its sum overflowed).
    #[test]
    fn numbers_beyond_the_magnitude_limit_are_named() {
        let node = |mean: f64, variance: f64| pb::NodeState {
            mean: Some(pb::Vec2 { x: mean, y: 0.0 }),
            covariance: Some(pb::Cov2 {
                xx: variance,
                xy: 0.0,
                yy: variance,
            }),
            control: None,
            motion_noise: None,
        };
        let query = |a, b, range| pb::LinkQuery {
            a: Some(a),
            b: Some(b),
            range,
            cross_covariance: None,
        };
        let cases = [
            (
                query(node(0.0, 1e308), node(1.0, 1.0), 5.0),
                "links[2].a.covariance.xx: must be at most 1e12 in magnitude (got 1e308)",
            ),
            (
                query(node(0.0, 1.0), node(-2e12, 1.0), 5.0),
                "links[2].b.mean.x: must be at most 1e12 in magnitude (got -2e12)",
            ),
            (
                query(node(0.0, 1.0), node(1.0, 1.0), 1.5e12),
                "links[2].range: must be finite, > 0 and at most 1e12 (got 1.5e12)",
            ),
        ];
        for (query, message) in cases {
            assert_eq!(link_query(2, &query).unwrap_err().to_string(), message);
        }
        // The limit itself is inside.
        assert!(link_query(2, &query(node(1e12, 1e12), node(-1e12, 1e12), 1e12)).is_ok());
    }

    #[test]
    fn paths_name_nested_fields() {
        let links = Path::Root("links");
        let link = links.index(3);
        let node = link.field("a");
        assert_eq!(
            node.field("covariance").to_string(),
            "links[3].a.covariance"
        );
        assert_eq!(Path::Root("range").to_string(), "range");
    }
}
