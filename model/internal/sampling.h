// Internal: how the trainer turns a dataset into training samples, as pure
// functions so they can be tested without a network: contrastive classes by
// distinct instruction, progressive partners, the validation split, and the
// ground-truth reward of a training window. Thread-safe.
#ifndef REDS_MODEL_INTERNAL_SAMPLING_H_
#define REDS_MODEL_INTERNAL_SAMPLING_H_

#include <cstddef>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "model/dataset.h"

namespace reds {

// The subtask embedding depends on the instruction text alone, so the
// contrastive classes (and the rows of the embedding table) are the distinct
// instructions over all tasks: two tasks that share an instruction (door_open
// and door_close both start with "a robot arm grabbing the door handle.")
// share its class.
struct SubtaskClasses {
  std::vector<std::string> instructions;  // distinct, in order of first use
  std::vector<std::vector<int>> classes;  // [task][subtask] -> index into instructions
};
SubtaskClasses BuildSubtaskClasses(const std::vector<std::vector<std::string>>& task_instructions);

// The partner of a progressive pair for an anchor at `step` of an episode:
// `offset` (>= 1) steps later, clamped to the last step. -1 when the partner
// is unlabelled or in a failure phase (the progressive signal holds between
// expert states only).
int ProgressivePartnerStep(const EpisodeInfo& info, int step, int offset);

// Indices of the validation episodes: a seeded shuffle, stratified by
// source, so that `fraction` of the expert and of the other episodes are held
// out (at least one of a group of two or more when fraction > 0, and never a
// whole group, so every group keeps a training episode).
std::vector<int> ValidationSplit(const std::vector<EpisodeSource>& sources, double fraction,
                                 uint64_t seed);

// Draws anchor windows (TrainOptions::anchor_sampling): by frame, every
// window alike; or by group, a group first (uniformly over the groups that
// have windows) and then one of its windows, so that a group's share of the
// draws does not depend on how many windows it has.
class AnchorSampler {
 public:
  // group_of[w] is window w's group (any integers). by_group false: by frame.
  AnchorSampler(const std::vector<int64_t>& group_of, bool by_group);
  // The index of a window; `group_of` must not have been empty.
  size_t Draw(std::mt19937_64& rng) const;
  size_t num_groups() const { return groups_.size(); }

 private:
  bool by_group_;
  size_t num_windows_;
  std::vector<std::vector<size_t>> groups_;  // window indices, by group
};

// Ground-truth reward of a training window ending at `step`: label + 1, and
// in a failure phase -1 ("minus_one", the reference's convention) or still
// label + 1 ("honest": the state's own progress; the failure shows in the
// contrastive failure class only).
float TrainingTargetReward(const EpisodeInfo& info, int step, bool failure_minus_one);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_SAMPLING_H_
