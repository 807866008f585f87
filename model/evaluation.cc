// Evaluation of a model on a dataset (see evaluation.h).
#include "model/evaluation.h"

#include <algorithm>
#include <cmath>
#include <tuple>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "model/cursor.h"
#include "model/internal/dataset_scoring.h"
#include "model/reward_metrics.h"
#include "model/status_macros.h"

namespace reds {

// internal/dataset_scoring.h
absl::StatusOr<std::vector<int>> CameraIndices(const RewardModel& model, const EpisodeInfo& info) {
  std::vector<int> out;
  for (const std::string& camera : model.architecture().cameras) {
    auto it = std::find(info.cameras.begin(), info.cameras.end(), camera);
    if (it == info.cameras.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("episode ", info.id, " has no camera '", camera, "' that the model needs"));
    }
    out.push_back(static_cast<int>(it - info.cameras.begin()));
  }
  return out;
}

absl::StatusOr<std::shared_ptr<const Subtasks>> SubtasksFor(const RewardModel& model,
                                                            const EpisodeInfo& info) {
  auto known = model.TaskSubtasks(info.task);
  if (known.ok() && (*known)->instructions() == info.instructions) return known;
  return model.MakeSubtasks(info.instructions);
}

namespace {

absl::StatusOr<std::vector<StepFrames>> LoadEpisodeFrames(const RewardModel& model,
                                                          const Episode& episode) {
  const EpisodeInfo& info = episode.info();
  ASSIGN_OR_RETURN(std::vector<int> cameras, CameraIndices(model, info));
  std::vector<StepFrames> frames(static_cast<size_t>(info.num_steps));
  for (int t = 0; t < info.num_steps; ++t) {
    for (int c : cameras) {
      ASSIGN_OR_RETURN(cv::Mat m, episode.LoadFrame(c, t));
      frames[static_cast<size_t>(t)].push_back(std::move(m));
    }
  }
  return frames;
}

struct Accumulator {
  int episodes = 0;
  std::vector<double> predicted, truth, truth_failure;
  std::vector<double> dense_predicted, dense_truth;
  std::vector<int> predicted_subtask, true_subtask;
  int64_t later = 0;
  FailureDetection cursor, paper;
  // Confidence of labelled frames outside / inside failure phases.
  std::vector<double> confidence, failure_confidence;
};

double MeanOrNaN(const std::vector<double>& values) {
  double sum = 0.0;
  int n = 0;
  for (double v : values) {
    if (std::isnan(v)) continue;
    sum += v;
    ++n;
  }
  return n == 0 ? std::nan("") : sum / n;
}

double EpicOrNaN(const std::vector<double>& a, const std::vector<double>& b) {
  auto epic = EpicDistance(a, b);
  return epic.ok() ? *epic : std::nan("");
}

// `experts`: the accumulator of the evaluation's expert episodes, the
// in-distribution side of the confidence AUC.
EvalRow Finish(const std::string& split, const Accumulator& a, const Accumulator& experts) {
  EvalRow row;
  row.split = split;
  row.episodes = a.episodes;
  row.frames = static_cast<int>(a.truth.size());
  row.epic = EpicOrNaN(a.predicted, a.truth);
  row.epic_failure = EpicOrNaN(a.predicted, a.truth_failure);
  row.epic_dense = EpicOrNaN(a.dense_predicted, a.dense_truth);
  row.dense_frames = static_cast<int>(a.dense_truth.size());
  row.precision = SubtaskPrecision(a.predicted_subtask, a.true_subtask);
  row.later_share = a.truth.empty() ? 0.0 : static_cast<double>(a.later) / static_cast<double>(a.truth.size());
  row.cursor_detection = a.cursor;
  row.paper_detection = a.paper;
  row.mean_confidence = MeanOrNaN(a.confidence);
  row.failure_confidence = MeanOrNaN(a.failure_confidence);
  row.confidence_auc = RocAuc(experts.confidence, a.failure_confidence);
  return row;
}

void AddDetection(const RelabelResult& detected, const EpisodeInfo& info, FailureDetection* out) {
  out->frames.Add(detected.failed_from, info.failed_from, info.num_steps);
  out->episodes.Add(detected.failed_from >= 0 ? 0 : -1, info.failed_from >= 0 ? 0 : -1, 1);
}

}  // namespace

absl::StatusOr<std::vector<StepScore>> ScoreDatasetEpisode(const RewardModel& model,
                                                           const Episode& episode,
                                                           bool monotonic, bool embeddings) {
  ASSIGN_OR_RETURN(std::vector<StepFrames> frames, LoadEpisodeFrames(model, episode));
  ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, episode.info()));
  SessionOptions options;
  options.monotonic = monotonic;
  options.subtask_rewards = true;
  options.embeddings = embeddings;
  return model.ScoreEpisode(frames, *subtasks, 64, nullptr, options);
}

std::optional<CursorOptions> PaperCursorOptions(const Subtasks& subtasks) {
  std::vector<double> p75 = subtasks.ThresholdsAt(75.0);
  if (p75.empty()) return std::nullopt;
  CursorOptions options;
  options.advance_thresholds = p75;
  options.failure_thresholds = p75;
  options.failure_patience = 1;
  return options;
}

absl::StatusOr<std::vector<EvalRow>> EvaluateEpisodes(const RewardModel& model,
                                                      const std::vector<const Episode*>& episodes,
                                                      bool monotonic) {
  Accumulator expert, other, all;
  for (const Episode* episode : episodes) {
    const EpisodeInfo& info = episode->info();
    const bool labelled = std::any_of(info.labels.begin(), info.labels.end(),
                                      [](int l) { return l >= 0; });
    if (!labelled) continue;
    ASSIGN_OR_RETURN(std::vector<StepFrames> frames, LoadEpisodeFrames(model, *episode));
    ASSIGN_OR_RETURN(std::shared_ptr<const Subtasks> subtasks, SubtasksFor(model, info));
    const CursorOptions cursor = model.CursorOptionsFor(*subtasks);
    SessionOptions options;
    options.monotonic = monotonic;
    options.subtask_rewards = cursor.needs_signal_values();
    ASSIGN_OR_RETURN(std::vector<StepScore> steps,
                     model.ScoreEpisode(frames, *subtasks, 64, nullptr, options));
    // Failure detection runs the cursor over the per-step scores (and
    // rewards), whichever rule chose the subtasks above (they do not depend
    // on it).
    std::vector<std::vector<double>> scores, values;
    for (const StepScore& s : steps) {
      scores.push_back(s.score);
      values.push_back(FailureSignalValues(s, cursor.failure_signal));
    }
    const RelabelResult by_cursor = RelabelScores(scores, cursor, values);
    const std::optional<CursorOptions> paper = PaperCursorOptions(*subtasks);
    std::optional<RelabelResult> by_paper;
    if (paper.has_value()) by_paper = RelabelScores(scores, *paper);
    const bool has_dense = static_cast<int>(info.dense_reward.size()) == info.num_steps;
    Accumulator& split = info.source == EpisodeSource::kExpert ? expert : other;
    for (Accumulator* a : {&split, &all}) {
      a->episodes++;
      AddDetection(by_cursor, info, &a->cursor);
      if (by_paper.has_value()) AddDetection(*by_paper, info, &a->paper);
      for (int t = 0; t < info.num_steps; ++t) {
        const int label = info.labels[static_cast<size_t>(t)];
        if (label < 0) continue;
        const bool failed = info.failed_at(t);
        const StepScore& s = steps[static_cast<size_t>(t)];
        a->predicted.push_back(s.reward);
        a->truth.push_back(GroundTruthReward(label, false));
        a->truth_failure.push_back(GroundTruthReward(label, failed));
        if (has_dense) {
          a->dense_predicted.push_back(s.reward);
          a->dense_truth.push_back(info.dense_reward[static_cast<size_t>(t)]);
        }
        if (s.subtask > label) a->later++;
        (failed ? a->failure_confidence : a->confidence).push_back(s.confidence);
        // Identification precision counts the frames with a subtask to find.
        a->predicted_subtask.push_back(s.subtask);
        a->true_subtask.push_back(failed ? kUnlabelled : label);
      }
    }
  }
  return std::vector<EvalRow>{Finish("expert", expert, expert), Finish("non-expert", other, expert),
                              Finish("all", all, expert)};
}

absl::StatusOr<ConfidenceSeparation> SeparateByConfidence(const RewardModel& model,
                                                          const Dataset& in_distribution,
                                                          const Dataset& out_of_distribution) {
  std::vector<double> in, out;
  for (const auto& [data, expert_only, values] :
       {std::tuple{&in_distribution, true, &in}, std::tuple{&out_of_distribution, false, &out}}) {
    for (int i = 0; i < data->num_episodes(); ++i) {
      const Episode& episode = data->episode(i);
      if (expert_only && episode.info().source != EpisodeSource::kExpert) continue;
      ASSIGN_OR_RETURN(std::vector<StepScore> steps, ScoreDatasetEpisode(model, episode));
      for (const StepScore& s : steps) values->push_back(s.confidence);
    }
  }
  ConfidenceSeparation result;
  result.in_frames = static_cast<int>(in.size());
  result.out_frames = static_cast<int>(out.size());
  result.in_mean = MeanOrNaN(in);
  result.out_mean = MeanOrNaN(out);
  result.auc = RocAuc(in, out);
  return result;
}

absl::StatusOr<std::vector<EvalRow>> Evaluate(const RewardModel& model, const Dataset& data,
                                              bool monotonic) {
  std::vector<const Episode*> episodes;
  for (int i = 0; i < data.num_episodes(); ++i) episodes.push_back(&data.episode(i));
  return EvaluateEpisodes(model, episodes, monotonic);
}

namespace {

// `digits` after the point; "-" for NaN.
std::string Number(double v, int digits = 3) {
  return std::isnan(v) ? std::string("-") : absl::StrFormat("%.*f", digits, v);
}

std::string Percent(double v) { return std::isnan(v) ? std::string("-") : absl::StrFormat("%.1f%%", 100.0 * v); }

std::string Detection(const FailureDetection& d) {
  if (d.frames.true_positive + d.frames.false_positive + d.frames.false_negative +
          d.frames.true_negative == 0) {
    return "- | - | - | -";
  }
  return absl::StrCat(Percent(d.frames.precision()), " | ", Percent(d.frames.recall()), " | ",
                      Number(d.frames.f1(), 2), " | ", Number(d.episodes.f1(), 2));
}

}  // namespace

std::string FormatEvalTable(const std::vector<EvalRow>& rows) {
  std::string out =
      "| split | episodes | frames | EPIC labels | EPIC failure -1 | EPIC dense | precision | "
      "later subtask |\n|---|---|---|---|---|---|---|---|\n";
  for (const EvalRow& r : rows) {
    if (r.frames == 0) {
      absl::StrAppendFormat(&out, "| %s | %d | 0 | - | - | - | - | - |\n", r.split, r.episodes);
      continue;
    }
    absl::StrAppendFormat(&out, "| %s | %d | %d | %s | %s | %s | %s | %s |\n", r.split, r.episodes,
                          r.frames, Number(r.epic), Number(r.epic_failure), Number(r.epic_dense),
                          Percent(r.precision), Percent(r.later_share));
  }
  out += "\nconfidence (mean outside / inside failure phases; ROC-AUC of expert frames against "
         "this split's failure frames)\n\n| split | confidence | in failure | AUC |\n|---|---|---|---|\n";
  for (const EvalRow& r : rows) {
    absl::StrAppendFormat(&out, "| %s | %s | %s | %s |\n", r.split, Number(r.mean_confidence),
                          Number(r.failure_confidence), Number(r.confidence_auc));
  }
  out += "\nfailure detection (per frame: precision | recall | F1; per episode: F1)\n\n"
         "| split | cursor P | cursor R | cursor F1 | cursor episode F1 | paper P | paper R | "
         "paper F1 | paper episode F1 |\n|---|---|---|---|---|---|---|---|---|\n";
  for (const EvalRow& r : rows) {
    absl::StrAppendFormat(&out, "| %s | %s | %s |\n", r.split, Detection(r.cursor_detection),
                          Detection(r.paper_detection));
  }
  return out;
}

namespace {

nlohmann::json NumberOrNull(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

}  // namespace

nlohmann::json ConfidenceSeparationToJson(const ConfidenceSeparation& s) {
  return {{"in_frames", s.in_frames},
          {"out_frames", s.out_frames},
          {"in_mean", NumberOrNull(s.in_mean)},
          {"out_mean", NumberOrNull(s.out_mean)},
          {"auc", NumberOrNull(s.auc)}};
}

nlohmann::json EvalRowsToJson(const std::vector<EvalRow>& rows) {
  const auto num = NumberOrNull;
  auto detection = [&num](const FailureDetection& d) {
    return nlohmann::json{{"frame_precision", num(d.frames.precision())},
                          {"frame_recall", num(d.frames.recall())},
                          {"frame_f1", d.frames.f1()},
                          {"episode_precision", num(d.episodes.precision())},
                          {"episode_recall", num(d.episodes.recall())},
                          {"episode_f1", d.episodes.f1()}};
  };
  nlohmann::json out = nlohmann::json::object();
  for (const EvalRow& r : rows) {
    out[r.split] = {{"episodes", r.episodes},
                    {"frames", r.frames},
                    {"epic_labels", num(r.epic)},
                    {"epic_failure", num(r.epic_failure)},
                    {"epic_dense", num(r.epic_dense)},
                    {"dense_frames", r.dense_frames},
                    {"precision", num(r.precision)},
                    {"later_share", num(r.later_share)},
                    {"cursor_detection", detection(r.cursor_detection)},
                    {"paper_detection", detection(r.paper_detection)},
                    {"mean_confidence", num(r.mean_confidence)},
                    {"failure_confidence", num(r.failure_confidence)},
                    {"confidence_auc", num(r.confidence_auc)}};
  }
  return out;
}

}  // namespace reds
