// Automatic relabelling of rollouts with a trained model (REDS_SPEC.md,
// "Iterative fine-tuning with automatic relabelling"): each rollout is scored
// and a fresh subtask cursor (cursor.h) gives every step its label, the
// cumulative subtask index, and dates the rollout's failure; experts are
// copied unchanged. The result is a dataset of source kRelabelled to train
// on with `reds train --init_model`. One episode's scores alone: RelabelScores
// (cursor.h). Thread-safe (the model is immutable; no shared state).
#ifndef REDS_MODEL_RELABEL_H_
#define REDS_MODEL_RELABEL_H_

#include <functional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/cursor.h"
#include "model/dataset.h"
#include "model/reward_model.h"

namespace reds {

// Relabels every episode of `data` with the cursor algorithm and writes a new
// dataset at `out_dir` (source kRelabelled, labels = cumulative subtask index,
// failure phase from the failure thresholds). Expert episodes are copied
// unchanged. `keep`, `failure_rule`: RelabelOptions; INVALID_ARGUMENT for
// values it does not know.
absl::Status RelabelDataset(const RewardModel& model, const Dataset& data,
                            const std::string& out_dir, const std::string& keep = "all",
                            const std::string& failure_rule = "cursor");

// What relabelling did to one episode.
struct RelabelledEpisodeReport {
  std::string id;                 // the episode in the input dataset
  EpisodeSource source = EpisodeSource::kExpert;  // its source there
  bool relabelled = false;        // false for experts (carried over unchanged)
  std::vector<int> labels;        // the labels written (experts: their own)
  int failed_from = -1;
  bool written = true;            // false: left out (keep = "failures", no failure)
};

struct RelabelOptions {
  DatasetWriter* writer = nullptr;  // where the episodes go; null: labels only
  // What of a relabelled rollout is kept: "all" (REDS: every step with the
  // cursor's subtask) or "failures" (only the detected failure phase keeps
  // its labels, the steps before it are written unlabelled, and a rollout
  // with no detected failure is left out): for fine-tuning when the model's
  // subtask labelling of rollouts is less accurate than its failure
  // detection (docs/RESULTS.md). Experts are always copied whole.
  std::string keep = "all";
  // The failure rule that dates a rollout's failure: "cursor" (the model's
  // calibrated online rule, the thresholds and patience a --monotonic session
  // uses) or "Q/P": the failure threshold at the model's stored score
  // percentile Q of each subtask (TaskInfo::score_percentiles) with patience
  // P steps. The online rule is chosen to raise no alarm on experts; rollouts
  // to relabel are mostly failing, and offline a missed failure costs as much
  // as a false one (section "A failure rule for relabelling" of
  // docs/notebook/results-2026-12-16-relabel-loop-and-failure-training.md).
  // Either may end in "+outcome" (e.g. "cursor+outcome"): the rollout's
  // recorded outcome (EpisodeInfo::success, what a success detector or the
  // sparse signal tells a lab) overrides the rule where they disagree. A
  // rollout that succeeded has no failure phase; one that did not, and in
  // which the rule found no failure, failed in the subtask it ended in, from
  // the step the cursor entered it (the earliest date the outcome allows).
  // Beyond the paper, whose relabel uses the model alone: a model can only
  // flag as failed what it already sees as wrong, and an optimiser's exploits
  // are what it sees as right (docs/CONTROL.md). ParseRelabelRule checks the
  // text.
  std::string failure_rule = "cursor";
  // Called after every episode with (done, total); optional.
  std::function<void(int, int)> progress;
  // Polled between episodes: CANCELLED when it returns true; optional.
  std::function<bool()> cancel;
};

// A relabel failure rule as RelabelOptions::failure_rule spells it.
struct RelabelRule {
  bool cursor = true;              // the model's own rule; the two below unused
  double failure_percentile = 0.0;
  int failure_patience = 1;
  bool outcome = false;            // "+outcome": the recorded outcome overrides
};
// INVALID_ARGUMENT unless `text` is "cursor" or "Q/P" with 0 < Q < 100 and
// 1 <= P <= 1000, either optionally followed by "+outcome".
absl::StatusOr<RelabelRule> ParseRelabelRule(const std::string& text);

// The "+outcome" override of one relabelled rollout (RelabelOptions::
// failure_rule): `success` clears the failure phase; otherwise a rollout
// without one fails from the first step of its last label.
void ApplyRolloutOutcome(bool success, RelabelResult& relabelled);

// INVALID_ARGUMENT unless `options.keep` and `options.failure_rule` are valid
// and every rollout of `data` can be relabelled under the rule (its task is
// known to the model, which stores the rule's percentile for it). Cheap: reads
// no frame. RelabelEpisodes checks it first; a server checks it on request.
absl::Status CheckRelabelOptions(const RewardModel& model, const Dataset& data,
                                 const RelabelOptions& options);

// RelabelDataset with a report per episode, progress, cancellation and an
// optional writer (the server writes into an upload's staging folder).
absl::StatusOr<std::vector<RelabelledEpisodeReport>> RelabelEpisodes(
    const RewardModel& model, const Dataset& data, const RelabelOptions& options);

}  // namespace reds

#endif  // REDS_MODEL_RELABEL_H_
