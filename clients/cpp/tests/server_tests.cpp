// The client against the real `clamp-planner serve`: health, the columnar form, each class of
// bad input built through the API, deadlines, retries while the server comes up, concurrent
// use, the CLAMP-LF loop and the demo binary.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "clamp/planner_client.h"
#include "clamp_lf.h"
#include "fixtures.h"
#include "test_server.h"

namespace clamp_test {
namespace {

using std::chrono::milliseconds;

clamp::Error ErrorOf(const std::function<void()>& call) {
  try {
    call();
  } catch (const clamp::Error& error) {
    return error;
  }
  ADD_FAILURE() << "the call succeeded";
  return clamp::Error("none", clamp::StatusCode::kOk, "");
}

// The paper's Table I team as a planning request (as clamp_load::workload::paper_team).
clamp::Team TableOneTeam() {
  clamp::Team team;
  const clamp::Cov2 q = clamp::Cov2::Isotropic(0.04);
  const double norm = std::hypot(10.0, 7.0);
  team.robots = {
      {"r1", clamp::Role::kLeader, {0.0, 3.0}, q, {10.0 / norm, 7.0 / norm}},
      {"r2", clamp::Role::kFollower, {3.0, 5.0}, q, {}},
      {"r3", clamp::Role::kFollower, {4.0, 2.0}, q, {}},
  };
  team.anchors = {{"A", {0.0, 0.0}}};
  team.covariance.assign(36, 0.0);
  for (int i = 0; i < 6; ++i) team.covariance[static_cast<std::size_t>(i * 7)] = 0.1;
  team.range = 5.0;
  return team;
}

std::vector<clamp::LinkQuery> RandomLinks(std::size_t count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> position(-5.0, 5.0), range(2.0, 8.0);
  std::vector<clamp::LinkQuery> links;
  for (std::size_t i = 0; i < count; ++i) {
    clamp::LinkQuery link;
    link.a = {{position(rng), position(rng)}, clamp::Cov2::Isotropic(0.2), {0.5, -0.5},
              clamp::Cov2::Isotropic(0.04)};
    link.b = {{position(rng), position(rng)}, {0.3, 0.1, 0.2}, {}, {}};
    link.cross_covariance = clamp::Mat2{0.01, 0.0, 0.0, 0.01};
    link.range = range(rng);
    links.push_back(link);
  }
  return links;
}

// --- health ---------------------------------------------------------------------------------

TEST(Health, ReportsServingForTheServerAndTheService) {
  EXPECT_EQ(SharedClient().Health(), clamp::ServingStatus::kServing);
  EXPECT_EQ(SharedClient().Health(clamp::kServiceName), clamp::ServingStatus::kServing);
}

TEST(Health, AnUnknownServiceIsNotFound) {
  const clamp::Error error = ErrorOf([] { SharedClient().Health("no.such.Service"); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kNotFound) << error.what();
  EXPECT_EQ(error.method(), "Health.Check");
}

// --- PredictConnectivity ----------------------------------------------------------------------

TEST(Predict, TheColumnarFormAnswersLikeTheNestedForm) {
  const std::vector<clamp::LinkQuery> links = RandomLinks(300, 4);
  const clamp::LinkColumns columns = clamp::LinkColumns::FromLinks(links);
  ASSERT_EQ(columns.size(), 300u);
  for (clamp::Method method : {clamp::Method::kExact, clamp::Method::kPaper,
                               clamp::Method::kMonteCarlo, clamp::Method::kMeanDistance}) {
    const clamp::PredictOptions options{method, 0, 300, 5};
    const auto nested = SharedClient().PredictConnectivity(links, options);
    const auto packed = SharedClient().PredictConnectivity(columns, options);
    ASSERT_EQ(nested.size(), packed.size());
    ASSERT_EQ(packed.regulation.size(), method == clamp::Method::kPaper ? packed.size() : 0u);
    for (std::size_t i = 0; i < nested.size(); ++i) {
      EXPECT_EQ(packed.probability[i], nested[i].probability) << clamp::Name(method) << " " << i;
      EXPECT_EQ(packed.mean_distance[i], nested[i].mean_distance);
      if (method == clamp::Method::kPaper) {
        EXPECT_EQ(packed.regulation[i], nested[i].regulation);
      }
      EXPECT_GE(nested[i].probability, 0.0);
      EXPECT_LE(nested[i].probability, 1.0);
    }
  }
}

TEST(Predict, TheSeriesMethodsReturnTheirRawValues) {
  const std::vector<clamp::LinkQuery> links = RandomLinks(5, 8);
  for (const auto& p : SharedClient().PredictConnectivity(links, {clamp::Method::kSeries})) {
    EXPECT_TRUE(p.raw_series.has_value());
    EXPECT_EQ(p.regulation, clamp::Regulation::kUnspecified);
  }
  for (const auto& p : SharedClient().PredictConnectivity(links, {clamp::Method::kExact})) {
    EXPECT_FALSE(p.raw_series.has_value());
  }
}

// --- every class of bad input, built through the API ------------------------------------------

TEST(BadInput, ANanMeanIsInvalidArgumentNamingTheField) {
  std::vector<clamp::LinkQuery> links = RandomLinks(2, 1);
  links[1].a.mean.y = std::nan("");
  const clamp::Error error = ErrorOf([&] { SharedClient().PredictConnectivity(links); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kInvalidArgument);
  EXPECT_EQ(error.message(), "links[1].a.mean.y: must be finite (got NaN)");
  EXPECT_EQ(error.attempts(), 1);
}

TEST(BadInput, ANegativeRangeIsInvalidArgument) {
  clamp::Team team = TableOneTeam();
  team.range = -1.0;
  const clamp::Error error = ErrorOf([&] { SharedClient().PlanFollowers(team); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kInvalidArgument);
  EXPECT_EQ(error.message(), "range: must be finite, > 0 and at most 1e12 (got -1)");
  EXPECT_EQ(std::string(error.what()),
            "PlanFollowers: INVALID_ARGUMENT: range: must be finite, > 0 and at most 1e12 (got -1)");
}

// --- planning-time budget --------------------------------------------------------------

TEST(PlanningTime, AZeroBudgetAnswersTheFirstActionWithBudgetExhausted) {
  clamp::Team team = TableOneTeam();
  const clamp::Plan unbounded = SharedClient().PlanFollowers(team);
  EXPECT_FALSE(unbounded.budget_exhausted);
  team.planning_time = std::chrono::nanoseconds(0);
  const clamp::Plan plan = SharedClient().PlanFollowers(team);
  EXPECT_TRUE(plan.budget_exhausted);
  EXPECT_EQ(plan.commands.size(), 2u);
  EXPECT_LE(plan.expected_cost_lower, plan.expected_cost);
  EXPECT_LE(plan.expected_cost, plan.expected_cost_upper);
  // A generous budget plans as without one.
  team.planning_time = std::chrono::seconds(5);
  const clamp::Plan generous = SharedClient().PlanFollowers(team);
  EXPECT_FALSE(generous.budget_exhausted);
  EXPECT_EQ(generous.expected_cost, unbounded.expected_cost);
}

TEST(PlanningTime, ABudgetAboveTheServersCapIsInvalidArgumentNamingTheField) {
  clamp::Team team = TableOneTeam();
  team.planning_time = std::chrono::hours(1);
  const clamp::Error error = ErrorOf([&] { SharedClient().PlanFollowers(team); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kInvalidArgument);
  EXPECT_EQ(error.message().rfind("planning_time: ", 0), 0u) << error.message();
}

TEST(BadInput, AnUnknownEnumValueIsInvalidArgument) {
  clamp::Team team = TableOneTeam();
  team.policy = static_cast<clamp::Policy>(9);
  const clamp::Error error = ErrorOf([&] { SharedClient().PlanFollowers(team); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kInvalidArgument);
  EXPECT_EQ(error.message(), "policy: unknown enum value 9");
  const clamp::Error method = ErrorOf([&] {
    SharedClient().PredictConnectivity(RandomLinks(1, 2), {static_cast<clamp::Method>(77)});
  });
  EXPECT_EQ(method.code(), clamp::StatusCode::kInvalidArgument);
  EXPECT_EQ(method.message(), "method: unknown enum value 77");
}

TEST(BadInput, MoreLinksThanMaxLinksIsResourceExhausted) {
  const Manifest* manifest = LoadManifest();
  ASSERT_NE(manifest, nullptr) << "the server's --max-links comes from the fixtures' manifest";
  const auto max = static_cast<std::size_t>(manifest->max_links);
  EXPECT_EQ(SharedClient().PredictConnectivity(RandomLinks(max, 3)).size(), max);
  const std::vector<clamp::LinkQuery> links = RandomLinks(max + 1, 3);
  const std::string limit = " exceeds the limit max_links = " + std::to_string(max);
  const clamp::Error nested = ErrorOf([&] { SharedClient().PredictConnectivity(links); });
  EXPECT_EQ(nested.code(), clamp::StatusCode::kResourceExhausted);
  EXPECT_EQ(nested.message(), "links: " + std::to_string(max + 1) + limit);
  const clamp::Error columnar = ErrorOf(
      [&] { SharedClient().PredictConnectivity(clamp::LinkColumns::FromLinks(links)); });
  EXPECT_EQ(columnar.code(), clamp::StatusCode::kResourceExhausted);
  EXPECT_EQ(columnar.message(), "link_columns.range: " + std::to_string(max + 1) + limit);
}

// --- deadlines ------------------------------------------------------------------------------

TEST(Deadline, AHeavyMonteCarloBatchWithA50msDeadlineIsDeadlineExceeded) {
  const Manifest* manifest = LoadManifest();
  const std::size_t count = manifest ? static_cast<std::size_t>(manifest->max_links) : 100;
  const std::vector<clamp::LinkQuery> links = RandomLinks(count, 6);
  const clamp::PredictOptions heavy{clamp::Method::kMonteCarlo, 0, 1000000, 1};
  const auto start = std::chrono::steady_clock::now();
  const clamp::Error error =
      ErrorOf([&] { SharedClient().PredictConnectivity(links, heavy, milliseconds(50)); });
  const auto elapsed = std::chrono::steady_clock::now() - start;
  EXPECT_EQ(error.code(), clamp::StatusCode::kDeadlineExceeded) << error.what();
  EXPECT_EQ(error.attempts(), 1);
  EXPECT_LT(elapsed, std::chrono::seconds(2)) << "the client waited far past its deadline";
  // The abandoned work does not keep the server from answering.
  EXPECT_EQ(SharedClient().Health({}, milliseconds(5000)), clamp::ServingStatus::kServing);
  EXPECT_EQ(SharedClient().PredictConnectivity(RandomLinks(3, 7)).size(), 3u);
}

TEST(Deadline, AHeavyMonteCarloPlanWithA50msDeadlineIsDeadlineExceeded) {
  clamp::Team team = TableOneTeam();
  for (int i = 0; i < 3; ++i) {
    team.robots.push_back({"f" + std::to_string(i), clamp::Role::kFollower,
                           {static_cast<double>(i), 1.0}, clamp::Cov2::Isotropic(0.04), {}});
  }
  team.covariance.assign(144, 0.0);
  for (int i = 0; i < 12; ++i) team.covariance[static_cast<std::size_t>(i * 13)] = 0.1;
  team.prediction_method = clamp::Method::kMonteCarlo;
  team.monte_carlo_samples = 200000;
  const clamp::Error error = ErrorOf([&] { SharedClient().PlanFollowers(team, milliseconds(50)); });
  EXPECT_EQ(error.code(), clamp::StatusCode::kDeadlineExceeded) << error.what();
  EXPECT_EQ(SharedClient().Health(), clamp::ServingStatus::kServing);
}

// --- retries --------------------------------------------------------------------------------

TEST(Retry, UnavailableIsRetriedUntilTheServerComesUp) {
  const int port = TestServer::FreePort();
  std::optional<TestServer> server;
  std::vector<milliseconds> waits;
  clamp::ClientOptions options;
  options.timeout = std::chrono::seconds(20);
  options.max_attempts = 8;
  options.initial_backoff = milliseconds(50);
  // Nothing listens on the port at the first attempt; the server starts at the first retry
  // (without waiting for it here: the client's retries do).
  options.on_retry = [&](const clamp::Error& failure, milliseconds wait) {
    EXPECT_EQ(failure.code(), clamp::StatusCode::kUnavailable) << failure.what();
    waits.push_back(wait);
    if (!server) server.emplace(std::vector<std::string>{}, port, /*wait=*/false);
  };
  clamp::PlannerClient client("127.0.0.1:" + std::to_string(port), options);
  EXPECT_EQ(client.Health(), clamp::ServingStatus::kServing);
  ASSERT_GE(waits.size(), 1u);
  for (std::size_t i = 0; i < waits.size(); ++i) {
    const auto nominal = milliseconds(50 << i);
    EXPECT_GE(waits[i], nominal / 2) << "retry " << i + 1;
    EXPECT_LE(waits[i], nominal) << "retry " << i + 1;
  }
  EXPECT_EQ(client.PlanFollowers(TableOneTeam()).commands.size(), 2u);
}

// --- use from several threads -----------------------------------------------------------------

TEST(Client, IsUsableFromSeveralThreadsAtOnce) {
  const clamp::Plan reference = SharedClient().PlanFollowers(TableOneTeam());
  std::vector<std::thread> threads;
  std::vector<int> mismatches(4, 0);
  for (std::size_t t = 0; t < mismatches.size(); ++t) {
    threads.emplace_back([&, t] {
      for (int k = 0; k < 25; ++k) {
        const clamp::Plan plan = SharedClient().PlanFollowers(TableOneTeam());
        if (plan.expected_cost != reference.expected_cost ||
            plan.commands[0].control.x != reference.commands[0].control.x ||
            plan.commands[1].control.y != reference.commands[1].control.y) {
          ++mismatches[t];
        }
      }
    });
  }
  for (std::thread& thread : threads) thread.join();
  for (int m : mismatches) EXPECT_EQ(m, 0);
}

// --- the CLAMP-LF loop and the demo -------------------------------------------------------------

class Loop : public ::testing::TestWithParam<clamp::Policy> {};

TEST_P(Loop, TwentyStepsAgainstTheServer) {
  clamp_lf::ClampLoop loop(
      clamp_lf::Layout{}, [](const clamp::Team& team) { return SharedClient().PlanFollowers(team); },
      1, GetParam());
  const Eigen::Vector2d goal(10.0, 10.0);
  for (int k = 1; k <= 20; ++k) {
    const clamp_lf::StepRecord record = loop.Step();
    EXPECT_EQ(record.step, k);
    ASSERT_EQ(record.plan.commands.size(), 2u);
    for (const clamp::FollowerCommand& command : record.plan.commands) {
      EXPECT_NE(clamp_lf::CommandLabel(command.control).front(), '(')
          << "not one of the five 1 m actions";
    }
    EXPECT_TRUE(std::isfinite(record.leader_trace));
    EXPECT_GT(record.leader_trace, 0.0);
    EXPECT_TRUE(std::isfinite(record.plan.expected_cost));
  }
  // The leader went ~1 m a step straight for (10, 10), 12.2 m away, and stays there.
  EXPECT_LT((loop.world().positions()[0] - goal).norm(), 2.0);
}

INSTANTIATE_TEST_SUITE_P(Policies, Loop,
                         ::testing::Values(clamp::Policy::kExpectedCost,
                                           clamp::Policy::kMeanDistance),
                         [](const ::testing::TestParamInfo<clamp::Policy>& policy) {
                           return policy.param == clamp::Policy::kExpectedCost ? "ExpectedCost"
                                                                               : "MeanDistance";
                         });

std::vector<std::string> StepLines(const std::string& output) {
  std::vector<std::string> lines;
  std::size_t start = 0;
  for (std::size_t end; (end = output.find('\n', start)) != std::string::npos; start = end + 1) {
    const std::string line = output.substr(start, end - start);
    if (line.rfind("step ", 0) == 0) lines.push_back(line);
  }
  return lines;
}

TEST(Demo, PrintsEachStepsPlanAndTheLeadersTraceAndExitsZero) {
  std::string output;
  const int status = RunCommand(std::string(CLAMP_DEMO_PATH) + " --target " +
                                    SharedServer().target() + " --steps 5 --seed 3",
                                &output);
  ASSERT_EQ(status, 0) << output;
  const std::vector<std::string> steps = StepLines(output);
  ASSERT_EQ(steps.size(), 5u) << output;
  EXPECT_NE(steps[0].find("leader trace(P)"), std::string::npos) << steps[0];
  EXPECT_NE(steps[0].find("r2:"), std::string::npos) << steps[0];
  EXPECT_NE(steps[0].find("r3:"), std::string::npos) << steps[0];
  EXPECT_NE(output.find("final leader trace(P)"), std::string::npos) << output;
}

TEST(Demo, AnUnreachableServerExitsOneWithTheError) {
  std::string output;
  // Port 1: nothing listens there (a free port could be taken by a parallel test's server).
  const int status = RunCommand(
      std::string(CLAMP_DEMO_PATH) + " --target 127.0.0.1:1 --steps 1 --timeout-ms 3000", &output);
  EXPECT_EQ(status, 1) << output;
  EXPECT_NE(output.find("PlanFollowers: UNAVAILABLE"), std::string::npos) << output;
}

TEST(Demo, BadArgumentsExitTwo) {
  std::string output;
  EXPECT_EQ(RunCommand(std::string(CLAMP_DEMO_PATH) + " --steps many", &output), 2) << output;
  EXPECT_EQ(RunCommand(std::string(CLAMP_DEMO_PATH) + " --policy best", &output), 2) << output;
}

}  // namespace
}  // namespace clamp_test
