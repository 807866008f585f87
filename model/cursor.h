// The monotonic subtask cursor (REDS_SPEC.md, "Inference"): which subtask an
// episode is in, step by step, and when it failed. Monotonic sessions,
// calibration (calibration.h), evaluation's failure detection
// (evaluation.h) and relabelling (relabel.h) all run it. Works on per-step
// subtask scores only, so it is independent of the network. Thread safety: a
// SubtaskCursor is a value type, not synchronised; the free functions are pure.
#ifndef REDS_MODEL_CURSOR_H_
#define REDS_MODEL_CURSOR_H_

#include <string>
#include <vector>

namespace reds {

// What a cursor watches to detect a failure.
enum class FailureSignal {
  // The current subtask's score s_k (the paper's rule): failure is the window
  // drifting away from the subtask's embedding.
  kSimilarity,
  // The current subtask's raw reward f(v, z_k): failure is the reward model
  // itself saying the window is worth less than any expert frame of the
  // subtask. Independent of how the contrastive loss shapes similarities.
  kReward,
  // The failure head's logit g(v, z_k) for the current subtask, negated (so
  // that low means failed, as for the others): a classifier trained on the
  // labelled failure phases (ArchitectureOptions::failure_head).
  kHead,
};

// "similarity" / "reward" / "head"; ParseFailureSignal is false for another
// name.
const char* FailureSignalName(FailureSignal signal);
bool ParseFailureSignal(const std::string& name, FailureSignal* signal);

// Where a detected failure is dated (the first step of the failure phase a
// relabelled rollout gets). Which rule fires, and when, does not depend on it.
enum class FailureOnset {
  // The first step of the run of low values that failed the cursor (the
  // paper's rule: the step the signal dropped below its threshold).
  kRunStart,
  // The step after the signal's highest value since the cursor entered the
  // subtask (the last step of a plateau at that value; never later than the
  // run start): a failure is where progress stopped, and the signal usually
  // slides for a while before it crosses the threshold.
  kPeak,
};

// "run_start" / "peak"; ParseFailureOnset is false for another name.
const char* FailureOnsetName(FailureOnset onset);
bool ParseFailureOnset(const std::string& name, FailureOnset* onset);

struct CursorOptions {
  // T_k: per-subtask advance threshold (size m), or empty for none. The cursor
  // moves to k only when s_k > T_k.
  std::vector<double> advance_thresholds;
  // F_k: per-subtask failure threshold (size m) on `failure_signal`, or empty
  // to never fail. When the signal of the current subtask stays below F_k for
  // `failure_patience` consecutive steps, while the next subtask is not
  // winning (that is a transition, not a failure), the cursor is failed and
  // stays so.
  std::vector<double> failure_thresholds;
  int failure_patience = 1;
  FailureSignal failure_signal = FailureSignal::kSimilarity;
  FailureOnset failure_onset = FailureOnset::kRunStart;
  // True when Update needs the per-subtask values of a signal other than the
  // scores (rewards, negated failure logits).
  bool needs_signal_values() const {
    return failure_signal != FailureSignal::kSimilarity && !failure_thresholds.empty();
  }
};

// The monotonic cursor: starts at subtask 0; at each step, with
// nxt = min(cursor + 1, m - 1), it advances when s_nxt > s_cursor and s_nxt
// clears its threshold. Scores are the per-subtask scores of one step (size m).
class SubtaskCursor {
 public:
  SubtaskCursor(int num_subtasks, CursorOptions options);
  // Feeds one step's scores (size m) and, for a failure signal other than the
  // similarity, its per-subtask values (size m: the raw rewards f(v, z_i) or
  // the negated failure logits; may be empty otherwise); returns the cursor
  // after the step.
  int Update(const std::vector<double>& scores, const std::vector<double>& signal_values = {});
  int subtask() const { return cursor_; }
  const CursorOptions& options() const { return options_; }
  bool failed() const { return failed_; }
  // Index (0-based count of Update calls) of the first failed step, dated by
  // options().failure_onset; -1 while not failed.
  int failed_from() const { return failed_ ? failed_from_ : -1; }
  void Reset();

 private:
  int num_subtasks_;
  CursorOptions options_;
  int cursor_ = 0;
  bool failed_ = false;
  int steps_ = 0;         // Update calls so far
  int below_since_ = -1;  // first step of the current run of low scores
  int failed_from_ = -1;
  // The failure signal's highest value for the current subtask since the
  // cursor entered it, and its step (for FailureOnset::kPeak).
  double peak_value_ = 0.0;
  int peak_step_ = -1;
};

struct RelabelResult {
  std::vector<int> labels;  // (T) cumulative subtask index per step
  int failed_from = -1;     // first failed step, -1 if none
};

// Runs a fresh cursor over scores[t] (T x m) (and signal_values[t], T x m,
// for a failure signal other than the similarity) and stores the cursor of
// every step: the cumulative subtask index, never 0/1 "advanced" flags (the
// labels relabelling writes), and the failure it dated.
RelabelResult RelabelScores(const std::vector<std::vector<double>>& scores,
                            const CursorOptions& options,
                            const std::vector<std::vector<double>>& signal_values = {});

}  // namespace reds

#endif  // REDS_MODEL_CURSOR_H_
