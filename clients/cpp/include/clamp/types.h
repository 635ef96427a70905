// Value types of the clamp-planner C++ client: plain structs mirroring
// proto/clamp/v1/planner.proto, without protobuf. Units are metres and square metres.
//
// Enumerations carry the proto's numbers, so any value converts to the wire as it is (a
// number the proto does not define reaches the server, which answers INVALID_ARGUMENT).
#pragma once

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace clamp {

// A 2-D vector (m).
struct Vec2 {
  double x = 0.0;
  double y = 0.0;
};

// A symmetric 2x2 matrix (m^2): [[xx, xy], [xy, yy]].
struct Cov2 {
  double xx = 0.0;
  double xy = 0.0;
  double yy = 0.0;

  // variance * I.
  static Cov2 Isotropic(double variance) { return Cov2{variance, 0.0, variance}; }
};

// A general 2x2 matrix (m^2): [[xx, xy], [yx, yy]].
struct Mat2 {
  double xx = 0.0;
  double xy = 0.0;
  double yx = 0.0;
  double yy = 0.0;
};

// How link probabilities are computed (PredictionMethod).
enum class Method : int {
  kUnspecified = 0,  // the server's default: kExact
  kExact = 1,        // exact P(|d| <= range) to 1e-10
  kPaper = 2,        // the paper's Algorithm 1
  kSeries = 3,       // the raw truncated series, eq. (10), clamped to [0, 1]
  kMonteCarlo = 4,   // seeded Monte Carlo
  kMeanDistance = 5, // 1 if the predicted mean distance is within range, else 0
};

// Which regulation of Algorithm 1 decided a kPaper prediction (Regulation).
enum class Regulation : int {
  kUnspecified = 0,  // not a kPaper prediction
  kNone = 1,
  kThreeDeltaLow = 2,
  kThreeDeltaHigh = 3,
  kSaltation = 4,
  kSingularCovariance = 5,
};

enum class Role : int { kUnspecified = 0, kLeader = 1, kFollower = 2 };
enum class MeasurementModel : int { kUnspecified = 0, kRelativePosition = 1, kRange = 2 };
enum class Policy : int { kUnspecified = 0, kExpectedCost = 1, kMeanDistance = 2 };
enum class TieBreak : int { kUnspecified = 0, kFirst = 1, kRandom = 2 };

// grpc.health.v1 serving status.
enum class ServingStatus : int { kUnknown = 0, kServing = 1, kNotServing = 2, kServiceUnknown = 3 };

// Names as the demo's command line spells them ("exact", "monte-carlo", "expected-cost",
// "three-delta-low", "SERVING", ...), and back (std::nullopt for an unknown name).
std::string_view Name(Method method);
std::string_view Name(Regulation regulation);
std::string_view Name(Policy policy);
std::string_view Name(MeasurementModel model);
std::string_view Name(ServingStatus status);
std::optional<Method> ParseMethod(std::string_view name);
std::optional<Policy> ParsePolicy(std::string_view name);

// ---- PredictConnectivity ---------------------------------------------------------------

// One node's belief before the move and the move itself. Zero covariance and motion noise: an
// anchor; zero control: no move.
struct NodeState {
  Vec2 mean;          // position mean before the move (m)
  Cov2 covariance;    // position covariance before the move (m^2)
  Vec2 control;       // planned displacement (m)
  Cov2 motion_noise;  // motion-noise covariance Q of the move (m^2)
};

// One pair of nodes to predict.
struct LinkQuery {
  NodeState a;
  NodeState b;
  double range = 0.0;                 // rho (m), > 0
  std::optional<Mat2> cross_covariance;  // Cov(a, b) before the move; none: independent
};

// The method and its parameters, for a whole batch.
struct PredictOptions {
  Method method = Method::kExact;
  std::uint32_t series_degree = 0;        // kPaper, kSeries; 0 means 150
  std::uint32_t monte_carlo_samples = 0;  // kMonteCarlo; 0 means 1000
  std::uint64_t seed = 0;                 // kMonteCarlo: link i uses a stream of (seed, i)
};

// The prediction for one link.
struct LinkPrediction {
  double probability = 0.0;    // P(connected) in [0, 1]
  double mean_distance = 0.0;  // distance between the predicted means (m)
  Regulation regulation = Regulation::kUnspecified;  // kPaper only
  std::optional<double> raw_series;  // kPaper and kSeries: the series value before clamping
};

// A batch of links as columns (LinkColumns): entry i of every column belongs to link i.
// `range` and the four mean columns hold one entry per link; every other column one entry per
// link or none (an empty column means zero for every link); the four cross-covariance
// columns are all empty (independent nodes) or all full. The server checks the lengths.
struct LinkColumns {
  std::vector<double> range;
  std::vector<double> a_mean_x, a_mean_y;
  std::vector<double> a_covariance_xx, a_covariance_xy, a_covariance_yy;
  std::vector<double> a_control_x, a_control_y;
  std::vector<double> a_motion_noise_xx, a_motion_noise_xy, a_motion_noise_yy;
  std::vector<double> b_mean_x, b_mean_y;
  std::vector<double> b_covariance_xx, b_covariance_xy, b_covariance_yy;
  std::vector<double> b_control_x, b_control_y;
  std::vector<double> b_motion_noise_xx, b_motion_noise_xy, b_motion_noise_yy;
  std::vector<double> cross_covariance_xx, cross_covariance_xy, cross_covariance_yx,
      cross_covariance_yy;

  // The links in columnar form: every column full, the cross-covariance columns only if
  // some link has one (zero for the others).
  static LinkColumns FromLinks(const std::vector<LinkQuery>& links);
  // Appends one link to every column, cross-covariance columns included when `with_cross`.
  void Append(const LinkQuery& link, bool with_cross);
  std::size_t size() const { return range.size(); }
};

// Predictions as columns (the answer to LinkColumns), in link order. `regulation` is empty
// unless the method was kPaper; the columnar answer carries no raw series values.
struct PredictionColumns {
  std::vector<double> probability;
  std::vector<double> mean_distance;
  std::vector<Regulation> regulation;
  std::size_t size() const { return probability.size(); }
};

// ---- PlanFollowers ---------------------------------------------------------------------

struct Robot {
  std::string id;  // unique among robots and anchors
  Role role = Role::kFollower;
  Vec2 mean;          // position mean (m)
  Cov2 motion_noise;  // Q (m^2)
  Vec2 control;       // a leader's own planned move (m); ignored for followers
};

// A node with a known position.
struct Anchor {
  std::string id;
  Vec2 position;
};

// A team's joint belief and the planner's options (PlanFollowersRequest). Fields left at
// their defaults take the server's documented defaults (docs/service.md).
struct Team {
  std::vector<Robot> robots;    // at least one leader and one follower
  std::vector<Anchor> anchors;
  // Joint covariance of the robot positions, 2n x 2n row-major in `robots` order
  // (x0, y0, x1, y1, ...); symmetric positive semi-definite.
  std::vector<double> covariance;
  double range = 0.0;  // rho (m), > 0
  MeasurementModel measurement_model = MeasurementModel::kRelativePosition;
  std::optional<Cov2> relative_position_noise;  // none: 0.01 I
  double range_noise_variance = 0.0;            // kRange; 0 means 0.01
  std::vector<Vec2> follower_actions;           // empty: North, South, East, West, Stay (1 m)
  Method prediction_method = Method::kExact;
  Policy policy = Policy::kExpectedCost;
  std::uint32_t series_degree = 0;        // 0 means 150
  std::uint32_t monte_carlo_samples = 0;  // 0 means 1000
  std::uint64_t seed = 0;                 // kMonteCarlo and TieBreak::kRandom
  std::optional<double> epsilon;          // none: 1e-9
  std::optional<double> delta;            // none: 1e-4
  // The chosen action's interval is final once its width is at most this fraction of its
  // lower bound, in [0, 1). None: the server's 0.01; 0 refines to delta alone.
  std::optional<double> interval_tolerance;
  std::uint64_t state_budget = 0;         // 0 means 4096
  std::uint64_t action_budget = 0;        // 0 means 625
  bool assume_independent = false;        // ignore the joint covariance's cross terms
  TieBreak tie_break = TieBreak::kFirst;
  // A soft planning-time budget (docs/service.md, "Planning-time budget"): once spent, the
  // server answers with the best joint action found so far and Plan::budget_exhausted.
  // None: no budget. At most the server's --max-planning-time, not negative.
  std::optional<std::chrono::nanoseconds> planning_time;
};

// The planned move of one follower.
struct FollowerCommand {
  std::string robot_id;
  Vec2 control;  // m
};

// A link's predicted probability under the chosen joint action.
struct PlannedLink {
  std::string node_a;
  std::string node_b;
  double probability = 0.0;
  double mean_distance = 0.0;
};

// The followers' next move and how the planner got there (PlanFollowersResponse).
struct Plan {
  std::vector<FollowerCommand> commands;  // one per follower, in request order
  double expected_cost = 0.0;             // expected trace of the leaders' posterior (m^2)
  double expected_cost_lower = 0.0;       // a rigorous interval around the exact cost
  double expected_cost_upper = 0.0;
  bool cost_exact = false;          // every link state accounted for exactly
  bool actions_exhaustive = false;  // every joint action evaluated (else: searched)
  std::uint64_t states_evaluated = 0;
  std::uint64_t actions_evaluated = 0;
  std::vector<PlannedLink> links;   // every possible link under the chosen action
  std::uint32_t tied_actions = 0;   // joint actions whose cost tied with the chosen one
  bool budget_exhausted = false;    // the planning_time budget ran out (search or refinement cut)

  // The command for `robot_id`, or nullptr.
  const FollowerCommand* Find(std::string_view robot_id) const;
};

}  // namespace clamp
