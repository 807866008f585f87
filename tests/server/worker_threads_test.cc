// Where the server's heavy per-request work runs (issue 41, item 2): frame
// decoding and the text encoder (subtask instructions) never run on a gRPC
// callback thread. The server's own threads carry names (thread_pool.h):
// "reds-batcher" (stream steps), "reds-start" (stream starts) and
// "reds-pool" (unary calls, upload messages). An injected frame decoder and
// a servable whose subtask encoding records its thread show where each
// ran; a pipelined stream shows that the hand-offs keep the steps in order.
// No timing is asserted.
#include <algorithm>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "client/frames_opencv.h"
#include "client/lifecycle_client.h"
#include "client/reward_client.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "server/frames.h"
#include "server/model_servable.h"
#include "server/reward_server.h"
#include "server/thread_pool.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {

using testing_util::RandomEpisode;
using testing_util::ToProto;
using testing_util::WriteVersion;

constexpr int kSize = 16;
const std::vector<std::string> kCameras = {"front", "wrist"};
const std::set<std::string> kWorkerThreads = {"reds-batcher", "reds-start", "reds-pool"};

// The names of the threads that did one kind of work, with how often.
class ThreadLog {
 public:
  void Record(const std::string& what) {
    absl::MutexLock lock(&mu_);
    ++threads_[what][CurrentThreadName()];
  }
  std::map<std::string, int> Threads(const std::string& what) const {
    absl::MutexLock lock(&mu_);
    auto it = threads_.find(what);
    return it == threads_.end() ? std::map<std::string, int>() : it->second;
  }
  void Clear() {
    absl::MutexLock lock(&mu_);
    threads_.clear();
  }

 private:
  mutable absl::Mutex mu_;
  std::map<std::string, std::map<std::string, int>> threads_ ABSL_GUARDED_BY(mu_);
};

// A servable that logs the thread of every subtask encoding (the text
// encoder runs there for new instructions).
class RecordingServable : public RewardServable {
 public:
  RecordingServable(std::shared_ptr<const RewardModel> model, std::string manifest_json,
                    ThreadLog* log)
      : RewardServable(std::move(model), std::move(manifest_json)), log_(log) {}
  absl::StatusOr<std::shared_ptr<const Subtasks>> GetSubtasks(
      const std::string& task, const std::vector<std::string>& instructions) const override {
    log_->Record("subtasks");
    return RewardServable::GetSubtasks(task, instructions);
  }

 private:
  ThreadLog* const log_;
};

class RecordingLoader : public ServableLoader {
 public:
  explicit RecordingLoader(ThreadLog* log) : log_(log) {}
  absl::StatusOr<std::shared_ptr<const Servable>> Load(const std::string&, int64_t,
                                                       const std::string& dir) override {
    absl::StatusOr<std::shared_ptr<const RewardModel>> model = RewardModel::Load(dir);
    if (!model.ok()) return model.status();
    return std::shared_ptr<const Servable>(std::make_shared<RecordingServable>(
        *model, ManifestToJson((*model)->manifest()).dump(), log_));
  }

 private:
  ThreadLog* const log_;
};

class WorkerThreadsTest : public testing_util::ServerTest {
 protected:
  WorkerThreadsTest() : ServerTest("worker_threads") {}
  void SetUp() override {
    ServerTest::SetUp();
    WriteVersion(models_, "tiny", 1, /*seed=*/1);
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.data_root = dir_ + "/data";
    options.max_frame_bytes = 1 << 20;
    ThreadLog* log = &log_;
    options.frame_decoder = [log](const v1::Frame& frame, const std::string& camera,
                                  int frame_size, int64_t max_frame_bytes) {
      log->Record("decode");
      return DecodeFrame(frame, camera, frame_size, max_frame_bytes);
    };
    StartServer(options, std::make_unique<RecordingLoader>(&log_));
    if (server_ == nullptr) return;
    ClientOptions client_options;
    client_options.deadline = absl::Seconds(20);
    client_options.stream_deadline = absl::Seconds(60);
    client_ = RewardClient::Connect(Address(), client_options);
    log_.Clear();  // loading ran on the registry's thread
  }
  void TearDown() override {
    client_.reset();
    ServerTest::TearDown();
  }

  // Every thread that did `what` is one of the server's workers, and it ran
  // at least once on `expected`.
  void ExpectOnWorkers(const std::string& what, const std::string& expected) {
    const std::map<std::string, int> threads = log_.Threads(what);
    EXPECT_GT(threads.count(expected), 0u) << what << " never ran on " << expected;
    for (const auto& [name, count] : threads) {
      EXPECT_TRUE(kWorkerThreads.count(name) > 0)
          << what << " ran " << count << " times on thread '" << name
          << "', not a server worker (a gRPC callback thread?)";
    }
  }

  static v1::SessionStart CustomStart() {
    v1::SessionStart start;
    start.mutable_model()->set_name("tiny");
    // Instructions no session used before: the text encoder runs for them.
    start.mutable_task()->add_instructions("open the drawer");
    start.mutable_task()->add_instructions("pull the handle");
    return start;
  }

  ThreadLog log_;
  std::unique_ptr<RewardClient> client_;
};

// reds-server's default --score_threads: half the cores, at least one, and
// the machine's own cores when none are given.
TEST(DefaultScoreThreadsTest, HalfTheCoresAndAtLeastOne) {
  EXPECT_EQ(DefaultScoreThreads(1), 1);
  EXPECT_EQ(DefaultScoreThreads(2), 1);
  EXPECT_EQ(DefaultScoreThreads(3), 1);
  EXPECT_EQ(DefaultScoreThreads(4), 2);
  EXPECT_EQ(DefaultScoreThreads(16), 8);
  const int cores = static_cast<int>(std::thread::hardware_concurrency());
  EXPECT_EQ(DefaultScoreThreads(), std::max(1, cores / 2));
}

TEST_F(WorkerThreadsTest, ScoreStreamDecodesAndEncodesInstructionsOnWorkers) {
  auto stream = client_->OpenScoreStream(CustomStart());
  ASSERT_TRUE(stream.ok()) << stream.status();
  const std::vector<StepFrames> episode = RandomEpisode(5, 2, kSize, /*seed=*/3);
  for (size_t t = 0; t < episode.size(); ++t) {
    // PNG frames (decoded) and raw frames (wrapped) alternately.
    auto result = (*stream)->Step(ToProto(episode[t], kCameras, /*named=*/true, /*png=*/t % 2 == 0));
    ASSERT_TRUE(result.ok()) << result.status();
    EXPECT_EQ(result->step_index(), static_cast<int64_t>(t));
  }
  ASSERT_TRUE((*stream)->Reset().ok());
  auto after_reset = (*stream)->Step(ToProto(episode[0], kCameras, true, /*png=*/true));
  ASSERT_TRUE(after_reset.ok()) << after_reset.status();
  // A frame that cannot be decoded is answered in the stream, from a worker.
  v1::StepFrames bad = ToProto(episode[1], kCameras, true);
  bad.mutable_frames(0)->set_encoded("not an image");
  EXPECT_EQ((*stream)->Step(bad).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE((*stream)->Close().ok());

  ExpectOnWorkers("decode", "reds-batcher");
  ExpectOnWorkers("subtasks", "reds-start");
}

TEST_F(WorkerThreadsTest, PipelinedStepsAreAnsweredInOrder) {
  auto stub = v1::RewardService::NewStub(client_->channel());
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = stub->Score(&context);
  v1::ScoreRequest start;
  *start.mutable_start() = CustomStart();
  ASSERT_TRUE(stream->Write(start));
  // Every step is sent before any answer is read.
  constexpr int kSteps = 8;
  const std::vector<StepFrames> episode = RandomEpisode(kSteps, 2, kSize, /*seed=*/4);
  for (int t = 0; t < kSteps; ++t) {
    v1::ScoreRequest step;
    step.mutable_step()->set_step_index(t);
    *step.mutable_step()->mutable_frames() = ToProto(episode[t], kCameras, true, /*png=*/t % 2 == 1);
    ASSERT_TRUE(stream->Write(step));
  }
  ASSERT_TRUE(stream->WritesDone());
  v1::ScoreResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_started()) << response.DebugString();
  for (int t = 0; t < kSteps; ++t) {
    ASSERT_TRUE(stream->Read(&response)) << "step " << t;
    ASSERT_TRUE(response.has_step()) << "step " << t << ": " << response.DebugString();
    EXPECT_EQ(response.step().step_index(), t);
  }
  EXPECT_FALSE(stream->Read(&response));
  EXPECT_TRUE(stream->Finish().ok());
  ExpectOnWorkers("decode", "reds-batcher");
  ExpectOnWorkers("subtasks", "reds-start");
}

TEST_F(WorkerThreadsTest, UnaryCallsAndUploadsDecodeOnWorkers) {
  const std::vector<StepFrames> episode = RandomEpisode(3, 2, kSize, /*seed=*/5);
  v1::ScoreEpisodeRequest request;
  request.mutable_model()->set_name("tiny");
  request.mutable_task()->add_instructions("a new instruction");
  v1::Episode* scored_episode = request.add_episodes();
  for (const StepFrames& step : episode) {
    *scored_episode->add_steps() = ToProto(step, kCameras, true, /*png=*/true);
  }
  auto scored = client_->ScoreEpisode(request);
  ASSERT_TRUE(scored.ok()) << scored.status();

  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  infer.mutable_task()->add_instructions("another new instruction");
  *infer.add_frames() = ToProto(episode[0], kCameras, true, /*png=*/true);
  auto inferred = client_->InferSubtask(infer);
  ASSERT_TRUE(inferred.ok()) << inferred.status();
  ExpectOnWorkers("subtasks", "reds-pool");

  ClientOptions options;
  options.deadline = absl::Seconds(20);
  auto lifecycle = LifecycleClient::Create(client_->channel(), options);
  auto upload = lifecycle->BeginUpload("demos");
  ASSERT_TRUE(upload.ok()) << upload.status();
  v1::EpisodeHeader header;
  header.set_task("stack");
  header.add_instructions("reach");
  header.add_instructions("stack");
  for (const std::string& camera : kCameras) header.add_cameras(camera);
  header.set_num_steps(static_cast<int>(episode.size()));
  for (size_t t = 0; t < episode.size(); ++t) header.add_labels(t < 2 ? 0 : 1);
  header.set_success(true);
  std::vector<v1::StepFrames> steps;
  for (const StepFrames& step : episode) steps.push_back(ToProto(step, kCameras, true, true));
  ASSERT_TRUE((*upload)->AddEpisode(header, steps).ok());
  auto summary = (*upload)->Commit();
  ASSERT_TRUE(summary.ok()) << summary.status();
  EXPECT_EQ(summary->episodes(), 1);
  ExpectOnWorkers("decode", "reds-pool");
}

}  // namespace
}  // namespace reds
