// Tests for model/evaluation.h: Evaluate's expert / non-expert split and
// frame counts (checked against the metrics computed by hand from the
// per-episode scores) and FormatEvalTable.
#include "model/evaluation.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/reward_metrics.h"
#include "model/cursor.h"
#include "model/trainer.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::OpenOrDie;
using testutil::LoadOrDie;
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

struct Expected {
  int episodes = 0;
  std::vector<double> predicted, truth, truth_failure;
  std::vector<int> predicted_subtask, true_subtask;
  int later = 0;
  DetectionCounts frames, episodes_detected;
};

// The metrics of EvaluateEpisodes recomputed from ScoreDatasetEpisode.
void Accumulate(const RewardModel& model, const Episode& episode, bool monotonic, Expected* out) {
  const EpisodeInfo& info = episode.info();
  auto scores = ScoreDatasetEpisode(model, episode, monotonic);
  ASSERT_TRUE(scores.ok()) << scores.status();
  out->episodes++;
  for (int t = 0; t < info.num_steps; ++t) {
    const int label = info.labels[static_cast<size_t>(t)];
    if (label < 0) continue;
    out->predicted.push_back((*scores)[static_cast<size_t>(t)].reward);
    out->truth.push_back(label + 1.0);
    out->truth_failure.push_back(info.failed_at(t) ? -1.0 : label + 1.0);
    out->later += (*scores)[static_cast<size_t>(t)].subtask > label ? 1 : 0;
    out->predicted_subtask.push_back((*scores)[static_cast<size_t>(t)].subtask);
    out->true_subtask.push_back(info.failed_at(t) ? kUnlabelled : label);
  }
  // Failure detection: the model's cursor over the same scores.
  std::vector<std::vector<double>> per_step;
  for (const StepScore& s : *scores) per_step.push_back(s.score);
  auto subtasks = *model.TaskSubtasks(info.task);
  const RelabelResult detected = RelabelScores(per_step, model.CursorOptionsFor(*subtasks));
  out->frames.Add(detected.failed_from, info.failed_from, info.num_steps);
  out->episodes_detected.Add(detected.failed_from >= 0 ? 0 : -1, info.failed_from >= 0 ? 0 : -1, 1);
}

void ExpectRow(const EvalRow& row, const std::string& split, const Expected& e) {
  EXPECT_EQ(row.split, split);
  EXPECT_EQ(row.episodes, e.episodes) << split;
  EXPECT_EQ(row.frames, static_cast<int>(e.truth.size())) << split;
  auto epic = EpicDistance(e.predicted, e.truth);
  ASSERT_TRUE(epic.ok());
  EXPECT_NEAR(row.epic, *epic, 1e-9) << split;
  auto epic_failure = EpicDistance(e.predicted, e.truth_failure);
  ASSERT_TRUE(epic_failure.ok());
  EXPECT_NEAR(row.epic_failure, *epic_failure, 1e-9) << split;
  // The colour data has no dense reward.
  EXPECT_TRUE(std::isnan(row.epic_dense)) << split;
  EXPECT_EQ(row.dense_frames, 0) << split;
  EXPECT_NEAR(row.later_share, static_cast<double>(e.later) / e.truth.size(), 1e-12) << split;
  EXPECT_EQ(row.cursor_detection.frames.true_positive, e.frames.true_positive) << split;
  EXPECT_EQ(row.cursor_detection.frames.false_positive, e.frames.false_positive) << split;
  EXPECT_EQ(row.cursor_detection.frames.false_negative, e.frames.false_negative) << split;
  EXPECT_EQ(row.cursor_detection.episodes.true_positive, e.episodes_detected.true_positive) << split;
  EXPECT_EQ(row.cursor_detection.episodes.false_positive, e.episodes_detected.false_positive) << split;
  EXPECT_NEAR(row.precision, SubtaskPrecision(e.predicted_subtask, e.true_subtask), 1e-12) << split;
}

class EvaluationTest : public ::testing::TestWithParam<bool> {};

TEST_P(EvaluationTest, SplitsExpertAndNonExpertAndCountsLabelledFrames) {
  const bool monotonic = GetParam();
  auto data = OpenOrDie(WriteMixedData());
  auto model = LoadOrDie(InitialModel());
  auto rows = Evaluate(*model, *data, monotonic);
  ASSERT_TRUE(rows.ok()) << rows.status();
  ASSERT_EQ(rows->size(), 3u);
  // 3 x 20 expert frames; rollouts: 15 - 5 unlabelled + 15 (failure phase
  // included for EPIC); the unlabelled rollout is skipped.
  EXPECT_EQ((*rows)[0].frames, 60);
  EXPECT_EQ((*rows)[1].frames, 25);
  EXPECT_EQ((*rows)[2].frames, 85);
  Expected expert, other, all;
  for (int i = 0; i < data->num_episodes(); ++i) {
    const Episode& episode = data->episode(i);
    const auto& labels = episode.info().labels;
    if (std::none_of(labels.begin(), labels.end(), [](int l) { return l >= 0; })) continue;
    Accumulate(*model, episode, monotonic,
               episode.info().source == EpisodeSource::kExpert ? &expert : &other);
    Accumulate(*model, episode, monotonic, &all);
  }
  ExpectRow((*rows)[0], "expert", expert);
  ExpectRow((*rows)[1], "non-expert", other);
  ExpectRow((*rows)[2], "all", all);
  EXPECT_EQ((*rows)[0].episodes, 3);
  EXPECT_EQ((*rows)[1].episodes, 2);
  // Failed frames are not counted for precision: 10 + 10 rollout frames.
  int counted = 0;
  for (int s : other.true_subtask) counted += s >= 0;
  EXPECT_EQ(counted, 20);
}

INSTANTIATE_TEST_SUITE_P(ArgmaxAndCursor, EvaluationTest, ::testing::Bool());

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
