// The example's world, EKF and loop without a server (the planner is a stand-in).
#include <gtest/gtest.h>

#include <cmath>

#include "clamp_lf.h"

namespace {

using clamp_lf::Observation;

// Eq. (5)'s information form: P+ = (P^-1 + H^T R^-1 H)^-1, mean+ = mean + P+ H^T R^-1 (z - H mean).
TEST(TeamEkf, TheUpdateEqualsTheInformationForm) {
  Eigen::MatrixXd a(6, 6);
  a << 0.3, 0.0, 0.0, 0.0, 0.0, 0.0,  //
      0.05, 0.28, 0.0, 0.0, 0.0, 0.0,  //
      0.1, 0.02, 0.25, 0.0, 0.0, 0.0,  //
      0.0, 0.08, 0.04, 0.27, 0.0, 0.0,  //
      0.06, -0.03, 0.05, 0.01, 0.22, 0.0,  //
      -0.02, 0.07, 0.0, 0.05, 0.03, 0.24;
  const Eigen::MatrixXd p = a * a.transpose();
  Eigen::VectorXd mean(6);
  mean << 0.0, 3.0, 3.0, 5.0, 4.0, 2.0;
  const Eigen::Matrix2d r = 0.01 * Eigen::Matrix2d::Identity();
  const std::vector<Eigen::Vector2d> anchors{{0.0, 0.0}};
  const std::vector<Observation> observations{
      {0, -1, 0, {0.1, 3.05}}, {0, 1, -1, {-3.1, -1.9}}, {1, 2, -1, {-0.95, 3.02}}};
  clamp_lf::TeamEkf ekf(mean, p);
  EXPECT_EQ(ekf.Update(observations, anchors, r), 3);

  Eigen::MatrixXd h = Eigen::MatrixXd::Zero(6, 6);
  Eigen::VectorXd z(6), predicted(6);
  h.block<2, 2>(0, 0).setIdentity();
  h.block<2, 2>(2, 0).setIdentity();
  h.block<2, 2>(2, 2) = -Eigen::Matrix2d::Identity();
  h.block<2, 2>(4, 2).setIdentity();
  h.block<2, 2>(4, 4) = -Eigen::Matrix2d::Identity();
  z << 0.1, 3.05, -3.1, -1.9, -0.95, 3.02;
  const Eigen::MatrixXd r_inv = (0.01 * Eigen::MatrixXd::Identity(6, 6)).inverse();
  const Eigen::MatrixXd posterior = (p.inverse() + h.transpose() * r_inv * h).inverse();
  const Eigen::VectorXd posterior_mean = mean + posterior * h.transpose() * r_inv * (z - h * mean);
  EXPECT_LT((ekf.covariance() - posterior).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_LT((ekf.mean() - posterior_mean).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_EQ(ekf.covariance(), ekf.covariance().transpose());
}

TEST(TeamEkf, PredictMovesTheMeansAndAddsQPerRobot) {
  clamp_lf::TeamEkf ekf(Eigen::VectorXd::Zero(4), Eigen::MatrixXd::Zero(4, 4));
  const Eigen::Matrix2d q = 0.04 * Eigen::Matrix2d::Identity();
  ekf.Predict({{1.0, 0.0}, {0.0, -1.0}}, q);
  EXPECT_EQ(ekf.Position(0), Eigen::Vector2d(1.0, 0.0));
  EXPECT_EQ(ekf.Position(1), Eigen::Vector2d(0.0, -1.0));
  EXPECT_EQ(ekf.Block(1), q);
  EXPECT_EQ(ekf.covariance()(0, 2), 0.0);
  EXPECT_EQ(ekf.Update({}, {}, q), 0);
  EXPECT_THROW(ekf.Predict({{1.0, 0.0}}, q), std::invalid_argument);
}

TEST(World, OnlyLinksWithinRangeAreMeasured) {
  clamp_lf::Layout layout;
  clamp_lf::World world(layout, 1);
  std::vector<std::string> names;
  // Table I: every one of the six links is within 5 m at the start... except {A, r2} (5.83 m).
  const auto observations = world.Observe(&names);
  EXPECT_EQ(names, (std::vector<std::string>{"r1-A", "r1-r2", "r1-r3", "r2-r3", "r3-A"}));
  EXPECT_EQ(observations.size(), 5u);
  for (const Observation& obs : observations) {
    const Eigen::Vector2d other = obs.j >= 0 ? world.positions()[static_cast<std::size_t>(obs.j)]
                                             : layout.anchors[0].position;
    EXPECT_LT((obs.z - (world.positions()[static_cast<std::size_t>(obs.i)] - other)).norm(), 0.6);
  }
  world.Move({{20.0, 0.0}, {0.0, 0.0}, {0.0, 0.0}});
  names.clear();
  world.Observe(&names);
  EXPECT_EQ(names, (std::vector<std::string>{"r2-r3", "r3-A"}));
}

TEST(Loop, TheLeaderHeadsForItsGoalAndTheBeliefStaysConsistent) {
  int plans = 0;
  clamp_lf::ClampLoop loop(clamp_lf::Layout{}, [&plans](const clamp::Team& team) {
    ++plans;
    EXPECT_EQ(team.robots.size(), 3u);
    EXPECT_EQ(team.covariance.size(), 36u);
    EXPECT_EQ(team.anchors.at(0).id, "A");
    EXPECT_GT(team.robots[0].control.x, 0.0);  // the leader's own move towards (10, 10)
    clamp::Plan plan;
    plan.commands = {{"r2", {0.0, 1.0}}, {"r3", {1.0, 0.0}}};
    return plan;
  });
  EXPECT_EQ(loop.LeaderTrace(), 0.0);  // the belief starts exact
  clamp_lf::StepRecord record;
  for (int k = 0; k < 8; ++k) record = loop.Step();
  EXPECT_EQ(plans, 8);
  EXPECT_EQ(record.step, 8);
  EXPECT_GT(record.leader_trace, 0.0);
  EXPECT_LT(record.leader_trace, 8 * 0.08);  // measured links keep it below pure dead reckoning
  const Eigen::Vector2d leader = loop.world().positions()[0];
  EXPECT_NEAR((leader - Eigen::Vector2d(0.0, 3.0)).norm(), 8.0, 1.5);
  EXPECT_EQ(clamp_lf::CommandLabel({0.0, -1.0}), "South");
  EXPECT_EQ(clamp_lf::CommandLabel({0.5, 0.25}), "(0.50,0.25)");
  EXPECT_NE(clamp_lf::FormatStep(record).find("r2:North r3:East"), std::string::npos)
      << clamp_lf::FormatStep(record);
}

TEST(Loop, LeaderControlIsCappedAtItsSpeedAndStopsAtTheGoal) {
  const Eigen::Vector2d goal(10.0, 10.0);
  EXPECT_NEAR(clamp_lf::LeaderControl({0.0, 3.0}, goal, 1.0).norm(), 1.0, 1e-12);
  EXPECT_EQ(clamp_lf::LeaderControl({9.5, 10.0}, goal, 1.0), Eigen::Vector2d(0.5, 0.0));
}

}  // namespace
