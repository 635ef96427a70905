#include "clamp/types.h"

#include <algorithm>
#include <array>
#include <utility>

namespace clamp {
namespace {

constexpr std::array<std::pair<Method, std::string_view>, 6> kMethods{{
    {Method::kUnspecified, "unspecified"},
    {Method::kExact, "exact"},
    {Method::kPaper, "paper"},
    {Method::kSeries, "series"},
    {Method::kMonteCarlo, "monte-carlo"},
    {Method::kMeanDistance, "mean-distance"},
}};

constexpr std::array<std::pair<Policy, std::string_view>, 3> kPolicies{{
    {Policy::kUnspecified, "unspecified"},
    {Policy::kExpectedCost, "expected-cost"},
    {Policy::kMeanDistance, "mean-distance"},
}};

template <class Table, class Enum>
std::string_view Lookup(const Table& table, Enum value) {
  for (const auto& [key, name] : table) {
    if (key == value) return name;
  }
  return "unknown";
}

template <class Table>
auto Parse(const Table& table, std::string_view name)
    -> std::optional<typename Table::value_type::first_type> {
  for (const auto& [key, known] : table) {
    if (known == name && known != "unspecified") return key;
  }
  return std::nullopt;
}

}  // namespace

std::string_view Name(Method method) { return Lookup(kMethods, method); }
std::string_view Name(Policy policy) { return Lookup(kPolicies, policy); }

std::string_view Name(Regulation regulation) {
  switch (regulation) {
    case Regulation::kUnspecified: return "unspecified";
    case Regulation::kNone: return "none";
    case Regulation::kThreeDeltaLow: return "three-delta-low";
    case Regulation::kThreeDeltaHigh: return "three-delta-high";
    case Regulation::kSaltation: return "saltation";
    case Regulation::kSingularCovariance: return "singular-covariance";
  }
  return "unknown";
}

std::string_view Name(MeasurementModel model) {
  switch (model) {
    case MeasurementModel::kUnspecified: return "unspecified";
    case MeasurementModel::kRelativePosition: return "relative-position";
    case MeasurementModel::kRange: return "range";
  }
  return "unknown";
}

std::string_view Name(ServingStatus status) {
  switch (status) {
    case ServingStatus::kUnknown: return "UNKNOWN";
    case ServingStatus::kServing: return "SERVING";
    case ServingStatus::kNotServing: return "NOT_SERVING";
    case ServingStatus::kServiceUnknown: return "SERVICE_UNKNOWN";
  }
  return "unknown";
}

std::optional<Method> ParseMethod(std::string_view name) { return Parse(kMethods, name); }
std::optional<Policy> ParsePolicy(std::string_view name) { return Parse(kPolicies, name); }

void LinkColumns::Append(const LinkQuery& link, bool with_cross) {
  range.push_back(link.range);
  const auto node = [](const NodeState& n, std::vector<double>* mx, std::vector<double>* my,
                       std::vector<double>* cxx, std::vector<double>* cxy,
                       std::vector<double>* cyy, std::vector<double>* ux,
                       std::vector<double>* uy, std::vector<double>* qxx,
                       std::vector<double>* qxy, std::vector<double>* qyy) {
    mx->push_back(n.mean.x);
    my->push_back(n.mean.y);
    cxx->push_back(n.covariance.xx);
    cxy->push_back(n.covariance.xy);
    cyy->push_back(n.covariance.yy);
    ux->push_back(n.control.x);
    uy->push_back(n.control.y);
    qxx->push_back(n.motion_noise.xx);
    qxy->push_back(n.motion_noise.xy);
    qyy->push_back(n.motion_noise.yy);
  };
  node(link.a, &a_mean_x, &a_mean_y, &a_covariance_xx, &a_covariance_xy, &a_covariance_yy,
       &a_control_x, &a_control_y, &a_motion_noise_xx, &a_motion_noise_xy, &a_motion_noise_yy);
  node(link.b, &b_mean_x, &b_mean_y, &b_covariance_xx, &b_covariance_xy, &b_covariance_yy,
       &b_control_x, &b_control_y, &b_motion_noise_xx, &b_motion_noise_xy, &b_motion_noise_yy);
  if (with_cross) {
    const Mat2 c = link.cross_covariance.value_or(Mat2{});
    cross_covariance_xx.push_back(c.xx);
    cross_covariance_xy.push_back(c.xy);
    cross_covariance_yx.push_back(c.yx);
    cross_covariance_yy.push_back(c.yy);
  }
}

LinkColumns LinkColumns::FromLinks(const std::vector<LinkQuery>& links) {
  const bool with_cross = std::any_of(links.begin(), links.end(), [](const LinkQuery& l) {
    return l.cross_covariance.has_value();
  });
  LinkColumns columns;
  for (const LinkQuery& link : links) columns.Append(link, with_cross);
  return columns;
}

const FollowerCommand* Plan::Find(std::string_view robot_id) const {
  for (const FollowerCommand& command : commands) {
    if (command.robot_id == robot_id) return &command;
  }
  return nullptr;
}

}  // namespace clamp
