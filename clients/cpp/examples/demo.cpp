// clamp_planner_demo: the CLAMP-LF loop (clamp_lf.h) against a running clamp-planner server.
//
//   clamp_planner_demo --target 127.0.0.1:50051 --steps 20 [--seed 0] [--timeout-ms 30000]
//                      [--policy expected-cost|mean-distance]
//                      [--method exact|paper|series|monte-carlo|mean-distance]
//
// Prints one line per step (the followers' planned moves, the planner's expected cost and the
// leader's trace(P) after the EKF update); exits 0, 1 when a call fails, 2 on bad arguments.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string>

#include "clamp/planner_client.h"
#include "clamp_lf.h"

namespace {

int Usage(const char* message) {
  std::fprintf(stderr,
               "%s\nusage: clamp_planner_demo [--target HOST:PORT] [--steps N] [--seed S] "
               "[--timeout-ms MS] [--policy expected-cost|mean-distance] "
               "[--method exact|paper|series|monte-carlo|mean-distance]\n",
               message);
  return 2;
}

bool ParseInt(const std::string& text, long long min, long long* out) {
  char* end = nullptr;
  const long long value = std::strtoll(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || value < min) return false;
  *out = value;
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  std::string target = "127.0.0.1:50051";
  long long steps = 20, seed = 0, timeout_ms = 30000;
  clamp::Policy policy = clamp::Policy::kExpectedCost;
  clamp::Method method = clamp::Method::kExact;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--help" || flag == "-h") {
      Usage("clamp_planner_demo: the CLAMP-LF loop against a clamp-planner server");
      return 0;
    }
    if (i + 1 >= argc) return Usage(("missing value for " + flag).c_str());
    const std::string value = argv[++i];
    if (flag == "--target") {
      target = value;
    } else if (flag == "--steps") {
      if (!ParseInt(value, 0, &steps)) return Usage("--steps needs a count >= 0");
    } else if (flag == "--seed") {
      if (!ParseInt(value, 0, &seed)) return Usage("--seed needs an integer >= 0");
    } else if (flag == "--timeout-ms") {
      if (!ParseInt(value, 1, &timeout_ms)) return Usage("--timeout-ms needs milliseconds > 0");
    } else if (flag == "--policy") {
      const auto parsed = clamp::ParsePolicy(value);
      if (!parsed) return Usage(("unknown policy " + value).c_str());
      policy = *parsed;
    } else if (flag == "--method") {
      const auto parsed = clamp::ParseMethod(value);
      if (!parsed) return Usage(("unknown method " + value).c_str());
      method = *parsed;
    } else {
      return Usage(("unknown flag " + flag).c_str());
    }
  }

  try {
    clamp::PlannerClient client(target, std::chrono::milliseconds(timeout_ms));
    clamp_lf::ClampLoop loop(
        clamp_lf::Layout{}, [&client](const clamp::Team& team) { return client.PlanFollowers(team); },
        static_cast<std::uint64_t>(seed), policy, method);
    std::printf("CLAMP-LF: %lld steps, policy %s, method %s, seed %lld, target %s\n", steps,
                std::string(clamp::Name(policy)).c_str(), std::string(clamp::Name(method)).c_str(),
                seed, target.c_str());
    double trace = loop.LeaderTrace();
    for (long long k = 0; k < steps; ++k) {
      const clamp_lf::StepRecord record = loop.Step();
      trace = record.leader_trace;
      std::printf("%s\n", clamp_lf::FormatStep(record).c_str());
      std::fflush(stdout);
    }
    const Eigen::Vector2d leader = loop.world().positions()[0];  // r1, the leader
    std::printf("final leader trace(P) %.4f m^2, leader at (%.2f, %.2f), goal (10, 10)\n", trace,
                leader.x(), leader.y());
  } catch (const clamp::Error& error) {
    std::fprintf(stderr, "error: %s\n", error.what());
    return 1;
  } catch (const std::exception& error) {
    std::fprintf(stderr, "error: %s\n", error.what());
    return 1;
  }
  return 0;
}
