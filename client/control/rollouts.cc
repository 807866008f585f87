// Agents' episodes written as dataset rollouts.
#include "client/control/rollouts.h"

#include "absl/strings/str_cat.h"

namespace reds::control {

absl::StatusOr<RolloutLabels> ParseRolloutLabels(const std::string& name) {
  if (name == "none") return RolloutLabels::kNone;
  if (name == "honest") return RolloutLabels::kHonest;
  return absl::InvalidArgumentError(
      absl::StrCat("rollout labels must be none or honest, got '", name, "'"));
}

absl::StatusOr<std::string> AddRollout(DatasetWriter& writer, const EpisodeResult& episode,
                                       const SimTaskInfo& task, RolloutLabels labels) {
  if (episode.frames.empty() || episode.frames[0].size() != episode.steps.size()) {
    return absl::FailedPreconditionError("the episode kept no frames (keep_frames)");
  }
  EpisodeInfo info;
  info.task = task.name;
  info.instructions = task.instructions;
  info.cameras = episode.cameras;
  info.num_steps = static_cast<int>(episode.steps.size());
  info.height = episode.frames[0][0].rows;
  info.width = episode.frames[0][0].cols;
  info.success = episode.success;
  info.source = EpisodeSource::kRollout;
  std::vector<int> honest;
  for (const PlannedStep& s : episode.steps) {
    honest.push_back(s.true_subtask);
    info.dense_reward.push_back(static_cast<float>(s.dense_reward));
  }
  if (labels == RolloutLabels::kHonest) {
    info.labels = honest;
    info.failed_from = SimFailedFrom(honest, episode.success, -1);
  } else {
    info.labels.assign(honest.size(), kUnlabelled);
    info.failed_from = -1;
  }
  return writer.Add(std::move(info), episode.frames);
}

}  // namespace reds::control
