// The frame-feature cache of frozen encoders (model/internal/feature_cache.h):
// each distinct frame through the encoder once per training run, in memory
// and on disk; later runs reading the disk; a changed encoder file never
// reading another encoder's features; damaged files re-encoded; a folder
// that cannot be written is a clear error.
#include <torch/script.h>
#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/internal/feature_cache.h"
#include "model/internal/networks.h"
#include "model/reward_model.h"
#include "model/trainer.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using testutil::FreshTempDir;
using testutil::TinyArchitecture;

// A frozen TorchScript frame encoder: flattens the (N, 3, 16, 16) input and
// maps it with one weight (seeded by `seed`) to (N, 12).
std::string WriteFrameEncoder(const std::string& dir, uint64_t seed = 3,
                              const std::string& name = "frames.pt") {
  torch::manual_seed(seed);
  torch::jit::Module m("FrameEncoder");
  m.register_parameter("w", torch::randn({3 * 16 * 16, 12}) * 0.05, /*is_buffer=*/false);
  m.define("def forward(self, x):\n    return torch.matmul(x.flatten(1), self.w)\n");
  const std::string path = (fs::path(dir) / name).string();
  m.save(path);
  return path;
}

// Frames of the dataset whose pixels differ (the cache's unit).
int64_t DistinctFrames(const Dataset& data) {
  std::set<std::string> seen;
  for (int i = 0; i < data.num_episodes(); ++i) {
    const Episode& e = data.episode(i);
    for (int t = 0; t < e.info().num_steps; ++t) {
      auto frame = e.LoadFrame(0, t);
      EXPECT_TRUE(frame.ok());
      seen.insert(Sha256Hex(std::string(reinterpret_cast<const char*>(frame->data),
                                        frame->total() * frame->elemSize())));
    }
  }
  return static_cast<int64_t>(seen.size());
}

class FrozenFeatureCacheTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = FreshTempDir("feature_cache");
    testutil::ColourDataOptions o;
    o.episodes = 4;
    o.steps = 10;
    const std::string data_dir = (fs::path(dir_) / "data").string();
    ASSERT_TRUE(testutil::WriteColourDataset(data_dir, o).ok());
    data_ = testutil::OpenOrDie(data_dir);
    distinct_ = DistinctFrames(*data_);
    arch_ = TinyArchitecture();
    arch_.encoder = "torchscript";
    arch_.encoder_path = WriteFrameEncoder(dir_);
    arch_.encoder_input_size = 16;
    arch_.encoder_normalisation = "none";
    train_ = testutil::ColourTrainOptions(30);
    train_.eval_every = 10;  // three validations: each re-scores the validation split
    train_.shift_pad = 0;
    train_.color_jitter = 0;
  }

  // Frames the TorchScript encoder ran on while training a model named `name`.
  int64_t EncodedIn(const TrainOptions& t, const std::string& name,
                    absl::Status* status = nullptr) {
    const int64_t before = TorchScriptEncoderImpl::FramesEncodedForTesting();
    auto result = Train(*data_, arch_, t, InferenceOptions(), (fs::path(dir_) / name).string(), nullptr);
    if (status != nullptr) {
      *status = result.status();
    } else {
      EXPECT_TRUE(result.ok()) << result.status();
    }
    return TorchScriptEncoderImpl::FramesEncodedForTesting() - before;
  }

  std::vector<float> Rewards(const std::string& name) {
    auto model = RewardModel::Load((fs::path(dir_) / name).string());
    EXPECT_TRUE(model.ok()) << model.status();
    auto scores = ScoreDatasetEpisode(**model, data_->episode(0));
    EXPECT_TRUE(scores.ok());
    std::vector<float> out;
    for (const StepScore& s : *scores) out.push_back(s.reward);
    return out;
  }

  std::string dir_;
  std::unique_ptr<Dataset> data_;
  int64_t distinct_ = 0;
  ArchitectureOptions arch_;
  TrainOptions train_;
};

// The encoder's load-time probe: one dummy frame per load.
constexpr int64_t kProbes = 1;

// Training steps, the three validation passes and the calibration pass all
// read the cache: each distinct frame is encoded exactly once. Without it
// the encoder runs on every sampled frame at every step and on every
// validation frame at every validation.
TEST_F(FrozenFeatureCacheTest, TrainingEncodesEachFrameOnce) {
  const int64_t cached = EncodedIn(train_, "cached");
  EXPECT_EQ(cached, distinct_ + kProbes);
  TrainOptions off = train_;
  off.frozen_feature_cache_mb = 0;
  const int64_t uncached = EncodedIn(off, "uncached");
  EXPECT_GT(uncached, 4 * distinct_);
  // Same frames, same features: the two models score alike.
  const std::vector<float> a = Rewards("cached"), b = Rewards("uncached");
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(a[i], b[i], 1e-3) << i;
}

// A bf16 training step (TrainOptions::train_precision) runs the frozen tower
// in fp32 outside autocast: its features are cached as before, one encoding
// per distinct frame, and the model trains.
TEST_F(FrozenFeatureCacheTest, ABf16TrainingStillEncodesEachFrameOnce) {
  TrainOptions t = train_;
  t.train_precision = "bf16";
  EXPECT_EQ(EncodedIn(t, "bf16"), distinct_ + kProbes);
  for (float r : Rewards("bf16")) EXPECT_TRUE(std::isfinite(r));
}

// With a folder, a second run (here: the same data, a fresh trainer) encodes
// nothing and trains the same model; a memory budget of 0 reads every frame
// back from disk at every use.
TEST_F(FrozenFeatureCacheTest, ALaterRunReadsTheDiskCache) {
  TrainOptions t = train_;
  t.frozen_feature_cache_dir = (fs::path(dir_) / "cache").string();
  EXPECT_EQ(EncodedIn(t, "first"), distinct_ + kProbes);
  EXPECT_EQ(EncodedIn(t, "second"), kProbes);
  t.frozen_feature_cache_mb = 0;
  EXPECT_EQ(EncodedIn(t, "disk_only"), kProbes);
  const std::vector<float> a = Rewards("first"), b = Rewards("second"), c = Rewards("disk_only");
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i], b[i]) << i;  // the same features, bit for bit
    EXPECT_EQ(a[i], c[i]) << i;
  }
  // One folder per encoder namespace, describing it.
  int folders = 0;
  for (const auto& entry : fs::directory_iterator(t.frozen_feature_cache_dir)) {
    ++folders;
    EXPECT_TRUE(fs::exists(entry.path() / "namespace.json"));
  }
  EXPECT_EQ(folders, 1);
}

// A changed encoder file (other weights at the same path) is another
// namespace: every frame is encoded again, none is read from the old one.
TEST_F(FrozenFeatureCacheTest, AChangedEncoderFileIsNotServedOldFeatures) {
  TrainOptions t = train_;
  t.frozen_feature_cache_dir = (fs::path(dir_) / "cache").string();
  EXPECT_EQ(EncodedIn(t, "first"), distinct_ + kProbes);
  WriteFrameEncoder(dir_, /*seed=*/4);  // overwrites arch_.encoder_path
  EXPECT_EQ(EncodedIn(t, "changed"), distinct_ + kProbes);
  int folders = 0;
  for (const auto& entry : fs::directory_iterator(t.frozen_feature_cache_dir)) {
    (void)entry;
    ++folders;
  }
  EXPECT_EQ(folders, 2);
  // The other pooling of the same file is another namespace too.
  EXPECT_NE(*FeatureCacheNamespace(arch_.encoder_path, 16, "none", "tokens", 12),
            *FeatureCacheNamespace(arch_.encoder_path, 16, "none", "mean", 12));
}

// A truncated or overwritten feature file is a miss: that frame alone is
// encoded again and its file rewritten.
TEST_F(FrozenFeatureCacheTest, ADamagedFeatureFileIsEncodedAgain) {
  TrainOptions t = train_;
  t.frozen_feature_cache_dir = (fs::path(dir_) / "cache").string();
  EXPECT_EQ(EncodedIn(t, "first"), distinct_ + kProbes);
  std::vector<fs::path> files;
  for (const auto& entry : fs::recursive_directory_iterator(t.frozen_feature_cache_dir)) {
    if (entry.path().extension() == ".f32") files.push_back(entry.path());
  }
  ASSERT_EQ(static_cast<int64_t>(files.size()), distinct_);
  fs::resize_file(files[0], 10);                        // torn
  std::ofstream(files[1], std::ios::binary) << std::string(16 + 12 * 4, 'x');  // right size, bad header
  EXPECT_EQ(EncodedIn(t, "second"), kProbes + 2);
  EXPECT_EQ(EncodedIn(t, "third"), kProbes);            // rewritten
}

// A cache folder that cannot be created is INVALID_ARGUMENT naming it,
// before any training.
TEST_F(FrozenFeatureCacheTest, AnUnusableFolderIsInvalidArgument) {
  const std::string file = (fs::path(dir_) / "a_file").string();
  std::ofstream(file) << "x";
  TrainOptions t = train_;
  t.frozen_feature_cache_dir = (fs::path(file) / "cache").string();
  absl::Status status;
  EncodedIn(t, "never", &status);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << status;
  EXPECT_NE(status.message().find(t.frozen_feature_cache_dir), std::string::npos) << status;
  EXPECT_FALSE(fs::exists(fs::path(dir_) / "never"));
}

// The cache itself: equal frames in one batch are computed once, rows come
// back in the batch's order, a budget of 0 keeps nothing in memory.
TEST(FrameFeatureCacheTest, ComputesEachDistinctFrameOnceAndKeepsTheOrder) {
  FeatureCacheOptions options;
  options.width = 2;
  auto cache = FrameFeatureCache::Create(options);
  ASSERT_TRUE(cache.ok());
  int64_t computed = 0;
  auto compute = [&](const torch::Tensor& x) {
    computed += x.size(0);
    return torch::stack({x.sum({1, 2, 3}), x.amax({1, 2, 3})}, 1);
  };
  torch::Tensor a = torch::full({3, 4, 4}, 0.25f), b = torch::full({3, 4, 4}, 0.5f);
  torch::Tensor frames = torch::stack({a, b, a, a});
  torch::Tensor f = (*cache)->Features(frames, compute);
  EXPECT_EQ(computed, 2);
  EXPECT_TRUE(torch::equal(f, compute(frames)));  // (computed grows by 4 here)
  computed = 0;
  torch::Tensor g = (*cache)->Features(torch::stack({b, a}), compute);
  EXPECT_EQ(computed, 0);
  EXPECT_FLOAT_EQ(g[0][1].item<float>(), 0.5f);
  EXPECT_FLOAT_EQ(g[1][1].item<float>(), 0.25f);
  EXPECT_EQ((*cache)->stats().encoded, 2);
  EXPECT_EQ((*cache)->stats().memory_frames, 2);

  options.memory_budget_bytes = 0;
  auto uncached = FrameFeatureCache::Create(options);
  ASSERT_TRUE(uncached.ok());
  computed = 0;
  (*uncached)->Features(frames, compute);
  (*uncached)->Features(frames, compute);
  EXPECT_EQ(computed, 4);  // twice the two distinct frames
  EXPECT_TRUE((*uncached)->stats().memory_full);
}

}  // namespace
}  // namespace reds
