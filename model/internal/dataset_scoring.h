// Internal: how evaluation and relabelling read a dataset episode for a
// model: the model's cameras among the episode's, and the subtasks of its
// task. Defined in evaluation.cc, beside ScoreDatasetEpisode. No LibTorch.
#ifndef REDS_MODEL_INTERNAL_DATASET_SCORING_H_
#define REDS_MODEL_INTERNAL_DATASET_SCORING_H_

#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "model/reward_model.h"

namespace reds {

// The model's cameras as indices into the episode's cameras (model camera c
// -> info.cameras index). INVALID_ARGUMENT naming the episode and the camera
// when the episode lacks one.
absl::StatusOr<std::vector<int>> CameraIndices(const RewardModel& model, const EpisodeInfo& info);

// The model's subtasks for the episode's task: the training task's (with its
// thresholds) when the instructions match it exactly, else embeddings of the
// episode's instructions (RewardModel::MakeSubtasks).
absl::StatusOr<std::shared_ptr<const Subtasks>> SubtasksFor(const RewardModel& model,
                                                            const EpisodeInfo& info);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_DATASET_SCORING_H_
