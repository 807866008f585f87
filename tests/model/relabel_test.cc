// Tests for model/relabel.h: RelabelDataset writes the cursor's labels for
// every rollout (exactly RelabelScores over the model's scores; the cursor
// itself is checked on hand-built scores in cursor_test.cc), copies experts
// and every camera's pixels unchanged, keeps only failure phases on request,
// applies a stored-percentile failure rule and the rollouts' recorded
// outcome ("+outcome"); bad options write nothing.
#include "model/relabel.h"

#include <algorithm>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/evaluation.h"
#include "model/internal/model_io.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::FreshTempDir;
using testutil::LoadOrDie;
using testutil::OpenOrDie;
using testutil::TinyArchitecture;
using testutil::TinyManifest;

std::string TrainedModel() { return testutil::BrieflyTrainedColourModel(); }
std::string WriteMixedData() { return testutil::WriteMixedColourData(); }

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

// "+outcome": the rollout's recorded success overrides the rule. The mixed
// data's rollouts 0 and 2 succeeded and rollout 1 did not.
TEST(RelabelOutcomeTest, OverridesTheRuleOnEveryPath) {
  RelabelResult r{{0, 0, 1, 1, 1, 2, 2}, -1};
  ApplyRolloutOutcome(false, r);
  EXPECT_EQ(r.failed_from, 5);  // failed in its last subtask, from its entry
  r = {{1, 1, 1}, -1};
  ApplyRolloutOutcome(false, r);
  EXPECT_EQ(r.failed_from, 0);
  r = {{0, 1, 1}, 1};
  ApplyRolloutOutcome(false, r);
  EXPECT_EQ(r.failed_from, 1);  // a failure the rule dated stays
  r = {{0, 1, 1}, 1};
  ApplyRolloutOutcome(true, r);
  EXPECT_EQ(r.failed_from, -1);  // a success has no failure phase
  EXPECT_EQ(r.labels, (std::vector<int>{0, 1, 1}));  // labels untouched
}

TEST(RelabelOutcomeTest, RuleSpellings) {
  for (const char* good : {"cursor+outcome", "25/5+outcome"}) {
    auto rule = ParseRelabelRule(good);
    ASSERT_TRUE(rule.ok()) << good << " " << rule.status();
    EXPECT_TRUE(rule->outcome) << good;
  }
  auto plain = ParseRelabelRule("25/5");
  ASSERT_TRUE(plain.ok());
  EXPECT_FALSE(plain->outcome);
  EXPECT_EQ(plain->failure_percentile, 25.0);
  EXPECT_EQ(plain->failure_patience, 5);
  for (const char* bad : {"+outcome", "outcome", "cursor+", "cursor+outcome+outcome", "cursor outcome",
                          "25/5+", "cursor+Outcome"}) {
    EXPECT_EQ(ParseRelabelRule(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

TEST(RelabelOutcomeTest, RecordedOutcomeOverridesTheModelsRule) {
  auto data = OpenOrDie(WriteMixedData());
  std::vector<int> rollouts;
  int successes = 0;
  for (int i = 0; i < data->num_episodes(); ++i) {
    const EpisodeInfo& info = data->episode(i).info();
    if (info.source == EpisodeSource::kExpert) continue;
    rollouts.push_back(i);
    successes += info.success ? 1 : 0;
  }
  ASSERT_GT(successes, 0);
  ASSERT_LT(successes, static_cast<int>(rollouts.size()));
  // No failure thresholds: the model's rule finds no failure, the outcome
  // dates the unsuccessful rollout's; every threshold above every score: the
  // rule fails every rollout, the outcome clears the successful ones.
  for (const std::optional<double> threshold : {std::optional<double>(), std::optional<double>(10.0)}) {
    auto model = LoadOrDie(TrainedModelWithFailureThresholds(threshold));
    auto subtasks = *model->TaskSubtasks(testutil::kColourTask);
    const std::string out = (fs::path(FreshTempDir("outcome")) / "relabelled").string();
    ASSERT_TRUE(RelabelDataset(*model, *data, out, "all", "cursor+outcome").ok());
    auto got = OpenOrDie(out);
    ASSERT_EQ(got->num_episodes(), data->num_episodes());
    for (int i : rollouts) {
      const EpisodeInfo& a = data->episode(i).info();
      const EpisodeInfo& b = got->episode(i).info();
      auto scores = ScoreDatasetEpisode(*model, data->episode(i));
      ASSERT_TRUE(scores.ok());
      std::vector<std::vector<double>> per_step;
      for (const StepScore& s : *scores) per_step.push_back(s.score);
      const RelabelResult by_rule = RelabelScores(per_step, model->CursorOptionsFor(*subtasks));
      EXPECT_EQ(by_rule.failed_from >= 0, threshold.has_value()) << i;
      EXPECT_EQ(b.labels, by_rule.labels) << i;
      EXPECT_EQ(b.success, a.success) << i;
      if (a.success) {
        EXPECT_EQ(b.failed_from, -1) << i;
      } else if (by_rule.failed_from >= 0) {
        EXPECT_EQ(b.failed_from, by_rule.failed_from) << i;
      } else {
        const int last = by_rule.labels.back();
        const int entry = static_cast<int>(
            std::find(by_rule.labels.begin(), by_rule.labels.end(), last) - by_rule.labels.begin());
        EXPECT_EQ(b.failed_from, entry) << i;
      }
    }
  }
}

TEST(RelabelDatasetTest, MissingCameraIsInvalidArgument) {
  auto data = OpenOrDie(WriteMixedData());
  const std::string dir = (fs::path(FreshTempDir("eval_cam")) / "model").string();
  ASSERT_TRUE(WriteInitialModel(TinyManifest(TinyArchitecture(16, {"front", "top"})), 1, dir).ok());
  auto model = LoadOrDie(dir);
  const std::string out = (fs::path(FreshTempDir("eval_cam_out")) / "relabelled").string();
  EXPECT_EQ(RelabelDataset(*model, *data, out).code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace reds
