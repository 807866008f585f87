// Calibrating a trained model on its training data (see calibration.h): the
// episodes scored, the rule chosen per task (calibration.cc), the
// normalisation and confidence references stored, and `reds calibrate`'s
// Recalibrate.
#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/artefact.h"
#include "model/calibration.h"
#include "model/confidence.h"
#include "model/evaluation.h"
#include "model/internal/feature_cache.h"
#include "model/internal/model_io.h"
#include "model/internal/training_data.h"
#include "model/status_macros.h"

namespace reds {
namespace {

// One episode scored by the model, with its ground truth. An expert
// episode's windows also go to `confidence`: into the references' windows
// (`fit`, labelled steps outside a failure phase) or the held-out ones
// (with the subtask inference named).
absl::StatusOr<ScoredEpisode> ScoreForCalibration(const RewardModel& model, const Episode& episode,
                                                  ConfidenceFitTask* confidence, bool fit) {
  const EpisodeInfo& info = episode.info();
  const bool expert = info.source == EpisodeSource::kExpert;
  ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                   ScoreDatasetEpisode(model, episode, /*monotonic=*/false, /*embeddings=*/expert));
  ScoredEpisode out;
  for (size_t t = 0; expert && t < steps.size(); ++t) {
    const bool failed = info.failed_from >= 0 && static_cast<int>(t) >= info.failed_from;
    const int label = t < info.labels.size() ? info.labels[t] : -1;
    if (fit && label >= 0 && !failed) {
      confidence->fit.push_back(std::move(steps[t].embedding));
      confidence->fit_labels.push_back(label);
    } else if (!fit && !failed) {
      confidence->held_out.push_back(std::move(steps[t].embedding));
      confidence->held_out_subtasks.push_back(steps[t].subtask);
    }
  }
  for (const StepScore& step : steps) {
    out.scores.push_back(step.score);
    out.rewards.push_back(step.reward);
    out.subtask_rewards.push_back(step.subtask_rewards);
    if (!step.failure_logits.empty()) {
      out.head_signal.push_back(FailureSignalValues(step, FailureSignal::kHead));
    }
  }
  out.labels = info.labels;
  out.failed_from = info.failed_from;
  out.expert = info.source == EpisodeSource::kExpert;
  return out;
}

// The cursor rule `inference` asks for (calibration "validation" chooses,
// "fixed" takes the given percentiles), with the failure signals and onsets
// to choose from; the head signal only for a network with a failure head.
CursorCalibrationOptions RuleOptions(const InferenceOptions& inference, bool failure_head) {
  CursorCalibrationOptions options;
  options.choose = inference.calibration == "validation";
  options.advance_percentile = inference.advance_percentile;
  options.failure_percentile = inference.failure_percentile;
  options.failure_patience = inference.failure_patience;
  if (inference.failure_signal == "reward") {
    options.failure_signals = {FailureSignal::kReward};
  } else if (inference.failure_signal == "head") {
    options.failure_signals = {FailureSignal::kHead};
  } else if (inference.failure_signal == "auto" && options.choose) {
    options.failure_signals = {FailureSignal::kSimilarity, FailureSignal::kReward};
    if (failure_head) options.failure_signals.push_back(FailureSignal::kHead);
  }
  if (inference.failure_onset == "peak") {
    options.failure_onsets = {FailureOnset::kPeak};
  } else if (inference.failure_onset == "auto" && options.choose) {
    options.failure_onsets = {FailureOnset::kRunStart, FailureOnset::kPeak};
  }
  return options;
}

// The percentiles stored per task (TaskInfo::score_percentiles and the
// other signals' tables): both grids and the fixed percentiles, ascending,
// each once.
std::vector<double> StoredPercentiles(const CursorCalibrationOptions& options,
                                      const InferenceOptions& inference) {
  std::vector<double> table = options.advance_grid;
  table.insert(table.end(), options.failure_grid.begin(), options.failure_grid.end());
  table.push_back(inference.advance_percentile);
  table.push_back(inference.failure_percentile);
  std::sort(table.begin(), table.end());
  table.erase(std::unique(table.begin(), table.end()), table.end());
  return table;
}

// The task's episodes scored: `fit`, every labelled training episode of the
// task (the experts set thresholds, the labelled rollouts break ties of the
// failure rule); `select`, its validation episodes. Their expert windows go
// to `confidence`.
absl::Status ScoreTaskEpisodes(const RewardModel& model, const CalibrationSplit& split,
                               const std::string& task, ConfidenceFitTask* confidence,
                               std::vector<ScoredEpisode>* fit, std::vector<ScoredEpisode>* select) {
  for (const Episode* episode : split.fit) {
    const EpisodeInfo& info = episode->info();
    const bool labelled = std::any_of(info.labels.begin(), info.labels.end(),
                                      [](int l) { return l >= 0; });
    if (info.task != task || !labelled) continue;
    ASSIGN_OR_RETURN(ScoredEpisode scored, ScoreForCalibration(model, *episode, confidence, /*fit=*/true));
    fit->push_back(std::move(scored));
  }
  for (const Episode* episode : split.select) {
    if (episode->info().task != task) continue;
    ASSIGN_OR_RETURN(ScoredEpisode scored, ScoreForCalibration(model, *episode, confidence, /*fit=*/false));
    select->push_back(std::move(scored));
  }
  return absl::OkStatus();
}

// Writes the calibration of one task into `task`: the chosen rule and its
// thresholds, the percentile tables over `fit`, the normalisation and the
// largest raw expert reward.
void StoreTaskCalibration(const CursorCalibration& cal, const std::vector<ScoredEpisode>& fit,
                          const std::vector<double>& percentiles, bool failure_head, TaskInfo* task) {
  const int m = static_cast<int>(task->instructions.size());
  task->advance_thresholds = cal.cursor.advance_thresholds;
  task->failure_thresholds = cal.cursor.failure_thresholds;
  task->failure_patience = cal.failure_patience;
  task->advance_percentile = cal.advance_percentile;
  task->failure_percentile = cal.failure_percentile;
  task->failure_signal = cal.failure_signal;
  task->failure_onset = cal.failure_onset;
  for (FailureSignal signal : kFailureSignals) {
    TaskInfo::PercentileTable& table = task->percentiles(signal);
    table.clear();
    if (signal == FailureSignal::kHead && !failure_head) continue;
    for (double q : percentiles) table.emplace_back(q, ScoreThresholds(fit, m, q, signal));
  }
  const RewardNormalization norm = FitRewardNormalization(fit);
  task->reward_offset = norm.offset;
  task->reward_scale = norm.scale;
  double task_max = -std::numeric_limits<double>::infinity();
  for (const ScoredEpisode& e : fit) {
    if (!e.expert) continue;
    for (double r : e.rewards) task_max = std::max(task_max, r);
  }
  task->max_expert_reward = std::isfinite(task_max) ? task_max : 0.0;
}

// What the calibration of one task used, chose and measured
// (manifest training["calibration"][task]).
nlohmann::json TaskReport(const CursorCalibration& cal, const std::vector<ScoredEpisode>& fit,
                          const std::vector<ScoredEpisode>& select) {
  int fit_experts = 0;
  for (const ScoredEpisode& e : fit) fit_experts += e.expert ? 1 : 0;
  int select_failed = 0;
  for (const ScoredEpisode& e : select) select_failed += e.failed_from >= 0 ? 1 : 0;
  auto finite_or_null = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  return {{"fit_expert_episodes", fit_experts},
          {"fit_rollouts", fit.size() - static_cast<size_t>(fit_experts)},
          {"select_episodes", select.size()},
          {"select_failed_episodes", select_failed},
          {"advance_percentile", cal.advance_percentile},
          {"failure_percentile", cal.failure_percentile},
          {"failure_patience", cal.failure_patience},
          {"failure_signal", FailureSignalName(cal.failure_signal)},
          {"failure_onset", FailureOnsetName(cal.failure_onset)},
          {"select_expert_cursor_precision", finite_or_null(cal.expert_precision)},
          {"select_failure_f1", finite_or_null(cal.failure_f1)}};
}

// The normalisation for instructions that are no training task (over every
// task's fit experts) and the largest expert reward of any task.
void StoreModelNormalization(const std::vector<ScoredEpisode>& all_fit, ModelManifest* manifest) {
  const RewardNormalization norm = FitRewardNormalization(all_fit);
  manifest->reward_offset = norm.offset;
  manifest->reward_scale = norm.scale;
  double global_max = -std::numeric_limits<double>::infinity();
  for (const TaskInfo& task : manifest->tasks) global_max = std::max(global_max, task.max_expert_reward);
  manifest->max_expert_reward = std::isfinite(global_max) ? global_max : 0.0;
}

// The confidence references (confidence.h) from the windows gathered while
// scoring; a model whose training data has no labelled expert window has
// none.
void StoreConfidence(const std::vector<ConfidenceFitTask>& tasks, uint64_t seed,
                     ModelManifest* manifest) {
  manifest->confidence = nullptr;
  ConfidenceOptions options;
  options.seed = seed;
  absl::StatusOr<ConfidenceModel> confidence = FitConfidence(tasks, options);
  if (confidence.ok()) {
    manifest->confidence = std::make_shared<const ConfidenceModel>(*std::move(confidence));
  } else {
    LOG(WARNING) << "no confidence references: " << confidence.status().message();
  }
}

}  // namespace

absl::Status CheckFailureSignal(const InferenceOptions& inference, const ArchitectureOptions& arch) {
  if (inference.failure_signal == "head" && !arch.failure_head) {
    return absl::InvalidArgumentError(
        "failure_signal head needs a network with a failure head (train with --failure_head)");
  }
  return absl::OkStatus();
}

absl::Status CalibrateModel(const RewardModel& model, const CalibrationSplit& split, uint64_t seed,
                            ModelManifest* manifest) {
  const bool failure_head = manifest->architecture.failure_head;
  const CursorCalibrationOptions options = RuleOptions(manifest->inference, failure_head);
  const std::vector<double> percentiles = StoredPercentiles(options, manifest->inference);
  std::vector<ScoredEpisode> all_fit;
  std::vector<ConfidenceFitTask> confidence_tasks;
  nlohmann::json report = nlohmann::json::object();
  for (TaskInfo& task : manifest->tasks) {
    const int m = static_cast<int>(task.instructions.size());
    ConfidenceFitTask& confidence = confidence_tasks.emplace_back();
    confidence.task = task.name;
    confidence.num_subtasks = m;
    std::vector<ScoredEpisode> fit, select;
    RETURN_IF_ERROR(ScoreTaskEpisodes(model, split, task.name, &confidence, &fit, &select));
    const CursorCalibration cal = CalibrateCursor(fit, select, m, options);
    StoreTaskCalibration(cal, fit, percentiles, failure_head, &task);
    report[task.name] = TaskReport(cal, fit, select);
    for (auto& e : fit) all_fit.push_back(std::move(e));
  }
  StoreModelNormalization(all_fit, manifest);
  manifest->training["calibration"] = report;
  StoreConfidence(confidence_tasks, seed, manifest);
  return absl::OkStatus();
}

namespace {

// Recalibrate on `data` once the manifest is read: the network loaded, its
// training/validation split rebuilt (same seed and fraction), the rule of
// `inference` calibrated anew and the model written to `out_dir`.
absl::StatusOr<nlohmann::json> RecalibrateModel(const Dataset& data, const std::string& model_dir,
                                                const TrainOptions& train,
                                                const InferenceOptions& inference,
                                                const std::string& out_dir) {
  SetComputeThreadsForThisThread(train.threads);
  ModelManifest manifest;
  ASSIGN_OR_RETURN(RedsNet net, LoadNet(model_dir, &manifest));
  manifest.architecture = WithFilesIn(manifest.architecture, model_dir);
  const ArchitectureOptions& arch = manifest.architecture;
  RETURN_IF_ERROR(CheckFailureSignal(inference, arch));
  if (manifest.data_digest != data.digest()) {
    return absl::FailedPreconditionError(
        "the dataset is not the model's training data (digest differs): calibration must see "
        "the same training/validation split");
  }
  ASSIGN_OR_RETURN(const TrainingData split, IndexTrainingData(data, arch, train));
  net->eval();
  std::shared_ptr<FrameFeatureCache> cache;
  if (net->encoder().frozen()) {
    ASSIGN_OR_RETURN(cache, MakeTrainingFeatureCache(arch, train, net->feature_width()));
    net->SetFeatureCache(cache);
  }
  const double eta = manifest.inference.eta;
  manifest.inference = inference;
  manifest.inference.eta = eta;  // the margin is part of the trained model
  ASSIGN_OR_RETURN(std::shared_ptr<const RewardModel> model, MakeRewardModel(net, manifest));
  RETURN_IF_ERROR(CalibrateModel(*model, {split.TrainEpisodes(), split.validation}, train.seed, &manifest));
  if (cache != nullptr) {
    LogFeatureCacheStats(*cache);
    net->SetFeatureCache(nullptr);
  }
  RETURN_IF_ERROR(SaveModel(net, manifest, out_dir));
  return manifest.training.at("calibration");
}

}  // namespace

absl::StatusOr<nlohmann::json> Recalibrate(const Dataset& data, const std::string& model_dir,
                                           const InferenceOptions& inference,
                                           const std::string& out_dir) {
  RETURN_IF_ERROR(Validate(inference));
  ModelManifest manifest;
  ASSIGN_OR_RETURN(manifest, ReadModelManifest(model_dir));
  TrainOptions train;
  train.seed = manifest.training.value("seed", uint64_t{0});
  train.val_fraction = manifest.training.value("val_fraction", 0.1);
  train.use_failures = manifest.training.value("use_failures", true);
  try {
    return RecalibrateModel(data, model_dir, train, inference, out_dir);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("calibration failed: ", e.what_without_backtrace()));
  }
}

}  // namespace reds
