// The agent's loop, step by step (not a test): what a learner or an
// evaluation episode pays per environment step - physics, the cameras'
// renders, and the reward through the service - next to its parts, in one
// run. The suite's scripted expert acts on a task (drawer_open unless
// --task says other) with front + wrist at 64 x 64; an untrained model of
// the default architecture (the cost does not depend on the weights) is
// served by a RewardServer started in-process on 127.0.0.1. Per pass, in
// milliseconds per environment step over whole episodes:
//   - physics: the environment with rendering off;
//   - render alone: the environment with its cameras (physics + renders);
//   - in-process loop: render + a StreamSession step on the same model (no
//     gRPC);
//   - through gRPC: render + the served reward source's Step (a Score stream
//     step, raw frames, exactly what reds-control learn and plan do).
// The target is the last minus render alone <= 1.5 ms. Alternating
// passes show the drift of a shared machine. Prints a Markdown table
// (docs/BENCHMARKS.md, "The agent's loop").
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include <ATen/Parallel.h>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/control/reward_source.h"
#include "model/artefact.h"
#include "model/reward_model.h"
#include "reds/client.h"
#include "server/reward_server.h"
#include "sim/sim.h"

ABSL_FLAG(std::string, task, "drawer_open", "Suite task the expert acts on.");
ABSL_FLAG(std::string, cameras, "front,wrist", "Cameras rendered and scored.");
ABSL_FLAG(int, size, 64, "Frame size.");
ABSL_FLAG(std::string, render_detail, "reference", "Render detail: reference or fast.");
ABSL_FLAG(int, episodes, 2, "Episodes (of the suite's 150 steps) per column and pass.");
ABSL_FLAG(int, passes, 2, "Alternating passes over the four columns.");
ABSL_FLAG(int, score_threads, 0,
          "The server's --score_threads and the in-process loop's LibTorch threads (0: their "
          "defaults, every core).");
ABSL_FLAG(std::string, weight_precision, "fp32",
          "The packed serving forward's weights, fp32 or bf16 (the model's manifest: the served "
          "and the in-process loop load it alike).");

namespace reds {
namespace {

[[noreturn]] void Die(const std::string& what, const absl::Status& status) {
  fprintf(stderr, "%s: %s\n", what.c_str(), status.ToString().c_str());
  std::exit(1);
}

// Runs `episodes` expert episodes on `env`, calling `begin` with each first
// observation and `step` with every later one; returns ms per env step.
double MsPerStep(SimEnvironment& env, int episodes,
                 const std::function<void(const SimObservation&)>& begin,
                 const std::function<void(const SimObservation&)>& step) {
  int64_t steps = 0;
  absl::Duration total;
  for (int e = 0; e < episodes; ++e) {
    auto first = env.Reset(90001 + e);
    if (!first.ok()) Die("reset", first.status());
    begin(*first);
    auto policy = MakeSimPolicy(env, SimPolicyKind::kExpert, 90001 + e);
    SimObservation obs = *std::move(first);
    const absl::Time start = absl::Now();
    for (int t = 0; t < env.options().max_steps; ++t) {
      auto next = env.Step(policy->Act(obs));
      if (!next.ok()) Die("step", next.status());
      obs = *std::move(next);
      step(obs);
      ++steps;
    }
    total += absl::Now() - start;
  }
  return absl::ToDoubleMilliseconds(total) / static_cast<double>(steps);
}

int Main() {
  const std::vector<std::string> cameras = absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',');
  const int size = absl::GetFlag(FLAGS_size);
  const int episodes = absl::GetFlag(FLAGS_episodes);
  const std::string root =
      (std::filesystem::temp_directory_path() / ("reds_agent_loop_bench_" + std::to_string(getpid())))
          .string();
  std::filesystem::remove_all(root);

  SimOptions sim;
  sim.cameras = cameras;
  sim.image_size = size;
  absl::StatusOr<SimRenderDetail> detail = ParseSimRenderDetail(absl::GetFlag(FLAGS_render_detail));
  if (!detail.ok()) Die("--render_detail", detail.status());
  sim.render_detail = *detail;
  auto env = SimEnvironment::Create(absl::GetFlag(FLAGS_task), sim);
  if (!env.ok()) Die("environment", env.status());

  ModelManifest manifest;
  manifest.architecture.frame_size = size;
  manifest.architecture.cameras = cameras;  // everything else: the defaults
  manifest.inference.weight_precision = absl::GetFlag(FLAGS_weight_precision);
  TaskInfo task;
  task.name = absl::GetFlag(FLAGS_task);
  task.instructions = (*env)->task().instructions;
  manifest.tasks = {task};
  const std::string dir = root + "/bench/1";
  if (absl::Status s = WriteInitialModel(manifest, 1, dir); !s.ok()) Die("model", s);
  auto model = RewardModel::Load(dir);
  if (!model.ok()) Die("load", model.status());
  auto subtasks = (*model)->TaskSubtasks(task.name);
  if (!subtasks.ok()) Die("subtasks", subtasks.status());

  ServerOptions options;
  options.address = "127.0.0.1:0";
  options.metrics_address = "";
  options.registry.root = root;
  options.registry.poll_interval = absl::ZeroDuration();
  options.sessions.idle_timeout = absl::Hours(1);
  if (absl::GetFlag(FLAGS_score_threads) > 0) options.score_threads = absl::GetFlag(FLAGS_score_threads);
  auto server = RewardServer::Start(options);
  if (!server.ok()) Die("server", server.status());
  auto client = client::Client::Connect("127.0.0.1:" + std::to_string((*server)->port()), {});
  if (!client.ok()) Die("client", client.status());
  control::ServedRewardOptions served;
  served.model = "bench";
  served.instructions = task.instructions;
  auto source = control::MakeServedReward(client->get(), served);
  if (!source.ok()) Die("served reward", source.status());

  printf("## The agent's loop: environment step, renders and the served reward\n\n"
         "task %s, expert policy, cameras %s at %d x %d, %d episodes of %d steps per column and "
         "pass; model: default architecture (embed %d, layers %d, %s weights), untrained; the server "
         "in-process on 127.0.0.1 (raw frames through gRPC).\n\n"
         "| pass | physics ms | render alone ms | in-process loop ms | through gRPC ms | gRPC loop - "
         "render alone ms | gRPC loop - in-process loop ms | loop steps/s through gRPC |\n"
         "|---|---|---|---|---|---|---|---|\n",
         task.name.c_str(), absl::GetFlag(FLAGS_cameras).c_str(), size, size, episodes,
         sim.max_steps, manifest.architecture.embed_dim, manifest.architecture.layers,
         manifest.inference.weight_precision.c_str());
  // The in-process loop scores on this thread with as many LibTorch threads
  // as each of the server's scoring threads has.
  if (absl::GetFlag(FLAGS_score_threads) > 0) at::set_num_threads(absl::GetFlag(FLAGS_score_threads));
  std::unique_ptr<StreamSession> local;
  auto nothing = [](const SimObservation&) {};
  for (int pass = 1; pass <= absl::GetFlag(FLAGS_passes); ++pass) {
    (*env)->set_rendering(false);
    const double physics = MsPerStep(**env, episodes, nothing, nothing);
    (*env)->set_rendering(true);
    const double render = MsPerStep(**env, episodes, nothing, nothing);
    const double in_process = MsPerStep(
        **env, episodes,
        [&](const SimObservation& first) {
          local = StreamSession::Create(*model, *subtasks);
          if (auto s = local->Step(first.frames); !s.ok()) Die("local step", s.status());
        },
        [&](const SimObservation& obs) {
          if (auto s = local->Step(obs.frames); !s.ok()) Die("local step", s.status());
        });
    const double grpc = MsPerStep(
        **env, episodes,
        [&](const SimObservation& first) {
          if (absl::Status s = (*source)->BeginEpisode(first); !s.ok()) Die("begin", s);
        },
        [&](const SimObservation& obs) {
          if (auto s = (*source)->Step(obs); !s.ok()) Die("served step", s.status());
        });
    printf("| %d | %.3f | %.2f | %.2f | %.2f | %.2f | %.2f | %.0f |\n", pass, physics, render,
           in_process, grpc, grpc - render, grpc - in_process, 1000.0 / grpc);
    fflush(stdout);
  }
  local.reset();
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
