// The bridge between the framework-free VersionRegistry and the REDS model
// library: RewardServable wraps one loaded shared_ptr<const RewardModel>
// (plus a cache of subtask embeddings per instruction list), and
// RewardModelLoader loads a version folder and warms it up (one episode
// and one stream step on blank frames) before the registry serves it.
//
// Thread safety: thread-safe (the model is immutable; the cache is locked).
#ifndef REDS_SERVER_MODEL_SERVABLE_H_
#define REDS_SERVER_MODEL_SERVABLE_H_

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "model/reward_model.h"
#include "server/version_registry.h"

namespace reds {

class RewardServable : public Servable {
 public:
  RewardServable(std::shared_ptr<const RewardModel> model, std::string manifest_json);
  const std::shared_ptr<const RewardModel>& model() const { return model_; }
  std::string DescribeJson() const override { return manifest_json_; }

  // The subtasks a request names: `instructions` if not empty, else `task`,
  // else the model's first training task. NOT_FOUND for an unknown task;
  // INVALID_ARGUMENT for bad instructions or a model without tasks. Runs
  // the text encoder on new instructions (a LibTorch forward), so the
  // server calls it on worker threads only; virtual so that a test can see
  // where.
  virtual absl::StatusOr<std::shared_ptr<const Subtasks>> GetSubtasks(
      const std::string& task, const std::vector<std::string>& instructions) const;

 private:
  const std::shared_ptr<const RewardModel> model_;
  const std::string manifest_json_;
  mutable absl::Mutex mu_;
  mutable std::map<std::vector<std::string>, std::shared_ptr<const Subtasks>> cache_
      ABSL_GUARDED_BY(mu_);
};

// Loads artefact folders with RewardModel::Load(dir, options): `options`
// choose the serving forward (packed or LibTorch) and its weight precision
// for every model this server loads.
class RewardModelLoader : public ServableLoader {
 public:
  explicit RewardModelLoader(LoadOptions options = {}) : options_(std::move(options)) {}
  absl::StatusOr<std::shared_ptr<const Servable>> Load(const std::string& model, int64_t version,
                                                       const std::string& dir) override;

 private:
  const LoadOptions options_;
};

}  // namespace reds

#endif  // REDS_SERVER_MODEL_SERVABLE_H_
