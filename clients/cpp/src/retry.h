// The retry loop of every call (internal; tests/unit_tests.cpp drives it with fakes).
#pragma once

#include <algorithm>
#include <chrono>
#include <functional>
#include <string>

#include "clamp/error.h"

namespace clamp::detail {

using Clock = std::chrono::steady_clock;

struct RetryPolicy {
  int max_attempts = 4;
  std::chrono::milliseconds initial_backoff{100};
  std::chrono::milliseconds max_backoff{2000};
};

// One attempt's outcome: kOk, or the failure's code and message.
struct AttemptResult {
  StatusCode code = StatusCode::kOk;
  std::string message;
};

struct RetryHooks {
  std::function<Clock::time_point()> now = [] { return Clock::now(); };
  std::function<void(std::chrono::milliseconds)> sleep;  // required
  std::function<double()> jitter;                        // required: uniform in [0, 1)
  std::function<void(const Error&, std::chrono::milliseconds)> on_retry;  // optional
};

// The nominal wait before retry number `retry` (1-based): initial * 2^(retry-1), capped.
inline std::chrono::milliseconds NominalBackoff(const RetryPolicy& policy, int retry) {
  auto wait = policy.initial_backoff;
  for (int i = 1; i < retry && wait < policy.max_backoff; ++i) wait *= 2;
  return std::min(wait, policy.max_backoff);
}

// Runs `attempt(deadline)` until it succeeds or fails with anything but UNAVAILABLE, or
// `max_attempts` attempts have failed, or the next wait would end at or past `deadline`.
// Returns kOk's number of attempts, or throws the last failure as clamp::Error.
template <class Attempt>
int RetryUnavailable(const std::string& method, const RetryPolicy& policy,
                     Clock::time_point deadline, const RetryHooks& hooks, Attempt&& attempt) {
  for (int attempts = 1;; ++attempts) {
    AttemptResult result = attempt(deadline);
    if (result.code == StatusCode::kOk) return attempts;
    Error failure(method, result.code, std::move(result.message), attempts);
    if (result.code != StatusCode::kUnavailable || attempts >= policy.max_attempts) throw failure;
    auto nominal = NominalBackoff(policy, attempts);
    // Jitter in [0.5, 1] of the nominal wait spreads the retries of many clients.
    auto wait = std::chrono::milliseconds(static_cast<std::chrono::milliseconds::rep>(
        static_cast<double>(nominal.count()) * (0.5 + 0.5 * hooks.jitter())));
    if (hooks.now() + wait >= deadline) throw failure;
    if (hooks.on_retry) hooks.on_retry(failure, wait);
    hooks.sleep(wait);
  }
}

}  // namespace clamp::detail
