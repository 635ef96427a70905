#include "convert.h"

#include <utility>

namespace clamp::detail {
namespace {

void Set(pb::Vec2* out, const Vec2& v) {
  out->set_x(v.x);
  out->set_y(v.y);
}

void Set(pb::Cov2* out, const Cov2& m) {
  out->set_xx(m.xx);
  out->set_xy(m.xy);
  out->set_yy(m.yy);
}

void Set(pb::Mat2* out, const Mat2& m) {
  out->set_xx(m.xx);
  out->set_xy(m.xy);
  out->set_yx(m.yx);
  out->set_yy(m.yy);
}

// Every field is sent, zeros included: the server reads absent covariances, controls and
// noises as zero anyway, and a position is never absent.
void Set(pb::NodeState* out, const NodeState& node) {
  Set(out->mutable_mean(), node.mean);
  Set(out->mutable_covariance(), node.covariance);
  Set(out->mutable_control(), node.control);
  Set(out->mutable_motion_noise(), node.motion_noise);
}

// Enumerations keep their numbers, defined or not (proto3 enums are open).
template <class ProtoEnum, class Enum>
ProtoEnum Wire(Enum value) {
  return static_cast<ProtoEnum>(static_cast<int>(value));
}

void SetOptions(pb::PredictConnectivityRequest* request, const PredictOptions& options) {
  request->set_method(Wire<pb::PredictionMethod>(options.method));
  request->set_series_degree(options.series_degree);
  request->set_monte_carlo_samples(options.monte_carlo_samples);
  request->set_seed(options.seed);
}

void Assign(google::protobuf::RepeatedField<double>* out, const std::vector<double>& values) {
  out->Assign(values.begin(), values.end());
}

}  // namespace

pb::PredictConnectivityRequest ToProto(const std::vector<LinkQuery>& links,
                                       const PredictOptions& options) {
  pb::PredictConnectivityRequest request;
  SetOptions(&request, options);
  request.mutable_links()->Reserve(static_cast<int>(links.size()));
  for (const LinkQuery& link : links) {
    pb::LinkQuery* query = request.add_links();
    Set(query->mutable_a(), link.a);
    Set(query->mutable_b(), link.b);
    query->set_range(link.range);
    if (link.cross_covariance) Set(query->mutable_cross_covariance(), *link.cross_covariance);
  }
  return request;
}

pb::PredictConnectivityRequest ToProto(const LinkColumns& c, const PredictOptions& options) {
  pb::PredictConnectivityRequest request;
  SetOptions(&request, options);
  // Set even when empty: an empty batch of columns is answered with empty columns.
  pb::LinkColumns* out = request.mutable_link_columns();
  Assign(out->mutable_range(), c.range);
  Assign(out->mutable_a_mean_x(), c.a_mean_x);
  Assign(out->mutable_a_mean_y(), c.a_mean_y);
  Assign(out->mutable_a_covariance_xx(), c.a_covariance_xx);
  Assign(out->mutable_a_covariance_xy(), c.a_covariance_xy);
  Assign(out->mutable_a_covariance_yy(), c.a_covariance_yy);
  Assign(out->mutable_a_control_x(), c.a_control_x);
  Assign(out->mutable_a_control_y(), c.a_control_y);
  Assign(out->mutable_a_motion_noise_xx(), c.a_motion_noise_xx);
  Assign(out->mutable_a_motion_noise_xy(), c.a_motion_noise_xy);
  Assign(out->mutable_a_motion_noise_yy(), c.a_motion_noise_yy);
  Assign(out->mutable_b_mean_x(), c.b_mean_x);
  Assign(out->mutable_b_mean_y(), c.b_mean_y);
  Assign(out->mutable_b_covariance_xx(), c.b_covariance_xx);
  Assign(out->mutable_b_covariance_xy(), c.b_covariance_xy);
  Assign(out->mutable_b_covariance_yy(), c.b_covariance_yy);
  Assign(out->mutable_b_control_x(), c.b_control_x);
  Assign(out->mutable_b_control_y(), c.b_control_y);
  Assign(out->mutable_b_motion_noise_xx(), c.b_motion_noise_xx);
  Assign(out->mutable_b_motion_noise_xy(), c.b_motion_noise_xy);
  Assign(out->mutable_b_motion_noise_yy(), c.b_motion_noise_yy);
  Assign(out->mutable_cross_covariance_xx(), c.cross_covariance_xx);
  Assign(out->mutable_cross_covariance_xy(), c.cross_covariance_xy);
  Assign(out->mutable_cross_covariance_yx(), c.cross_covariance_yx);
  Assign(out->mutable_cross_covariance_yy(), c.cross_covariance_yy);
  return request;
}

pb::PlanFollowersRequest ToProto(const Team& team) {
  pb::PlanFollowersRequest request;
  for (const Robot& robot : team.robots) {
    pb::Robot* out = request.add_robots();
    out->set_id(robot.id);
    out->set_role(Wire<pb::Role>(robot.role));
    Set(out->mutable_mean(), robot.mean);
    Set(out->mutable_motion_noise(), robot.motion_noise);
    Set(out->mutable_control(), robot.control);
  }
  for (const Anchor& anchor : team.anchors) {
    pb::Anchor* out = request.add_anchors();
    out->set_id(anchor.id);
    Set(out->mutable_position(), anchor.position);
  }
  Assign(request.mutable_covariance(), team.covariance);
  request.set_range(team.range);
  request.set_measurement_model(Wire<pb::MeasurementModel>(team.measurement_model));
  if (team.relative_position_noise) {
    Set(request.mutable_relative_position_noise(), *team.relative_position_noise);
  }
  request.set_range_noise_variance(team.range_noise_variance);
  for (const Vec2& action : team.follower_actions) Set(request.add_follower_actions(), action);
  request.set_prediction_method(Wire<pb::PredictionMethod>(team.prediction_method));
  request.set_policy(Wire<pb::PlanningPolicy>(team.policy));
  request.set_series_degree(team.series_degree);
  request.set_monte_carlo_samples(team.monte_carlo_samples);
  request.set_seed(team.seed);
  if (team.epsilon) request.set_epsilon(*team.epsilon);
  if (team.delta) request.set_delta(*team.delta);
  if (team.interval_tolerance) request.set_interval_tolerance(*team.interval_tolerance);
  request.set_state_budget(team.state_budget);
  request.set_action_budget(team.action_budget);
  request.set_assume_independent(team.assume_independent);
  request.set_tie_break(Wire<pb::TieBreak>(team.tie_break));
  if (team.planning_time) {
    // google.protobuf.Duration: seconds and nanos of one sign.
    const std::int64_t ns = team.planning_time->count();
    request.mutable_planning_time()->set_seconds(ns / 1'000'000'000);
    request.mutable_planning_time()->set_nanos(static_cast<std::int32_t>(ns % 1'000'000'000));
  }
  return request;
}

std::vector<LinkPrediction> LinksFromProto(const pb::PredictConnectivityResponse& response) {
  std::vector<LinkPrediction> out;
  out.reserve(static_cast<std::size_t>(response.links_size()));
  for (const pb::LinkPrediction& link : response.links()) {
    LinkPrediction prediction;
    prediction.probability = link.probability();
    prediction.mean_distance = link.mean_distance();
    prediction.regulation = static_cast<Regulation>(static_cast<int>(link.regulation()));
    if (link.has_raw_series()) prediction.raw_series = link.raw_series();
    out.push_back(prediction);
  }
  return out;
}

PredictionColumns ColumnsFromProto(const pb::PredictionColumns& columns) {
  PredictionColumns out;
  out.probability.assign(columns.probability().begin(), columns.probability().end());
  out.mean_distance.assign(columns.mean_distance().begin(), columns.mean_distance().end());
  out.regulation.reserve(static_cast<std::size_t>(columns.regulation_size()));
  for (int regulation : columns.regulation()) {
    out.regulation.push_back(static_cast<Regulation>(regulation));
  }
  return out;
}

Plan FromProto(const pb::PlanFollowersResponse& response) {
  Plan plan;
  plan.commands.reserve(static_cast<std::size_t>(response.commands_size()));
  for (const pb::FollowerCommand& command : response.commands()) {
    plan.commands.push_back(
        FollowerCommand{command.robot_id(), Vec2{command.control().x(), command.control().y()}});
  }
  plan.expected_cost = response.expected_cost();
  plan.expected_cost_lower = response.expected_cost_lower();
  plan.expected_cost_upper = response.expected_cost_upper();
  plan.cost_exact = response.cost_exact();
  plan.actions_exhaustive = response.actions_exhaustive();
  plan.states_evaluated = response.states_evaluated();
  plan.actions_evaluated = response.actions_evaluated();
  plan.links.reserve(static_cast<std::size_t>(response.links_size()));
  for (const pb::PlannedLink& link : response.links()) {
    plan.links.push_back(
        PlannedLink{link.node_a(), link.node_b(), link.probability(), link.mean_distance()});
  }
  plan.tied_actions = response.tied_actions();
  plan.budget_exhausted = response.budget_exhausted();
  return plan;
}

}  // namespace clamp::detail
