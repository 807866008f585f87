// The windows of one training step (see internal/window_batch.h).
#include "model/internal/window_batch.h"

#include <algorithm>
#include <chrono>
#include <utility>

#include "model/status_macros.h"
#include "opencv2/imgproc.hpp"

namespace reds {

int WindowBatch::Add(const TrainingWindow& sample) {
  const int w = static_cast<int>(windows_.size());
  windows_.push_back(sample);
  // With tube augmentation the window is its own augmentation group, so its
  // frames are distinct instances; otherwise frames are shared by windows.
  const int group = train_.tube_augmentation ? w : -1;
  for (int j = 0; j < arch_.window; ++j) {
    const int step = std::max(0, sample.step - (arch_.window - 1) + j);
    for (size_t c = 0; c < arch_.cameras.size(); ++c) {
      const uint64_t key = (static_cast<uint64_t>(sample.episode) << 44) |
                           (static_cast<uint64_t>(c) << 40) | (static_cast<uint64_t>(step) << 20) |
                           static_cast<uint64_t>(group + 1);
      auto it = frame_index_.find(key);
      if (it == frame_index_.end()) {
        it = frame_index_.emplace(key, static_cast<int>(frames_.size())).first;
        frames_.push_back({sample.episode, static_cast<int>(c), step, group});
      }
      index_.push_back(it->second);
    }
  }
  return w;
}

absl::StatusOr<torch::Tensor> WindowBatch::Encode(RedsNet& net, torch::Tensor* pad, double* data_ms) {
  const auto start = std::chrono::steady_clock::now();
  std::vector<cv::Mat> images;
  images.reserve(frames_.size());
  for (const FrameRef& f : frames_) {
    ASSIGN_OR_RETURN(cv::Mat m, LoadFrame(f));
    images.push_back(std::move(m));
  }
  if (!cached_) Augment(&images);
  torch::Tensor pixels = FramesToTensor(images);                   // (N, 3, S, S)
  *data_ms += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  torch::Tensor tokens = net->EncodeFrames(pixels);                // (N, D)
  const int64_t w = size(), k = arch_.window, c = static_cast<int64_t>(arch_.cameras.size());
  torch::Tensor index = torch::tensor(index_, torch::kInt64);
  *pad = torch::zeros({w, k}, torch::kBool);
  auto pad_a = pad->accessor<bool, 2>();
  for (int64_t i = 0; i < w; ++i) {
    for (int64_t j = 0; j < k; ++j) pad_a[i][j] = windows_[static_cast<size_t>(i)].step - (k - 1) + j < 0;
  }
  return tokens.index_select(0, index).view({w, k, c, -1});
}

absl::StatusOr<cv::Mat> WindowBatch::LoadFrame(const FrameRef& f) const {
  const TrainingEpisode& e = episodes_[static_cast<size_t>(f.episode)];
  return e.episode->LoadFrame(e.camera_index[static_cast<size_t>(f.camera)], f.step);
}

// Random shift (replicate-pad, then crop back) and colour jitter
// (brightness, contrast, saturation) on the uint8 frames, with OpenCV; one
// draw per frame instance, or per window with tube augmentation.
void WindowBatch::Augment(std::vector<cv::Mat>* images) {
  if (train_.shift_pad <= 0 && train_.color_jitter <= 0) return;
  std::unordered_map<int, std::array<float, 5>> group_params;
  std::uniform_int_distribution<int> shift(0, 2 * train_.shift_pad);
  std::uniform_real_distribution<float> jitter(1.0f - static_cast<float>(train_.color_jitter),
                                               1.0f + static_cast<float>(train_.color_jitter));
  auto draw = [&]() {
    return std::array<float, 5>{static_cast<float>(shift(*rng_)), static_cast<float>(shift(*rng_)),
                                jitter(*rng_), jitter(*rng_), jitter(*rng_)};
  };
  const int p = train_.shift_pad;
  cv::Mat f, gray, gray3;
  for (size_t i = 0; i < images->size(); ++i) {
    const int group = frames_[i].group;
    std::array<float, 5> q;
    if (group >= 0) {
      auto it = group_params.find(group);
      if (it == group_params.end()) it = group_params.emplace(group, draw()).first;
      q = it->second;
    } else {
      q = draw();
    }
    cv::Mat& image = (*images)[i];
    if (p > 0) {
      cv::Mat padded;  // fresh per frame: `image` keeps a view into it
      cv::copyMakeBorder(image, padded, p, p, p, p, cv::BORDER_REPLICATE);
      image = padded(cv::Rect(static_cast<int>(q[0]), static_cast<int>(q[1]), image.cols, image.rows));
    }
    if (train_.color_jitter > 0) {
      image.convertTo(f, CV_32FC3, q[2] / 255.0);                       // brightness
      const cv::Scalar mean = cv::mean(f);
      const double m = (mean[0] + mean[1] + mean[2]) / 3.0;
      f.convertTo(f, -1, q[3], m * (1.0 - q[3]));                       // contrast
      cv::cvtColor(f, gray, cv::COLOR_RGB2GRAY);
      cv::cvtColor(gray, gray3, cv::COLOR_GRAY2RGB);
      cv::addWeighted(f, q[4], gray3, 1.0 - q[4], 0.0, f);              // saturation
      f.convertTo(image, CV_8UC3, 255.0);                               // saturates to [0, 255]
    }
  }
}

}  // namespace reds
