// Cursor and normalisation calibration (see calibration.h).
#include "model/calibration.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "model/reward_metrics.h"

namespace reds {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Monotonic-cursor precision over the labelled, non-failed frames of the
// expert episodes; NaN when there are none.
double ExpertCursorPrecision(const std::vector<ScoredEpisode>& episodes,
                             const CursorOptions& cursor) {
  int64_t frames = 0, correct = 0;
  for (const ScoredEpisode& e : episodes) {
    if (!e.expert || e.scores.empty()) continue;
    const auto& values = SignalValues(e, cursor.failure_signal);
    if (cursor.needs_signal_values() && values.size() != e.scores.size()) continue;
    const RelabelResult r = RelabelScores(e.scores, cursor, values);
    for (size_t t = 0; t < e.labels.size() && t < r.labels.size(); ++t) {
      if (e.labels[t] < 0 || (e.failed_from >= 0 && static_cast<int>(t) >= e.failed_from)) continue;
      ++frames;
      if (r.labels[t] == e.labels[t]) ++correct;
    }
  }
  return frames == 0 ? kNaN : static_cast<double>(correct) / static_cast<double>(frames);
}

// Per-frame detection counts over `episodes`; adds to *expert_alarms (when
// given) the number of expert episodes the rule failed.
DetectionCounts DetectFailures(const std::vector<ScoredEpisode>& episodes,
                               const CursorOptions& cursor, int* expert_alarms = nullptr) {
  DetectionCounts counts;
  for (const ScoredEpisode& e : episodes) {
    if (e.scores.empty()) continue;
    const auto& values = SignalValues(e, cursor.failure_signal);
    if (cursor.needs_signal_values() && values.size() != e.scores.size()) continue;
    const RelabelResult r = RelabelScores(e.scores, cursor, values);
    counts.Add(r.failed_from, e.failed_from, static_cast<int>(e.scores.size()));
    if (expert_alarms != nullptr && e.expert && r.failed_from >= 0) ++*expert_alarms;
  }
  return counts;
}

bool HasFailures(const std::vector<ScoredEpisode>& episodes) {
  return std::any_of(episodes.begin(), episodes.end(),
                     [](const ScoredEpisode& e) { return e.failed_from >= 0; });
}

}  // namespace

const std::vector<std::vector<double>>& SignalValues(const ScoredEpisode& episode,
                                                     FailureSignal signal) {
  switch (signal) {
    case FailureSignal::kReward:
      return episode.subtask_rewards;
    case FailureSignal::kHead:
      return episode.head_signal;
    case FailureSignal::kSimilarity:
      break;
  }
  return episode.scores;
}

std::vector<double> ScoreThresholds(const std::vector<ScoredEpisode>& episodes, int num_subtasks,
                                    double percentile, FailureSignal signal) {
  std::vector<std::vector<double>> per_subtask(static_cast<size_t>(num_subtasks));
  for (const ScoredEpisode& e : episodes) {
    if (!e.expert) continue;
    const std::vector<std::vector<double>>& values = SignalValues(e, signal);
    for (size_t t = 0; t < values.size() && t < e.labels.size(); ++t) {
      const int label = e.labels[t];
      if (label < 0 || label >= num_subtasks) continue;
      if (e.failed_from >= 0 && static_cast<int>(t) >= e.failed_from) continue;
      if (values[t].size() != static_cast<size_t>(num_subtasks)) continue;
      per_subtask[static_cast<size_t>(label)].push_back(values[t][static_cast<size_t>(label)]);
    }
  }
  std::vector<double> out(static_cast<size_t>(num_subtasks), 0.0);
  for (size_t k = 0; k < per_subtask.size(); ++k) {
    if (!per_subtask[k].empty()) out[k] = Percentile(per_subtask[k], percentile);
  }
  return out;
}

CursorCalibration CalibrateCursor(const std::vector<ScoredEpisode>& fit,
                                  const std::vector<ScoredEpisode>& select, int num_subtasks,
                                  const CursorCalibrationOptions& options) {
  const std::vector<ScoredEpisode>& judge = select.empty() ? fit : select;
  const int m = num_subtasks;
  CursorCalibration out;
  out.advance_percentile = options.advance_percentile;
  out.failure_percentile = options.failure_percentile;
  out.failure_patience = std::max(1, options.failure_patience);
  if (!options.failure_signals.empty()) out.failure_signal = options.failure_signals.front();
  if (!options.failure_onsets.empty()) out.failure_onset = options.failure_onsets.front();

  if (options.choose) {
    // 1. The advance percentile: the cursor that follows the experts best.
    // Ties go to the higher percentile (fewer premature advances).
    double best = -1.0;
    for (double a : options.advance_grid) {
      CursorOptions cursor;
      cursor.advance_thresholds = ScoreThresholds(fit, m, a);
      const double p = ExpertCursorPrecision(judge, cursor);
      if (std::isnan(p)) continue;
      if (p >= best) {
        best = p;
        out.advance_percentile = a;
      }
    }
    // 2. The failure rule. First as few expert episodes (select and fit)
    // with a false alarm as possible: a relabeller that fails expert-like
    // episodes teaches the model that success is failure, and a handful of
    // validation rollouts would otherwise pick a rule that fires on
    // experts. Then the best per-frame F1 of "in failure" over the select
    // episodes. Needs failures to detect.
    if (HasFailures(judge)) {
      const std::vector<double> advance = ScoreThresholds(fit, m, out.advance_percentile);
      int best_alarms = std::numeric_limits<int>::max();
      double best_f1 = -1.0, best_fit_f1 = -1.0;
      for (FailureSignal signal : options.failure_signals) {
        for (double f : options.failure_grid) {
          const std::vector<double> failure = ScoreThresholds(fit, m, f, signal);
          for (int patience : options.patience_grid) {
            for (FailureOnset onset : options.failure_onsets) {
              CursorOptions cursor;
              cursor.advance_thresholds = advance;
              cursor.failure_thresholds = failure;
              cursor.failure_patience = patience;
              cursor.failure_signal = signal;
              cursor.failure_onset = onset;
              int alarms = 0;
              const double f1 = DetectFailures(judge, cursor, &alarms).f1();
              // Alarms on the fit experts too, unless they are the judge set;
              // the fit rollouts' F1 breaks ties of the judge's (a selection
              // split of a few episodes often holds one failure, which no
              // rule may catch without an alarm).
              double fit_f1 = f1;
              if (&judge != &fit) fit_f1 = DetectFailures(fit, cursor, &alarms).f1();
              if (alarms < best_alarms || (alarms == best_alarms && f1 > best_f1) ||
                  (alarms == best_alarms && f1 == best_f1 && fit_f1 > best_fit_f1)) {
                best_alarms = alarms;
                best_f1 = f1;
                best_fit_f1 = fit_f1;
                out.failure_percentile = f;
                out.failure_patience = patience;
                out.failure_signal = signal;
                out.failure_onset = onset;
              }
            }
          }
        }
      }
    }
  }
  out.cursor.advance_thresholds = ScoreThresholds(fit, m, out.advance_percentile);
  out.cursor.failure_thresholds = ScoreThresholds(fit, m, out.failure_percentile, out.failure_signal);
  out.cursor.failure_patience = out.failure_patience;
  out.cursor.failure_signal = out.failure_signal;
  out.cursor.failure_onset = out.failure_onset;
  out.expert_precision = ExpertCursorPrecision(judge, out.cursor);
  out.failure_f1 = HasFailures(judge) ? DetectFailures(judge, out.cursor).f1() : kNaN;
  return out;
}

void DetectionCounts::Add(int detected_from, int failed_from, int num_steps) {
  for (int t = 0; t < num_steps; ++t) {
    const bool detected = detected_from >= 0 && t >= detected_from;
    const bool truth = failed_from >= 0 && t >= failed_from;
    if (detected && truth) ++true_positive;
    if (detected && !truth) ++false_positive;
    if (!detected && truth) ++false_negative;
    if (!detected && !truth) ++true_negative;
  }
}

double DetectionCounts::precision() const {
  const int64_t d = true_positive + false_positive;
  return d == 0 ? kNaN : static_cast<double>(true_positive) / static_cast<double>(d);
}

double DetectionCounts::recall() const {
  const int64_t d = true_positive + false_negative;
  return d == 0 ? kNaN : static_cast<double>(true_positive) / static_cast<double>(d);
}

double DetectionCounts::f1() const {
  const double p = precision(), r = recall();
  if (std::isnan(p) || std::isnan(r) || p + r <= 0.0) return 0.0;
  return 2.0 * p * r / (p + r);
}

RewardNormalization FitRewardNormalization(const std::vector<ScoredEpisode>& experts) {
  RewardNormalization out;
  double first_sum = 0.0, max_reward = -std::numeric_limits<double>::infinity();
  double sum = 0.0, sum_sq = 0.0;
  int64_t firsts = 0, n = 0;
  for (const ScoredEpisode& e : experts) {
    if (!e.expert || e.rewards.empty()) continue;
    first_sum += e.rewards.front();
    ++firsts;
    for (double r : e.rewards) {
      max_reward = std::max(max_reward, r);
      sum += r;
      sum_sq += r * r;
      ++n;
    }
  }
  if (n == 0) return out;
  out.offset = first_sum / static_cast<double>(firsts);
  const double span = max_reward - out.offset;
  const double tolerance = 1e-6 * std::max(1.0, std::abs(max_reward));
  if (span > tolerance) {
    out.scale = span;
  } else {
    const double mean = sum / static_cast<double>(n);
    const double sd = std::sqrt(std::max(0.0, sum_sq / static_cast<double>(n) - mean * mean));
    out.scale = sd > tolerance ? sd : 1.0;
  }
  return out;
}

}  // namespace reds
