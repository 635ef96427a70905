// Both RPCs against the real server give the Rust domain's numbers on the fixtures, bit for
// bit, and every bad request its code and message. Each fixture request is turned into the
// client's value types and sent through clamp::PlannerClient, so the library's conversion is
// checked both ways: its request must equal the fixture's, its answer the Rust answer.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <string>

#include "clamp/planner_client.h"
#include "convert.h"
#include "fixtures.h"
#include "test_server.h"

namespace clamp_test {
namespace {

namespace pb = clamp::v1;

// Equal, or both NaN (a series value can be NaN for a singular covariance).
::testing::AssertionResult Same(const char* got_expr, const char* want_expr, double got,
                                double want) {
  if (got == want || (std::isnan(got) && std::isnan(want))) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << got_expr << " = " << got << ", the Rust side's "
                                       << want_expr << " = " << want;
}

std::string CaseName(const ::testing::TestParamInfo<Case>& info) { return info.param.name; }

void ExpectRequestIs(const google::protobuf::Message& ours, const google::protobuf::Message& want) {
  std::string difference;
  EXPECT_TRUE(Equivalent(ours, want, &difference)) << "the client's request differs from the "
                                                      "fixture's:\n" << difference;
}

class Predict : public ::testing::TestWithParam<Case> {};

TEST_P(Predict, AnswersWithTheRustNumbers) {
  pb::PredictConnectivityRequest request;
  pb::PredictConnectivityResponse want;
  LoadMessage(GetParam().name + ".request.binpb", &request);
  LoadMessage(GetParam().name + ".response.binpb", &want);
  const clamp::PredictOptions options = OptionsFromRequest(request);
  if (request.has_link_columns()) {
    const clamp::LinkColumns columns = ColumnsFromRequest(request.link_columns());
    ExpectRequestIs(clamp::detail::ToProto(columns, options), request);
    const clamp::PredictionColumns got = SharedClient().PredictConnectivity(columns, options);
    const pb::PredictionColumns& w = want.prediction_columns();
    ASSERT_EQ(got.size(), static_cast<std::size_t>(w.probability_size()));
    ASSERT_EQ(got.mean_distance.size(), static_cast<std::size_t>(w.mean_distance_size()));
    ASSERT_EQ(got.regulation.size(), static_cast<std::size_t>(w.regulation_size()));
    for (std::size_t i = 0; i < got.size(); ++i) {
      const int k = static_cast<int>(i);
      EXPECT_PRED_FORMAT2(Same, got.probability[i], w.probability(k)) << "link " << i;
      EXPECT_PRED_FORMAT2(Same, got.mean_distance[i], w.mean_distance(k)) << "link " << i;
    }
    for (std::size_t i = 0; i < got.regulation.size(); ++i) {
      EXPECT_EQ(static_cast<int>(got.regulation[i]), w.regulation(static_cast<int>(i)));
    }
  } else {
    const std::vector<clamp::LinkQuery> links = LinksFromRequest(request);
    ExpectRequestIs(clamp::detail::ToProto(links, options), request);
    const std::vector<clamp::LinkPrediction> got = SharedClient().PredictConnectivity(links, options);
    ASSERT_EQ(got.size(), static_cast<std::size_t>(want.links_size()));
    for (std::size_t i = 0; i < got.size(); ++i) {
      const pb::LinkPrediction& w = want.links(static_cast<int>(i));
      EXPECT_PRED_FORMAT2(Same, got[i].probability, w.probability()) << "link " << i;
      EXPECT_PRED_FORMAT2(Same, got[i].mean_distance, w.mean_distance()) << "link " << i;
      EXPECT_EQ(static_cast<int>(got[i].regulation), static_cast<int>(w.regulation()));
      ASSERT_EQ(got[i].raw_series.has_value(), w.has_raw_series()) << "link " << i;
      if (w.has_raw_series()) {
        EXPECT_PRED_FORMAT2(Same, *got[i].raw_series, w.raw_series()) << "link " << i;
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Rust, Predict, ::testing::ValuesIn(CasesOf("predict")), CaseName);

class Plan : public ::testing::TestWithParam<Case> {};

TEST_P(Plan, AnswersWithTheRustPlan) {
  pb::PlanFollowersRequest request;
  pb::PlanFollowersResponse want;
  LoadMessage(GetParam().name + ".request.binpb", &request);
  LoadMessage(GetParam().name + ".response.binpb", &want);
  const clamp::Team team = TeamFromRequest(request);
  ExpectRequestIs(clamp::detail::ToProto(team), request);
  const clamp::Plan got = SharedClient().PlanFollowers(team);
  ASSERT_EQ(got.commands.size(), static_cast<std::size_t>(want.commands_size()));
  for (std::size_t i = 0; i < got.commands.size(); ++i) {
    const pb::FollowerCommand& w = want.commands(static_cast<int>(i));
    EXPECT_EQ(got.commands[i].robot_id, w.robot_id());
    EXPECT_PRED_FORMAT2(Same, got.commands[i].control.x, w.control().x());
    EXPECT_PRED_FORMAT2(Same, got.commands[i].control.y, w.control().y());
  }
  EXPECT_PRED_FORMAT2(Same, got.expected_cost, want.expected_cost());
  EXPECT_PRED_FORMAT2(Same, got.expected_cost_lower, want.expected_cost_lower());
  EXPECT_PRED_FORMAT2(Same, got.expected_cost_upper, want.expected_cost_upper());
  EXPECT_EQ(got.cost_exact, want.cost_exact());
  EXPECT_EQ(got.actions_exhaustive, want.actions_exhaustive());
  EXPECT_EQ(got.states_evaluated, want.states_evaluated());
  EXPECT_EQ(got.actions_evaluated, want.actions_evaluated());
  EXPECT_EQ(got.tied_actions, want.tied_actions());
  ASSERT_EQ(got.links.size(), static_cast<std::size_t>(want.links_size()));
  for (std::size_t i = 0; i < got.links.size(); ++i) {
    const pb::PlannedLink& w = want.links(static_cast<int>(i));
    EXPECT_EQ(got.links[i].node_a, w.node_a());
    EXPECT_EQ(got.links[i].node_b, w.node_b());
    EXPECT_PRED_FORMAT2(Same, got.links[i].probability, w.probability());
    EXPECT_PRED_FORMAT2(Same, got.links[i].mean_distance, w.mean_distance());
  }
}

INSTANTIATE_TEST_SUITE_P(Rust, Plan, ::testing::ValuesIn(CasesOf("plan")), CaseName);

void ExpectRefusal(const std::string& name, const std::function<void()>& call) {
  std::string code, message;
  LoadStatus(name, &code, &message);
  try {
    call();
    ADD_FAILURE() << name << ": the call succeeded; expected " << code << ": " << message;
  } catch (const clamp::Error& error) {
    EXPECT_EQ(clamp::StatusCodeName(error.code()), code) << error.what();
    EXPECT_EQ(error.message(), message);
    EXPECT_EQ(error.attempts(), 1) << "only UNAVAILABLE is retried";
  }
}

class PredictError : public ::testing::TestWithParam<Case> {};

TEST_P(PredictError, IsRefusedWithTheServersCodeAndMessage) {
  pb::PredictConnectivityRequest request;
  LoadMessage(GetParam().name + ".request.binpb", &request);
  const clamp::PredictOptions options = OptionsFromRequest(request);
  if (request.has_link_columns()) {
    const clamp::LinkColumns columns = ColumnsFromRequest(request.link_columns());
    ExpectRequestIs(clamp::detail::ToProto(columns, options), request);
    ExpectRefusal(GetParam().name, [&] { SharedClient().PredictConnectivity(columns, options); });
  } else {
    const std::vector<clamp::LinkQuery> links = LinksFromRequest(request);
    ExpectRequestIs(clamp::detail::ToProto(links, options), request);
    ExpectRefusal(GetParam().name, [&] { SharedClient().PredictConnectivity(links, options); });
  }
}

INSTANTIATE_TEST_SUITE_P(Rust, PredictError, ::testing::ValuesIn(CasesOf("predict_error")),
                         CaseName);

class PlanError : public ::testing::TestWithParam<Case> {};

TEST_P(PlanError, IsRefusedWithTheServersCodeAndMessage) {
  pb::PlanFollowersRequest request;
  LoadMessage(GetParam().name + ".request.binpb", &request);
  const clamp::Team team = TeamFromRequest(request);
  ExpectRequestIs(clamp::detail::ToProto(team), request);
  ExpectRefusal(GetParam().name, [&] { SharedClient().PlanFollowers(team); });
}

INSTANTIATE_TEST_SUITE_P(Rust, PlanError, ::testing::ValuesIn(CasesOf("plan_error")), CaseName);

// Without this a missing fixture directory would only show as fewer tests.
TEST(Fixtures, ManifestListsEveryKindAndTheServerLimit) {
  const Manifest* manifest = LoadManifest();
  ASSERT_NE(manifest, nullptr) << "no " << FixturesDir() << "/manifest.txt: run `cargo run -p "
                                  "clamp-server --example write_client_fixtures -- DIR` first "
                                  "(scripts/test does)";
  EXPECT_GT(manifest->max_links, 0);
  for (const char* kind : {"predict", "predict_error", "plan", "plan_error"}) {
    EXPECT_FALSE(CasesOf(kind).empty()) << "no " << kind << " cases";
  }
  for (const Case& c : manifest->cases) {
    EXPECT_TRUE(c.kind == "predict" || c.kind == "predict_error" || c.kind == "plan" ||
                c.kind == "plan_error")
        << "unknown kind " << c.kind << " (a case the tests do not run)";
  }
}

}  // namespace
}  // namespace clamp_test
