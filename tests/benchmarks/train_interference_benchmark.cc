// Does a training job starve scoring? One Score stream's step latency (p50,
// p99) on a reds-server with a data root, measured side by side in one run:
// with no job, then while a Train job runs with each --train_threads value at
// each --job_nice value (and --score_threads for the scoring threads). Prints
// a markdown table for docs/BENCHMARKS.md ("Training beside scoring").
//
//   train_interference_benchmark [--train_threads 1,2] [--job_nice 0,10] [--score_threads 1] [--steps 300]
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/lifecycle_client.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "model/artefact.h"
#include "model/runtime.h"
#include "model/synthetic.h"
#include "server/reward_server.h"

ABSL_FLAG(std::string, train_threads, "1,2", "Training job thread counts to measure beside scoring.");
ABSL_FLAG(std::string, job_nice, "0,10", "Server --job_nice values to measure for each thread count.");
ABSL_FLAG(int, score_threads, 1, "Server --score_threads.");
ABSL_FLAG(int, steps, 300, "Score steps measured per configuration (after 20 warm-up steps).");

namespace reds {
namespace {

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * (v.size() - 1) + 0.5));
  return v[i];
}

struct Latency {
  double p50 = 0, p99 = 0;
};

Latency MeasureStream(RewardClient& client, int steps) {
  v1::SessionStart start;
  start.mutable_model()->set_name("default");
  auto stream = client.OpenScoreStream(start);
  if (!stream.ok()) {
    fprintf(stderr, "stream: %s\n", stream.status().ToString().c_str());
    std::exit(1);
  }
  SyntheticOptions synthetic;
  synthetic.frame_size = 64;
  SyntheticEpisode episode = MakeSyntheticEpisode(synthetic, 3);
  std::vector<double> us;
  for (int i = 0; i < steps + 20; ++i) {
    v1::StepFrames frames;
    *frames.add_frames() = RawFrame(episode.frames[0][static_cast<size_t>(i) % episode.frames[0].size()]);
    const absl::Time t0 = absl::Now();
    auto r = (*stream)->Step(frames);
    if (!r.ok()) {
      fprintf(stderr, "step: %s\n", r.status().ToString().c_str());
      std::exit(1);
    }
    if (i >= 20) us.push_back(absl::ToDoubleMicroseconds(absl::Now() - t0));
  }
  (void)(*stream)->Close();
  return {Percentile(us, 50), Percentile(us, 99)};
}

int Main() {
  TuneAllocatorForTensors();
  const std::string root = (std::filesystem::temp_directory_path() /
                            ("reds_train_bench_" + std::to_string(getpid()))).string();
  std::filesystem::remove_all(root);
  ModelManifest manifest;  // the default architecture, 64 x 64, one camera
  TaskInfo task;
  task.name = "synthetic_push";
  task.instructions = SyntheticInstructions();
  manifest.tasks = {task};
  if (absl::Status s = WriteInitialModel(manifest, 1, root + "/models/default/1"); !s.ok()) {
    fprintf(stderr, "%s\n", s.ToString().c_str());
    return 1;
  }
  SyntheticOptions synthetic;
  synthetic.frame_size = 64;
  synthetic.episodes = 12;
  if (absl::Status s = WriteSyntheticDataset(root + "/local", synthetic); !s.ok()) {
    fprintf(stderr, "%s\n", s.ToString().c_str());
    return 1;
  }
  const auto int_list = [](const std::string& text, int min) {
    std::vector<int> values;
    for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
      int n = 0;
      if (absl::SimpleAtoi(part, &n) && n >= min) values.push_back(n);
    }
    return values;
  };
  std::vector<std::pair<int, int>> configurations;  // (train threads, job nice)
  for (int threads : int_list(absl::GetFlag(FLAGS_train_threads), 1)) {
    for (int nice : int_list(absl::GetFlag(FLAGS_job_nice), 0)) configurations.push_back({threads, nice});
  }
  const int steps = absl::GetFlag(FLAGS_steps);
  printf("## Training beside scoring\n\n1 Score stream, default architecture, 64x64 raw frames, "
         "--score_threads %d; a quick-preset Train job on 12 synthetic episodes; %d steps per row; "
         "%u cores.\n\n| configuration | Score p50 (ms) | Score p99 (ms) | training steps/s |\n"
         "|---|---|---|---|\n",
         absl::GetFlag(FLAGS_score_threads), steps, std::thread::hardware_concurrency());
  bool first = true;
  for (const auto& [threads, nice] : configurations) {
    ServerOptions options;
    options.address = "127.0.0.1:0";
    options.metrics_address = "";
    options.registry.root = root + "/models";
    options.registry.poll_interval = absl::ZeroDuration();
    options.data_root = root + "/data";
    options.train_threads = threads;
    options.job_nice = nice;
    options.score_threads = absl::GetFlag(FLAGS_score_threads);
    auto server = RewardServer::Start(options);
    if (!server.ok()) {
      fprintf(stderr, "server: %s\n", server.status().ToString().c_str());
      return 1;
    }
    const std::string address = "127.0.0.1:" + std::to_string((*server)->port());
    auto client = RewardClient::Connect(address);
    auto lifecycle = LifecycleClient::Create(client->channel());
    if (first) {
      (void)MeasureStream(*client, steps);  // warm-up (first-use allocations, thread start)
      const Latency idle = MeasureStream(*client, steps);
      printf("| no job | %.2f | %.2f | - |\n", idle.p50 / 1000, idle.p99 / 1000);
      fflush(stdout);
      first = false;
    }
    auto listed = lifecycle->ListDatasets();
    if (listed.ok() && listed->datasets_size() == 0) {
      auto upload = lifecycle->BeginUpload("demos");
      auto data = Dataset::Open(root + "/local");
      if (!upload.ok() || !data.ok()) return 1;
      for (int e = 0; e < (*data)->num_episodes(); ++e) {
        const Episode& ep = (*data)->episode(e);
        v1::EpisodeHeader h;
        h.set_task(ep.info().task);
        for (const auto& x : ep.info().instructions) h.add_instructions(x);
        for (const auto& c : ep.info().cameras) h.add_cameras(c);
        h.set_num_steps(ep.info().num_steps);
        for (int l : ep.info().labels) h.add_labels(l);
        std::vector<v1::StepFrames> frames(static_cast<size_t>(ep.info().num_steps));
        for (int t = 0; t < ep.info().num_steps; ++t) *frames[t].add_frames() = RawFrame(*ep.LoadFrame(0, t));
        if (!(*upload)->AddEpisode(h, frames).ok()) return 1;
      }
      if (!(*upload)->Commit().ok()) return 1;
    }
    v1::TrainRequest train;
    train.set_model("trained");
    train.add_datasets("demos");
    train.mutable_options()->set_steps(1000000);
    auto job = lifecycle->Train(train);
    if (!job.ok()) {
      fprintf(stderr, "train: %s\n", job.status().ToString().c_str());
      return 1;
    }
    for (int i = 0; i < 600; ++i) {  // until the job reported its first steps
      auto now = lifecycle->GetJob(job->id());
      if (now.ok() && now->progress().step() > 0) break;
      absl::SleepFor(absl::Milliseconds(100));
    }
    const Latency busy = MeasureStream(*client, steps);
    auto after = lifecycle->GetJob(job->id());
    // The job's own rate over its last progress interval (50 steps).
    const double train_rate = after.ok() ? after->progress().steps_per_second() : 0;
    printf("| Train job running, --train_threads %d --job_nice %d | %.2f | %.2f | %.2f |\n", threads,
           nice, busy.p50 / 1000, busy.p99 / 1000, train_rate);
    fflush(stdout);
    (void)lifecycle->CancelJob(job->id());
    (void)lifecycle->WatchJob(job->id());
    // The same server with the job gone: the idle figure measured after the
    // busy one (first-use effects would otherwise favour the busy rows).
    const Latency after_job = MeasureStream(*client, steps);
    printf("| no job (after it was cancelled) | %.2f | %.2f | - |\n", after_job.p50 / 1000,
           after_job.p99 / 1000);
    fflush(stdout);
    (*server)->Shutdown(absl::Seconds(1));
  }
  std::filesystem::remove_all(root);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return reds::Main();
}
