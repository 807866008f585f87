// The Score stream's protocol without gRPC (server/scoring.h): start, step
// order, reset, frame errors that keep the stream open, and the request
// preamble shared with the unary calls (with its limits and quoting).
#include "server/scoring.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "model/names.h"
#include "server/limits.h"
#include "server/model_servable.h"
#include "server/rpc/grpc_status.h"
#include "server/status_util.h"
#include "tests/scratch_dir.h"
#include "tests/server/server_test_util.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

class ScoreProtocolTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = testing_dirs::ScratchDir("scoring");
    testing_util::WriteVersion(root_, "tiny", 1, 1);
    RegistryOptions options;
    options.root = root_;
    options.poll_interval = absl::ZeroDuration();
    auto registry = VersionRegistry::Create(options, std::make_unique<RewardModelLoader>());
    ASSERT_TRUE(registry.ok());
    registry_ = std::move(*registry);
    ASSERT_TRUE(registry_->Start().ok());
  }
  void TearDown() override { registry_.reset(); }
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
  // Raw frames alias the request (no copy): it must outlive them, as the
  // reactor's request does in the server.
  const v1::StepRequest step0 = Step(0);
  ASSERT_TRUE(protocol.ConvertFrames(step0, &frames).ok());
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

// Issue 12: strings from the request were echoed whole; 10,000 instructions
// or a 1 MB one were accepted and the 1 MB one echoed in SessionStarted.
TEST_F(ScoreProtocolTest, ResolveRequestBoundsEveryRequestString) {
  google::protobuf::RepeatedPtrField<std::string> cameras;
  v1::TaskSpec task;
  v1::ModelSpec spec;
  const std::string huge(10000, 'x');
  auto code_and_size = [&](absl::StatusCode code) {
    absl::Status s = ResolveRequest(*registry_, spec, cameras, task, 0).status();
    EXPECT_EQ(s.code(), code) << s;
    EXPECT_LT(ClientMessage(s).size(), 400u) << s;
  };
  spec.set_name(huge);
  code_and_size(absl::StatusCode::kInvalidArgument);
  spec.set_name(std::string(kMaxNameLength, 'm'));  // a valid name, unknown
  code_and_size(absl::StatusCode::kNotFound);
  spec.set_name("tiny");
  spec.set_label(huge);
  code_and_size(absl::StatusCode::kInvalidArgument);
  spec.clear_label();
  *cameras.Add() = huge;
  code_and_size(absl::StatusCode::kInvalidArgument);
  cameras.Clear();
  task.set_task(huge);
  code_and_size(absl::StatusCode::kInvalidArgument);
  task.set_task(std::string(kMaxTaskNameBytes, 't'));  // within the limit, unknown
  code_and_size(absl::StatusCode::kNotFound);
  task.Clear();
  for (int i = 0; i < 10000; ++i) task.add_instructions("reach");
  code_and_size(absl::StatusCode::kResourceExhausted);
  task.Clear();
  task.add_instructions("reach");
  task.add_instructions(std::string(1 << 20, 'i'));
  code_and_size(absl::StatusCode::kInvalidArgument);
  // The limits are the caller's: 2 instructions of up to 8 bytes.
  RequestLimits small;
  small.max_instructions = 2;
  small.max_instruction_bytes = 8;
  task.Clear();
  task.add_instructions("reach it");
  task.add_instructions("grasp it");
  EXPECT_TRUE(ResolveRequest(*registry_, spec, cameras, task, 0, 0, small).ok());
  task.add_instructions("stack it");
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0, 0, small).status().code(),
            absl::StatusCode::kResourceExhausted);
  task.mutable_instructions()->RemoveLast();
  task.set_instructions(1, "grasp it!");
  EXPECT_EQ(ResolveRequest(*registry_, spec, cameras, task, 0, 0, small).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(ScoreProtocolTest, SessionStartedNeverEchoesMoreThanTheLimitsAllow) {
  v1::SessionStart start = testing_util::Start("tiny");
  start.mutable_task()->add_instructions("reach");
  start.mutable_task()->add_instructions(std::string(1 << 20, 'i'));
  v1::SessionStarted started;
  ScoreProtocol protocol;
  absl::Status refused = protocol.Start(*registry_, start, 1, 0, absl::Seconds(5), &started);
  EXPECT_EQ(refused.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(started.instructions_size(), 0);
  EXPECT_FALSE(protocol.open());
  start = testing_util::Start("tiny");
  start.set_routing_key(std::string(10000, 'k'));
  EXPECT_EQ(protocol.Start(*registry_, start, 1, 0, absl::Seconds(5), &started).code(),
            absl::StatusCode::kInvalidArgument);
  start.set_routing_key("robot-7");
  start.mutable_task()->add_instructions(std::string(512, 'i'));
  ASSERT_TRUE(protocol.Start(*registry_, start, 1, 0, absl::Seconds(5), &started).ok());
  ASSERT_EQ(started.instructions_size(), 1);
  EXPECT_EQ(started.instructions(0).size(), 512u);
}

// Issue 12: the path scrubber rewrote the client's own string.
TEST_F(ScoreProtocolTest, APathLikeNameIsEchoedAsSent) {
  google::protobuf::RepeatedPtrField<std::string> cameras;
  v1::TaskSpec task;
  v1::ModelSpec spec;
  spec.set_name("/etc/passwd");
  absl::Status model = ResolveRequest(*registry_, spec, cameras, task, 0).status();
  EXPECT_EQ(model.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(ToGrpcStatus(model).error_message().find("'/etc/passwd'"), std::string::npos)
      << ToGrpcStatus(model).error_message();
  spec.set_name("tiny");
  task.set_task("/srv/tasks/drawer");
  absl::Status unknown = ResolveRequest(*registry_, spec, cameras, task, 0).status();
  EXPECT_EQ(unknown.code(), absl::StatusCode::kNotFound);
  EXPECT_NE(ToGrpcStatus(unknown).error_message().find("'/srv/tasks/drawer'"), std::string::npos)
      << ToGrpcStatus(unknown).error_message();
}

}  // namespace
}  // namespace reds
