// The real `clamp-planner serve` for the tests: started on a free port of 127.0.0.1 from the
// binary in $CLAMP_PLANNER_BIN (else the CMake variable CLAMP_PLANNER_BIN), ready once its
// Health says SERVING, sent SIGTERM when destroyed (and killed with the test process).
#pragma once

#include <sys/types.h>

#include <string>
#include <vector>

#include "clamp/planner_client.h"

namespace clamp_test {

class TestServer {
 public:
  // `clamp-planner serve --listen 127.0.0.1:PORT ARGS...`; PORT 0 picks a free one. With
  // `wait`, returns once SERVING (throws std::runtime_error with the log if it is not within
  // 30 s or the process exits).
  explicit TestServer(std::vector<std::string> args = {}, int port = 0, bool wait = true);
  ~TestServer();
  TestServer(const TestServer&) = delete;
  TestServer& operator=(const TestServer&) = delete;

  void WaitUntilServing();
  const std::string& target() const { return target_; }
  // The last 2000 characters of its output.
  std::string Log() const;

  static std::string Binary();
  static int FreePort();

 private:
  void Stop();

  std::string target_;
  std::string log_path_;
  pid_t pid_ = -1;
};

// One server per test process, started on first use with the fixtures' --max-links.
TestServer& SharedServer();
// A client of SharedServer() with a 30 s timeout.
clamp::PlannerClient& SharedClient();

// Runs `command` through the shell; returns its exit status and output (stdout and stderr).
int RunCommand(const std::string& command, std::string* output);

}  // namespace clamp_test
