// Internal: between the trainer, the artefact folder and the inference
// object. Includes torch; only model/*.cc and tests include it.
#ifndef REDS_MODEL_INTERNAL_MODEL_IO_H_
#define REDS_MODEL_INTERNAL_MODEL_IO_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "model/internal/networks.h"
#include "model/reward_model.h"

namespace reds {

// Writes weights (and copies of the architecture's TorchScript encoder, text
// tower and vocabulary, read from the paths the manifest names: resolve a
// loaded model's with WithFilesIn) plus the manifest into a staging folder and
// renames it to `dir` atomically. The manifest then names the copies
// ("encoder.pt", "text_encoder.pt", "text_vocab.bpe").
absl::Status SaveModel(RedsNet& net, ModelManifest manifest, const std::string& dir);

// Reads and verifies an artefact, rebuilds the network and loads its weights.
absl::StatusOr<RedsNet> LoadNet(const std::string& dir, ModelManifest* manifest);

// Wraps a network (switched to eval mode) as an immutable RewardModel. The
// network must not be modified afterwards. INTERNAL if the network fails on
// the manifest's tasks.
// `options` choose the packed small-batch forward (reward_model.h).
absl::StatusOr<std::shared_ptr<const RewardModel>> MakeRewardModel(
    RedsNet net, ModelManifest manifest, const LoadOptions& options = {});

// The RewardModel's network (for the trainer's validation and tests).
RedsNet NetworkOf(const RewardModel& model);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_MODEL_IO_H_
