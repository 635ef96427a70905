#include "test_server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "fixtures.h"

namespace clamp_test {

std::string TestServer::Binary() {
  if (const char* configured = std::getenv("CLAMP_PLANNER_BIN"); configured && *configured) {
    return configured;
  }
  return CLAMP_PLANNER_BIN_DEFAULT;
}

int TestServer::FreePort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("socket() failed");
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  address.sin_port = 0;
  socklen_t length = sizeof address;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof address) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    ::close(fd);
    throw std::runtime_error("could not find a free port");
  }
  ::close(fd);
  return ntohs(address.sin_port);
}

TestServer::TestServer(std::vector<std::string> args, int port, bool wait) {
  const std::string binary = Binary();
  if (::access(binary.c_str(), X_OK) != 0) {
    throw std::runtime_error("no clamp-planner binary at " + binary +
                             " (set CLAMP_PLANNER_BIN or build it: cargo build --bin clamp-planner)");
  }
  target_ = "127.0.0.1:" + std::to_string(port == 0 ? FreePort() : port);
  char log_template[] = "/tmp/clamp-cpp-client-server-XXXXXX";
  const int log_fd = ::mkstemp(log_template);
  if (log_fd < 0) throw std::runtime_error("mkstemp failed");
  log_path_ = log_template;

  std::vector<std::string> argv_strings{binary, "serve", "--listen", target_, "--log-level", "warn"};
  argv_strings.insert(argv_strings.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (std::string& s : argv_strings) argv.push_back(s.data());
  argv.push_back(nullptr);

  const pid_t parent = ::getpid();
  pid_ = ::fork();
  if (pid_ < 0) throw std::runtime_error("fork failed");
  if (pid_ == 0) {
    // Only async-signal-safe calls until exec. The server dies with the test process.
    ::prctl(PR_SET_PDEATHSIG, SIGTERM);
    if (::getppid() != parent) ::_exit(127);
    ::dup2(log_fd, STDOUT_FILENO);
    ::dup2(log_fd, STDERR_FILENO);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  ::close(log_fd);
  if (wait) {
    try {
      WaitUntilServing();
    } catch (...) {
      Stop();
      throw;
    }
  }
}

void TestServer::WaitUntilServing() {
  clamp::ClientOptions options;
  options.timeout = std::chrono::milliseconds(500);
  options.max_attempts = 1;
  options.initial_backoff = std::chrono::milliseconds(20);
  options.max_backoff = std::chrono::milliseconds(100);
  clamp::PlannerClient probe(target_, options);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  std::string last = "no answer yet";
  while (std::chrono::steady_clock::now() < deadline) {
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      throw std::runtime_error("clamp-planner serve exited (status " + std::to_string(status) +
                               "): " + Log());
    }
    try {
      if (probe.Health() == clamp::ServingStatus::kServing) return;
      last = "not SERVING yet";
    } catch (const clamp::Error& error) {
      last = error.what();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  throw std::runtime_error("clamp-planner serve at " + target_ + " not SERVING after 30 s (" +
                           last + "): " + Log());
}

TestServer::~TestServer() { Stop(); }

void TestServer::Stop() {
  if (pid_ > 0) {
    ::kill(pid_, SIGTERM);
    int status = 0;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (::waitpid(pid_, &status, WNOHANG) == 0) {
      if (std::chrono::steady_clock::now() > deadline) {
        ::kill(pid_, SIGKILL);
        ::waitpid(pid_, &status, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    pid_ = -1;
  }
  if (!log_path_.empty()) {
    ::unlink(log_path_.c_str());
    log_path_.clear();
  }
}

std::string TestServer::Log() const {
  std::ifstream in(log_path_);
  std::stringstream text;
  text << in.rdbuf();
  const std::string all = text.str();
  return all.size() > 2000 ? all.substr(all.size() - 2000) : all;
}

TestServer& SharedServer() {
  static TestServer server([] {
    std::vector<std::string> args;
    if (const Manifest* manifest = LoadManifest()) {
      args = {"--max-links", std::to_string(manifest->max_links)};
    }
    return args;
  }());
  return server;
}

clamp::PlannerClient& SharedClient() {
  static clamp::PlannerClient client(SharedServer().target(), std::chrono::seconds(30));
  return client;
}

int RunCommand(const std::string& command, std::string* output) {
  output->clear();
  FILE* pipe = ::popen((command + " 2>&1").c_str(), "r");
  if (!pipe) return -1;
  char buffer[4096];
  for (std::size_t n; (n = std::fread(buffer, 1, sizeof buffer, pipe)) > 0;) output->append(buffer, n);
  const int status = ::pclose(pipe);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace clamp_test
