// Model-library benchmark (not a test): training steps per second, scored
// windows per second at batch 1 / 32 / 256, stream steps per second, each
// beside what this machine allows, measured in the same run:
//   - matrix-multiply FLOP/s (torch::mm, fp32, the same thread count) for the
//     model's FLOPs;
//   - memory bandwidth (a triad over arrays far larger than the caches) for
//     the weight bytes a batch-1 window must read.
// Prints a Markdown table (docs/BENCHMARKS.md has the command and results).
//
//   model_benchmark [--threads N] [--preset paper|reference] [--seconds S] [--forwards_only 1]
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/artefact.h"
#include "model/confidence.h"
#include "model/dataset.h"
#include "model/internal/model_io.h"
#include "model/internal/networks.h"
#include "model/reward_model.h"
#include "model/runtime.h"
#include "model/synthetic.h"
#include "model/trainer.h"
#include "tests/benchmarks/timing.h"

namespace reds {
namespace {

// The synthetic task with no calibration.
TaskInfo SyntheticTask() {
  TaskInfo task;
  task.name = "synthetic_push";
  task.instructions = SyntheticInstructions();
  return task;
}

using bench::Clock;
using bench::Rate;
using bench::Seconds;

double MatmulFlops(int n, double seconds) {
  torch::Tensor a = torch::rand({n, n}), b = torch::rand({n, n});
  const double rate = Rate(seconds, [&] { torch::mm(a, b); });
  return rate * 2.0 * n * n * n;
}

double TriadBandwidth(double seconds) {
  const int64_t n = 32 << 20;  // 3 x 128 MiB
  torch::Tensor a = torch::empty({n}), b = torch::rand({n}), c = torch::rand({n});
  const double rate = Rate(seconds, [&] { torch::add_out(a, b, c, 3.0); });
  return rate * 3.0 * n * sizeof(float);
}

// Forward FLOPs of the network, counted from the architecture (multiply-adds
// x 2; element-wise work ignored).
struct Flops {
  double encoder_per_frame = 0;   // conv layers + projection
  double temporal_per_window = 0; // transformer over K*C tokens + head
  int64_t parameters = 0;
  int64_t temporal_parameters = 0;  // weights read per window (all but the encoder)
};

Flops CountFlops(const ArchitectureOptions& a, RedsNet& net) {
  Flops f;
  int in = 3, size = a.frame_size;
  for (int c : a.conv_channels) {
    size = (size + 1) / 2;
    f.encoder_per_frame += 2.0 * size * size * c * in * 9;
    in = c;
  }
  const double d = a.embed_dim;
  f.encoder_per_frame += 2.0 * in * size * size * d;
  const double l = a.window * a.cameras.size();
  const double per_layer = 2.0 * l * (4 * d * d + 2 * a.ff_mult * d * d) + 2.0 * 2 * l * l * d;
  f.temporal_per_window = a.layers * per_layer + 2.0 * ((l * d + d) * a.head_hidden + a.head_hidden);
  for (const auto& p : net->named_parameters()) {
    f.parameters += p.value().numel();
    if (p.key().rfind("encoder.", 0) != 0 && p.key().rfind("project.", 0) != 0) {
      f.temporal_parameters += p.value().numel();
    }
  }
  return f;
}

std::vector<StepFrames> RandomEpisode(const ArchitectureOptions& a, int steps) {
  std::vector<StepFrames> frames(static_cast<size_t>(steps));
  cv::RNG rng(1);
  for (auto& step : frames) {
    for (size_t c = 0; c < a.cameras.size(); ++c) {
      cv::Mat m(a.frame_size, a.frame_size, CV_8UC3);
      rng.fill(m, cv::RNG::UNIFORM, 0, 255);
      step.push_back(m);
    }
  }
  return frames;
}

// The serving forwards side by side on one model: LibTorch's (the training
// forward), the packed one with fp32 weights and with bf16 weights
// (model/internal/fast_forward.h). Per stream step: time, the bound set by
// reading the temporal weights once at the measured triad bandwidth, and the
// split between the frame encoder and the rest; then stream steps of 8 and 32
// sessions and ScoreEpisode at batch 1, 32, 256; and how far each forward's
// rewards are from LibTorch's on the same 64-step episode.
void ForwardRows(const std::string& model_dir, const Flops& flops, double bandwidth, double peak,
                 double seconds, const std::vector<StepFrames>& episode) {
  struct Variant {
    const char* name;
    LoadOptions options;
  };
  std::vector<Variant> variants = {{"libtorch", {false, ""}},
                                   {"packed fp32", {true, "fp32"}},
                                   {"packed bf16", {true, "bf16"}}};
  const double weight_bytes = flops.temporal_parameters * 4.0;
  std::printf("### Serving forwards (same model, same run)\n\n");
  std::printf("| forward | stream step | steps/s | encoder | rest | fp32 weight-read bound | time / bound |"
              " 8 sessions | 32 sessions | ScoreEpisode b1 | b32 | b256 | max abs reward diff vs libtorch |\n"
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  std::vector<float> reference;
  const double bound_ms = weight_bytes / bandwidth * 1e3;
  for (const Variant& v : variants) {
    auto loaded = RewardModel::Load(model_dir, v.options);
    if (!loaded.ok()) {
      std::printf("| %s | not available: %s |\n", v.name, std::string(loaded.status().message()).c_str());
      continue;
    }
    std::shared_ptr<const RewardModel> model = *loaded;
    auto subtasks = *model->TaskSubtasks("synthetic_push");
    // Accuracy: one 64-step episode streamed step by step.
    std::vector<float> rewards;
    {
      auto session = StreamSession::Create(model, subtasks);
      for (int t = 0; t < 64; ++t) rewards.push_back(session->Step(episode[static_cast<size_t>(t)])->reward);
    }
    if (reference.empty()) reference = rewards;
    double diff = 0;
    for (size_t i = 0; i < rewards.size(); ++i) diff = std::max(diff, std::abs(double(rewards[i]) - reference[i]));
    auto session = StreamSession::Create(model, subtasks);
    size_t t = 0;
    ScoreTiming timing;
    int timed = 0;
    const double rate = Rate(seconds, [&] {
      std::vector<RewardModel::StreamStep> steps = {{session.get(), &episode[t++ % episode.size()]}};
      std::vector<absl::StatusOr<StepScore>> results;
      CHECK(model->ScoreStreamSteps(steps, &results, &timing).ok());
      ++timed;
    });
    auto sessions_rate = [&](int n) {
      std::vector<std::unique_ptr<StreamSession>> sessions;
      for (int i = 0; i < n; ++i) sessions.push_back(StreamSession::Create(model, subtasks));
      std::vector<RewardModel::StreamStep> steps;
      for (int i = 0; i < n; ++i) steps.push_back({sessions[static_cast<size_t>(i)].get(), &episode[static_cast<size_t>(i)]});
      std::vector<absl::StatusOr<StepScore>> results;
      return n * Rate(seconds, [&] { CHECK(model->ScoreStreamSteps(steps, &results).ok()); });
    };
    const double s8 = sessions_rate(8), s32 = sessions_rate(32);
    double episode_rate[3];
    const int batches[3] = {1, 32, 256};
    for (int i = 0; i < 3; ++i) {
      const int steps = batches[i] == 1 ? 32 : 256;
      std::vector<StepFrames> part(episode.begin(), episode.begin() + steps);
      episode_rate[i] = steps * Rate(seconds, [&] { CHECK(model->ScoreEpisode(part, *subtasks, batches[i]).ok()); });
    }
    const double step_ms = 1e3 / rate;
    std::printf("| %s | %.3f ms | %.0f | %.3f ms | %.3f ms | %.3f ms | %.2f | %.0f steps/s | %.0f steps/s |"
                " %.0f windows/s | %.0f | %.0f | %.1e |\n",
                v.name, step_ms, rate, timing.encode_ms / timed, timing.temporal_ms / timed, bound_ms,
                step_ms / bound_ms, s8, s32, episode_rate[0], episode_rate[1], episode_rate[2], diff);
  }
  const double window_flops = flops.temporal_per_window + flops.encoder_per_frame;
  std::printf("\n(one window = %.1f MFLOP; at the measured %.1f GFLOP/s peak a batched window needs at"
              " least %.3f ms, i.e. at most %.0f windows/s)\n\n",
              window_flops / 1e6, peak / 1e9, window_flops / peak * 1e3, peak / window_flops);
}

// The confidence signal's cost (model/confidence.h): the same weights with and
// without confidence references (256 per subtask, the trainer's default),
// stream steps of one session measured in alternation, three rounds each.
void ConfidenceRows(ModelManifest manifest, const std::string& tmp, double seconds,
                    const std::vector<StepFrames>& episode) {
  std::mt19937_64 rng(3);
  std::normal_distribution<float> normal;
  ConfidenceFitTask task;
  task.task = manifest.tasks[0].name;
  task.num_subtasks = static_cast<int>(manifest.tasks[0].instructions.size());
  for (int i = 0; i < 320 * task.num_subtasks; ++i) {
    std::vector<float> v(static_cast<size_t>(manifest.architecture.embed_dim));
    for (float& x : v) x = normal(rng);
    (i % 5 == 4 ? task.held_out : task.fit).push_back(v);
    (i % 5 == 4 ? task.held_out_subtasks : task.fit_labels).push_back(i % task.num_subtasks);
  }
  auto confidence = FitConfidence({task}, ConfidenceOptions());
  CHECK(confidence.ok()) << confidence.status();
  manifest.confidence = std::make_shared<const ConfidenceModel>(*std::move(confidence));
  CHECK(WriteInitialModel(manifest, 1, tmp + "/model_confidence").ok());
  std::shared_ptr<const RewardModel> models[2] = {*RewardModel::Load(tmp + "/model"),
                                                  *RewardModel::Load(tmp + "/model_confidence")};
  std::vector<double> rates[2];
  for (int round = 0; round < 3; ++round) {
    for (int i = 0; i < 2; ++i) {
      auto subtasks = *models[i]->TaskSubtasks(task.task);
      auto session = StreamSession::Create(models[i], subtasks);
      size_t t = 0;
      rates[i].push_back(Rate(seconds / 2, [&] { CHECK(session->Step(episode[t++ % episode.size()]).ok()); }));
    }
  }
  for (auto& r : rates) std::sort(r.begin(), r.end());
  const int refs = ConfidenceOptions().references;
  // The signal alone: one window's novelty and confidence.
  const ConfidenceModel& model = *manifest.confidence;
  std::vector<float> v(static_cast<size_t>(model.dim()));
  for (float& x : v) x = normal(rng);
  double sink = 0;
  const double per_second = Rate(seconds / 2, [&] {
    for (int i = 0; i < 100; ++i) sink += model.Confidence(0, model.Novelty(0, i % 3, v.data()));
  }) * 100;
  CHECK(std::isfinite(sink));
  std::printf("### Confidence signal (same weights, stream step of one session, median of 3 alternating rounds)\n\n"
              "| model | steps/s | step time | ratio |\n|---|---|---|---|\n"
              "| without confidence references | %.0f | %.3f ms | 1 |\n"
              "| with %d references per subtask | %.0f | %.3f ms | %.3f |\n\n"
              "The signal alone (novelty against %d references of width %d, then confidence): "
              "%.1f us per window, %.2f %% of the step without it.\n\n",
              rates[0][1], 1e3 / rates[0][1], refs, rates[1][1], 1e3 / rates[1][1],
              rates[0][1] / rates[1][1], refs, model.dim(), 1e6 / per_second,
              100.0 * (1e6 / per_second) / (1e6 / rates[0][1]));
}

// One and two cameras side by side, same run: a stream step, ScoreEpisode at
// batch 32 and training (batch 32, canonical pool 64: the quick preset's
// estimator) on a two-camera synthetic dataset. Two cameras double the
// frames per step and the transformer's tokens; they should cost at most
// about twice one camera.
void CameraRows(const std::string& preset, double seconds, const std::string& tmp) {
  SyntheticOptions data_options;
  data_options.episodes = 12;
  data_options.two_cameras = true;
  CHECK(WriteSyntheticDataset(tmp + "/data2", data_options).ok());
  auto data = *Dataset::Open(tmp + "/data2");
  std::printf("\n| cameras | stream, 1 session | ScoreEpisode, batch 32 | training, batch 32, pool 64 | frames/step (training) |\n"
              "|---|---|---|---|---|\n");
  double base_stream = 0, base_score = 0, base_train = 0;
  for (const std::vector<std::string>& cameras :
       {std::vector<std::string>{"front"}, std::vector<std::string>{"front", "wrist"}}) {
    ArchitectureOptions arch;
    if (preset == "reference") {
      arch.layers = 1;
      arch.heads = 4;
    }
    arch.cameras = cameras;
    ModelManifest manifest;
    manifest.architecture = arch;
    manifest.tasks.push_back(SyntheticTask());
    const std::string dir = tmp + "/model_c" + std::to_string(cameras.size());
    CHECK(WriteInitialModel(manifest, 1, dir).ok());
    auto model = *RewardModel::Load(dir);
    auto subtasks = *model->TaskSubtasks("synthetic_push");
    const std::vector<StepFrames> episode = RandomEpisode(arch, 64);
    auto session = StreamSession::Create(model, subtasks);
    size_t t = 0;
    const double stream = Rate(seconds, [&] { CHECK(session->Step(episode[t++ % episode.size()]).ok()); });
    const double calls = Rate(seconds, [&] { CHECK(model->ScoreEpisode(episode, *subtasks, 32).ok()); });
    const double score = calls * static_cast<double>(episode.size());
    TrainOptions train;
    train.steps = 40;
    train.batch_size = 32;
    train.canonical_pool = 64;
    train.val_fraction = 0;
    train.log_every = 20;
    train.threads = torch::get_num_threads();
    double rate = 0, frames = 0;
    auto progress = [&](const TrainProgress& p) {
      rate = p.steps_per_second;  // steps 21-40, after warm-up
      frames = p.frames;
    };
    CHECK(Train(*data, arch, train, InferenceOptions(), tmp + "/trained_c", progress).ok());
    if (cameras.size() == 1) {
      base_stream = stream;
      base_score = score;
      base_train = rate;
      std::printf("| 1 | %.0f steps/s | %.0f windows/s | %.2f steps/s | %.0f |\n", stream, score, rate, frames);
    } else {
      std::printf("| 2 | %.0f steps/s (%.2fx the time) | %.0f windows/s (%.2fx) | %.2f steps/s (%.2fx) | %.0f |\n",
                  stream, base_stream / stream, score, base_score / score, rate, base_train / rate, frames);
    }
  }
}

// Where batched scoring's time goes, on the path ScoreEpisode runs: at the
// batch sizes of the target, the whole call's windows/s against the
// matmul peak of the same run, split by its own ScoreTiming into the encoder
// (every new frame) and the rest (windows gathered, transformer, head,
// similarity), each part's FLOP rate against the peak. The reference row is
// LibTorch's transformer + head alone on one forward of 32 windows, the widest
// forward ScoreEpisode runs in fp32 (larger batches go in slices of that
// size): the gap between it and "rest" is the call's own work; wider forwards
// beside it say whether a wider slice would pay.
void BatchedSplitRows(const RewardModel& model, const ArchitectureOptions& a, const Flops& flops,
                      double peak, double seconds) {
  const auto subtasks = *model.TaskSubtasks("synthetic_push");
  const std::vector<StepFrames> episode = RandomEpisode(a, 512);
  const double c = static_cast<double>(a.cameras.size());
  const double window_flops = c * flops.encoder_per_frame + flops.temporal_per_window;
  std::printf("### Batched scoring by part (ScoreEpisode, fp32, same run)\n\n");
  std::printf("| batch | windows/s | / peak | encoder share of time | encoder / peak | rest / peak |\n"
              "|---|---|---|---|---|---|\n");
  for (int n : {32, 128, 256, 512}) {
    std::vector<StepFrames> part(episode.begin(), episode.begin() + n);
    ScoreTiming timing;
    const double rate = n * Rate(seconds, [&] { CHECK(model.ScoreEpisode(part, *subtasks, n, &timing).ok()); });
    const double encode_s = timing.encode_ms / 1e3, rest_s = timing.temporal_ms / 1e3;
    std::printf("| %d | %.0f | %.2f | %.0f %% | %.2f | %.2f |\n", n, rate, rate * window_flops / peak,
                100.0 * encode_s / (encode_s + rest_s),
                timing.frames_encoded * flops.encoder_per_frame / encode_s / peak,
                timing.windows * flops.temporal_per_window / rest_s / peak);
  }
  RedsNet net = NetworkOf(model);
  torch::InferenceMode guard;
  // The first row is the slice ScoreEpisode runs; the wider ones say whether
  // a wider slice would pay on this CPU.
  std::printf("\nReference: LibTorch's transformer + head alone, one forward of B windows "
              "(ScoreEpisode's fp32 slice: 32)\n\n| B | windows/s | / peak | vs B = 32 |\n|---|---|---|---|\n");
  double base = 0;
  for (int64_t b : {32, 64, 128, 256}) {
    torch::Tensor tokens = torch::randn({b, a.window, static_cast<int64_t>(a.cameras.size()), a.embed_dim});
    torch::Tensor pad = torch::zeros({b, a.window}, torch::kBool);
    torch::Tensor z = torch::randn({b, a.embed_dim});
    const double alone = b * Rate(seconds, [&] { net->Reward(net->Temporal(tokens, pad), z); });
    if (b == 32) base = alone;
    std::printf("| %ld | %.0f | %.2f | %.2fx |\n", static_cast<long>(b), alone,
                alone * flops.temporal_per_window / peak, alone / base);
  }
  std::printf("\n");
}

int Main(int argc, char** argv) {
  int threads = 2;
  std::string preset = "paper";
  double seconds = 3.0;
  bool no_tune = false;
  bool forwards_only = false;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--no_tune_allocator")) no_tune = std::atoi(argv[i + 1]) != 0;
    if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--preset")) preset = argv[i + 1];
    if (!std::strcmp(argv[i], "--seconds")) seconds = std::atof(argv[i + 1]);
    if (!std::strcmp(argv[i], "--forwards_only")) forwards_only = std::atoi(argv[i + 1]) != 0;
  }
  torch::set_num_threads(threads);
  FLAGS_logtostderr = true;
  google::InitGoogleLogging(argv[0]);
  // Measured with and without: see the "Cameras" rows and docs/BENCHMARKS.md.
  if (!no_tune) TuneAllocatorForTensors();

  ArchitectureOptions arch;
  if (preset == "reference") {
    arch.layers = 1;
    arch.heads = 4;
  }
  const std::string tmp = (std::filesystem::temp_directory_path() /
                           absl::StrFormat("reds_model_benchmark_%d", getpid())).string();
  std::filesystem::create_directories(tmp);
  ModelManifest manifest;
  manifest.architecture = arch;
  manifest.tasks.push_back(SyntheticTask());
  CHECK(WriteInitialModel(manifest, 1, tmp + "/model").ok());
  auto model = *RewardModel::Load(tmp + "/model");
  RedsNet net = NetworkOf(*model);
  const Flops flops = CountFlops(arch, net);
  auto subtasks = *model->TaskSubtasks("synthetic_push");

  std::printf("# model_benchmark: preset %s, %d thread(s), 64x64 frames, 1 camera\n\n",
              preset.c_str(), threads);
  std::printf("parameters: %.2f M (temporal model and head: %.2f M); forward FLOPs: encoder %.1f M/frame, "
              "temporal+head %.1f M/window\n\n",
              flops.parameters / 1e6, flops.temporal_parameters / 1e6, flops.encoder_per_frame / 1e6,
              flops.temporal_per_window / 1e6);

  // Machine limits, measured now.
  const double mm512 = MatmulFlops(512, seconds / 2);
  const double mm1024 = MatmulFlops(1024, seconds / 2);
  const double peak = std::max(mm512, mm1024);
  const double bandwidth = TriadBandwidth(seconds / 2);
  std::printf("| machine | measured |\n|---|---|\n");
  std::printf("| fp32 matmul 512^3 | %.1f GFLOP/s |\n| fp32 matmul 1024^3 | %.1f GFLOP/s |\n", mm512 / 1e9, mm1024 / 1e9);
  std::printf("| memory bandwidth (triad) | %.1f GB/s |\n\n", bandwidth / 1e9);

  const std::vector<StepFrames> episode = RandomEpisode(arch, 256);
  ForwardRows(tmp + "/model", flops, bandwidth, peak, seconds, episode);
  ConfidenceRows(manifest, tmp, seconds, episode);
  BatchedSplitRows(*model, arch, flops, peak, seconds);
  if (forwards_only) {
    std::filesystem::remove_all(tmp);
    return 0;
  }
  std::printf("| workload | rate | achieved | machine | ratio |\n|---|---|---|---|---|\n");
  // Scoring episodes: each frame encoded once, one window per step.
  for (int batch : {1, 32, 256}) {
    const int steps = batch == 1 ? 32 : 256;
    std::vector<StepFrames> part(episode.begin(), episode.begin() + steps);
    const double calls = Rate(seconds, [&] { CHECK(model->ScoreEpisode(part, *subtasks, batch).ok()); });
    const double windows = calls * steps;
    const double achieved = windows * (flops.temporal_per_window + flops.encoder_per_frame);
    std::printf("| ScoreEpisode, batch %d | %.0f windows/s | %.2f GFLOP/s | %.1f GFLOP/s peak | %.2f |\n",
                batch, windows, achieved / 1e9, peak / 1e9, achieved / peak);
    if (batch == 1) {
      const double bytes = windows * flops.temporal_parameters * 4.0;
      std::printf("| ScoreEpisode, batch 1, weight bytes | %.0f windows/s | %.2f GB/s | %.1f GB/s triad | %.2f |\n",
                  windows, bytes / 1e9, bandwidth / 1e9, bytes / bandwidth);
    }
  }
  // Stream steps: one session, and 32 sessions stepped together.
  {
    auto session = StreamSession::Create(model, subtasks);
    size_t t = 0;
    const double rate = Rate(seconds, [&] {
      CHECK(session->Step(episode[t++ % episode.size()]).ok());
    });
    const double achieved = rate * (flops.temporal_per_window + flops.encoder_per_frame);
    std::printf("| stream, 1 session | %.0f steps/s | %.2f GFLOP/s | %.1f GFLOP/s peak | %.2f |\n", rate,
                achieved / 1e9, peak / 1e9, achieved / peak);
    const double bytes = rate * flops.parameters * 4.0;
    std::printf("| stream, 1 session, weight bytes | %.0f steps/s | %.2f GB/s | %.1f GB/s triad | %.2f |\n",
                rate, bytes / 1e9, bandwidth / 1e9, bytes / bandwidth);
    std::vector<std::unique_ptr<StreamSession>> sessions;
    for (int i = 0; i < 32; ++i) sessions.push_back(StreamSession::Create(model, subtasks));
    std::vector<RewardModel::StreamStep> steps;
    for (int i = 0; i < 32; ++i) steps.push_back({sessions[static_cast<size_t>(i)].get(), &episode[static_cast<size_t>(i)]});
    std::vector<absl::StatusOr<StepScore>> results;
    const double calls = Rate(seconds, [&] { CHECK(model->ScoreStreamSteps(steps, &results).ok()); });
    const double achieved32 = calls * 32 * (flops.temporal_per_window + flops.encoder_per_frame);
    std::printf("| stream, 32 sessions batched | %.0f steps/s | %.2f GFLOP/s | %.1f GFLOP/s peak | %.2f |\n",
                calls * 32, achieved32 / 1e9, peak / 1e9, achieved32 / peak);
  }
  // Training steps at batch 32 on a synthetic dataset.
  {
    SyntheticOptions data_options;
    data_options.episodes = 12;
    CHECK(WriteSyntheticDataset(tmp + "/data", data_options).ok());
    auto data = *Dataset::Open(tmp + "/data");
    for (int pool : {0, 64}) {
      TrainOptions train;
      train.steps = 12;
      train.batch_size = 32;
      train.canonical_pool = pool;
      train.val_fraction = 0;
      train.log_every = 6;
      train.threads = threads;
      double rate = 0, windows = 0, frames = 0;
      auto progress = [&](const TrainProgress& p) {
        rate = p.steps_per_second;  // the last interval (after warm-up)
        windows = p.windows;
        frames = p.frames;
      };
      CHECK(Train(*data, arch, train, InferenceOptions(), tmp + "/trained", progress).ok());
      // Forward + backward ~ 3x forward.
      const double achieved = rate * 3.0 * (windows * flops.temporal_per_window + frames * flops.encoder_per_frame);
      std::printf("| training, batch 32, canonical %s (%.0f windows, %.0f frames/step) | %.2f steps/s | %.2f GFLOP/s | %.1f GFLOP/s peak | %.2f |\n",
                  pool == 0 ? "per element" : "pool 64", windows, frames, rate, achieved / 1e9, peak / 1e9,
                  achieved / peak);
    }
  }
  CameraRows(preset, seconds, tmp);
  std::filesystem::remove_all(tmp);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) { return reds::Main(argc, argv); }
