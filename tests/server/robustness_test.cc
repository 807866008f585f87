// Hostile input and faults against a real RewardServer on 127.0.0.1 (issue
// 12, parts 1 and 2): request strings of any length get short statuses with
// the exact code and leave the connection up; instruction, episode and step
// limits; a path-like name is answered with itself; the drain rule; and a
// model that throws in the middle of a batch (a TorchScript encoder that
// raises on "poisoned" frames): that batch's steps get INTERNAL in their
// streams, everything else goes on, and a session after a failed step scores
// as if the step had never been sent.
#include <torch/script.h>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <filesystem>
#include <thread>

#include "absl/synchronization/notification.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "gtest/gtest.h"
#include "model/names.h"
#include "server/limits.h"
#include "server/metrics.h"
#include "server/reward_server.h"
#include "server/status_util.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {
namespace fs = std::filesystem;
using testing_util::Start;
using testing_util::ToProto;

constexpr int kSize = 16;
const std::vector<std::string> kCameras = {"front", "wrist"};

// Writes <root>/poison/1: the tiny manifest with a TorchScript encoder that
// raises (torch::jit::JITException, a std::runtime_error) on any frame with
// a pure white pixel.
void WritePoisonModel(const std::string& root) {
  const std::string encoder = (fs::path(root) / "poison_encoder.pt").string();
  torch::manual_seed(5);
  torch::jit::Module m("Poison");
  m.register_parameter("w", torch::randn({3 * kSize * kSize, 12}) * 0.05, false);
  m.define(R"JIT(
def forward(self, x):
    assert bool(torch.max(x) <= 0.99), "poisoned frame"
    return torch.matmul(x.flatten(1), self.w)
)JIT");
  m.save(encoder);
  ModelManifest manifest = testing_util::TinyManifest();
  manifest.architecture.encoder = "torchscript";
  manifest.architecture.encoder_path = encoder;
  manifest.architecture.encoder_input_size = kSize;
  manifest.architecture.encoder_normalisation = "none";
  testing_util::WriteVersion(root, "poison", 1, 1, manifest);
}

// Random frames below the poison level (at most 229), and a poisoned copy.
std::vector<StepFrames> CleanEpisode(int steps, uint32_t seed) {
  std::vector<StepFrames> frames = testing_util::RandomEpisode(steps, 2, kSize, seed);
  for (StepFrames& step : frames) {
    for (cv::Mat& m : step) {
      cv::Mat scaled;
      m.convertTo(scaled, -1, 0.9);
      m = scaled;
    }
  }
  return frames;
}
StepFrames Poisoned(const StepFrames& clean) {
  StepFrames out;
  for (const cv::Mat& m : clean) out.push_back(m.clone());
  out[0].at<cv::Vec3b>(5, 5) = cv::Vec3b(255, 255, 255);
  return out;
}

class RobustnessTest : public testing_util::ServerTest {
 protected:
  RobustnessTest() : ServerTest("reds_robust") {}
  void SetUp() override {
    ServerTest::SetUp();
    testing_util::WriteVersion(models_, "tiny", 1, /*seed=*/1);
  }
  void TearDown() override {
    client_.reset();
    ServerTest::TearDown();
  }

  ServerOptions Options() override {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.sessions.idle_timeout = absl::Seconds(60);
    options.max_frame_bytes = 4096;
    options.max_message_bytes = 4 << 20;  // room for a 1 MB instruction
    options.grace_period = absl::Seconds(5);
    return options;
  }
  // The server and a client of it.
  void StartServer(const ServerOptions& options) {
    ServerTest::StartServer(options);
    if (server_ == nullptr) return;
    ClientOptions client;
    client.deadline = absl::Seconds(30);
    client.stream_deadline = absl::Seconds(120);
    client_ = RewardClient::Connect(Address(), client);
  }
  void StartServer() { StartServer(Options()); }
  RewardClient& Client() { return *client_; }

  std::unique_ptr<RewardClient> client_;
};

// The code is `code` and the message short (a few hundred bytes at most).
void ExpectShort(const absl::Status& status, absl::StatusCode code, const std::string& what) {
  EXPECT_EQ(status.code(), code) << what << ": " << status.ToString().substr(0, 300);
  EXPECT_LT(status.message().size(), 512u) << what;
}

// ------------------------------- limits -----------------------------------

TEST_F(RobustnessTest, LongRequestStringsGetShortStatusesAndTheConnectionSurvives) {
  StartServer();
  const auto frames = CleanEpisode(3, 1);
  // A stream on the same channel that must outlive every bad request.
  auto survivor = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(survivor.ok()) << survivor.status();
  ASSERT_TRUE((*survivor)->Step(ToProto(frames[0], kCameras, true)).ok());

  const std::string huge(20000, 'x');
  auto open = [&](const v1::SessionStart& start) {
    return Client().OpenScoreStream(start).status();
  };
  ExpectShort(open(Start(huge)), absl::StatusCode::kInvalidArgument, "long model name");
  ExpectShort(open(Start(std::string(kMaxNameLength, 'm'))), absl::StatusCode::kNotFound,
              "unknown model of the longest valid name");
  v1::SessionStart label = Start("tiny");
  label.mutable_model()->set_label(huge);
  ExpectShort(open(label), absl::StatusCode::kInvalidArgument, "long label");
  v1::SessionStart task = Start("tiny");
  task.mutable_task()->set_task(huge);
  ExpectShort(open(task), absl::StatusCode::kInvalidArgument, "long task");
  task.mutable_task()->set_task(std::string(kMaxTaskNameBytes, 't'));
  ExpectShort(open(task), absl::StatusCode::kNotFound, "unknown task of the longest name");
  v1::SessionStart cameras = Start("tiny");
  cameras.add_cameras(huge);
  cameras.add_cameras("front");
  ExpectShort(open(cameras), absl::StatusCode::kInvalidArgument, "long camera");
  v1::SessionStart routing = Start("tiny");
  routing.set_routing_key(huge);
  ExpectShort(open(routing), absl::StatusCode::kInvalidArgument, "long routing key");
  ExpectShort(Client().GetModel(huge).status(), absl::StatusCode::kInvalidArgument, "GetModel");
  ExpectShort(Client().GetModel("nope").status(), absl::StatusCode::kNotFound, "GetModel nope");
  v1::ScoreEpisodeRequest episode;
  episode.mutable_model()->set_name(huge);
  *episode.add_episodes()->add_steps() = ToProto(frames[0], kCameras, true);
  ExpectShort(Client().ScoreEpisode(episode).status(), absl::StatusCode::kInvalidArgument,
              "ScoreEpisode");
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  infer.mutable_task()->set_task(huge);
  *infer.add_frames() = ToProto(frames[0], kCameras, true);
  ExpectShort(Client().InferSubtask(infer).status(), absl::StatusCode::kInvalidArgument,
              "InferSubtask");
  // An unknown camera in a step: an in-stream error, short, the stream open.
  v1::StepFrames renamed = ToProto(frames[1], kCameras, true);
  renamed.mutable_frames(1)->set_camera(huge);
  ExpectShort((*survivor)->Step(renamed).status(), absl::StatusCode::kInvalidArgument,
              "unknown camera in a step");
  EXPECT_FALSE((*survivor)->finished());

  // The connection was never torn down: the survivor goes on.
  for (size_t t = 1; t < frames.size(); ++t) {
    auto r = (*survivor)->Step(ToProto(frames[t], kCameras, true));
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->step_index(), static_cast<int64_t>(t));
  }
  EXPECT_TRUE((*survivor)->Close().ok());
}

TEST_F(RobustnessTest, InstructionCountAndLengthAreBounded) {
  StartServer();
  auto open = [&](const v1::SessionStart& start) { return Client().OpenScoreStream(start); };
  v1::SessionStart many = Start("tiny");
  for (int i = 0; i < 10000; ++i) many.mutable_task()->add_instructions("reach");
  ExpectShort(open(many).status(), absl::StatusCode::kResourceExhausted, "10,000 instructions");
  v1::SessionStart big = Start("tiny");
  big.mutable_task()->add_instructions("reach");
  big.mutable_task()->add_instructions(std::string(1 << 20, 'i'));  // 1 MB
  ExpectShort(open(big).status(), absl::StatusCode::kInvalidArgument, "a 1 MB instruction");
  // At the limits (16 instructions of 512 bytes) a session opens and its
  // SessionStarted echoes them; one more of either is refused.
  v1::SessionStart at_limit = Start("tiny");
  for (int i = 0; i < 16; ++i) {
    at_limit.mutable_task()->add_instructions(std::string(511, 'a') + static_cast<char>('a' + i));
  }
  auto ok = open(at_limit);
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ((*ok)->started().instructions_size(), 16);
  EXPECT_TRUE((*ok)->Close().ok());
  v1::SessionStart over = at_limit;
  over.mutable_task()->add_instructions("seventeenth");
  ExpectShort(open(over).status(), absl::StatusCode::kResourceExhausted, "17 instructions");
  over = at_limit;
  over.mutable_task()->set_instructions(3, std::string(513, 'a'));
  ExpectShort(open(over).status(), absl::StatusCode::kInvalidArgument, "513 bytes");
  // The unary calls share the rule.
  v1::ScoreEpisodeRequest episode;
  episode.mutable_model()->set_name("tiny");
  *episode.mutable_task() = many.task();
  *episode.add_episodes()->add_steps() = ToProto(CleanEpisode(1, 2)[0], kCameras, true);
  ExpectShort(Client().ScoreEpisode(episode).status(), absl::StatusCode::kResourceExhausted,
              "ScoreEpisode instructions");
}

TEST_F(RobustnessTest, EpisodesAndStepsPerUnaryCallAreBounded) {
  ServerOptions options = Options();
  options.limits.max_episodes = 2;
  options.limits.max_unary_steps = 5;
  StartServer(options);
  const auto frames = CleanEpisode(3, 3);
  auto request = [&](int episodes, int steps) {
    v1::ScoreEpisodeRequest r;
    r.mutable_model()->set_name("tiny");
    for (int e = 0; e < episodes; ++e) {
      v1::Episode* episode = r.add_episodes();
      for (int t = 0; t < steps; ++t) {
        *episode->add_steps() = ToProto(frames[static_cast<size_t>(t)], kCameras, true);
      }
    }
    return r;
  };
  absl::Status episodes = Client().ScoreEpisode(request(3, 1)).status();
  ExpectShort(episodes, absl::StatusCode::kResourceExhausted, "3 episodes");
  EXPECT_NE(episodes.message().find("--max_episodes"), std::string::npos) << episodes;
  absl::Status steps = Client().ScoreEpisode(request(2, 3)).status();
  ExpectShort(steps, absl::StatusCode::kResourceExhausted, "6 steps");
  EXPECT_NE(steps.message().find("--max_unary_steps"), std::string::npos) << steps;
  auto fits = Client().ScoreEpisode(request(2, 2));
  ASSERT_TRUE(fits.ok()) << fits.status();
  EXPECT_EQ(fits->episodes_size(), 2);
  v1::ScoreEpisodeRequest batch = request(1, 1);
  batch.set_batch_size(kMaxEpisodeBatch + 1);
  ExpectShort(Client().ScoreEpisode(batch).status(), absl::StatusCode::kInvalidArgument,
              "batch_size");
}

TEST_F(RobustnessTest, APathLikeModelNameIsAnsweredWithItsOwnName) {
  StartServer();
  absl::Status stream = Client().OpenScoreStream(Start("/etc/passwd")).status();
  EXPECT_EQ(stream.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(stream.message().find("model name '/etc/passwd'"), std::string::npos) << stream;
  absl::Status get = Client().GetModel("/srv/models/tiny").status();
  EXPECT_EQ(get.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(get.message().find("'/srv/models/tiny'"), std::string::npos) << get;
  v1::SessionStart task = Start("tiny");
  task.mutable_task()->set_task("/home/robot/task");
  absl::Status unknown = Client().OpenScoreStream(task).status();
  EXPECT_EQ(unknown.code(), absl::StatusCode::kNotFound);
  EXPECT_NE(unknown.message().find("'/home/robot/task'"), std::string::npos) << unknown;
  // The server's own paths are still scrubbed.
  fs::create_directories(fs::path(models_) / "tiny" / "2");
  std::ofstream(fs::path(models_) / "tiny" / "2" / "manifest.json") << "{ not json";
  ASSERT_TRUE(server_->registry().PollNow().ok());
  absl::Status failed = Client().OpenScoreStream(Start("tiny", 2)).status();
  EXPECT_EQ(failed.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(failed.message().find(models_), std::string::npos) << failed;
}

// ------------------------------- drain ------------------------------------

// The rule (docs/SERVER.md, "Graceful shutdown"): during a drain every
// reds.v1 call that starts gets UNAVAILABLE — new Score streams, the unary
// scoring calls and ModelService too — health answers NOT_SERVING, and only
// the Score streams already open go on.
TEST_F(RobustnessTest, DuringADrainEveryNewCallIsUnavailableAndOpenStreamsGoOn) {
  StartServer();
  const auto frames = CleanEpisode(4, 4);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  ASSERT_TRUE((*stream)->Step(ToProto(frames[0], kCameras, true)).ok());
  ClientOptions health_options;
  EXPECT_TRUE(CheckHealth(Client().channel(), health_options, "").ok());
  absl::Notification done;
  std::thread shutdown([&] {
    server_->Shutdown(absl::Seconds(30));
    done.Notify();
  });
  const absl::Time deadline = absl::Now() + absl::Seconds(10);
  while (!server_->sessions().draining() && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(2));
  }
  ASSERT_TRUE(server_->sessions().draining());
  for (const char* service : {"", "reds.v1.RewardService", "reds.v1.ModelService"}) {
    EXPECT_EQ(CheckHealth(Client().channel(), health_options, service).code(),
              absl::StatusCode::kUnavailable)
        << service;
  }
  EXPECT_EQ(Client().ListModels().status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(Client().GetModel("tiny").status().code(), absl::StatusCode::kUnavailable);
  v1::ScoreEpisodeRequest episode;
  episode.mutable_model()->set_name("tiny");
  *episode.add_episodes()->add_steps() = ToProto(frames[0], kCameras, true);
  EXPECT_EQ(Client().ScoreEpisode(episode).status().code(), absl::StatusCode::kUnavailable);
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  *infer.add_frames() = ToProto(frames[0], kCameras, true);
  EXPECT_EQ(Client().InferSubtask(infer).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(Client().OpenScoreStream(Start("tiny")).status().code(),
            absl::StatusCode::kUnavailable);
  // The open stream keeps stepping, and resetting.
  for (size_t t = 1; t < frames.size(); ++t) {
    auto r = (*stream)->Step(ToProto(frames[t], kCameras, true));
    EXPECT_TRUE(r.ok()) << r.status();
  }
  EXPECT_TRUE((*stream)->Reset().ok());
  EXPECT_TRUE((*stream)->Step(ToProto(frames[0], kCameras, true)).ok());
  EXPECT_FALSE(done.HasBeenNotified());
  EXPECT_TRUE((*stream)->Close().ok());
  EXPECT_TRUE(done.WaitForNotificationWithTimeout(absl::Seconds(20)));
  shutdown.join();
}

// ---------------------------- a throwing model ----------------------------

// Scores of `frames` by a stream session alone on the version folder.
std::vector<StepScore> LibraryScores(const std::string& dir, const std::vector<StepFrames>& frames) {
  auto model = RewardModel::Load(dir);
  EXPECT_TRUE(model.ok()) << model.status();
  auto session = StreamSession::Create(*model, *(*model)->TaskSubtasks("stack"));
  std::vector<StepScore> out;
  for (const StepFrames& f : frames) {
    auto s = session->Step(f);
    EXPECT_TRUE(s.ok()) << s.status();
    out.push_back(s.ok() ? *s : StepScore());
  }
  return out;
}

void ExpectNear(const std::vector<v1::StepResult>& got, const std::vector<StepScore>& want,
                const std::string& who) {
  ASSERT_EQ(got.size(), want.size()) << who;
  for (size_t t = 0; t < got.size(); ++t) {
    EXPECT_EQ(got[t].step_index(), static_cast<int64_t>(t)) << who;
    EXPECT_NEAR(got[t].raw_reward(), want[t].reward, 1e-5) << who << " step " << t;
    EXPECT_EQ(got[t].subtask(), want[t].subtask) << who << " step " << t;
    ASSERT_EQ(got[t].similarity_size(), static_cast<int>(want[t].similarity.size()));
    for (size_t k = 0; k < want[t].similarity.size(); ++k) {
      EXPECT_NEAR(got[t].similarity(static_cast<int>(k)), want[t].similarity[k], 1e-5) << who;
    }
  }
}

TEST_F(RobustnessTest, AModelThatThrowsMidBatchFailsThatBatchOnly) {
  WritePoisonModel(models_);
  ServerOptions options = Options();
  // A batch waits (up to 2 s) for a step of every open session of the
  // version, so the two poison sessions' steps always share one batch.
  options.batcher.max_queue_delay = absl::Seconds(2);
  StartServer(options);
  const auto a = CleanEpisode(5, 11), b = CleanEpisode(5, 12), c = CleanEpisode(5, 13);
  auto session_a = Client().OpenScoreStream(Start("poison"));
  auto session_b = Client().OpenScoreStream(Start("poison"));
  auto session_c = Client().OpenScoreStream(Start("tiny"));  // another model: its own batches
  ASSERT_TRUE(session_a.ok() && session_b.ok() && session_c.ok());
  ScoreStream& stream_a = **session_a;
  ScoreStream& stream_b = **session_b;
  // Both poison sessions step at once (they batch together).
  auto step_both = [&](const StepFrames& fa, const StepFrames& fb) {
    absl::StatusOr<v1::StepResult> ra, rb;
    std::thread other([&] { rb = stream_b.Step(ToProto(fb, kCameras, true)); });
    ra = stream_a.Step(ToProto(fa, kCameras, true));
    other.join();
    return std::make_pair(ra, rb);
  };
  std::vector<v1::StepResult> got_a, got_b, got_c;
  for (size_t t = 0; t < a.size(); ++t) {
    if (t == 0 || t == 2) {
      // a's step is poisoned: the encoder throws in the batch of a and b.
      auto [ra, rb] = step_both(Poisoned(a[t]), b[t]);
      EXPECT_EQ(ra.status().code(), absl::StatusCode::kInternal) << ra.status();
      EXPECT_EQ(rb.status().code(), absl::StatusCode::kInternal) << rb.status();
      EXPECT_NE(ra.status().message().find("poisoned frame"), std::string::npos) << ra.status();
      EXPECT_FALSE(stream_a.finished());
      EXPECT_FALSE(stream_b.finished());
      // The other model's session and the server go on meanwhile.
      auto list = Client().ListModels();
      EXPECT_TRUE(list.ok()) << list.status();
    }
    // The step is not consumed: sent again (clean), it scores.
    auto [ra, rb] = step_both(a[t], b[t]);
    ASSERT_TRUE(ra.ok()) << ra.status();
    ASSERT_TRUE(rb.ok()) << rb.status();
    EXPECT_EQ(ra->timing().batch_size(), 2);
    got_a.push_back(*ra);
    got_b.push_back(*rb);
    auto rc = (*session_c)->Step(ToProto(c[t], kCameras, true));
    ASSERT_TRUE(rc.ok()) << rc.status();
    got_c.push_back(*rc);
  }
  // Each session scored as if the failed steps had never been sent.
  const std::string poison_dir = (fs::path(models_) / "poison" / "1").string();
  ExpectNear(got_a, LibraryScores(poison_dir, a), "session a");
  ExpectNear(got_b, LibraryScores(poison_dir, b), "session b");
  ExpectNear(got_c, LibraryScores((fs::path(models_) / "tiny" / "1").string(), c), "session c");
  EXPECT_TRUE(stream_a.Close().ok());
  EXPECT_TRUE(stream_b.Close().ok());
  EXPECT_TRUE((*session_c)->Close().ok());

  // The unary calls: INTERNAL for the poisoned request, then served again.
  v1::ScoreEpisodeRequest episode;
  episode.mutable_model()->set_name("poison");
  v1::Episode* steps = episode.add_episodes();
  *steps->add_steps() = ToProto(a[0], kCameras, true);
  *steps->add_steps() = ToProto(Poisoned(a[1]), kCameras, true);
  EXPECT_EQ(Client().ScoreEpisode(episode).status().code(), absl::StatusCode::kInternal);
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("poison");
  *infer.add_frames() = ToProto(Poisoned(a[0]), kCameras, true);
  EXPECT_EQ(Client().InferSubtask(infer).status().code(), absl::StatusCode::kInternal);
  *steps->mutable_steps(1) = ToProto(a[1], kCameras, true);
  auto clean = Client().ScoreEpisode(episode);
  ASSERT_TRUE(clean.ok()) << clean.status();
  EXPECT_EQ(clean->episodes(0).steps_size(), 2);
}

// ------------------------- the repository under foot ----------------------

// A version folder removed while a session is pinned to it: the session goes
// on stepping on it (replies still name version 2), the version is gone
// from ListModels, and new sessions get the version that remains. Then the
// whole repository folder vanishes (an unmounted volume): the poll reports
// UNAVAILABLE (and the server logs it), nothing loaded is dropped, and sessions and ListModels go on.
TEST_F(RobustnessTest, AVersionOrTheRepositoryRemovedWhileServingKeepsSessionsGoing) {
  testing_util::WriteVersion(models_, "tiny", 2, /*seed=*/2);
  ServerOptions options = Options();
  options.registry.policy.kind = VersionPolicy::Kind::kAll;
  StartServer(options);
  const auto frames = CleanEpisode(6, 31);
  auto on_two = Client().OpenScoreStream(Start("tiny", 2));
  ASSERT_TRUE(on_two.ok()) << on_two.status();
  auto first = (*on_two)->Step(ToProto(frames[0], kCameras, true));
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->model_version(), 2);

  fs::remove_all(fs::path(models_) / "tiny" / "2");
  ASSERT_TRUE(server_->registry().PollNow().ok());
  for (int t = 1; t < 3; ++t) {
    auto r = (*on_two)->Step(ToProto(frames[static_cast<size_t>(t)], kCameras, true));
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->model_version(), 2);
  }
  auto list = Client().ListModels();
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->models_size(), 1);
  std::vector<int64_t> listed;
  for (const auto& v : list->models(0).versions()) listed.push_back(v.version());
  EXPECT_EQ(listed, std::vector<int64_t>({1}));
  EXPECT_EQ(Client().OpenScoreStream(Start("tiny", 2)).status().code(), absl::StatusCode::kNotFound);
  auto fresh = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(fresh.ok()) << fresh.status();
  auto fresh_step = (*fresh)->Step(ToProto(frames[0], kCameras, true));
  ASSERT_TRUE(fresh_step.ok()) << fresh_step.status();
  EXPECT_EQ(fresh_step->model_version(), 1);

  fs::remove_all(models_);
  EXPECT_EQ(server_->registry().PollNow().code(), absl::StatusCode::kUnavailable);
  for (int t = 3; t < 6; ++t) {
    auto r = (*on_two)->Step(ToProto(frames[static_cast<size_t>(t)], kCameras, true));
    ASSERT_TRUE(r.ok()) << r.status();
  }
  EXPECT_TRUE((*fresh)->Step(ToProto(frames[1], kCameras, true)).ok());
  auto still = Client().ListModels();
  ASSERT_TRUE(still.ok()) << still.status();
  EXPECT_EQ(still->models_size(), 1);
  auto another = Client().OpenScoreStream(Start("tiny"));
  EXPECT_TRUE(another.ok()) << another.status();
  EXPECT_TRUE((*on_two)->Close().ok());
  EXPECT_TRUE((*fresh)->Close().ok());
}

// ------------------------------- overload ---------------------------------

// A step that cannot start within its session's budget is answered without
// a model call: RESOURCE_EXHAUSTED at once when the queue ahead is already
// longer than the budget, DEADLINE_EXCEEDED when the budget runs out while
// it waits. Neither consumes the step (sent again, it scores as step 0), the
// stream stays open, and /metrics counts both.
TEST_F(RobustnessTest, AStepThatCannotStartInItsBudgetIsRefusedUnscored) {
  ServerOptions options = Options();
  options.batcher.max_batch_size = 1;  // one step per model call: a queue forms
  StartServer(options);
  // Every model call takes at least sleep_ms.
  static std::atomic<int> sleep_ms{300};
  sleep_ms = 300;
  SetStreamFaultHookForTesting([](const char* stage) {
    if (std::string(stage) == "encoded") absl::SleepFor(absl::Milliseconds(sleep_ms.load()));
  });
  const auto frames = CleanEpisode(5, 21);
  auto slow = Client().OpenScoreStream(Start("tiny"));  // the server's budget (5 s)
  auto queued = Client().OpenScoreStream(Start("tiny"));
  v1::SessionStart hurried_start = Start("tiny");
  hurried_start.mutable_options()->set_step_timeout_ms(100);
  auto hurried = Client().OpenScoreStream(hurried_start);
  ASSERT_TRUE(slow.ok() && queued.ok() && hurried.ok());
  // The batcher measures the time of a model call (about 300 ms; its
  // estimate is an average of these calls, so at most the longer of the two
  // as the client saw them).
  absl::Duration one_call;
  for (int t = 0; t < 2; ++t) {
    const absl::Time sent = absl::Now();
    ASSERT_TRUE((*slow)->Step(ToProto(frames[t], kCameras, true)).ok());
    one_call = std::max(one_call, absl::Now() - sent);
  }
  // A budget that fits the two calls ahead as measured (about 650 ms on a
  // quiet machine; a loaded one lengthens both).
  v1::SessionStart patient_start = Start("tiny");
  patient_start.mutable_options()->set_step_timeout_ms(
      absl::ToInt64Milliseconds(2 * one_call + absl::Milliseconds(50)));
  auto patient = Client().OpenScoreStream(patient_start);
  ASSERT_TRUE(patient.ok());

  // Refused on arrival: one call runs (about 240 ms left) and one step waits
  // ahead (300 ms): 540 ms predicted against a budget of 100 ms.
  auto run_and_queue = [&](int slow_step, int queued_step, std::thread* a, std::thread* b) {
    *a = std::thread([&, slow_step] {
      EXPECT_TRUE((*slow)->Step(ToProto(frames[slow_step], kCameras, true)).ok());
    });
    absl::SleepFor(absl::Milliseconds(60));
    *b = std::thread([&, queued_step] {
      EXPECT_TRUE((*queued)->Step(ToProto(frames[queued_step], kCameras, true)).ok());
    });
    absl::SleepFor(absl::Milliseconds(20));
  };
  std::thread first, second;
  run_and_queue(2, 0, &first, &second);
  const absl::Time sent = absl::Now();
  auto refused = (*hurried)->Step(ToProto(frames[0], kCameras, true));
  const absl::Duration answered_in = absl::Now() - sent;
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted) << refused.status();
  EXPECT_NE(refused.status().message().find("overloaded"), std::string::npos) << refused.status();
  EXPECT_LT(answered_in, absl::Milliseconds(200)) << "refused only after waiting";
  // With its retry estimate: about 540 ms ahead less the 100 ms budget.
  EXPECT_GE(RetryAfter(refused.status()), absl::Milliseconds(200)) << refused.status();
  // At most the two calls ahead less the budget, as measured beside it (a
  // loaded machine or a sanitizer build lengthens both), not a fixed guess.
  EXPECT_LE(RetryAfter(refused.status()), 2 * one_call) << refused.status() << " one call " << one_call;
  first.join();
  second.join();

  // Dropped in the queue: about 540 ms predicted fits the budget (about 650
  // ms), but the model calls now take 900 ms, so it runs out in the queue.
  sleep_ms = 900;
  run_and_queue(3, 1, &first, &second);
  auto expired = (*patient)->Step(ToProto(frames[0], kCameras, true));
  EXPECT_EQ(expired.status().code(), absl::StatusCode::kDeadlineExceeded) << expired.status();
  EXPECT_NE(expired.status().message().find("not scored"), std::string::npos) << expired.status();
  EXPECT_EQ(RetryAfter(expired.status()), absl::ZeroDuration()) << "no estimate once queued";
  first.join();
  second.join();

  // Idle again: the same steps score as step 0, and the streams are open.
  sleep_ms = 0;
  for (auto* stream : {&hurried, &patient}) {
    EXPECT_FALSE((**stream)->finished());
    auto scored = (**stream)->Step(ToProto(frames[0], kCameras, true));
    ASSERT_TRUE(scored.ok()) << scored.status();
    EXPECT_EQ(scored->step_index(), 0);
  }
  SetStreamFaultHookForTesting(nullptr);
  const std::string metrics = server_->metrics().Render();
  EXPECT_NE(metrics.find("reds_stream_steps_refused_total{reason=\"deadline\"} 1"), std::string::npos)
      << metrics;
  EXPECT_NE(metrics.find("reds_stream_steps_refused_total{reason=\"overload\"} 1"), std::string::npos)
      << metrics;
  for (auto* stream : {&slow, &queued, &hurried, &patient}) EXPECT_TRUE((**stream)->Close().ok());
}

TEST_F(RobustnessTest, ANegativeStepTimeoutIsInvalid) {
  StartServer();
  v1::SessionStart start = Start("tiny");
  start.mutable_options()->set_step_timeout_ms(-1);
  auto stream = Client().OpenScoreStream(start);
  EXPECT_EQ(stream.status().code(), absl::StatusCode::kInvalidArgument) << stream.status();
}

}  // namespace
}  // namespace reds
