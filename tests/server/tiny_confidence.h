// A tiny model's confidence signal (model/confidence.h) fitted on random
// unit vectors: enough for tests that check what the server and its clients
// do with a model that has one, not what the signal measures. Include it
// before any gRPC or HTTP header (one of them defines a macro that breaks
// Eigen's product kernels).
#ifndef REDS_TESTS_SERVER_TINY_CONFIDENCE_H_
#define REDS_TESTS_SERVER_TINY_CONFIDENCE_H_

#include <memory>
#include <random>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "model/confidence.h"
#include "model/reward_model.h"

namespace reds::testing_util {

// `manifest` (tests/server/server_test_util.h TinyManifest: one task) with
// references of random D-dimensional windows, a third held out to calibrate.
inline absl::StatusOr<ModelManifest> WithRandomConfidence(ModelManifest manifest, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> normal;
  ConfidenceFitTask task;
  task.task = manifest.tasks.at(0).name;
  task.num_subtasks = static_cast<int>(manifest.tasks.at(0).instructions.size());
  for (int i = 0; i < 20 * task.num_subtasks; ++i) {
    std::vector<float> v(static_cast<size_t>(manifest.architecture.embed_dim));
    for (float& x : v) x = normal(rng);
    const int label = i % task.num_subtasks;
    (i % 3 == 0 ? task.held_out : task.fit).push_back(std::move(v));
    (i % 3 == 0 ? task.held_out_subtasks : task.fit_labels).push_back(label);
  }
  absl::StatusOr<ConfidenceModel> confidence = FitConfidence({task}, ConfidenceOptions());
  if (!confidence.ok()) return confidence.status();
  manifest.confidence = std::make_shared<const ConfidenceModel>(*std::move(confidence));
  return manifest;
}

}  // namespace reds::testing_util

#endif  // REDS_TESTS_SERVER_TINY_CONFIDENCE_H_
