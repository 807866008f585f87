// The Score stream's protocol without gRPC (server/scoring.h): start, step
// order, reset, frame errors that keep the stream open, and the request
// preamble shared with the unary calls.
#include "server/scoring.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "server/model_servable.h"
#include "tests/server/server_test_util.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

class ScoreProtocolTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = (fs::path(::testing::TempDir()) / ("scoring_" + std::to_string(::getpid()))).string();
    fs::remove_all(root_);
    testing_util::WriteVersion(root_, "tiny", 1, 1);
    RegistryOptions options;
    options.root = root_;
    options.poll_interval = absl::ZeroDuration();
    auto registry = VersionRegistry::Create(options, std::make_unique<RewardModelLoader>());
    ASSERT_TRUE(registry.ok());
    registry_ = std::move(*registry);
    ASSERT_TRUE(registry_->Start().ok());
  }
  void TearDown() override {
    registry_.reset();
    fs::remove_all(root_);
  }
  v1::StepRequest Step(int64_t index, int cameras = 2) {
    v1::StepRequest step;
    step.set_step_index(index);
    auto frames = testing_util::RandomEpisode(1, cameras, 16, static_cast<uint32_t>(index))[0];
    *step.mutable_frames() = testing_util::ToProto(frames, {"front", "wrist"}, false);
    return step;
  }
  std::string root_;
  std::unique_ptr<VersionRegistry> registry_;
};

TEST_F(ScoreProtocolTest, MessagesFollowTheStreamRules) {
  ScoreProtocol protocol;
  EXPECT_EQ(protocol.CheckStep(Step(0)).code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(protocol.Reset().code(), absl::StatusCode::kFailedPrecondition);
  v1::SessionStart start = testing_util::Start("tiny");
  start.mutable_options()->set_reward_kind(static_cast<v1::RewardKind>(7));
  v1::SessionStarted started;
  EXPECT_EQ(protocol.Start(*registry_, start, 1, 0, absl::Seconds(5), &started).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(protocol.open());
  start = testing_util::Start("tiny");
  ASSERT_TRUE(protocol.Start(*registry_, start, 7, 0, absl::Seconds(5), &started).ok());
  EXPECT_EQ(started.session_id(), "s7");
  EXPECT_EQ(started.model_version(), 1);
  EXPECT_EQ(started.cameras_size(), 2);
  EXPECT_EQ(started.idle_timeout_ms(), 5000);
  EXPECT_EQ(protocol.Start(*registry_, start, 8, 0, absl::Seconds(5), &started).code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(protocol.CheckStep(Step(1)).code(), absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE(protocol.CheckStep(Step(0)).ok());
  // A frame error is answered in the stream; the step is not consumed.
  StepFrames frames;
  EXPECT_EQ(protocol.ConvertFrames(Step(0, 1), &frames).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(protocol.expected_step(), 0);
  ASSERT_TRUE(protocol.ConvertFrames(Step(0), &frames).ok());
  auto score = protocol.session()->Step(frames);
  ASSERT_TRUE(score.ok());
  v1::StepResult result;
  protocol.Scored(*score, &result);
  EXPECT_EQ(result.step_index(), 0);
  EXPECT_EQ(result.model_version(), 1);
  EXPECT_EQ(protocol.expected_step(), 1);
  ASSERT_TRUE(protocol.Reset().ok());
  EXPECT_EQ(protocol.expected_step(), 0);
}

TEST_F(ScoreProtocolTest, ResolveRequestChecksTheModelSpecBeforeTheRegistry) {
  google::protobuf::RepeatedPtrField<std::string> cameras;
  v1::TaskSpec task;
  v1::ModelSpec spec;
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  spec.set_name("tiny");
  spec.set_version(-2);
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  spec.set_label("");
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  spec.set_name("nope");
  spec.set_version(1);
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kNotFound);
  spec.set_name("tiny");
  *cameras.Add() = "top";
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  cameras.Clear();
  task.set_task("unknown_task");
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0).status().code(),
            absl::StatusCode::kNotFound);
  task.Clear();
  auto ok = ResolveRequest(*registry_, spec, cameras, task, 0);
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->subtasks->size(), 3);
  EXPECT_EQ(ok->layout.names, (std::vector<std::string>{"front", "wrist"}));
}

}  // namespace
}  // namespace reds
