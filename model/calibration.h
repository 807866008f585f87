// Calibration of a trained model's subtask cursor and reward normalisation:
// the per-subtask advance and failure thresholds, the failure patience, the
// affine map that normalises rewards, the percentile tables and the
// confidence references a manifest stores. Two layers:
//   - the rules, pure functions of per-step scores (ScoredEpisode),
//     independent of the network (reds_core: calibration.cc);
//   - CalibrateModel, which scores a model's training data and stores what
//     the rules chose in its manifest (the trainer calls it after training),
//     and Recalibrate (`reds calibrate`), which does it again for a saved
//     model (reds_model: model_calibration.cc).
// No LibTorch in this header; thread-safe (no shared state).
//
// The rule (docs/TRAINING.md, "After training"): thresholds are percentiles
// of s_k over the expert frames labelled k of the *fit* episodes (the
// training split); which percentiles and which patience is chosen on the
// *select* episodes (the validation split, held out from training): the
// advance percentile that makes the monotonic cursor follow the expert
// labels best, then the failure percentile and patience that raise a false
// alarm on the fewest expert episodes (select and fit) and, among those,
// detect the labelled failures best (per-frame F1 of "in failure" on the
// select episodes, ties broken by the F1 on the fit episodes' labelled
// rollouts; thresholds come from the fit experts only). The failure signal
// (similarity, reward, head) and how a failure is dated (FailureOnset) are
// chosen with them when more than one is offered; ties keep the earlier one
// of each list.
#ifndef REDS_MODEL_CALIBRATION_H_
#define REDS_MODEL_CALIBRATION_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/cursor.h"
#include "model/dataset.h"
#include "model/manifest.h"
#include "model/options.h"
#include "model/reward_model.h"
#include "nlohmann/json.hpp"

namespace reds {

// One episode as the model scored it, with its ground truth.
struct ScoredEpisode {
  std::vector<std::vector<double>> scores;  // (T, m) per-step subtask scores s_i
  std::vector<double> rewards;              // (T) raw reward of the inferred subtask
  // (T, m) raw reward f(v, z_i) of every subtask, and (T, m) the failure
  // head's signal (minus its logit, FailureSignalValues); either may be empty
  // (then that failure signal cannot be calibrated on the episode).
  std::vector<std::vector<double>> subtask_rewards;
  std::vector<std::vector<double>> head_signal;
  std::vector<int> labels;                  // (T) subtask labels, -1 = unlabelled
  int failed_from = -1;                     // first failed step, -1 = none
  bool expert = false;
};

// Percentiles the calibration may choose from, and how thresholds are set.
struct CursorCalibrationOptions {
  // true: choose percentiles and patience on the select episodes (the
  // trainer's "validation" calibration); false: use advance_percentile /
  // failure_percentile / failure_patience as given ("fixed"; the paper's rule
  // is 75 / 75 / 1).
  bool choose = true;
  double advance_percentile = 75.0;
  double failure_percentile = 5.0;
  int failure_patience = 4;
  std::vector<double> advance_grid = {2, 5, 10, 25, 50, 75};
  std::vector<double> failure_grid = {1, 2, 5, 10, 25, 50, 75};
  std::vector<int> patience_grid = {1, 2, 4, 8, 16};
  // The failure signals to choose from (with choose; the first otherwise).
  std::vector<FailureSignal> failure_signals = {FailureSignal::kSimilarity};
  // How failures are dated, to choose from (with choose; the first otherwise).
  std::vector<FailureOnset> failure_onsets = {FailureOnset::kRunStart};
};

struct CursorCalibration {
  double advance_percentile = 75.0;
  double failure_percentile = 5.0;
  int failure_patience = 4;
  FailureSignal failure_signal = FailureSignal::kSimilarity;
  FailureOnset failure_onset = FailureOnset::kRunStart;
  CursorOptions cursor;               // the thresholds at those percentiles
  // Measured on the select episodes with the chosen rule (NaN when they
  // hold no expert frame / no failure to detect).
  double expert_precision = 0.0;      // monotonic cursor (full rule) vs expert labels
  double failure_f1 = 0.0;            // per-frame "in failure"
};

// The (T, m) values failure signal `signal` reads on `episode`: the scores,
// the subtask rewards or the head signal.
const std::vector<std::vector<double>>& SignalValues(const ScoredEpisode& episode,
                                                     FailureSignal signal);

// Thresholds of subtask k at percentile q of s_k (or of the signal's value
// for subtask k: f(v, z_k), minus the failure logit) over the expert frames
// labelled k (not in a failure phase) of `episodes`; 0 where no frame has
// that label. `num_subtasks` = m.
std::vector<double> ScoreThresholds(const std::vector<ScoredEpisode>& episodes, int num_subtasks,
                                    double percentile,
                                    FailureSignal signal = FailureSignal::kSimilarity);

// The calibration described above. With no select episodes, `fit` serves
// for both.
CursorCalibration CalibrateCursor(const std::vector<ScoredEpisode>& fit,
                                  const std::vector<ScoredEpisode>& select, int num_subtasks,
                                  const CursorCalibrationOptions& options);

// Per-frame detection counts of "in failure" (truth: step >= failed_from).
struct DetectionCounts {
  int64_t true_positive = 0, false_positive = 0, false_negative = 0, true_negative = 0;
  void Add(int detected_from, int failed_from, int num_steps);
  double precision() const;  // NaN when nothing was detected
  double recall() const;     // NaN when nothing was to detect
  double f1() const;         // 0 when precision or recall is 0 or NaN
};

// Reward normalisation: normalised = (reward - offset) / scale, chosen so
// that expert episodes of the fit set start near 0 and reach 1: offset = the
// mean raw reward of their first steps, scale = (largest raw reward on them)
// - offset. EPIC ignores offsets and positive scales, so a raw reward may sit
// anywhere, negative included; this map is always defined: when that
// difference is not clearly positive (< 1e-6 relative), scale falls back to
// the standard deviation of the expert rewards, and to 1 for a constant one.
struct RewardNormalization {
  double offset = 0.0;
  double scale = 1.0;
};
RewardNormalization FitRewardNormalization(const std::vector<ScoredEpisode>& experts);

// --- Calibrating a trained model (reds_model) ---

// The episodes a model is calibrated on: `fit`, its training split (the
// thresholds, percentile tables, normalisation and confidence references
// come from its experts; its labelled rollouts break ties of the failure
// rule), and `select`, its validation split (the rule is chosen there; the
// confidence's held-out windows).
struct CalibrationSplit {
  std::vector<const Episode*> fit;
  std::vector<const Episode*> select;
};

// INVALID_ARGUMENT when `inference` asks for the failure head's signal and
// the network has no failure head.
absl::Status CheckFailureSignal(const InferenceOptions& inference, const ArchitectureOptions& arch);

// Calibrates every task of *manifest with manifest->inference's rule on
// `model` (the trained network; only its per-window scores are read, not its
// thresholds): each task's thresholds, chosen percentiles, patience, failure
// signal and onset, percentile tables, normalisation and largest expert
// reward; the model-wide normalisation; the confidence references (`seed`
// samples them; none when no expert window is labelled); and what was used,
// chosen and measured per task in manifest->training["calibration"]. Errors
// of scoring the episodes (ScoreDatasetEpisode).
absl::Status CalibrateModel(const RewardModel& model, const CalibrationSplit& split, uint64_t seed,
                            ModelManifest* manifest);

// Calibrates a trained model anew (CalibrateModel) with `inference`'s rule, on
// the same training/validation split of its training data `data`, and writes
// the result as a new artefact at `out_dir` (weights unchanged). Returns what
// the calibration chose and measured. FAILED_PRECONDITION when `data` is not
// the model's training data (its digest differs); errors of loading as
// RewardModel::Load. Uses every core.
absl::StatusOr<nlohmann::json> Recalibrate(const Dataset& data, const std::string& model_dir,
                                           const InferenceOptions& inference,
                                           const std::string& out_dir);

}  // namespace reds

#endif  // REDS_MODEL_CALIBRATION_H_
