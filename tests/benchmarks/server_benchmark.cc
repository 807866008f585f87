// Load generator for the reward server (not a test). Writes an untrained
// model with the default architecture (64x64 frames unless --frame_size),
// starts a RewardServer in-process on 127.0.0.1, and measures:
//  - per-step latency (p50, p99) through the network at 1 stream, with each
//    reply's server-side time split into queue / decode / model / other;
//  - steps per second at 1, 8, 32, 128 concurrent streams through the
//    network, beside the in-process throughput of the same model (direct
//    ScoreStreamSteps batches of the same size) in the same run.
// Prints a Markdown report. See docs/SERVER.md "Benchmark".
#include <algorithm>
#include <atomic>
#include <cstdio>
#include <filesystem>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "model/artefact.h"
#include "model/reward_model.h"
#include "server/reward_server.h"

ABSL_FLAG(int, frame_size, 64, "Frame size of the benchmark model.");
ABSL_FLAG(std::string, streams, "1,8,32,128", "Concurrent stream counts to measure.");
ABSL_FLAG(double, seconds, 3.0, "Measurement window per configuration.");
ABSL_FLAG(int, latency_steps, 300, "Steps of the 1-stream latency run.");
ABSL_FLAG(int, max_batch_size, 32, "Server batch limit (also the in-process batch limit).");
ABSL_FLAG(int64_t, max_queue_delay_us, 500, "Server --max_queue_delay in microseconds.");
ABSL_FLAG(bool, png, false, "Send PNG frames instead of raw RGB.");

namespace reds {
namespace {

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * (v.size() - 1) + 0.5));
  return v[i];
}

v1::StepFrames MakeStep(int size, int index, bool png) {
  cv::Mat m(size, size, CV_8UC3);
  cv::randu(m, cv::Scalar::all(0), cv::Scalar::all(255));
  m.at<cv::Vec3b>(0, 0) = cv::Vec3b(index & 0xff, 0, 0);
  v1::StepFrames out;
  *out.add_frames() = png ? PngFrame(m) : RawFrame(m);
  return out;
}

// In-process: n sessions stepped together in batches of at most max_batch.
double InProcessStepsPerSecond(const std::shared_ptr<const RewardModel>& model,
                               const std::shared_ptr<const Subtasks>& subtasks, int n,
                               int max_batch, double seconds) {
  std::vector<std::unique_ptr<StreamSession>> sessions;
  for (int i = 0; i < n; ++i) sessions.push_back(StreamSession::Create(model, subtasks));
  const int size = model->architecture().frame_size;
  StepFrames frames = {cv::Mat(size, size, CV_8UC3, cv::Scalar(10, 20, 30))};
  int64_t steps = 0;
  const absl::Time warm_end = absl::Now() + absl::Milliseconds(300);
  absl::Time start = absl::Now();
  bool warm = true;
  while (true) {
    for (int b = 0; b < n; b += max_batch) {
      std::vector<RewardModel::StreamStep> batch;
      for (int i = b; i < std::min(n, b + max_batch); ++i) {
        batch.push_back({sessions[static_cast<size_t>(i)].get(), &frames});
      }
      std::vector<absl::StatusOr<StepScore>> results;
      if (!model->ScoreStreamSteps(batch, &results).ok()) return 0;
      steps += static_cast<int64_t>(batch.size());
    }
    const absl::Time now = absl::Now();
    if (warm && now > warm_end) {
      warm = false;
      steps = 0;
      start = now;
    }
    if (!warm && now - start > absl::Seconds(seconds)) break;
  }
  return static_cast<double>(steps) / absl::ToDoubleSeconds(absl::Now() - start);
}

struct NetworkResult {
  double steps_per_second = 0;
  int errors = 0;
  double mean_batch = 0;
  bool one_encoding_per_step = true;
};

NetworkResult NetworkStepsPerSecond(const std::string& address, int n, int size, bool png,
                                    double seconds) {
  std::vector<v1::StepFrames> frames;
  for (int i = 0; i < 16; ++i) frames.push_back(MakeStep(size, i, png));
  // A few channels shared by the streams (like several client processes).
  std::vector<std::unique_ptr<RewardClient>> clients;
  for (int i = 0; i < std::min(n, 8); ++i) clients.push_back(RewardClient::Connect(address));
  std::atomic<bool> measuring{false}, stop{false};
  std::atomic<int64_t> steps{0}, batch_sum{0};
  std::atomic<int> errors{0};
  std::atomic<bool> one_encoding{true};
  std::vector<std::thread> threads;
  for (int s = 0; s < n; ++s) {
    threads.emplace_back([&, s] {
      v1::SessionStart start;
      start.mutable_model()->set_name("default");
      auto stream = clients[static_cast<size_t>(s) % clients.size()]->OpenScoreStream(start);
      if (!stream.ok()) {
        errors.fetch_add(1);
        return;
      }
      int i = 0;
      while (!stop.load()) {
        auto r = (*stream)->Step(frames[static_cast<size_t>(i++ % 16)]);
        if (!r.ok()) {
          errors.fetch_add(1);
          return;
        }
        if (r->timing().frames_encoded() != r->timing().batch_size()) one_encoding.store(false);
        if (measuring.load()) {
          steps.fetch_add(1);
          batch_sum.fetch_add(r->timing().batch_size());
        }
      }
      (void)(*stream)->Close();
    });
  }
  absl::SleepFor(absl::Milliseconds(500));
  measuring.store(true);
  const absl::Time start = absl::Now();
  absl::SleepFor(absl::Seconds(seconds));
  measuring.store(false);
  const double elapsed = absl::ToDoubleSeconds(absl::Now() - start);
  stop.store(true);
  for (auto& t : threads) t.join();
  NetworkResult out;
  out.steps_per_second = static_cast<double>(steps.load()) / elapsed;
  out.errors = errors.load();
  out.mean_batch = steps.load() > 0 ? static_cast<double>(batch_sum.load()) / steps.load() : 0;
  out.one_encoding_per_step = one_encoding.load();
  return out;
}

int Main() {
  const int size = absl::GetFlag(FLAGS_frame_size);
  const bool png = absl::GetFlag(FLAGS_png);
  const std::string root =
      (std::filesystem::temp_directory_path() / ("reds_server_bench_" + std::to_string(getpid())))
          .string();
  std::filesystem::remove_all(root);
  ModelManifest manifest;
  manifest.architecture.frame_size = size;  // everything else: the defaults
  TaskInfo task;
  task.name = "bench";
  task.instructions = {"reach", "grasp", "lift"};
  manifest.tasks = {task};
  const std::string dir = root + "/default/1";
  absl::Status written = WriteInitialModel(manifest, 1, dir);
  if (!written.ok()) {
    fprintf(stderr, "WriteInitialModel: %s\n", written.ToString().c_str());
    return 1;
  }
  auto model = RewardModel::Load(dir);
  if (!model.ok()) {
    fprintf(stderr, "Load: %s\n", model.status().ToString().c_str());
    return 1;
  }
  auto subtasks = (*model)->TaskSubtasks("bench");

  ServerOptions options;
  options.address = "127.0.0.1:0";
  options.metrics_address = "";
  options.registry.root = root;
  options.registry.poll_interval = absl::ZeroDuration();
  options.sessions.max_sessions = 1024;
  options.batcher.max_batch_size = absl::GetFlag(FLAGS_max_batch_size);
  options.batcher.max_queue_delay = absl::Microseconds(absl::GetFlag(FLAGS_max_queue_delay_us));
  auto server = RewardServer::Start(options);
  if (!server.ok()) {
    fprintf(stderr, "server: %s\n", server.status().ToString().c_str());
    return 1;
  }
  const std::string address = "127.0.0.1:" + std::to_string((*server)->port());

  printf("## reds-server benchmark\n\nmodel: default architecture (embed %d, layers %d, conv %zu "
         "layers), %dx%d %s frames, 1 camera, window %d; max_batch_size %d, max_queue_delay %lld "
         "us\n\n",
         manifest.architecture.embed_dim, manifest.architecture.layers,
         manifest.architecture.conv_channels.size(), size, size, png ? "PNG" : "raw RGB",
         manifest.architecture.window, options.batcher.max_batch_size,
         static_cast<long long>(absl::GetFlag(FLAGS_max_queue_delay_us)));

  // 1. Latency at one stream.
  {
    auto client = RewardClient::Connect(address);
    v1::SessionStart start;
    start.mutable_model()->set_name("default");
    auto stream = client->OpenScoreStream(start);
    if (!stream.ok()) {
      fprintf(stderr, "stream: %s\n", stream.status().ToString().c_str());
      return 1;
    }
    std::vector<v1::StepFrames> frames;
    for (int i = 0; i < 16; ++i) frames.push_back(MakeStep(size, i, png));
    std::vector<double> client_us, total, queue, decode, compute, other;
    int bad_encodings = 0;
    const int n = absl::GetFlag(FLAGS_latency_steps);
    for (int i = 0; i < n + 20; ++i) {
      const absl::Time t0 = absl::Now();
      auto r = (*stream)->Step(frames[static_cast<size_t>(i % 16)]);
      const double us = absl::ToDoubleMicroseconds(absl::Now() - t0);
      if (!r.ok()) {
        fprintf(stderr, "step: %s\n", r.status().ToString().c_str());
        return 1;
      }
      if (i < 20) continue;  // warm-up
      const auto& t = r->timing();
      if (t.frames_encoded() != t.batch_size()) ++bad_encodings;
      client_us.push_back(us);
      total.push_back(t.total_us());
      queue.push_back(t.queue_us());
      decode.push_back(t.decode_us());
      compute.push_back(t.compute_us());
      other.push_back(t.other_us());
    }
    (void)(*stream)->Close();
    printf("### Latency, 1 stream (%d steps, microseconds)\n\n", n);
    printf("| | p50 | p99 |\n|---|---|---|\n");
    auto row = [](const char* name, const std::vector<double>& v) {
      printf("| %s | %.0f | %.0f |\n", name, Percentile(v, 50), Percentile(v, 99));
    };
    row("client round trip", client_us);
    row("server total", total);
    row("  queueing", queue);
    row("  decoding", decode);
    row("  model compute", compute);
    row("  other (server overhead)", other);
    std::vector<double> network;
    for (size_t i = 0; i < client_us.size(); ++i) network.push_back(client_us[i] - total[i]);
    row("network + client (round trip - server total)", network);
    std::vector<double> non_model;
    for (size_t i = 0; i < total.size(); ++i) non_model.push_back(total[i] - compute[i]);
    row("server non-model (total - compute)", non_model);
    printf("\nsteps with frames_encoded != cameras x batch: %d\n\n", bad_encodings);
  }

  // 2. Throughput.
  printf("### Throughput (steps/s)\n\n| streams | in-process | network | ratio | mean batch | "
         "errors | 1 encoding/camera/step |\n|---|---|---|---|---|---|---|\n");
  for (absl::string_view part : absl::StrSplit(absl::GetFlag(FLAGS_streams), ',')) {
    int n = 0;
    if (!absl::SimpleAtoi(part, &n) || n < 1) continue;
    const double local = InProcessStepsPerSecond(*model, *subtasks, n,
                                                 options.batcher.max_batch_size,
                                                 absl::GetFlag(FLAGS_seconds));
    const NetworkResult net =
        NetworkStepsPerSecond(address, n, size, png, absl::GetFlag(FLAGS_seconds));
    printf("| %d | %.0f | %.0f | %.2f | %.1f | %d | %s |\n", n, local, net.steps_per_second,
           local > 0 ? net.steps_per_second / local : 0.0, net.mean_batch, net.errors,
           net.one_encoding_per_step ? "yes" : "NO");
    fflush(stdout);
  }
  (*server)->Shutdown(absl::Seconds(1));
  std::filesystem::remove_all(root);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return reds::Main();
}
