// Shared helpers for the LibTorch model tests (losses, networks, reward model,
// trainer, evaluation, relabelling): a tiny architecture that trains in seconds, fresh
// temporary folders, and small "colour" datasets whose subtasks are trivially
// learnable (each subtask paints the frame in its own dominant colour, plus
// per-pixel noise). Header-only; does not include torch. Not thread-safe
// (tests call it from the main thread).
#ifndef REDS_TESTS_MODEL_TESTING_UTIL_H_
#define REDS_TESTS_MODEL_TESTING_UTIL_H_

#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "gtest/gtest.h"
#include "model/dataset.h"
#include "model/options.h"
#include "model/reward_model.h"
#include "model/trainer.h"
#include "opencv2/core.hpp"
#include "tests/scratch_dir.h"

namespace reds {
namespace testutil {

// A network small enough to train in a few seconds on 2 cores:
// 16x16 frames -> convs {8, 16} -> 16 x 4 x 4 = 256 -> 32-wide tokens.
inline ArchitectureOptions TinyArchitecture(int frame_size = 16,
                                            std::vector<std::string> cameras = {"front"}) {
  ArchitectureOptions a;
  a.frame_size = frame_size;
  a.cameras = std::move(cameras);
  a.window = 4;
  a.encoder = "conv";
  a.conv_channels = {8, 16};
  a.embed_dim = 32;
  a.text_dim = 32;
  a.layers = 1;
  a.heads = 2;
  a.ff_mult = 2;
  a.adapter_hidden = 32;
  a.head_hidden = 32;
  a.dropout = 0.0;
  return a;
}

// A fresh, empty folder under ::testing::TempDir(), unique per process and
// call. Not removed automatically (TempDir is cleaned by the test runner).
// Opens a dataset / loads a model a test has just written, or aborts.
inline std::unique_ptr<Dataset> OpenOrDie(const std::string& dir) {
  auto data = Dataset::Open(dir);
  CHECK(data.ok()) << data.status();
  return std::move(*data);
}
inline std::shared_ptr<const RewardModel> LoadOrDie(const std::string& dir) {
  auto model = RewardModel::Load(dir);
  CHECK(model.ok()) << model.status();
  return *model;
}

// A fresh, empty folder, removed when the test binary exits (tests/scratch_dir.h).
inline std::string FreshTempDir(const std::string& name) { return testing_dirs::ScratchDir(name); }

// The colour task: subtask k paints the frame kBaseColour[k]; a failure phase
// paints it grey.
inline const std::vector<std::string>& ColourInstructions() {
  static const auto* instructions = new std::vector<std::string>{
      "a robot arm reaching the red cube.", "a robot arm pushing the green block.",
      "a robot arm holding the blue ball at the goal."};
  return *instructions;
}
inline constexpr char kColourTask[] = "colour_task";

// One RGB frame (CV_8UC3, R-G-B) of subtask `label` (or grey when `failed`),
// with uniform per-pixel noise in [-noise, noise]. A second camera ("wrist",
// camera index 1) sees the same colour mirrored into the other channels so
// cameras differ.
inline cv::Mat ColourFrame(int label, bool failed, int size, int camera, int noise,
                           std::mt19937_64* rng) {
  static const int kBase[3][3] = {{200, 40, 40}, {40, 200, 40}, {40, 40, 200}};
  int base[3] = {90, 90, 90};
  if (!failed) {
    for (int ch = 0; ch < 3; ++ch) base[ch] = kBase[label % 3][(ch + camera) % 3];
  }
  cv::Mat m(size, size, CV_8UC3);
  std::uniform_int_distribution<int> jitter(-noise, noise);
  for (int r = 0; r < size; ++r) {
    for (int c = 0; c < size; ++c) {
      cv::Vec3b& px = m.at<cv::Vec3b>(r, c);
      for (int ch = 0; ch < 3; ++ch) px[ch] = cv::saturate_cast<uchar>(base[ch] + jitter(*rng));
    }
  }
  return m;
}

struct ColourDataOptions {
  int episodes = 12;
  int steps = 20;
  int frame_size = 16;
  uint64_t seed = 1;
  std::vector<std::string> cameras = {"front"};
  EpisodeSource source = EpisodeSource::kExpert;
  // Failure phase from this step on (every episode), -1 for none.
  int failed_from = -1;
  int noise = 30;
  std::string task = kColourTask;
  std::vector<std::string> instructions = ColourInstructions();
};

struct ColourEpisode {
  EpisodeInfo info;
  std::vector<std::vector<cv::Mat>> frames;  // [camera][step]
};

// Episode `index` of a colour dataset: three segments with random boundaries
// (every subtask lasts >= 3 steps when steps >= 9), labels non-decreasing.
inline ColourEpisode MakeColourEpisode(const ColourDataOptions& o, int index) {
  std::mt19937_64 rng(o.seed * 1000003ULL + static_cast<uint64_t>(index));
  const int m = static_cast<int>(o.instructions.size());
  ColourEpisode e;
  e.info.task = o.task;
  e.info.instructions = o.instructions;
  e.info.cameras = o.cameras;
  e.info.num_steps = o.steps;
  e.info.height = o.frame_size;
  e.info.width = o.frame_size;
  e.info.source = o.source;
  e.info.failed_from = o.failed_from;
  e.info.success = o.failed_from < 0;
  // Boundaries b_1 < ... < b_{m-1}: subtask k covers [b_k, b_{k+1}).
  std::vector<int> starts = {0};
  const int seg = std::max(1, o.steps / m);
  for (int k = 1; k < m; ++k) {
    std::uniform_int_distribution<int> wobble(-seg / 4, seg / 4);
    starts.push_back(std::clamp(k * seg + wobble(rng), starts.back() + 1, o.steps - (m - k)));
  }
  for (int t = 0; t < o.steps; ++t) {
    int label = 0;
    for (int k = 0; k < m; ++k) {
      if (t >= starts[static_cast<size_t>(k)]) label = k;
    }
    e.info.labels.push_back(label);
  }
  e.frames.resize(o.cameras.size());
  for (size_t c = 0; c < o.cameras.size(); ++c) {
    for (int t = 0; t < o.steps; ++t) {
      e.frames[c].push_back(ColourFrame(e.info.labels[static_cast<size_t>(t)], e.info.failed_at(t),
                                        o.frame_size, static_cast<int>(c), o.noise, &rng));
    }
  }
  return e;
}

// Writes (appends) o.episodes colour episodes to `dir`.
inline absl::Status WriteColourDataset(const std::string& dir, const ColourDataOptions& o) {
  auto writer = DatasetWriter::Create(dir);
  if (!writer.ok()) return writer.status();
  for (int i = 0; i < o.episodes; ++i) {
    ColourEpisode e = MakeColourEpisode(o, i);
    auto added = (*writer)->Add(e.info, e.frames);
    if (!added.ok()) return added.status();
  }
  return absl::OkStatus();
}

// frames[camera][step] -> steps[step][camera].
inline std::vector<StepFrames> ToSteps(const std::vector<std::vector<cv::Mat>>& frames) {
  std::vector<StepFrames> steps(frames.empty() ? 0 : frames[0].size());
  for (const auto& camera : frames) {
    for (size_t t = 0; t < camera.size(); ++t) steps[t].push_back(camera[t]);
  }
  return steps;
}

// The manifest of an untrained tiny model knowing the colour task.
inline ModelManifest TinyManifest(const ArchitectureOptions& arch = TinyArchitecture()) {
  ModelManifest manifest;
  manifest.architecture = arch;
  TaskInfo task;
  task.name = kColourTask;
  task.instructions = ColourInstructions();
  task.advance_thresholds = {0.0, 0.0, 0.0};
  task.failure_thresholds = {0.0, 0.0, 0.0};
  task.max_expert_reward = 2.0;
  task.reward_offset = 0.5;
  task.reward_scale = 1.5;
  manifest.tasks.push_back(task);
  manifest.max_expert_reward = 2.0;
  manifest.reward_offset = -1.0;
  manifest.reward_scale = 4.0;
  return manifest;
}

// Training settings that learn the colour task in well under a minute.
inline TrainOptions ColourTrainOptions(int steps) {
  TrainOptions t;
  t.steps = steps;
  t.batch_size = 12;
  t.lr = 3e-3;
  t.epic_samples = 4;
  t.canonical_pool = 24;
  t.val_fraction = 0;
  t.threads = 2;
  return t;
}

// Writes a colour dataset under `root`/data, trains a TinyArchitecture model
// on it into `root`/model and returns the model folder.
inline std::string TrainColourModel(const std::string& root, const ColourDataOptions& data_options,
                                    const TrainOptions& train) {
  const std::string data_dir = (std::filesystem::path(root) / "data").string();
  CHECK(WriteColourDataset(data_dir, data_options).ok());
  auto data = OpenOrDie(data_dir);
  const std::string out = (std::filesystem::path(root) / "model").string();
  auto result = Train(*data, TinyArchitecture(), train, InferenceOptions(), out, nullptr);
  CHECK(result.ok()) << result.status();
  return out;
}

// Two cameras; 3 experts (20 steps), 2 labelled rollouts (15 steps; the first
// has its first 5 steps unlabelled, the second fails from step 10) and one
// rollout without any label. Returns the dataset folder.
inline std::string WriteMixedColourData() {
  const std::string dir = (std::filesystem::path(FreshTempDir("eval_data")) / "data").string();
  auto writer = DatasetWriter::Create(dir);
  CHECK(writer.ok());
  ColourDataOptions o;
  o.cameras = {"front", "wrist"};
  o.steps = 20;
  for (int i = 0; i < 3; ++i) {
    auto e = MakeColourEpisode(o, i);
    CHECK((*writer)->Add(e.info, e.frames).ok());
  }
  o.steps = 15;
  o.source = EpisodeSource::kRollout;
  o.seed = 5;
  for (int i = 0; i < 3; ++i) {
    if (i == 1) o.failed_from = 10;
    auto e = MakeColourEpisode(o, i);
    if (i == 0) std::fill(e.info.labels.begin(), e.info.labels.begin() + 5, kUnlabelled);
    if (i == 2) std::fill(e.info.labels.begin(), e.info.labels.end(), kUnlabelled);
    auto added = (*writer)->Add(e.info, e.frames);
    CHECK(added.ok()) << added.status();
    o.failed_from = -1;
  }
  return dir;
}

// A briefly trained single-camera ("front") model of the colour task (80
// steps; trained once per test binary), so that a cursor really moves
// through the subtasks. Returns the model folder.
inline std::string BrieflyTrainedColourModel() {
  static std::string* dir = nullptr;
  if (dir != nullptr) return *dir;
  ColourDataOptions o;
  o.episodes = 8;
  o.steps = 18;
  o.seed = 3;
  TrainOptions t = ColourTrainOptions(80);
  t.warmup_steps = 10;
  t.shift_pad = 1;
  t.color_jitter = 0.05;
  dir = new std::string(TrainColourModel(FreshTempDir("eval_model"), o, t));
  return *dir;
}

}  // namespace testutil
}  // namespace reds

#endif  // REDS_TESTS_MODEL_TESTING_UTIL_H_
