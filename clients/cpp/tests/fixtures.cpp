#include "fixtures.h"

#include <google/protobuf/util/field_comparator.h>
#include <google/protobuf/util/message_differencer.h>

#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>
#include <stdexcept>

namespace clamp_test {
namespace pb = clamp::v1;

std::string FixturesDir() {
  if (const char* configured = std::getenv("CLAMP_FIXTURES_DIR"); configured && *configured) {
    return configured;
  }
  return CLAMP_FIXTURES_DIR_DEFAULT;
}

const Manifest* LoadManifest() {
  static const std::unique_ptr<Manifest> manifest = []() -> std::unique_ptr<Manifest> {
    std::ifstream in(FixturesDir() + "/manifest.txt");
    if (!in) return nullptr;
    auto out = std::make_unique<Manifest>();
    for (std::string line; std::getline(in, line);) {
      if (line.empty() || line[0] == '#') continue;
      std::istringstream fields(line);
      std::string kind, value;
      fields >> kind >> value;
      if (kind == "max_links") {
        out->max_links = std::stoi(value);
      } else {
        out->cases.push_back(Case{kind, value});
      }
    }
    return out;
  }();
  return manifest.get();
}

std::vector<Case> CasesOf(const std::string& kind) {
  std::vector<Case> out;
  if (const Manifest* manifest = LoadManifest()) {
    for (const Case& c : manifest->cases) {
      if (c.kind == kind) out.push_back(c);
    }
  }
  return out;
}

void LoadMessage(const std::string& file, google::protobuf::Message* message) {
  const std::string path = FixturesDir() + "/" + file;
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error("missing fixture " + path);
  std::stringstream bytes;
  bytes << in.rdbuf();
  if (!message->ParseFromString(bytes.str())) {
    throw std::runtime_error("undecodable fixture " + path);
  }
}

void LoadStatus(const std::string& name, std::string* code, std::string* message) {
  const std::string path = FixturesDir() + "/" + name + ".status.txt";
  std::ifstream in(path);
  if (!in || !std::getline(in, *code) || !std::getline(in, *message)) {
    throw std::runtime_error("missing or short fixture " + path);
  }
}

namespace {

clamp::Vec2 V(const pb::Vec2& v) { return {v.x(), v.y()}; }
clamp::Cov2 C(const pb::Cov2& m) { return {m.xx(), m.xy(), m.yy()}; }

clamp::NodeState Node(const pb::NodeState& n) {
  return clamp::NodeState{V(n.mean()), C(n.covariance()), V(n.control()), C(n.motion_noise())};
}

std::vector<double> Column(const google::protobuf::RepeatedField<double>& c) {
  return std::vector<double>(c.begin(), c.end());
}

}  // namespace

std::vector<clamp::LinkQuery> LinksFromRequest(const pb::PredictConnectivityRequest& r) {
  std::vector<clamp::LinkQuery> out;
  for (const pb::LinkQuery& q : r.links()) {
    clamp::LinkQuery link{Node(q.a()), Node(q.b()), q.range(), std::nullopt};
    if (q.has_cross_covariance()) {
      const pb::Mat2& m = q.cross_covariance();
      link.cross_covariance = clamp::Mat2{m.xx(), m.xy(), m.yx(), m.yy()};
    }
    out.push_back(link);
  }
  return out;
}

clamp::LinkColumns ColumnsFromRequest(const pb::LinkColumns& c) {
  clamp::LinkColumns out;
  out.range = Column(c.range());
  out.a_mean_x = Column(c.a_mean_x());
  out.a_mean_y = Column(c.a_mean_y());
  out.a_covariance_xx = Column(c.a_covariance_xx());
  out.a_covariance_xy = Column(c.a_covariance_xy());
  out.a_covariance_yy = Column(c.a_covariance_yy());
  out.a_control_x = Column(c.a_control_x());
  out.a_control_y = Column(c.a_control_y());
  out.a_motion_noise_xx = Column(c.a_motion_noise_xx());
  out.a_motion_noise_xy = Column(c.a_motion_noise_xy());
  out.a_motion_noise_yy = Column(c.a_motion_noise_yy());
  out.b_mean_x = Column(c.b_mean_x());
  out.b_mean_y = Column(c.b_mean_y());
  out.b_covariance_xx = Column(c.b_covariance_xx());
  out.b_covariance_xy = Column(c.b_covariance_xy());
  out.b_covariance_yy = Column(c.b_covariance_yy());
  out.b_control_x = Column(c.b_control_x());
  out.b_control_y = Column(c.b_control_y());
  out.b_motion_noise_xx = Column(c.b_motion_noise_xx());
  out.b_motion_noise_xy = Column(c.b_motion_noise_xy());
  out.b_motion_noise_yy = Column(c.b_motion_noise_yy());
  out.cross_covariance_xx = Column(c.cross_covariance_xx());
  out.cross_covariance_xy = Column(c.cross_covariance_xy());
  out.cross_covariance_yx = Column(c.cross_covariance_yx());
  out.cross_covariance_yy = Column(c.cross_covariance_yy());
  return out;
}

clamp::PredictOptions OptionsFromRequest(const pb::PredictConnectivityRequest& r) {
  return clamp::PredictOptions{static_cast<clamp::Method>(static_cast<int>(r.method())),
                               r.series_degree(), r.monte_carlo_samples(), r.seed()};
}

clamp::Team TeamFromRequest(const pb::PlanFollowersRequest& r) {
  clamp::Team team;
  for (const pb::Robot& robot : r.robots()) {
    team.robots.push_back(clamp::Robot{robot.id(),
                                       static_cast<clamp::Role>(static_cast<int>(robot.role())),
                                       V(robot.mean()), C(robot.motion_noise()),
                                       V(robot.control())});
  }
  for (const pb::Anchor& anchor : r.anchors()) {
    team.anchors.push_back(clamp::Anchor{anchor.id(), V(anchor.position())});
  }
  team.covariance = Column(r.covariance());
  team.range = r.range();
  team.measurement_model =
      static_cast<clamp::MeasurementModel>(static_cast<int>(r.measurement_model()));
  if (r.has_relative_position_noise()) team.relative_position_noise = C(r.relative_position_noise());
  team.range_noise_variance = r.range_noise_variance();
  for (const pb::Vec2& action : r.follower_actions()) team.follower_actions.push_back(V(action));
  team.prediction_method = static_cast<clamp::Method>(static_cast<int>(r.prediction_method()));
  team.policy = static_cast<clamp::Policy>(static_cast<int>(r.policy()));
  team.series_degree = r.series_degree();
  team.monte_carlo_samples = r.monte_carlo_samples();
  team.seed = r.seed();
  if (r.has_epsilon()) team.epsilon = r.epsilon();
  if (r.has_delta()) team.delta = r.delta();
  team.state_budget = r.state_budget();
  team.action_budget = r.action_budget();
  team.assume_independent = r.assume_independent();
  team.tie_break = static_cast<clamp::TieBreak>(static_cast<int>(r.tie_break()));
  return team;
}

bool Equivalent(const google::protobuf::Message& a, const google::protobuf::Message& b,
                std::string* difference) {
  google::protobuf::util::DefaultFieldComparator comparator;
  comparator.set_treat_nan_as_equal(true);
  google::protobuf::util::MessageDifferencer differencer;
  differencer.set_message_field_comparison(
      google::protobuf::util::MessageDifferencer::EQUIVALENT);
  differencer.set_field_comparator(&comparator);
  differencer.ReportDifferencesToString(difference);
  return differencer.Compare(a, b);
}

}  // namespace clamp_test
