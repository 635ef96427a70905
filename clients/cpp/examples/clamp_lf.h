// A small CLAMP-LF world, the team's EKF and the loop that asks the planner service for the
// followers' moves (the paper's Section V.B), written for the C++ client's example:
//
// - the world: the paper's Table I team, anchor A (0, 0), leader r1 (0, 3) heading 1 m per
//   step straight towards (10, 10) from its own estimate, followers r2 (3, 5) and r3 (4, 2);
//   rho = 5 m; true motion p <- p + u + w, w ~ N(0, Q), Q = 0.04 I (eq. 21); a link is
//   measured only while its TRUE distance is within rho (eq. 3), as z = p_i - p_j + v,
//   v ~ N(0, R), R = 0.01 I (the linear relative-position model, eq. 22);
// - the EKF: the stacked robot positions (2n), anchors known; predict P <- P + blockdiag(Q);
//   one stacked update per step with H's block rows of eq. (24), Joseph form;
// - each step: the leader's move, PlanFollowers on the current belief, everyone moves, the
//   links in range are measured, the EKF updates.
#pragma once

#include <Eigen/Dense>

#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "clamp/types.h"

namespace clamp_lf {

struct RobotSetup {
  std::string id;
  clamp::Role role;
  Eigen::Vector2d start;
};

struct AnchorSetup {
  std::string id;
  Eigen::Vector2d position;
};

// The paper's Table I team and noise (defaults) and the leader's task.
struct Layout {
  std::vector<RobotSetup> robots{
      {"r1", clamp::Role::kLeader, {0.0, 3.0}},
      {"r2", clamp::Role::kFollower, {3.0, 5.0}},
      {"r3", clamp::Role::kFollower, {4.0, 2.0}},
  };
  std::vector<AnchorSetup> anchors{{"A", {0.0, 0.0}}};
  Eigen::Vector2d leader_goal{10.0, 10.0};
  double leader_speed = 1.0;                                       // m per step
  Eigen::Matrix2d motion_noise = 0.04 * Eigen::Matrix2d::Identity();  // Q
  Eigen::Matrix2d measurement_noise = 0.01 * Eigen::Matrix2d::Identity();  // R
  double range = 5.0;  // rho (m)
  // The robots know where they start (Section II.A): the belief starts exact.
  double initial_variance = 0.0;

  std::vector<int> Leaders() const;
};

// One link's relative-position measurement z = p_i - p_j + v; `j` is a robot, or -1 with
// `anchor` the anchor's index.
struct Observation {
  int i = 0;
  int j = -1;
  int anchor = -1;
  Eigen::Vector2d z = Eigen::Vector2d::Zero();
};

// True positions and the noise that corrupts motion and measurements.
class World {
 public:
  World(const Layout& layout, std::uint64_t seed);
  // Eq. (21): every robot moves by its control plus N(0, Q).
  void Move(const std::vector<Eigen::Vector2d>& controls);
  // Eq. (22) for every link whose true distance is <= rho; `names` gets "r1-A", "r1-r2", ...
  std::vector<Observation> Observe(std::vector<std::string>* names);
  const std::vector<Eigen::Vector2d>& positions() const { return positions_; }

 private:
  Eigen::Vector2d Gaussian(const Eigen::Matrix2d& covariance);

  Layout layout_;
  std::mt19937_64 rng_;
  std::normal_distribution<double> normal_{0.0, 1.0};
  std::vector<Eigen::Vector2d> positions_;
};

// The team's EKF over the stacked robot positions.
class TeamEkf {
 public:
  TeamEkf(Eigen::VectorXd mean, Eigen::MatrixXd covariance);
  // Means move by their controls, covariance grows by Q per robot (eq. 21 in expectation).
  void Predict(const std::vector<Eigen::Vector2d>& controls, const Eigen::Matrix2d& q);
  // One stacked update with every observation (eq. 22, H of eq. 24), Joseph form; returns the
  // number of observations used.
  int Update(const std::vector<Observation>& observations,
             const std::vector<Eigen::Vector2d>& anchors, const Eigen::Matrix2d& r);

  Eigen::Vector2d Position(int i) const { return mean_.segment<2>(2 * i); }
  Eigen::Matrix2d Block(int i) const { return covariance_.block<2, 2>(2 * i, 2 * i); }
  const Eigen::VectorXd& mean() const { return mean_; }
  const Eigen::MatrixXd& covariance() const { return covariance_; }

 private:
  Eigen::VectorXd mean_;
  Eigen::MatrixXd covariance_;
};

struct StepRecord {
  int step = 0;
  std::vector<Eigen::Vector2d> true_positions;  // after the move
  std::vector<Eigen::Vector2d> estimates;       // after the update
  double leader_trace = 0.0;     // trace of the leaders' posterior covariance blocks (m^2)
  std::vector<std::string> links;  // measured this step, e.g. "r1-A"
  clamp::Plan plan;              // the planner's answer for this step
};

// "North", "South", "East", "West", "Stay" for the 1 m grid moves, else "(dx,dy)".
std::string CommandLabel(const clamp::Vec2& control);

// "step   1  leader trace(P) 0.0398  (planned 0.0400)  links 6 [r1-A,...]  r2:North r3:Stay"
std::string FormatStep(const StepRecord& record);

class ClampLoop {
 public:
  using Planner = std::function<clamp::Plan(const clamp::Team&)>;

  ClampLoop(Layout layout, Planner plan, std::uint64_t seed = 0,
            clamp::Policy policy = clamp::Policy::kExpectedCost,
            clamp::Method method = clamp::Method::kExact);

  // The current belief, with the leaders' moves, as a planning request.
  clamp::Team CurrentTeam(const std::vector<Eigen::Vector2d>& controls) const;
  StepRecord Step();
  double LeaderTrace() const;
  const TeamEkf& ekf() const { return ekf_; }
  const World& world() const { return world_; }
  const Layout& layout() const { return layout_; }

 private:
  Layout layout_;
  Planner plan_;
  clamp::Policy policy_;
  clamp::Method method_;
  std::uint64_t seed_;
  World world_;
  TeamEkf ekf_;
  int step_ = 0;
};

// Straight towards `goal` from `estimate`, at most `speed` metres.
Eigen::Vector2d LeaderControl(const Eigen::Vector2d& estimate, const Eigen::Vector2d& goal,
                              double speed);

}  // namespace clamp_lf
