// Frozen pre-trained encoder benchmark (not a test): a ViT-B/16-shaped
// TorchScript image tower with random weights (the shape of CLIP's: 16 x 16
// patches of a 224 x 224 frame, 12 blocks of width 768 and 12 heads, a 512
// output projection), written by this program, measured in one run:
//   - frames/s at batch 1 and 32 through the model's encoder path (resize of
//     a 64 x 64 frame to 224, CLIP normalisation, the tower, pooling) beside
//     the bare TorchScript forward on 224 x 224 input, and both against the
//     machine's fp32 matmul rate (torch::mm, same threads);
//   - memory per cached frame in the tokens and the pooled (cls) mode;
//   - training steps/s with the frame-feature cache and without it.
// Prints Markdown (docs/BENCHMARKS.md, "Frozen encoders", has the command and
// the results).
//
//   encoder_benchmark [--threads N] [--seconds S] [--train_steps N] [--forward 0 (skip frames/s)]
#include <torch/script.h>
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/dataset.h"
#include "model/internal/feature_cache.h"
#include "model/internal/networks.h"
#include "model/synthetic.h"
#include "model/trainer.h"
#include "tests/benchmarks/timing.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

using bench::Clock;
using bench::Seconds;
// Calls per second over at least `seconds` and 2 calls (a batch of 32 frames
// of the tower takes ~10 s here).
template <typename Fn>
double Rate(double seconds, Fn fn) {
  return bench::Rate(seconds, fn, /*min_calls=*/2);
}

constexpr int kWidth = 768, kHeads = 12, kLayers = 12, kPatch = 16, kInput = 224, kOut = 512;
constexpr int kTokens = (kInput / kPatch) * (kInput / kPatch) + 1;  // 197

// FLOPs of one frame through the tower (a multiply-add counts 2).
double TowerFlops() {
  const double t = kTokens, w = kWidth;
  const double patch = 2.0 * (kTokens - 1) * (3 * kPatch * kPatch) * w;
  const double block = 2.0 * t * w * (3 * w) + 2.0 * t * w * w + 2.0 * 2.0 * t * w * (4 * w) +
                       2.0 * 2.0 * t * t * w;  // qkv, out, MLP, scores and mix
  return patch + kLayers * block + 2.0 * t * w * kOut;
}

// The tower in TorchScript, its parameters random (scaled to keep
// activations finite). `tokens`: (N, 197, 512) every token projected (the
// recipe's all-token export), else (N, 512) the class token's.
std::string WriteTower(const std::string& path, bool tokens) {
  torch::manual_seed(1);
  auto rnd = [](std::vector<int64_t> shape, double scale) { return torch::randn(shape) * scale; };
  torch::jit::Module tower("ViTB16");
  tower.register_parameter("patch_w", rnd({kWidth, 3, kPatch, kPatch}, 0.02), false);
  tower.register_parameter("cls", rnd({1, 1, kWidth}, 0.02), false);
  tower.register_parameter("pos", rnd({kTokens, kWidth}, 0.02), false);
  tower.register_parameter("ln_pre_w", torch::ones({kWidth}), false);
  tower.register_parameter("ln_pre_b", torch::zeros({kWidth}), false);
  tower.register_parameter("ln_post_w", torch::ones({kWidth}), false);
  tower.register_parameter("ln_post_b", torch::zeros({kWidth}), false);
  tower.register_parameter("proj", rnd({kWidth, kOut}, 0.03), false);
  std::string calls;
  for (int l = 0; l < kLayers; ++l) {
    torch::jit::Module block(absl::StrCat("Block", l));
    block.register_parameter("ln1_w", torch::ones({kWidth}), false);
    block.register_parameter("ln1_b", torch::zeros({kWidth}), false);
    block.register_parameter("qkv_w", rnd({kWidth, 3 * kWidth}, 0.02), false);
    block.register_parameter("qkv_b", torch::zeros({3 * kWidth}), false);
    block.register_parameter("out_w", rnd({kWidth, kWidth}, 0.02), false);
    block.register_parameter("out_b", torch::zeros({kWidth}), false);
    block.register_parameter("ln2_w", torch::ones({kWidth}), false);
    block.register_parameter("ln2_b", torch::zeros({kWidth}), false);
    block.register_parameter("fc1_w", rnd({kWidth, 4 * kWidth}, 0.02), false);
    block.register_parameter("fc1_b", torch::zeros({4 * kWidth}), false);
    block.register_parameter("fc2_w", rnd({4 * kWidth, kWidth}, 0.02), false);
    block.register_parameter("fc2_b", torch::zeros({kWidth}), false);
    block.define(absl::StrFormat(R"JIT(
def forward(self, x):
    n = x.size(0)
    t = x.size(1)
    h = torch.layer_norm(x, [%1$d], self.ln1_w, self.ln1_b, 1e-5)
    qkv = (torch.matmul(h, self.qkv_w) + self.qkv_b).view([n, t, 3, %2$d, %3$d]).permute([2, 0, 3, 1, 4])
    a = torch.softmax(torch.matmul(qkv[0], qkv[1].transpose(-2, -1)) * %4$f, -1)
    o = torch.matmul(a, qkv[2]).transpose(1, 2).reshape([n, t, %1$d])
    x = x + torch.matmul(o, self.out_w) + self.out_b
    h = torch.layer_norm(x, [%1$d], self.ln2_w, self.ln2_b, 1e-5)
    h = torch.gelu(torch.matmul(h, self.fc1_w) + self.fc1_b)
    return x + torch.matmul(h, self.fc2_w) + self.fc2_b
)JIT",
                                 kWidth, kHeads, kWidth / kHeads, 1.0 / std::sqrt(kWidth / kHeads)));
    tower.register_module(absl::StrCat("b", l), block);
    absl::StrAppend(&calls, "    x = self.b", l, ".forward(x)\n");
  }
  tower.define(absl::StrFormat(R"JIT(
def forward(self, x):
    n = x.size(0)
    x = torch.conv2d(x, self.patch_w, None, [%1$d, %1$d]).flatten(2).transpose(1, 2)
    x = torch.cat([self.cls.expand([n, 1, %2$d]), x], 1) + self.pos
    x = torch.layer_norm(x, [%2$d], self.ln_pre_w, self.ln_pre_b, 1e-5)
%3$s    x = torch.layer_norm(x, [%2$d], self.ln_post_w, self.ln_post_b, 1e-5)
    return torch.matmul(x%4$s, self.proj)
)JIT",
                               kPatch, kWidth, calls, tokens ? "" : "[:, 0]"));
  tower.save(path);
  return path;
}

ArchitectureOptions Architecture(const std::string& tower, const std::string& pooling) {
  ArchitectureOptions arch;
  TrainOptions unused;
  CHECK(ApplyPreset("reference", &arch, &unused).ok());
  arch.frame_size = 64;
  arch.encoder = "torchscript";
  arch.encoder_path = tower;
  arch.encoder_input_size = kInput;
  arch.encoder_normalisation = "clip";
  arch.encoder_pooling = pooling;
  return arch;
}

double MatmulFlopsPerSecond(double seconds) {
  torch::NoGradGuard no_grad;
  const int64_t n = 1024;
  torch::Tensor a = torch::randn({n, n}), b = torch::randn({n, n}), c = torch::empty({n, n});
  const double rate = Rate(seconds, [&] { torch::mm_out(c, a, b); });
  return rate * 2.0 * n * n * n;
}

struct TrainRate {
  double first_step_s = 0;   // from the call to the end of step 1 (loading, first encodings)
  double steps_per_s = 0;    // steps 2 to N
  double total_s = 0;        // Train() as a whole (calibration included)
};

TrainRate TimeTraining(const Dataset& data, const ArchitectureOptions& arch, int steps, bool cache,
                       const std::string& out) {
  TrainOptions train;
  ArchitectureOptions unused;
  CHECK(ApplyPreset("reference", &unused, &train).ok());
  train.steps = steps;
  train.batch_size = 8;
  train.val_fraction = 0;
  train.log_every = 1;
  train.warmup_steps = 1;
  train.frozen_feature_cache_mb = cache ? 4096 : 0;
  std::vector<Clock::time_point> stamps;
  const auto start = Clock::now();
  auto result = Train(data, arch, train, InferenceOptions(), out,
                      [&](const TrainProgress&) { stamps.push_back(Clock::now()); });
  CHECK(result.ok()) << result.status();
  TrainRate rate;
  rate.total_s = Seconds(start);
  CHECK_GE(stamps.size(), 2u);
  rate.first_step_s = std::chrono::duration<double>(stamps[0] - start).count();
  rate.steps_per_s = (stamps.size() - 1) /
                     std::chrono::duration<double>(stamps.back() - stamps[0]).count();
  return rate;
}

int Main(int argc, char** argv) {
  int threads = 2, train_steps = 24, forward = 1;
  double seconds = 3;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--seconds")) seconds = std::atof(argv[i + 1]);
    if (!std::strcmp(argv[i], "--train_steps")) train_steps = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--forward")) forward = std::atoi(argv[i + 1]);
  }
  torch::set_num_threads(threads);
  const std::string dir =
      (fs::temp_directory_path() / absl::StrCat("reds_encoder_benchmark_", ::getpid())).string();
  fs::create_directories(dir);
  const std::string tokens_tower = WriteTower(dir + "/vit_b16_tokens.pt", true);
  const std::string pooled_tower = WriteTower(dir + "/vit_b16_pooled.pt", false);
  const double flops = TowerFlops();
  const double peak = MatmulFlopsPerSecond(seconds);
  std::printf("ViT-B/16-shaped tower, random weights: %.2f GFLOP per frame; %d threads; "
              "fp32 matmul (1024^3, torch::mm): %.1f GFLOP/s\n\n",
              flops / 1e9, threads, peak / 1e9);

  // Frames/s: ours (64 x 64 frame -> resize, normalise, tower, pooling)
  // beside the bare TorchScript forward on 224 x 224 input.
  std::printf("| output | batch | bare TorchScript frames/s | ours frames/s | ours / bare | "
              "ours GFLOP/s | of matmul rate |\n|---|---|---|---|---|---|---|\n");
  for (const auto& [tower, pooling] : {std::pair<std::string, std::string>{tokens_tower, "tokens"},
                                       {pooled_tower, "cls"}}) {
    if (!forward) break;
    auto net = BuildRedsNet(Architecture(tower, pooling));
    CHECK(net.ok()) << net.status();
    (*net)->eval();
    torch::jit::Module bare = torch::jit::load(tower);
    bare.eval();
    for (int batch : {1, 32}) {
      torch::NoGradGuard no_grad;
      torch::Tensor small = torch::rand({batch, 3, 64, 64});
      torch::Tensor big = torch::rand({batch, 3, kInput, kInput});
      const double bare_rate = Rate(seconds, [&] { bare.forward({big}); }) * batch;
      const double ours_rate = Rate(seconds, [&] { (*net)->EncoderFeatures(small); }) * batch;
      std::printf("| %s | %d | %.2f | %.2f | %.2f | %.1f | %.0f %% |\n",
                  pooling == "tokens" ? "all tokens (197 x 512)" : "pooled (512)", batch, bare_rate,
                  ours_rate, ours_rate / bare_rate, ours_rate * flops / 1e9,
                  100.0 * ours_rate * flops / peak);
      std::fflush(stdout);
    }
  }

  // Memory per cached frame, as the cache counts it.
  std::printf("\n| mode | features per frame | bytes per cached frame | frames in 4 GiB |\n"
              "|---|---|---|---|\n");
  for (const auto& [tower, pooling] : {std::pair<std::string, std::string>{tokens_tower, "tokens"},
                                       {pooled_tower, "cls"}}) {
    auto net = BuildRedsNet(Architecture(tower, pooling));
    CHECK(net.ok());
    (*net)->eval();
    FeatureCacheOptions options;
    options.width = (*net)->feature_width();
    auto cache = FrameFeatureCache::Create(options);
    CHECK(cache.ok());
    (*net)->SetFeatureCache(*cache);
    torch::NoGradGuard no_grad;
    (*net)->EncoderFeatures(torch::rand({4, 3, 64, 64}));
    const FeatureCacheStats s = (*cache)->stats();
    const double per_frame = static_cast<double>(s.memory_bytes) / s.memory_frames;
    std::printf("| %s | %lld | %.0f | %.0f |\n", pooling.c_str(),
                static_cast<long long>(options.width), per_frame, (4.0 * (1 << 30)) / per_frame);
  }

  // Training: 2 synthetic episodes of up to 36 steps (one camera, 64 x 64), batch
  // 8 windows of 4 frames, the reference network on the pooled tower.
  const std::string data_dir = dir + "/data";
  {
    SyntheticOptions o;
    o.episodes = 2;
    o.frame_size = 64;
    o.max_steps = 36;
    absl::Status written = WriteSyntheticDataset(data_dir, o);
    CHECK(written.ok()) << written;
  }
  auto data = Dataset::Open(data_dir);
  CHECK(data.ok());
  int64_t frames = 0;
  for (int i = 0; i < (*data)->num_episodes(); ++i) frames += (*data)->episode(i).info().num_steps;
  const ArchitectureOptions arch = Architecture(pooled_tower, "cls");
  const TrainRate cached = TimeTraining(**data, arch, train_steps, true, dir + "/m_cached");
  const TrainRate uncached =
      TimeTraining(**data, arch, std::max(3, train_steps / 6), false, dir + "/m_uncached");
  std::printf("\nTraining (%lld frames, batch 8 x window 4, pooled tower, reference network):\n\n"
              "| feature cache | start to step 1, s | steps/s (steps 2 to N) | steps/s ratio | whole run s |\n|---|---|---|---|---|\n"
              "| on (memory) | %.2f | %.2f | %.1fx | %.1f |\n| off | %.2f | %.3f | 1x | %.1f |\n",
              static_cast<long long>(frames), cached.first_step_s, cached.steps_per_s,
              cached.steps_per_s / uncached.steps_per_s, cached.total_s, uncached.first_step_s,
              uncached.steps_per_s, uncached.total_s);
  fs::remove_all(dir);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  google::InitGoogleLogging(argv[0]);
  FLAGS_minloglevel = 1;
  return reds::Main(argc, argv);
}
