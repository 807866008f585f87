// A frozen encoder's features, computed once per distinct frame: a cache
// keyed by the frame's content (SHA-256 of its pixels and shape), held in
// memory within a byte budget and, optionally, in a folder on disk that
// outlives the process (later runs, fine-tuning rounds and other datasets
// holding the same frames hit it).
//
// The disk folder is namespaced by everything else the features depend on
// (FeatureCacheNamespace: the encoder file's SHA-256, its input size and
// normalisation, the pooling); a changed encoder file gets a fresh namespace,
// so stale features are never read. Files are written aside and renamed into
// place (a crash leaves at most a `.tmp-*` file); a file of the wrong size or
// header counts as a miss and is rewritten. Disk errors never fail the
// caller: the first one is logged and disk writes stop.
//
// Thread-safe. Internal to reds_model (LibTorch).
#ifndef REDS_MODEL_INTERNAL_FEATURE_CACHE_H_
#define REDS_MODEL_INTERNAL_FEATURE_CACHE_H_

#include <torch/torch.h>

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <unordered_map>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "model/options.h"

namespace reds {

struct FeatureCacheOptions {
  int64_t memory_budget_bytes = int64_t{4096} << 20;  // 0: no memory layer
  std::string dir;       // "" = memory only; else the cache root folder
  std::string name_space;  // FeatureCacheNamespace(); required with `dir`
  int64_t width = 0;     // features per frame (the encoder's pooled or flattened width)
};

struct FeatureCacheStats {
  int64_t memory_hits = 0;
  int64_t disk_hits = 0;
  int64_t encoded = 0;        // frames the encoder ran on through the cache
  int64_t disk_writes = 0;
  int64_t memory_frames = 0;  // held in memory now
  int64_t memory_bytes = 0;
  bool memory_full = false;   // a frame did not fit the budget
  bool disk_failed = false;   // a disk write failed; writes stopped
};

// The namespace of an encoder's features: a JSON description of everything
// they depend on but the frame (the encoder file's SHA-256 among it); the
// cache's folder is named by its digest. NOT_FOUND / PERMISSION_DENIED if the
// encoder file cannot be read.
absl::StatusOr<std::string> FeatureCacheNamespace(const std::string& encoder_path, int input_size,
                                                  const std::string& normalisation,
                                                  const std::string& pooling, int64_t width);

class FrameFeatureCache {
 public:
  // INVALID_ARGUMENT if `dir` is set and cannot be created or written (the
  // message names it), or the width is not positive.
  static absl::StatusOr<std::shared_ptr<FrameFeatureCache>> Create(FeatureCacheOptions options);

  // (N, 3, S, S) frames -> (N, width) features: each frame's row from memory
  // or disk, or from `compute` run once on the frames that neither holds
  // (a (n, 3, S, S) batch -> (n, width)), which are then stored.
  torch::Tensor Features(const torch::Tensor& frames,
                         const std::function<torch::Tensor(const torch::Tensor&)>& compute);

  FeatureCacheStats stats() const;
  // The folder this cache's files live in ("" without a disk layer).
  const std::string& folder() const { return folder_; }

 private:
  using Key = std::array<uint8_t, 32>;
  struct KeyHash {
    size_t operator()(const Key& k) const;
  };
  explicit FrameFeatureCache(FeatureCacheOptions options, std::string folder)
      : options_(std::move(options)), folder_(std::move(folder)) {}
  static Key KeyOf(const torch::Tensor& frame);
  std::string PathOf(const Key& key) const;
  bool ReadDisk(const Key& key, torch::Tensor* row) const;
  void WriteDisk(const Key& key, const torch::Tensor& row);
  void Remember(const Key& key, const torch::Tensor& row);

  const FeatureCacheOptions options_;
  const std::string folder_;  // <dir>/<namespace>, or ""
  mutable absl::Mutex mu_;
  std::unordered_map<Key, torch::Tensor, KeyHash> rows_ ABSL_GUARDED_BY(mu_);
  FeatureCacheStats stats_ ABSL_GUARDED_BY(mu_);
};

// The cache of a training run (or a recalibration) whose network has a frozen
// encoder of `width` features: every distinct frame is encoded once for the
// whole run (training steps, validation, calibration), in memory within
// train.frozen_feature_cache_mb and, with train.frozen_feature_cache_dir, on
// disk for later runs too (namespaced by `arch`'s encoder). Null when both
// are off. Logs what it set up. Errors: as Create and FeatureCacheNamespace.
absl::StatusOr<std::shared_ptr<FrameFeatureCache>> MakeTrainingFeatureCache(
    const ArchitectureOptions& arch, const TrainOptions& train, int64_t width);

// Logs what a run's cache did (frames encoded, hits, disk writes, memory).
void LogFeatureCacheStats(const FrameFeatureCache& cache);

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_FEATURE_CACHE_H_
