#include "clamp/planner_client.h"

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/wire_format_lite.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <future>
#include <mutex>
#include <random>
#include <stdexcept>
#include <thread>
#include <utility>

#include "clamp/v1/planner.grpc.pb.h"
#include "convert.h"
#include "retry.h"

namespace clamp {
namespace {

using std::chrono::milliseconds;
using detail::Clock;

void CheckOptions(const ClientOptions& options) {
  if (options.timeout <= milliseconds(0)) {
    throw std::invalid_argument("clamp::PlannerClient: timeout must be > 0");
  }
  if (options.max_attempts < 1) {
    throw std::invalid_argument("clamp::PlannerClient: max_attempts must be >= 1");
  }
  if (options.initial_backoff <= milliseconds(0) ||
      options.max_backoff < options.initial_backoff) {
    throw std::invalid_argument(
        "clamp::PlannerClient: need 0 < initial_backoff <= max_backoff");
  }
}

std::shared_ptr<grpc::Channel> MakeChannel(const std::string& target,
                                           const ClientOptions& options) {
  CheckOptions(options);
  grpc::ChannelArguments args;
  // gRPC waits before reconnecting after a failed connect (1 s, growing, by default), and
  // fails every call meanwhile at once with UNAVAILABLE: a retry after 100 ms would then
  // never see a server that came up in between. Reconnect on the retries' own schedule.
  // Not GRPC_ARG_MIN_RECONNECT_BACKOFF_MS: gRPC core also takes it as the connect timeout
  // (20 s by default), and at 100 ms a loaded machine's handshakes were cut off
  // ("tcp handshaker shutdown").
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, static_cast<int>(options.initial_backoff.count()));
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, static_cast<int>(options.max_backoff.count()));
  args.SetMaxReceiveMessageSize(options.max_receive_message_bytes);
  return grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args);
}

StatusCode Code(const grpc::Status& status) {
  return static_cast<StatusCode>(static_cast<int>(status.error_code()));
}

// grpc.health.v1 is called through the generic stub with its two one-field messages encoded
// here: linking generated health.proto code would clash (protobuf's "file already exists")
// with an application that generates its own copy, as robot stacks using gRPC health do.
std::string EncodeHealthRequest(const std::string& service) {
  std::string out;
  if (service.empty()) return out;  // proto3: the default is not sent
  out.push_back('\x0a');            // field 1, length-delimited
  for (std::size_t n = service.size();; n >>= 7) {
    if (n < 0x80) {
      out.push_back(static_cast<char>(n));
      break;
    }
    out.push_back(static_cast<char>((n & 0x7f) | 0x80));
  }
  return out + service;
}

bool DecodeHealthResponse(const std::string& bytes, int* status) {
  namespace io = google::protobuf::io;
  using google::protobuf::internal::WireFormatLite;
  io::CodedInputStream input(reinterpret_cast<const std::uint8_t*>(bytes.data()),
                             static_cast<int>(bytes.size()));
  *status = 0;
  for (std::uint32_t tag; (tag = input.ReadTag()) != 0;) {
    if (tag == 0x08) {  // field 1, varint
      std::uint32_t value = 0;
      if (!input.ReadVarint32(&value)) return false;
      *status = static_cast<int>(value);
    } else if (!WireFormatLite::SkipField(&input, tag)) {
      return false;
    }
  }
  return input.ConsumedEntireMessage();
}

}  // namespace

struct PlannerClient::Impl {
  ClientOptions options;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<v1::PlannerService::Stub> stub;
  grpc::GenericStub generic;
  std::mutex jitter_mutex;
  std::mt19937_64 jitter_engine{std::random_device{}()};

  Impl(std::shared_ptr<grpc::Channel> ch, ClientOptions opts)
      : options(std::move(opts)),
        channel(std::move(ch)),
        stub(v1::PlannerService::NewStub(channel)),
        generic(channel) {
    CheckOptions(options);
    if (!channel) throw std::invalid_argument("clamp::PlannerClient: null channel");
  }

  double Jitter() {
    std::lock_guard<std::mutex> lock(jitter_mutex);
    return std::uniform_real_distribution<double>(0.0, 1.0)(jitter_engine);
  }

  // Runs `rpc(context)` under the call's one deadline, retrying UNAVAILABLE; returns the
  // attempts made, or throws clamp::Error.
  template <class Rpc>
  int Call(const std::string& method, Timeout timeout, Rpc&& rpc) {
    const milliseconds budget = timeout.value_or(options.timeout);
    if (budget <= milliseconds(0)) {
      throw std::invalid_argument("clamp::PlannerClient: " + method + ": timeout must be > 0");
    }
    const Clock::time_point deadline = Clock::now() + budget;
    detail::RetryPolicy policy{options.max_attempts, options.initial_backoff,
                               options.max_backoff};
    detail::RetryHooks hooks;
    hooks.sleep = [](milliseconds wait) { std::this_thread::sleep_for(wait); };
    hooks.jitter = [this] { return Jitter(); };
    hooks.on_retry = options.on_retry;
    return detail::RetryUnavailable(method, policy, deadline, hooks, [&](Clock::time_point end) {
      grpc::ClientContext context;
      const auto left = std::max(end - Clock::now(), Clock::duration::zero());
      context.set_deadline(std::chrono::system_clock::now() +
                           std::chrono::duration_cast<std::chrono::system_clock::duration>(left));
      const grpc::Status status = rpc(&context);
      return detail::AttemptResult{Code(status), status.error_message()};
    });
  }
};

PlannerClient::PlannerClient(const std::string& target, milliseconds timeout)
    : PlannerClient(target, [timeout] {
        ClientOptions options;
        options.timeout = timeout;
        return options;
      }()) {}

PlannerClient::PlannerClient(const std::string& target, ClientOptions options)
    : PlannerClient(MakeChannel(target, options), options) {}

PlannerClient::PlannerClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options)
    : impl_(std::make_unique<Impl>(std::move(channel), std::move(options))) {}

PlannerClient::~PlannerClient() = default;
PlannerClient::PlannerClient(PlannerClient&&) noexcept = default;
PlannerClient& PlannerClient::operator=(PlannerClient&&) noexcept = default;

const ClientOptions& PlannerClient::options() const { return impl_->options; }

ServingStatus PlannerClient::Health(const std::string& service, Timeout timeout) {
  const std::string request_bytes = EncodeHealthRequest(service);
  int status = 0;
  impl_->Call("Health.Check", timeout, [&](grpc::ClientContext* context) {
    grpc::Slice slice(request_bytes);
    grpc::ByteBuffer request(&slice, 1);
    grpc::ByteBuffer response;
    std::promise<grpc::Status> done;
    std::future<grpc::Status> result = done.get_future();
    impl_->generic.UnaryCall(context, "/grpc.health.v1.Health/Check", grpc::StubOptions(),
                             &request, &response,
                             [&done](grpc::Status s) { done.set_value(std::move(s)); });
    grpc::Status outcome = result.get();
    if (!outcome.ok()) return outcome;
    std::vector<grpc::Slice> slices;
    std::string bytes;
    if (response.Dump(&slices).ok()) {
      for (const grpc::Slice& s : slices) {
        bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
      }
    }
    if (!DecodeHealthResponse(bytes, &status)) {
      return grpc::Status(grpc::StatusCode::INTERNAL, "undecodable HealthCheckResponse");
    }
    return outcome;
  });
  return static_cast<ServingStatus>(status);
}

void PlannerClient::WaitUntilServing(milliseconds timeout, const std::string& service) {
  const Clock::time_point deadline = Clock::now() + timeout;
  const milliseconds poll(20);
  while (true) {
    std::optional<Error> last;
    const auto left = std::chrono::duration_cast<milliseconds>(deadline - Clock::now());
    try {
      if (Health(service, std::clamp(left, milliseconds(10), milliseconds(1000))) ==
          ServingStatus::kServing) {
        return;
      }
      last.emplace("Health.Check", StatusCode::kUnavailable, "not SERVING yet");
    } catch (const Error& error) {
      last = error;
    }
    if (Clock::now() + poll >= deadline) throw *last;
    std::this_thread::sleep_for(poll);
  }
}

std::vector<LinkPrediction> PlannerClient::PredictConnectivity(
    const std::vector<LinkQuery>& links, const PredictOptions& options, Timeout timeout) {
  const v1::PredictConnectivityRequest request = detail::ToProto(links, options);
  v1::PredictConnectivityResponse response;
  impl_->Call("PredictConnectivity", timeout, [&](grpc::ClientContext* context) {
    return impl_->stub->PredictConnectivity(context, request, &response);
  });
  return detail::LinksFromProto(response);
}

PredictionColumns PlannerClient::PredictConnectivity(const LinkColumns& links,
                                                     const PredictOptions& options,
                                                     Timeout timeout) {
  const v1::PredictConnectivityRequest request = detail::ToProto(links, options);
  v1::PredictConnectivityResponse response;
  const int attempts = impl_->Call("PredictConnectivity", timeout, [&](grpc::ClientContext* c) {
    return impl_->stub->PredictConnectivity(c, request, &response);
  });
  if (!response.has_prediction_columns() && links.size() > 0) {
    throw Error("PredictConnectivity", StatusCode::kUnimplemented,
                "the server answered link_columns without prediction_columns (a server older "
                "than the columnar form); send the links nested",
                attempts);
  }
  return detail::ColumnsFromProto(response.prediction_columns());
}

Plan PlannerClient::PlanFollowers(const Team& team, Timeout timeout) {
  const v1::PlanFollowersRequest request = detail::ToProto(team);
  v1::PlanFollowersResponse response;
  impl_->Call("PlanFollowers", timeout, [&](grpc::ClientContext* context) {
    return impl_->stub->PlanFollowers(context, request, &response);
  });
  return detail::FromProto(response);
}

}  // namespace clamp
