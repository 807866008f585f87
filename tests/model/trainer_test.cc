// Tests for model/trainer.h: a trivially learnable colour task is learned to
// full subtask precision on held-out episodes; determinism per seed;
// fine-tuning; option and data checks; every loss / schedule / augmentation
// variant runs; the manifest; progress reporting and cancellation.
#include "model/trainer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <vector>

#include "ATen/autocast_mode.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "gtest/gtest.h"
#include "model/artefact.h"
#include "model/calibration.h"
#include "model/confidence.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/internal/checkpoint.h"
#include "model/internal/model_io.h"
#include "model/internal/sampling.h"
#include "model/reward_model.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::OpenOrDie;
using testutil::TinyArchitecture;

std::string WriteData(const std::string& name, const ColourDataOptions& o) {
  const std::string dir = (fs::path(FreshTempDir(name)) / "data").string();
  absl::Status s = testutil::WriteColourDataset(dir, o);
  CHECK(s.ok()) << s;
  return dir;
}

// A few fast steps; tests that need learning override what they need.
TrainOptions QuickOptions(int steps) {
  TrainOptions t;
  t.steps = steps;
  t.batch_size = 8;
  t.lr = 3e-3;
  t.warmup_steps = 2;
  t.epic_samples = 4;
  t.val_fraction = 0;
  t.shift_pad = 1;
  t.color_jitter = 0.05;
  t.threads = 2;
  t.log_every = 1000;
  t.seed = 1;
  return t;
}

std::string OutDir(const std::string& name) { return (fs::path(FreshTempDir(name)) / "model").string(); }

std::vector<StepScore> ScoreFirstEpisode(const std::string& model_dir, const Dataset& data) {
  auto model = RewardModel::Load(model_dir);
  CHECK(model.ok()) << model.status();
  auto scores = ScoreDatasetEpisode(**model, data.episode(0));
  CHECK(scores.ok()) << scores.status();
  return *scores;
}

class TrainerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    ColourDataOptions o;
    o.episodes = 12;
    o.steps = 20;
    o.seed = 1;
    train_dir_ = new std::string(WriteData("train", o));
  }
  static void TearDownTestSuite() {
    delete train_dir_;
    train_dir_ = nullptr;
  }
  static std::string* train_dir_;
};
std::string* TrainerTest::train_dir_ = nullptr;

TEST_F(TrainerTest, LearnsTheColourTaskToFullPrecisionOnHeldOutEpisodes) {
  auto data = OpenOrDie(*train_dir_);
  ColourDataOptions held;
  held.episodes = 8;
  held.seed = 12345;  // different episodes, boundaries and noise
  auto test_data = OpenOrDie(WriteData("held_out", held));
  TrainOptions t = QuickOptions(250);
  t.batch_size = 16;
  t.warmup_steps = 20;
  const std::string out = OutDir("learn");
  const auto start = std::chrono::steady_clock::now();
  auto result = Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_TRUE(result.ok()) << result.status();
  LOG(INFO) << "250 training steps took " << seconds << " s";
  EXPECT_EQ(result->steps_run, 250);
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  auto rows = Evaluate(**model, *test_data);
  ASSERT_TRUE(rows.ok()) << rows.status();
  LOG(INFO) << "\n" << FormatEvalTable(*rows);
  ASSERT_EQ(rows->size(), 3u);
  const EvalRow& expert = (*rows)[0];
  EXPECT_EQ(expert.split, "expert");
  EXPECT_EQ(expert.episodes, 8);
  EXPECT_EQ(expert.frames, 8 * 20);
  EXPECT_EQ(expert.precision, 1.0);
  EXPECT_LT(expert.epic, 0.2);
}

TEST_F(TrainerTest, ManifestHasThresholdsNormalisationAndDigest) {
  auto data = OpenOrDie(*train_dir_);
  const std::string out = OutDir("manifest");
  auto result = Train(*data, TinyArchitecture(), QuickOptions(4), InferenceOptions(), out, nullptr);
  ASSERT_TRUE(result.ok()) << result.status();
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->format_version, kModelFormatVersion);
  EXPECT_EQ(manifest->data_digest, data->digest());
  EXPECT_FALSE(manifest->data_digest.empty());
  EXPECT_GT(manifest->max_expert_reward, 0.0);
  ASSERT_EQ(manifest->tasks.size(), 1u);
  const TaskInfo& task = manifest->tasks[0];
  EXPECT_EQ(task.name, testutil::kColourTask);
  EXPECT_EQ(task.instructions, testutil::ColourInstructions());
  EXPECT_EQ(task.advance_thresholds.size(), 3u);
  EXPECT_EQ(task.failure_thresholds.size(), 3u);
  for (size_t k = 0; k < 3; ++k) {
    // Percentiles of scores in [0, 1 + 2 * eta].
    EXPECT_GT(task.advance_thresholds[k], 0.0) << k;
    EXPECT_LE(task.advance_thresholds[k], 1.02 + 1e-9) << k;
    EXPECT_GE(task.failure_thresholds[k], 0.0) << k;
    EXPECT_LE(task.failure_thresholds[k], 1.02 + 1e-9) << k;
  }
  EXPECT_GT(task.max_expert_reward, 0.0);
  EXPECT_EQ(manifest->training.at("steps_run").get<int>(), 4);
  EXPECT_EQ(manifest->architecture.embed_dim, 32);
}

TEST_F(TrainerTest, CalibratesOnTheTrainingSplitOnly) {
  auto data = OpenOrDie(*train_dir_);
  TrainOptions t = QuickOptions(4);
  t.val_fraction = 0.25;  // 3 of the 12 experts
  const std::string out = OutDir("calibration_split");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  const nlohmann::json& cal = manifest->training.at("calibration").at(testutil::kColourTask);
  // Thresholds from the 9 training experts; the rule chosen on the 3 held out.
  EXPECT_EQ(cal.at("fit_expert_episodes").get<int>(), 9);
  EXPECT_EQ(cal.at("select_episodes").get<int>(), 3);
  EXPECT_EQ(manifest->training.at("validation_episodes").get<int>(), 3);
  const TaskInfo& task = manifest->tasks[0];
  EXPECT_EQ(task.advance_percentile, cal.at("advance_percentile").get<double>());
  EXPECT_GE(task.failure_patience, 1);
  EXPECT_FALSE(task.score_percentiles.empty());
  // Experts of the training split start near 0 and reach 1 after the
  // normalisation (calibration.h): rescored by the saved model, the 9
  // training experts' normalised reward averages 0 at their first step and
  // peaks at 1. The 3 validation experts take no part in it.
  EXPECT_GT(task.reward_scale, 0.0);
  const std::vector<int> validation =
      ValidationSplit(std::vector<EpisodeSource>(12, EpisodeSource::kExpert), t.val_fraction, t.seed);
  ASSERT_EQ(validation.size(), 3u);
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  double first_sum = 0.0, peak = -1e9;
  int fit = 0;
  for (int i = 0; i < data->num_episodes(); ++i) {
    if (std::binary_search(validation.begin(), validation.end(), i)) continue;
    auto scores = ScoreDatasetEpisode(**model, data->episode(i));
    ASSERT_TRUE(scores.ok()) << scores.status();
    first_sum += scores->front().normalized_reward;
    for (const StepScore& s : *scores) peak = std::max(peak, s.normalized_reward);
    ++fit;
  }
  EXPECT_EQ(fit, 9);
  EXPECT_NEAR(first_sum / fit, 0.0, 1e-4);
  EXPECT_NEAR(peak, 1.0, 1e-4);
}

TEST_F(TrainerTest, StoresConfidenceReferencesThatTellExpertFramesFromFailureFrames) {
  auto data = OpenOrDie(*train_dir_);
  TrainOptions t = QuickOptions(100);
  t.val_fraction = 0.25;  // 3 of the 12 experts calibrate the confidence
  const std::string out = OutDir("confidence");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  ASSERT_NE(manifest->confidence, nullptr);
  EXPECT_TRUE(fs::exists(fs::path(out) / kConfidenceFile));
  ASSERT_EQ(manifest->confidence->tasks().size(), 1u);
  const ConfidenceModel::Task& task = manifest->confidence->tasks()[0];
  EXPECT_EQ(task.name, testutil::kColourTask);
  EXPECT_EQ(task.source, "validation");
  EXPECT_EQ(task.held_out_windows, 3 * 20);
  ASSERT_EQ(task.references.size(), 3u);
  for (const auto& references : task.references) {
    EXPECT_GT(references.rows(), 0);
    EXPECT_LE(references.rows(), ConfidenceOptions().references);
    EXPECT_EQ(references.cols(), TinyArchitecture().embed_dim);
  }

  // New experts, and rollouts whose frames turn grey (a failure phase the
  // experts never show) from step 8.
  ColourDataOptions held;
  held.episodes = 6;
  held.seed = 4242;
  const std::string eval_dir = WriteData("confidence_eval", held);
  ColourDataOptions failing = held;
  failing.source = EpisodeSource::kRollout;
  failing.failed_from = 8;
  failing.seed = 4343;
  ASSERT_TRUE(testutil::WriteColourDataset(eval_dir, failing).ok());
  auto eval_data = OpenOrDie(eval_dir);
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  auto rows = Evaluate(**model, *eval_data);
  ASSERT_TRUE(rows.ok()) << rows.status();
  LOG(INFO) << "\n" << FormatEvalTable(*rows);
  const EvalRow& expert = (*rows)[0];
  const EvalRow& rollouts = (*rows)[1];
  EXPECT_GT(expert.mean_confidence, 0.2);
  EXPECT_TRUE(std::isnan(expert.confidence_auc));  // no failure frame among experts
  EXPECT_LT(rollouts.failure_confidence, 0.5 * expert.mean_confidence);
  EXPECT_GT(rollouts.confidence_auc, 0.9);
  // Episodes grey from the first step: every frame unlike the experts'.
  ColourDataOptions grey = failing;
  grey.failed_from = 0;
  grey.seed = 4444;
  auto grey_data = OpenOrDie(WriteData("confidence_grey", grey));
  auto separation = SeparateByConfidence(**model, *eval_data, *grey_data);
  ASSERT_TRUE(separation.ok()) << separation.status();
  EXPECT_EQ(separation->in_frames, 6 * 20);   // the experts of eval_data only
  EXPECT_EQ(separation->out_frames, 6 * 20);  // every frame of grey_data
  EXPECT_GT(separation->auc, 0.9);
  EXPECT_GT(separation->in_mean, separation->out_mean);
  // Every step carries it, in [0, 1].
  for (const StepScore& s : ScoreFirstEpisode(out, *eval_data)) {
    EXPECT_GE(s.confidence, 0.0);
    EXPECT_LE(s.confidence, 1.0);
    EXPECT_GE(s.novelty, 0.0);
  }

  // The references are a checksummed file of the artefact.
  const std::string damaged = OutDir("confidence_damaged");
  fs::copy(out, damaged, fs::copy_options::recursive);
  {
    std::fstream f(fs::path(damaged) / kConfidenceFile, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(5);
    f.put('\x7f');
  }
  EXPECT_EQ(RewardModel::Load(damaged).status().code(), absl::StatusCode::kDataLoss);
  fs::remove(fs::path(damaged) / kConfidenceFile);
  EXPECT_EQ(RewardModel::Load(damaged).status().code(), absl::StatusCode::kDataLoss);
}

TEST(ConfidenceOfOlderModelsTest, AModelWithoutReferencesScoresWithoutConfidence) {
  const std::string dir = OutDir("no_confidence");
  ASSERT_TRUE(WriteInitialModel(testutil::TinyManifest(), 1, dir).ok());
  auto manifest = ReadModelManifest(dir);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->confidence, nullptr);
  ColourDataOptions o;
  o.episodes = 1;
  auto data = OpenOrDie(WriteData("no_confidence_data", o));
  for (const StepScore& s : ScoreFirstEpisode(dir, *data)) {
    EXPECT_TRUE(std::isnan(s.confidence));
    EXPECT_TRUE(std::isnan(s.novelty));
  }
}

TEST_F(TrainerTest, RecalibrateRewritesTheRuleAndKeepsTheWeights) {
  auto data = OpenOrDie(*train_dir_);
  TrainOptions t = QuickOptions(4);
  t.val_fraction = 0.25;
  const std::string out = OutDir("recalibrate_src");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
  InferenceOptions paper;
  paper.calibration = "fixed";
  paper.advance_percentile = 75;
  paper.failure_percentile = 75;
  paper.failure_patience = 1;
  const std::string again = OutDir("recalibrated");
  auto report = Recalibrate(*data, out, paper, again);
  ASSERT_TRUE(report.ok()) << report.status();
  EXPECT_EQ(report->at(testutil::kColourTask).at("fit_expert_episodes").get<int>(), 9);
  auto manifest = ReadModelManifest(again);
  ASSERT_TRUE(manifest.ok());
  EXPECT_NE(manifest->confidence, nullptr);  // refitted with the rule
  const TaskInfo& task = manifest->tasks[0];
  EXPECT_EQ(task.advance_percentile, 75);
  EXPECT_EQ(task.failure_percentile, 75);
  EXPECT_EQ(task.failure_patience, 1);
  EXPECT_EQ(task.advance_thresholds, task.failure_thresholds);
  // Same weights: identical rewards.
  const auto a = ScoreFirstEpisode(out, *data);
  const auto b = ScoreFirstEpisode(again, *data);
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(a[i].reward, b[i].reward) << i;
  // Other data than the model's: a different split, refused.
  ColourDataOptions other;
  other.episodes = 4;
  other.seed = 77;
  auto other_data = OpenOrDie(WriteData("recalibrate_other", other));
  EXPECT_EQ(Recalibrate(*other_data, out, paper, OutDir("recalibrated_other")).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST(TrainerMultiTaskTest, TasksSharingAnInstructionShareItsClass) {
  // Two tasks whose first subtask has the same instruction (and, in the
  // colour data, the same frames): 3 + 3 subtasks, 5 distinct instructions.
  const std::string dir = (fs::path(FreshTempDir("multitask")) / "data").string();
  ColourDataOptions a;
  a.episodes = 6;
  a.task = "colour_a";
  a.instructions = {"touch the red patch.", "turn it green.", "turn it blue."};
  ASSERT_TRUE(testutil::WriteColourDataset(dir, a).ok());
  ColourDataOptions b = a;
  b.seed = 2;
  b.task = "colour_b";
  b.instructions = {"touch the red patch.", "make it green.", "make it blue."};
  ASSERT_TRUE(testutil::WriteColourDataset(dir, b).ok());
  auto data = OpenOrDie(dir);
  const std::string out = OutDir("multitask_model");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), QuickOptions(30), InferenceOptions(), out, nullptr).ok());
  auto model = testutil::LoadOrDie(out);
  EXPECT_EQ(model->manifest().training.at("contrastive_classes").get<int>(), 5);
  ASSERT_EQ(model->manifest().tasks.size(), 2u);
  auto za = model->TaskSubtasks("colour_a");
  auto zb = model->TaskSubtasks("colour_b");
  ASSERT_TRUE(za.ok() && zb.ok());
  // The same instruction scores the same frames identically in both tasks.
  auto sa = ScoreDatasetEpisode(*model, data->episode(0));
  ASSERT_TRUE(sa.ok());
  auto sb = model->ScoreEpisode(testutil::ToSteps(testutil::MakeColourEpisode(a, 0).frames), **zb);
  ASSERT_TRUE(sb.ok());
  EXPECT_NEAR((*sa)[0].similarity[0], (*sb)[0].similarity[0], 1e-6);
}

TEST_F(TrainerTest, SameSeedIsBitIdenticalAndAnotherSeedDiffers) {
  auto data = OpenOrDie(*train_dir_);
  std::vector<std::vector<StepScore>> runs;
  for (uint64_t seed : {7, 7, 8}) {
    TrainOptions t = QuickOptions(4);
    t.seed = seed;
    const std::string out = OutDir(absl::StrCat("seed", seed));
    ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
    runs.push_back(ScoreFirstEpisode(out, *data));
  }
  ASSERT_EQ(runs[0].size(), runs[1].size());
  for (size_t i = 0; i < runs[0].size(); ++i) {
    EXPECT_EQ(runs[0][i].reward, runs[1][i].reward) << i;
    EXPECT_EQ(runs[0][i].similarity, runs[1][i].similarity) << i;
  }
  EXPECT_NE(runs[0][0].reward, runs[2][0].reward);
}

// grad_clip 0 turns clipping off: the run is bit for bit the one whose clip
// never binds (a clip to norm 0 would zero every gradient).
TEST_F(TrainerTest, GradClipZeroIsNoClipping) {
  auto data = OpenOrDie(*train_dir_);
  std::vector<std::vector<StepScore>> runs;
  for (double clip : {0.0, 1e30}) {
    TrainOptions t = QuickOptions(3);
    t.grad_clip = clip;
    const std::string out = OutDir(absl::StrCat("clip", runs.size()));
    ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
    runs.push_back(ScoreFirstEpisode(out, *data));
  }
  ASSERT_EQ(runs[0].size(), runs[1].size());
  for (size_t i = 0; i < runs[0].size(); ++i) EXPECT_EQ(runs[0][i].reward, runs[1][i].reward) << i;
}

TEST_F(TrainerTest, FineTunesFromAnExistingModelKeepingItsArchitecture) {
  auto data = OpenOrDie(*train_dir_);
  const std::string base = OutDir("base");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), QuickOptions(3), InferenceOptions(), base, nullptr).ok());
  ArchitectureOptions other = TinyArchitecture();
  other.embed_dim = other.text_dim = 64;
  other.layers = 2;
  TrainOptions t = QuickOptions(3);
  t.init_model = base;
  const std::string tuned = OutDir("tuned");
  auto result = Train(*data, other, t, InferenceOptions(), tuned, nullptr);
  ASSERT_TRUE(result.ok()) << result.status();
  auto manifest = ReadModelManifest(tuned);
  ASSERT_TRUE(manifest.ok());
  EXPECT_EQ(manifest->architecture.embed_dim, 32);
  EXPECT_EQ(manifest->architecture.layers, 1);
  // The manifest names the base as given (no parent was named).
  EXPECT_EQ(manifest->training.value("init_model", ""), base);
  EXPECT_FALSE(manifest->training.contains("parent"));
  // Training went on from the base weights: the scores moved.
  const auto before = ScoreFirstEpisode(base, *data);
  const auto after = ScoreFirstEpisode(tuned, *data);
  EXPECT_NE(before[0].reward, after[0].reward);
  // Named by model and version (as the server does), the parent replaces
  // the folder; the run's working folders are never recorded.
  t.parent_model = "push";
  t.parent_version = 3;
  t.checkpoint_dir = OutDir("checkpoints");
  t.checkpoint_every = 2;
  const std::string named = OutDir("named");
  ASSERT_TRUE(Train(*data, other, t, InferenceOptions(), named, nullptr).ok());
  auto named_manifest = ReadModelManifest(named);
  ASSERT_TRUE(named_manifest.ok()) << named_manifest.status();
  EXPECT_EQ(named_manifest->training.value("parent", nlohmann::json()),
            nlohmann::json({{"model", "push"}, {"version", 3}}));
  for (const char* key : {"init_model", "checkpoint_dir", "frozen_feature_cache_dir"}) {
    EXPECT_FALSE(named_manifest->training.contains(key)) << key;
  }
  t.parent_version = 0;
  EXPECT_EQ(Train(*data, other, t, InferenceOptions(), OutDir("tuned3"), nullptr).status().code(),
            absl::StatusCode::kInvalidArgument);
  t.parent_model.clear();
  t.checkpoint_dir.clear();
  t.checkpoint_every = 0;
  // A missing base model is reported with its own code.
  t.init_model = base + "_missing";
  EXPECT_EQ(Train(*data, other, t, InferenceOptions(), OutDir("tuned2"), nullptr).status().code(),
            absl::StatusCode::kNotFound);
}

TEST_F(TrainerTest, BadOptionsAreInvalidArgumentAndWriteNothing) {
  auto data = OpenOrDie(*train_dir_);
  const std::string out = OutDir("bad");
  auto expect_invalid = [&](const ArchitectureOptions& arch, const TrainOptions& t, const std::string& what) {
    auto result = Train(*data, arch, t, InferenceOptions(), out, nullptr);
    EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument) << what << ": " << result.status();
    EXPECT_FALSE(fs::exists(out)) << what;
  };
  TrainOptions t = QuickOptions(2);
  t.batch_size = 1;
  expect_invalid(TinyArchitecture(), t, "batch_size 1");
  t = QuickOptions(2);
  t.schedule = "foo";
  expect_invalid(TinyArchitecture(), t, "schedule foo");
  t = QuickOptions(2);
  t.reward_loss = "bar";
  expect_invalid(TinyArchitecture(), t, "reward_loss bar");
  t = QuickOptions(2);
  t.lr = 0;
  expect_invalid(TinyArchitecture(), t, "lr 0");
  t = QuickOptions(2);
  t.failure_contrastive = "own";
  expect_invalid(TinyArchitecture(), t, "failure_contrastive own");
  t = QuickOptions(2);
  t.grad_clip = -1;
  expect_invalid(TinyArchitecture(), t, "grad_clip -1");
  ArchitectureOptions arch = TinyArchitecture();
  arch.text_dim = 0;
  expect_invalid(arch, QuickOptions(2), "text_dim 0");
  arch = TinyArchitecture();
  arch.text_encoder = "torchscript";  // without its files
  expect_invalid(arch, QuickOptions(2), "text_encoder torchscript without paths");
  t = QuickOptions(2);
  t.failure_head_weight = -1;
  expect_invalid(TinyArchitecture(), t, "failure_head_weight -1");
  expect_invalid(TinyArchitecture(16, {"front", "wrist"}), QuickOptions(2), "camera the data lacks");
  expect_invalid(TinyArchitecture(32), QuickOptions(2), "frame size 32 on 16x16 data");
}

// Experts and failing rollouts of the colour task (a failure phase paints
// the frame grey from step 10 on).
std::string WriteFailureData(const std::string& name, uint64_t seed) {
  ColourDataOptions o;
  o.episodes = 8;
  o.steps = 20;
  o.seed = seed;
  const std::string dir = WriteData(name, o);
  o.episodes = 6;
  o.source = EpisodeSource::kRollout;
  o.failed_from = 10;
  o.seed = seed + 1;
  CHECK(testutil::WriteColourDataset(dir, o).ok());
  return dir;
}

TEST(TrainerFailureHeadTest, LearnsTheFailurePhasesAndTheCursorReadsIt) {
  auto data = OpenOrDie(WriteFailureData("failure_head", 3));
  ArchitectureOptions arch = TinyArchitecture();
  arch.failure_head = true;
  TrainOptions t = QuickOptions(80);
  t.val_fraction = 0.3;
  t.failure_contrastive = "off";
  InferenceOptions inference;
  inference.failure_signal = "head";
  const std::string out = OutDir("failure_head_model");
  auto result = Train(*data, arch, t, inference, out, nullptr);
  ASSERT_TRUE(result.ok()) << result.status();
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  const TaskInfo& task = manifest->tasks[0];
  EXPECT_EQ(task.failure_signal, FailureSignal::kHead);
  // The thresholds are the head table's row at the chosen percentile.
  std::vector<double> row;
  for (const auto& [q, values] : task.head_percentiles) {
    if (q == task.failure_percentile) row = values;
  }
  EXPECT_FALSE(row.empty());
  EXPECT_EQ(task.failure_thresholds, row);
  // On held-out failing rollouts the head's logit for the labelled subtask
  // is higher in the failure phase than before it, and the cursor (reading
  // the head) fails every one of them.
  auto held_out = OpenOrDie(WriteFailureData("failure_head_eval", 50));
  auto model = testutil::LoadOrDie(out);
  ASSERT_TRUE(model->has_failure_head());
  double before = 0, after = 0;
  int n_before = 0, n_after = 0, experts = 0, expert_alarms = 0;
  for (int i = 0; i < held_out->num_episodes(); ++i) {
    const Episode& episode = held_out->episode(i);
    const EpisodeInfo& info = episode.info();
    auto scores = ScoreDatasetEpisode(*model, episode, /*monotonic=*/true);
    ASSERT_TRUE(scores.ok()) << scores.status();
    for (int s = 0; s < info.num_steps; ++s) {
      const StepScore& step = (*scores)[static_cast<size_t>(s)];
      ASSERT_EQ(step.failure_logits.size(), 3u);
      const double logit = step.failure_logits[static_cast<size_t>(info.labels[static_cast<size_t>(s)])];
      (info.failed_at(s) ? after : before) += logit;
      (info.failed_at(s) ? n_after : n_before) += 1;
    }
    if (info.failed_from >= 0) {
      EXPECT_TRUE(scores->back().failed) << "rollout " << i;
    } else {
      ++experts;
      if (scores->back().failed) ++expert_alarms;
    }
  }
  EXPECT_GT(after / n_after, before / n_before + 2.0);
  // The rule was chosen to raise no alarm on the few calibration experts; on
  // the 8 held-out ones one alarm is possible (whether depends on the CPU's
  // kernels, through 80 steps of training), not more.
  EXPECT_EQ(experts, 8);
  EXPECT_LE(expert_alarms, 1) << expert_alarms << " of " << experts;
}

// Every method of ApplyMethod trains an ordinary model that saves, loads
// and scores, records its name and fixes the options it implies.
TEST(TrainerMethodsTest, EveryMethodTrainsSavesLoadsAndScores) {
  auto data = OpenOrDie(WriteFailureData("methods", 5));
  for (const char* method : kMethods) {
    SCOPED_TRACE(method);
    ArchitectureOptions arch = TinyArchitecture();
    TrainOptions t = QuickOptions(6);
    ASSERT_TRUE(ApplyMethod(method, &arch, &t).ok());
    const std::string out = OutDir(absl::StrCat("method_", method));
    auto result = Train(*data, arch, t, InferenceOptions(), out, nullptr);
    ASSERT_TRUE(result.ok()) << result.status();
    auto manifest = ReadModelManifest(out);
    ASSERT_TRUE(manifest.ok()) << manifest.status();
    EXPECT_EQ(manifest->training.value("method", ""), method);
    const std::string m = method;
    const bool baseline = m == "discriminator" || m == "ranking" || m == "rank2reward";
    const bool task_level = baseline || m == "video_only";
    EXPECT_EQ(manifest->architecture.use_subtask_embedding, !task_level);
    EXPECT_EQ(manifest->architecture.use_transformer, m != "no_transformer");
    EXPECT_EQ(manifest->training.value("use_contrastive", true), !task_level);
    EXPECT_EQ(manifest->training.value("use_progressive", true),
              m == "reds" || m == "regression" || m == "no_transformer" || m == "video_only");
    EXPECT_EQ(manifest->training.value("reward_loss", ""),
              m == "regression" || baseline ? m : std::string("epic"));
    std::vector<StepScore> scores = ScoreFirstEpisode(out, *data);
    ASSERT_EQ(scores.size(), 20u);
    for (const StepScore& step : scores) EXPECT_TRUE(std::isfinite(step.reward));
  }
  ArchitectureOptions arch;
  TrainOptions t;
  EXPECT_EQ(ApplyMethod("viper", &arch, &t).code(), absl::StatusCode::kInvalidArgument);
  t.method = "viper";
  EXPECT_EQ(Validate(t).code(), absl::StatusCode::kInvalidArgument);
}

// Mean reward of the frames of `data` that `pick` selects.
double MeanReward(const RewardModel& model, const Dataset& data,
                  const std::function<bool(const EpisodeInfo&, int)>& pick) {
  double sum = 0;
  int n = 0;
  for (int i = 0; i < data.num_episodes(); ++i) {
    const Episode& episode = data.episode(i);
    auto scores = ScoreDatasetEpisode(model, episode);
    CHECK(scores.ok()) << scores.status();
    for (int s = 0; s < episode.info().num_steps; ++s) {
      if (!pick(episode.info(), s)) continue;
      sum += (*scores)[static_cast<size_t>(s)].reward;
      ++n;
    }
  }
  CHECK_GT(n, 0);
  return sum / n;
}

// The discriminator learns expert frames from failure frames: on held-out
// episodes its reward of expert frames is above that of failure frames.
TEST(TrainerMethodsTest, TheDiscriminatorRewardsExpertFramesAboveFailureFrames) {
  auto data = OpenOrDie(WriteFailureData("discriminator", 7));
  ArchitectureOptions arch = TinyArchitecture();
  TrainOptions t = QuickOptions(60);
  ASSERT_TRUE(ApplyMethod("discriminator", &arch, &t).ok());
  const std::string out = OutDir("discriminator_model");
  ASSERT_TRUE(Train(*data, arch, t, InferenceOptions(), out, nullptr).ok());
  auto model = testutil::LoadOrDie(out);
  auto held_out = OpenOrDie(WriteFailureData("discriminator_eval", 70));
  const double expert = MeanReward(*model, *held_out, [](const EpisodeInfo& info, int) {
    return info.source == EpisodeSource::kExpert;
  });
  const double failed = MeanReward(*model, *held_out, [](const EpisodeInfo& info, int s) {
    return info.failed_at(s);
  });
  EXPECT_GT(expert, failed + 0.1) << expert << " vs " << failed;
}

// The ranking model orders an expert episode: on held-out experts the last
// subtask's frames get more reward than the first's.
TEST(TrainerMethodsTest, TheRankingModelRewardsLaterExpertFramesMore) {
  auto data = OpenOrDie(WriteFailureData("ranking", 9));
  ArchitectureOptions arch = TinyArchitecture();
  TrainOptions t = QuickOptions(60);
  ASSERT_TRUE(ApplyMethod("ranking", &arch, &t).ok());
  const std::string out = OutDir("ranking_model");
  ASSERT_TRUE(Train(*data, arch, t, InferenceOptions(), out, nullptr).ok());
  auto model = testutil::LoadOrDie(out);
  auto held_out = OpenOrDie(WriteFailureData("ranking_eval", 90));
  auto expert_subtask = [](int k) {
    return [k](const EpisodeInfo& info, int s) {
      return info.source == EpisodeSource::kExpert && info.labels[static_cast<size_t>(s)] == k;
    };
  };
  const double first = MeanReward(*model, *held_out, expert_subtask(0));
  const double last = MeanReward(*model, *held_out, expert_subtask(2));
  EXPECT_GT(last, first + 0.1) << last << " vs " << first;
}

// The Rank2Reward-style model keeps the ranking's order of an expert episode
// and, through its discriminator against every rollout window, scores the
// rollouts' failure phases below the experts; the ranking alone, trained on
// the same data with the same seed, does not separate them as far.
TEST(TrainerMethodsTest, TheRank2RewardModelRanksExpertsAndKeepsRolloutsBelow) {
  auto data = OpenOrDie(WriteFailureData("rank2reward", 9));
  auto held_out = OpenOrDie(WriteFailureData("rank2reward_eval", 90));
  auto train = [&](const std::string& method) {
    ArchitectureOptions arch = TinyArchitecture();
    TrainOptions t = QuickOptions(60);
    CHECK(ApplyMethod(method, &arch, &t).ok());
    const std::string out = OutDir(absl::StrCat(method, "_separation_model"));
    CHECK(Train(*data, arch, t, InferenceOptions(), out, nullptr).ok());
    return testutil::LoadOrDie(out);
  };
  auto expert_subtask = [](int k) {
    return [k](const EpisodeInfo& info, int s) {
      return info.source == EpisodeSource::kExpert && info.labels[static_cast<size_t>(s)] == k;
    };
  };
  auto failed = [](const EpisodeInfo& info, int s) { return info.failed_at(s); };
  auto rank2reward = train("rank2reward");
  const double first = MeanReward(*rank2reward, *held_out, expert_subtask(0));
  const double last = MeanReward(*rank2reward, *held_out, expert_subtask(2));
  EXPECT_GT(last, first + 0.1) << last << " vs " << first;
  const double rank2reward_gap = last - MeanReward(*rank2reward, *held_out, failed);
  EXPECT_GT(rank2reward_gap, 0.1);
  auto ranking = train("ranking");
  const double ranking_gap =
      MeanReward(*ranking, *held_out, expert_subtask(2)) - MeanReward(*ranking, *held_out, failed);
  EXPECT_GT(rank2reward_gap, ranking_gap) << rank2reward_gap << " vs " << ranking_gap;
}

TEST(TrainerFailureOnsetTest, TheOnsetIsCalibratedStoredAndServed) {
  auto data = OpenOrDie(WriteFailureData("failure_onset", 3));
  InferenceOptions inference;
  inference.failure_onset = "peak";
  const std::string out = OutDir("failure_onset_model");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), QuickOptions(2), inference, out, nullptr).ok());
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok()) << manifest.status();
  EXPECT_EQ(manifest->inference.failure_onset, "peak");
  ASSERT_FALSE(manifest->tasks.empty());
  for (const TaskInfo& task : manifest->tasks) EXPECT_EQ(task.failure_onset, FailureOnset::kPeak);
  EXPECT_EQ(manifest->training["calibration"][manifest->tasks[0].name].value("failure_onset", ""),
            "peak");
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  auto subtasks = (*model)->TaskSubtasks(manifest->tasks[0].name);
  ASSERT_TRUE(subtasks.ok()) << subtasks.status();
  EXPECT_EQ((*model)->CursorOptionsFor(**subtasks).failure_onset, FailureOnset::kPeak);
  // The default lets the calibration choose; recalibrated with run_start,
  // the tasks go back to the first low step.
  EXPECT_EQ(InferenceOptions().failure_onset, "auto");
  InferenceOptions run_start;
  run_start.failure_onset = "run_start";
  const std::string again = OutDir("failure_onset_again");
  ASSERT_TRUE(Recalibrate(*data, out, run_start, again).ok());
  auto recalibrated = ReadModelManifest(again);
  ASSERT_TRUE(recalibrated.ok());
  for (const TaskInfo& task : recalibrated->tasks) {
    EXPECT_EQ(task.failure_onset, FailureOnset::kRunStart);
  }
  // An unknown onset is refused as an option and in a manifest; a manifest
  // without the key (older models) dates at the run start.
  inference.failure_onset = "later";
  EXPECT_EQ(Validate(inference).code(), absl::StatusCode::kInvalidArgument);
  nlohmann::json json = ManifestToJson(*manifest);
  json["tasks"][0]["failure_onset"] = "Peak";
  EXPECT_EQ(ManifestFromJson(json).status().code(), absl::StatusCode::kInvalidArgument);
  json["tasks"][0].erase("failure_onset");
  auto older = ManifestFromJson(json);
  ASSERT_TRUE(older.ok()) << older.status();
  EXPECT_EQ(older->tasks[0].failure_onset, FailureOnset::kRunStart);
}

TEST(TrainerFailureHeadTest, TheHeadSignalNeedsAFailureHead) {
  auto data = OpenOrDie(WriteFailureData("no_failure_head", 3));
  InferenceOptions inference;
  inference.failure_signal = "head";
  const std::string out = OutDir("no_failure_head_model");
  auto result = Train(*data, TinyArchitecture(), QuickOptions(2), inference, out, nullptr);
  EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument) << result.status();
  EXPECT_FALSE(fs::exists(out));
  // A trained model without the head cannot be recalibrated onto it either.
  ASSERT_TRUE(Train(*data, TinyArchitecture(), QuickOptions(2), InferenceOptions(), out, nullptr).ok());
  EXPECT_EQ(Recalibrate(*data, out, inference, OutDir("no_failure_head_again")).status().code(),
            absl::StatusCode::kInvalidArgument);
  // Nor can a manifest claim it.
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok());
  nlohmann::json json = ManifestToJson(*manifest);
  json["tasks"][0]["failure_signal"] = "head";
  EXPECT_EQ(ManifestFromJson(json).status().code(), absl::StatusCode::kInvalidArgument);
  json["tasks"][0]["failure_signal"] = "Head";
  EXPECT_EQ(ManifestFromJson(json).status().code(), absl::StatusCode::kInvalidArgument);
  json["tasks"][0]["failure_signal"] = "reward";
  EXPECT_TRUE(ManifestFromJson(json).ok());
  // An integer field given a float out of int range, or a fraction: refused
  // before the conversion (found by fuzz_manifest: undefined behaviour).
  for (const nlohmann::json& bad : {nlohmann::json(3e34), nlohmann::json(2.5), nlohmann::json(-1e300)}) {
    nlohmann::json copy = json;
    copy["architecture"]["heads"] = bad;
    EXPECT_EQ(ManifestFromJson(copy).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
  nlohmann::json channels = json;
  channels["architecture"]["conv_channels"] = {16, 1e40, 64, 64};
  EXPECT_EQ(ManifestFromJson(channels).status().code(), absl::StatusCode::kInvalidArgument);
  nlohmann::json whole = json;
  whole["architecture"]["heads"] = 4.0;  // a float that is an integer is fine
  EXPECT_TRUE(ManifestFromJson(whole).ok()) << ManifestFromJson(whole).status();
  nlohmann::json patience = json;
  patience["inference"]["failure_patience"] = 1e12;
  EXPECT_EQ(ManifestFromJson(patience).status().code(), absl::StatusCode::kInvalidArgument);
  nlohmann::json task_patience = json;
  task_patience["tasks"][0]["failure_patience"] = -3e30;
  EXPECT_EQ(ManifestFromJson(task_patience).status().code(), absl::StatusCode::kInvalidArgument);
  nlohmann::json version = json;
  version["format_version"] = 1e300;
  EXPECT_FALSE(ManifestFromJson(version).ok());
}

TEST(TrainerDataTest, EmptyDatasetIsInvalidArgument) {
  const std::string dir = (fs::path(FreshTempDir("empty")) / "data").string();
  ASSERT_TRUE(DatasetWriter::Create(dir).ok());
  auto data = OpenOrDie(dir);
  EXPECT_EQ(Train(*data, TinyArchitecture(), QuickOptions(2), InferenceOptions(), OutDir("empty_out"), nullptr)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------------------------
// Variants: every option combination below must run and give a loadable
// model.

struct Variant {
  std::string name;
  std::function<void(TrainOptions*)> apply;
};

class TrainerVariantTest : public ::testing::TestWithParam<Variant> {
 protected:
  // Experts, rollouts that fail from step 12 and relabelled rollouts, with
  // two cameras (the model uses both).
  static void SetUpTestSuite() {
    const std::string dir = (fs::path(FreshTempDir("mixed")) / "data").string();
    ColourDataOptions o;
    o.episodes = 3;
    o.steps = 16;
    o.cameras = {"front", "wrist"};
    CHECK(testutil::WriteColourDataset(dir, o).ok());
    o.seed = 2;
    o.source = EpisodeSource::kRollout;
    o.failed_from = 12;
    CHECK(testutil::WriteColourDataset(dir, o).ok());
    o.seed = 3;
    o.source = EpisodeSource::kRelabelled;
    o.failed_from = 10;
    CHECK(testutil::WriteColourDataset(dir, o).ok());
    dir_ = new std::string(dir);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::string* dir_;
};
std::string* TrainerVariantTest::dir_ = nullptr;

TEST_P(TrainerVariantTest, Runs) {
  auto data = OpenOrDie(*dir_);
  TrainOptions t = QuickOptions(8);
  t.log_every = 1;
  GetParam().apply(&t);
  std::vector<TrainProgress> progress;
  const std::string out = OutDir(GetParam().name);
  auto result = Train(*data, TinyArchitecture(16, {"front", "wrist"}), t, InferenceOptions(), out,
                      [&](const TrainProgress& p) { progress.push_back(p); });
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps_run, 8);
  ASSERT_EQ(progress.size(), 8u);
  for (const TrainProgress& p : progress) EXPECT_TRUE(std::isfinite(p.loss)) << p.step;
  auto model = RewardModel::Load(out);
  ASSERT_TRUE(model.ok()) << model.status();
  bool ranked = false;
  for (const TrainProgress& p : progress) ranked |= p.failure_ranking > 0.0;
  // The ranking term runs only when asked for, and then on failed anchors.
  EXPECT_EQ(ranked, t.failure_ranking > 0.0);
  if (t.schedule == "alternate") {
    // Each step runs exactly one of the two terms.
    bool saw_reward = false, saw_contrastive = false;
    for (const TrainProgress& p : progress) {
      EXPECT_TRUE((p.epic == 0.0) != (p.contrastive == 0.0)) << "step " << p.step;
      saw_reward |= p.epic != 0.0;
      saw_contrastive |= p.contrastive != 0.0;
    }
    EXPECT_TRUE(saw_reward);
    EXPECT_TRUE(saw_contrastive);
  } else {
    for (const TrainProgress& p : progress) {
      EXPECT_GT(p.epic, 0.0) << p.step;
      EXPECT_GT(p.contrastive, 0.0) << p.step;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(
    All, TrainerVariantTest,
    ::testing::Values(
        Variant{"sum", [](TrainOptions*) {}},
        Variant{"alternate", [](TrainOptions* t) { t->schedule = "alternate"; }},
        Variant{"regression", [](TrainOptions* t) { t->reward_loss = "regression"; }},
        Variant{"pool", [](TrainOptions* t) { t->canonical_pool = 16; }},
        Variant{"tube", [](TrainOptions* t) {
                  t->tube_augmentation = true;
                  t->shift_pad = 2;
                  t->color_jitter = 0.2;
                }},
        Variant{"no_failures", [](TrainOptions* t) { t->use_failures = false; }},
        Variant{"anchors_by_subtask", [](TrainOptions* t) { t->anchor_sampling = "subtask"; }},
        Variant{"bf16", [](TrainOptions* t) { t->train_precision = "bf16"; }},
        Variant{"honest_failures", [](TrainOptions* t) { t->failure_reward = "honest"; }},
        Variant{"failure_ranking", [](TrainOptions* t) {
                  t->failure_ranking = 1.0;
                  t->batch_size = 16;
                }},
        Variant{"mean_progressive", [](TrainOptions* t) {
                  t->progressive_sum = false;
                  t->progressive_epsilon = 0.5;
                }},
        Variant{"no_augmentation", [](TrainOptions* t) {
                  t->shift_pad = 0;
                  t->color_jitter = 0;
                }}),
    [](const ::testing::TestParamInfo<Variant>& info) { return info.param.name; });

// The scores of `episode` under `instructions` (the task's, or any other
// text) with every subtask's reward.
std::vector<StepScore> ScoreWith(const RewardModel& model, const Episode& episode,
                                 const std::vector<std::string>& instructions) {
  auto subtasks = model.MakeSubtasks(instructions);
  CHECK(subtasks.ok()) << subtasks.status();
  std::vector<StepFrames> frames(static_cast<size_t>(episode.info().num_steps));
  for (int t = 0; t < episode.info().num_steps; ++t) {
    auto frame = episode.LoadFrame(0, t);
    CHECK(frame.ok()) << frame.status();
    frames[static_cast<size_t>(t)].push_back(*frame);
  }
  SessionOptions options;
  options.subtask_rewards = true;
  auto scores = model.ScoreEpisode(frames, **subtasks, 64, nullptr, options);
  CHECK(scores.ok()) << scores.status();
  return *scores;
}

// Both ablations train and are stored as such. Without the subtask
// embedding (video_only) z is the zero vector: every similarity is exactly
// (cos(v, 0) + 1) / 2 = 1/2, every subtask gets the same reward, and other
// instructions change nothing. Without the transformer the embedding is
// still there, so both do depend on the subtask and its text.
TEST(TrainerAblationTest, ArchitectureAblationsTrain) {
  const std::string dir = (fs::path(FreshTempDir("ablation")) / "data").string();
  ColourDataOptions o;
  o.episodes = 3;
  o.steps = 12;
  ASSERT_TRUE(testutil::WriteColourDataset(dir, o).ok());
  auto data = OpenOrDie(dir);
  const std::vector<std::string> other = {"open the door.", "close the drawer.", "wave."};
  for (int variant = 0; variant < 2; ++variant) {
    ArchitectureOptions arch = TinyArchitecture();
    if (variant == 0) arch.use_transformer = false;
    if (variant == 1) arch.use_subtask_embedding = false;
    const std::string out = OutDir(absl::StrCat("ablation", variant));
    auto result = Train(*data, arch, QuickOptions(3), InferenceOptions(), out, nullptr);
    ASSERT_TRUE(result.ok()) << variant << ": " << result.status();
    auto model = RewardModel::Load(out);
    ASSERT_TRUE(model.ok()) << variant << ": " << model.status();
    EXPECT_EQ((*model)->architecture().use_transformer, variant != 0);
    EXPECT_EQ((*model)->architecture().use_subtask_embedding, variant != 1);
    const std::vector<StepScore> task = ScoreWith(**model, data->episode(0), testutil::ColourInstructions());
    const std::vector<StepScore> text = ScoreWith(**model, data->episode(0), other);
    ASSERT_EQ(task.size(), text.size());
    bool similarity_varies = false, reward_varies = false, text_matters = false;
    for (size_t t = 0; t < task.size(); ++t) {
      ASSERT_EQ(task[t].similarity.size(), 3u);
      ASSERT_EQ(task[t].subtask_rewards.size(), 3u);
      for (size_t k = 0; k < 3; ++k) {
        if (variant == 1) {
          EXPECT_EQ(task[t].similarity[k], 0.5) << "step " << t << " subtask " << k;
          EXPECT_NEAR(task[t].subtask_rewards[k], task[t].subtask_rewards[0], 1e-5) << t << " " << k;
          EXPECT_NEAR(text[t].subtask_rewards[k], task[t].subtask_rewards[k], 1e-5) << t << " " << k;
        }
        similarity_varies |= task[t].similarity[k] != 0.5;
        reward_varies |= std::abs(task[t].subtask_rewards[k] - task[t].subtask_rewards[0]) > 1e-4;
        text_matters |= std::abs(text[t].subtask_rewards[k] - task[t].subtask_rewards[k]) > 1e-4;
      }
      if (variant == 1) {
        EXPECT_EQ(task[t].subtask, 0) << t;  // equal similarities: eta favours 0
      }
    }
    EXPECT_EQ(similarity_varies, variant == 0);
    EXPECT_EQ(reward_varies, variant == 0);
    EXPECT_EQ(text_matters, variant == 0);
  }
}

// ---------------------------------------------------------------------------
// Progress and cancellation.

TEST_F(TrainerTest, ProgressReportsEveryStepWithTheLearningRateSchedule) {
  auto data = OpenOrDie(*train_dir_);
  TrainOptions t = QuickOptions(6);
  t.log_every = 1;
  t.lr = 1e-3;
  t.warmup_steps = 2;
  t.val_fraction = 0.25;
  t.eval_every = 3;
  std::vector<TrainProgress> seen;
  auto result = Train(*data, TinyArchitecture(), t, InferenceOptions(), OutDir("progress"),
                      [&](const TrainProgress& p) { seen.push_back(p); });
  ASSERT_TRUE(result.ok()) << result.status();
  ASSERT_EQ(seen.size(), 6u);
  for (size_t i = 0; i < seen.size(); ++i) {
    EXPECT_EQ(seen[i].step, static_cast<int>(i) + 1);
    EXPECT_EQ(seen[i].total_steps, 6);
    EXPECT_TRUE(std::isfinite(seen[i].loss));
    EXPECT_EQ(seen[i].validated, (i + 1) % 3 == 0) << i;
  }
  // Linear warm-up over 2 steps, then cosine decay over the remaining 4:
  // lr(s) = 1e-3 * (s + 1) / 2 for s < 2, else 1e-3 * (1 + cos(pi (s - 2) / 4)) / 2.
  const double pi = std::acos(-1.0);
  for (int s = 0; s < 6; ++s) {
    const double expected = s < 2 ? 1e-3 * (s + 1) / 2 : 1e-3 * 0.5 * (1 + std::cos(pi * (s - 2) / 4.0));
    EXPECT_NEAR(seen[static_cast<size_t>(s)].lr, expected, 1e-12) << s;
  }
  EXPECT_GE(seen[5].val_precision, 0.0);
  EXPECT_LE(seen[5].val_precision, 1.0);
  EXPECT_TRUE(result->metrics.contains("validation"));
}

TEST_F(TrainerTest, CancelStopsWithCancelledAndWritesNothing) {
  auto data = OpenOrDie(*train_dir_);
  int polls = 0;
  const std::string out = OutDir("cancel");
  int last_step = 0;
  TrainOptions t = QuickOptions(50);
  t.log_every = 1;
  auto result = Train(*data, TinyArchitecture(), t, InferenceOptions(), out,
                      [&](const TrainProgress& p) { last_step = p.step; },
                      [&]() { return ++polls > 3; });
  EXPECT_EQ(result.status().code(), absl::StatusCode::kCancelled);
  EXPECT_EQ(last_step, 3);
  EXPECT_FALSE(fs::exists(out));
}


// ---------------------------------------------------------------------------
// Checkpoints.

// A run with validation (best-weight selection), dropout and augmentation, so
// that every part of the state a checkpoint keeps changes the result.
TrainOptions CheckpointedOptions(const std::string& checkpoint_dir) {
  TrainOptions t = QuickOptions(12);
  t.val_fraction = 0.25;
  t.eval_every = 4;
  t.log_every = 1;
  t.checkpoint_every = 5;
  t.checkpoint_dir = checkpoint_dir;
  return t;
}

// Trains with `t` and stops it (cancel) once step `stop_after` has run: the
// status of that run (CANCELLED when it stopped there).
absl::Status TrainAndStopAfter(const Dataset& data, const ArchitectureOptions& arch, const TrainOptions& t,
                               const std::string& out, int stop_after) {
  int last_step = 0;
  return Train(data, arch, t, InferenceOptions(), out, [&](const TrainProgress& p) { last_step = p.step; },
               [&]() { return last_step >= stop_after; })
      .status();
}

ArchitectureOptions DropoutArchitecture() {
  ArchitectureOptions arch = TinyArchitecture();
  arch.dropout = 0.2;
  return arch;
}

TEST_F(TrainerTest, AStoppedRunResumesFromItsCheckpointToTheUninterruptedRunsWeights) {
  auto data = OpenOrDie(*train_dir_);
  const std::string whole = OutDir("ckpt_whole");
  TrainOptions plain = CheckpointedOptions("");
  plain.checkpoint_every = 0;
  ASSERT_TRUE(Train(*data, DropoutArchitecture(), plain, InferenceOptions(), whole, nullptr).ok());

  // Stopped after step 7: the checkpoint of step 5 stays, no model is written.
  const std::string ckpt = (fs::path(FreshTempDir("ckpt")) / "m.checkpoint").string();
  const std::string out = OutDir("ckpt_resumed");
  ASSERT_EQ(TrainAndStopAfter(*data, DropoutArchitecture(), CheckpointedOptions(ckpt), out, 7).code(),
            absl::StatusCode::kCancelled);
  EXPECT_FALSE(fs::exists(out));
  ASSERT_TRUE(fs::exists(fs::path(ckpt) / "checkpoint.json"));

  // Resumed: steps 6..12 run, and the model is the uninterrupted run's.
  TrainOptions resume = CheckpointedOptions(ckpt);
  resume.resume = true;
  std::vector<int> steps;
  auto resumed = Train(*data, DropoutArchitecture(), resume, InferenceOptions(), out,
                       [&](const TrainProgress& p) { steps.push_back(p.step); });
  ASSERT_TRUE(resumed.ok()) << resumed.status();
  EXPECT_EQ(resumed->steps_run, 12);
  ASSERT_FALSE(steps.empty());
  EXPECT_EQ(steps.front(), 6);
  EXPECT_EQ(steps.back(), 12);
  const auto expected = ScoreFirstEpisode(whole, *data);
  const auto got = ScoreFirstEpisode(out, *data);
  ASSERT_EQ(expected.size(), got.size());
  for (size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].reward, expected[i].reward) << i;
    EXPECT_EQ(got[i].similarity, expected[i].similarity) << i;
    EXPECT_EQ(got[i].subtask, expected[i].subtask) << i;
  }
  auto manifest = ReadModelManifest(out);
  ASSERT_TRUE(manifest.ok());
  EXPECT_EQ(manifest->training.at("resumed_at"), nlohmann::json::array({5}));
  EXPECT_EQ(manifest->training.at("best_step"),
            ReadModelManifest(whole)->training.at("best_step"));
  // The model supersedes the checkpoint.
  EXPECT_FALSE(fs::exists(ckpt));
}

TEST_F(TrainerTest, ACheckpointLeftAsideByAKilledReplaceIsPutBackAndResumed) {
  auto data = OpenOrDie(*train_dir_);
  const std::string ckpt = (fs::path(FreshTempDir("ckpt_aside")) / "m.checkpoint").string();
  ASSERT_EQ(TrainAndStopAfter(*data, TinyArchitecture(), CheckpointedOptions(ckpt), OutDir("ckpt_aside_a"), 7).code(),
            absl::StatusCode::kCancelled);
  // As a kill between the two renames of the next save would leave it.
  fs::rename(ckpt, ckpt + ".old-0123456789abcdef");
  TrainOptions t = CheckpointedOptions(ckpt);
  t.resume = true;
  const std::string out = OutDir("ckpt_aside_b");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
  EXPECT_EQ(ReadModelManifest(out)->training.at("resumed_at"), nlohmann::json::array({5}));
  EXPECT_FALSE(fs::exists(ckpt + ".old-0123456789abcdef"));
}

TEST_F(TrainerTest, TheBestWeightsSoFarSurviveAResume) {
  // A learning rate so small that no later validation beats the first one
  // (step 4, before the checkpoint of step 5) by the selection's margin: the
  // best weights stay step 4's only if the checkpoint carried them. (At 1e-9
  // the validation EPIC of step 8 moved by 1.1e-6 on one CPU, past the 1e-6
  // margin; at 1e-15 it does not move in the printed digits.)
  constexpr double kNegligibleLr = 1e-15;
  auto data = OpenOrDie(*train_dir_);
  TrainOptions whole = CheckpointedOptions("");
  whole.checkpoint_every = 0;
  whole.lr = kNegligibleLr;
  const std::string whole_out = OutDir("ckpt_best_whole");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), whole, InferenceOptions(), whole_out, nullptr).ok());
  ASSERT_EQ(ReadModelManifest(whole_out)->training.at("best_step"), 4);

  const std::string ckpt = (fs::path(FreshTempDir("ckpt_best")) / "m.checkpoint").string();
  TrainOptions t = CheckpointedOptions(ckpt);
  t.lr = kNegligibleLr;
  ASSERT_EQ(TrainAndStopAfter(*data, TinyArchitecture(), t, OutDir("ckpt_best_a"), 7).code(),
            absl::StatusCode::kCancelled);
  t.resume = true;
  const std::string out = OutDir("ckpt_best_b");
  ASSERT_TRUE(Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr).ok());
  EXPECT_EQ(ReadModelManifest(out)->training.at("best_step"), 4);
  EXPECT_EQ(ScoreFirstEpisode(out, *data)[3].reward, ScoreFirstEpisode(whole_out, *data)[3].reward);
}

TEST_F(TrainerTest, AResumedRunWithoutItsOwnOptionsIsRefusedAndTheCheckpointKept) {
  auto data = OpenOrDie(*train_dir_);
  const std::string ckpt = (fs::path(FreshTempDir("ckpt_other")) / "m.checkpoint").string();
  ASSERT_EQ(TrainAndStopAfter(*data, TinyArchitecture(), CheckpointedOptions(ckpt), OutDir("ckpt_other_a"), 5).code(),
            absl::StatusCode::kCancelled);
  ASSERT_TRUE(fs::exists(fs::path(ckpt) / "checkpoint.json"));
  const std::string before = *ReadFile((fs::path(ckpt) / "checkpoint.json").string());

  // Another learning rate: another run.
  TrainOptions other = CheckpointedOptions(ckpt);
  other.resume = true;
  other.lr = 1e-3;
  const std::string out = OutDir("ckpt_other_b");
  auto refused = Train(*data, TinyArchitecture(), other, InferenceOptions(), out, nullptr);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(refused.status().message().find("/training/lr"), std::string::npos) << refused.status();
  // Another architecture too.
  TrainOptions same = CheckpointedOptions(ckpt);
  same.resume = true;
  auto other_arch = Train(*data, DropoutArchitecture(), same, InferenceOptions(), out, nullptr);
  EXPECT_EQ(other_arch.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(other_arch.status().message().find("/architecture/dropout"), std::string::npos);
  // The same run without resume does not overwrite it.
  auto unasked = Train(*data, TinyArchitecture(), CheckpointedOptions(ckpt), InferenceOptions(), out, nullptr);
  EXPECT_EQ(unasked.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_FALSE(fs::exists(out));
  EXPECT_EQ(*ReadFile((fs::path(ckpt) / "checkpoint.json").string()), before);
  // Without a checkpoint_dir, checkpointing and resuming are bad options.
  TrainOptions no_dir = CheckpointedOptions("");
  EXPECT_EQ(Train(*data, TinyArchitecture(), no_dir, InferenceOptions(), out, nullptr).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// anchor_sampling and train_precision came after the first checkpoints: at
// the behaviour before them ("frames", "fp32") a run fingerprints as one
// without the option, so those resume; another value is another run.
TEST(CheckpointFingerprintTest, AnOptionAtItsOldBehaviourKeepsOlderCheckpointsResumable) {
  const nlohmann::json arch = ToJson(TinyArchitecture());
  // Each option added later, and a value other than its old behaviour.
  const std::vector<std::pair<std::string, std::string>> added = {{"anchor_sampling", "subtask"},
                                                                  {"train_precision", "bf16"}};
  for (const auto& [name, other] : added) {
    nlohmann::json before = ToJson(TrainOptions());
    before.erase(name);
    EXPECT_EQ(CheckpointFingerprint("d", arch, ToJson(TrainOptions())),
              CheckpointFingerprint("d", arch, before))
        << name;
    nlohmann::json changed = ToJson(TrainOptions());
    changed[name] = other;
    EXPECT_NE(CheckpointFingerprint("d", arch, changed), CheckpointFingerprint("d", arch, before)) << name;
  }
}

// bf16 rounds the network's trunk and nothing else: from the same seed (the
// same weights and windows) the first step's loss is the fp32 step's up to
// bfloat16's rounding but not equal to it, the saved weights are fp32, the
// model loads and scores, and the thread's autocast is off afterwards.
TEST_F(TrainerTest, Bf16TrainingRoundsTheTrunkAndSavesAnFp32Model) {
  auto data = OpenOrDie(*train_dir_);
  const std::string fp32_out = OutDir("precision_fp32"), bf16_out = OutDir("precision_bf16");
  auto first_loss = [&](const std::string& precision) {
    TrainOptions t = QuickOptions(3);
    t.log_every = 1;
    t.threads = 1;
    t.train_precision = precision;
    std::vector<TrainProgress> progress;
    auto result = Train(*data, TinyArchitecture(), t, InferenceOptions(), precision == "bf16" ? bf16_out : fp32_out,
                        [&](const TrainProgress& p) { progress.push_back(p); });
    EXPECT_TRUE(result.ok()) << result.status();
    return progress.empty() ? std::nan("") : progress.front().loss;
  };
  const double fp32 = first_loss("fp32");
  const double bf16 = first_loss("bf16");
  EXPECT_FALSE(at::autocast::is_cpu_enabled());
  ASSERT_TRUE(std::isfinite(fp32) && std::isfinite(bf16)) << fp32 << " " << bf16;
  EXPECT_NE(bf16, fp32);
  EXPECT_NEAR(bf16, fp32, 0.05 * std::abs(fp32) + 1e-3);

  ModelManifest manifest;
  auto net = LoadNet(bf16_out, &manifest);
  ASSERT_TRUE(net.ok()) << net.status();
  EXPECT_EQ(manifest.training.value("train_precision", ""), "bf16");
  for (const torch::Tensor& p : (*net)->parameters()) EXPECT_EQ(p.scalar_type(), torch::kFloat);
  auto model = RewardModel::Load(bf16_out);
  ASSERT_TRUE(model.ok()) << model.status();
  auto scores = ScoreDatasetEpisode(**model, data->episode(0));
  ASSERT_TRUE(scores.ok()) << scores.status();
  for (const StepScore& s : *scores) EXPECT_TRUE(std::isfinite(s.reward));
}

TEST_F(TrainerTest, ResumeWithoutACheckpointStartsAfresh) {
  auto data = OpenOrDie(*train_dir_);
  const std::string ckpt = (fs::path(FreshTempDir("ckpt_none")) / "m.checkpoint").string();
  TrainOptions t = CheckpointedOptions(ckpt);
  t.resume = true;
  const std::string out = OutDir("ckpt_none");
  auto result = Train(*data, TinyArchitecture(), t, InferenceOptions(), out, nullptr);
  ASSERT_TRUE(result.ok()) << result.status();
  EXPECT_EQ(result->steps_run, 12);
  EXPECT_FALSE(ReadModelManifest(out)->training.contains("resumed_at"));
  EXPECT_FALSE(fs::exists(ckpt));
}

}  // namespace
}  // namespace reds
