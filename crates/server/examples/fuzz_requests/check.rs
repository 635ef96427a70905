//! The assertions on every answer, as pure functions of (request, answer): each broken one is
//! a [`Violation`] of a named kind.

use std::sync::OnceLock;

use clamp_api::pb;
use prost::Message;
use tonic::{Code, Status};

use crate::generate::{AnyRequest, Rpc};

/// Relative tolerance of `lower ≤ expected ≤ upper` (and of a point interval when
/// `cost_exact`): |excess| ≤ `COST_TOLERANCE` · max(|lower|, |expected|, |upper|), i.e. a
/// few thousand ulps, rounding in the planner's sums and nothing more.
pub(crate) const COST_TOLERANCE: f64 = 1e-9;

/// One broken assertion.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Violation {
    /// Stable name, for counting, `--tolerate` and the smoke test.
    pub(crate) kind: &'static str,
    /// What exactly was wrong (one line).
    pub(crate) detail: String,
}

fn violation(kind: &'static str, detail: impl Into<String>) -> Violation {
    Violation {
        kind,
        detail: detail.into(),
    }
}

/// Every kind this module (and the driver's extra checks) can report, with what it means.
pub(crate) const KINDS: [(&str, &str); 30] = [
    (
        "internal",
        "INTERNAL: the handler caught a panic or the computation aborted",
    ),
    (
        "deadline_exceeded",
        "DEADLINE_EXCEEDED under the default 30 s timeout",
    ),
    (
        "unexpected_code",
        "a code other than OK, INVALID_ARGUMENT, RESOURCE_EXHAUSTED",
    ),
    (
        "load_shed",
        "RESOURCE_EXHAUSTED for overload (the harness keeps within the permits)",
    ),
    (
        "error_without_field_path",
        "error message not `path: reason` (path like `links[3].a.mean.x`)",
    ),
    (
        "error_path_not_a_field",
        "error path's first segment is not a field of the request message",
    ),
    ("answer_shape", "wrong number or form of predictions"),
    (
        "probability_out_of_range",
        "a predicted probability NaN, infinite or outside [0, 1]",
    ),
    (
        "mean_distance_invalid",
        "a predicted mean distance NaN or negative",
    ),
    (
        "mean_distance_infinite",
        "a predicted mean distance +inf although the distance is below f64::MAX",
    ),
    (
        "mean_distance_beyond_f64",
        "finite inputs whose predicted means are more than f64::MAX apart: +inf answered",
    ),
    (
        "mean_distance_method_inconsistent",
        "MEAN_DISTANCE probability not 1 iff mean distance <= range",
    ),
    (
        "method_metadata_inconsistent",
        "regulation / raw_series present or absent against the method",
    ),
    (
        "raw_series_not_finite",
        "a raw_series value NaN or infinite",
    ),
    (
        "cost_not_finite",
        "expected cost or a bound NaN or infinite",
    ),
    (
        "cost_outside_interval",
        "expected cost outside [lower, upper] beyond the tolerance",
    ),
    ("cost_negative", "a cost (trace of a covariance) below zero"),
    (
        "exact_cost_not_a_point",
        "cost_exact but lower < upper beyond the tolerance",
    ),
    (
        "commands_inconsistent",
        "commands not one per follower in order, or a control not a candidate action",
    ),
    (
        "link_probability_out_of_range",
        "a planned link's probability NaN, infinite or outside [0, 1]",
    ),
    (
        "link_mean_distance_invalid",
        "a planned link's mean distance NaN or negative",
    ),
    (
        "link_mean_distance_infinite",
        "a planned link's mean distance +inf although the distance is below f64::MAX",
    ),
    (
        "link_mean_distance_beyond_f64",
        "a planned link's nodes more than f64::MAX apart: +inf answered",
    ),
    (
        "links_inconsistent",
        "planned links naming unknown nodes, or not 0/1 under MEAN_DISTANCE policy",
    ),
    (
        "counters_inconsistent",
        "tied_actions 0 or above actions_evaluated, or budget_exhausted without planning_time",
    ),
    (
        "nondeterministic",
        "the same request answered differently the second time",
    ),
    (
        "forms_disagree",
        "nested and columnar forms of the same links answered differently",
    ),
    (
        "scale_invariance",
        "EXACT / MEAN_DISTANCE changed when every length was scaled by a power of 2",
    ),
    (
        "harness_panic",
        "a panic outside the handlers (a bug of the fuzzer)",
    ),
    ("other", "unclassified"),
];

/// A handler's answer to one request.
#[derive(Debug, Clone)]
pub(crate) enum Answer {
    Predict(Result<pb::PredictConnectivityResponse, Status>),
    Plan(Result<pb::PlanFollowersResponse, Status>),
}

impl Answer {
    /// The gRPC code (OK included).
    pub(crate) fn code(&self) -> Code {
        match self {
            Answer::Predict(r) => r.as_ref().map_or_else(Status::code, |_| Code::Ok),
            Answer::Plan(r) => r.as_ref().map_or_else(Status::code, |_| Code::Ok),
        }
    }

    pub(crate) fn status(&self) -> Option<&Status> {
        match self {
            Answer::Predict(r) => r.as_ref().err(),
            Answer::Plan(r) => r.as_ref().err(),
        }
    }
}

/// Top-level fields of each request message (read from the served descriptor set, so that
/// fields added to the proto count): where an error path must start.
fn request_fields(rpc: Rpc) -> &'static [String] {
    static FIELDS: OnceLock<[Vec<String>; 2]> = OnceLock::new();
    let fields = FIELDS.get_or_init(|| {
        let set = prost_types::FileDescriptorSet::decode(clamp_api::FILE_DESCRIPTOR_SET)
            .expect("the served descriptor set decodes");
        let names = |message: &str| -> Vec<String> {
            set.file
                .iter()
                .filter(|f| f.package() == "clamp.v1")
                .flat_map(|f| &f.message_type)
                .filter(|m| m.name() == message)
                .flat_map(|m| &m.field)
                .map(|f| f.name().to_owned())
                .collect()
        };
        [
            names("PredictConnectivityRequest"),
            names("PlanFollowersRequest"),
        ]
    });
    match rpc {
        Rpc::Predict => &fields[0],
        Rpc::Plan => &fields[1],
    }
}

/// The first segment's name if `message` starts with a field path and `": "`:
/// `^[a-z_][a-z0-9_]*(\[\d+\])?(\.[a-z_][a-z0-9_]*(\[\d+\])?)*: `.
pub(crate) fn field_path_root(message: &str) -> Option<&str> {
    let bytes = message.as_bytes();
    let mut i = 0;
    let mut root_end = None;
    loop {
        // A name.
        let start = i;
        if !matches!(bytes.get(i), Some(b'a'..=b'z' | b'_')) {
            return None;
        }
        while matches!(bytes.get(i), Some(b'a'..=b'z' | b'0'..=b'9' | b'_')) {
            i += 1;
        }
        root_end.get_or_insert((start, i));
        // An optional index.
        if bytes.get(i) == Some(&b'[') {
            i += 1;
            let digits = i;
            while matches!(bytes.get(i), Some(b'0'..=b'9')) {
                i += 1;
            }
            if i == digits || bytes.get(i) != Some(&b']') {
                return None;
            }
            i += 1;
        }
        match bytes.get(i) {
            Some(b'.') => i += 1,
            Some(b':') if bytes.get(i + 1) == Some(&b' ') => {
                let (s, e) = root_end?;
                return Some(&message[s..e]);
            }
            _ => return None,
        }
    }
}

fn check_error(rpc: Rpc, status: &Status) -> Vec<Violation> {
    let message = status.message();
    let detail = || format!("{:?}: {}", status.code(), truncate(message, 300));
    match status.code() {
        Code::InvalidArgument | Code::ResourceExhausted => {
            if message.starts_with("server overloaded") {
                return vec![violation("load_shed", detail())];
            }
            match field_path_root(message) {
                None => vec![violation("error_without_field_path", detail())],
                Some(root) if !request_fields(rpc).iter().any(|f| f == root) => {
                    vec![violation("error_path_not_a_field", detail())]
                }
                Some(_) => Vec::new(),
            }
        }
        Code::DeadlineExceeded => vec![violation("deadline_exceeded", detail())],
        Code::Internal => vec![violation("internal", detail())],
        _ => vec![violation("unexpected_code", detail())],
    }
}

/// Every assertion on `answer` to `request`.
pub(crate) fn check(request: &AnyRequest, answer: &Answer) -> Vec<Violation> {
    match (request, answer) {
        (AnyRequest::Predict(_), Answer::Predict(Err(status))) => check_error(Rpc::Predict, status),
        (AnyRequest::Plan(_), Answer::Plan(Err(status))) => check_error(Rpc::Plan, status),
        (AnyRequest::Predict(q), Answer::Predict(Ok(a))) => check_predict(q, a),
        (AnyRequest::Plan(q), Answer::Plan(Ok(a))) => check_plan(q, a),
        _ => vec![violation("other", "answer of the other RPC")],
    }
}

fn probability_ok(p: f64) -> bool {
    p.is_finite() && (0.0..=1.0).contains(&p)
}

/// Mean-distance assertions on link `what`, under the given kinds; `expected` is the distance
/// of the predicted means computed here (`None` when they are more than `f64::MAX` apart).
fn distance_violation(
    what: &str,
    d: f64,
    expected: Option<f64>,
    kinds: [&'static str; 3],
) -> Option<Violation> {
    let [invalid, infinite, beyond] = kinds;
    if d.is_nan() || d < 0.0 {
        Some(violation(invalid, format!("{what}.mean_distance = {d}")))
    } else if d.is_infinite() {
        match expected {
            Some(e) => Some(violation(
                infinite,
                format!("{what}.mean_distance = {d}, the means are {e:e} apart"),
            )),
            None => Some(violation(
                beyond,
                format!("{what}.mean_distance = {d}, the means' difference overflows"),
            )),
        }
    } else {
        None
    }
}

/// ‖p − q‖ without overflow of the squares, `None` when it is beyond `f64::MAX`.
fn distance(p: (f64, f64), q: (f64, f64)) -> Option<f64> {
    let (dx, dy) = (p.0 - q.0, p.1 - q.1);
    let d = dx.hypot(dy);
    d.is_finite().then_some(d)
}

const PREDICT_DISTANCE_KINDS: [&str; 3] = [
    "mean_distance_invalid",
    "mean_distance_infinite",
    "mean_distance_beyond_f64",
];

const PLAN_DISTANCE_KINDS: [&str; 3] = [
    "link_mean_distance_invalid",
    "link_mean_distance_infinite",
    "link_mean_distance_beyond_f64",
];

/// The predicted means (mean + control) of link `i`'s two nodes, in either form.
fn predicted_means(
    request: &pb::PredictConnectivityRequest,
    i: usize,
) -> Option<((f64, f64), (f64, f64))> {
    let at = |column: &[f64]| column.get(i).copied().unwrap_or(0.0);
    match &request.link_columns {
        Some(c) if request.links.is_empty() => Some((
            (
                at(&c.a_mean_x) + at(&c.a_control_x),
                at(&c.a_mean_y) + at(&c.a_control_y),
            ),
            (
                at(&c.b_mean_x) + at(&c.b_control_x),
                at(&c.b_mean_y) + at(&c.b_control_y),
            ),
        )),
        _ => {
            let link = request.links.get(i)?;
            let node = |n: &Option<pb::NodeState>| -> Option<(f64, f64)> {
                let n = n.as_ref()?;
                let m = n.mean?;
                let u = n.control.unwrap_or_default();
                Some((m.x + u.x, m.y + u.y))
            };
            Some((node(&link.a)?, node(&link.b)?))
        }
    }
}

/// Keeps the first violation of each kind (with a count of the rest in its detail).
fn first_per_kind(all: Vec<Violation>) -> Vec<Violation> {
    let mut out: Vec<(Violation, usize)> = Vec::new();
    for v in all {
        match out.iter_mut().find(|(w, _)| w.kind == v.kind) {
            Some((_, n)) => *n += 1,
            None => out.push((v, 0)),
        }
    }
    out.into_iter()
        .map(|(mut v, more)| {
            if more > 0 {
                v.detail
                    .push_str(&format!(" (and {more} more in this answer)"));
            }
            v
        })
        .collect()
}

/// Link `i`'s range in either form, for the MEAN_DISTANCE check.
fn link_range(request: &pb::PredictConnectivityRequest, i: usize) -> Option<f64> {
    match &request.link_columns {
        Some(c) if request.links.is_empty() => c.range.get(i).copied(),
        _ => request.links.get(i).map(|l| l.range),
    }
}

fn check_predict(
    request: &pb::PredictConnectivityRequest,
    answer: &pb::PredictConnectivityResponse,
) -> Vec<Violation> {
    let mut out = Vec::new();
    let method = pb::PredictionMethod::try_from(request.method).ok();
    let columnar = request.link_columns.is_some() && request.links.is_empty();
    // (probability, mean distance, regulation, raw series) per link.
    let mut rows: Vec<(f64, f64, i32, Option<f64>)> = Vec::new();
    if columnar {
        let n = request.link_columns.as_ref().map_or(0, |c| c.range.len());
        let Some(c) = &answer.prediction_columns else {
            return vec![violation(
                "answer_shape",
                "columnar request answered without prediction_columns",
            )];
        };
        let paper = method == Some(pb::PredictionMethod::Paper);
        if !answer.links.is_empty()
            || c.probability.len() != n
            || c.mean_distance.len() != n
            || c.regulation.len() != if paper { n } else { 0 }
        {
            return vec![violation(
                "answer_shape",
                format!(
                    "{n} columnar links answered with {} probabilities, {} distances, {} \
                     regulations, {} nested links",
                    c.probability.len(),
                    c.mean_distance.len(),
                    c.regulation.len(),
                    answer.links.len()
                ),
            )];
        }
        for i in 0..n {
            let regulation = if paper { c.regulation[i] } else { 0 };
            rows.push((c.probability[i], c.mean_distance[i], regulation, None));
        }
    } else {
        if answer.prediction_columns.is_some() || answer.links.len() != request.links.len() {
            return vec![violation(
                "answer_shape",
                format!(
                    "{} nested links answered with {} links (columns: {})",
                    request.links.len(),
                    answer.links.len(),
                    answer.prediction_columns.is_some()
                ),
            )];
        }
        rows.extend(
            answer
                .links
                .iter()
                .map(|l| (l.probability, l.mean_distance, l.regulation, l.raw_series)),
        );
    }
    for (i, &(p, d, regulation, raw)) in rows.iter().enumerate() {
        let what = if columnar {
            format!("prediction_columns[{i}]")
        } else {
            format!("links[{i}]")
        };
        if !probability_ok(p) {
            out.push(violation(
                "probability_out_of_range",
                format!("{what}.probability = {p}"),
            ));
        }
        let expected = predicted_means(request, i).and_then(|(p, q)| distance(p, q));
        out.extend(distance_violation(
            &what,
            d,
            expected,
            PREDICT_DISTANCE_KINDS,
        ));
        if method == Some(pb::PredictionMethod::MeanDistance)
            && let Some(range) = link_range(request, i)
            && !d.is_nan()
            && p != if d <= range { 1.0 } else { 0.0 }
        {
            out.push(violation(
                "mean_distance_method_inconsistent",
                format!("{what}: probability {p}, mean distance {d}, range {range}"),
            ));
        }
        let paper = method == Some(pb::PredictionMethod::Paper);
        let has_regulation = regulation != pb::Regulation::Unspecified as i32;
        let series_method = matches!(
            method,
            Some(pb::PredictionMethod::Paper | pb::PredictionMethod::Series)
        );
        // `raw_series` only for PAPER and SERIES (absent is allowed for both: a regulation
        // decided, or the sum has no finite value), and never NaN or infinite.
        let metadata_ok = has_regulation == paper
            && pb::Regulation::try_from(regulation).is_ok()
            && (series_method || raw.is_none());
        if !metadata_ok {
            out.push(violation(
                "method_metadata_inconsistent",
                format!("{what}: method {method:?}, regulation {regulation}, raw_series {raw:?}"),
            ));
        }
        if let Some(r) = raw
            && !r.is_finite()
        {
            out.push(violation(
                "raw_series_not_finite",
                format!("{what}: method {method:?}, raw_series {r}"),
            ));
        }
    }
    first_per_kind(out)
}

/// The candidate actions of a request (the default five when it sends none).
fn candidate_actions(request: &pb::PlanFollowersRequest) -> Vec<(f64, f64)> {
    if request.follower_actions.is_empty() {
        clamp_domain::planner::default_follower_actions()
            .iter()
            .map(|a| (a.x, a.y))
            .collect()
    } else {
        request
            .follower_actions
            .iter()
            .map(|a| (a.x, a.y))
            .collect()
    }
}

/// A node's predicted mean under the plan: a leader's mean + its control, a follower's mean +
/// its command, an anchor's position.
fn planned_mean(
    request: &pb::PlanFollowersRequest,
    answer: &pb::PlanFollowersResponse,
    id: &str,
) -> Option<(f64, f64)> {
    if let Some(robot) = request.robots.iter().find(|r| r.id == id) {
        let m = robot.mean?;
        let u = if robot.role == pb::Role::Follower as i32 {
            answer
                .commands
                .iter()
                .find(|c| c.robot_id == id)
                .and_then(|c| c.control)
                .unwrap_or_default()
        } else {
            robot.control.unwrap_or_default()
        };
        return Some((m.x + u.x, m.y + u.y));
    }
    let p = request.anchors.iter().find(|a| a.id == id)?.position?;
    Some((p.x, p.y))
}

fn check_plan(
    request: &pb::PlanFollowersRequest,
    answer: &pb::PlanFollowersResponse,
) -> Vec<Violation> {
    let mut out = Vec::new();
    let (lower, expected, upper) = (
        answer.expected_cost_lower,
        answer.expected_cost,
        answer.expected_cost_upper,
    );
    let costs = format!("lower {lower}, expected {expected}, upper {upper}");
    if !(lower.is_finite() && expected.is_finite() && upper.is_finite()) {
        out.push(violation("cost_not_finite", costs.clone()));
    } else {
        let tolerance = COST_TOLERANCE * lower.abs().max(expected.abs()).max(upper.abs());
        if lower - expected > tolerance || expected - upper > tolerance {
            out.push(violation(
                "cost_outside_interval",
                format!("{costs} (tolerance {tolerance:e})"),
            ));
        }
        if lower < -tolerance {
            out.push(violation("cost_negative", costs.clone()));
        }
        if answer.cost_exact && upper - lower > tolerance {
            out.push(violation(
                "exact_cost_not_a_point",
                format!("cost_exact with {costs}"),
            ));
        }
    }
    let followers: Vec<&str> = request
        .robots
        .iter()
        .filter(|r| r.role == pb::Role::Follower as i32)
        .map(|r| r.id.as_str())
        .collect();
    let commanded: Vec<&str> = answer
        .commands
        .iter()
        .map(|c| c.robot_id.as_str())
        .collect();
    let actions = candidate_actions(request);
    let bad_control = answer.commands.iter().find(|c| {
        c.control.is_none_or(|u| {
            !actions
                .iter()
                .any(|&(x, y)| x.to_bits() == u.x.to_bits() && y.to_bits() == u.y.to_bits())
        })
    });
    if commanded != followers || bad_control.is_some() {
        out.push(violation(
            "commands_inconsistent",
            format!("followers {followers:?}, commands {commanded:?}, bad control {bad_control:?}"),
        ));
    }
    let known = |id: &str| {
        request.robots.iter().any(|r| r.id == id) || request.anchors.iter().any(|a| a.id == id)
    };
    let baseline = request.policy == pb::PlanningPolicy::MeanDistance as i32
        || request.prediction_method == pb::PredictionMethod::MeanDistance as i32;
    for (i, link) in answer.links.iter().enumerate() {
        let what = format!("links[{i}] ({}-{})", link.node_a, link.node_b);
        if !probability_ok(link.probability) {
            out.push(violation(
                "link_probability_out_of_range",
                format!("{what}.probability = {}", link.probability),
            ));
        }
        let expected = planned_mean(request, answer, &link.node_a)
            .zip(planned_mean(request, answer, &link.node_b))
            .and_then(|(p, q)| distance(p, q));
        out.extend(distance_violation(
            &what,
            link.mean_distance,
            expected,
            PLAN_DISTANCE_KINDS,
        ));
        if !known(&link.node_a)
            || !known(&link.node_b)
            || (baseline && link.probability != 0.0 && link.probability != 1.0)
        {
            out.push(violation(
                "links_inconsistent",
                format!("{what}: probability {}", link.probability),
            ));
        }
    }
    if answer.tied_actions == 0
        || u64::from(answer.tied_actions) > answer.actions_evaluated
        || (answer.budget_exhausted && request.planning_time.is_none())
    {
        out.push(violation(
            "counters_inconsistent",
            format!(
                "tied_actions {}, actions_evaluated {}, budget_exhausted {} without \
                 planning_time {}",
                answer.tied_actions,
                answer.actions_evaluated,
                answer.budget_exhausted,
                request.planning_time.is_none()
            ),
        ));
    }
    first_per_kind(out)
}

/// `text` cut to `max` characters (on a character boundary), with the length noted.
pub(crate) fn truncate(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        None => text.to_owned(),
        Some((cut, _)) => format!(
            "{}… ({} characters in all)",
            &text[..cut],
            text.chars().count()
        ),
    }
}

/// An error message with its numbers masked (`#`), so that messages differing only in indices
/// or values count as one: `links[#].a.mean.x: must be finite (got #)`.
pub(crate) fn message_shape(message: &str) -> String {
    let mut out = String::new();
    let mut rest = message;
    while let Some(c) = rest.chars().next() {
        let number = if let Some(tail) = ["NaN", "-inf", "inf"]
            .iter()
            .find_map(|w| rest.strip_prefix(w))
        {
            Some(tail)
        } else if c.is_ascii_digit()
            || (c == '-' && rest[1..].starts_with(|d: char| d.is_ascii_digit()))
        {
            let end = rest[1..]
                .find(|d: char| !(d.is_ascii_digit() || matches!(d, '.' | 'e' | '-' | '+')))
                .map_or(rest.len(), |e| e + 1);
            Some(&rest[end..])
        } else {
            None
        };
        match number {
            Some(tail) => {
                out.push('#');
                rest = tail;
            }
            None => {
                out.push(c);
                rest = &rest[c.len_utf8()..];
            }
        }
        if out.len() > 200 {
            out.push('…');
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_paths_are_recognised() {
        assert_eq!(field_path_root("range: must be > 0"), Some("range"));
        assert_eq!(
            field_path_root("links[3].a.covariance: not positive"),
            Some("links")
        );
        assert_eq!(
            field_path_root("link_columns.b_mean_x[2]: must be finite"),
            Some("link_columns")
        );
        assert_eq!(field_path_root("server overloaded: limit"), None);
        assert_eq!(field_path_root("Links: x"), None);
        assert_eq!(field_path_root("links[]: x"), None);
        assert_eq!(field_path_root("links[3]x: x"), None);
        assert_eq!(field_path_root("links:x"), None);
        assert_eq!(field_path_root(""), None);
    }

    #[test]
    fn message_shapes_mask_numbers() {
        assert_eq!(
            message_shape("links[12].a.mean.x: must be finite (got -inf)"),
            "links[#].a.mean.x: must be finite (got #)"
        );
        assert_eq!(
            message_shape("covariance: expected 36 values for 3 robots, got 1e-300"),
            "covariance: expected # values for # robots, got #"
        );
        assert_eq!(message_shape("a-b NaN"), "a-b #");
    }
}
