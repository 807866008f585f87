// Helpers of the server tests: a temporary model repository with tiny,
// untrained REDS models (model/artefact.h WriteInitialModel), random frames,
// and request builders. Not thread-safe (test fixtures).
#ifndef REDS_TESTS_SERVER_SERVER_TEST_UTIL_H_
#define REDS_TESTS_SERVER_SERVER_TEST_UTIL_H_

#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "model/artefact.h"
#include "model/reward_model.h"

namespace reds {
namespace testing_util {

inline ModelManifest TinyManifest(int frame_size = 16,
                                  std::vector<std::string> cameras = {"front", "wrist"}) {
  ModelManifest m;
  m.architecture.frame_size = frame_size;
  m.architecture.cameras = std::move(cameras);
  m.architecture.window = 4;
  m.architecture.conv_channels = {8, 16};
  m.architecture.embed_dim = 32;
  m.architecture.layers = 1;
  m.architecture.heads = 2;
  m.architecture.ff_mult = 2;
  m.architecture.text_dim = 32;
  m.architecture.adapter_hidden = 32;
  m.architecture.head_hidden = 32;
  TaskInfo task;
  task.name = "stack";
  task.instructions = {"reach the block", "grasp the block", "stack the block"};
  task.max_expert_reward = 2.0;
  m.tasks = {task};
  m.max_expert_reward = 2.0;
  return m;
}

// Writes <root>/<model>/<version>/ and returns its folder.
inline std::string WriteVersion(const std::string& root, const std::string& model, int64_t version,
                                uint64_t seed, const ModelManifest& manifest = TinyManifest()) {
  const std::string dir =
      (std::filesystem::path(root) / model / std::to_string(version)).string();
  absl::Status s = WriteInitialModel(manifest, seed, dir);
  if (!s.ok()) {
    fprintf(stderr, "WriteInitialModel: %s\n", s.ToString().c_str());
    abort();
  }
  return dir;
}

// (steps) x (cameras) random RGB frames.
inline std::vector<StepFrames> RandomEpisode(int steps, int cameras, int size, uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<StepFrames> out(static_cast<size_t>(steps));
  for (auto& step : out) {
    for (int c = 0; c < cameras; ++c) {
      cv::Mat m(size, size, CV_8UC3);
      for (int i = 0; i < size * size * 3; ++i) m.data[i] = static_cast<uint8_t>(rng() & 0xff);
      step.push_back(m);
    }
  }
  return out;
}

// A step's frames in the API, in `order` of camera indices (positional:
// camera names empty) or named.
inline v1::StepFrames ToProto(const StepFrames& frames, const std::vector<std::string>& names,
                              bool named, bool png = false) {
  v1::StepFrames out;
  for (size_t c = 0; c < frames.size(); ++c) {
    *out.add_frames() = png ? PngFrame(frames[c], named ? names[c] : "")
                            : RawFrame(frames[c], named ? names[c] : "");
  }
  return out;
}

inline v1::SessionStart Start(const std::string& model, int64_t version = 0) {
  v1::SessionStart start;
  start.mutable_model()->set_name(model);
  if (version > 0) start.mutable_model()->set_version(version);
  return start;
}

}  // namespace testing_util
}  // namespace reds

#endif  // REDS_TESTS_SERVER_SERVER_TEST_UTIL_H_
