// An agent's episodes as a dataset (docs/DATASET_FORMAT.md), for the REDS
// loop: upload them (DatasetService), relabel them with the model (Relabel
// RPC) and fine-tune on them (Train RPC).
#ifndef REDS_CLIENT_CONTROL_ROLLOUTS_H_
#define REDS_CLIENT_CONTROL_ROLLOUTS_H_

#include <string>

#include "absl/status/statusor.h"
#include "client/control/planner.h"
#include "model/dataset.h"
#include "sim/sim.h"

namespace reds::control {

// kNone: every step unlabelled and no failure phase, as a lab's agent
// rollouts arrive (the paper's protocol: the model relabels them). kHonest:
// the suite's honest subtask per step and its failure phase (SimFailedFrom).
enum class RolloutLabels { kNone, kHonest };
absl::StatusOr<RolloutLabels> ParseRolloutLabels(const std::string& name);  // "none" | "honest"

// Adds `episode` (which kept its frames) as a rollout; returns its id.
// FAILED_PRECONDITION when the episode kept no frames.
absl::StatusOr<std::string> AddRollout(DatasetWriter& writer, const EpisodeResult& episode,
                                       const SimTaskInfo& task, RolloutLabels labels);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_ROLLOUTS_H_
