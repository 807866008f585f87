// The in-process reward server of the tests that talk to a real
// RewardServer: ServerTest gives each test a scratch folder
// (tests/scratch_dir.h, removed when the test binary exits) with an empty
// model repository in it, the options every such suite starts from, and a
// server started from them on 127.0.0.1. A suite derives from it, writes
// its models into models_, adjusts Options() and calls StartServer(); the
// server is stopped in TearDown. Not thread-safe (a test fixture).
#ifndef REDS_TESTS_SERVER_TEST_SERVER_H_
#define REDS_TESTS_SERVER_TEST_SERVER_H_

#include <filesystem>
#include <memory>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "gtest/gtest.h"
#include "server/reward_server.h"
#include "server/version_registry.h"
#include "tests/scratch_dir.h"

namespace reds {
namespace testing_util {

// The options of a test server on `repository`: 127.0.0.1 on a port the
// system picks, no metrics endpoint, no repository polling (a test calls
// VersionRegistry::PollNow when it wants one), a grace period of 1 s.
inline ServerOptions TestServerOptions(const std::string& repository) {
  ServerOptions options;
  options.address = "127.0.0.1:0";
  options.metrics_address = "";
  options.registry.root = repository;
  options.registry.poll_interval = absl::ZeroDuration();
  options.grace_period = absl::Seconds(1);
  return options;
}

// "127.0.0.1:<port>" of a running server.
inline std::string AddressOf(const RewardServer& server) {
  return absl::StrCat("127.0.0.1:", server.port());
}

// A scratch folder for the running test: `prefix`, then the test's name.
inline std::string TestScratchDir(const std::string& prefix) {
  return testing_dirs::ScratchDir(
      absl::StrCat(prefix, "_", ::testing::UnitTest::GetInstance()->current_test_info()->name()));
}

class ServerTest : public ::testing::Test {
 protected:
  // `prefix` names the tests' scratch folders.
  explicit ServerTest(std::string prefix) : prefix_(std::move(prefix)) {}

  void SetUp() override {
    dir_ = TestScratchDir(prefix_);
    models_ = dir_ + "/models";
    std::filesystem::create_directories(models_);
  }
  void TearDown() override { StopServer(); }

  // What StartServer() starts; suites override it with their settings.
  virtual ServerOptions Options() { return TestServerOptions(models_); }

  // Starts server_ (a fatal test failure when it does not start).
  void StartServer(const ServerOptions& options, std::unique_ptr<ServableLoader> loader = nullptr) {
    auto server = RewardServer::Start(options, std::move(loader));
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = std::move(*server);
  }
  void StartServer() { StartServer(Options()); }
  void StopServer() { server_.reset(); }
  std::string Address() const { return AddressOf(*server_); }

  std::string dir_;     // the test's scratch folder
  std::string models_;  // the model repository: dir_/models
  std::unique_ptr<RewardServer> server_;

 private:
  const std::string prefix_;
};

}  // namespace testing_util
}  // namespace reds

#endif  // REDS_TESTS_SERVER_TEST_SERVER_H_
