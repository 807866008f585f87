// Tests for model/evaluation.h. Evaluate's aggregation is checked on a
// scripted model whose per-step scores, subtasks, rewards and confidences are
// chosen by hand, against EPIC distances, precisions, detection counts and
// ROC-AUCs worked out by hand below (not recomputed with the production
// metric functions); a real untrained model checks the frame and episode
// counts of the expert / non-expert split; FormatEvalTable and
// EvalRowsToJson.
#include "model/evaluation.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::LoadOrDie;
using testutil::OpenOrDie;
using testutil::TinyArchitecture;
using testutil::TinyManifest;
using ::testing::HasSubstr;

std::string TrainedModel() { return testutil::BrieflyTrainedColourModel(); }
std::string WriteMixedData() { return testutil::WriteMixedColourData(); }

std::string InitialModel() {
  const std::string dir = (fs::path(FreshTempDir("eval_init")) / "model").string();
  CHECK(WriteInitialModel(TinyManifest(), 4, dir).ok());
  return dir;
}

// ---------------------------------------------------------------------------
// A scripted model: every episode's frames are filled with one grey level,
// its key, and ScoreEpisode returns the StepScores scripted for that key
// (whatever the options; it records whether a monotonic cursor was asked
// for). One task, "pick", of two subtasks, with hand-set cursor thresholds.

constexpr char kTask[] = "pick";
const std::vector<std::string>& PickInstructions() {
  static const auto* instructions = new std::vector<std::string>{"reach", "lift"};
  return *instructions;
}

class ScriptedSubtasks : public Subtasks {
 public:
  const std::vector<std::string>& instructions() const override { return PickInstructions(); }
  // Advance on any positive score; fail below 0.5 for one step.
  const std::vector<double>& advance_thresholds() const override { return advance_; }
  const std::vector<double>& failure_thresholds() const override { return failure_; }
  double max_expert_reward() const override { return 1.0; }
  double reward_offset() const override { return 0.0; }
  double reward_scale() const override { return 1.0; }
  int failure_patience() const override { return 1; }
  FailureSignal failure_signal() const override { return FailureSignal::kSimilarity; }
  FailureOnset failure_onset() const override { return FailureOnset::kRunStart; }
  // The paper's rule reads the 75th percentile: 0.85 for both subtasks.
  std::vector<double> SignalThresholdsAt(FailureSignal signal, double percentile) const override {
    if (signal == FailureSignal::kSimilarity && percentile == 75.0) return {0.85, 0.85};
    return {};
  }

 private:
  std::vector<double> advance_ = {0.0, 0.0};
  std::vector<double> failure_ = {0.5, 0.5};
};

struct ScriptedStep {
  std::vector<double> score;  // (m)
  int subtask = 0;
  double reward = 0.0;
  double confidence = 0.0;
};

class ScriptedModel : public RewardModel {
 public:
  explicit ScriptedModel(std::map<int, std::vector<ScriptedStep>> episodes)
      : episodes_(std::move(episodes)) {
    manifest_.architecture = TinyArchitecture(8, {"front"});
  }
  const ModelManifest& manifest() const override { return manifest_; }
  std::string serving_forward() const override { return "scripted"; }
  absl::StatusOr<std::shared_ptr<const Subtasks>> TaskSubtasks(const std::string& task) const override {
    if (task != kTask) return absl::NotFoundError(task);
    return std::make_shared<ScriptedSubtasks>();
  }
  absl::StatusOr<std::shared_ptr<const Subtasks>> MakeSubtasks(
      const std::vector<std::string>&) const override {
    return absl::UnimplementedError("scripted model: training task only");
  }
  absl::StatusOr<std::vector<StepScore>> ScoreEpisode(const std::vector<StepFrames>& frames,
                                                      const Subtasks&, int, ScoreTiming*,
                                                      const SessionOptions& options) const override {
    if (frames.empty() || frames[0].empty()) return absl::InvalidArgumentError("no frames");
    const int key = frames[0][0].at<cv::Vec3b>(0, 0)[0];
    auto it = episodes_.find(key);
    if (it == episodes_.end()) return absl::NotFoundError("no script for this episode");
    if (it->second.size() != frames.size()) return absl::InvalidArgumentError("wrong length");
    monotonic_requests_ += options.monotonic ? 1 : 0;
    std::vector<StepScore> out;
    for (const ScriptedStep& s : it->second) {
      StepScore score;
      score.score = s.score;
      score.subtask = s.subtask;
      score.reward = s.reward;
      score.confidence = s.confidence;
      out.push_back(score);
    }
    return out;
  }
  absl::Status ScoreStreamSteps(const std::vector<StreamStep>&,
                                std::vector<absl::StatusOr<StepScore>>*, ScoreTiming*) const override {
    return absl::UnimplementedError("scripted model");
  }
  absl::Status ValidateFrames(const StepFrames&) const override { return absl::OkStatus(); }
  int monotonic_requests() const { return monotonic_requests_; }

 private:
  ModelManifest manifest_;
  std::map<int, std::vector<ScriptedStep>> episodes_;
  mutable int monotonic_requests_ = 0;
};

// Episode keys (their frames' grey level).
constexpr int kExpertKey = 10, kRolloutKey = 20, kUnlabelledKey = 30;

// One episode of the "pick" task whose every frame is grey level `key`.
void AddScriptedEpisode(DatasetWriter* writer, int key, EpisodeSource source,
                        std::vector<int> labels, int failed_from, std::vector<float> dense = {}) {
  EpisodeInfo info;
  info.task = kTask;
  info.instructions = PickInstructions();
  info.cameras = {"front"};
  info.num_steps = static_cast<int>(labels.size());
  info.height = info.width = 8;
  info.labels = std::move(labels);
  info.failed_from = failed_from;
  info.success = failed_from < 0;
  info.source = source;
  info.dense_reward = std::move(dense);
  std::vector<std::vector<cv::Mat>> frames(1);
  for (int t = 0; t < info.num_steps; ++t) frames[0].push_back(cv::Mat(8, 8, CV_8UC3, cv::Scalar::all(key)));
  auto added = writer->Add(info, frames);
  CHECK(added.ok()) << added.status();
}

// The data and the script:
//   expert A (key 10): labels 0 0 1 1, no failure, no dense reward;
//     scripted subtask 0 1 1 1, reward 1 2 3 4, confidence .9 .8 .7 .6,
//     scores (.9 .1) (.8 .2) (.2 .9) (.1 .9).
//   rollout B (key 20): labels 0 1 1 1, failure from step 2, dense reward
//     0 .5 1 1; scripted subtask 0 0 1 0, reward 0 2 1 1, confidence .5 .4
//     .1 .75, scores (.9 .1) (.8 .3) (.6 .1) (.2 .1).
//   rollout C (key 30): no label at all (skipped; it has no script).
std::map<int, std::vector<ScriptedStep>> Script() {
  return {{kExpertKey,
           {{{0.9, 0.1}, 0, 1.0, 0.9}, {{0.8, 0.2}, 1, 2.0, 0.8}, {{0.2, 0.9}, 1, 3.0, 0.7},
            {{0.1, 0.9}, 1, 4.0, 0.6}}},
          {kRolloutKey,
           {{{0.9, 0.1}, 0, 0.0, 0.5}, {{0.8, 0.3}, 0, 2.0, 0.4}, {{0.6, 0.1}, 1, 1.0, 0.1},
            {{0.2, 0.1}, 0, 1.0, 0.75}}}};
}

// EPIC distance for a hand-computed Pearson correlation.
double Epic(double rho) { return std::sqrt((1.0 - rho) / 2.0); }

void ExpectCounts(const DetectionCounts& c, int tp, int fp, int fn, int tn, const std::string& what) {
  EXPECT_EQ(c.true_positive, tp) << what;
  EXPECT_EQ(c.false_positive, fp) << what;
  EXPECT_EQ(c.false_negative, fn) << what;
  EXPECT_EQ(c.true_negative, tn) << what;
}

class EvaluationTest : public ::testing::TestWithParam<bool> {};

TEST_P(EvaluationTest, MatchesHandComputedMetricsPerSplit) {
  const bool monotonic = GetParam();
  const std::string dir = (fs::path(FreshTempDir("eval_scripted")) / "data").string();
  {
    auto writer = DatasetWriter::Create(dir);
    ASSERT_TRUE(writer.ok()) << writer.status();
    AddScriptedEpisode(writer->get(), kExpertKey, EpisodeSource::kExpert, {0, 0, 1, 1}, -1);
    AddScriptedEpisode(writer->get(), kRolloutKey, EpisodeSource::kRollout, {0, 1, 1, 1}, 2,
                       {0.0f, 0.5f, 1.0f, 1.0f});
    AddScriptedEpisode(writer->get(), kUnlabelledKey, EpisodeSource::kRollout,
                       {kUnlabelled, kUnlabelled, kUnlabelled}, -1);
  }
  auto data = OpenOrDie(dir);
  ScriptedModel model(Script());
  auto rows = Evaluate(model, *data, monotonic);
  ASSERT_TRUE(rows.ok()) << rows.status();
  ASSERT_EQ(rows->size(), 3u);
  const EvalRow& expert = (*rows)[0];
  const EvalRow& other = (*rows)[1];
  const EvalRow& all = (*rows)[2];
  EXPECT_EQ(expert.split, "expert");
  EXPECT_EQ(other.split, "non-expert");
  EXPECT_EQ(all.split, "all");
  // The unlabelled rollout is never scored; the others once each, with the
  // rule asked for.
  EXPECT_EQ(model.monotonic_requests(), monotonic ? 2 : 0);
  EXPECT_EQ(expert.episodes, 1);
  EXPECT_EQ(other.episodes, 1);
  EXPECT_EQ(all.episodes, 2);
  EXPECT_EQ(expert.frames, 4);
  EXPECT_EQ(other.frames, 4);
  EXPECT_EQ(all.frames, 8);

  // EPIC = sqrt((1 - rho) / 2), rho = cov / (sd sd), by hand (sums of
  // deviation products / squares):
  //   A: reward 1 2 3 4 vs label + 1 = 1 1 2 2: 2 / sqrt(5 * 1).
  //   B: reward 0 2 1 1 vs 1 2 2 2: 1 / sqrt(2 * 3/4) = sqrt(2/3); vs the
  //      failure convention 1 2 -1 -1: 1 / sqrt(2 * 27/4) = sqrt(2/27); vs the
  //      dense reward 0 .5 1 1: (1/2) / sqrt(2 * 11/16) = sqrt(2/11).
  //   A + B: 1 2 3 4 0 2 1 1 vs 1 1 2 2 1 2 2 2: (9/4) / sqrt(23/2 * 15/8) =
  //      sqrt(27/115); vs 1 1 2 2 1 2 -1 -1: (27/4) / sqrt(23/2 * 87/8) =
  //      sqrt(243/667).
  EXPECT_NEAR(expert.epic, Epic(2.0 / std::sqrt(5.0)), 1e-9);
  EXPECT_NEAR(expert.epic_failure, Epic(2.0 / std::sqrt(5.0)), 1e-9);  // no failure phase
  EXPECT_NEAR(other.epic, Epic(std::sqrt(2.0 / 3.0)), 1e-9);
  EXPECT_NEAR(other.epic_failure, Epic(std::sqrt(2.0 / 27.0)), 1e-9);
  EXPECT_NEAR(all.epic, Epic(std::sqrt(27.0 / 115.0)), 1e-9);
  EXPECT_NEAR(all.epic_failure, Epic(std::sqrt(243.0 / 667.0)), 1e-9);
  // Only B has a dense reward.
  EXPECT_TRUE(std::isnan(expert.epic_dense));
  EXPECT_EQ(expert.dense_frames, 0);
  EXPECT_NEAR(other.epic_dense, Epic(std::sqrt(2.0 / 11.0)), 1e-9);
  EXPECT_EQ(other.dense_frames, 4);
  EXPECT_NEAR(all.epic_dense, Epic(std::sqrt(2.0 / 11.0)), 1e-9);
  EXPECT_EQ(all.dense_frames, 4);

  // Precision over labelled frames outside failure phases: A 3 of 4 (step 1
  // says 1 for label 0); B 1 of its 2 frames before the failure. Later
  // subtask: A's step 1 only.
  EXPECT_DOUBLE_EQ(expert.precision, 3.0 / 4.0);
  EXPECT_DOUBLE_EQ(other.precision, 1.0 / 2.0);
  EXPECT_DOUBLE_EQ(all.precision, 4.0 / 6.0);
  EXPECT_DOUBLE_EQ(expert.later_share, 1.0 / 4.0);
  EXPECT_DOUBLE_EQ(other.later_share, 0.0);
  EXPECT_DOUBLE_EQ(all.later_share, 1.0 / 8.0);

  // The calibrated cursor (fail below 0.5): A advances at step 2 and never
  // fails; B stays in subtask 0 and fails at step 3 (0.2), one step after its
  // labelled failure: per frame 1 caught, 1 missed.
  ExpectCounts(expert.cursor_detection.frames, 0, 0, 0, 4, "expert cursor frames");
  ExpectCounts(expert.cursor_detection.episodes, 0, 0, 0, 1, "expert cursor episodes");
  ExpectCounts(other.cursor_detection.frames, 1, 0, 1, 2, "rollout cursor frames");
  ExpectCounts(other.cursor_detection.episodes, 1, 0, 0, 0, "rollout cursor episodes");
  ExpectCounts(all.cursor_detection.frames, 1, 0, 1, 6, "all cursor frames");
  ExpectCounts(all.cursor_detection.episodes, 1, 0, 0, 1, "all cursor episodes");
  // The paper's rule (0.85, patience 1) fails both at step 1 (0.8): a false
  // alarm on A (3 frames), one frame early on B.
  ExpectCounts(expert.paper_detection.frames, 0, 3, 0, 1, "expert paper frames");
  ExpectCounts(expert.paper_detection.episodes, 0, 1, 0, 0, "expert paper episodes");
  ExpectCounts(other.paper_detection.frames, 2, 1, 0, 1, "rollout paper frames");
  ExpectCounts(other.paper_detection.episodes, 1, 0, 0, 0, "rollout paper episodes");
  ExpectCounts(all.paper_detection.frames, 2, 4, 0, 2, "all paper frames");
  ExpectCounts(all.paper_detection.episodes, 1, 1, 0, 0, "all paper episodes");

  // Confidence: A's mean .75; B's .45 before its failure and .425 in it
  // (.1, .75). AUC of the experts' .9 .8 .7 .6 against .1 and .75: 6 of the
  // 8 pairs ordered right.
  EXPECT_NEAR(expert.mean_confidence, 0.75, 1e-12);
  EXPECT_TRUE(std::isnan(expert.failure_confidence));
  EXPECT_TRUE(std::isnan(expert.confidence_auc));
  EXPECT_NEAR(other.mean_confidence, 0.45, 1e-12);
  EXPECT_NEAR(other.failure_confidence, 0.425, 1e-12);
  EXPECT_DOUBLE_EQ(other.confidence_auc, 0.75);
  EXPECT_NEAR(all.mean_confidence, 0.65, 1e-12);
  EXPECT_NEAR(all.failure_confidence, 0.425, 1e-12);
  EXPECT_DOUBLE_EQ(all.confidence_auc, 0.75);
}

INSTANTIATE_TEST_SUITE_P(ArgmaxAndCursor, EvaluationTest, ::testing::Bool());

// The split and the frame counts on a real (untrained) network.
TEST(EvaluationSplitTest, SplitsExpertAndNonExpertAndCountsLabelledFrames) {
  auto data = OpenOrDie(WriteMixedData());
  auto model = LoadOrDie(InitialModel());
  auto rows = Evaluate(*model, *data);
  ASSERT_TRUE(rows.ok()) << rows.status();
  ASSERT_EQ(rows->size(), 3u);
  // 3 x 20 expert frames; rollouts: 15 - 5 unlabelled + 15 (failure phase
  // included for EPIC); the unlabelled rollout is skipped.
  EXPECT_EQ((*rows)[0].frames, 60);
  EXPECT_EQ((*rows)[1].frames, 25);
  EXPECT_EQ((*rows)[2].frames, 85);
  EXPECT_EQ((*rows)[0].episodes, 3);
  EXPECT_EQ((*rows)[1].episodes, 2);
  EXPECT_EQ((*rows)[2].episodes, 5);
  // The colour data has no dense reward.
  EXPECT_TRUE(std::isnan((*rows)[2].epic_dense));
  EXPECT_EQ((*rows)[2].dense_frames, 0);
}

TEST(EvaluationErrorsTest, MissingCameraIsInvalidArgument) {
  auto data = OpenOrDie(WriteMixedData());
  const std::string dir = (fs::path(FreshTempDir("eval_cam")) / "model").string();
  ASSERT_TRUE(WriteInitialModel(TinyManifest(TinyArchitecture(16, {"front", "top"})), 1, dir).ok());
  auto model = LoadOrDie(dir);
  EXPECT_EQ(Evaluate(*model, *data).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ScoreDatasetEpisode(*model, data->episode(0)).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// The calibrated thresholds must let the monotonic cursor follow expert
// episodes of the training task: the model identifies every subtask of these
// episodes with the argmax rule, so a cursor that fails or stalls on them is
// miscalibrated.
TEST(MonotonicCursorTest, FollowsExpertEpisodesOfTheTrainingTaskWithoutFailing) {
  auto model = LoadOrDie(TrainedModel());
  ColourDataOptions o;
  o.episodes = 4;
  // The advance threshold is the 75th percentile of a subtask's expert
  // scores (REDS_SPEC.md), so a subtask must last long enough for a few of its
  // frames to clear it: 20 steps per subtask here.
  o.steps = 60;
  o.seed = 3;  // the training distribution
  const std::string dir = (fs::path(FreshTempDir("cursor")) / "data").string();
  ASSERT_TRUE(testutil::WriteColourDataset(dir, o).ok());
  auto data = OpenOrDie(dir);
  auto argmax = Evaluate(*model, *data, /*monotonic=*/false);
  ASSERT_TRUE(argmax.ok());
  ASSERT_GE((*argmax)[0].precision, 0.95) << "the model itself is not good enough for this test";
  for (int i = 0; i < data->num_episodes(); ++i) {
    auto scores = ScoreDatasetEpisode(*model, data->episode(i), /*monotonic=*/true);
    ASSERT_TRUE(scores.ok());
    int failed_at = -1;
    for (size_t t = 0; t < scores->size(); ++t) {
      if ((*scores)[t].failed && failed_at < 0) failed_at = static_cast<int>(t);
    }
    EXPECT_EQ(failed_at, -1) << "expert episode " << i << " failed at step " << failed_at;
    EXPECT_EQ(scores->back().subtask, 2) << "expert episode " << i;
  }
}

TEST(FormatEvalTableTest, PrintsEveryRowAndColumn) {
  EvalRow expert;
  expert.split = "expert";
  expert.episodes = 3;
  expert.frames = 60;
  expert.epic = 0.1234;
  expert.epic_failure = 0.4321;
  expert.epic_dense = std::nan("");
  expert.precision = 0.95;
  expert.later_share = 0.025;
  expert.cursor_detection.frames.Add(/*detected_from=*/5, /*failed_from=*/10, 20);
  expert.mean_confidence = 0.4567;
  expert.failure_confidence = std::nan("");
  expert.confidence_auc = std::nan("");
  EvalRow empty;
  empty.split = "non-expert";
  EvalRow all = expert;
  all.split = "all";
  all.failure_confidence = 0.0512;
  all.confidence_auc = 0.9321;
  const std::string table = FormatEvalTable({expert, empty, all});
  std::vector<std::string> lines = absl::StrSplit(table, '\n', absl::SkipEmpty());
  // Header, rule, 3 rows; then twice a caption, header, rule, 3 rows
  // (confidence, failure detection).
  ASSERT_EQ(lines.size(), 17u) << table;
  EXPECT_THAT(lines[0], HasSubstr("EPIC labels"));
  EXPECT_THAT(lines[0], HasSubstr("EPIC failure -1"));
  EXPECT_THAT(lines[0], HasSubstr("EPIC dense"));
  EXPECT_THAT(lines[0], HasSubstr("later subtask"));
  EXPECT_THAT(lines[2], HasSubstr("| expert | 3 | 60 | 0.123 | 0.432 | - | 95.0% | 2.5% |"));
  EXPECT_THAT(lines[3], HasSubstr("| non-expert | 0 | 0 | - |"));
  EXPECT_THAT(lines[4], HasSubstr("| all |"));
  EXPECT_THAT(lines[5], HasSubstr("confidence"));
  EXPECT_THAT(lines[6], HasSubstr("| split | confidence | in failure | AUC |"));
  EXPECT_THAT(lines[8], HasSubstr("| expert | 0.457 | - | - |"));
  EXPECT_THAT(lines[10], HasSubstr("| all | 0.457 | 0.051 | 0.932 |"));
  EXPECT_THAT(lines[11], HasSubstr("failure detection"));
  EXPECT_THAT(lines[12], HasSubstr("cursor F1"));
  // 15 frames flagged (from step 5), 10 truly failed (from step 10), all 10 caught.
  EXPECT_THAT(lines[14], HasSubstr("| expert | 66.7% | 100.0% | 0.80 |"));
  EXPECT_THAT(lines[14], HasSubstr("| - | - | - | - |"));  // no paper rule stored
}

TEST(EvalRowsToJsonTest, NamesEveryMetricAndWritesNaNAsNull) {
  EvalRow row;
  row.split = "expert";
  row.frames = 4;
  row.epic = 0.5;
  row.epic_dense = std::nan("");
  const nlohmann::json json = EvalRowsToJson({row});
  EXPECT_EQ(json["expert"]["epic_labels"].get<double>(), 0.5);
  EXPECT_TRUE(json["expert"]["epic_dense"].is_null());
  EXPECT_TRUE(json["expert"]["cursor_detection"].contains("frame_f1"));
  EXPECT_EQ(json["expert"]["mean_confidence"].get<double>(), 0.0);
  row.confidence_auc = std::nan("");
  EXPECT_TRUE(EvalRowsToJson({row})["expert"]["confidence_auc"].is_null());
}

}  // namespace
}  // namespace reds
