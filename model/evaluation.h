// Evaluating a trained model on a dataset: EPIC distance to the ground-truth
// segmentation reward, subtask-identification precision, failure detection
// and the confidence signal, split by episode source (relabelling rollouts
// is relabel.h). Thread-safe (the model is immutable; no shared state).
#ifndef REDS_MODEL_EVALUATION_H_
#define REDS_MODEL_EVALUATION_H_

#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/calibration.h"
#include "model/dataset.h"
#include "model/reward_model.h"

namespace reds {

// Per-frame and per-episode counts of a failure detector.
struct FailureDetection {
  DetectionCounts frames;    // "in failure" per labelled frame
  DetectionCounts episodes;  // "the episode failed" per episode
};

struct EvalRow {
  std::string split;      // "expert", "non-expert" or "all"
  int episodes = 0;
  int frames = 0;         // labelled frames compared
  // EPIC distance (lower is better) of the predicted reward against three
  // ground truths, over the labelled frames:
  double epic = 0.0;          // honest labels: label + 1 on every frame
  double epic_failure = 0.0;  // the failure convention: -1 from failed_from on
  double epic_dense = 0.0;    // the suite's hand-engineered dense reward; NaN without one
  int dense_frames = 0;       // frames that have a dense reward
  // Subtask identification precision over labelled frames not in a failure
  // phase.
  double precision = 0.0;
  // Share of labelled frames whose inferred subtask is later than the
  // label: where an agent could collect reward it has not earned.
  double later_share = 0.0;
  // Failure detection by the model's calibrated cursor (what `reds relabel`
  // and monotonic sessions use) and by the paper's rule (75th-percentile
  // thresholds for advancing and failing, patience 1; absent from models
  // without a stored percentile table: then all counts are 0).
  FailureDetection cursor_detection;
  FailureDetection paper_detection;
  // The confidence signal (StepScore::confidence; NaN for a model without
  // it): its mean over labelled frames outside failure phases and over
  // failure-phase frames, and the ROC-AUC with which it tells the expert
  // frames of the evaluation apart from this split's failure-phase frames
  // (NaN without failure frames, e.g. the expert split).
  double mean_confidence = 0.0;
  double failure_confidence = 0.0;
  double confidence_auc = 0.0;
};

// How well the confidence signal separates the expert frames of one set of
// episodes (in distribution) from every frame of another (a visual variant,
// an unseen task): ROC-AUC and the means.
struct ConfidenceSeparation {
  int in_frames = 0, out_frames = 0;
  double in_mean = 0.0, out_mean = 0.0;
  double auc = 0.0;  // NaN when either side has no confidence
};
absl::StatusOr<ConfidenceSeparation> SeparateByConfidence(const RewardModel& model,
                                                          const Dataset& in_distribution,
                                                          const Dataset& out_of_distribution);
// {in_frames, out_frames, in_mean, out_mean, auc} (NaN as null).
nlohmann::json ConfidenceSeparationToJson(const ConfidenceSeparation& separation);

// The paper's cursor rule (REDS_SPEC.md: 75th-percentile thresholds, patience
// 1) for a subtask set, from the model's stored percentile table; nullopt
// when the model has none for these subtasks.
std::optional<CursorOptions> PaperCursorOptions(const Subtasks& subtasks);

// Scores every episode (windows ending at each step) with the per-window
// argmax rule (or a monotonic cursor) and compares with the labels. Episodes
// without labels are skipped.
absl::StatusOr<std::vector<EvalRow>> Evaluate(const RewardModel& model, const Dataset& data,
                                              bool monotonic = false);
// The same over a list of episodes (e.g. a validation split).
absl::StatusOr<std::vector<EvalRow>> EvaluateEpisodes(const RewardModel& model,
                                                      const std::vector<const Episode*>& episodes,
                                                      bool monotonic = false);
// A markdown table: the three EPIC columns, precision, the later-subtask
// share and failure detection (precision / recall / F1 per frame, F1 per
// episode) of both rules.
std::string FormatEvalTable(const std::vector<EvalRow>& rows);
// The rows as JSON (one object per split; NaN as null), for experiment runners.
nlohmann::json EvalRowsToJson(const std::vector<EvalRow>& rows);

// Scores of one episode of a dataset (windows ending at every step), with
// per-window argmax or the monotonic cursor, and every subtask's reward
// (StepScore::subtask_rewards); with `embeddings` also every window's v_t.
absl::StatusOr<std::vector<StepScore>> ScoreDatasetEpisode(const RewardModel& model,
                                                           const Episode& episode,
                                                           bool monotonic = false,
                                                           bool embeddings = false);

}  // namespace reds

#endif  // REDS_MODEL_EVALUATION_H_
