#include "clamp/error.h"

#include <array>
#include <utility>

namespace clamp {

std::string StatusCodeName(StatusCode code) {
  static constexpr std::array<const char*, 17> kNames{
      "OK",        "CANCELLED",         "UNKNOWN",           "INVALID_ARGUMENT",
      "DEADLINE_EXCEEDED", "NOT_FOUND", "ALREADY_EXISTS",    "PERMISSION_DENIED",
      "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION", "ABORTED", "OUT_OF_RANGE",
      "UNIMPLEMENTED", "INTERNAL",      "UNAVAILABLE",       "DATA_LOSS",
      "UNAUTHENTICATED"};
  const int n = static_cast<int>(code);
  if (n >= 0 && n < static_cast<int>(kNames.size())) return kNames[static_cast<std::size_t>(n)];
  return "CODE_" + std::to_string(n);
}

Error::Error(std::string method, StatusCode code, std::string message, int attempts)
    : std::runtime_error(method + ": " + StatusCodeName(code) + ": " + message),
      method_(std::move(method)),
      code_(code),
      message_(std::move(message)),
      attempts_(attempts) {}

}  // namespace clamp
