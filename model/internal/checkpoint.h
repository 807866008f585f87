// Internal: a training run's whole state between two steps, so that a run
// stopped by a kill, a reboot or a server restart continues where it was
// and ends with the weights an uninterrupted run would have produced
// (docs/TRAINING.md "Checkpoints"): the files (SaveCheckpoint,
// LoadCheckpoint) and the trainer's side of them (WriteRunCheckpoint,
// ResumeFromCheckpoint). Includes torch; only model/*.cc and tests include
// it.
//
// A checkpoint is a folder of two files, written into a staging folder and
// renamed into place (file_util.h), so a kill while writing leaves the
// previous checkpoint: checkpoint.json (step, selection state, the sampler's
// random state, the fingerprint) and state.pt (weights, the best weights so
// far, AdamW's moments, LibTorch's CPU generator).
#ifndef REDS_MODEL_INTERNAL_CHECKPOINT_H_
#define REDS_MODEL_INTERNAL_CHECKPOINT_H_

#include <limits>
#include <random>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/internal/networks.h"
#include "model/options.h"
#include "model/trainer.h"
#include "nlohmann/json.hpp"

namespace reds {

struct TrainingCheckpoint {
  // What must match for a run to continue from this checkpoint: the data's
  // digest, the architecture and every training option that changes the
  // arithmetic (CheckpointFingerprint).
  nlohmann::json fingerprint;
  int step = 0;                         // steps done
  std::vector<torch::Tensor> weights;   // parameters then buffers (Snapshot order)
  std::vector<torch::Tensor> best;      // the best weights so far; empty before any validation
  double best_selection = 0.0;          // their selection score (valid when best is not empty)
  int best_step = 0;
  int evals_without_gain = 0;
  double seconds = 0.0;                 // training time spent before this checkpoint
  std::vector<int> resumed_at;          // the steps earlier runs continued from
  std::string sampler_state;            // the trainer's std::mt19937_64, as it streams
  torch::Tensor generator_state;        // LibTorch's default CPU generator (dropout)
};

// The fingerprint of a run: `data_digest`, `architecture` (as built) and
// `training` (ToJson(TrainOptions)) less the fields that change nothing in
// the arithmetic (threads, logging, feature caches, checkpointing itself).
nlohmann::json CheckpointFingerprint(const std::string& data_digest,
                                     const nlohmann::json& architecture,
                                     const nlohmann::json& training);

// Writes `checkpoint` and `optimizer`'s state to `dir` atomically (the
// previous checkpoint stays complete until the rename). Errors name the
// folder; a full disk is RESOURCE_EXHAUSTED.
absl::Status SaveCheckpoint(const TrainingCheckpoint& checkpoint,
                            const torch::optim::Optimizer& optimizer, const std::string& dir);

// LibTorch's default CPU generator (what dropout draws from): its state, and
// setting it back.
torch::Tensor CaptureGeneratorState();
void RestoreGeneratorState(const torch::Tensor& state);

// Whether `dir` holds a checkpoint (its checkpoint.json exists).
bool HasCheckpoint(const std::string& dir);

// A kill between the two renames that replace a checkpoint leaves the
// previous one as `<dir>.old-*` and no `dir`: puts it back (the newest such
// folder, when `dir` is missing). Returns whether it did. Best effort.
bool RecoverReplacedCheckpoint(const std::string& dir);

// Reads the checkpoint in `dir` into `checkpoint` and `optimizer` (which
// must hold the same parameters, in the same order, as the run that wrote
// it). NOT_FOUND when there is none; FAILED_PRECONDITION, naming the first
// difference, when it belongs to another run (fingerprint differs from
// `fingerprint`) — then nothing is changed; DATA_LOSS when its files do not
// read back.
absl::Status LoadCheckpoint(const std::string& dir, const nlohmann::json& fingerprint,
                            TrainingCheckpoint* checkpoint, torch::optim::Optimizer* optimizer);

// All parameters and buffers of `net` (parameters, then buffers), copied:
// the best weights so far, a checkpoint's weights. RestoreWeights copies a
// snapshot back into a network of the same shape.
std::vector<torch::Tensor> SnapshotWeights(RedsNet& net);
void RestoreWeights(RedsNet& net, const std::vector<torch::Tensor>& snapshot);

// What a run carries from step to step besides the weights and the
// optimizer, and what a checkpoint keeps of it.
struct TrainingRunState {
  TrainResult result;
  std::vector<torch::Tensor> best;  // the best weights so far (validation)
  double best_selection = std::numeric_limits<double>::infinity();
  int evals_without_gain = 0;
  TrainingCheckpoint resumed;  // step 0 and no seconds unless resumed
};

// With a checkpoint in train.checkpoint_dir (none without a folder): refused
// with FAILED_PRECONDITION without train.resume (it would be overwritten),
// else the run continues from it: its weights into `net`, its sampler state
// into `rng`, the optimizer's state into `optimizer`, the selection state into
// *run. Errors of LoadCheckpoint; DATA_LOSS when it does not fit the network
// or the run's steps.
absl::Status ResumeFromCheckpoint(const TrainOptions& train, const nlohmann::json& fingerprint,
                                  RedsNet& net, std::mt19937_64* rng,
                                  torch::optim::Optimizer* optimizer, TrainingRunState* run);

// Writes the run's whole state after `steps_done` steps to
// train.checkpoint_dir (atomically); `seconds` is this process's share of
// the run's time. Errors of SaveCheckpoint.
absl::Status WriteRunCheckpoint(const TrainOptions& train, const nlohmann::json& fingerprint,
                                int steps_done, double seconds, const TrainingRunState& run,
                                RedsNet& net, const std::mt19937_64& rng,
                                const torch::optim::Optimizer& optimizer);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_CHECKPOINT_H_
