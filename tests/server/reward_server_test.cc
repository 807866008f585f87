// Integration tests of the reward server: a real RewardServer on 127.0.0.1
// with tiny untrained models, talked to through the client library.
#include "server/reward_server.h"

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

// Eigen (model/confidence.h) before the gRPC and HTTP headers, one of which
// defines a macro that breaks Eigen's product kernels.
#include "tests/server/tiny_confidence.h"
#include "absl/synchronization/notification.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "grpcpp/generic/generic_stub.h"
#include "grpcpp/impl/codegen/client_unary_call.h"
#include "grpcpp/impl/codegen/sync_stream.h"
#include "gtest/gtest.h"
#include "httplib.h"
#include "server/metrics.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {
namespace fs = std::filesystem;
using testing_util::RandomEpisode;
using testing_util::Start;
using testing_util::ToProto;
using testing_util::WriteVersion;

constexpr int kSize = 16;
const std::vector<std::string> kCameras = {"front", "wrist"};

class RewardServerTest : public testing_util::ServerTest {
 protected:
  RewardServerTest() : ServerTest("reds_server") {}
  void SetUp() override {
    ServerTest::SetUp();
    WriteVersion(models_, "tiny", 1, /*seed=*/1);
  }
  void TearDown() override {
    clients_.clear();
    ServerTest::TearDown();
  }

  ServerOptions Options() override {
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.metrics_address = "127.0.0.1:0";
    options.sessions.max_sessions = 64;
    options.sessions.idle_timeout = absl::Seconds(30);
    options.max_frame_bytes = 4096;
    options.max_message_bytes = 256 << 10;
    options.grace_period = absl::Seconds(5);
    return options;
  }

  RewardClient& Client() {
    if (clients_.empty()) clients_.push_back(NewClient());
    return *clients_.front();
  }
  std::unique_ptr<RewardClient> NewClient(absl::Duration deadline = absl::Seconds(20)) {
    ClientOptions options;
    options.deadline = deadline;
    options.stream_deadline = absl::Seconds(60);
    return RewardClient::Connect(Address(), options);
  }

  // The library's scores for an episode, from the version folder itself.
  std::vector<StepScore> LibraryScores(int64_t version, const std::vector<StepFrames>& frames,
                                       bool monotonic = false) {
    auto model = RewardModel::Load((fs::path(models_) / "tiny" / std::to_string(version)).string());
    EXPECT_TRUE(model.ok()) << model.status();
    auto subtasks = (*model)->TaskSubtasks("stack");
    EXPECT_TRUE(subtasks.ok());
    if (monotonic) {
      SessionOptions options;
      options.monotonic = true;
      auto session = StreamSession::Create(*model, *subtasks, options);
      std::vector<StepScore> out;
      for (const auto& f : frames) out.push_back(*session->Step(f));
      return out;
    }
    auto scores = (*model)->ScoreEpisode(frames, **subtasks);
    EXPECT_TRUE(scores.ok()) << scores.status();
    return *scores;
  }

  // Streams an episode; every step must succeed.
  std::vector<v1::StepResult> StreamEpisode(ScoreStream& stream,
                                            const std::vector<StepFrames>& frames) {
    std::vector<v1::StepResult> out;
    for (const StepFrames& f : frames) {
      auto result = stream.Step(ToProto(f, kCameras, true));
      EXPECT_TRUE(result.ok()) << result.status();
      if (!result.ok()) break;
      out.push_back(*result);
    }
    return out;
  }

  std::vector<std::unique_ptr<RewardClient>> clients_;
};

void ExpectScoresNear(const std::vector<v1::StepResult>& got, const std::vector<StepScore>& want) {
  ASSERT_EQ(got.size(), want.size());
  for (size_t t = 0; t < got.size(); ++t) {
    EXPECT_NEAR(got[t].raw_reward(), want[t].reward, 1e-5) << "step " << t;
    EXPECT_NEAR(got[t].normalized_reward(), want[t].normalized_reward, 1e-5) << "step " << t;
    EXPECT_EQ(got[t].subtask(), want[t].subtask) << "step " << t;
    ASSERT_EQ(got[t].similarity_size(), static_cast<int>(want[t].similarity.size()));
    for (size_t k = 0; k < want[t].similarity.size(); ++k) {
      EXPECT_NEAR(got[t].similarity(static_cast<int>(k)), want[t].similarity[k], 1e-5);
    }
  }
}

// ------------------------------ normal paths ------------------------------

TEST_F(RewardServerTest, ModelServiceListsVersionsWithStateAndManifest) {
  StartServer();
  auto list = Client().ListModels();
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->models_size(), 1);
  const v1::ModelStatus& model = list->models(0);
  EXPECT_EQ(model.name(), "tiny");
  EXPECT_EQ(model.default_version(), 1);
  ASSERT_EQ(model.versions_size(), 1);
  EXPECT_EQ(model.versions(0).state(), v1::VERSION_STATE_READY);
  EXPECT_NE(model.versions(0).manifest_json().find("\"architecture\""), std::string::npos);
  auto get = Client().GetModel("tiny");
  ASSERT_TRUE(get.ok());
  EXPECT_EQ(get->versions(0).version(), 1);
  EXPECT_EQ(Client().GetModel("nope").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(RewardServerTest, StreamScoresEqualScoreEpisodeAndLibraryScores) {
  StartServer();
  const auto frames = RandomEpisode(7, 2, kSize, 11);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok()) << stream.status();
  const v1::SessionStarted& started = (*stream)->started();
  EXPECT_EQ(started.model_version(), 1);
  EXPECT_EQ(started.frame_size(), kSize);
  EXPECT_EQ(started.window(), 4);
  ASSERT_EQ(started.instructions_size(), 3);
  std::vector<v1::StepResult> streamed = StreamEpisode(**stream, frames);
  EXPECT_TRUE((*stream)->Close().ok());

  const std::vector<StepScore> library = LibraryScores(1, frames);
  ExpectScoresNear(streamed, library);
  for (size_t t = 0; t < streamed.size(); ++t) {
    EXPECT_EQ(streamed[t].step_index(), static_cast<int64_t>(t));
    EXPECT_EQ(streamed[t].model_version(), 1);
    EXPECT_DOUBLE_EQ(streamed[t].reward(), streamed[t].normalized_reward());
    EXPECT_EQ(streamed[t].subtask_instruction(), started.instructions(streamed[t].subtask()));
    const v1::ServerTiming& timing = streamed[t].timing();
    EXPECT_GE(timing.batch_size(), 1);
    // Exactly one frame encoding per camera per step.
    EXPECT_EQ(timing.frames_encoded(), 2 * timing.batch_size());
    EXPECT_GE(timing.total_us(), timing.compute_us());
  }

  v1::ScoreEpisodeRequest request;
  request.mutable_model()->set_name("tiny");
  v1::Episode* episode = request.add_episodes();
  for (const auto& f : frames) *episode->add_steps() = ToProto(f, kCameras, false);
  *request.add_episodes() = *episode;  // two episodes in one call
  request.set_batch_size(3);
  auto replay = Client().ScoreEpisode(request);
  ASSERT_TRUE(replay.ok()) << replay.status();
  EXPECT_EQ(replay->model_version(), 1);
  ASSERT_EQ(replay->episodes_size(), 2);
  for (int e = 0; e < 2; ++e) {
    std::vector<v1::StepResult> steps(replay->episodes(e).steps().begin(),
                                      replay->episodes(e).steps().end());
    ExpectScoresNear(steps, library);
  }
}

TEST_F(RewardServerTest, CameraOrderPngFramesResetAndRawReward) {
  StartServer();
  const auto frames = RandomEpisode(5, 2, kSize, 12);
  v1::SessionStart start = Start("tiny", 1);
  start.add_cameras("wrist");  // session order differs from the model's
  start.add_cameras("front");
  start.mutable_options()->set_reward_kind(v1::REWARD_KIND_RAW);
  auto stream = Client().OpenScoreStream(start);
  ASSERT_TRUE(stream.ok()) << stream.status();
  EXPECT_EQ((*stream)->started().cameras(0), "wrist");
  const std::vector<StepScore> library = LibraryScores(1, frames);
  for (int episode = 0; episode < 2; ++episode) {
    std::vector<v1::StepResult> got;
    for (const StepFrames& f : frames) {
      // Positional frames in the session's order (wrist, front), PNG-encoded.
      StepFrames swapped = {f[1], f[0]};
      auto result = (*stream)->Step(ToProto(swapped, {}, false, /*png=*/true));
      ASSERT_TRUE(result.ok()) << result.status();
      EXPECT_DOUBLE_EQ(result->reward(), result->raw_reward());
      got.push_back(*result);
    }
    ExpectScoresNear(got, library);
    ASSERT_TRUE((*stream)->Reset().ok());  // the second episode repeats the first
  }
}

TEST_F(RewardServerTest, CustomInstructionsAndMonotonicCursor) {
  StartServer();
  const auto frames = RandomEpisode(6, 2, kSize, 13);
  v1::SessionStart start = Start("tiny");
  start.mutable_task()->add_instructions("open the drawer");
  start.mutable_task()->add_instructions("close the drawer");
  auto stream = Client().OpenScoreStream(start);
  ASSERT_TRUE(stream.ok()) << stream.status();
  ASSERT_EQ((*stream)->started().instructions_size(), 2);
  auto result = (*stream)->Step(ToProto(frames[0], kCameras, true));
  ASSERT_TRUE(result.ok());
  EXPECT_EQ(result->similarity_size(), 2);

  v1::SessionStart mono = Start("tiny");
  mono.mutable_options()->set_monotonic(true);
  auto mono_stream = Client().OpenScoreStream(mono);
  ASSERT_TRUE(mono_stream.ok());
  std::vector<v1::StepResult> streamed = StreamEpisode(**mono_stream, frames);
  ExpectScoresNear(streamed, LibraryScores(1, frames, /*monotonic=*/true));
  v1::ScoreEpisodeRequest request;
  request.mutable_model()->set_name("tiny");
  request.mutable_options()->set_monotonic(true);
  v1::Episode* episode = request.add_episodes();
  for (const auto& f : frames) *episode->add_steps() = ToProto(f, kCameras, true);
  auto replay = Client().ScoreEpisode(request);
  ASSERT_TRUE(replay.ok()) << replay.status();
  for (int t = 0; t < replay->episodes(0).steps_size(); ++t) {
    EXPECT_EQ(replay->episodes(0).steps(t).subtask(), streamed[static_cast<size_t>(t)].subtask());
    EXPECT_NEAR(replay->episodes(0).steps(t).raw_reward(),
                streamed[static_cast<size_t>(t)].raw_reward(), 1e-5);
  }
}

TEST_F(RewardServerTest, InferSubtaskMatchesTheLastWindowOfAnEpisode) {
  StartServer();
  const auto frames = RandomEpisode(3, 2, kSize, 14);
  v1::InferSubtaskRequest request;
  request.mutable_model()->set_name("tiny");
  for (const auto& f : frames) *request.add_frames() = ToProto(f, kCameras, true);
  auto response = Client().InferSubtask(request);
  ASSERT_TRUE(response.ok()) << response.status();
  const StepScore want = LibraryScores(1, frames).back();
  EXPECT_EQ(response->subtask(), want.subtask);
  EXPECT_EQ(response->model_version(), 1);
  ASSERT_EQ(response->similarity_size(), 3);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(response->similarity(k), want.similarity[k], 1e-5);
  EXPECT_NEAR(response->raw_reward(), want.reward, 1e-5);
  EXPECT_EQ(response->subtask_instruction(), response->instructions(response->subtask()));
}

TEST_F(RewardServerTest, EveryScoreCarriesTheConfidenceOfAModelThatHasIt) {
  // Version 2: the same network with confidence references (random ones:
  // what is tested is that the server passes the library's values on). A
  // model without references leaves the fields out (RedsClientTest's CSV).
  auto manifest = testing_util::WithRandomConfidence(testing_util::TinyManifest(), 5);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  WriteVersion(models_, "tiny", 2, /*seed=*/1, *manifest);
  StartServer();
  const auto frames = RandomEpisode(6, 2, kSize, 15);
  const std::vector<StepScore> library = LibraryScores(2, frames);
  auto stream = Client().OpenScoreStream(Start("tiny", 2));
  ASSERT_TRUE(stream.ok()) << stream.status();
  const std::vector<v1::StepResult> streamed = StreamEpisode(**stream, frames);
  ASSERT_EQ(streamed.size(), library.size());
  for (size_t t = 0; t < streamed.size(); ++t) {
    ASSERT_TRUE(streamed[t].has_confidence()) << t;
    ASSERT_FALSE(std::isnan(library[t].confidence)) << t;
    EXPECT_NEAR(streamed[t].confidence(), library[t].confidence, 1e-4) << t;
    EXPECT_NEAR(streamed[t].novelty(), library[t].novelty, 1e-5) << t;
  }
  v1::ScoreEpisodeRequest request;
  request.mutable_model()->set_name("tiny");
  request.mutable_model()->set_version(2);
  v1::Episode* episode = request.add_episodes();
  for (const auto& f : frames) *episode->add_steps() = ToProto(f, kCameras, true);
  auto replay = Client().ScoreEpisode(request);
  ASSERT_TRUE(replay.ok()) << replay.status();
  for (int t = 0; t < replay->episodes(0).steps_size(); ++t) {
    ASSERT_TRUE(replay->episodes(0).steps(t).has_confidence()) << t;
    EXPECT_NEAR(replay->episodes(0).steps(t).confidence(), library[static_cast<size_t>(t)].confidence,
                1e-4);
  }
  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  infer.mutable_model()->set_version(2);
  for (size_t t = frames.size() - 4; t < frames.size(); ++t) {  // the last full window
    *infer.add_frames() = ToProto(frames[t], kCameras, true);
  }
  auto inferred = Client().InferSubtask(infer);
  ASSERT_TRUE(inferred.ok()) << inferred.status();
  ASSERT_TRUE(inferred->has_confidence());
  EXPECT_NEAR(inferred->confidence(), library.back().confidence, 1e-4);
}

// --------------------------------- errors ---------------------------------

TEST_F(RewardServerTest, SessionStartErrorsFinishWithExactCodes) {
  std::ofstream(fs::path(models_) / "tiny" / "labels.json") << R"({"stable": 1, "canary": 9})";
  StartServer();
  auto open = [&](v1::SessionStart start) { return Client().OpenScoreStream(start).status(); };
  EXPECT_EQ(open(Start("nope")).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(open(Start("tiny", 7)).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(open(Start("")).code(), absl::StatusCode::kInvalidArgument);
  v1::SessionStart label = Start("tiny");
  label.mutable_model()->set_label("beta");
  EXPECT_EQ(open(label).code(), absl::StatusCode::kInvalidArgument);
  label.mutable_model()->set_label("canary");
  EXPECT_EQ(open(label).code(), absl::StatusCode::kFailedPrecondition);
  label.mutable_model()->set_label("stable");
  EXPECT_TRUE(open(label).ok());
  v1::SessionStart cams = Start("tiny");
  cams.add_cameras("front");
  cams.add_cameras("side");
  absl::Status unknown_camera = open(cams);
  EXPECT_EQ(unknown_camera.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(unknown_camera.message().find("unknown camera 'side'"), std::string::npos);
  v1::SessionStart missing = Start("tiny");
  missing.add_cameras("front");
  absl::Status missing_camera = open(missing);
  EXPECT_EQ(missing_camera.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(missing_camera.message().find("missing camera 'wrist'"), std::string::npos);
  v1::SessionStart task = Start("tiny");
  task.mutable_task()->set_task("juggle");
  EXPECT_EQ(open(task).code(), absl::StatusCode::kNotFound);
  v1::SessionStart empty_instruction = Start("tiny");
  empty_instruction.mutable_task()->add_instructions("");
  EXPECT_EQ(open(empty_instruction).code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(RewardServerTest, ProtocolErrorsFinishTheStreamWithExactCodes) {
  StartServer();
  const auto frames = RandomEpisode(2, 2, kSize, 15);
  {
    // A step before the session opened.
    auto stream = Client().OpenRawScoreStream();
    v1::ScoreRequest step;
    step.mutable_step()->set_step_index(0);
    *step.mutable_step()->mutable_frames() = ToProto(frames[0], kCameras, true);
    auto reply = stream->Exchange(step);
    EXPECT_EQ(reply.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_TRUE(stream->finished());
  }
  {
    auto stream = Client().OpenRawScoreStream();
    v1::ScoreRequest reset;
    reset.mutable_reset();
    EXPECT_EQ(stream->Exchange(reset).status().code(), absl::StatusCode::kFailedPrecondition);
  }
  {
    // Candidates before the session opened.
    auto stream = Client().OpenRawScoreStream();
    v1::ScoreRequest candidates;
    *candidates.mutable_candidates()->add_candidates()->add_steps() =
        ToProto(frames[0], kCameras, true);
    auto reply = stream->Exchange(candidates);
    EXPECT_EQ(reply.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_TRUE(stream->finished());
  }
  {
    auto stream = Client().OpenRawScoreStream();
    EXPECT_EQ(stream->Exchange(v1::ScoreRequest()).status().code(),
              absl::StatusCode::kInvalidArgument);
  }
  {
    // Out of order.
    auto stream = Client().OpenScoreStream(Start("tiny"));
    ASSERT_TRUE(stream.ok());
    v1::ScoreRequest step;
    step.mutable_step()->set_step_index(3);
    *step.mutable_step()->mutable_frames() = ToProto(frames[0], kCameras, true);
    auto reply = (*stream)->Exchange(step);
    EXPECT_EQ(reply.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(reply.status().message().find("out of order: expected 0"), std::string::npos);
  }
  {
    // A second start.
    auto stream = Client().OpenScoreStream(Start("tiny"));
    ASSERT_TRUE(stream.ok());
    v1::ScoreRequest again;
    *again.mutable_start() = Start("tiny");
    EXPECT_EQ((*stream)->Exchange(again).status().code(), absl::StatusCode::kFailedPrecondition);
  }
}

TEST_F(RewardServerTest, BadFramesAreAnsweredInStreamAndTheSessionContinues) {
  StartServer();
  const auto frames = RandomEpisode(2, 2, kSize, 16);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  auto expect_error = [&](const v1::StepFrames& bad, absl::StatusCode code,
                          const std::string& text) {
    auto result = (*stream)->Step(bad);
    EXPECT_EQ(result.status().code(), code) << result.status();
    EXPECT_NE(result.status().message().find(text), std::string::npos) << result.status();
    EXPECT_FALSE((*stream)->finished());
  };
  const v1::StepFrames good = ToProto(frames[0], kCameras, true);
  // Wrong shape.
  const auto small = RandomEpisode(1, 2, 8, 1);
  expect_error(ToProto(small[0], kCameras, true), absl::StatusCode::kInvalidArgument,
               "the model expects 16x16");
  // Wrong byte count.
  v1::StepFrames short_data = good;
  short_data.mutable_frames(0)->mutable_raw()->mutable_data()->resize(100);
  expect_error(short_data, absl::StatusCode::kInvalidArgument, "100 bytes, expected 768");
  // Wrong channel count.
  v1::StepFrames gray = good;
  gray.mutable_frames(1)->mutable_raw()->set_channels(1);
  expect_error(gray, absl::StatusCode::kInvalidArgument, "channels");
  // Missing camera.
  v1::StepFrames one = good;
  one.mutable_frames()->RemoveLast();
  expect_error(one, absl::StatusCode::kInvalidArgument, "missing frame for camera 'wrist'");
  // Unknown camera name.
  v1::StepFrames renamed = good;
  renamed.mutable_frames(1)->set_camera("side");
  expect_error(renamed, absl::StatusCode::kInvalidArgument, "unknown camera 'side'");
  // Undecodable: a PNG signature followed by garbage.
  v1::StepFrames corrupt = good;
  std::string png = PngFrame(frames[0][0]).encoded();
  for (size_t i = 40; i < png.size(); ++i) png[i] = static_cast<char>(i * 7);
  corrupt.mutable_frames(0)->set_encoded(png);
  expect_error(corrupt, absl::StatusCode::kInvalidArgument, "could not be decoded");
  v1::StepFrames text = good;
  text.mutable_frames(0)->set_encoded("hello, not an image");
  expect_error(text, absl::StatusCode::kInvalidArgument, "not a PNG or JPEG");
  // Over the frame size limit (4096 bytes in these tests).
  v1::StepFrames huge = good;
  huge.mutable_frames(0)->set_encoded(std::string(5000, 'x'));
  expect_error(huge, absl::StatusCode::kResourceExhausted, "over the limit");
  // No image at all.
  v1::StepFrames none = good;
  none.mutable_frames(0)->clear_raw();
  expect_error(none, absl::StatusCode::kInvalidArgument, "neither raw nor encoded");
  // The session is undisturbed: step 0 still scores as the library does.
  auto result = (*stream)->Step(good);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->step_index(), 0);
  EXPECT_NEAR(result->raw_reward(), LibraryScores(1, {frames[0]})[0].reward, 1e-5);
  EXPECT_TRUE((*stream)->Close().ok());
}

TEST_F(RewardServerTest, UnaryErrorsHaveExactCodesAndNoPaths) {
  StartServer();
  const auto frames = RandomEpisode(2, 2, kSize, 17);
  v1::ScoreEpisodeRequest request;
  request.mutable_model()->set_name("tiny");
  EXPECT_EQ(Client().ScoreEpisode(request).status().code(), absl::StatusCode::kInvalidArgument);
  v1::Episode* episode = request.add_episodes();
  *episode->add_steps() = ToProto(frames[0], kCameras, true);
  *episode->add_steps() = ToProto(RandomEpisode(1, 2, 8, 2)[0], kCameras, true);
  auto bad = Client().ScoreEpisode(request);
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("episode 0 step 1"), std::string::npos) << bad.status();
  request.mutable_model()->set_name("nope");
  EXPECT_EQ(Client().ScoreEpisode(request).status().code(), absl::StatusCode::kNotFound);
  // A message over the server's receive limit (256 KiB in these tests).
  v1::ScoreEpisodeRequest big;
  big.mutable_model()->set_name("tiny");
  v1::Episode* long_episode = big.add_episodes();
  for (int t = 0; t < 400; ++t) *long_episode->add_steps() = ToProto(frames[0], kCameras, true);
  EXPECT_EQ(Client().ScoreEpisode(big).status().code(), absl::StatusCode::kResourceExhausted);

  v1::InferSubtaskRequest infer;
  infer.mutable_model()->set_name("tiny");
  EXPECT_EQ(Client().InferSubtask(infer).status().code(), absl::StatusCode::kInvalidArgument);
  for (int t = 0; t < 5; ++t) *infer.add_frames() = ToProto(frames[0], kCameras, true);
  EXPECT_EQ(Client().InferSubtask(infer).status().code(), absl::StatusCode::kInvalidArgument);

  // A broken version's reason reaches ModelService without server paths.
  fs::create_directories(fs::path(models_) / "tiny" / "2");
  std::ofstream(fs::path(models_) / "tiny" / "2" / "manifest.json") << "{ not json";
  ASSERT_TRUE(server_->registry().PollNow().ok());
  auto model = Client().GetModel("tiny");
  ASSERT_TRUE(model.ok());
  ASSERT_EQ(model->versions_size(), 2);
  EXPECT_EQ(model->versions(1).state(), v1::VERSION_STATE_FAILED);
  EXPECT_FALSE(model->versions(1).error().empty());
  EXPECT_EQ(model->versions(1).error().find(models_), std::string::npos) << model->versions(1).error();
  auto failed = Client().OpenScoreStream(Start("tiny", 2));
  EXPECT_EQ(failed.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(failed.status().message().find(models_), std::string::npos) << failed.status();
}

// ------------------------ versions, limits, lifecycle ----------------------

TEST_F(RewardServerTest, NewVersionRollsInWithoutDisturbingRunningSessions) {
  StartServer();
  const auto frames = RandomEpisode(6, 2, kSize, 18);
  auto old_stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(old_stream.ok());
  std::vector<v1::StepResult> got;
  for (int t = 0; t < 3; ++t) {
    auto r = (*old_stream)->Step(ToProto(frames[static_cast<size_t>(t)], kCameras, true));
    ASSERT_TRUE(r.ok());
    got.push_back(*r);
  }
  WriteVersion(models_, "tiny", 2, /*seed=*/2);
  // A broken version 3 appears as well: it fails, 2 keeps serving.
  fs::create_directories(fs::path(models_) / "tiny" / "3");
  std::ofstream(fs::path(models_) / "tiny" / "3" / "manifest.json") << "{}";
  ASSERT_TRUE(server_->registry().PollNow().ok());

  auto new_stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(new_stream.ok()) << new_stream.status();
  EXPECT_EQ((*new_stream)->started().model_version(), 2);
  for (int t = 3; t < 6; ++t) {
    auto r = (*old_stream)->Step(ToProto(frames[static_cast<size_t>(t)], kCameras, true));
    ASSERT_TRUE(r.ok());
    EXPECT_EQ(r->model_version(), 1);
    got.push_back(*r);
  }
  ExpectScoresNear(got, LibraryScores(1, frames));
  std::vector<v1::StepResult> fresh = StreamEpisode(**new_stream, frames);
  for (const auto& r : fresh) EXPECT_EQ(r.model_version(), 2);
  ExpectScoresNear(fresh, LibraryScores(2, frames));
  EXPECT_NE(fresh[0].raw_reward(), got[0].raw_reward()) << "versions should differ";

  auto model = Client().GetModel("tiny");
  ASSERT_TRUE(model.ok());
  ASSERT_EQ(model->versions_size(), 3);
  EXPECT_EQ(model->versions(0).state(), v1::VERSION_STATE_UNLOADED);
  EXPECT_EQ(model->versions(1).state(), v1::VERSION_STATE_READY);
  EXPECT_EQ(model->versions(2).state(), v1::VERSION_STATE_FAILED);
  EXPECT_EQ(model->default_version(), 2);
  EXPECT_TRUE((*old_stream)->Close().ok());
  EXPECT_TRUE((*new_stream)->Close().ok());
}

TEST_F(RewardServerTest, TooManySessionsIsResourceExhausted) {
  ServerOptions options = Options();
  options.sessions.max_sessions = 2;
  StartServer(options);
  auto a = Client().OpenScoreStream(Start("tiny"));
  auto b = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(a.ok());
  ASSERT_TRUE(b.ok());
  auto c = Client().OpenScoreStream(Start("tiny"));
  EXPECT_EQ(c.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(c.status().message().find("too many sessions"), std::string::npos);
  EXPECT_TRUE((*a)->Close().ok());
  // Once a session ended, a new one is accepted.
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (server_->sessions().size() > 1 && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_TRUE(Client().OpenScoreStream(Start("tiny")).ok());
}

TEST_F(RewardServerTest, IdleSessionExpiresAndTheClientIsToldWhy) {
  ServerOptions options = Options();
  options.sessions.idle_timeout = absl::Milliseconds(200);
  StartServer(options);
  const auto frames = RandomEpisode(1, 2, kSize, 19);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  EXPECT_EQ((*stream)->started().idle_timeout_ms(), 200);
  ASSERT_TRUE((*stream)->Step(ToProto(frames[0], kCameras, true)).ok());
  absl::SleepFor(absl::Milliseconds(700));
  auto late = (*stream)->Step(ToProto(frames[0], kCameras, true));
  EXPECT_EQ(late.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(late.status().message().find("idle"), std::string::npos) << late.status();
  EXPECT_EQ(server_->sessions().size(), 0);
}

TEST_F(RewardServerTest, StreamDeadlineIsHonoured) {
  StartServer();
  const auto frames = RandomEpisode(1, 2, kSize, 20);
  ClientOptions options;
  options.stream_deadline = absl::Milliseconds(300);
  auto client = RewardClient::Connect("127.0.0.1:" + std::to_string(server_->port()), options);
  auto stream = client->OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  absl::SleepFor(absl::Milliseconds(500));
  auto late = (*stream)->Step(ToProto(frames[0], kCameras, true));
  EXPECT_EQ(late.status().code(), absl::StatusCode::kDeadlineExceeded);
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (server_->sessions().size() > 0 && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(5));
  }
  EXPECT_EQ(server_->sessions().size(), 0) << "the server released the expired stream";
}

TEST_F(RewardServerTest, ManyConcurrentSessionsFromSeveralThreads) {
  StartServer();
  constexpr int kThreads = 6;
  constexpr int kSessionsPerThread = 2;
  constexpr int kSteps = 8;
  std::vector<std::vector<StepFrames>> episodes;
  std::vector<std::vector<StepScore>> want;
  for (int t = 0; t < kThreads; ++t) {
    episodes.push_back(RandomEpisode(kSteps, 2, kSize, 100 + static_cast<uint32_t>(t)));
    want.push_back(LibraryScores(1, episodes.back()));
  }
  std::atomic<int> failures{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      auto client = NewClient();
      std::vector<std::unique_ptr<ScoreStream>> streams;
      for (int s = 0; s < kSessionsPerThread; ++s) {
        auto stream = client->OpenScoreStream(Start("tiny"));
        if (!stream.ok()) {
          failures.fetch_add(1);
          return;
        }
        streams.push_back(std::move(*stream));
      }
      for (int step = 0; step < kSteps; ++step) {
        for (auto& stream : streams) {
          auto r = stream->Step(ToProto(episodes[t][static_cast<size_t>(step)], kCameras, true));
          if (!r.ok() || std::abs(r->raw_reward() - want[t][static_cast<size_t>(step)].reward) > 1e-5) {
            failures.fetch_add(1);
          }
        }
      }
      for (auto& stream : streams) {
        if (!stream->Close().ok()) failures.fetch_add(1);
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(failures.load(), 0);
  const std::string metrics = server_->metrics().Render();
  EXPECT_NE(metrics.find("reds_stream_steps_total " +
                         std::to_string(kThreads * kSessionsPerThread * kSteps)),
            std::string::npos)
      << metrics;
}

TEST_F(RewardServerTest, ShutdownLetsOpenSessionsFinishWithinTheGracePeriod) {
  StartServer();
  const auto frames = RandomEpisode(4, 2, kSize, 21);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  ASSERT_TRUE((*stream)->Step(ToProto(frames[0], kCameras, true)).ok());
  absl::Notification done;
  std::thread shutdown([&] {
    server_->Shutdown(absl::Seconds(20));
    done.Notify();
  });
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (!server_->sessions().draining() && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(2));
  }
  // New sessions are refused, the open one continues.
  auto refused = NewClient()->OpenScoreStream(Start("tiny"));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kUnavailable);
  for (size_t t = 1; t < frames.size(); ++t) {
    auto r = (*stream)->Step(ToProto(frames[t], kCameras, true));
    EXPECT_TRUE(r.ok()) << r.status();
  }
  EXPECT_FALSE(done.HasBeenNotified());
  EXPECT_TRUE((*stream)->Close().ok());
  EXPECT_TRUE(done.WaitForNotificationWithTimeout(absl::Seconds(10)));
  shutdown.join();
}

TEST_F(RewardServerTest, ShutdownEndsSessionsLeftAfterTheGracePeriod) {
  StartServer();
  const auto frames = RandomEpisode(1, 2, kSize, 22);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  const absl::Time start = absl::Now();
  server_->Shutdown(absl::Milliseconds(200));
  EXPECT_LT(absl::Now() - start, absl::Seconds(5));
  auto late = (*stream)->Step(ToProto(frames[0], kCameras, true));
  EXPECT_EQ(late.status().code(), absl::StatusCode::kUnavailable) << late.status();
}

// ------------------------ health, reflection, metrics ---------------------

// Raw protobuf bytes of grpc.health.v1.HealthCheckRequest{service}.
grpc::ByteBuffer HealthRequest(const std::string& service) {
  std::string bytes;
  if (!service.empty()) {
    bytes.push_back(0x0a);
    bytes.push_back(static_cast<char>(service.size()));
    bytes += service;
  }
  grpc::Slice slice(bytes);
  return grpc::ByteBuffer(&slice, 1);
}

// The HealthCheckResponse.status (1 SERVING, 2 NOT_SERVING), or -code.
int HealthStatus(grpc::Channel* channel, const std::string& service) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  grpc::internal::RpcMethod method("/grpc.health.v1.Health/Check",
                                   grpc::internal::RpcMethod::NORMAL_RPC);
  grpc::ByteBuffer response;
  grpc::Status status = grpc::internal::BlockingUnaryCall<grpc::ByteBuffer, grpc::ByteBuffer>(
      channel, method, &context, HealthRequest(service), &response);
  if (!status.ok()) return -static_cast<int>(status.error_code());
  std::vector<grpc::Slice> slices;
  (void)response.Dump(&slices);
  std::string bytes;
  for (auto& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  if (bytes.size() >= 2 && bytes[0] == 0x08) return bytes[1];
  return 0;  // UNKNOWN (field absent)
}

TEST_F(RewardServerTest, HealthIsServingPerServiceAndNotServingWhileDraining) {
  StartServer();
  grpc::Channel* channel = Client().channel().get();
  EXPECT_EQ(HealthStatus(channel, ""), 1);
  EXPECT_EQ(HealthStatus(channel, "reds.v1.RewardService"), 1);
  EXPECT_EQ(HealthStatus(channel, "reds.v1.ModelService"), 1);
  EXPECT_EQ(HealthStatus(channel, "no.Such"), -static_cast<int>(grpc::StatusCode::NOT_FOUND));
  auto stream = Client().OpenScoreStream(Start("tiny"));  // keeps the drain going
  ASSERT_TRUE(stream.ok());
  std::thread shutdown([&] { server_->Shutdown(absl::Seconds(20)); });
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (!server_->sessions().draining() && absl::Now() < deadline) {
    absl::SleepFor(absl::Milliseconds(2));
  }
  EXPECT_EQ(HealthStatus(channel, "reds.v1.RewardService"), 2);
  EXPECT_EQ(HealthStatus(channel, ""), 2);
  EXPECT_TRUE((*stream)->Close().ok());
  shutdown.join();
}

TEST_F(RewardServerTest, ReflectionListsTheServices) {
  StartServer();
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  grpc::internal::RpcMethod method(
      "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
      grpc::internal::RpcMethod::BIDI_STREAMING);
  std::unique_ptr<grpc::ClientReaderWriter<grpc::ByteBuffer, grpc::ByteBuffer>> stream(
      grpc::internal::ClientReaderWriterFactory<grpc::ByteBuffer, grpc::ByteBuffer>::Create(
          Client().channel().get(), method, &context));
  // ServerReflectionRequest{list_services: "*"} (field 7).
  const std::string request_bytes = std::string("\x3a\x01*", 3);
  grpc::Slice slice(request_bytes);
  ASSERT_TRUE(stream->Write(grpc::ByteBuffer(&slice, 1)));
  stream->WritesDone();
  grpc::ByteBuffer response;
  ASSERT_TRUE(stream->Read(&response));
  std::vector<grpc::Slice> slices;
  (void)response.Dump(&slices);
  std::string bytes;
  for (auto& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  EXPECT_NE(bytes.find("reds.v1.RewardService"), std::string::npos);
  EXPECT_NE(bytes.find("reds.v1.ModelService"), std::string::npos);
  EXPECT_NE(bytes.find("grpc.health.v1.Health"), std::string::npos);
  while (stream->Read(&response)) {
  }
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(RewardServerTest, PrometheusEndpointServesTheTextFormat) {
  StartServer();
  const auto frames = RandomEpisode(3, 2, kSize, 23);
  auto stream = Client().OpenScoreStream(Start("tiny"));
  ASSERT_TRUE(stream.ok());
  for (const auto& f : frames) ASSERT_TRUE((*stream)->Step(ToProto(f, kCameras, true)).ok());
  (void)(*stream)->Step(ToProto(RandomEpisode(1, 2, 8, 3)[0], kCameras, true));  // an error
  ASSERT_GT(server_->metrics_port(), 0);
  httplib::Client http("127.0.0.1", server_->metrics_port());
  auto res = http.Get("/metrics");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 200);
  EXPECT_NE(res->get_header_value("Content-Type").find("text/plain"), std::string::npos);
  const std::string& body = res->body;
  EXPECT_NE(body.find("reds_requests_total{method=\"Score\"} 1"), std::string::npos) << body;
  EXPECT_NE(body.find("reds_stream_steps_total 3"), std::string::npos) << body;
  EXPECT_NE(body.find("reds_request_errors_total{method=\"Score\",code=\"INVALID_ARGUMENT\"} 1"),
            std::string::npos)
      << body;
  EXPECT_NE(body.find("reds_active_sessions 1"), std::string::npos) << body;
  EXPECT_NE(body.find("reds_model_versions{tenant=\"default\",model=\"tiny\",state=\"ready\"} 1"), std::string::npos)
      << body;
  EXPECT_NE(body.find("reds_batch_size_count 3"), std::string::npos) << body;
  EXPECT_NE(body.find("reds_step_latency_seconds_bucket{le=\"+Inf\"} 3"), std::string::npos)
      << body;
  EXPECT_NE(body.find("reds_frames_encoded_total 6"), std::string::npos) << body;
  auto health = http.Get("/healthz");
  ASSERT_TRUE(health);
  EXPECT_EQ(health->status, 200);
}

}  // namespace
}  // namespace reds
