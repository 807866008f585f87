// Evaluating and relabelling with a trained model on a dataset: EPIC distance
// to the ground-truth segmentation reward and subtask-identification
// precision, split by episode source; automatic relabelling of rollouts.
// Thread-safe (the model is immutable; no shared state).
#ifndef REDS_MODEL_EVALUATION_H_
#define REDS_MODEL_EVALUATION_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "model/reward_model.h"

namespace reds {

struct EvalRow {
  std::string split;      // "expert", "non-expert" or "all"
  int episodes = 0;
  int frames = 0;         // labelled frames compared
  double epic = 0.0;      // EPIC distance to the ground truth (lower is better)
  double precision = 0.0; // subtask identification precision
};

// Scores every episode (windows ending at each step) with the per-window
// argmax rule (or a monotonic cursor) and compares with the labels. Episodes
// without labels are skipped.
absl::StatusOr<std::vector<EvalRow>> Evaluate(const RewardModel& model, const Dataset& data,
                                              bool monotonic = false);
// The same over a list of episodes (e.g. a validation split).
absl::StatusOr<std::vector<EvalRow>> EvaluateEpisodes(const RewardModel& model,
                                                      const std::vector<const Episode*>& episodes,
                                                      bool monotonic = false);
std::string FormatEvalTable(const std::vector<EvalRow>& rows);

// Scores of one episode of a dataset (windows ending at every step), with
// per-window argmax or the monotonic cursor.
absl::StatusOr<std::vector<StepScore>> ScoreDatasetEpisode(const RewardModel& model,
                                                           const Episode& episode,
                                                           bool monotonic = false);

// Relabels every episode of `data` with the cursor algorithm and writes a new
// dataset at `out_dir` (source kRelabelled, labels = cumulative subtask index,
// failure phase from the failure thresholds). Expert episodes are copied
// unchanged.
absl::Status RelabelDataset(const RewardModel& model, const Dataset& data,
                            const std::string& out_dir);

}  // namespace reds

#endif  // REDS_MODEL_EVALUATION_H_
