// Internal: a dataset as the trainer (and recalibration) sees it: the seeded
// training / validation split, the training windows, the tasks and the
// contrastive classes. Built once per run by IndexTrainingData; read-only
// afterwards. No LibTorch; thread-compatible.
#ifndef REDS_MODEL_INTERNAL_TRAINING_DATA_H_
#define REDS_MODEL_INTERNAL_TRAINING_DATA_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "model/options.h"

namespace reds {

// A window of the training data: the K steps ending at `step` of training
// episode `episode` (an index into TrainingData::train).
struct TrainingWindow {
  int episode = 0;
  int step = 0;
};

// What the trainer knows of each training episode.
struct TrainingEpisode {
  const Episode* episode = nullptr;
  std::vector<int> camera_index;  // model camera c -> the episode's camera index
  int task = 0;                   // index into TrainingData::tasks
};

struct TrainingTask {
  std::string name;
  std::vector<std::string> instructions;
  std::vector<int> classes;  // (m) subtask -> distinct-instruction class
};

struct TrainingData {
  std::vector<TrainingEpisode> train;     // the training split, in dataset order
  std::vector<const Episode*> validation;  // the validation split, in dataset order
  // Every labelled step of the training split (failure phases only with
  // TrainOptions::use_failures), episode by episode.
  std::vector<TrainingWindow> windows;
  std::vector<TrainingTask> tasks;        // in order of first appearance
  // The contrastive classes (= subtask embedding rows): the distinct
  // instructions over all tasks (internal/sampling.h).
  std::vector<std::string> instructions;

  // The training split's episodes alone (for calibration).
  std::vector<const Episode*> TrainEpisodes() const;
};

// Splits `data` (ValidationSplit with train.val_fraction and train.seed) and
// indexes it for `arch`. INVALID_ARGUMENT, naming the episode, for a frame
// size or camera the architecture does not have, a task given two sets of
// instructions, an empty dataset or a training split without labelled steps.
absl::StatusOr<TrainingData> IndexTrainingData(const Dataset& data, const ArchitectureOptions& arch,
                                               const TrainOptions& train);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_TRAINING_DATA_H_
