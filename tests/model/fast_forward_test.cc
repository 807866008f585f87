// The packed serving forward (model/internal/fast_forward.h) against
// LibTorch's: projection, temporal model and reward head on random networks
// of 1-3 cameras, padded windows and many windows at once; whole models
// (stream steps of many sessions, ScoreEpisode) on a trained model; bf16
// weights within their documented tolerance; load options and their errors.
// The kernel comparisons run once per kernel set the CPU has (AVX-512F and
// AVX2 + FMA on an AVX-512 machine, AVX2 alone elsewhere).
#include "model/internal/fast_forward.h"

#include <opencv2/core.hpp>

#include <torch/torch.h>

#include <algorithm>
#include <optional>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/internal/fast_kernels.h"
#include "model/internal/forward_team.h"
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/reward_model.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::MakeColourEpisode;
using testutil::TinyArchitecture;
using testutil::TinyManifest;

// Every parameter (LayerNorm gains and biases included) drawn at random, so
// no term of the forward hides behind an initial value of 0 or 1.
RedsNet RandomNet(const ArchitectureOptions& arch, uint64_t seed) {
  torch::manual_seed(seed);
  auto net = BuildRedsNet(arch);
  CHECK(net.ok()) << net.status();
  torch::NoGradGuard no_grad;
  for (auto& p : (*net)->parameters()) p.copy_(torch::randn_like(p) * 0.2);
  (*net)->eval();
  return *net;
}

// The kernel sets this CPU runs; SetUp/TearDown of a test choose one.
std::vector<KernelIsa> CpuIsas() {
  std::vector<KernelIsa> isas;
  SetFastForwardAvx2OnlyForTesting(false);
  const std::optional<KernelIsa> best = FastForwardIsa();
  if (best == KernelIsa::kAvx512) isas.push_back(KernelIsa::kAvx512);
  SetFastForwardAvx2OnlyForTesting(true);
  if (FastForwardIsa() == KernelIsa::kAvx2) isas.push_back(KernelIsa::kAvx2);
  SetFastForwardAvx2OnlyForTesting(false);
  return isas;
}

// Runs `body` once with each kernel set of this CPU, after checking that a
// FastForward made then uses it.
template <typename Body>
void ForEachIsa(const Body& body) {
  for (KernelIsa isa : CpuIsas()) {
    SCOPED_TRACE(KernelIsaName(isa));
    SetFastForwardAvx2OnlyForTesting(isa == KernelIsa::kAvx2);
    const bool chosen = FastForwardIsa() == isa;
    if (chosen) body(isa);
    SetFastForwardAvx2OnlyForTesting(false);
    ASSERT_TRUE(chosen);
  }
}

double MaxDiff(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).abs().max().item<double>();
}

// Windows of B steps x K x C tokens with every left-padding length 0..K-1.
struct Windows {
  torch::Tensor tokens;  // (B, K, C, D)
  torch::Tensor pad;     // (B, K)
};
Windows RandomWindows(int b, int k, int c, int d, uint64_t seed) {
  torch::manual_seed(seed);
  Windows w{torch::randn({b, k, c, d}), torch::zeros({b, k}, torch::kBool)};
  for (int i = 0; i < b; ++i) {
    for (int j = 0; j < i % k; ++j) w.pad[i][j] = true;
  }
  return w;
}

class PackedForwardTest : public ::testing::TestWithParam<int> {  // cameras
 protected:
  void SetUp() override {
    if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  }
};

TEST_P(PackedForwardTest, TemporalRewardAndProjectionEqualLibTorch) {
  const int cameras = GetParam();
  std::vector<std::string> names = {"front", "wrist", "side"};
  ArchitectureOptions arch =
      TinyArchitecture(16, std::vector<std::string>(names.begin(), names.begin() + cameras));
  arch.layers = 2;
  arch.embed_dim = arch.text_dim = 48;  // not a multiple of the 32-column panel
  arch.heads = 3;
  arch.failure_head = cameras == 2;  // with and without one
  RedsNet net = RandomNet(arch, 7);
  ForEachIsa([&](KernelIsa isa) {
    auto fast = FastForward::Create(*net, WeightPrecision::kFloat32);
    ASSERT_TRUE(fast.ok()) << fast.status();
    EXPECT_EQ((*fast)->isa(), isa);
    torch::InferenceMode guard;
    for (int b : {1, 3, 17}) {
      Windows w = RandomWindows(b, arch.window, cameras, arch.embed_dim, 100 + b);
      torch::Tensor expected = net->Temporal(w.tokens, w.pad);
      torch::Tensor got = (*fast)->Temporal(w.tokens, w.pad);
      ASSERT_EQ(got.sizes(), expected.sizes());
      EXPECT_LT(MaxDiff(got, expected), 1e-5) << "batch " << b;
      torch::Tensor z = torch::randn({b, arch.embed_dim});
      EXPECT_LT(MaxDiff((*fast)->Reward(expected, z), net->Reward(expected, z)), 1e-5) << "batch " << b;
      if (arch.failure_head) {
        EXPECT_LT(MaxDiff((*fast)->FailureLogit(expected, z), net->FailureLogit(expected, z)), 1e-5)
            << "batch " << b;
      }
    }
    torch::Tensor frames = torch::rand({5, 3, 16, 16});
    torch::Tensor features = net->EncoderFeatures(frames);
    EXPECT_LT(MaxDiff((*fast)->Project(features), net->EncodeFrames(frames)), 1e-5);
    ASSERT_TRUE((*fast)->has_encoder());
    EXPECT_LT(MaxDiff((*fast)->EncodeFrames(frames), net->EncodeFrames(frames)), 1e-5);
  });
}

// A forward team (ForwardTeam::Scope, which reds-server's --forward_team
// turns on) splits the same layers over its threads as LibTorch's threads
// do: the same bits, and the team did split them.
TEST(PackedForwardTeamTest, ATeamGivesTheBitsOfLibTorchThreads) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  ArchitectureOptions arch = TinyArchitecture(64, {"front", "wrist"});
  arch.conv_channels = {32, 64};
  arch.embed_dim = arch.text_dim = 256;  // large enough layers to be split
  arch.heads = 4;
  arch.layers = 2;
  RedsNet net = RandomNet(arch, 11);
  auto fast = FastForward::Create(*net, WeightPrecision::kFloat32);
  ASSERT_TRUE(fast.ok()) << fast.status();
  torch::InferenceMode guard;
  const int threads = at::get_num_threads();
  at::set_num_threads(2);
  Windows w = RandomWindows(8, arch.window, 2, arch.embed_dim, 5);
  torch::Tensor frames = torch::rand({4, 3, 64, 64});
  torch::Tensor temporal = (*fast)->Temporal(w.tokens, w.pad);
  torch::Tensor encoded = (*fast)->EncodeFrames(frames);
  SetForwardTeamsEnabled(true);
  {
    ForwardTeam::Scope scope(2);
    ASSERT_NE(ForwardTeam::Current(), nullptr);
    EXPECT_TRUE(torch::equal((*fast)->Temporal(w.tokens, w.pad), temporal));
    EXPECT_TRUE(torch::equal((*fast)->EncodeFrames(frames), encoded));
    EXPECT_GT(ForwardTeam::Current()->split_loops(), 0) << "nothing was split over the team";
  }
  SetForwardTeamsEnabled(false);
  at::set_num_threads(threads);
}

// The packed conv encoder: odd frame sizes (padding at the far edge), the
// default four layers, and the channels-last frames FramesToTensor makes.
TEST(PackedEncoderTest, ConvEncoderEqualsLibTorch) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  for (int size : {15, 16, 64}) {
    ArchitectureOptions arch = TinyArchitecture(size);
    if (size == 64) arch.conv_channels = {16, 32, 64, 64};
    RedsNet net = RandomNet(arch, 20 + size);
    std::vector<cv::Mat> images;
    cv::RNG rng(size);
    for (int i = 0; i < 3; ++i) {
      cv::Mat m(size, size, CV_8UC3);
      rng.fill(m, cv::RNG::UNIFORM, 0, 255);
      images.push_back(m);
    }
    ForEachIsa([&](KernelIsa) {
      auto fast = FastForward::Create(*net, WeightPrecision::kFloat32);
      ASSERT_TRUE(fast.ok()) << fast.status();
      torch::InferenceMode guard;
      torch::Tensor pixels = FramesToTensor(images);
      torch::Tensor expected = net->EncodeFrames(pixels);
      // Relative to the tokens' scale (random weights make them large here).
      const double scale = std::max(1.0, expected.abs().max().item<double>());
      EXPECT_LT(MaxDiff((*fast)->EncodeFrames(pixels), expected) / scale, 1e-6) << size << " " << scale;
    });
  }
}

INSTANTIATE_TEST_SUITE_P(Cameras, PackedForwardTest, ::testing::Values(1, 2, 3));

TEST(PackedForwardAblationTest, PerFrameMlpEqualsLibTorch) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  ArchitectureOptions arch = TinyArchitecture();
  arch.use_transformer = false;
  RedsNet net = RandomNet(arch, 3);
  auto fast = FastForward::Create(*net, WeightPrecision::kFloat32);
  ASSERT_TRUE(fast.ok()) << fast.status();
  torch::InferenceMode guard;
  Windows w = RandomWindows(4, arch.window, 1, arch.embed_dim, 5);
  EXPECT_LT(MaxDiff((*fast)->Temporal(w.tokens, w.pad), net->Temporal(w.tokens, w.pad)), 1e-5);
}

TEST(PackedForwardTest, PackedWeightsAreACopy) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  ArchitectureOptions arch = TinyArchitecture();
  RedsNet net = RandomNet(arch, 11);
  auto fast = FastForward::Create(*net, WeightPrecision::kFloat32);
  ASSERT_TRUE(fast.ok());
  torch::InferenceMode guard;
  Windows w = RandomWindows(2, arch.window, 1, arch.embed_dim, 6);
  torch::Tensor before = (*fast)->Temporal(w.tokens, w.pad);
  for (auto& p : net->parameters()) p.add_(1.0);  // e.g. training goes on
  EXPECT_EQ(MaxDiff((*fast)->Temporal(w.tokens, w.pad), before), 0.0);
}

// bf16 weights: activations and sums stay fp32, so the error is that of
// rounding each weight to 8 significant bits (relative 2^-9), summed over
// the layers. The documented tolerance (docs/BENCHMARKS.md): 2e-2 on the
// temporal outputs (LayerNorm scale, ~1) and on rewards of this network.
TEST(PackedForwardTest, BFloat16WithinTolerance) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  ArchitectureOptions arch = TinyArchitecture(16, {"front", "wrist"});
  arch.embed_dim = arch.text_dim = 64;
  RedsNet net = RandomNet(arch, 9);
  ForEachIsa([&](KernelIsa) {
    auto fp32 = FastForward::Create(*net, WeightPrecision::kFloat32);
    auto bf16 = FastForward::Create(*net, WeightPrecision::kBFloat16);
    ASSERT_TRUE(fp32.ok() && bf16.ok());
    EXPECT_EQ((*bf16)->precision(), WeightPrecision::kBFloat16);
    EXPECT_LT((*bf16)->weight_bytes(), (*fp32)->weight_bytes() * 0.6);
    torch::InferenceMode guard;
    Windows w = RandomWindows(8, arch.window, 2, arch.embed_dim, 8);
    torch::Tensor expected = net->Temporal(w.tokens, w.pad);
    torch::Tensor got = (*bf16)->Temporal(w.tokens, w.pad);
    const double temporal_error = MaxDiff(got, expected);
    EXPECT_LT(temporal_error, 2e-2);
    EXPECT_GT(temporal_error, 0.0);  // it is a different forward
    torch::Tensor z = torch::randn({8, arch.embed_dim});
    EXPECT_LT(MaxDiff((*bf16)->Reward(expected, z), net->Reward(expected, z)), 2e-2);
  });
}

// The kernels themselves against a plain product, for every row count up to
// three row blocks and output widths that end inside a half panel, at a
// half-panel edge, one column past it and inside the last 8 lanes; with and
// without ReLU, and strided rows (as the forward's qkv and head calls).
TEST(PackedKernelTest, EveryShapeEqualsAPlainProduct) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  const int in = 37;
  cv::RNG rng(5);
  for (int out : {1, 7, 8, 9, 16, 17, 25, 32, 33, 70}) {
    const int panels = (out + fast::kPanel - 1) / fast::kPanel;
    std::vector<float> w(static_cast<size_t>(out) * in), packed(static_cast<size_t>(panels) * in * fast::kPanel, 0.0f);
    std::vector<float> bias(static_cast<size_t>(panels) * fast::kPanel, 0.0f);
    for (float& v : w) v = static_cast<float>(rng.uniform(-1.0, 1.0));
    for (int o = 0; o < out; ++o) bias[static_cast<size_t>(o)] = static_cast<float>(rng.uniform(-1.0, 1.0));
    for (int o = 0; o < out; ++o) {
      for (int k = 0; k < in; ++k) {
        packed[(static_cast<size_t>(o / fast::kPanel) * in + k) * fast::kPanel + o % fast::kPanel] =
            w[static_cast<size_t>(o) * in + k];
      }
    }
    for (int rows = 1; rows <= 3 * fast::kAvx512Kernels.row_block; ++rows) {
      const int64_t x_stride = in + 3, y_stride = out + 5;
      std::vector<float> x(static_cast<size_t>(rows * x_stride));
      for (float& v : x) v = static_cast<float>(rng.uniform(-1.0, 1.0));
      for (bool relu : {false, true}) {
        for (KernelIsa isa : CpuIsas()) {
          const float sentinel = 1234.5f;
          std::vector<float> y(static_cast<size_t>(rows * y_stride), sentinel);
          (isa == KernelIsa::kAvx2 ? fast::kAvx2Kernels : fast::kAvx512Kernels)
              .f32(x.data(), x_stride, rows, packed.data(), bias.data(), in, out, 0, panels, relu,
                   y.data(), y_stride);
          for (int r = 0; r < rows; ++r) {
            for (int o = 0; o < out; ++o) {
              double want = bias[static_cast<size_t>(o)];
              for (int k = 0; k < in; ++k) {
                want += static_cast<double>(x[static_cast<size_t>(r * x_stride + k)]) * w[static_cast<size_t>(o) * in + k];
              }
              if (relu) want = std::max(want, 0.0);
              ASSERT_NEAR(y[static_cast<size_t>(r * y_stride + o)], want, 1e-4)
                  << KernelIsaName(isa) << " out " << out << " rows " << rows << " r " << r << " o " << o;
            }
            for (int64_t o = out; o < y_stride; ++o) {  // nothing written past `out`
              ASSERT_EQ(y[static_cast<size_t>(r * y_stride + o)], sentinel)
                  << KernelIsaName(isa) << " out " << out << " rows " << rows;
            }
          }
        }
      }
    }
  }
}

TEST(PrecisionTest, NamesParse) {
  EXPECT_EQ(*ParseWeightPrecision("fp32"), WeightPrecision::kFloat32);
  EXPECT_EQ(*ParseWeightPrecision("bf16"), WeightPrecision::kBFloat16);
  EXPECT_EQ(ParseWeightPrecision("int4").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_STREQ(WeightPrecisionName(WeightPrecision::kBFloat16), "bf16");
}

// Whole models: a trained tiny model loaded with the packed forward scores
// every call shape as the LibTorch forward does.
class PackedModelTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    ColourDataOptions data;
    data.episodes = 6;
    model_dir_ = new std::string(
        testutil::TrainColourModel(FreshTempDir("packed_model"), data, testutil::ColourTrainOptions(40)));
  }
  static void TearDownTestSuite() { delete model_dir_; }
  static std::string* model_dir_;
};
std::string* PackedModelTest::model_dir_ = nullptr;

TEST_F(PackedModelTest, StreamStepsOfManySessionsAndEpisodesEqualLibTorch) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  auto packed = RewardModel::Load(*model_dir_);
  auto reference = RewardModel::Load(*model_dir_, {/*packed_forward=*/false, ""});
  ASSERT_TRUE(packed.ok() && reference.ok());
  EXPECT_THAT((*packed)->serving_forward(), ::testing::StartsWith("packed fp32 ("));
  EXPECT_EQ((*reference)->serving_forward(), "libtorch");
  ColourDataOptions data;
  auto episode = MakeColourEpisode(data, 1);
  const std::vector<StepFrames> frames = testutil::ToSteps(episode.frames);
  auto subtasks_p = *(*packed)->TaskSubtasks(testutil::kColourTask);
  auto subtasks_r = *(*reference)->TaskSubtasks(testutil::kColourTask);
  for (bool monotonic : {false, true}) {
    SessionOptions options;
    options.monotonic = monotonic;
    // Five sessions at different depths of the episode, stepped together:
    // windows with 3, 2, 1 and 0 padding steps in one call.
    std::vector<std::unique_ptr<StreamSession>> sp, sr;
    for (int i = 0; i < 5; ++i) {
      sp.push_back(StreamSession::Create(*packed, subtasks_p, options));
      sr.push_back(StreamSession::Create(*reference, subtasks_r, options));
    }
    for (size_t t = 0; t < frames.size(); ++t) {
      std::vector<RewardModel::StreamStep> steps_p, steps_r;
      for (size_t i = 0; i < 5; ++i) {
        if (t < i) continue;  // session i starts i steps late
        steps_p.push_back({sp[i].get(), &frames[t - i]});
        steps_r.push_back({sr[i].get(), &frames[t - i]});
      }
      std::vector<absl::StatusOr<StepScore>> rp, rr;
      ASSERT_TRUE((*packed)->ScoreStreamSteps(steps_p, &rp).ok());
      ASSERT_TRUE((*reference)->ScoreStreamSteps(steps_r, &rr).ok());
      for (size_t i = 0; i < rp.size(); ++i) {
        ASSERT_TRUE(rp[i].ok() && rr[i].ok());
        EXPECT_NEAR(rp[i]->reward, rr[i]->reward, 1e-5) << "step " << t << " session " << i;
        EXPECT_EQ(rp[i]->subtask, rr[i]->subtask);
        for (size_t j = 0; j < rp[i]->similarity.size(); ++j) {
          EXPECT_NEAR(rp[i]->similarity[j], rr[i]->similarity[j], 1e-5);
        }
      }
    }
    for (int batch : {1, 4, 64}) {
      auto ep = (*packed)->ScoreEpisode(frames, *subtasks_p, batch, nullptr, options);
      auto er = (*reference)->ScoreEpisode(frames, *subtasks_r, batch, nullptr, options);
      ASSERT_TRUE(ep.ok() && er.ok());
      for (size_t t = 0; t < ep->size(); ++t) {
        EXPECT_NEAR((*ep)[t].reward, (*er)[t].reward, 1e-5) << "batch " << batch << " step " << t;
        EXPECT_EQ((*ep)[t].subtask, (*er)[t].subtask);
      }
    }
  }
}

TEST_F(PackedModelTest, LoadOptionsChooseThePrecision) {
  if (!FastForwardSupported()) GTEST_SKIP() << "neither AVX-512F nor AVX2 + FMA on this CPU";
  auto bf16 = RewardModel::Load(*model_dir_, {true, "bf16"});
  ASSERT_TRUE(bf16.ok()) << bf16.status();
  EXPECT_THAT((*bf16)->serving_forward(), ::testing::StartsWith("packed bf16 ("));
  // packed_forward = false keeps LibTorch's forward for fp32, even when named.
  auto off = RewardModel::Load(*model_dir_, {false, "fp32"});
  ASSERT_TRUE(off.ok()) << off.status();
  EXPECT_EQ((*off)->serving_forward(), "libtorch");
  // bf16 serves every batch size: the same rewards alone or batched.
  ColourDataOptions data;
  const std::vector<StepFrames> frames = testutil::ToSteps(MakeColourEpisode(data, 2).frames);
  auto subtasks = *(*bf16)->TaskSubtasks(testutil::kColourTask);
  auto one = (*bf16)->ScoreEpisode(frames, *subtasks, 1);
  auto many = (*bf16)->ScoreEpisode(frames, *subtasks, 64);
  ASSERT_TRUE(one.ok() && many.ok());
  for (size_t t = 0; t < one->size(); ++t) EXPECT_NEAR((*one)[t].reward, (*many)[t].reward, 1e-5);
  auto bad = RewardModel::Load(*model_dir_, {true, "fp8"});
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(PackedModelTest, WithoutAKernelSetFp32FallsBackAndBf16IsRefused) {
  SetFastForwardSupportedForTesting(false);
  auto fp32 = RewardModel::Load(*model_dir_);
  auto bf16 = RewardModel::Load(*model_dir_, {true, "bf16"});
  SetFastForwardSupportedForTesting(true);
  ASSERT_TRUE(fp32.ok()) << fp32.status();
  EXPECT_EQ((*fp32)->serving_forward(), "libtorch");
  EXPECT_EQ(bf16.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(bf16.status().message(), ::testing::HasSubstr("AVX2")) << bf16.status();
}

}  // namespace
}  // namespace reds
