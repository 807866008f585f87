// The subtask cursor (see cursor.h).
#include "model/cursor.h"

#include <algorithm>
#include <utility>
#include <vector>

#include <glog/logging.h>

namespace reds {

SubtaskCursor::SubtaskCursor(int num_subtasks, CursorOptions options)
    : num_subtasks_(num_subtasks), options_(std::move(options)) {
  CHECK_GE(num_subtasks_, 1) << "a cursor needs at least one subtask";
  CHECK(options_.advance_thresholds.empty() ||
        static_cast<int>(options_.advance_thresholds.size()) == num_subtasks_)
      << "advance_thresholds must be empty or have one entry per subtask";
  CHECK(options_.failure_thresholds.empty() ||
        static_cast<int>(options_.failure_thresholds.size()) == num_subtasks_)
      << "failure_thresholds must be empty or have one entry per subtask";
}

const char* FailureSignalName(FailureSignal signal) {
  switch (signal) {
    case FailureSignal::kReward:
      return "reward";
    case FailureSignal::kHead:
      return "head";
    case FailureSignal::kSimilarity:
      break;
  }
  return "similarity";
}

bool ParseFailureSignal(const std::string& name, FailureSignal* signal) {
  if (name == "similarity") {
    *signal = FailureSignal::kSimilarity;
  } else if (name == "reward") {
    *signal = FailureSignal::kReward;
  } else if (name == "head") {
    *signal = FailureSignal::kHead;
  } else {
    return false;
  }
  return true;
}

const char* FailureOnsetName(FailureOnset onset) {
  return onset == FailureOnset::kPeak ? "peak" : "run_start";
}

bool ParseFailureOnset(const std::string& name, FailureOnset* onset) {
  if (name == "run_start") {
    *onset = FailureOnset::kRunStart;
  } else if (name == "peak") {
    *onset = FailureOnset::kPeak;
  } else {
    return false;
  }
  return true;
}

int SubtaskCursor::Update(const std::vector<double>& scores,
                          const std::vector<double>& signal_values) {
  CHECK_EQ(static_cast<int>(scores.size()), num_subtasks_)
      << "one score per subtask expected";
  if (options_.needs_signal_values()) {
    CHECK_EQ(static_cast<int>(signal_values.size()), num_subtasks_)
        << "the " << FailureSignalName(options_.failure_signal)
        << " failure signal needs one value per subtask";
  }
  // A failed cursor is frozen for the rest of the episode.
  const int step = steps_++;
  if (failed_) return cursor_;

  // Advance at most one subtask per step: only the next one is considered,
  // however high a later subtask scores.
  const int nxt = std::min(cursor_ + 1, num_subtasks_ - 1);
  if (nxt != cursor_ && scores[nxt] > scores[cursor_] &&
      (options_.advance_thresholds.empty() ||
       scores[nxt] > options_.advance_thresholds[nxt])) {
    cursor_ = nxt;
    // A run of low scores belongs to the subtask it was seen in: the new
    // subtask starts with a clean slate, so a failure can never be dated
    // before the advance that preceded it.
    below_since_ = -1;
    peak_step_ = -1;
  }

  // Failure is judged on the subtask the cursor holds after this step's
  // advance: a step that moves on to the next subtask is progress, not failure.
  const int next = std::min(cursor_ + 1, num_subtasks_ - 1);
  const bool next_winning = next != cursor_ && scores[next] > scores[cursor_];
  const std::vector<double>& signal = options_.needs_signal_values() ? signal_values : scores;
  const double value = signal[cursor_];
  if (peak_step_ < 0 || value >= peak_value_) {
    peak_value_ = value;
    peak_step_ = step;
  }
  if (!options_.failure_thresholds.empty() &&
      value < options_.failure_thresholds[cursor_] && !next_winning) {
    if (below_since_ < 0) below_since_ = step;
    if (step - below_since_ + 1 >= std::max(1, options_.failure_patience)) {
      failed_ = true;
      failed_from_ = below_since_;
      // The peak lies in the current subtask (it restarts at each advance),
      // so the failure is never dated before the advance that preceded it.
      if (options_.failure_onset == FailureOnset::kPeak) {
        failed_from_ = std::min(below_since_, peak_step_ + 1);
      }
    }
  } else {
    below_since_ = -1;
  }
  return cursor_;
}

void SubtaskCursor::Reset() {
  cursor_ = 0;
  failed_ = false;
  steps_ = 0;
  below_since_ = -1;
  failed_from_ = -1;
  peak_step_ = -1;
}

RelabelResult RelabelScores(const std::vector<std::vector<double>>& scores,
                            const CursorOptions& options,
                            const std::vector<std::vector<double>>& signal_values) {
  RelabelResult result;
  if (scores.empty()) return result;
  static const std::vector<double> kNoValues;
  SubtaskCursor cursor(static_cast<int>(scores.front().size()), options);
  result.labels.reserve(scores.size());
  for (size_t t = 0; t < scores.size(); ++t) {
    // Store the cursor itself (cumulative subtask index), not whether it moved.
    const std::vector<double>& values = t < signal_values.size() ? signal_values[t] : kNoValues;
    result.labels.push_back(cursor.Update(scores[t], values));
    if (cursor.failed() && result.failed_from < 0) result.failed_from = cursor.failed_from();
  }
  return result;
}

}  // namespace reds
