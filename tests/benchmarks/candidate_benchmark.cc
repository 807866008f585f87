// Candidate scoring, through the service against in-process (not a test).
// The planner of client/control scores K candidate futures of H steps per
// iteration, every step with every camera. This benchmark writes an untrained
// model with the default architecture (64 x 64, front + wrist unless flags say
// other), starts a RewardServer in-process on 127.0.0.1 and, in one run,
// measures the candidate windows scored per second four ways:
//   - in-process forks: ScoreContinuations on a StreamSession that was sent
//     the episode so far (what the server runs for a CandidatesRequest);
//   - through the service, forks: the served reward source's ScoreCandidates
//     (the planner's exact path: Session::ScoreCandidates on the episode's
//     Score stream, raw frames, split below the message limit);
//   - in-process episodes: RewardModel::ScoreEpisode on each candidate
//     preceded by the episode's last window - 1 frames;
//   - through the service, episodes: the same through Client::ScoreEpisodes
//     (how candidates were scored before forks existed: the history resent
//     and re-encoded with every candidate);
// for each (candidates, horizon), twice in alternation so that drift of a
// shared machine shows. Prints a Markdown table (docs/CONTROL.md, "Speed").
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/control/reward_source.h"
#include "model/artefact.h"
#include "model/reward_model.h"
#include "reds/client.h"
#include "server/reward_server.h"

ABSL_FLAG(int, frame_size, 64, "Frame size of the benchmark model.");
ABSL_FLAG(std::string, cameras, "front,wrist", "Cameras of the benchmark model.");
ABSL_FLAG(std::string, shapes, "32x12,32x20,8x12", "Candidates x horizon pairs to measure.");
ABSL_FLAG(double, seconds, 3.0, "Measurement window per configuration and pass.");
ABSL_FLAG(int, score_threads, 0, "The server's --score_threads (0: its default).");

namespace reds {
namespace {

cv::Mat RandomFrame(int size, std::mt19937& rng) {
  cv::Mat m(size, size, CV_8UC3);
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size * 3; ++x) m.ptr<unsigned char>(y)[x] = static_cast<unsigned char>(rng());
  }
  return m;
}

void Must(const absl::Status& status) {
  if (!status.ok()) {
    fprintf(stderr, "%s\n", status.ToString().c_str());
    std::exit(1);
  }
}

// Calls `fn` (which scores `windows` windows) repeatedly for `seconds` after
// a warm-up call; returns windows per second.
template <typename Fn>
double WindowsPerSecond(double seconds, int64_t windows, Fn fn) {
  fn();
  int64_t done = 0;
  const absl::Time start = absl::Now();
  const absl::Time end = start + absl::Seconds(seconds);
  while (absl::Now() < end) {
    fn();
    done += windows;
  }
  return done / absl::ToDoubleSeconds(absl::Now() - start);
}

int Main() {
  const int size = absl::GetFlag(FLAGS_frame_size);
  const std::vector<std::string> cameras = absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',');
  const std::string root =
      (std::filesystem::temp_directory_path() / ("reds_candidate_bench_" + std::to_string(getpid())))
          .string();
  std::filesystem::remove_all(root);
  ModelManifest manifest;
  manifest.architecture.frame_size = size;
  manifest.architecture.cameras = cameras;  // everything else: the defaults
  TaskInfo task;
  task.name = "bench";
  task.instructions = {"reach", "grasp", "lift"};
  manifest.tasks = {task};
  const std::string dir = root + "/bench/1";
  if (absl::Status s = WriteInitialModel(manifest, 1, dir); !s.ok()) {
    fprintf(stderr, "WriteInitialModel: %s\n", s.ToString().c_str());
    return 1;
  }
  auto model = RewardModel::Load(dir);
  if (!model.ok()) {
    fprintf(stderr, "Load: %s\n", model.status().ToString().c_str());
    return 1;
  }
  auto subtasks = (*model)->TaskSubtasks("bench");
  if (!subtasks.ok()) return 1;
  const int window = manifest.architecture.window;

  ServerOptions options;
  options.address = "127.0.0.1:0";
  options.metrics_address = "";
  options.registry.root = root;
  options.registry.poll_interval = absl::ZeroDuration();
  // The served source's stream waits while the other columns run.
  options.sessions.idle_timeout = absl::Hours(1);
  if (absl::GetFlag(FLAGS_score_threads) > 0) options.score_threads = absl::GetFlag(FLAGS_score_threads);
  auto server = RewardServer::Start(options);
  if (!server.ok()) {
    fprintf(stderr, "server: %s\n", server.status().ToString().c_str());
    return 1;
  }
  auto client = client::Client::Connect("127.0.0.1:" + std::to_string((*server)->port()), {});
  if (!client.ok()) return 1;
  control::ServedRewardOptions served;
  served.model = "bench";
  auto source = control::MakeServedReward(client->get(), served);
  if (!source.ok()) {
    fprintf(stderr, "source: %s\n", source.status().ToString().c_str());
    return 1;
  }

  std::mt19937 rng(7);
  auto observation = [&] {
    SimObservation obs;
    for (size_t c = 0; c < cameras.size(); ++c) obs.frames.push_back(RandomFrame(size, rng));
    return obs;
  };
  // The episode so far: more steps than the window, so candidates carry a
  // full window - 1 of history.
  std::vector<SimObservation> history;
  for (int t = 0; t < window + 2; ++t) history.push_back(observation());
  if (!(*source)->BeginEpisode(history[0]).ok()) return 1;
  for (size_t t = 1; t < history.size(); ++t) {
    if (!(*source)->Step(history[t]).ok()) return 1;
  }

  // In-process: a session sent the same episode.
  auto local_session = StreamSession::Create(*model, *subtasks);
  for (const SimObservation& obs : history) Must(local_session->Step(obs.frames).status());
  auto views = [](const std::vector<cv::Mat>& frames) {
    std::vector<client::ImageView> out;
    for (const cv::Mat& f : frames) out.emplace_back(f.data, f.rows, f.cols, f.step[0]);
    return out;
  };
  client::SessionConfig config;
  config.model = "bench";

  printf("## Candidate scoring: through the service vs in-process, forks vs resent episodes\n\n"
         "model: default architecture (embed %d, layers %d), %dx%d raw RGB frames, cameras %s, "
         "window %d; episodes resend the last %d frames of the episode with every candidate.\n\n"
         "| candidates x horizon | windows per call | pass | in-process forks/s | service forks/s "
         "| service / in-process (forks) | in-process episodes/s | service episodes/s | service "
         "forks / service episodes |\n|---|---|---|---|---|---|---|---|---|\n",
         manifest.architecture.embed_dim, manifest.architecture.layers, size, size,
         absl::GetFlag(FLAGS_cameras).c_str(), window, window - 1);
  for (absl::string_view shape : absl::StrSplit(absl::GetFlag(FLAGS_shapes), ',')) {
    std::vector<std::string> kh = absl::StrSplit(shape, 'x');
    int k = 0, h = 0;
    if (kh.size() != 2 || !absl::SimpleAtoi(kh[0], &k) || !absl::SimpleAtoi(kh[1], &h) || k < 1 ||
        h < 1) {
      fprintf(stderr, "bad shape %s\n", std::string(shape).c_str());
      return 2;
    }
    std::vector<std::vector<SimObservation>> candidates(static_cast<size_t>(k));
    std::vector<std::vector<StepFrames>> futures(static_cast<size_t>(k));
    std::vector<std::vector<StepFrames>> episodes(static_cast<size_t>(k));
    std::vector<std::vector<std::vector<client::ImageView>>> episode_views(static_cast<size_t>(k));
    for (int i = 0; i < k; ++i) {
      for (size_t t = history.size() - (window - 1); t < history.size(); ++t) {
        episodes[i].push_back(history[t].frames);
      }
      for (int t = 0; t < h; ++t) {
        candidates[i].push_back(observation());
        futures[i].push_back(candidates[i].back().frames);
        episodes[i].push_back(candidates[i].back().frames);
      }
      for (const StepFrames& step : episodes[i]) episode_views[i].push_back(views(step));
    }
    const int64_t windows = static_cast<int64_t>(k) * h;
    const double seconds = absl::GetFlag(FLAGS_seconds);
    for (int pass = 1; pass <= 2; ++pass) {
      // Every column counts the candidates' own windows only.
      const double local_forks = WindowsPerSecond(seconds, windows, [&] {
        Must(ScoreContinuations(*local_session, futures).status());
      });
      const double service_forks = WindowsPerSecond(seconds, windows, [&] {
        Must((*source)->ScoreCandidates(candidates).status());
      });
      const double local_episodes = WindowsPerSecond(seconds, windows, [&] {
        for (const auto& e : episodes) Must((*model)->ScoreEpisode(e, **subtasks, 64).status());
      });
      const double service_episodes = WindowsPerSecond(seconds, windows, [&] {
        Must((*client)->ScoreEpisodes(config, episode_views).status());
      });
      printf("| %d x %d | %lld | %d | %.0f | %.0f | %.2f | %.0f | %.0f | %.2f |\n", k, h,
             static_cast<long long>(windows), pass, local_forks, service_forks,
             service_forks / local_forks, local_episodes, service_episodes,
             service_forks / service_episodes);
      fflush(stdout);
    }
  }
  source->reset();
  client->reset();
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
