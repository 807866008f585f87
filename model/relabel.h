// Subtask cursors and automatic relabelling of rollouts (REDS_SPEC.md,
// "Iterative fine-tuning with automatic relabelling"). Works on per-step
// subtask scores only, so it is independent of the network. Thread safety: a
// SubtaskCursor is a value type, not synchronised; the free functions are pure.
#ifndef REDS_MODEL_RELABEL_H_
#define REDS_MODEL_RELABEL_H_

#include <vector>

namespace reds {

struct CursorOptions {
  // T_k: per-subtask advance threshold (size m), or empty for none. The cursor
  // moves to k only when s_k > T_k.
  std::vector<double> advance_thresholds;
  // F_k: per-subtask failure threshold (size m), or empty to never fail. When
  // the score of the current subtask drops below F_k the cursor is failed and
  // stays so.
  std::vector<double> failure_thresholds;
};

// The monotonic cursor: starts at subtask 0; at each step, with
// nxt = min(cursor + 1, m - 1), it advances when s_nxt > s_cursor and s_nxt
// clears its threshold. Scores are the per-subtask scores of one step (size m).
class SubtaskCursor {
 public:
  SubtaskCursor(int num_subtasks, CursorOptions options);
  // Feeds one step's scores (size m); returns the cursor after the step.
  int Update(const std::vector<double>& scores);
  int subtask() const { return cursor_; }
  bool failed() const { return failed_; }
  void Reset();

 private:
  int num_subtasks_;
  CursorOptions options_;
  int cursor_ = 0;
  bool failed_ = false;
};

struct RelabelResult {
  std::vector<int> labels;  // (T) cumulative subtask index per step
  int failed_from = -1;     // first failed step, -1 if none
};

// Runs a fresh cursor over scores[t] (T x m) and stores the cursor of every
// step: the cumulative subtask index, never 0/1 "advanced" flags.
RelabelResult RelabelScores(const std::vector<std::vector<double>>& scores,
                            const CursorOptions& options);

}  // namespace reds

#endif  // REDS_MODEL_RELABEL_H_
