// Relabelling rollouts with a model (see relabel.h).
#include "model/relabel.h"

#include <utility>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "model/internal/dataset_scoring.h"
#include "model/manifest.h"
#include "model/names.h"
#include "model/status_macros.h"

namespace reds {
namespace {

// The model's view of frames already loaded for every camera of an episode:
// frames[c][t] -> steps[t][model camera].
std::vector<StepFrames> ModelSteps(const std::vector<std::vector<cv::Mat>>& frames,
                                   const std::vector<int>& cameras, int num_steps) {
  std::vector<StepFrames> steps(static_cast<size_t>(num_steps));
  for (int t = 0; t < num_steps; ++t) {
    for (int c : cameras) steps[static_cast<size_t>(t)].push_back(frames[static_cast<size_t>(c)][static_cast<size_t>(t)]);
  }
  return steps;
}

// The cursor that relabels a rollout of `subtasks` under `rule`.
absl::StatusOr<CursorOptions> RelabelCursor(const RewardModel& model, const Subtasks& subtasks,
                                            const RelabelRule& rule) {
  CursorOptions cursor = model.CursorOptionsFor(subtasks);
  if (rule.cursor) return cursor;
  // The rule's percentile applies to the task's failure signal.
  const FailureSignal signal = cursor.failure_signal;
  std::vector<double> thresholds = subtasks.SignalThresholdsAt(signal, rule.failure_percentile);
  if (thresholds.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "the model stores no ", FailureSignalName(signal), " percentile ", rule.failure_percentile,
        " for this task: choose one its calibration stored (manifest tasks[].",
        PercentileTableKey(signal), ", "
        "the calibration grid of docs/TRAINING.md; `reds calibrate` stores them for an older model)"));
  }
  cursor.failure_thresholds = std::move(thresholds);
  cursor.failure_patience = rule.failure_patience;
  return cursor;
}

}  // namespace

absl::StatusOr<RelabelRule> ParseRelabelRule(const std::string& text) {
  RelabelRule rule;
  constexpr absl::string_view kOutcome = "+outcome";
  absl::string_view base = text;
  if (absl::ConsumeSuffix(&base, kOutcome)) rule.outcome = true;
  if (base == "cursor") return rule;
  const std::vector<std::string> parts = absl::StrSplit(base, '/');
  double q = 0.0;
  int p = 0;
  if (parts.size() != 2 || !absl::SimpleAtod(parts[0], &q) || !absl::SimpleAtoi(parts[1], &p) ||
      !(q > 0.0 && q < 100.0) || p < 1 || p > 1000) {
    return QuotingError(absl::StatusCode::kInvalidArgument,
                        "failure rule must be 'cursor' or 'Q/P' (score percentile 0 < Q < 100, "
                        "patience 1 <= P <= 1000), optionally followed by '+outcome', not '",
                        text, "'");
  }
  rule.cursor = false;
  rule.failure_percentile = q;
  rule.failure_patience = p;
  return rule;
}

void ApplyRolloutOutcome(bool success, RelabelResult& relabelled) {
  if (success) {
    relabelled.failed_from = -1;
    return;
  }
  if (relabelled.failed_from >= 0 || relabelled.labels.empty()) return;
  const int last = relabelled.labels.back();
  int entry = static_cast<int>(relabelled.labels.size()) - 1;
  while (entry > 0 && relabelled.labels[static_cast<size_t>(entry - 1)] == last) --entry;
  relabelled.failed_from = entry;
}

absl::Status CheckRelabelOptions(const RewardModel& model, const Dataset& data,
                                 const RelabelOptions& options) {
  if (options.keep != "all" && options.keep != "failures") {
    return QuotingError(absl::StatusCode::kInvalidArgument, "keep must be all or failures, not '",
                        options.keep, "'");
  }
  ASSIGN_OR_RETURN(const RelabelRule rule, ParseRelabelRule(options.failure_rule));
  if (rule.cursor) return absl::OkStatus();
  for (int i = 0; i < data.num_episodes(); ++i) {
    const EpisodeInfo& info = data.episode(i).info();
    if (info.source == EpisodeSource::kExpert) continue;
    ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, info));
    RETURN_IF_ERROR(RelabelCursor(model, *subtasks, rule).status());
  }
  return absl::OkStatus();
}

absl::Status RelabelDataset(const RewardModel& model, const Dataset& data,
                            const std::string& out_dir, const std::string& keep,
                            const std::string& failure_rule) {
  RelabelOptions options;
  options.keep = keep;
  options.failure_rule = failure_rule;
  RETURN_IF_ERROR(CheckRelabelOptions(model, data, options));
  ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer, DatasetWriter::Create(out_dir));
  options.writer = writer.get();
  return RelabelEpisodes(model, data, options).status();
}

absl::StatusOr<std::vector<RelabelledEpisodeReport>> RelabelEpisodes(
    const RewardModel& model, const Dataset& data, const RelabelOptions& options) {
  RETURN_IF_ERROR(CheckRelabelOptions(model, data, options));
  ASSIGN_OR_RETURN(const RelabelRule rule, ParseRelabelRule(options.failure_rule));
  std::vector<RelabelledEpisodeReport> reports;
  for (int i = 0; i < data.num_episodes(); ++i) {
    if (options.cancel && options.cancel()) return absl::CancelledError("relabelling cancelled");
    const Episode& episode = data.episode(i);
    EpisodeInfo info = episode.info();
    RelabelledEpisodeReport report;
    report.id = info.id;
    report.source = info.source;
    // Frames are needed to score a rollout or to copy the episode (every
    // camera, not only the model's); an expert without a writer needs none.
    const bool rollout = info.source != EpisodeSource::kExpert;
    std::vector<std::vector<cv::Mat>> frames(info.cameras.size());
    if (rollout || options.writer != nullptr) {
      for (size_t c = 0; c < info.cameras.size(); ++c) {
        for (int t = 0; t < info.num_steps; ++t) {
          ASSIGN_OR_RETURN(cv::Mat m, episode.LoadFrame(static_cast<int>(c), t));
          frames[c].push_back(std::move(m));
        }
      }
    }
    if (rollout) {
      ASSIGN_OR_RETURN(std::vector<int> cameras, CameraIndices(model, info));
      ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, info));
      ASSIGN_OR_RETURN(const CursorOptions cursor, RelabelCursor(model, *subtasks, rule));
      SessionOptions scoring;
      scoring.subtask_rewards = cursor.needs_signal_values();
      ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                       model.ScoreEpisode(ModelSteps(frames, cameras, info.num_steps), *subtasks, 64,
                                          nullptr, scoring));
      std::vector<std::vector<double>> scores, values;
      for (const StepScore& s : steps) {
        scores.push_back(s.score);
        values.push_back(FailureSignalValues(s, cursor.failure_signal));
      }
      RelabelResult relabelled = RelabelScores(scores, cursor, values);
      if (rule.outcome) ApplyRolloutOutcome(info.success, relabelled);
      info.labels = relabelled.labels;
      info.failed_from = relabelled.failed_from;
      info.source = EpisodeSource::kRelabelled;
      report.relabelled = true;
      if (options.keep == "failures") {
        if (info.failed_from < 0) {
          report.written = false;
        } else {
          for (int t = 0; t < info.failed_from; ++t) info.labels[static_cast<size_t>(t)] = kUnlabelled;
        }
      }
    }
    report.labels = info.labels;
    report.failed_from = info.failed_from;
    if (options.writer != nullptr && report.written) {
      info.id.clear();
      auto added = options.writer->Add(info, frames);
      if (!added.ok()) return added.status();
    }
    reports.push_back(std::move(report));
    if (options.progress) options.progress(i + 1, data.num_episodes());
  }
  return reports;
}

}  // namespace reds
