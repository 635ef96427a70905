// clamp::PlannerClient: the C++ client of clamp.v1.PlannerService (docs/cpp-client.md).
//
//   clamp::PlannerClient client("127.0.0.1:50051", std::chrono::seconds(5));
//   clamp::Plan plan = client.PlanFollowers(team);   // throws clamp::Error on failure
//
// This header includes neither gRPC nor protobuf.
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "clamp/error.h"
#include "clamp/types.h"

namespace grpc {
class Channel;
}

namespace clamp {

// The service's name for Health() ("" is the whole server).
inline constexpr const char* kServiceName = "clamp.v1.PlannerService";

struct ClientOptions {
  // Deadline of every call that does not pass its own.
  std::chrono::milliseconds timeout{std::chrono::seconds(10)};
  // UNAVAILABLE (no server yet, connection lost) is retried: attempt k waits
  // initial_backoff * 2^(k-1), capped at max_backoff, times a jitter in [0.5, 1], and no
  // retry starts that could not begin before the call's deadline. Attempts in all, >= 1.
  int max_attempts = 4;
  std::chrono::milliseconds initial_backoff{100};
  std::chrono::milliseconds max_backoff{std::chrono::seconds(2)};
  // Largest answer accepted (gRPC's own default is 4 MiB). Not applied to a channel passed in.
  int max_receive_message_bytes = 64 * 1024 * 1024;
  // Called before each retry's wait with the failure and the wait, e.g. to log it.
  std::function<void(const Error& failure, std::chrono::milliseconds backoff)> on_retry;
};

// A connection to a clamp-planner server. Every call has a deadline (the options' timeout, or
// the call's own) and either returns the answer as plain values or throws clamp::Error with
// the gRPC code and message; only UNAVAILABLE is retried. Thread-safe: calls may be made from
// several threads at once over the one channel. Movable, not copyable (a moved-from client
// may only be destroyed or assigned to).
class PlannerClient {
 public:
  // A per-call deadline; std::nullopt: the client's timeout.
  using Timeout = std::optional<std::chrono::milliseconds>;

  // Plaintext channel to `target`, "HOST:PORT" (any gRPC target: "dns:///planner:50051").
  // Throws std::invalid_argument for a non-positive timeout or max_attempts < 1.
  explicit PlannerClient(const std::string& target,
                         std::chrono::milliseconds timeout = std::chrono::seconds(10));
  PlannerClient(const std::string& target, ClientOptions options);
  // Over a channel of the caller's (TLS credentials, interceptors, channel arguments).
  PlannerClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options);
  ~PlannerClient();
  PlannerClient(PlannerClient&&) noexcept;
  PlannerClient& operator=(PlannerClient&&) noexcept;
  PlannerClient(const PlannerClient&) = delete;
  PlannerClient& operator=(const PlannerClient&) = delete;

  // grpc.health.v1 Check of `service` ("" is the whole server, kServiceName the planner).
  ServingStatus Health(const std::string& service = "", Timeout timeout = std::nullopt);

  // Polls Health(service) until SERVING; after `timeout` throws the last failure (or
  // kUnavailable "not SERVING yet" if the server answered NOT_SERVING).
  void WaitUntilServing(std::chrono::milliseconds timeout, const std::string& service = "");

  // One prediction per link, in order (the nested form: a message per link).
  std::vector<LinkPrediction> PredictConnectivity(const std::vector<LinkQuery>& links,
                                                  const PredictOptions& options = {},
                                                  Timeout timeout = std::nullopt);

  // The same for a batch sent as packed columns: several times cheaper to encode and decode
  // for thousands of links; the same numbers, without raw series values. Throws kUnimplemented
  // if the server answers without columns (a server older than `link_columns`).
  PredictionColumns PredictConnectivity(const LinkColumns& links,
                                        const PredictOptions& options = {},
                                        Timeout timeout = std::nullopt);

  // The followers' joint move of least expected leader uncertainty (or the A-optimality
  // baseline, Policy::kMeanDistance).
  Plan PlanFollowers(const Team& team, Timeout timeout = std::nullopt);

  const ClientOptions& options() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace clamp
