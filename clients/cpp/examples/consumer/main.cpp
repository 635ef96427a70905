// The smallest program on the client: one health check, with a short deadline, of a server
// that is not there (or of --target HOST:PORT).
#include <clamp/planner_client.h>

#include <chrono>
#include <cstdio>
#include <string>

int main(int argc, char** argv) {
  const std::string target = argc > 2 && std::string(argv[1]) == "--target" ? argv[2] : "127.0.0.1:1";
  clamp::ClientOptions options;
  options.timeout = std::chrono::milliseconds(500);
  options.max_attempts = 2;
  clamp::PlannerClient client(target, options);
  try {
    std::printf("clamp_planner_client %s found; %s is %s\n", CLAMP_CLIENT_VERSION, target.c_str(),
                std::string(clamp::Name(client.Health())).c_str());
  } catch (const clamp::Error& error) {
    std::printf("clamp_planner_client %s found; %s as expected (%s)\n", CLAMP_CLIENT_VERSION,
                clamp::StatusCodeName(error.code()).c_str(), error.what());
  }
  return 0;
}
