// Internal: the windows of one training step. Collects them (each window
// = the K steps ending at a step of a training episode), loads and augments
// each distinct frame instance once (random shift, colour jitter; one draw
// per frame instance, or per window with tube augmentation), encodes them in
// one batch and hands back every window's frame tokens. Includes torch; only
// model/*.cc and tests include it. One step's object, not thread-safe.
#ifndef REDS_MODEL_INTERNAL_WINDOW_BATCH_H_
#define REDS_MODEL_INTERNAL_WINDOW_BATCH_H_

#include <array>
#include <cstdint>
#include <random>
#include <unordered_map>
#include <vector>

#include <torch/torch.h>

#include "absl/status/statusor.h"
#include "model/internal/networks.h"
#include "model/internal/training_data.h"
#include "model/options.h"
#include "opencv2/core.hpp"

namespace reds {

class WindowBatch {
 public:
  // `episodes`, `arch`, `train` and `rng` must outlive the batch; `rng`
  // draws the augmentation. `cached`: the network's frozen encoder has a
  // feature cache, so frames reach it unaugmented (an augmented frame would
  // be a new one each draw).
  WindowBatch(const std::vector<TrainingEpisode>& episodes, const ArchitectureOptions& arch,
              const TrainOptions& train, std::mt19937_64* rng, bool cached = false)
      : episodes_(episodes), arch_(arch), train_(train), rng_(rng), cached_(cached) {}

  // Adds a window; returns its index.
  int Add(const TrainingWindow& sample);

  int size() const { return static_cast<int>(windows_.size()); }
  int distinct_frames() const { return static_cast<int>(frames_.size()); }
  const std::vector<TrainingWindow>& samples() const { return windows_; }

  // Returns (W, K, C, D) tokens and fills (W, K) padding flags; adds the
  // time spent loading and augmenting frames to *data_ms.
  absl::StatusOr<torch::Tensor> Encode(RedsNet& net, torch::Tensor* pad, double* data_ms);

 private:
  struct FrameRef {
    int episode, camera, step, group;
  };

  absl::StatusOr<cv::Mat> LoadFrame(const FrameRef& f) const;
  void Augment(std::vector<cv::Mat>* images);

  const std::vector<TrainingEpisode>& episodes_;
  const ArchitectureOptions& arch_;
  const TrainOptions& train_;
  std::mt19937_64* rng_;
  bool cached_;
  std::vector<TrainingWindow> windows_;
  std::vector<FrameRef> frames_;
  std::unordered_map<uint64_t, int> frame_index_;
  std::vector<int64_t> index_;  // (W * K * C) into frames_
};

}  // namespace reds

#endif  // REDS_MODEL_INTERNAL_WINDOW_BATCH_H_
