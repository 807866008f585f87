// The public client library (client/include/reds/client.h) against a real
// server: sessions, pipelining, deadlines, reconnects, unary calls, errors,
// and round robin over two replicas sharing one repository.

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "opencv2/imgproc.hpp"
#include "reds/client.h"
#include "model/file_util.h"
#include "model/reward_model.h"
#include "server/reward_server.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using client::ImageView;
using client::StepReply;
using testing_util::RandomEpisode;
using testing_util::WriteVersion;

constexpr int kSize = 16;

// Views of a step's frames (RGB cv::Mats, model camera order).
std::vector<ImageView> Views(const StepFrames& frames) {
  std::vector<ImageView> out;
  for (const cv::Mat& m : frames) out.push_back({m.data, m.rows, m.cols, m.step[0]});
  return out;
}

// Views of every step of several episodes (result[e][t] = step t of episode e).
std::vector<std::vector<std::vector<ImageView>>> EpisodeViews(
    const std::vector<std::vector<StepFrames>>& episodes) {
  std::vector<std::vector<std::vector<ImageView>>> out;
  for (const auto& episode : episodes) {
    auto& views = out.emplace_back();
    for (const StepFrames& step : episode) views.push_back(Views(step));
  }
  return out;
}

// A TCP relay on 127.0.0.1 to `target_port` that holds the server's first
// bytes (its HTTP/2 SETTINGS) back by `delay`: the handshake of a far or busy
// server. One connection at a time; stops with the object.
class SlowHandshakeRelay {
 public:
  SlowHandshakeRelay(int target_port, std::chrono::milliseconds delay)
      : target_port_(target_port), delay_(delay) {
    listener_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    addr.sin_port = 0;
    socklen_t len = sizeof(addr);
    if (bind(listener_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 ||
        listen(listener_, 4) != 0 ||
        getsockname(listener_, reinterpret_cast<sockaddr*>(&addr), &len) != 0) {
      ADD_FAILURE() << "relay: cannot listen";
      return;
    }
    port_ = ntohs(addr.sin_port);
    thread_ = std::thread([this] { Run(); });
  }
  ~SlowHandshakeRelay() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    close(listener_);
  }
  int port() const { return port_; }

 private:
  void Run() {
    while (!stop_) {
      pollfd p{listener_, POLLIN, 0};
      if (poll(&p, 1, 50) <= 0) continue;
      const int client = accept(listener_, nullptr, nullptr);
      if (client < 0) continue;
      const int server = socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in addr{};
      addr.sin_family = AF_INET;
      addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      addr.sin_port = htons(static_cast<uint16_t>(target_port_));
      if (connect(server, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0) Relay(client, server);
      close(server);
      close(client);
    }
  }
  void Relay(int client, int server) {
    bool held = false;
    char buffer[65536];
    while (!stop_) {
      pollfd p[2] = {{client, POLLIN, 0}, {server, POLLIN, 0}};
      if (poll(p, 2, 50) <= 0) continue;
      for (int i = 0; i < 2; ++i) {
        if ((p[i].revents & (POLLIN | POLLHUP | POLLERR)) == 0) continue;
        const ssize_t n = read(p[i].fd, buffer, sizeof(buffer));
        if (n <= 0) return;
        if (i == 1 && !held) {
          std::this_thread::sleep_for(delay_);
          held = true;
        }
        if (write(p[1 - i].fd, buffer, static_cast<size_t>(n)) != n) return;
      }
    }
  }

  const int target_port_;
  const std::chrono::milliseconds delay_;
  int listener_ = -1;
  int port_ = 0;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

class SessionClientTest : public testing_util::ServerTest {
 protected:
  SessionClientTest() : ServerTest("reds_session") {}
  void SetUp() override {
    ServerTest::SetUp();
    WriteVersion(models_, "tiny", 1, /*seed=*/1);
    episode_ = RandomEpisode(12, 2, kSize, /*seed=*/3);
    StartServer(&server_, 0);
  }
  void TearDown() override {
    StopServer();
    second_.reset();
    ServerTest::TearDown();
  }

  void StartServer(std::unique_ptr<RewardServer>* server, int port,
                   absl::Duration queue_delay = absl::Microseconds(500), int max_batch_size = 0) {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.address = absl::StrCat("127.0.0.1:", port);
    options.sessions.idle_timeout = absl::Seconds(30);
    options.grace_period = absl::ZeroDuration();
    options.batcher.max_queue_delay = queue_delay;
    if (max_batch_size > 0) options.batcher.max_batch_size = max_batch_size;
    auto started = RewardServer::Start(options);
    ASSERT_TRUE(started.ok()) << started.status();
    *server = std::move(*started);
  }
  std::string Address(const RewardServer& server) const { return testing_util::AddressOf(server); }
  std::unique_ptr<client::Client> Connect(const std::string& target, client::Options options = {}) {
    auto c = client::Client::Connect(target, options);
    EXPECT_TRUE(c.ok()) << c.status();
    return c.ok() ? std::move(*c) : nullptr;
  }
  client::SessionConfig Config(int in_flight = 1) const {
    client::SessionConfig config;
    config.model = "tiny";
    config.max_in_flight = in_flight;
    return config;
  }
  // Every step of the episode through Step(), one at a time.
  std::vector<StepReply> Unpipelined(client::Client& c) {
    auto session = c.OpenSession(Config());
    EXPECT_TRUE(session.ok()) << session.status();
    std::vector<StepReply> out;
    for (const StepFrames& step : episode_) {
      auto r = (*session)->Step(Views(step));
      EXPECT_TRUE(r.ok()) << r.status();
      if (r.ok()) out.push_back(*r);
    }
    EXPECT_TRUE((*session)->Close().ok());
    return out;
  }

  // Restarts the server with one step per model call (so a queue forms) and
  // opens a session whose steps get a budget of 100 ms, on hurried_client_.
  std::unique_ptr<client::Session> OpenHurriedSession(bool back_off) {
    server_.reset();
    StartServer(&server_, 0, absl::Microseconds(500), /*max_batch_size=*/1);
    if (server_ == nullptr) return nullptr;
    hurried_client_ = Connect(Address(*server_));
    client::SessionConfig config = Config();
    config.step_timeout_ms = 100;
    config.back_off = back_off;
    auto session = hurried_client_->OpenSession(config);
    EXPECT_TRUE(session.ok()) << session.status();
    return session.ok() ? std::move(*session) : nullptr;
  }

  std::vector<StepFrames> episode_;
  std::unique_ptr<RewardServer> second_;  // a second replica
  std::unique_ptr<client::Client> hurried_client_;
};

TEST_F(SessionClientTest, SessionScoresEveryStepAndReportsTheModel) {
  auto c = Connect(Address(*server_));
  auto session = c->OpenSession(Config());
  ASSERT_TRUE(session.ok()) << session.status();
  EXPECT_EQ((*session)->info().model, "tiny");
  EXPECT_EQ((*session)->info().version, 1);
  EXPECT_EQ((*session)->info().frame_size, kSize);
  EXPECT_EQ((*session)->info().cameras, (std::vector<std::string>{"front", "wrist"}));
  for (int t = 0; t < 5; ++t) {
    auto r = (*session)->Step(Views(episode_[t]));
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->step, t);
    EXPECT_EQ(r->model_version, 1);
    EXPECT_EQ(r->similarity.size(), 3u);
    EXPECT_GE(r->subtask, 0);
    EXPECT_LT(r->subtask, 3);
    EXPECT_FALSE(r->episode_restarted);
  }
  ASSERT_TRUE((*session)->Reset().ok());
  auto after = (*session)->Step(Views(episode_[0]));
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_EQ(after->step, 0);
  EXPECT_TRUE((*session)->Close().ok());
}

TEST_F(SessionClientTest, BgrAndStridedFramesScoreLikeRgb) {
  auto c = Connect(Address(*server_));
  const std::vector<StepReply> want = Unpipelined(*c);
  auto session = c->OpenSession(Config());
  ASSERT_TRUE(session.ok()) << session.status();
  for (size_t t = 0; t < episode_.size(); ++t) {
    // Each frame as BGR inside a wider buffer (stride > width * 3).
    std::vector<cv::Mat> padded;
    std::vector<ImageView> views;
    for (const cv::Mat& rgb : episode_[t]) {
      cv::Mat wide(kSize, kSize + 5, CV_8UC3, cv::Scalar(9, 9, 9));
      cv::Mat bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      bgr.copyTo(wide(cv::Rect(0, 0, kSize, kSize)));
      padded.push_back(wide);
      views.push_back({wide.data, kSize, kSize, wide.step[0], client::PixelFormat::kBGR});
    }
    auto r = (*session)->Step(views);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_NEAR(r->raw_reward, want[t].raw_reward, 1e-6) << "step " << t;
    EXPECT_EQ(r->subtask, want[t].subtask);
  }
}

TEST_F(SessionClientTest, PipelinedRepliesComeInOrderAndEqualUnpipelined) {
  auto c = Connect(Address(*server_));
  const std::vector<StepReply> want = Unpipelined(*c);
  ASSERT_EQ(want.size(), episode_.size());
  auto session = c->OpenSession(Config(/*in_flight=*/4));
  ASSERT_TRUE(session.ok()) << session.status();
  std::vector<StepReply> got;
  for (const StepFrames& step : episode_) {
    if ((*session)->in_flight() == 4) {
      auto r = (*session)->Receive();
      ASSERT_TRUE(r.ok()) << r.status();
      got.push_back(*r);
    }
    ASSERT_TRUE((*session)->Send(Views(step)).ok());
  }
  // A fifth step in flight is refused, not queued.
  EXPECT_EQ((*session)->Send(Views(episode_[0])).code(), absl::StatusCode::kFailedPrecondition);
  while ((*session)->in_flight() > 0) {
    auto r = (*session)->Receive();
    ASSERT_TRUE(r.ok()) << r.status();
    got.push_back(*r);
  }
  EXPECT_EQ((*session)->Receive().status().code(), absl::StatusCode::kFailedPrecondition);
  ASSERT_EQ(got.size(), want.size());
  for (size_t t = 0; t < got.size(); ++t) {
    EXPECT_EQ(got[t].step, static_cast<int64_t>(t));
    EXPECT_NEAR(got[t].raw_reward, want[t].raw_reward, 1e-9) << "step " << t;
    EXPECT_EQ(got[t].subtask, want[t].subtask) << "step " << t;
  }
}

// A Score service that answers every step after `delay` (a stand-in for an
// overloaded server).
class SlowScoreService final : public v1::RewardService::Service {
 public:
  explicit SlowScoreService(absl::Duration delay) : delay_(delay) {}
  grpc::Status Score(grpc::ServerContext* context,
                     grpc::ServerReaderWriter<v1::ScoreResponse, v1::ScoreRequest>* stream) override {
    v1::ScoreRequest request;
    while (stream->Read(&request)) {
      v1::ScoreResponse response;
      if (request.has_start()) {
        v1::SessionStarted* started = response.mutable_started();
        started->set_model_name("slow");
        started->set_model_version(1);
        started->add_cameras("front");
        started->set_frame_size(kSize);
        started->set_window(4);
      } else if (request.has_step()) {
        absl::SleepFor(delay_);
        response.mutable_step()->set_step_index(request.step().step_index());
        response.mutable_step()->set_model_version(1);
      } else {
        response.mutable_reset();
      }
      if (!stream->Write(response)) break;
    }
    return grpc::Status::OK;
  }

 private:
  const absl::Duration delay_;
};

TEST_F(SessionClientTest, StepNeverWaitsLongerThanItsDeadline) {
  SlowScoreService service(absl::Milliseconds(700));
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(&service);
  std::unique_ptr<grpc::Server> slow = builder.BuildAndStart();
  ASSERT_NE(slow, nullptr);
  client::Options options;
  options.step_deadline = absl::Milliseconds(200);
  auto c = Connect(absl::StrCat("127.0.0.1:", port), options);
  client::SessionConfig config = Config();
  config.model = "slow";
  auto session = c->OpenSession(config);
  ASSERT_TRUE(session.ok()) << session.status();
  const std::vector<ImageView> frame = {Views(episode_[0])[0]};
  for (int t = 0; t < 3; ++t) {
    const absl::Time t0 = absl::Now();
    auto r = (*session)->Step(frame);
    EXPECT_EQ(r.status().code(), absl::StatusCode::kDeadlineExceeded) << r.status();
    EXPECT_LT(absl::Now() - t0, absl::Milliseconds(450)) << "step " << t;
  }
  // With a deadline longer than the server's delay, the late replies are
  // dropped and the next step's own reply comes back, in order.
  auto patient_client = [&] {
    client::Options patient = options;
    patient.step_deadline = absl::Seconds(10);
    return Connect(absl::StrCat("127.0.0.1:", port), patient);
  }();
  auto patient = patient_client->OpenSession(config);
  ASSERT_TRUE(patient.ok()) << patient.status();
  auto r0 = (*patient)->Step(frame);
  ASSERT_TRUE(r0.ok()) << r0.status();
  EXPECT_EQ(r0->step, 0);
  slow->Shutdown(std::chrono::system_clock::now());
}

// An overloaded server for the retry tests: one step per model call, each at
// least 300 ms, one step running and one queued behind it (about 560 ms of
// model time ahead), so a step with a 100 ms budget is refused on arrival.
class OverloadedServer {
 public:
  explicit OverloadedServer(client::Client& c, client::SessionConfig config,
                            const std::vector<StepFrames>& episode)
      : episode_(episode) {
    sleep_ms() = 300;
    SetStreamFaultHookForTesting([](const char* stage) {
      if (std::string(stage) == "encoded") absl::SleepFor(absl::Milliseconds(sleep_ms().load()));
    });
    auto running = c.OpenSession(config);
    auto queued = c.OpenSession(config);
    EXPECT_TRUE(running.ok() && queued.ok());
    if (!running.ok() || !queued.ok()) return;
    running_ = std::move(*running);
    queued_ = std::move(*queued);
    const absl::Time t0 = absl::Now();
    EXPECT_TRUE(running_->Step(Views(episode_[0])).ok());  // the server measures a call
    one_call_ = absl::Now() - t0;
    EXPECT_TRUE(running_->Send(Views(episode_[1])).ok());
    absl::SleepFor(absl::Milliseconds(20));
    EXPECT_TRUE(queued_->Send(Views(episode_[0])).ok());
    absl::SleepFor(absl::Milliseconds(20));
  }
  // Lets the busy steps finish and makes model calls fast again.
  void Drain() {
    if (running_ == nullptr) return;
    EXPECT_TRUE(running_->Receive().ok());
    EXPECT_TRUE(queued_->Receive().ok());
    sleep_ms() = 0;
  }
  // One model call as the client saw it (the measured step above, the only
  // one the fresh server has timed): the server's estimate is at most the
  // two calls ahead of a new step.
  absl::Duration one_call() const { return one_call_; }
  ~OverloadedServer() {
    SetStreamFaultHookForTesting(nullptr);
    sleep_ms() = 0;
    if (running_ != nullptr) {
      EXPECT_TRUE(running_->Close().ok());
      EXPECT_TRUE(queued_->Close().ok());
    }
  }

 private:
  static std::atomic<int>& sleep_ms() {
    static std::atomic<int> ms{0};
    return ms;
  }
  const std::vector<StepFrames>& episode_;
  std::unique_ptr<client::Session> running_, queued_;
  absl::Duration one_call_;
};

// Under overload the library hands the server's retry estimate on: a step
// refused on arrival (RESOURCE_EXHAUSTED) carries client::RetryAfter, the
// session stays open, and the step sent again after the wait scores.
TEST_F(SessionClientTest, AStepRefusedForLoadCarriesTheServersRetryEstimate) {
  std::unique_ptr<client::Session> hurried = OpenHurriedSession(/*back_off=*/false);
  ASSERT_NE(hurried, nullptr);
  OverloadedServer overload(*hurried_client_, Config(), episode_);
  auto refused = hurried->Step(Views(episode_[0]));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted) << refused.status();
  const absl::Duration wait = client::RetryAfter(refused.status());
  EXPECT_GE(wait, absl::Milliseconds(250)) << refused.status();
  // About the two calls ahead, measured beside it (a loaded machine or a
  // sanitizer build lengthens both): not a deadline or a fixed guess.
  EXPECT_LE(wait, 2 * overload.one_call()) << refused.status() << " one call " << overload.one_call();
  overload.Drain();
  absl::SleepFor(wait);
  auto retried = hurried->Step(Views(episode_[0]));
  ASSERT_TRUE(retried.ok()) << retried.status();
  EXPECT_EQ(retried->step, 0) << "the refused step was not consumed";
  EXPECT_EQ(client::RetryAfter(absl::ResourceExhaustedError("no estimate")), absl::ZeroDuration());
  EXPECT_TRUE(hurried->Close().ok());
}

// With SessionConfig::back_off the session itself waits: after the refusal,
// Step() answers RESOURCE_EXHAUSTED at once without sending, with the time
// left as its RetryAfter (the estimate, +-25 % jitter); once it has passed
// the step is sent and scores as step 0.
TEST_F(SessionClientTest, WithBackOffTheSessionSendsNothingUntilTheEstimateHasPassed) {
  std::unique_ptr<client::Session> hurried = OpenHurriedSession(/*back_off=*/true);
  ASSERT_NE(hurried, nullptr);
  OverloadedServer overload(*hurried_client_, Config(), episode_);
  auto refused = hurried->Step(Views(episode_[0]));
  ASSERT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted) << refused.status();
  const absl::Duration estimate = client::RetryAfter(refused.status());
  ASSERT_GT(estimate, absl::ZeroDuration());
  const absl::Time t0 = absl::Now();
  auto local = hurried->Step(Views(episode_[0]));
  EXPECT_LT(absl::Now() - t0, absl::Milliseconds(50)) << "answered without the server";
  EXPECT_EQ(local.status().code(), absl::StatusCode::kResourceExhausted) << local.status();
  EXPECT_NE(local.status().message().find("backing off"), std::string::npos) << local.status();
  const absl::Duration left = client::RetryAfter(local.status());
  EXPECT_GT(left, absl::ZeroDuration()) << local.status();
  EXPECT_LE(left, estimate * 1.25 + absl::Milliseconds(1)) << local.status();
  EXPECT_EQ(hurried->in_flight(), 0) << "nothing was sent";
  overload.Drain();
  absl::SleepFor(left);
  auto retried = hurried->Step(Views(episode_[0]));
  ASSERT_TRUE(retried.ok()) << retried.status();
  EXPECT_EQ(retried->step, 0);
  EXPECT_TRUE(hurried->Close().ok());
}

TEST_F(SessionClientTest, ReopensAfterAServerRestartAndSaysTheEpisodeRestarted) {
  const int port = server_->port();
  auto c = Connect(Address(*server_));
  auto session = c->OpenSession(Config());
  ASSERT_TRUE(session.ok()) << session.status();
  for (int t = 0; t < 3; ++t) ASSERT_TRUE((*session)->Step(Views(episode_[t])).ok());
  server_.reset();  // the server goes away...
  StartServer(&server_, port);  // ...and comes back on the same port
  auto r = (*session)->Step(Views(episode_[3]));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_TRUE(r->episode_restarted);
  EXPECT_EQ(r->step, 0);  // a new episode on the new stream
  EXPECT_EQ((*session)->reconnects(), 1);
  auto next = (*session)->Step(Views(episode_[4]));
  ASSERT_TRUE(next.ok()) << next.status();
  EXPECT_FALSE(next->episode_restarted);
  EXPECT_EQ(next->step, 1);
}

// A server whose handshake takes longer than a reconnect backoff (a WAN
// link, TLS, a loaded machine) is still reached: the client's connection
// attempts are not cut at its 100 ms backoff.
TEST_F(SessionClientTest, ASlowHandshakeStillConnects) {
  SlowHandshakeRelay relay(server_->port(), std::chrono::milliseconds(600));
  auto c = Connect(absl::StrCat("127.0.0.1:", relay.port()));
  ASSERT_NE(c, nullptr);
  auto session = c->OpenSession(Config());
  ASSERT_TRUE(session.ok()) << session.status();
  auto r = (*session)->Step(Views(episode_[0]));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->step, 0);
  EXPECT_TRUE((*session)->Close().ok());
}

TEST_F(SessionClientTest, WithoutReconnectABrokenStreamIsAnError) {
  const int port = server_->port();
  auto c = Connect(Address(*server_));
  client::SessionConfig config = Config();
  config.reconnect = false;
  auto session = c->OpenSession(config);
  ASSERT_TRUE(session.ok()) << session.status();
  ASSERT_TRUE((*session)->Step(Views(episode_[0])).ok());
  server_.reset();
  StartServer(&server_, port);
  auto r = (*session)->Step(Views(episode_[1]));
  EXPECT_FALSE(r.ok());
  EXPECT_EQ((*session)->reconnects(), 0);
}

TEST_F(SessionClientTest, ErrorsCarryTheServersCode) {
  auto c = Connect(Address(*server_));
  client::SessionConfig unknown = Config();
  unknown.model = "no_such_model";
  EXPECT_EQ(c->OpenSession(unknown).status().code(), absl::StatusCode::kNotFound);
  client::SessionConfig version = Config();
  version.version = 9;
  EXPECT_EQ(c->OpenSession(version).status().code(), absl::StatusCode::kNotFound);
  client::SessionConfig cameras = Config();
  cameras.cameras = {"front", "side"};
  EXPECT_EQ(c->OpenSession(cameras).status().code(), absl::StatusCode::kInvalidArgument);

  auto session = c->OpenSession(Config());
  ASSERT_TRUE(session.ok());
  // Wrong size and wrong camera count are refused before anything is sent;
  // the session goes on.
  cv::Mat big(kSize * 2, kSize * 2, CV_8UC3, cv::Scalar(1, 2, 3));
  std::vector<ImageView> wrong_size = {{big.data, big.rows, big.cols}, {big.data, big.rows, big.cols}};
  EXPECT_EQ((*session)->Step(wrong_size).status().code(), absl::StatusCode::kInvalidArgument);
  std::vector<ImageView> one = Views(episode_[0]);
  one.pop_back();
  EXPECT_EQ((*session)->Step(one).status().code(), absl::StatusCode::kInvalidArgument);
  std::vector<ImageView> null_data = Views(episode_[0]);
  null_data[0].data = nullptr;
  EXPECT_EQ((*session)->Step(null_data).status().code(), absl::StatusCode::kInvalidArgument);
  // A camera the server does not know: the server's in-stream error, the
  // step not counted.
  std::vector<ImageView> named = Views(episode_[0]);
  named[0].camera = "front";
  named[1].camera = "side";
  EXPECT_EQ((*session)->Step(named).status().code(), absl::StatusCode::kInvalidArgument);
  auto ok = (*session)->Step(Views(episode_[0]));
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->step, 0);

  auto unreachable = Connect("127.0.0.1:1");
  EXPECT_EQ(unreachable->OpenSession(Config()).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(unreachable->CheckHealth().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(client::Client::Connect("", {}).status().code(), absl::StatusCode::kInvalidArgument);
  client::Options bad;
  bad.load_balancing = "random";
  EXPECT_EQ(client::Client::Connect("127.0.0.1:1", bad).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(SessionClientTest, UnaryCallsAgreeWithTheStream) {
  auto c = Connect(Address(*server_));
  const std::vector<StepReply> streamed = Unpipelined(*c);
  std::vector<std::vector<ImageView>> steps;
  for (const StepFrames& step : episode_) steps.push_back(Views(step));
  auto episodes = c->ScoreEpisodes(Config(), {steps});
  ASSERT_TRUE(episodes.ok()) << episodes.status();
  ASSERT_EQ(episodes->size(), 1u);
  ASSERT_EQ((*episodes)[0].size(), streamed.size());
  for (size_t t = 0; t < streamed.size(); ++t) {
    EXPECT_NEAR((*episodes)[0][t].raw_reward, streamed[t].raw_reward, 1e-5) << "step " << t;
  }
  // InferSubtask of the first 4 steps = the stream's step 3.
  auto inferred = c->InferSubtask(Config(), {steps.begin(), steps.begin() + 4});
  ASSERT_TRUE(inferred.ok()) << inferred.status();
  EXPECT_EQ(inferred->subtask, streamed[3].subtask);
  EXPECT_NEAR(inferred->raw_reward, streamed[3].raw_reward, 1e-5);

  auto models = c->ListModels();
  ASSERT_TRUE(models.ok()) << models.status();
  ASSERT_EQ(models->size(), 1u);
  EXPECT_EQ((*models)[0].name, "tiny");
  EXPECT_EQ((*models)[0].ready_versions, (std::vector<int64_t>{1}));
  EXPECT_TRUE(c->CheckHealth().ok());
  EXPECT_TRUE(c->CheckHealth("reds.v1.RewardService").ok());
  EXPECT_FALSE(c->CheckHealth("no.such.Service").ok());
  client::SessionConfig unknown = Config();
  unknown.model = "nope";
  EXPECT_EQ(c->ScoreEpisodes(unknown, {steps}).status().code(), absl::StatusCode::kNotFound);
}

// The reference for a candidate: a new session sent `history`, then the
// candidate's steps.
std::vector<StepReply> Continued(client::Client& c, const client::SessionConfig& config,
                                 const std::vector<StepFrames>& history,
                                 const std::vector<std::vector<ImageView>>& candidate) {
  auto session = c.OpenSession(config);
  EXPECT_TRUE(session.ok()) << session.status();
  if (!session.ok()) return {};
  for (const StepFrames& step : history) EXPECT_TRUE((*session)->Step(Views(step)).ok());
  std::vector<StepReply> out;
  for (const auto& step : candidate) {
    auto r = (*session)->Step(step);
    EXPECT_TRUE(r.ok()) << r.status();
    if (r.ok()) out.push_back(*r);
  }
  return out;
}

TEST_F(SessionClientTest, CandidatesAreScoredAsForksOfTheSession) {
  auto c = Connect(Address(*server_));
  for (bool monotonic : {false, true}) {
    SCOPED_TRACE(monotonic ? "monotonic" : "argmax");
    client::SessionConfig config = Config();
    config.monotonic = monotonic;
    auto session = c->OpenSession(config);
    ASSERT_TRUE(session.ok()) << session.status();
    const std::vector<StepFrames> history(episode_.begin(), episode_.begin() + 6);
    for (const StepFrames& step : history) ASSERT_TRUE((*session)->Step(Views(step)).ok());
    std::vector<std::vector<StepFrames>> frames = {RandomEpisode(3, 2, kSize, 31),
                                                   RandomEpisode(1, 2, kSize, 32),
                                                   RandomEpisode(5, 2, kSize, 33)};
    const auto candidates = EpisodeViews(frames);
    auto scored = (*session)->ScoreCandidates(candidates);
    ASSERT_TRUE(scored.ok()) << scored.status();
    ASSERT_EQ(scored->size(), 3u);
    for (size_t k = 0; k < candidates.size(); ++k) {
      const std::vector<StepReply> expected = Continued(*c, config, history, candidates[k]);
      ASSERT_EQ((*scored)[k].size(), expected.size()) << "candidate " << k;
      for (size_t j = 0; j < expected.size(); ++j) {
        EXPECT_EQ((*scored)[k][j].step, static_cast<int64_t>(6 + j));
        EXPECT_NEAR((*scored)[k][j].raw_reward, expected[j].raw_reward, 1e-5)
            << "candidate " << k << " step " << j;
        EXPECT_EQ((*scored)[k][j].subtask, expected[j].subtask);
        EXPECT_EQ((*scored)[k][j].model_version, 1);
      }
    }
    // Refused candidates are answered in the stream and change nothing.
    EXPECT_EQ((*session)->ScoreCandidates({candidates[0], {}}).status().code(),
              absl::StatusCode::kInvalidArgument);
    cv::Mat small(8, 8, CV_8UC3, cv::Scalar(1, 2, 3));
    std::vector<std::vector<ImageView>> bad = candidates[2];
    bad[3][1] = ImageView(small.data, 8, 8, small.step[0]);
    auto refused = (*session)->ScoreCandidates({candidates[0], bad});
    EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(refused.status().message()), testing::HasSubstr("candidate 1 step 3"));
    // The episode goes on at step 6, as if no candidate had been scored.
    auto next = (*session)->Step(Views(episode_[6]));
    ASSERT_TRUE(next.ok()) << next.status();
    EXPECT_EQ(next->step, 6);
    const auto reference = Continued(*c, config, history, {Views(episode_[6])});
    ASSERT_EQ(reference.size(), 1u);
    EXPECT_NEAR(next->raw_reward, reference[0].raw_reward, 1e-5);
    EXPECT_TRUE((*session)->Close().ok());
  }
}

TEST_F(SessionClientTest, CandidatesHaveBoundsAndSplitAtTheMessageLimit) {
  StopServer();
  ServerOptions options = testing_util::TestServerOptions(models_);
  options.grace_period = absl::ZeroDuration();
  options.max_message_bytes = 64 << 10;
  options.limits.max_candidates = 12;
  options.limits.max_unary_steps = 40;
  ServerTest::StartServer(options);
  client::Options small;
  small.max_message_bytes = 64 << 10;
  auto c = Connect(Address(*server_), small);
  client::SessionConfig config = Config(/*in_flight=*/2);
  auto session = c->OpenSession(config);
  ASSERT_TRUE(session.ok()) << session.status();
  const std::vector<StepFrames> history(episode_.begin(), episode_.begin() + 2);
  for (const StepFrames& step : history) ASSERT_TRUE((*session)->Step(Views(step)).ok());
  // Twelve candidates of four two-camera raw steps: 74 KiB, over the 64 KiB
  // limit, so two requests (each within the candidate and step bounds).
  std::vector<std::vector<StepFrames>> frames;
  for (int k = 0; k < 12; ++k) frames.push_back(RandomEpisode(4, 2, kSize, 40 + k));
  const auto candidates = EpisodeViews(frames);
  auto scored = (*session)->ScoreCandidates(candidates);
  ASSERT_TRUE(scored.ok()) << scored.status();
  ASSERT_EQ(scored->size(), 12u);
  for (size_t k = 0; k < candidates.size(); k += 3) {
    const std::vector<StepReply> expected = Continued(*c, config, history, candidates[k]);
    ASSERT_EQ((*scored)[k].size(), expected.size());
    for (size_t j = 0; j < expected.size(); ++j) {
      EXPECT_NEAR((*scored)[k][j].raw_reward, expected[j].raw_reward, 1e-5)
          << "candidate " << k << " step " << j;
    }
  }
  // Over --max_candidates (13 single steps, one request) and over
  // --max_unary_steps (11 x 4 = 44 steps in one request, with a client that
  // does not split).
  std::vector<std::vector<std::vector<ImageView>>> many(13, {candidates[0][0]});
  auto too_many = (*session)->ScoreCandidates(many);
  EXPECT_EQ(too_many.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(too_many.status().message()), testing::HasSubstr("--max_candidates"));
  StopServer();
  options.max_message_bytes = 16 << 20;
  ServerTest::StartServer(options);
  c = Connect(Address(*server_));
  session = c->OpenSession(config);
  ASSERT_TRUE(session.ok()) << session.status();
  std::vector<std::vector<std::vector<ImageView>>> long_ones(11, candidates[0]);
  auto too_long = (*session)->ScoreCandidates(long_ones);
  EXPECT_EQ(too_long.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(too_long.status().message()), testing::HasSubstr("--max_unary_steps"));
  // A step in flight must be received first.
  ASSERT_TRUE((*session)->Send(Views(episode_[0])).ok());
  EXPECT_EQ((*session)->ScoreCandidates({candidates[0]}).status().code(),
            absl::StatusCode::kFailedPrecondition);
  ASSERT_TRUE((*session)->Receive().ok());
  EXPECT_TRUE((*session)->ScoreCandidates({candidates[0]}).ok());
  ASSERT_TRUE((*session)->Close().ok());
  EXPECT_EQ((*session)->ScoreCandidates({candidates[0]}).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST_F(SessionClientTest, ScoreEpisodesSplitsRequestsAtTheMessageLimit) {
  // Both ends accept 64 KiB messages; ten episodes of 12 two-camera raw steps
  // are about 185 KiB, so one request would be refused.
  StopServer();
  ServerOptions options = testing_util::TestServerOptions(models_);
  options.grace_period = absl::ZeroDuration();
  options.max_message_bytes = 64 << 10;
  ServerTest::StartServer(options);
  client::Options small;
  small.max_message_bytes = 64 << 10;
  auto c = Connect(Address(*server_), small);

  std::vector<std::vector<std::vector<ImageView>>> episodes;
  std::vector<std::vector<StepFrames>> frames;
  for (int e = 0; e < 10; ++e) frames.push_back(RandomEpisode(12, 2, kSize, /*seed=*/10 + e));
  episodes = EpisodeViews(frames);
  auto all = c->ScoreEpisodes(Config(), episodes);
  ASSERT_TRUE(all.ok()) << all.status();
  ASSERT_EQ(all->size(), episodes.size());
  // The same scores as one request per episode, in order, by one version.
  for (size_t e = 0; e < episodes.size(); ++e) {
    auto alone = c->ScoreEpisodes(Config(), {episodes[e]});
    ASSERT_TRUE(alone.ok()) << alone.status();
    ASSERT_EQ((*all)[e].size(), (*alone)[0].size()) << "episode " << e;
    for (size_t t = 0; t < (*all)[e].size(); ++t) {
      EXPECT_NEAR((*all)[e][t].raw_reward, (*alone)[0][t].raw_reward, 1e-5)
          << "episode " << e << " step " << t;
      EXPECT_EQ((*all)[e][t].model_version, 1);
    }
  }
  // One episode larger than the limit on its own is refused as a whole.
  std::vector<std::vector<ImageView>> long_episode;
  for (const auto& episode : episodes) {
    long_episode.insert(long_episode.end(), episode.begin(), episode.end());
  }
  EXPECT_EQ(c->ScoreEpisodes(Config(), {long_episode}).status().code(),
            absl::StatusCode::kResourceExhausted);
}

TEST_F(SessionClientTest, AccessTokensAreSentOnEveryCall) {
  // A server with a token file (NAME SCOPE SHA256): sessions and unary calls
  // need the token; health stays open.
  const std::string tokens = dir_ + "/tokens.txt";
  {
    std::ofstream out(tokens);
    out << "robot score " << Sha256Hex("s3cret-robot-token") << "\n";
  }
  StopServer();
  ServerOptions options = testing_util::TestServerOptions(models_);
  options.grace_period = absl::ZeroDuration();
  options.tokens_file = tokens;
  ServerTest::StartServer(options);

  auto anonymous = Connect(Address(*server_));
  EXPECT_EQ(anonymous->OpenSession(Config()).status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(anonymous->ListModels().status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_TRUE(anonymous->CheckHealth().ok());
  client::Options with_token;
  with_token.access_token = "wrong";
  EXPECT_EQ(Connect(Address(*server_), with_token)->OpenSession(Config()).status().code(),
            absl::StatusCode::kUnauthenticated);
  with_token.access_token = "s3cret-robot-token";
  auto robot = Connect(Address(*server_), with_token);
  auto session = robot->OpenSession(Config());
  ASSERT_TRUE(session.ok()) << session.status();
  auto r = (*session)->Step(Views(episode_[0]));
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_TRUE(robot->ListModels().ok());
}

TEST_F(SessionClientTest, RoundRobinSpreadsSessionsAndFailsOverToTheOtherReplica) {
  // Two replicas over one repository.
  StartServer(&second_, 0);
  client::Options options;
  options.load_balancing = "round_robin";
  auto c = Connect(absl::StrCat("ipv4:", Address(*server_), ",", Address(*second_)), options);
  ASSERT_TRUE(c->CheckHealth().ok());
  std::vector<std::unique_ptr<client::Session>> sessions;
  for (int i = 0; i < 6; ++i) {
    auto s = c->OpenSession(Config());
    ASSERT_TRUE(s.ok()) << s.status();
    ASSERT_TRUE((*s)->Step(Views(episode_[0])).ok());
    sessions.push_back(std::move(*s));
  }
  // Both replicas serve some of them.
  const int64_t on_first = server_->sessions().size();
  const int64_t on_second = second_->sessions().size();
  EXPECT_EQ(on_first + on_second, 6);
  EXPECT_GE(on_first, 1);
  EXPECT_GE(on_second, 1);
  // The first replica dies: its sessions reopen on the second, the others
  // go on untouched.
  server_.reset();
  int restarted = 0;
  for (auto& s : sessions) {
    auto r = s->Step(Views(episode_[1]));
    ASSERT_TRUE(r.ok()) << r.status();
    restarted += r->episode_restarted ? 1 : 0;
    EXPECT_EQ(r->step, r->episode_restarted ? 0 : 1);
  }
  EXPECT_EQ(restarted, on_first);
  EXPECT_EQ(second_->sessions().size(), 6);
}

}  // namespace
}  // namespace reds
