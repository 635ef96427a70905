#include "clamp_lf.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>
#include <utility>

namespace clamp_lf {

std::vector<int> Layout::Leaders() const {
  std::vector<int> out;
  for (std::size_t i = 0; i < robots.size(); ++i) {
    if (robots[i].role == clamp::Role::kLeader) out.push_back(static_cast<int>(i));
  }
  return out;
}

World::World(const Layout& layout, std::uint64_t seed) : layout_(layout), rng_(seed) {
  for (const RobotSetup& robot : layout_.robots) positions_.push_back(robot.start);
}

Eigen::Vector2d World::Gaussian(const Eigen::Matrix2d& covariance) {
  const Eigen::Vector2d standard(normal_(rng_), normal_(rng_));
  // Cholesky factor L (L L^T = covariance); LDLT copes with a zero covariance too.
  const Eigen::LDLT<Eigen::Matrix2d> ldlt(covariance);
  const Eigen::Matrix2d l = ldlt.transpositionsP().transpose() *
                            Eigen::Matrix2d(ldlt.matrixL()) *
                            ldlt.vectorD().cwiseMax(0.0).cwiseSqrt().asDiagonal();
  return l * standard;
}

void World::Move(const std::vector<Eigen::Vector2d>& controls) {
  if (controls.size() != positions_.size()) throw std::invalid_argument("one control per robot");
  for (std::size_t i = 0; i < positions_.size(); ++i) {
    positions_[i] += controls[i] + Gaussian(layout_.motion_noise);
  }
}

std::vector<Observation> World::Observe(std::vector<std::string>* names) {
  std::vector<Observation> out;
  const int n = static_cast<int>(positions_.size());
  for (int i = 0; i < n; ++i) {
    const auto& pi = positions_[static_cast<std::size_t>(i)];
    for (std::size_t k = 0; k < layout_.anchors.size(); ++k) {
      const Eigen::Vector2d delta = pi - layout_.anchors[k].position;
      if (delta.norm() <= layout_.range) {
        out.push_back({i, -1, static_cast<int>(k), delta + Gaussian(layout_.measurement_noise)});
        if (names) names->push_back(layout_.robots[static_cast<std::size_t>(i)].id + "-" +
                                    layout_.anchors[k].id);
      }
    }
    for (int j = i + 1; j < n; ++j) {
      const Eigen::Vector2d delta = pi - positions_[static_cast<std::size_t>(j)];
      if (delta.norm() <= layout_.range) {
        out.push_back({i, j, -1, delta + Gaussian(layout_.measurement_noise)});
        if (names) names->push_back(layout_.robots[static_cast<std::size_t>(i)].id + "-" +
                                    layout_.robots[static_cast<std::size_t>(j)].id);
      }
    }
  }
  return out;
}

TeamEkf::TeamEkf(Eigen::VectorXd mean, Eigen::MatrixXd covariance)
    : mean_(std::move(mean)), covariance_(std::move(covariance)) {
  if (mean_.size() % 2 != 0 || covariance_.rows() != mean_.size() ||
      covariance_.cols() != mean_.size()) {
    throw std::invalid_argument("TeamEkf: need a 2n mean and a 2n x 2n covariance");
  }
}

void TeamEkf::Predict(const std::vector<Eigen::Vector2d>& controls, const Eigen::Matrix2d& q) {
  if (static_cast<Eigen::Index>(2 * controls.size()) != mean_.size()) {
    throw std::invalid_argument("TeamEkf::Predict: one control per robot");
  }
  for (std::size_t i = 0; i < controls.size(); ++i) {
    const auto at = static_cast<Eigen::Index>(2 * i);
    mean_.segment<2>(at) += controls[i];
    covariance_.block<2, 2>(at, at) += q;
  }
}

int TeamEkf::Update(const std::vector<Observation>& observations,
                    const std::vector<Eigen::Vector2d>& anchors, const Eigen::Matrix2d& r) {
  if (observations.empty()) return 0;
  const Eigen::Index n2 = mean_.size();
  const auto m = static_cast<Eigen::Index>(2 * observations.size());
  Eigen::MatrixXd h = Eigen::MatrixXd::Zero(m, n2);
  Eigen::VectorXd innovation(m);
  Eigen::MatrixXd noise = Eigen::MatrixXd::Zero(m, m);
  for (std::size_t k = 0; k < observations.size(); ++k) {
    const Observation& obs = observations[k];
    const auto row = static_cast<Eigen::Index>(2 * k);
    h.block<2, 2>(row, 2 * obs.i).setIdentity();
    Eigen::Vector2d other;
    if (obs.j >= 0) {
      h.block<2, 2>(row, 2 * obs.j) = -Eigen::Matrix2d::Identity();
      other = Position(obs.j);
    } else {
      other = anchors.at(static_cast<std::size_t>(obs.anchor));
    }
    innovation.segment<2>(row) = obs.z - (Position(obs.i) - other);
    noise.block<2, 2>(row, row) = r;
  }
  const Eigen::MatrixXd& p = covariance_;
  const Eigen::MatrixXd s = h * p * h.transpose() + noise;
  // K = P H^T S^-1 through a solve with the symmetric S, not an explicit inverse.
  const Eigen::MatrixXd gain = s.ldlt().solve(h * p).transpose();
  mean_ += gain * innovation;
  const Eigen::MatrixXd i_kh = Eigen::MatrixXd::Identity(n2, n2) - gain * h;
  const Eigen::MatrixXd joseph = i_kh * p * i_kh.transpose() + gain * noise * gain.transpose();
  covariance_ = 0.5 * (joseph + joseph.transpose());
  return static_cast<int>(observations.size());
}

Eigen::Vector2d LeaderControl(const Eigen::Vector2d& estimate, const Eigen::Vector2d& goal,
                              double speed) {
  const Eigen::Vector2d to_goal = goal - estimate;
  const double distance = to_goal.norm();
  return distance <= speed ? to_goal : Eigen::Vector2d(to_goal * (speed / distance));
}

std::string CommandLabel(const clamp::Vec2& u) {
  const auto is = [&u](double x, double y) {
    return std::abs(u.x - x) < 1e-9 && std::abs(u.y - y) < 1e-9;
  };
  if (is(0, 1)) return "North";
  if (is(0, -1)) return "South";
  if (is(1, 0)) return "East";
  if (is(-1, 0)) return "West";
  if (is(0, 0)) return "Stay";
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, "(%.2f,%.2f)", u.x, u.y);
  return buffer;
}

std::string FormatStep(const StepRecord& record) {
  std::ostringstream links;
  for (std::size_t i = 0; i < record.links.size(); ++i) links << (i ? "," : "") << record.links[i];
  std::ostringstream commands;
  for (const clamp::FollowerCommand& c : record.plan.commands) {
    commands << " " << c.robot_id << ":" << CommandLabel(c.control);
  }
  char head[160];
  std::snprintf(head, sizeof head, "step %3d  leader trace(P) %.4f  (planned %.4f)  links %zu ",
                record.step, record.leader_trace, record.plan.expected_cost,
                record.links.size());
  return std::string(head) + "[" + (record.links.empty() ? "-" : links.str()) + "] " +
         commands.str();
}

namespace {

Eigen::VectorXd StartMean(const Layout& layout) {
  Eigen::VectorXd mean(static_cast<Eigen::Index>(2 * layout.robots.size()));
  for (std::size_t i = 0; i < layout.robots.size(); ++i) {
    mean.segment<2>(static_cast<Eigen::Index>(2 * i)) = layout.robots[i].start;
  }
  return mean;
}

clamp::Vec2 Vec(const Eigen::Vector2d& v) { return clamp::Vec2{v.x(), v.y()}; }
clamp::Cov2 Cov(const Eigen::Matrix2d& m) { return clamp::Cov2{m(0, 0), m(0, 1), m(1, 1)}; }

}  // namespace

ClampLoop::ClampLoop(Layout layout, Planner plan, std::uint64_t seed, clamp::Policy policy,
                     clamp::Method method)
    : layout_(std::move(layout)),
      plan_(std::move(plan)),
      policy_(policy),
      method_(method),
      seed_(seed),
      world_(layout_, seed),
      ekf_(StartMean(layout_),
           layout_.initial_variance *
               Eigen::MatrixXd::Identity(static_cast<Eigen::Index>(2 * layout_.robots.size()),
                                         static_cast<Eigen::Index>(2 * layout_.robots.size()))) {}

clamp::Team ClampLoop::CurrentTeam(const std::vector<Eigen::Vector2d>& controls) const {
  clamp::Team team;
  for (std::size_t i = 0; i < layout_.robots.size(); ++i) {
    const RobotSetup& setup = layout_.robots[i];
    team.robots.push_back(clamp::Robot{setup.id, setup.role, Vec(ekf_.Position(static_cast<int>(i))),
                                       Cov(layout_.motion_noise), Vec(controls[i])});
  }
  for (const AnchorSetup& anchor : layout_.anchors) {
    team.anchors.push_back(clamp::Anchor{anchor.id, Vec(anchor.position)});
  }
  const Eigen::MatrixXd& p = ekf_.covariance();
  team.covariance.reserve(static_cast<std::size_t>(p.size()));
  for (Eigen::Index row = 0; row < p.rows(); ++row) {
    for (Eigen::Index col = 0; col < p.cols(); ++col) team.covariance.push_back(p(row, col));
  }
  team.range = layout_.range;
  team.measurement_model = clamp::MeasurementModel::kRelativePosition;
  team.relative_position_noise = Cov(layout_.measurement_noise);
  team.prediction_method = method_;
  team.policy = policy_;
  team.seed = seed_;
  return team;
}

double ClampLoop::LeaderTrace() const {
  double trace = 0.0;
  for (int i : layout_.Leaders()) trace += ekf_.Block(i).trace();
  return trace;
}

StepRecord ClampLoop::Step() {
  StepRecord record;
  record.step = ++step_;
  const std::size_t n = layout_.robots.size();
  std::vector<Eigen::Vector2d> controls(n, Eigen::Vector2d::Zero());
  for (int i : layout_.Leaders()) {
    controls[static_cast<std::size_t>(i)] =
        LeaderControl(ekf_.Position(i), layout_.leader_goal, layout_.leader_speed);
  }
  record.plan = plan_(CurrentTeam(controls));
  for (std::size_t i = 0; i < n; ++i) {
    if (layout_.robots[i].role == clamp::Role::kLeader) continue;
    const clamp::FollowerCommand* command = record.plan.Find(layout_.robots[i].id);
    if (!command) throw std::runtime_error("the plan has no command for " + layout_.robots[i].id);
    controls[i] = Eigen::Vector2d(command->control.x, command->control.y);
  }
  world_.Move(controls);
  ekf_.Predict(controls, layout_.motion_noise);
  const std::vector<Observation> observations = world_.Observe(&record.links);
  std::vector<Eigen::Vector2d> anchors;
  for (const AnchorSetup& anchor : layout_.anchors) anchors.push_back(anchor.position);
  ekf_.Update(observations, anchors, layout_.measurement_noise);
  record.true_positions = world_.positions();
  for (std::size_t i = 0; i < n; ++i) record.estimates.push_back(ekf_.Position(static_cast<int>(i)));
  record.leader_trace = LeaderTrace();
  return record;
}

}  // namespace clamp_lf
