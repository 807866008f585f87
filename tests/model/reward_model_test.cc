// Tests for model/reward_model.h and the artefact round trip
// (model/artefact.h, model/internal/model_io.h): bit-identical save/load,
// streaming vs whole-episode scoring, batched stream steps, the monotonic
// cursor, subtask sets, frame validation and corrupt artefacts.
#include "model/reward_model.h"

#include <torch/script.h>
#include <torch/torch.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/cursor.h"
#include "model/dataset.h"
#include "model/file_util.h"
#include "model/internal/model_io.h"
#include "model/trainer.h"
#include "nlohmann/json.hpp"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::LoadOrDie;
using testutil::MakeColourEpisode;
using testutil::TinyArchitecture;
using testutil::TinyManifest;
using testutil::ToSteps;
using ::testing::HasSubstr;

std::string WriteModel(const ModelManifest& manifest, uint64_t seed, const std::string& name) {
  const std::string dir = (fs::path(FreshTempDir(name)) / "model").string();
  absl::Status s = WriteInitialModel(manifest, seed, dir);
  CHECK(s.ok()) << s;
  return dir;
}

std::vector<StepFrames> EpisodeFrames(int index, int steps = 12,
                                      std::vector<std::string> cameras = {"front"}) {
  ColourDataOptions o;
  o.steps = steps;
  o.cameras = std::move(cameras);
  o.seed = 77;
  return ToSteps(MakeColourEpisode(o, index).frames);
}

std::vector<StepScore> ScoreOrDie(const RewardModel& model, const std::vector<StepFrames>& frames,
                                  const Subtasks& subtasks, SessionOptions options = {}) {
  auto scores = model.ScoreEpisode(frames, subtasks, 64, nullptr, options);
  CHECK(scores.ok()) << scores.status();
  return *scores;
}

void ExpectIdentical(const std::vector<StepScore>& a, const std::vector<StepScore>& b) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t t = 0; t < a.size(); ++t) {
    EXPECT_EQ(a[t].subtask, b[t].subtask) << t;
    EXPECT_EQ(a[t].reward, b[t].reward) << t;
    EXPECT_EQ(a[t].normalized_reward, b[t].normalized_reward) << t;
    EXPECT_EQ(a[t].similarity, b[t].similarity) << t;
    EXPECT_EQ(a[t].score, b[t].score) << t;
    EXPECT_EQ(a[t].failed, b[t].failed) << t;
  }
}

// Streaming runs windows in batches of one, whole episodes in batches of
// many: the BLAS kernels block (and so round) differently per batch size, so
// only closeness is promised, not bit equality.
constexpr double kTol = 1e-5;

void ExpectClose(const StepScore& a, const StepScore& b, const std::string& where) {
  EXPECT_EQ(a.subtask, b.subtask) << where;
  EXPECT_NEAR(a.reward, b.reward, kTol) << where;
  EXPECT_NEAR(a.normalized_reward, b.normalized_reward, kTol) << where;
  ASSERT_EQ(a.similarity.size(), b.similarity.size()) << where;
  for (size_t i = 0; i < a.similarity.size(); ++i) {
    EXPECT_NEAR(a.similarity[i], b.similarity[i], kTol) << where << " subtask " << i;
    EXPECT_NEAR(a.score[i], b.score[i], kTol) << where << " subtask " << i;
  }
  EXPECT_EQ(a.failed, b.failed) << where;
}

std::vector<StepScore> StreamOrDie(StreamSession* session, const std::vector<StepFrames>& frames) {
  std::vector<StepScore> out;
  for (const StepFrames& f : frames) {
    auto s = session->Step(f);
    CHECK(s.ok()) << s.status();
    out.push_back(*s);
  }
  return out;
}

class RewardModelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::string(WriteModel(TinyManifest(), 3, "reward_model"));
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::string* dir_;
};
std::string* RewardModelTest::dir_ = nullptr;

// ---------------------------------------------------------------------------
// Loading and saving.

TEST_F(RewardModelTest, LoadsTheManifest) {
  auto model = LoadOrDie(*dir_);
  EXPECT_EQ(model->manifest().format_version, kModelFormatVersion);
  EXPECT_EQ(model->window(), 4);
  EXPECT_EQ(model->num_cameras(), 1);
  EXPECT_EQ(model->architecture().embed_dim, 32);
  ASSERT_EQ(model->manifest().tasks.size(), 1u);
  EXPECT_EQ(model->manifest().tasks[0].name, testutil::kColourTask);
}

TEST_F(RewardModelTest, SaveAndLoadGiveBitIdenticalScores) {
  auto a = LoadOrDie(*dir_);
  auto b = LoadOrDie(*dir_);
  auto subtasks_a = *a->TaskSubtasks(testutil::kColourTask);
  auto subtasks_b = *b->TaskSubtasks(testutil::kColourTask);
  const auto frames = EpisodeFrames(0);
  const auto scores_a = ScoreOrDie(*a, frames, *subtasks_a);
  ExpectIdentical(scores_a, ScoreOrDie(*b, frames, *subtasks_b));
  // Save the loaded network again (twice, over each other) and reload.
  const std::string again = (fs::path(FreshTempDir("resave")) / "model").string();
  RedsNet net = NetworkOf(*a);
  ASSERT_TRUE(SaveModel(net, a->manifest(), again).ok());
  ASSERT_TRUE(SaveModel(net, a->manifest(), again).ok());
  auto c = LoadOrDie(again);
  ExpectIdentical(scores_a, ScoreOrDie(*c, frames, **c->TaskSubtasks(testutil::kColourTask)));
  // Scoring twice with one model is repeatable too.
  ExpectIdentical(scores_a, ScoreOrDie(*a, frames, *subtasks_a));
}

TEST_F(RewardModelTest, InitialModelIsDeterministicPerSeed) {
  const std::string same = WriteModel(TinyManifest(), 3, "seed_same");
  const std::string other = WriteModel(TinyManifest(), 4, "seed_other");
  auto a = LoadOrDie(*dir_), b = LoadOrDie(same), c = LoadOrDie(other);
  const auto frames = EpisodeFrames(1);
  const auto sa = ScoreOrDie(*a, frames, **a->TaskSubtasks(testutil::kColourTask));
  ExpectIdentical(sa, ScoreOrDie(*b, frames, **b->TaskSubtasks(testutil::kColourTask)));
  const auto sc = ScoreOrDie(*c, frames, **c->TaskSubtasks(testutil::kColourTask));
  EXPECT_NE(sa[0].reward, sc[0].reward);
}

TEST_F(RewardModelTest, NormalisedRewardAndTimings) {
  auto model = LoadOrDie(*dir_);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  EXPECT_EQ(subtasks->max_expert_reward(), 2.0);
  EXPECT_EQ(subtasks->reward_offset(), 0.5);
  EXPECT_EQ(subtasks->reward_scale(), 1.5);
  const auto frames = EpisodeFrames(2, 10);
  ScoreTiming timing;
  auto scores = model->ScoreEpisode(frames, *subtasks, 4, &timing);
  ASSERT_TRUE(scores.ok()) << scores.status();
  ASSERT_EQ(scores->size(), 10u);
  for (const StepScore& s : *scores) {
    EXPECT_DOUBLE_EQ(s.normalized_reward, (s.reward - 0.5) / 1.5);
    ASSERT_EQ(s.similarity.size(), 3u);
    // score_i = similarity_i + eta * (m - 1 - i), eta = 0.01.
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(s.score[i], s.similarity[i] + 0.01 * (2 - i), 1e-12);
    EXPECT_GE(s.similarity[0], 0.0);
    EXPECT_LE(s.similarity[0], 1.0);
    const int argmax = static_cast<int>(std::max_element(s.score.begin(), s.score.end()) - s.score.begin());
    EXPECT_EQ(s.subtask, argmax);
  }
  EXPECT_EQ(timing.frames_encoded, 10);
  EXPECT_EQ(timing.windows, 10);
  // Batch size does not change the result beyond rounding.
  auto one = model->ScoreEpisode(frames, *subtasks, 1);
  ASSERT_TRUE(one.ok());
  for (size_t t = 0; t < 10; ++t) ExpectClose((*one)[t], (*scores)[t], absl::StrCat("step ", t));
}

// ---------------------------------------------------------------------------
// Streaming.

class StreamTest : public RewardModelTest, public ::testing::WithParamInterface<int> {};

TEST_P(StreamTest, StepByStepEqualsScoreEpisode) {
  const int cameras = GetParam();
  std::vector<std::string> names = {"front", "wrist"};
  names.resize(static_cast<size_t>(cameras));
  const std::string dir = cameras == 1 ? *dir_ : WriteModel(TinyManifest(TinyArchitecture(16, names)), 5, "two_cam");
  auto model = LoadOrDie(dir);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const auto frames = EpisodeFrames(3, 14, names);
  const auto whole = ScoreOrDie(*model, frames, *subtasks);
  auto session = StreamSession::Create(model, subtasks);
  for (size_t t = 0; t < frames.size(); ++t) {
    auto s = session->Step(frames[t]);
    ASSERT_TRUE(s.ok()) << s.status();
    ExpectClose(*s, whole[t], absl::StrCat("step ", t));
    EXPECT_EQ(session->steps(), static_cast<int>(t) + 1);
  }
}

INSTANTIATE_TEST_SUITE_P(Cameras, StreamTest, ::testing::Values(1, 2));

TEST_F(RewardModelTest, ManySessionsInOneCallEqualEachSessionAlone) {
  auto model = LoadOrDie(*dir_);
  auto task = *model->TaskSubtasks(testutil::kColourTask);
  auto unseen = *model->MakeSubtasks({"open the box", "take the ball out"});
  std::vector<std::shared_ptr<const Subtasks>> sets = {task, unseen, task};
  const int n = 3, steps = 9;
  std::vector<std::vector<StepFrames>> episodes;
  for (int i = 0; i < n; ++i) episodes.push_back(EpisodeFrames(10 + i, steps));
  // Alone.
  std::vector<std::vector<StepScore>> alone;
  for (int i = 0; i < n; ++i) {
    auto session = StreamSession::Create(model, sets[static_cast<size_t>(i)]);
    alone.push_back(StreamOrDie(session.get(), episodes[static_cast<size_t>(i)]));
  }
  // Together, plus a fourth item with bad frames every step.
  std::vector<std::unique_ptr<StreamSession>> sessions;
  for (int i = 0; i < n; ++i) sessions.push_back(StreamSession::Create(model, sets[static_cast<size_t>(i)]));
  auto bad_session = StreamSession::Create(model, task);
  const StepFrames bad = {cv::Mat(8, 8, CV_8UC3, cv::Scalar(1, 2, 3))};
  for (int t = 0; t < steps; ++t) {
    std::vector<RewardModel::StreamStep> batch;
    for (int i = 0; i < n; ++i) {
      batch.push_back({sessions[static_cast<size_t>(i)].get(),
                       &episodes[static_cast<size_t>(i)][static_cast<size_t>(t)]});
    }
    batch.push_back({bad_session.get(), &bad});
    std::vector<absl::StatusOr<StepScore>> results;
    ScoreTiming timing;
    ASSERT_TRUE(model->ScoreStreamSteps(batch, &results, &timing).ok());
    ASSERT_EQ(results.size(), 4u);
    for (int i = 0; i < n; ++i) {
      ASSERT_TRUE(results[static_cast<size_t>(i)].ok()) << results[static_cast<size_t>(i)].status();
      ExpectClose(*results[static_cast<size_t>(i)], alone[static_cast<size_t>(i)][static_cast<size_t>(t)],
                  absl::StrCat("session ", i, " step ", t));
    }
    EXPECT_EQ(results[3].status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(timing.windows, n);
    EXPECT_EQ(timing.frames_encoded, n);
  }
  EXPECT_EQ(bad_session->steps(), 0);
  EXPECT_EQ(unseen->size(), 2);
  EXPECT_EQ(alone[1][0].similarity.size(), 2u);
}

TEST_F(RewardModelTest, StreamStepsRejectForeignAndNullSessions) {
  auto model = LoadOrDie(*dir_);
  auto other = LoadOrDie(*dir_);
  auto session = StreamSession::Create(other, *other->TaskSubtasks(testutil::kColourTask));
  const auto frames = EpisodeFrames(0, 4);
  std::vector<absl::StatusOr<StepScore>> results;
  ASSERT_TRUE(model->ScoreStreamSteps({{session.get(), &frames[0]}, {nullptr, &frames[0]}}, &results).ok());
  ASSERT_EQ(results.size(), 2u);
  EXPECT_EQ(results[0].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(results[1].status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session->steps(), 0);
}

TEST_F(RewardModelTest, ResetRestartsTheEpisode) {
  auto model = LoadOrDie(*dir_);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const auto first = EpisodeFrames(4, 7), second = EpisodeFrames(5, 7);
  auto fresh = StreamSession::Create(model, subtasks);
  const auto expected = StreamOrDie(fresh.get(), second);
  auto session = StreamSession::Create(model, subtasks);
  StreamOrDie(session.get(), first);
  EXPECT_EQ(session->steps(), 7);
  session->Reset();
  EXPECT_EQ(session->steps(), 0);
  // Same computation in the same batch shapes: identical to a fresh session.
  ExpectIdentical(StreamOrDie(session.get(), second), expected);
  // Without the reset the windows would still hold the first episode.
  auto continued = StreamSession::Create(model, subtasks);
  StreamOrDie(continued.get(), first);
  auto s = continued->Step(second[0]);
  ASSERT_TRUE(s.ok());
  EXPECT_NE(s->reward, expected[0].reward);
}

TEST_F(RewardModelTest, BadFramesInAStreamStepAreInvalidAndDoNotAdvance) {
  auto model = LoadOrDie(*dir_);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const auto frames = EpisodeFrames(6, 3);
  auto session = StreamSession::Create(model, subtasks);
  EXPECT_EQ(session->Step({}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session->Step({cv::Mat(16, 16, CV_8UC1)}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(session->steps(), 0);
  auto fresh = StreamSession::Create(model, subtasks);
  ExpectIdentical(StreamOrDie(session.get(), frames), StreamOrDie(fresh.get(), frames));
}

// A briefly trained model, so that subtasks really change along an episode.
std::string TrainedModel() {
  ColourDataOptions o;
  o.episodes = 6;
  o.steps = 18;
  TrainOptions train = testutil::ColourTrainOptions(60);
  train.warmup_steps = 5;
  train.shift_pad = 0;
  train.color_jitter = 0;
  return testutil::TrainColourModel(FreshTempDir("trained"), o, train);
}

// The trained model re-saved without failure thresholds, so that cursor tests
// see the advance rule alone (failure has tests of its own in relabel_test).
std::string TrainedModelWithoutFailureThresholds() {
  auto model = LoadOrDie(TrainedModel());
  ModelManifest manifest = model->manifest();
  for (TaskInfo& task : manifest.tasks) task.failure_thresholds.clear();
  const std::string dir = (fs::path(FreshTempDir("no_failure")) / "model").string();
  RedsNet net = NetworkOf(*model);
  CHECK(SaveModel(net, manifest, dir).ok());
  return dir;
}

TEST_F(RewardModelTest, MonotonicSessionNeverGoesBackAndMatchesScoreEpisode) {
  auto model = LoadOrDie(TrainedModelWithoutFailureThresholds());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  ASSERT_EQ(subtasks->advance_thresholds().size(), 3u);
  SessionOptions monotonic;
  monotonic.monotonic = true;
  int reached = 0;
  for (int e = 0; e < 3; ++e) {
    // Frames whose colour goes forward, then back to subtask 0's colour: the
    // argmax follows the colour back, the cursor must not.
    ColourDataOptions o;
    o.steps = 15;
    o.seed = 91;
    auto episode = MakeColourEpisode(o, e);
    auto back = MakeColourEpisode(o, e + 100);
    std::vector<StepFrames> frames = ToSteps(episode.frames);
    auto tail = ToSteps(back.frames);
    frames.insert(frames.end(), tail.begin(), tail.begin() + 6);  // subtask-0 frames
    const auto expected = ScoreOrDie(*model, frames, *subtasks, monotonic);
    auto session = StreamSession::Create(model, subtasks, monotonic);
    int previous = 0;
    std::vector<std::vector<double>> scores;
    for (size_t t = 0; t < frames.size(); ++t) {
      auto s = session->Step(frames[t]);
      ASSERT_TRUE(s.ok()) << s.status();
      EXPECT_GE(s->subtask, previous) << "step " << t;
      previous = s->subtask;
      ExpectClose(*s, expected[t], absl::StrCat("episode ", e, " step ", t));
      scores.push_back(s->score);
    }
    reached = std::max(reached, previous);
    // The cursor is exactly the relabelling cursor over the same scores.
    CursorOptions cursor;
    cursor.advance_thresholds = subtasks->advance_thresholds();
    cursor.failure_thresholds = subtasks->failure_thresholds();
    RelabelResult relabel = RelabelScores(scores, cursor);
    for (size_t t = 0; t < frames.size(); ++t) EXPECT_EQ(relabel.labels[t], expected[t].subtask) << t;
    // Reset also resets the cursor.
    session->Reset();
    auto s0 = session->Step(frames[0]);
    ASSERT_TRUE(s0.ok());
    EXPECT_EQ(s0->subtask, expected[0].subtask);
  }
  EXPECT_GT(reached, 0) << "the trained model never advanced the cursor";
}

TEST_F(RewardModelTest, ContinuationsScoreAsTheSessionWouldAndLeaveItUnchanged) {
  auto model = LoadOrDie(TrainedModel());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  for (bool monotonic : {false, true}) {
    SCOPED_TRACE(monotonic ? "monotonic" : "argmax");
    SessionOptions options;
    options.monotonic = monotonic;
    const auto history = EpisodeFrames(2, 9);
    auto session = StreamSession::Create(model, subtasks, options);
    StreamOrDie(session.get(), {history.begin(), history.end()});
    // Continuations of different lengths, from other episodes' frames.
    const std::vector<std::vector<StepFrames>> candidates = {
        EpisodeFrames(3, 4), EpisodeFrames(4, 2), EpisodeFrames(5, 6)};
    auto scored = ScoreContinuations(*session, candidates);
    ASSERT_TRUE(scored.ok()) << scored.status();
    ASSERT_EQ(scored->size(), candidates.size());
    for (size_t k = 0; k < candidates.size(); ++k) {
      // Independent reference: a new session sent the history, then the
      // candidate's steps one by one.
      auto reference = StreamSession::Create(model, subtasks, options);
      StreamOrDie(reference.get(), history);
      const auto expected = StreamOrDie(reference.get(), candidates[k]);
      ASSERT_EQ((*scored)[k].size(), expected.size());
      for (size_t j = 0; j < expected.size(); ++j) {
        ExpectClose((*scored)[k][j], expected[j], absl::StrCat("candidate ", k, " step ", j));
      }
    }
    // The session did not move: its next step is the next step of the episode.
    EXPECT_EQ(session->steps(), 9);
    auto untouched = StreamSession::Create(model, subtasks, options);
    StreamOrDie(untouched.get(), history);
    const auto next = EpisodeFrames(2, 10);
    ExpectIdentical(StreamOrDie(session.get(), {next.back()}),
                    StreamOrDie(untouched.get(), {next.back()}));
    // A fork of a session with no step yet scores as a new episode.
    auto empty = StreamSession::Create(model, subtasks, options);
    auto from_start = ScoreContinuations(*empty, {candidates[2]});
    ASSERT_TRUE(from_start.ok()) << from_start.status();
    const auto scratch = ScoreOrDie(*model, candidates[2], *subtasks, options);
    for (size_t j = 0; j < scratch.size(); ++j) {
      ExpectClose((*from_start)[0][j], scratch[j], absl::StrCat("from the start, step ", j));
    }
    EXPECT_EQ(empty->steps(), 0);
  }
}

TEST_F(RewardModelTest, ContinuationsCheckEveryCandidateBeforeScoring) {
  auto model = LoadOrDie(*dir_);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  auto session = StreamSession::Create(model, subtasks);
  StreamOrDie(session.get(), EpisodeFrames(1, 3));
  EXPECT_EQ(ScoreContinuations(*session, {}).status().code(), absl::StatusCode::kInvalidArgument);
  auto empty = ScoreContinuations(*session, {EpisodeFrames(2, 2), {}});
  EXPECT_EQ(empty.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(empty.status().message(), testing::HasSubstr("candidate 1 has no step"));
  std::vector<std::vector<StepFrames>> bad = {EpisodeFrames(2, 2), EpisodeFrames(3, 3)};
  bad[1][2] = {cv::Mat(16, 16, CV_8UC1)};
  auto refused = ScoreContinuations(*session, bad);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(refused.status().message(), testing::HasSubstr("candidate 1 step 2"));
  EXPECT_EQ(session->steps(), 3);
}

TEST_F(RewardModelTest, SubtaskRewardsAreTheRewardOfEverySubtask) {
  auto model = LoadOrDie(TrainedModel());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const std::vector<StepFrames> frames = EpisodeFrames(1, 14);
  SessionOptions all;
  all.subtask_rewards = true;
  const auto with = ScoreOrDie(*model, frames, *subtasks, all);
  const auto without = ScoreOrDie(*model, frames, *subtasks);
  // f(v, z_j) alone: a subtask set of instruction j only.
  std::vector<std::vector<StepScore>> alone;
  for (const std::string& instruction : subtasks->instructions()) {
    alone.push_back(ScoreOrDie(*model, frames, **model->MakeSubtasks({instruction})));
  }
  for (size_t t = 0; t < frames.size(); ++t) {
    EXPECT_TRUE(without[t].subtask_rewards.empty());
    ASSERT_EQ(with[t].subtask_rewards.size(), 3u);
    EXPECT_NEAR(with[t].reward, with[t].subtask_rewards[static_cast<size_t>(with[t].subtask)], kTol);
    // Asking for every subtask's reward does not change the scores.
    EXPECT_EQ(with[t].reward, without[t].reward) << t;
    EXPECT_EQ(with[t].subtask, without[t].subtask) << t;
    EXPECT_EQ(with[t].score, without[t].score) << t;
    for (size_t j = 0; j < 3; ++j) {
      EXPECT_NEAR(with[t].subtask_rewards[j], alone[j][t].reward, kTol) << t << " subtask " << j;
    }
  }
}

TEST_F(RewardModelTest, RewardSignalCursorInSessionsEpisodesAndRelabelling) {
  // The trained model with a reward failure rule: thresholds halfway between
  // the smallest and largest reward each subtask takes on one episode, so
  // that the cursor fails somewhere inside it.
  auto trained = LoadOrDie(TrainedModel());
  const std::vector<StepFrames> frames = EpisodeFrames(2, 16);
  SessionOptions all;
  all.subtask_rewards = true;
  const auto probe = ScoreOrDie(*trained, frames, **trained->TaskSubtasks(testutil::kColourTask), all);
  ModelManifest manifest = trained->manifest();
  TaskInfo& task = manifest.tasks.front();
  task.failure_signal = FailureSignal::kReward;
  task.failure_patience = 2;
  // Dated at the run start, so that the session's flag (raised when the
  // rule fires, patience - 1 steps into the run) follows from failed_from.
  task.failure_onset = FailureOnset::kRunStart;
  task.failure_thresholds.assign(3, 0.0);
  for (size_t k = 0; k < 3; ++k) {
    double lo = 1e9, hi = -1e9;
    for (const StepScore& s : probe) {
      lo = std::min(lo, s.subtask_rewards[k]);
      hi = std::max(hi, s.subtask_rewards[k]);
    }
    task.failure_thresholds[k] = 0.5 * (lo + hi);
  }
  task.reward_percentiles = {{10.0, task.failure_thresholds}};
  const std::string dir = (fs::path(FreshTempDir("reward_signal")) / "model").string();
  RedsNet net = NetworkOf(*trained);
  ASSERT_TRUE(SaveModel(net, manifest, dir).ok());

  auto model = LoadOrDie(dir);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  EXPECT_EQ(subtasks->failure_signal(), FailureSignal::kReward);
  EXPECT_EQ(subtasks->SignalThresholdsAt(FailureSignal::kReward, 10.0), task.failure_thresholds);
  EXPECT_TRUE(subtasks->SignalThresholdsAt(FailureSignal::kReward, 25.0).empty());
  const CursorOptions cursor = model->CursorOptionsFor(*subtasks);
  EXPECT_TRUE(cursor.needs_signal_values());

  SessionOptions monotonic;
  monotonic.monotonic = true;
  const auto expected = ScoreOrDie(*model, frames, *subtasks, monotonic);
  auto session = StreamSession::Create(model, subtasks, monotonic);
  std::vector<std::vector<double>> scores, rewards;
  for (size_t t = 0; t < frames.size(); ++t) {
    auto s = session->Step(frames[t]);
    ASSERT_TRUE(s.ok()) << s.status();
    ExpectClose(*s, expected[t], absl::StrCat("step ", t));
    ASSERT_EQ(s->subtask_rewards.size(), 3u) << "the cursor needs every subtask's reward";
    EXPECT_NEAR(s->reward, s->subtask_rewards[static_cast<size_t>(s->subtask)], kTol);
    scores.push_back(s->score);
    rewards.push_back(s->subtask_rewards);
  }
  EXPECT_TRUE(expected.back().failed) << "the halfway thresholds never fired";
  // The relabelling cursor over the same scores and rewards agrees.
  const RelabelResult relabel = RelabelScores(scores, cursor, rewards);
  ASSERT_GE(relabel.failed_from, 0);
  for (size_t t = 0; t < frames.size(); ++t) {
    EXPECT_EQ(relabel.labels[t], expected[t].subtask) << t;
    EXPECT_EQ(static_cast<int>(t) >= relabel.failed_from + 1, expected[t].failed) << t;
  }
}

// ---------------------------------------------------------------------------
// Subtask sets.

TEST_F(RewardModelTest, TaskSubtasksKnownAndUnknown) {
  auto model = LoadOrDie(*dir_);
  auto known = model->TaskSubtasks(testutil::kColourTask);
  ASSERT_TRUE(known.ok());
  EXPECT_EQ((*known)->instructions(), testutil::ColourInstructions());
  EXPECT_EQ((*known)->advance_thresholds(), (std::vector<double>{0.0, 0.0, 0.0}));
  EXPECT_EQ(model->TaskSubtasks("no_such_task").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(RewardModelTest, MakeSubtasksForUnseenAndKnownInstructions) {
  auto model = LoadOrDie(*dir_);
  auto unseen = model->MakeSubtasks({"grab the kettle", "pour the tea"});
  ASSERT_TRUE(unseen.ok()) << unseen.status();
  EXPECT_EQ((*unseen)->size(), 2);
  EXPECT_TRUE((*unseen)->advance_thresholds().empty());
  EXPECT_EQ((*unseen)->max_expert_reward(), 2.0);
  // Unseen instructions use the normalisation over all tasks.
  EXPECT_EQ((*unseen)->reward_offset(), -1.0);
  EXPECT_EQ((*unseen)->reward_scale(), 4.0);
  auto scores = model->ScoreEpisode(EpisodeFrames(0, 5), **unseen);
  ASSERT_TRUE(scores.ok());
  EXPECT_EQ((*scores)[0].similarity.size(), 2u);
  // The exact instructions of a known task bring its thresholds along.
  auto known = model->MakeSubtasks(testutil::ColourInstructions());
  ASSERT_TRUE(known.ok());
  EXPECT_EQ((*known)->advance_thresholds().size(), 3u);
  EXPECT_EQ(model->MakeSubtasks({}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->MakeSubtasks({"grab", ""}).status().code(), absl::StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------------------------
// Frame validation.

TEST_F(RewardModelTest, ValidateFramesChecksCamerasSizeAndChannels) {
  auto model = LoadOrDie(*dir_);
  const cv::Mat good(16, 16, CV_8UC3, cv::Scalar(1, 2, 3));
  EXPECT_TRUE(model->ValidateFrames({good}).ok());
  EXPECT_EQ(model->ValidateFrames({}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({good, good}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat(16, 15, CV_8UC3)}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat(32, 32, CV_8UC3)}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat(16, 16, CV_8UC1)}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat(16, 16, CV_8UC4)}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat(16, 16, CV_32FC3)}).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(model->ValidateFrames({cv::Mat()}).code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(RewardModelTest, ScoreEpisodeNamesTheBadStep) {
  auto model = LoadOrDie(*dir_);
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  auto frames = EpisodeFrames(0, 6);
  frames[3] = {cv::Mat(16, 16, CV_8UC1)};
  auto scores = model->ScoreEpisode(frames, *subtasks);
  EXPECT_EQ(scores.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(scores.status().message()), HasSubstr("step 3"));
  EXPECT_EQ(model->ScoreEpisode({}, *subtasks).status().code(), absl::StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------------------------
// Corrupt artefacts.

class CorruptArtefactTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = WriteModel(TinyManifest(), 1, "corrupt"); }
  std::string Path(const std::string& name) const { return (fs::path(dir_) / name).string(); }
  absl::StatusCode LoadCode() const { return RewardModel::Load(dir_).status().code(); }
  std::string dir_;
};

TEST_F(CorruptArtefactTest, IntactModelLoads) { EXPECT_EQ(LoadCode(), absl::StatusCode::kOk); }

TEST_F(CorruptArtefactTest, MissingFolderOrManifestIsNotFound) {
  EXPECT_EQ(RewardModel::Load(dir_ + "_missing").status().code(), absl::StatusCode::kNotFound);
  fs::remove(Path("manifest.json"));
  EXPECT_EQ(LoadCode(), absl::StatusCode::kNotFound);
}

TEST_F(CorruptArtefactTest, TruncatedWeightsAreDataLoss) {
  const auto size = fs::file_size(Path("weights.pt"));
  fs::resize_file(Path("weights.pt"), size / 2);
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
}

TEST_F(CorruptArtefactTest, FlippedByteInWeightsIsDataLoss) {
  std::string bytes = *ReadFile(Path("weights.pt"));
  bytes[bytes.size() / 2] ^= 0x5a;
  std::ofstream(Path("weights.pt"), std::ios::binary | std::ios::trunc) << bytes;
  ASSERT_EQ(fs::file_size(Path("weights.pt")), bytes.size());
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
}

TEST_F(CorruptArtefactTest, MissingWeightsAreDataLoss) {
  fs::remove(Path("weights.pt"));
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
}

TEST_F(CorruptArtefactTest, ManifestNotJsonIsDataLoss) {
  std::string text = *ReadFile(Path("manifest.json"));
  std::ofstream(Path("manifest.json"), std::ios::trunc) << text.substr(0, text.size() / 2);
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
  std::ofstream(Path("manifest.json"), std::ios::trunc) << "not json at all";
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
}

void EditManifest(const std::string& path, const std::function<void(nlohmann::json&)>& edit) {
  nlohmann::json json = nlohmann::json::parse(*ReadFile(path));
  edit(json);
  std::ofstream(path, std::ios::trunc) << json.dump(2);
}

TEST_F(CorruptArtefactTest, FutureFormatVersionIsFailedPrecondition) {
  EditManifest(Path("manifest.json"), [](nlohmann::json& j) { j["format_version"] = 99; });
  EXPECT_EQ(LoadCode(), absl::StatusCode::kFailedPrecondition);
}

TEST_F(CorruptArtefactTest, MalformedManifestFieldsAreInvalidArgument) {
  EditManifest(Path("manifest.json"), [](nlohmann::json& j) { j["format"] = "something-else"; });
  EXPECT_EQ(LoadCode(), absl::StatusCode::kInvalidArgument);
  SetUp();
  EditManifest(Path("manifest.json"), [](nlohmann::json& j) { j["architecture"]["embed_dim"] = "wide"; });
  EXPECT_EQ(LoadCode(), absl::StatusCode::kInvalidArgument);
  SetUp();
  EditManifest(Path("manifest.json"), [](nlohmann::json& j) {
    j["tasks"][0]["advance_thresholds"] = {0.1};
  });
  EXPECT_EQ(LoadCode(), absl::StatusCode::kInvalidArgument);
}

TEST_F(CorruptArtefactTest, ValidChecksumOverWrongWeightsIsDataLoss) {
  // Weights of another architecture, re-registered in the manifest so the
  // checksums pass: the rebuild must still fail as DATA_LOSS.
  ArchitectureOptions wide = TinyArchitecture();
  wide.embed_dim = wide.text_dim = 64;
  const std::string other = WriteModel(TinyManifest(wide), 1, "wide");
  fs::copy_file((fs::path(other) / "weights.pt"), Path("weights.pt"), fs::copy_options::overwrite_existing);
  auto manifest = ReadModelManifest(other);  // any valid manifest body
  ASSERT_TRUE(manifest.ok());
  ASSERT_TRUE(WriteManifestWithFiles(TinyManifest(), {"weights.pt"}, dir_).ok());
  EXPECT_EQ(LoadCode(), absl::StatusCode::kDataLoss);
}

TEST_F(CorruptArtefactTest, SavingOverAModelLeavesOneLoadableModelAndNoStaging) {
  const fs::path parent = fs::path(dir_).parent_path();
  ASSERT_TRUE(WriteInitialModel(TinyManifest(), 2, dir_).ok());
  ASSERT_TRUE(WriteInitialModel(TinyManifest(), 2, dir_).ok());
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(parent)) names.push_back(e.path().filename().string());
  EXPECT_EQ(names, std::vector<std::string>{"model"});
  std::vector<std::string> files;
  for (const auto& e : fs::directory_iterator(dir_)) files.push_back(e.path().filename().string());
  std::sort(files.begin(), files.end());
  EXPECT_EQ(files, (std::vector<std::string>{"manifest.json", "weights.pt"}));
  // The new weights (seed 2) are in place, not the old ones (seed 1).
  const std::string seed2 = WriteModel(TinyManifest(), 2, "seed2");
  auto a = LoadOrDie(dir_), b = LoadOrDie(seed2);
  const auto frames = EpisodeFrames(0, 5);
  ExpectIdentical(ScoreOrDie(*a, frames, **a->TaskSubtasks(testutil::kColourTask)),
                  ScoreOrDie(*b, frames, **b->TaskSubtasks(testutil::kColourTask)));
}

// ---------------------------------------------------------------------------
// TorchScript encoders inside an artefact.

TEST(TorchScriptArtefactTest, EncoderIsCopiedIntoTheModel) {
  const std::string root = FreshTempDir("ts_model");
  const std::string encoder = (fs::path(root) / "source_encoder.pt").string();
  {
    torch::jit::Module m("Enc");
    m.register_parameter("w", torch::randn({3 * 16 * 16, 12}) * 0.05, false);
    m.define("def forward(self, x):\n    return torch.matmul(x.flatten(1), self.w)\n");
    m.save(encoder);
  }
  ArchitectureOptions a = TinyArchitecture();
  a.encoder = "torchscript";
  a.encoder_path = encoder;
  a.encoder_input_size = 16;
  a.encoder_normalisation = "none";
  const std::string dir = (fs::path(root) / "model").string();
  ASSERT_TRUE(WriteInitialModel(TinyManifest(a), 1, dir).ok());
  EXPECT_TRUE(fs::exists(fs::path(dir) / "encoder.pt"));
  auto manifest = ReadModelManifest(dir);
  ASSERT_TRUE(manifest.ok());
  EXPECT_EQ(manifest->architecture.encoder_path, "encoder.pt");
  auto before = LoadOrDie(dir);
  const auto frames = EpisodeFrames(0, 5);
  const auto expected = ScoreOrDie(*before, frames, **before->TaskSubtasks(testutil::kColourTask));
  fs::remove(encoder);  // the artefact is self-contained
  auto after = LoadOrDie(dir);
  ExpectIdentical(ScoreOrDie(*after, frames, **after->TaskSubtasks(testutil::kColourTask)), expected);
  // A corrupt copy fails its checksum.
  std::string bytes = *ReadFile((fs::path(dir) / "encoder.pt").string());
  bytes[bytes.size() / 3] ^= 0x11;
  std::ofstream((fs::path(dir) / "encoder.pt").string(), std::ios::binary | std::ios::trunc) << bytes;
  EXPECT_EQ(RewardModel::Load(dir).status().code(), absl::StatusCode::kDataLoss);
}


// ---------------------------------------------------------------------------
// A forward pass that throws: the error is a status, and no session changes.

// A TorchScript encoder (flatten, one weight) that raises on any frame with a
// pure white pixel: the TorchScript interpreter throws
// torch::jit::JITException, a std::runtime_error and not a c10::Error (the
// crash of issue 12 on a batcher thread).
std::string PoisonModel() {
  const std::string root = FreshTempDir("poison_model");
  const std::string encoder = (fs::path(root) / "poison_encoder.pt").string();
  {
    torch::manual_seed(5);
    torch::jit::Module m("Poison");
    m.register_parameter("w", torch::randn({3 * 16 * 16, 12}) * 0.05, false);
    m.define(R"JIT(
def forward(self, x):
    assert bool(torch.max(x) <= 0.99), "poisoned frame"
    return torch.matmul(x.flatten(1), self.w)
)JIT");
    m.save(encoder);
  }
  ArchitectureOptions a = TinyArchitecture();
  a.encoder = "torchscript";
  a.encoder_path = encoder;
  a.encoder_input_size = 16;
  a.encoder_normalisation = "none";
  const std::string dir = (fs::path(root) / "model").string();
  CHECK(WriteInitialModel(TinyManifest(a), 1, dir).ok());
  return dir;
}

// Frames below the poison level (max 229), and one with a white pixel.
std::vector<StepFrames> CleanFrames(int index, int steps) {
  std::vector<StepFrames> frames = EpisodeFrames(index, steps);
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
  out[0].at<cv::Vec3b>(3, 3) = cv::Vec3b(255, 255, 255);
  return out;
}

TEST(FailedForwardPassTest, SessionAfterAFailedStepScoresAsIfItNeverHappened) {
  auto model = LoadOrDie(PoisonModel());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const auto frames = CleanFrames(3, 7);
  for (bool monotonic : {false, true}) {
    SessionOptions options;
    options.monotonic = monotonic;
    auto reference = StreamSession::Create(model, subtasks, options);
    const auto expected = StreamOrDie(reference.get(), frames);
    auto session = StreamSession::Create(model, subtasks, options);
    std::vector<StepScore> got;
    for (size_t t = 0; t < frames.size(); ++t) {
      if (t == 0 || t == 3) {
        // Fails (the first step too: the left padding must not be taken
        // from the failed step).
        auto failed = session->Step(Poisoned(frames[t]));
        EXPECT_EQ(failed.status().code(), absl::StatusCode::kInternal) << failed.status();
        EXPECT_THAT(std::string(failed.status().message()), HasSubstr("poisoned frame"));
        EXPECT_EQ(session->steps(), static_cast<int>(t));
      }
      auto s = session->Step(frames[t]);
      ASSERT_TRUE(s.ok()) << s.status();
      got.push_back(*s);
    }
    ExpectIdentical(got, expected);
  }
}

TEST(FailedForwardPassTest, AFailedBatchFailsEveryStepOfItAndChangesNoSession) {
  auto model = LoadOrDie(PoisonModel());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  const auto a = CleanFrames(1, 5), b = CleanFrames(2, 5);
  auto reference_a = StreamSession::Create(model, subtasks);
  auto reference_b = StreamSession::Create(model, subtasks);
  auto session_a = StreamSession::Create(model, subtasks);
  auto session_b = StreamSession::Create(model, subtasks);
  for (size_t t = 0; t < a.size(); ++t) {
    std::vector<absl::StatusOr<StepScore>> expected, results;
    ASSERT_TRUE(model->ScoreStreamSteps({{reference_a.get(), &a[t]}, {reference_b.get(), &b[t]}},
                                        &expected).ok());
    if (t == 2) {
      // b's step is poisoned: the whole batch fails, a's step too.
      const StepFrames poisoned = Poisoned(b[t]);
      absl::Status status =
          model->ScoreStreamSteps({{session_a.get(), &a[t]}, {session_b.get(), &poisoned}}, &results);
      EXPECT_EQ(status.code(), absl::StatusCode::kInternal) << status;
      ASSERT_EQ(results.size(), 2u);
      EXPECT_EQ(results[0].status().code(), absl::StatusCode::kInternal);
      EXPECT_EQ(results[1].status().code(), absl::StatusCode::kInternal);
      EXPECT_EQ(session_a->steps(), 2);
      EXPECT_EQ(session_b->steps(), 2);
    }
    ASSERT_TRUE(model->ScoreStreamSteps({{session_a.get(), &a[t]}, {session_b.get(), &b[t]}},
                                        &results).ok());
    ASSERT_TRUE(results[0].ok() && results[1].ok());
    ExpectIdentical({*results[0], *results[1]}, {*expected[0], *expected[1]});
  }
  // Whole episodes: INTERNAL, not an exception.
  std::vector<StepFrames> episode = a;
  episode[1] = Poisoned(a[1]);
  EXPECT_EQ(model->ScoreEpisode(episode, *subtasks).status().code(), absl::StatusCode::kInternal);
}

// A failure after every window, cursor and score was computed, just before
// they would be committed (fault hook): nothing of the failed step sticks.
TEST(FailedForwardPassTest, AFailureBeforeTheCommitLeavesWindowsAndCursorsAsTheyWere) {
  auto model = LoadOrDie(PoisonModel());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  SessionOptions monotonic;
  monotonic.monotonic = true;
  const auto a = CleanFrames(4, 7), b = CleanFrames(5, 7);
  auto reference_a = StreamSession::Create(model, subtasks, monotonic);
  auto reference_b = StreamSession::Create(model, subtasks);
  const auto expected_a = StreamOrDie(reference_a.get(), a);
  const auto expected_b = StreamOrDie(reference_b.get(), b);
  auto session_a = StreamSession::Create(model, subtasks, monotonic);
  auto session_b = StreamSession::Create(model, subtasks);
  std::vector<StepScore> got_a, got_b;
  for (size_t t = 0; t < a.size(); ++t) {
    if (t == 0 || t == 2 || t == 5) {
      // Other frames than the step's (so a stuck window would show).
      SetStreamFaultHookForTesting([](const char* stage) {
        if (std::string(stage) == "scored") throw std::runtime_error("injected fault");
      });
      std::vector<absl::StatusOr<StepScore>> failed;
      absl::Status status = model->ScoreStreamSteps(
          {{session_a.get(), &b[(t + 3) % b.size()]}, {session_b.get(), &a[(t + 1) % a.size()]}},
          &failed);
      SetStreamFaultHookForTesting(nullptr);
      EXPECT_EQ(status.code(), absl::StatusCode::kInternal) << status;
      EXPECT_THAT(std::string(status.message()), HasSubstr("injected fault"));
      EXPECT_EQ(session_a->steps(), static_cast<int>(t));
      EXPECT_EQ(session_b->steps(), static_cast<int>(t));
    }
    // One session per call, as the references were scored.
    auto sa = session_a->Step(a[t]);
    auto sb = session_b->Step(b[t]);
    ASSERT_TRUE(sa.ok() && sb.ok());
    got_a.push_back(*sa);
    got_b.push_back(*sb);
  }
  ExpectIdentical(got_a, expected_a);
  ExpectIdentical(got_b, expected_b);
}

}  // namespace
}  // namespace reds
