// The trainer's view of a dataset (see internal/training_data.h).
#include "model/internal/training_data.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/internal/sampling.h"
#include "model/status_macros.h"

namespace reds {

std::vector<const Episode*> TrainingData::TrainEpisodes() const {
  std::vector<const Episode*> out;
  for (const TrainingEpisode& e : train) out.push_back(e.episode);
  return out;
}

namespace {

// The episode's entry for `arch`: its frame size checked and the model's
// cameras found among its own.
absl::StatusOr<TrainingEpisode> EpisodeFor(const Episode& episode, const ArchitectureOptions& arch) {
  const EpisodeInfo& info = episode.info();
  if (info.height != arch.frame_size || info.width != arch.frame_size) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "episode %s has %dx%d frames, the model is built for %dx%d", info.id, info.width,
        info.height, arch.frame_size, arch.frame_size));
  }
  TrainingEpisode entry;
  entry.episode = &episode;
  for (const std::string& camera : arch.cameras) {
    auto it = std::find(info.cameras.begin(), info.cameras.end(), camera);
    if (it == info.cameras.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("episode ", info.id, " has no camera '", camera, "'"));
    }
    entry.camera_index.push_back(static_cast<int>(it - info.cameras.begin()));
  }
  return entry;
}

// The index of the episode's task in *tasks, added when new; a task must
// keep its instructions.
absl::StatusOr<int> TaskOf(const EpisodeInfo& info, std::vector<TrainingTask>* tasks) {
  int task = -1;
  for (size_t t = 0; t < tasks->size(); ++t) {
    if ((*tasks)[t].name == info.task) {
      if ((*tasks)[t].instructions != info.instructions) {
        return absl::InvalidArgumentError(absl::StrCat(
            "episode ", info.id, " gives task ", info.task, " other instructions than earlier episodes"));
      }
      task = static_cast<int>(t);
    }
  }
  if (task < 0) {
    task = static_cast<int>(tasks->size());
    tasks->push_back({info.task, info.instructions, {}});
  }
  return task;
}

}  // namespace

absl::StatusOr<TrainingData> IndexTrainingData(const Dataset& data, const ArchitectureOptions& arch,
                                               const TrainOptions& train) {
  if (data.num_episodes() == 0) return absl::InvalidArgumentError("the dataset has no episodes");
  TrainingData out;
  // Validation split: a seeded shuffle, stratified by source.
  std::vector<EpisodeSource> sources;
  for (int i = 0; i < data.num_episodes(); ++i) sources.push_back(data.episode(i).info().source);
  const std::vector<int> val_index = ValidationSplit(sources, train.val_fraction, train.seed);
  for (int index = 0; index < data.num_episodes(); ++index) {
    const Episode& episode = data.episode(index);
    const EpisodeInfo& info = episode.info();
    ASSIGN_OR_RETURN(TrainingEpisode entry, EpisodeFor(episode, arch));
    ASSIGN_OR_RETURN(entry.task, TaskOf(info, &out.tasks));
    if (std::binary_search(val_index.begin(), val_index.end(), index)) {
      out.validation.push_back(&episode);
      continue;
    }
    const int e = static_cast<int>(out.train.size());
    out.train.push_back(entry);
    for (int t = 0; t < info.num_steps; ++t) {
      if (info.labels[static_cast<size_t>(t)] < 0) continue;
      if (info.failed_at(t) && !train.use_failures) continue;
      out.windows.push_back({e, t});
    }
  }
  if (out.windows.empty()) return absl::InvalidArgumentError("the training split has no labelled steps");
  // Contrastive classes and embedding rows: one per distinct instruction.
  std::vector<std::vector<std::string>> task_instructions;
  for (const TrainingTask& task : out.tasks) task_instructions.push_back(task.instructions);
  SubtaskClasses classes = BuildSubtaskClasses(task_instructions);
  out.instructions = std::move(classes.instructions);
  for (size_t t = 0; t < out.tasks.size(); ++t) out.tasks[t].classes = std::move(classes.classes[t]);
  LOG(INFO) << "training on " << out.train.size() << " episodes (" << out.windows.size()
            << " labelled steps, " << out.tasks.size() << " task(s)); validating on "
            << out.validation.size();
  return out;
}

}  // namespace reds
