// Tests for model/internal/networks.h: hashed text embeddings, sin-cos
// positions, the causal/padding masks of the temporal model, several cameras,
// TorchScript encoders (token handling, freezing) and gradient flow to every
// trainable parameter through the real forward pass and all three losses.
#include "model/internal/networks.h"

#include <ATen/autocast_mode.h>
#include <torch/script.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "gtest/gtest.h"
#include "model/internal/losses.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace F = torch::nn::functional;
using testutil::FreshTempDir;
using testutil::TinyArchitecture;

double Cosine(const std::vector<float>& a, const std::vector<float>& b) {
  double dot = 0, na = 0, nb = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    dot += static_cast<double>(a[i]) * b[i];
    na += static_cast<double>(a[i]) * a[i];
    nb += static_cast<double>(b[i]) * b[i];
  }
  return dot / std::sqrt(na * nb);
}

double Norm(const std::vector<float>& a) {
  double n = 0;
  for (float v : a) n += static_cast<double>(v) * v;
  return std::sqrt(n);
}

// Writes a TorchScript encoder: flattens the (N, 3, S, S) input and maps it
// with one registered weight to (N, tokens, width), or (N, width) when
// `tokens` is 0.
std::string WriteLinearEncoder(const std::string& dir, int input, int tokens, int width) {
  torch::manual_seed(11);
  const int out = std::max(1, tokens) * width;
  torch::jit::Module m("LinearEncoder");
  m.register_parameter("w", torch::randn({3 * input * input, out}) * 0.05, /*is_buffer=*/false);
  if (tokens == 0) {
    m.define(R"JIT(
def forward(self, x):
    return torch.matmul(x.flatten(1), self.w)
)JIT");
  } else {
    m.define(absl::StrFormat(R"JIT(
def forward(self, x):
    n = x.size(0)
    y = torch.matmul(x.flatten(1), self.w)
    return y.view([n, %d, %d])
)JIT",
                             tokens, width));
  }
  const std::string path = (std::filesystem::path(dir) / "encoder.pt").string();
  m.save(path);
  return path;
}

ArchitectureOptions TorchScriptArchitecture(const std::string& path, const std::string& pooling) {
  ArchitectureOptions a = TinyArchitecture(16);
  a.encoder = "torchscript";
  a.encoder_path = path;
  a.encoder_input_size = 16;
  a.encoder_normalisation = "none";
  a.encoder_pooling = pooling;
  return a;
}

RedsNet BuildOrDie(const ArchitectureOptions& a) {
  auto net = BuildRedsNet(a);
  CHECK(net.ok()) << net.status();
  return *net;
}

// ---------------------------------------------------------------------------
// Hashed text embeddings.

TEST(HashTextEmbeddingTest, DeterministicAndUnitNorm) {
  const std::string text = "a robot arm grabbing the door handle.";
  std::vector<float> a = HashTextEmbedding(text, 64);
  std::vector<float> b = HashTextEmbedding(text, 64);
  ASSERT_EQ(a.size(), 64u);
  EXPECT_EQ(a, b);
  EXPECT_NEAR(Norm(a), 1.0, 1e-5);
  EXPECT_NEAR(Norm(HashTextEmbedding("x", 512)), 1.0, 1e-5);
}

// FNV-1a 64, as the header promises (stable across runs and machines).
uint64_t Fnv1a(const std::string& s) {
  uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : s) {
    h ^= c;
    h *= 1099511628211ULL;
  }
  return h;
}

TEST(HashTextEmbeddingTest, SingleWordMatchesTheDocumentedFeatures) {
  // "Go": word unigram "w:go" (weight 1), no bigram, character trigrams of
  // "^go$": "c:^go" and "c:go$" (weight 0.5 each); signed by the top bit of
  // the hash, bucket hash % dim, then L2-normalised. Upper case is folded.
  const int dim = 32;
  std::vector<double> expected(dim, 0.0);
  auto add = [&](const std::string& f, double w) {
    const uint64_t h = Fnv1a(f);
    expected[h % dim] += ((h >> 63) ? -1.0 : 1.0) * w;
  };
  add("w:go", 1.0);
  add("c:^go", 0.5);
  add("c:go$", 0.5);
  double norm = 0;
  for (double v : expected) norm += v * v;
  norm = std::sqrt(norm);
  std::vector<float> got = HashTextEmbedding("Go", dim);
  for (int i = 0; i < dim; ++i) EXPECT_NEAR(got[i], expected[i] / norm, 1e-6) << i;
}

TEST(HashTextEmbeddingTest, SimilarInstructionsAreCloserThanUnrelatedOnes) {
  const int dim = 512;
  auto door = HashTextEmbedding("a robot arm grabbing the door handle.", dim);
  auto drawer = HashTextEmbedding("a robot arm grabbing the drawer handle.", dim);
  auto door_close = HashTextEmbedding("a robot arm closing a door to the green target point.", dim);
  auto door_open = HashTextEmbedding("a robot arm opening a door to the green target point.", dim);
  auto coffee = HashTextEmbedding("pour hot coffee into a mug", dim);
  EXPECT_GT(Cosine(door, drawer), Cosine(door, coffee));
  EXPECT_GT(Cosine(door, drawer), 0.5);
  EXPECT_GT(Cosine(door_close, door_open), Cosine(door_close, coffee));
  EXPECT_LT(Cosine(door, drawer), 0.999);  // still distinct
}

TEST(HashTextEmbeddingTest, UnseenWordsGetANonZeroEmbedding) {
  for (const std::string text : {"zxqv flurble", "Q", "grab the 7th widget!!"}) {
    EXPECT_NEAR(Norm(HashTextEmbedding(text, 64)), 1.0, 1e-5) << text;
  }
}

TEST(HashTextEmbeddingTest, NonAsciiTextGetsANonZeroEmbedding) {
  // Instructions may be in any language (UTF-8). Two different non-ASCII
  // instructions must neither vanish nor collapse onto the same embedding.
  auto a = HashTextEmbedding("ロボットアームがドアを開ける", 64);
  auto b = HashTextEmbedding("robotarm öffnet die Tür", 64);
  auto c = HashTextEmbedding("ロボットアームが引き出しを閉める", 64);
  EXPECT_NEAR(Norm(a), 1.0, 1e-5);
  EXPECT_NEAR(Norm(b), 1.0, 1e-5);
  EXPECT_NEAR(Norm(c), 1.0, 1e-5);
  EXPECT_NE(a, c);
}

TEST(HashTextEmbeddingTest, BatchedRowsEqualSingleCalls) {
  std::vector<std::string> texts = {"grab the cube", "push the cube", "hold it"};
  torch::Tensor all = HashTextEmbeddings(texts, 32);
  ASSERT_EQ(all.sizes(), (std::vector<int64_t>{3, 32}));
  for (int i = 0; i < 3; ++i) {
    std::vector<float> row(all[i].data_ptr<float>(), all[i].data_ptr<float>() + 32);
    EXPECT_EQ(row, HashTextEmbedding(texts[static_cast<size_t>(i)], 32));
  }
}

// ---------------------------------------------------------------------------
// Positions.

TEST(SinCosTest, OneDimensionalValues) {
  torch::Tensor p = SinCos1D(5, 8);
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{5, 8}));
  for (int pos = 0; pos < 5; ++pos) {
    for (int k = 0; k < 4; ++k) {
      const double w = std::pow(10000.0, -k / 4.0);
      EXPECT_NEAR(p[pos][k].item<double>(), std::sin(pos * w), 1e-5);
      EXPECT_NEAR(p[pos][4 + k].item<double>(), std::cos(pos * w), 1e-5);
    }
  }
  // Position 0: sin = 0, cos = 1.
  EXPECT_EQ(p[0].narrow(0, 0, 4).abs().sum().item<float>(), 0.0f);
}

TEST(SinCosTest, TwoDimensionalGridUsesRowsThenColumns) {
  const int g = 3, dim = 8;
  torch::Tensor p = SinCos2D(g, dim);
  ASSERT_EQ(p.sizes(), (std::vector<int64_t>{g * g, dim}));
  torch::Tensor one = SinCos1D(g, dim / 2);
  for (int r = 0; r < g; ++r) {
    for (int c = 0; c < g; ++c) {
      torch::Tensor expected = torch::cat({one[r], one[c]});
      EXPECT_TRUE(torch::allclose(p[r * g + c], expected)) << r << "," << c;
    }
  }
  // Widths that are not multiples of 4 are zero-padded to the full width.
  EXPECT_EQ(SinCos2D(2, 10).sizes(), (std::vector<int64_t>{4, 10}));
  EXPECT_EQ(SinCos2D(2, 6).sizes(), (std::vector<int64_t>{4, 6}));
}

// ---------------------------------------------------------------------------
// Temporal model masks.

class TemporalTest : public ::testing::Test {
 protected:
  RedsNet MakeNet(std::vector<std::string> cameras) {
    torch::manual_seed(5);
    ArchitectureOptions a = TinyArchitecture(16, std::move(cameras));
    a.layers = 2;
    RedsNet net = BuildOrDie(a);
    net->eval();
    return net;
  }
};

TEST_F(TemporalTest, OutputAtAPositionIgnoresLaterTokens) {
  RedsNet net = MakeNet({"front"});
  torch::NoGradGuard no_grad;
  const int64_t b = 2, k = 4, d = 32;
  torch::Tensor tokens = torch::randn({b, k, 1, d});
  torch::Tensor pad = torch::zeros({b, k}, torch::kBool);
  torch::Tensor out = net->Temporal(tokens, pad);
  ASSERT_EQ(out.sizes(), (std::vector<int64_t>{b, k, d}));
  for (int64_t i = 0; i + 1 < k; ++i) {
    torch::Tensor changed = tokens.clone();
    changed.narrow(1, i + 1, k - i - 1).copy_(torch::randn({b, k - i - 1, 1, d}));
    torch::Tensor out2 = net->Temporal(changed, pad);
    EXPECT_TRUE(torch::allclose(out.narrow(1, 0, i + 1), out2.narrow(1, 0, i + 1), 1e-5, 1e-6))
        << "position <= " << i;
    // The changed positions themselves do change (the check can fail).
    EXPECT_FALSE(torch::allclose(out.narrow(1, i + 1, 1), out2.narrow(1, i + 1, 1), 1e-3, 1e-3));
  }
  // And the last position sees earlier ones.
  torch::Tensor changed = tokens.clone();
  changed.narrow(1, 0, 1).copy_(torch::randn({b, 1, 1, d}));
  EXPECT_FALSE(torch::allclose(out.select(1, k - 1), net->Temporal(changed, pad).select(1, k - 1),
                               1e-3, 1e-3));
}

TEST_F(TemporalTest, PaddedStepsDoNotAffectRealPositions) {
  RedsNet net = MakeNet({"front"});
  torch::NoGradGuard no_grad;
  const int64_t b = 3, k = 4, d = 32;
  torch::Tensor tokens = torch::randn({b, k, 1, d});
  torch::Tensor pad = torch::zeros({b, k}, torch::kBool);
  pad.narrow(1, 0, 2).fill_(true);  // two left-padding steps
  torch::Tensor changed = tokens.clone();
  changed.narrow(1, 0, 2).copy_(torch::randn({b, 2, 1, d}) * 5);
  torch::Tensor out = net->Temporal(tokens, pad);
  torch::Tensor out2 = net->Temporal(changed, pad);
  EXPECT_TRUE(torch::allclose(out.narrow(1, 2, 2), out2.narrow(1, 2, 2), 1e-5, 1e-6));
  // Without the padding flags the same change is visible.
  torch::Tensor no_pad = torch::zeros({b, k}, torch::kBool);
  EXPECT_FALSE(torch::allclose(net->Temporal(tokens, no_pad).narrow(1, 2, 2),
                               net->Temporal(changed, no_pad).narrow(1, 2, 2), 1e-3, 1e-3));
}

TEST_F(TemporalTest, SeveralCamerasGiveKTimesCTokensInCausalOrder) {
  RedsNet net = MakeNet({"front", "wrist"});
  torch::NoGradGuard no_grad;
  const int64_t b = 2, k = 4, c = 2, d = 32;
  torch::Tensor tokens = torch::randn({b, k, c, d});
  torch::Tensor pad = torch::zeros({b, k}, torch::kBool);
  torch::Tensor out = net->Temporal(tokens, pad);
  ASSERT_EQ(out.sizes(), (std::vector<int64_t>{b, k * c, d}));
  // Sequence [front_0, wrist_0, front_1, wrist_1, ...]: changing wrist_1
  // (position 3) leaves positions 0..2 alone and changes 3.
  torch::Tensor changed = tokens.clone();
  changed.select(1, 1).select(1, 1).copy_(torch::randn({b, d}));
  torch::Tensor out2 = net->Temporal(changed, pad);
  EXPECT_TRUE(torch::allclose(out.narrow(1, 0, 3), out2.narrow(1, 0, 3), 1e-5, 1e-6));
  EXPECT_FALSE(torch::allclose(out.narrow(1, 3, 1), out2.narrow(1, 3, 1), 1e-3, 1e-3));
  // Learned camera tokens: identical frame tokens for both cameras still
  // give different outputs at the two positions of step 0.
  torch::Tensor same = torch::randn({b, k, 1, d}).expand({b, k, c, d}).contiguous();
  torch::Tensor out3 = net->Temporal(same, pad);
  EXPECT_FALSE(torch::allclose(out3.select(1, 0), out3.select(1, 1), 1e-4, 1e-4));
  // Padding is per step: both cameras of a padded step are masked.
  torch::Tensor pad1 = torch::zeros({b, k}, torch::kBool);
  pad1.narrow(1, 0, 1).fill_(true);
  torch::Tensor changed0 = tokens.clone();
  changed0.narrow(1, 0, 1).copy_(torch::randn({b, 1, c, d}));
  EXPECT_TRUE(torch::allclose(net->Temporal(tokens, pad1).narrow(1, 2, 6),
                              net->Temporal(changed0, pad1).narrow(1, 2, 6), 1e-5, 1e-6));
}

TEST_F(TemporalTest, WithoutTransformerEachPositionIsIndependent) {
  ArchitectureOptions a = TinyArchitecture();
  a.use_transformer = false;
  RedsNet net = BuildOrDie(a);
  net->eval();
  torch::NoGradGuard no_grad;
  torch::Tensor tokens = torch::randn({2, 4, 1, 32});
  torch::Tensor pad = torch::zeros({2, 4}, torch::kBool);
  torch::Tensor out = net->Temporal(tokens, pad);
  ASSERT_EQ(out.sizes(), (std::vector<int64_t>{2, 4, 32}));
  torch::Tensor changed = tokens.clone();
  changed.narrow(1, 0, 3).copy_(torch::randn({2, 3, 1, 32}));
  EXPECT_TRUE(torch::allclose(out.select(1, 3), net->Temporal(changed, pad).select(1, 3), 1e-5, 1e-6));
}

// ---------------------------------------------------------------------------
// Frame encoders.

TEST(FramesToTensorTest, RgbOrderAndScale) {
  cv::Mat m(2, 3, CV_8UC3, cv::Scalar(255, 0, 51));
  m.at<cv::Vec3b>(1, 2) = cv::Vec3b(0, 102, 255);
  torch::Tensor t = FramesToTensor({m, m});
  ASSERT_EQ(t.sizes(), (std::vector<int64_t>{2, 3, 2, 3}));
  EXPECT_FLOAT_EQ(t[0][0][0][0].item<float>(), 1.0f);
  EXPECT_FLOAT_EQ(t[0][1][0][0].item<float>(), 0.0f);
  EXPECT_FLOAT_EQ(t[1][2][0][0].item<float>(), 0.2f);
  EXPECT_FLOAT_EQ(t[1][0][1][2].item<float>(), 0.0f);
  EXPECT_FLOAT_EQ(t[1][1][1][2].item<float>(), 0.4f);
  EXPECT_FLOAT_EQ(t[1][2][1][2].item<float>(), 1.0f);
}

TEST(TorchScriptEncoderTest, TokenOutputIsFlattenedWithPatchPositions) {
  const std::string dir = FreshTempDir("ts_tokens");
  // (N, 1 + 2*2, 8): a CLS token and a 2x2 patch grid.
  const std::string path = WriteLinearEncoder(dir, 16, 5, 8);
  torch::Tensor frames = torch::rand({3, 3, 16, 16});
  for (const std::string pooling : {"tokens", "cls", "mean"}) {
    RedsNet net = BuildOrDie(TorchScriptArchitecture(path, pooling));
    torch::NoGradGuard no_grad;
    EXPECT_EQ(net->encoder().tokens(), 5);
    EXPECT_EQ(net->encoder().width(), 8);
    torch::Tensor tokens = net->encoder().forward(frames);  // (3, 5, 8)
    ASSERT_EQ(tokens.sizes(), (std::vector<int64_t>{3, 5, 8}));
    auto params = net->named_parameters();
    torch::Tensor w = params["project.weight"], bias = params["project.bias"];
    torch::Tensor input;
    if (pooling == "tokens") {
      input = torch::cat({tokens.narrow(1, 0, 1), tokens.narrow(1, 1, 4) + SinCos2D(2, 8)}, 1)
                  .flatten(1);  // (3, 40)
      EXPECT_EQ(w.size(1), 40);
    } else if (pooling == "cls") {
      input = tokens.select(1, 0);
      EXPECT_EQ(w.size(1), 8);
    } else {
      input = tokens.mean(1);
      EXPECT_EQ(w.size(1), 8);
    }
    torch::Tensor expected = F::linear(input, w, bias);
    torch::Tensor got = net->EncodeFrames(frames);
    ASSERT_EQ(got.sizes(), (std::vector<int64_t>{3, 32}));
    EXPECT_TRUE(torch::allclose(got, expected, 1e-5, 1e-6)) << pooling;
  }
}

TEST(TorchScriptEncoderTest, PooledOutputIsOneToken) {
  const std::string dir = FreshTempDir("ts_pooled");
  const std::string path = WriteLinearEncoder(dir, 16, /*tokens=*/0, 12);
  RedsNet net = BuildOrDie(TorchScriptArchitecture(path, "tokens"));
  EXPECT_EQ(net->encoder().tokens(), 1);
  EXPECT_EQ(net->encoder().width(), 12);
  EXPECT_EQ(net->named_parameters()["project.weight"].size(1), 12);
  torch::NoGradGuard no_grad;
  EXPECT_EQ(net->EncodeFrames(torch::rand({2, 3, 16, 16})).sizes(), (std::vector<int64_t>{2, 32}));
}

// Inside a bf16 autocast (a bf16 training step) the frozen tower still runs
// in fp32: its features are an fp32 pass's, bit for bit, while the trainable
// projection after it runs in bfloat16; the scope restores autocast after.
TEST(TorchScriptEncoderTest, AFrozenTowerStaysFp32InsideABf16Autocast) {
  const std::string dir = FreshTempDir("ts_autocast");
  const std::string path = WriteLinearEncoder(dir, 16, /*tokens=*/0, 12);
  RedsNet net = BuildOrDie(TorchScriptArchitecture(path, "tokens"));
  torch::NoGradGuard no_grad;
  torch::Tensor frames = torch::rand({2, 3, 16, 16});
  const torch::Tensor fp32 = net->EncoderFeatures(frames);
  torch::Tensor features, projected;
  {
    CpuAutocast bf16(/*enabled=*/true);
    features = net->EncoderFeatures(frames);
    projected = net->EncodeFrames(frames);
    EXPECT_TRUE(at::autocast::is_cpu_enabled());
  }
  EXPECT_FALSE(at::autocast::is_cpu_enabled());
  EXPECT_EQ(features.scalar_type(), torch::kFloat);
  EXPECT_TRUE(torch::equal(features, fp32));
  EXPECT_EQ(projected.scalar_type(), torch::kBFloat16);
}

TEST(TorchScriptEncoderTest, FramesAreResizedToTheInputSize) {
  const std::string dir = FreshTempDir("ts_resize");
  const std::string path = WriteLinearEncoder(dir, 8, 0, 4);  // expects 8x8 inputs
  ArchitectureOptions a = TorchScriptArchitecture(path, "tokens");
  a.encoder_input_size = 8;
  a.encoder_normalisation = "clip";
  RedsNet net = BuildOrDie(a);
  torch::NoGradGuard no_grad;
  EXPECT_EQ(net->EncodeFrames(torch::rand({2, 3, 16, 16})).sizes(), (std::vector<int64_t>{2, 32}));
}

TEST(BuildRedsNetTest, BadTorchScriptEncoderIsInvalidArgument) {
  const std::string dir = FreshTempDir("ts_bad");
  ArchitectureOptions a = TorchScriptArchitecture((std::filesystem::path(dir) / "nope.pt").string(), "tokens");
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
  // A file that is not TorchScript.
  const std::string garbage = (std::filesystem::path(dir) / "garbage.pt").string();
  std::ofstream(garbage) << "this is not a zip archive";
  a.encoder_path = garbage;
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
  // An encoder whose output is 4-D.
  torch::jit::Module m("Identity");
  m.define("def forward(self, x):\n    return x\n");
  const std::string identity = (std::filesystem::path(dir) / "identity.pt").string();
  m.save(identity);
  a.encoder_path = identity;
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
  // The override wins over options.encoder_path.
  const std::string good = WriteLinearEncoder(dir, 16, 0, 4);
  // An input size the tower does not take (it maps 16 x 16 frames): the
  // error says which size was tried.
  a.encoder_path = good;
  a.encoder_input_size = 24;
  absl::Status wrong_size = BuildRedsNet(a).status();
  EXPECT_EQ(wrong_size.code(), absl::StatusCode::kInvalidArgument) << wrong_size;
  EXPECT_NE(wrong_size.message().find("encoder_input_size 24"), std::string::npos) << wrong_size;
  a.encoder_input_size = 16;
  a.encoder_path = identity;
  EXPECT_TRUE(BuildRedsNet(a, good).ok());
  // No path at all fails validation.
  a.encoder_path.clear();
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(BuildRedsNetTest, InvalidArchitectureIsInvalidArgument) {
  ArchitectureOptions a = TinyArchitecture();
  a.text_dim = 0;
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
  a = TinyArchitecture();
  a.heads = 3;
  EXPECT_EQ(BuildRedsNet(a).status().code(), absl::StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------------------------
// Gradient flow through the whole network.

// One combined REDS loss through the real forward: EPIC + progressive +
// contrastive on windows of random frames.
torch::Tensor CombinedLoss(RedsNet& net) {
  const int64_t b = 6, k = 4, c = static_cast<int64_t>(net->options().cameras.size());
  torch::Tensor frames = torch::rand({b * k * c, 3, 16, 16});
  torch::Tensor tokens = net->EncodeFrames(frames).view({b, k, c, -1});
  torch::Tensor pad = torch::zeros({b, k}, torch::kBool);
  pad[0][0] = true;
  torch::Tensor temporal = net->Temporal(tokens, pad);                       // (B, L, D)
  torch::Tensor text = HashTextEmbeddings(testutil::ColourInstructions(), 32);
  torch::Tensor z_all = net->SubtaskEmbeddings(text);                        // (3, D)
  torch::Tensor labels = torch::tensor({0, 1, 2, 1, 2, 0}, torch::kInt64);
  torch::Tensor z = z_all.index_select(0, labels);
  torch::Tensor reward = net->Reward(temporal, z);                           // (B)
  torch::Tensor truth = (labels + 1).to(torch::kFloat32);
  torch::Tensor epic = EpicLoss(reward.narrow(0, 0, 3), reward.narrow(0, 3, 3).view({3, 1}),
                                truth.narrow(0, 0, 3), truth.narrow(0, 3, 3).view({3, 1}));
  // A large epsilon keeps the hinge active whatever the initial rewards.
  torch::Tensor prog = ProgressiveLoss(reward.narrow(0, 0, 3), reward.narrow(0, 3, 3), 10.0, true);
  torch::Tensor v = RedsNetImpl::LastStep(temporal);
  torch::Tensor cont = SupConLoss(torch::cat({v, z}, 0), torch::cat({labels, labels}, 0), 0.1);
  return epic + prog + cont;
}

void ExpectEveryTrainableParameterGetsAGradient(RedsNet& net) {
  net->train();
  net->zero_grad();
  torch::Tensor loss = CombinedLoss(net);
  ASSERT_TRUE(std::isfinite(loss.item<double>()));
  loss.backward();
  std::vector<torch::Tensor> trainable = net->TrainableParameters();
  ASSERT_FALSE(trainable.empty());
  for (const auto& item : net->named_parameters()) {
    const torch::Tensor& p = item.value();
    ASSERT_TRUE(p.requires_grad()) << item.key();
    ASSERT_TRUE(p.grad().defined()) << item.key() << " got no gradient";
    EXPECT_TRUE(torch::isfinite(p.grad()).all().item<bool>()) << item.key();
    if (item.key() == "head.2.bias") {
      // The reward head's output bias shifts every reward equally; EPIC
      // (Pearson), the progressive hinge (a difference) and the contrastive
      // term (no reward) are all shift-invariant, so its gradient is 0.
      EXPECT_LT(p.grad().abs().sum().item<double>(), 1e-6) << item.key();
      continue;
    }
    EXPECT_GT(p.grad().abs().sum().item<double>(), 0.0) << item.key() << " has a zero gradient";
  }
  EXPECT_EQ(trainable.size(), net->parameters().size());
  for (const auto& item : net->named_buffers()) {
    EXPECT_FALSE(item.value().requires_grad()) << item.key();
  }
}

TEST(GradientFlowTest, ConvNetTrainsEveryParameterIncludingTheEncoder) {
  torch::manual_seed(7);
  RedsNet net = BuildOrDie(TinyArchitecture(16, {"front", "wrist"}));
  ExpectEveryTrainableParameterGetsAGradient(net);
  int encoder_params = 0;
  for (const auto& item : net->named_parameters()) {
    if (item.key().rfind("encoder.", 0) == 0) ++encoder_params;
  }
  EXPECT_EQ(encoder_params, 4);  // two convs: weight + bias each
}

TEST(GradientFlowTest, TorchScriptEncoderStaysFrozen) {
  const std::string dir = FreshTempDir("ts_grad");
  const std::string path = WriteLinearEncoder(dir, 16, 5, 8);
  torch::manual_seed(8);
  RedsNet net = BuildOrDie(TorchScriptArchitecture(path, "tokens"));
  EXPECT_TRUE(net->encoder().frozen());
  // No encoder parameter is part of the module tree, so none is trainable.
  for (const auto& item : net->named_parameters()) {
    EXPECT_NE(item.key().rfind("encoder.", 0), 0u) << item.key();
  }
  ExpectEveryTrainableParameterGetsAGradient(net);
  // The encoder output carries no graph, and even an optimiser over every
  // parameter of the net leaves the encoder unchanged.
  torch::Tensor frames = torch::rand({2, 3, 16, 16});
  torch::Tensor before = net->encoder().forward(frames);
  EXPECT_FALSE(before.requires_grad());
  torch::optim::SGD sgd(net->parameters(), torch::optim::SGDOptions(10.0));
  net->zero_grad();
  CombinedLoss(net).backward();
  sgd.step();
  EXPECT_TRUE(torch::equal(before, net->encoder().forward(frames)));
}

// ---------------------------------------------------------------------------
// Weights files.

TEST(WeightsTest, SaveAndLoadRoundTrip) {
  const std::string dir = FreshTempDir("weights");
  const std::string path = (std::filesystem::path(dir) / "w.pt").string();
  torch::manual_seed(1);
  RedsNet a = BuildOrDie(TinyArchitecture());
  ASSERT_TRUE(SaveWeights(a, path).ok());
  torch::manual_seed(2);
  RedsNet b = BuildOrDie(TinyArchitecture());
  ASSERT_FALSE(torch::equal(a->parameters()[0], b->parameters()[0]));
  ASSERT_TRUE(LoadWeights(b, path).ok());
  auto pa = a->parameters(), pb = b->parameters();
  ASSERT_EQ(pa.size(), pb.size());
  for (size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(torch::equal(pa[i], pb[i])) << i;
}

TEST(WeightsTest, GarbageOrMismatchedWeightsAreDataLoss) {
  const std::string dir = FreshTempDir("weights_bad");
  const std::string garbage = (std::filesystem::path(dir) / "garbage.pt").string();
  std::ofstream(garbage) << "not weights";
  RedsNet net = BuildOrDie(TinyArchitecture());
  EXPECT_EQ(LoadWeights(net, garbage).code(), absl::StatusCode::kDataLoss);
  // Weights of another shape.
  ArchitectureOptions wide = TinyArchitecture();
  wide.embed_dim = wide.text_dim = 64;
  RedsNet other = BuildOrDie(wide);
  const std::string path = (std::filesystem::path(dir) / "wide.pt").string();
  ASSERT_TRUE(SaveWeights(other, path).ok());
  EXPECT_EQ(LoadWeights(net, path).code(), absl::StatusCode::kDataLoss);
}

}  // namespace
}  // namespace reds
