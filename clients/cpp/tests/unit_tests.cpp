// Without a server: the retry loop (with fakes, as the Python client's test_retry.py), the
// client's options, UNAVAILABLE from a closed port, and the value <-> message conversion.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <vector>

#include "clamp/planner_client.h"
#include "convert.h"
#include "retry.h"

namespace {

using clamp::StatusCode;
using clamp::detail::AttemptResult;
using clamp::detail::Clock;
using std::chrono::milliseconds;

struct FakeTime {
  Clock::time_point now = Clock::time_point() + std::chrono::hours(1);
  std::vector<milliseconds> sleeps;
  double jitter = 1.0;  // 0.5 + 0.5 * jitter of the nominal wait: the full wait

  clamp::detail::RetryHooks Hooks() {
    clamp::detail::RetryHooks hooks;
    hooks.now = [this] { return now; };
    hooks.sleep = [this](milliseconds wait) {
      sleeps.push_back(wait);
      now += wait;
    };
    hooks.jitter = [this] { return jitter; };
    return hooks;
  }
};

const clamp::detail::RetryPolicy kPolicy{4, milliseconds(100), milliseconds(2000)};

TEST(Retry, UnavailableIsRetriedWithDoublingBackoffThenSucceeds) {
  FakeTime time;
  time.jitter = 0.0;  // the shortest wait: half the nominal one
  int calls = 0;
  const int attempts = clamp::detail::RetryUnavailable(
      "X", kPolicy, time.now + std::chrono::seconds(10), time.Hooks(), [&](Clock::time_point) {
        return ++calls < 3 ? AttemptResult{StatusCode::kUnavailable, "down"} : AttemptResult{};
      });
  EXPECT_EQ(attempts, 3);
  EXPECT_EQ(calls, 3);
  EXPECT_EQ(time.sleeps, (std::vector<milliseconds>{milliseconds(50), milliseconds(100)}));
}

TEST(Retry, GivesUpAfterMaxAttemptsWithTheLastFailure) {
  FakeTime time;
  std::vector<milliseconds> reported;
  auto hooks = time.Hooks();
  hooks.on_retry = [&](const clamp::Error& failure, milliseconds wait) {
    EXPECT_EQ(failure.code(), StatusCode::kUnavailable);
    reported.push_back(wait);
  };
  try {
    clamp::detail::RetryUnavailable(
        "PlanFollowers", {3, milliseconds(100), milliseconds(2000)},
        time.now + std::chrono::seconds(10), hooks,
        [](Clock::time_point) { return AttemptResult{StatusCode::kUnavailable, "connection refused"}; });
    FAIL() << "no error";
  } catch (const clamp::Error& error) {
    EXPECT_EQ(error.code(), StatusCode::kUnavailable);
    EXPECT_EQ(error.attempts(), 3);
    EXPECT_EQ(error.method(), "PlanFollowers");
    EXPECT_EQ(std::string(error.what()), "PlanFollowers: UNAVAILABLE: connection refused");
  }
  EXPECT_EQ(time.sleeps, (std::vector<milliseconds>{milliseconds(100), milliseconds(200)}));
  EXPECT_EQ(reported, time.sleeps);
}

TEST(Retry, OtherCodesAreNotRetried) {
  for (StatusCode code : {StatusCode::kInvalidArgument, StatusCode::kDeadlineExceeded,
                          StatusCode::kResourceExhausted, StatusCode::kCancelled,
                          StatusCode::kInternal}) {
    FakeTime time;
    int calls = 0;
    try {
      clamp::detail::RetryUnavailable("X", kPolicy, time.now + std::chrono::seconds(10),
                                      time.Hooks(), [&](Clock::time_point) {
                                        ++calls;
                                        return AttemptResult{code, "no"};
                                      });
      FAIL();
    } catch (const clamp::Error& error) {
      EXPECT_EQ(error.code(), code);
      EXPECT_EQ(error.attempts(), 1);
    }
    EXPECT_EQ(calls, 1);
    EXPECT_TRUE(time.sleeps.empty());
  }
}

TEST(Retry, NoRetryWaitsPastTheDeadline) {
  FakeTime time;
  const Clock::time_point deadline = time.now + milliseconds(250);
  std::vector<Clock::time_point> deadlines;
  try {
    clamp::detail::RetryUnavailable("X", kPolicy, deadline, time.Hooks(), [&](Clock::time_point d) {
      deadlines.push_back(d);
      return AttemptResult{StatusCode::kUnavailable, "down"};
    });
    FAIL();
  } catch (const clamp::Error& error) {
    // 100 ms, then 200 ms would end at 300 ms > 250 ms: two attempts, one wait.
    EXPECT_EQ(error.attempts(), 2);
  }
  EXPECT_EQ(time.sleeps, (std::vector<milliseconds>{milliseconds(100)}));
  // Every attempt gets the call's one deadline, not a fresh timeout.
  EXPECT_EQ(deadlines, (std::vector<Clock::time_point>{deadline, deadline}));
}

TEST(Retry, TheBackoffIsCapped) {
  EXPECT_EQ(clamp::detail::NominalBackoff(kPolicy, 1), milliseconds(100));
  EXPECT_EQ(clamp::detail::NominalBackoff(kPolicy, 5), milliseconds(1600));
  EXPECT_EQ(clamp::detail::NominalBackoff(kPolicy, 6), milliseconds(2000));
  EXPECT_EQ(clamp::detail::NominalBackoff(kPolicy, 60), milliseconds(2000));
}

TEST(Client, RefusesBadOptions) {
  EXPECT_THROW(clamp::PlannerClient("127.0.0.1:1", milliseconds(0)), std::invalid_argument);
  clamp::ClientOptions options;
  options.max_attempts = 0;
  EXPECT_THROW(clamp::PlannerClient("127.0.0.1:1", options), std::invalid_argument);
  options.max_attempts = 1;
  options.max_backoff = milliseconds(10);
  EXPECT_THROW(clamp::PlannerClient("127.0.0.1:1", options), std::invalid_argument);
  clamp::PlannerClient client("127.0.0.1:1", milliseconds(100));
  EXPECT_THROW(client.Health("", milliseconds(-5)), std::invalid_argument);
}

TEST(Client, AClosedPortIsUnavailableAfterMaxAttempts) {
  clamp::ClientOptions options;
  options.timeout = std::chrono::seconds(10);
  options.max_attempts = 3;
  options.initial_backoff = milliseconds(20);
  std::vector<milliseconds> waits;
  options.on_retry = [&](const clamp::Error&, milliseconds wait) { waits.push_back(wait); };
  clamp::PlannerClient client("127.0.0.1:1", options);  // nothing listens on port 1
  try {
    client.PlanFollowers(clamp::Team{});
    FAIL() << "no server, yet an answer";
  } catch (const clamp::Error& error) {
    EXPECT_EQ(error.code(), StatusCode::kUnavailable) << error.what();
    EXPECT_EQ(error.attempts(), 3);
  }
  ASSERT_EQ(waits.size(), 2u);
  EXPECT_GE(waits[0], milliseconds(10));
  EXPECT_LE(waits[0], milliseconds(20));
  EXPECT_GE(waits[1], milliseconds(20));
  EXPECT_LE(waits[1], milliseconds(40));
}

TEST(Client, IsMovable) {
  clamp::PlannerClient a("127.0.0.1:1", milliseconds(1234));
  clamp::PlannerClient b = std::move(a);
  EXPECT_EQ(b.options().timeout, milliseconds(1234));
}

// --- conversion ------------------------------------------------------------------------------

clamp::LinkQuery SomeLink() {
  clamp::LinkQuery link;
  link.a = {{1.0, 2.0}, {0.1, 0.02, 0.3}, {0.5, -0.5}, clamp::Cov2::Isotropic(0.04)};
  link.b = {{4.0, 6.0}, {}, {}, {}};
  link.range = 5.0;
  return link;
}

TEST(Convert, NestedLinksCarryEveryField) {
  clamp::LinkQuery with_cross = SomeLink();
  with_cross.cross_covariance = clamp::Mat2{0.01, 0.02, 0.03, 0.04};
  const auto request = clamp::detail::ToProto({SomeLink(), with_cross},
                                              {clamp::Method::kMonteCarlo, 7, 500, 42});
  ASSERT_EQ(request.links_size(), 2);
  EXPECT_FALSE(request.has_link_columns());
  EXPECT_EQ(request.method(), clamp::v1::PREDICTION_METHOD_MONTE_CARLO);
  EXPECT_EQ(request.series_degree(), 7u);
  EXPECT_EQ(request.monte_carlo_samples(), 500u);
  EXPECT_EQ(request.seed(), 42u);
  const auto& q = request.links(0);
  EXPECT_EQ(q.a().mean().y(), 2.0);
  EXPECT_EQ(q.a().covariance().xy(), 0.02);
  EXPECT_EQ(q.a().control().x(), 0.5);
  EXPECT_EQ(q.a().motion_noise().yy(), 0.04);
  EXPECT_EQ(q.b().mean().x(), 4.0);
  EXPECT_EQ(q.range(), 5.0);
  EXPECT_FALSE(q.has_cross_covariance());
  ASSERT_TRUE(request.links(1).has_cross_covariance());
  EXPECT_EQ(request.links(1).cross_covariance().yx(), 0.03);
}

TEST(Convert, ColumnsFromLinksFillEveryColumnAndCrossOnlyWhenNeeded) {
  const clamp::LinkColumns plain = clamp::LinkColumns::FromLinks({SomeLink(), SomeLink()});
  EXPECT_EQ(plain.size(), 2u);
  EXPECT_EQ(plain.a_covariance_xy, (std::vector<double>{0.02, 0.02}));
  EXPECT_EQ(plain.b_motion_noise_xx, (std::vector<double>{0.0, 0.0}));
  EXPECT_TRUE(plain.cross_covariance_xx.empty());
  clamp::LinkQuery with_cross = SomeLink();
  with_cross.cross_covariance = clamp::Mat2{0.01, 0.02, 0.03, 0.04};
  const clamp::LinkColumns mixed = clamp::LinkColumns::FromLinks({SomeLink(), with_cross});
  EXPECT_EQ(mixed.cross_covariance_yx, (std::vector<double>{0.0, 0.03}));
  const auto request = clamp::detail::ToProto(mixed, {});
  ASSERT_TRUE(request.has_link_columns());
  EXPECT_EQ(request.links_size(), 0);
  EXPECT_EQ(request.link_columns().cross_covariance_yy_size(), 2);
  EXPECT_EQ(request.link_columns().a_mean_y(1), 2.0);
  // An empty batch still says "columns".
  EXPECT_TRUE(clamp::detail::ToProto(clamp::LinkColumns{}, {}).has_link_columns());
}

TEST(Convert, TeamOptionalsAndEnumNumbersReachTheWireAsTheyAre) {
  clamp::Team team;
  team.robots = {{"r1", clamp::Role::kLeader, {0, 3}, clamp::Cov2::Isotropic(0.04), {0.6, 0.8}},
                 {"r2", static_cast<clamp::Role>(9), {3, 5}, {}, {}}};
  team.covariance = std::vector<double>(16, 0.0);
  auto request = clamp::detail::ToProto(team);
  EXPECT_EQ(request.robots(0).role(), clamp::v1::ROLE_LEADER);
  EXPECT_EQ(static_cast<int>(request.robots(1).role()), 9);
  EXPECT_FALSE(request.has_epsilon());
  EXPECT_FALSE(request.has_delta());
  EXPECT_FALSE(request.has_interval_tolerance());
  EXPECT_FALSE(request.has_relative_position_noise());
  EXPECT_EQ(request.covariance_size(), 16);
  EXPECT_EQ(request.measurement_model(), clamp::v1::MEASUREMENT_MODEL_RELATIVE_POSITION);
  EXPECT_EQ(request.tie_break(), clamp::v1::TIE_BREAK_FIRST);
  team.epsilon = 0.0;  // a value of 0 is sent, not dropped
  team.delta = 1e-3;
  team.interval_tolerance = 0.0;  // 0 is "refine to delta", not "absent"
  team.relative_position_noise = clamp::Cov2{0.02, 0.0, 0.03};
  team.follower_actions = {{0.5, 0.5}};
  request = clamp::detail::ToProto(team);
  ASSERT_TRUE(request.has_epsilon());
  EXPECT_EQ(request.epsilon(), 0.0);
  EXPECT_EQ(request.delta(), 1e-3);
  ASSERT_TRUE(request.has_interval_tolerance());
  EXPECT_EQ(request.interval_tolerance(), 0.0);
  EXPECT_EQ(request.relative_position_noise().yy(), 0.03);
  EXPECT_EQ(request.follower_actions(0).x(), 0.5);
}

TEST(Convert, AnswersBecomeValues) {
  clamp::v1::PredictConnectivityResponse response;
  auto* link = response.add_links();
  link->set_probability(0.25);
  link->set_mean_distance(3.0);
  link->set_regulation(clamp::v1::REGULATION_SALTATION);
  link->set_raw_series(-0.1);
  response.add_links()->set_probability(1.0);
  const auto links = clamp::detail::LinksFromProto(response);
  ASSERT_EQ(links.size(), 2u);
  EXPECT_EQ(links[0].regulation, clamp::Regulation::kSaltation);
  EXPECT_EQ(links[0].raw_series, -0.1);
  EXPECT_FALSE(links[1].raw_series.has_value());

  clamp::v1::PlanFollowersResponse plan;
  auto* command = plan.add_commands();
  command->set_robot_id("r2");
  command->mutable_control()->set_y(1.0);
  plan.set_expected_cost(0.5);
  plan.set_expected_cost_lower(0.4);
  plan.set_expected_cost_upper(0.6);
  plan.set_states_evaluated(64);
  plan.set_tied_actions(2);
  auto* planned = plan.add_links();
  planned->set_node_a("r1");
  planned->set_node_b("A");
  planned->set_probability(0.9);
  const clamp::Plan value = clamp::detail::FromProto(plan);
  ASSERT_NE(value.Find("r2"), nullptr);
  EXPECT_EQ(value.Find("r2")->control.y, 1.0);
  EXPECT_EQ(value.Find("r3"), nullptr);
  EXPECT_EQ(value.expected_cost_lower, 0.4);
  EXPECT_EQ(value.states_evaluated, 64u);
  EXPECT_EQ(value.tied_actions, 2u);
  EXPECT_EQ(value.links.at(0).node_b, "A");
}

TEST(Names, RoundTripAndCanonicalCodes) {
  for (clamp::Method m : {clamp::Method::kExact, clamp::Method::kPaper, clamp::Method::kSeries,
                          clamp::Method::kMonteCarlo, clamp::Method::kMeanDistance}) {
    EXPECT_EQ(clamp::ParseMethod(clamp::Name(m)), m);
  }
  EXPECT_EQ(clamp::ParsePolicy("mean-distance"), clamp::Policy::kMeanDistance);
  EXPECT_FALSE(clamp::ParseMethod("unspecified").has_value());
  EXPECT_FALSE(clamp::ParsePolicy("best").has_value());
  EXPECT_EQ(clamp::Name(clamp::ServingStatus::kServing), "SERVING");
  EXPECT_EQ(clamp::Name(clamp::Regulation::kThreeDeltaLow), "three-delta-low");
  EXPECT_EQ(clamp::StatusCodeName(StatusCode::kResourceExhausted), "RESOURCE_EXHAUSTED");
  EXPECT_EQ(clamp::StatusCodeName(StatusCode::kUnauthenticated), "UNAUTHENTICATED");
  EXPECT_EQ(clamp::StatusCodeName(static_cast<StatusCode>(99)), "CODE_99");
}

}  // namespace
