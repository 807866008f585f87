// Tests for model/evaluation.h: Evaluate's expert / non-expert split and
// frame counts (checked against the metrics computed by hand from the
// per-episode scores), RelabelDataset and FormatEvalTable.
#include "model/evaluation.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/internal/model_io.h"
#include "model/reward_metrics.h"
#include "model/relabel.h"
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

// Two cameras; 3 experts (20 steps), 2 labelled rollouts (15 steps; the first
// has its first 5 steps unlabelled, the second fails from step 10) and one
// rollout without any label.
std::string WriteMixedData() {
  const std::string dir = (fs::path(FreshTempDir("eval_data")) / "data").string();
  auto writer = DatasetWriter::Create(dir);
  CHECK(writer.ok());
  ColourDataOptions o;
  o.cameras = {"front", "wrist"};
  o.steps = 20;
  for (int i = 0; i < 3; ++i) {
    auto e = testutil::MakeColourEpisode(o, i);
    CHECK((*writer)->Add(e.info, e.frames).ok());
  }
  o.steps = 15;
  o.source = EpisodeSource::kRollout;
  o.seed = 5;
  for (int i = 0; i < 3; ++i) {
    if (i == 1) o.failed_from = 10;
    auto e = testutil::MakeColourEpisode(o, i);
    if (i == 0) std::fill(e.info.labels.begin(), e.info.labels.begin() + 5, kUnlabelled);
    if (i == 2) std::fill(e.info.labels.begin(), e.info.labels.end(), kUnlabelled);
    auto added = (*writer)->Add(e.info, e.frames);
    CHECK(added.ok()) << added.status();
    o.failed_from = -1;
  }
  return dir;
}

// A briefly trained single-camera ("front") model, so relabelling really
// moves through the subtasks.
std::string TrainedModel() {
  static std::string* dir = nullptr;
  if (dir != nullptr) return *dir;
  ColourDataOptions o;
  o.episodes = 8;
  o.steps = 18;
  o.seed = 3;
  TrainOptions t = testutil::ColourTrainOptions(80);
  t.warmup_steps = 10;
  t.shift_pad = 1;
  t.color_jitter = 0.05;
  dir = new std::string(testutil::TrainColourModel(FreshTempDir("eval_model"), o, t));
  return *dir;
}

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
  const std::string out = (fs::path(FreshTempDir("eval_cam_out")) / "relabelled").string();
  EXPECT_EQ(RelabelDataset(*model, *data, out).code(), absl::StatusCode::kInvalidArgument);
}

// The trained model re-saved with every failure threshold at `threshold`, or
// without failure thresholds (nullopt) so that relabelling tests see the
// advance rule alone.
std::string TrainedModelWithFailureThresholds(std::optional<double> threshold) {
  auto model = LoadOrDie(TrainedModel());
  ModelManifest manifest = model->manifest();
  for (TaskInfo& task : manifest.tasks) {
    task.failure_thresholds.clear();
    if (threshold.has_value()) task.failure_thresholds.assign(task.instructions.size(), *threshold);
  }
  const std::string dir = (fs::path(FreshTempDir("failure_thresholds")) / "model").string();
  RedsNet net = NetworkOf(*model);
  CHECK(SaveModel(net, manifest, dir).ok());
  return dir;
}
std::string TrainedModelWithoutFailureThresholds() {
  return TrainedModelWithFailureThresholds(std::nullopt);
}

TEST(RelabelDatasetTest, RelabelsRolloutsCumulativelyAndCopiesEverythingElse) {
  auto model = LoadOrDie(TrainedModelWithoutFailureThresholds());
  auto data = OpenOrDie(WriteMixedData());
  const std::string out = (fs::path(FreshTempDir("relabel")) / "relabelled").string();
  ASSERT_TRUE(RelabelDataset(*model, *data, out).ok());
  auto relabelled = Dataset::Open(out);
  ASSERT_TRUE(relabelled.ok()) << relabelled.status();
  ASSERT_EQ((*relabelled)->num_episodes(), data->num_episodes());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  int max_label = 0;
  for (int i = 0; i < data->num_episodes(); ++i) {
    const Episode& in = data->episode(i);
    const Episode& got = (*relabelled)->episode(i);
    const EpisodeInfo& a = in.info();
    const EpisodeInfo& b = got.info();
    EXPECT_EQ(b.task, a.task);
    EXPECT_EQ(b.instructions, a.instructions);
    EXPECT_EQ(b.cameras, a.cameras);
    EXPECT_EQ(b.num_steps, a.num_steps);
    EXPECT_EQ(b.success, a.success);
    if (a.source == EpisodeSource::kExpert) {
      EXPECT_EQ(b.source, EpisodeSource::kExpert) << i;
      EXPECT_EQ(b.labels, a.labels) << i;
      EXPECT_EQ(b.failed_from, a.failed_from) << i;
    } else {
      EXPECT_EQ(b.source, EpisodeSource::kRelabelled) << i;
      ASSERT_EQ(b.labels.size(), static_cast<size_t>(a.num_steps));
      for (size_t t = 0; t < b.labels.size(); ++t) {
        EXPECT_GE(b.labels[t], 0) << i << " " << t;
        EXPECT_LT(b.labels[t], 3) << i << " " << t;
        if (t > 0) {
          EXPECT_GE(b.labels[t], b.labels[t - 1]) << "episode " << i << " step " << t;
        }
        max_label = std::max(max_label, b.labels[t]);
      }
      // Exactly the cursor over the model's scores with the task thresholds.
      auto scores = ScoreDatasetEpisode(*model, in);
      ASSERT_TRUE(scores.ok());
      std::vector<std::vector<double>> per_step;
      for (const StepScore& s : *scores) per_step.push_back(s.score);
      const CursorOptions cursor = model->CursorOptionsFor(*subtasks);
      RelabelResult expected = RelabelScores(per_step, cursor);
      EXPECT_EQ(b.labels, expected.labels) << i;
      EXPECT_EQ(b.failed_from, expected.failed_from) << i;
    }
    // Every camera's pixels are copied unchanged (the model uses only one).
    for (int c = 0; c < static_cast<int>(a.cameras.size()); ++c) {
      for (int t = 0; t < a.num_steps; ++t) {
        auto fa = in.LoadFrame(c, t);
        auto fb = got.LoadFrame(c, t);
        ASSERT_TRUE(fa.ok() && fb.ok());
        ASSERT_EQ(fa->size(), fb->size());
        EXPECT_EQ(cv::norm(*fa, *fb, cv::NORM_INF), 0.0) << i << " camera " << c << " step " << t;
      }
    }
  }
  // Cumulative subtask indices, not 0/1 "advanced" flags: with m = 3 a
  // rollout that goes through all three colours reaches label 2.
  EXPECT_EQ(max_label, 2);
}

// keep = "failures": a rollout keeps only its detected failure phase (the
// steps before it unlabelled) and one without a detected failure is left out;
// experts are copied whole. Failure thresholds far above any score make every
// rollout fail after `patience` steps; none at all make none fail.

TEST(RelabelDatasetTest, KeepFailuresWritesOnlyFailurePhasesOfRollouts) {
  auto data = OpenOrDie(WriteMixedData());
  int experts = 0, rollouts = 0;
  for (int i = 0; i < data->num_episodes(); ++i) {
    (data->episode(i).info().source == EpisodeSource::kExpert ? experts : rollouts)++;
  }
  ASSERT_GT(rollouts, 0);
  {
    auto model = LoadOrDie(TrainedModelWithFailureThresholds(10.0));
    const std::string out = (fs::path(FreshTempDir("keep_failures")) / "relabelled").string();
    ASSERT_TRUE(RelabelDataset(*model, *data, out, "failures").ok());
    auto got = OpenOrDie(out);
    ASSERT_EQ(got->num_episodes(), data->num_episodes());  // every rollout failed
    int relabelled = 0;
    for (int i = 0; i < got->num_episodes(); ++i) {
      const EpisodeInfo& a = data->episode(i).info();
      const EpisodeInfo& b = got->episode(i).info();
      if (a.source == EpisodeSource::kExpert) {
        EXPECT_EQ(b.labels, a.labels);
        continue;
      }
      ++relabelled;
      ASSERT_GE(b.failed_from, 0) << i;
      for (int t = 0; t < b.num_steps; ++t) {
        if (t < b.failed_from) {
          EXPECT_EQ(b.labels[static_cast<size_t>(t)], kUnlabelled) << i << " " << t;
        } else {
          EXPECT_GE(b.labels[static_cast<size_t>(t)], 0) << i << " " << t;
        }
      }
    }
    EXPECT_EQ(relabelled, rollouts);
  }
  {
    auto model = LoadOrDie(TrainedModelWithoutFailureThresholds());
    const std::string out = (fs::path(FreshTempDir("keep_none")) / "relabelled").string();
    ASSERT_TRUE(RelabelDataset(*model, *data, out, "failures").ok());
    auto got = OpenOrDie(out);
    EXPECT_EQ(got->num_episodes(), experts);  // no failure detected: rollouts left out
    for (int i = 0; i < got->num_episodes(); ++i) {
      EXPECT_EQ(got->episode(i).info().source, EpisodeSource::kExpert);
    }
  }
  auto model = LoadOrDie(TrainedModel());
  EXPECT_EQ(RelabelDataset(*model, *data, FreshTempDir("bad_keep") + "/x", "some").code(),
            absl::StatusCode::kInvalidArgument);
}

// failure_rule "Q/P": the failure thresholds at the model's stored score
// percentile Q with patience P, in place of the calibrated cursor's. The
// model has no calibrated failure thresholds (so "cursor" finds no failure)
// and stores a percentile 42 whose thresholds lie above every score.
TEST(RelabelDatasetTest, FailureRuleUsesTheStoredPercentileAndPatience) {
  auto trained = LoadOrDie(TrainedModelWithoutFailureThresholds());
  ModelManifest manifest = trained->manifest();
  for (TaskInfo& task : manifest.tasks) {
    task.score_percentiles.emplace_back(42.0, std::vector<double>(task.instructions.size(), 10.0));
  }
  const std::string dir = (fs::path(FreshTempDir("failure_rule")) / "model").string();
  RedsNet net = NetworkOf(*trained);
  ASSERT_TRUE(SaveModel(net, manifest, dir).ok());
  auto model = LoadOrDie(dir);
  auto data = OpenOrDie(WriteMixedData());
  auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
  for (const int patience : {1, 3}) {
    const std::string out = (fs::path(FreshTempDir("failure_rule_out")) / "relabelled").string();
    ASSERT_TRUE(RelabelDataset(*model, *data, out, "all", absl::StrCat("42/", patience)).ok());
    auto got = OpenOrDie(out);
    ASSERT_EQ(got->num_episodes(), data->num_episodes());
    int rollouts = 0;
    for (int i = 0; i < data->num_episodes(); ++i) {
      const Episode& in = data->episode(i);
      if (in.info().source == EpisodeSource::kExpert) continue;
      ++rollouts;
      auto scores = ScoreDatasetEpisode(*model, in);
      ASSERT_TRUE(scores.ok());
      std::vector<std::vector<double>> per_step;
      for (const StepScore& s : *scores) per_step.push_back(s.score);
      CursorOptions cursor = model->CursorOptionsFor(*subtasks);
      cursor.failure_thresholds.assign(3, 10.0);
      cursor.failure_patience = patience;
      const RelabelResult expected = RelabelScores(per_step, cursor);
      ASSERT_GE(expected.failed_from, 0) << i;
      EXPECT_EQ(got->episode(i).info().failed_from, expected.failed_from) << i;
      EXPECT_EQ(got->episode(i).info().labels, expected.labels) << i;
    }
    EXPECT_GT(rollouts, 0);
  }
  {  // The model's own rule: no failure thresholds, no failure.
    const std::string out = (fs::path(FreshTempDir("failure_rule_cursor")) / "relabelled").string();
    ASSERT_TRUE(RelabelDataset(*model, *data, out, "all", "cursor").ok());
    auto got = OpenOrDie(out);
    for (int i = 0; i < got->num_episodes(); ++i) {
      if (data->episode(i).info().source != EpisodeSource::kExpert) {
        EXPECT_EQ(got->episode(i).info().failed_from, -1) << i;
      }
    }
  }
  // A percentile the model does not store, or a malformed rule: nothing written.
  for (const char* rule : {"43/1", "42", "42/0", "0/1", "100/1", "a/1", "42/x", "42/1/2", ""}) {
    const std::string out = (fs::path(FreshTempDir("failure_rule_bad")) / "relabelled").string();
    EXPECT_EQ(RelabelDataset(*model, *data, out, "all", rule).code(), absl::StatusCode::kInvalidArgument)
        << rule;
    EXPECT_FALSE(fs::exists(out)) << rule;
  }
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
