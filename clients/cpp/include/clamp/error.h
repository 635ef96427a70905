// The one exception type the clamp-planner C++ client throws for a failed call.
#pragma once

#include <stdexcept>
#include <string>
#include <string_view>

namespace clamp {

// gRPC's canonical status codes, with gRPC's numbers (grpc::StatusCode), so that this header
// needs no gRPC include.
enum class StatusCode : int {
  kOk = 0,
  kCancelled = 1,
  kUnknown = 2,
  kInvalidArgument = 3,
  kDeadlineExceeded = 4,
  kNotFound = 5,
  kAlreadyExists = 6,
  kPermissionDenied = 7,
  kResourceExhausted = 8,
  kFailedPrecondition = 9,
  kAborted = 10,
  kOutOfRange = 11,
  kUnimplemented = 12,
  kInternal = 13,
  kUnavailable = 14,
  kDataLoss = 15,
  kUnauthenticated = 16,
};

// "INVALID_ARGUMENT", "DEADLINE_EXCEEDED", ... (the canonical names, as the server's metrics
// and docs/service.md spell them); "CODE_<n>" for a number gRPC does not define.
std::string StatusCodeName(StatusCode code);

// A call failed: the gRPC status code and message, the RPC, and how many attempts were made.
//
// kInvalidArgument: the server refused the request, the message names the field
// (`links[1].range: must be finite, > 0 and at most 1e12 (got -5)`); kResourceExhausted: over a server
// limit, or load shed; kDeadlineExceeded: the call's deadline passed; kUnavailable: no server
// after every retry. what() is "METHOD: CODE: message".
class Error : public std::runtime_error {
 public:
  Error(std::string method, StatusCode code, std::string message, int attempts = 1);

  const std::string& method() const noexcept { return method_; }
  StatusCode code() const noexcept { return code_; }
  // The server's (or gRPC's own) message, without the method and code.
  const std::string& message() const noexcept { return message_; }
  // Attempts made (more than one only after UNAVAILABLE).
  int attempts() const noexcept { return attempts_; }

 private:
  std::string method_;
  StatusCode code_;
  std::string message_;
  int attempts_;
};

}  // namespace clamp
