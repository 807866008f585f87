// Training throughput at the main job's settings (scripts/demo.sh: the quick
// preset, batch 32, canonical pool 64, alternating schedule; the data's
// cameras and frame size, front + wrist at 64x64 in the main job), for each
// training precision (TrainOptions::train_precision), side by side: the precisions alternate within each pass, so a shared
// machine's drift shows between passes, not between precisions. Each row is
// one short training from the same seed (the same windows in the same order
// for every precision) and reports the steps per second of its second half
// (after warm-up) and where a step's time went (TrainProgress: data,
// forward, backward incl. the optimizer), averaged over that half.
//
//   train_benchmark [--data DIR] [--steps N] [--passes P] [--threads T]
//                   [--precisions fp32,bf16]
//
// Without --data it trains on a synthetic two-camera dataset (12 episodes).
// A benchmark, not a test: nothing here asserts a time.
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "model/dataset.h"
#include "model/options.h"
#include "model/runtime.h"
#include "model/synthetic.h"
#include "model/trainer.h"

namespace reds {
namespace {

struct Row {
  double steps_per_second = 0;
  double data_ms = 0, forward_ms = 0, backward_ms = 0, frames = 0;
  int logged = 0;
};

Row TrainOnce(const Dataset& data, const std::string& precision, int steps, int threads,
              const std::string& out) {
  TrainSetup setup = *ApplyTrainOverrides("quick", {{"train_precision", precision}});
  // As `reds train` does: the data's frame size and cameras.
  setup.architecture.frame_size = data.episode(0).info().height;
  setup.architecture.cameras = data.episode(0).info().cameras;
  setup.train.steps = steps;
  setup.train.val_fraction = 0;
  setup.train.eval_every = steps;
  setup.train.log_every = 1;
  setup.train.threads = threads;
  setup.train.seed = 1;
  Row row;
  int seen = 0;
  const int half = steps / 2;
  std::chrono::steady_clock::time_point half_end, last_end;
  // The callback runs after each step: the wall time from the end of step
  // `half` to the end of the last one covers whole steps (sampling included),
  // without the calibration and saving after them.
  auto progress = [&](const TrainProgress& p) {
    ++seen;
    const auto now = std::chrono::steady_clock::now();
    if (seen == half) half_end = now;
    if (seen <= half) return;
    last_end = now;
    row.data_ms += p.data_ms;
    row.forward_ms += p.forward_ms;
    row.backward_ms += p.backward_ms;
    row.frames += p.frames;
    ++row.logged;
  };
  auto result = Train(data, setup.architecture, setup.train, setup.inference, out, progress);
  CHECK(result.ok()) << result.status();
  const double seconds = std::chrono::duration<double>(last_end - half_end).count();
  row.steps_per_second = row.logged > 0 && seconds > 0 ? row.logged / seconds : 0;
  if (row.logged > 0) {
    row.data_ms /= row.logged;
    row.forward_ms /= row.logged;
    row.backward_ms /= row.logged;
    row.frames /= row.logged;
  }
  std::filesystem::remove_all(out);
  return row;
}

int Main(int argc, char** argv) {
  TuneAllocatorForTensors();
  std::string data_dir;
  int steps = 60, passes = 2, threads = 2;
  std::string precisions = "fp32,bf16";
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--data")) data_dir = argv[i + 1];
    if (!std::strcmp(argv[i], "--steps")) steps = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--passes")) passes = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--threads")) threads = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--precisions")) precisions = argv[i + 1];
  }
  const std::string tmp = (std::filesystem::temp_directory_path() /
                           ("reds_train_benchmark_" + std::to_string(::getpid())))
                              .string();
  std::filesystem::create_directories(tmp);
  if (data_dir.empty()) {
    SyntheticOptions o;
    o.episodes = 12;
    o.two_cameras = true;
    data_dir = tmp + "/data";
    CHECK(WriteSyntheticDataset(data_dir, o).ok());
  }
  auto data = Dataset::Open(data_dir);
  CHECK(data.ok()) << data.status();
  const EpisodeInfo& info = (*data)->episode(0).info();
  std::printf("# train_benchmark: quick preset, batch 32, canonical pool 64, cameras %s at %dx%d, "
              "%d steps per row (the second half timed), %d thread(s), CPU %s AVX-512 BF16\n\n",
              absl::StrJoin(info.cameras, ",").c_str(), info.height, info.width, steps, threads,
              __builtin_cpu_supports("avx512bf16") ? "with" : "without");
  std::printf("| pass | precision | steps/s | / fp32 of the pass | data ms | forward ms | backward + update ms | frames/step |\n"
              "|---|---|---|---|---|---|---|---|\n");
  const std::vector<std::string> list = absl::StrSplit(precisions, ',');
  for (int pass = 1; pass <= passes; ++pass) {
    double fp32 = 0;
    for (const std::string& precision : list) {
      const Row r = TrainOnce(**data, precision, steps, threads, tmp + "/model");
      if (precision == "fp32") fp32 = r.steps_per_second;
      std::printf("| %d | %s | %.2f | %s | %.0f | %.0f | %.0f | %.0f |\n", pass, precision.c_str(),
                  r.steps_per_second, fp32 > 0 ? absl::StrFormat("%.2fx", r.steps_per_second / fp32).c_str() : "",
                  r.data_ms, r.forward_ms, r.backward_ms, r.frames);
      std::fflush(stdout);
    }
  }
  std::filesystem::remove_all(tmp);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) { return reds::Main(argc, argv); }
