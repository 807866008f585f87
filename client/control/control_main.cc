// reds-control: agents that act on a reward - the scripted expert as a
// reference, a sampling planner (MPPI / CEM) from simulator snapshots, and
// summary tables of their success. Rewards come from a model served by
// reds-server (always through the service), the suite's dense reward or the
// sparse success signal (client/control/reward_source.h).
//
//   reds-control plan --task drawer_open --reward served:drawer_open --seeds 2000-2009
//                     --split test --out control-out [--expert_reference] [--videos failed]
//   reds-control plan --task push --reward dense --seeds 1000-1019 --split validation --out ...
//   reds-control summary --in control-out            # control-out/summary.md
//
// Every episode is a JSON record under --out/episodes/SPLIT/TASK/REWARD/; a
// record whose settings match is not run again, so a campaign killed midway
// resumes where it stopped (docs/CONTROL.md).
//
// Exit codes: 0 ok, 1 RPC or simulation error, 2 bad usage.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/control/learner.h"
#include "client/control/media.h"
#include "client/control/planner.h"
#include "client/control/report.h"
#include "client/control/reward_source.h"
#include "client/control/rollouts.h"
#include "client/reward_client.h"
#include "model/file_util.h"
#include "reds/client.h"
#include "sim/sim.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50151", "reds-server target (served rewards).");
ABSL_FLAG(std::string, token_file, "", "File with the access token (or $REDS_TOKEN).");
ABSL_FLAG(std::string, task, "drawer_open", "Suite task (reds-sim tasks).");
ABSL_FLAG(std::string, reward, "dense",
          "dense, sparse, served:MODEL, served:MODEL@VERSION or served:MODEL:LABEL.");
ABSL_FLAG(bool, monotonic, false, "Served rewards: the monotonic subtask cursor.");
ABSL_FLAG(double, confidence_penalty, 0,
          "Served rewards: pay reward - P * (1 - confidence), so that states the model does not "
          "know pay up to P less (docs/CONTROL.md, \"The confidence penalty\"); 0 = off. The "
          "model must have the confidence signal.");
ABSL_FLAG(std::string, seeds, "1000-1009", "Episode seeds: A-B (inclusive) or a comma list.");
ABSL_FLAG(std::string, split, "validation", "Name of the seed split in the records: "
          "validation (to choose settings) or test (reported once).");
ABSL_FLAG(std::string, out, "control-out", "Campaign folder (records, videos, summary.md).");
ABSL_FLAG(std::string, in, "", "summary: the campaign folder (default --out).");
ABSL_FLAG(std::string, method, "mppi", "Planner: mppi or cem.");
ABSL_FLAG(int, candidates, 32, "Planner: candidate action sequences per iteration.");
ABSL_FLAG(int, horizon, 12, "Planner: steps per candidate.");
ABSL_FLAG(int, replan_every, 5, "Planner: steps executed per plan.");
ABSL_FLAG(int, iterations, 1, "Planner: sample/update rounds per plan.");
ABSL_FLAG(double, init_std, 0.6, "Planner: sampling spread.");
ABSL_FLAG(double, temperature, 0.05, "Planner (MPPI): weight temperature, relative to the "
          "spread of the candidates' returns.");
ABSL_FLAG(int, elites, 6, "Planner (CEM): elites per update.");
ABSL_FLAG(int, keep_elites, 0, "Planner: the last plan's best sequences that compete again "
          "in the next plan (iCEM's kept elites).");
ABSL_FLAG(std::string, execute, "mean", "Planner: execute the updated mean (mean) or the "
          "best simulated sequence (best).");
ABSL_FLAG(double, smoothing, 0.5, "Planner: noise correlation between steps, [0, 1).");
ABSL_FLAG(int, score_chunks, 4, "Planner, served rewards: candidates are scored in this many "
          "batches, each while the next is rendered (1: render all, then score). A speed "
          "setting: not part of a record's settings.");
ABSL_FLAG(int, max_steps, 150, "Environment steps per episode.");
ABSL_FLAG(std::string, agent, "planner", "plan: planner, or expert (the scripted expert "
          "scored by the same reward: the reference of the exploitation figures).");
ABSL_FLAG(bool, expert_reference, false, "plan: also run the scripted expert on every seed "
          "with the same reward (cheap; needed for the exploitation columns).");
ABSL_FLAG(std::string, videos, "none", "Per-episode reward plot (PNG) and video (MP4): none, "
          "failed or all.");
ABSL_FLAG(std::string, rollouts, "", "plan: also add every planner episode to this dataset "
          "folder as a rollout (docs/DATASET_FORMAT.md), for the REDS loop: upload, Relabel, "
          "Train.");
ABSL_FLAG(std::string, rollout_labels, "none", "Labels of the --rollouts episodes: none (every "
          "step unlabelled, no failure phase: the model relabels them) or honest (the suite's).");
ABSL_FLAG(std::string, render_cameras, "front,wrist", "Cameras rendered for --videos and "
          "--rollouts when the reward reads no frames (dense, sparse); a served reward renders "
          "its model's.");
ABSL_FLAG(int, image_size, 64, "Frame size rendered for --videos and --rollouts with the dense "
          "or sparse reward.");
ABSL_FLAG(std::string, render_detail, "reference",
          "Tessellation of the rendered frames: reference or fast (sim/sim.h "
          "SimRenderDetail; docs/SIM.md). Use the detail the served model was trained on.");
ABSL_FLAG(int64_t, total_steps, 100000, "learn: environment steps of training.");
ABSL_FLAG(int64_t, random_steps, 5000, "learn: uniform random actions first.");
ABSL_FLAG(int64_t, eval_every, 5000, "learn: environment steps between evaluations.");
ABSL_FLAG(int, eval_episodes, 10, "learn: episodes per evaluation (fixed seeds).");
ABSL_FLAG(uint64_t, train_seed, 0, "learn: the agent's seed (networks, exploration, replay) and "
          "the block of training-episode seeds.");
ABSL_FLAG(int, hidden, 128, "learn: width of the two hidden layers of actor and critics.");
ABSL_FLAG(int, batch, 128, "learn: SAC batch size.");
ABSL_FLAG(int, updates_per_step, 1, "learn: SAC updates per environment step after the random "
          "steps (the update-to-data ratio).");
ABSL_FLAG(uint64_t, eval_seed_base, 20000000, "learn: evaluation episode i resets with seed "
          "eval_seed_base + i. The reported learner cells use the default; choose SAC's settings "
          "on another block (docs/CONTROL.md \"Seeds\": 21000000).");
ABSL_FLAG(int64_t, checkpoint_every, 10000, "learn: save the agent and its replay buffer this "
          "often (environment steps); a run started again continues from it.");
ABSL_FLAG(bool, quiet, false, "No per-episode lines.");

namespace reds::control {
namespace {

constexpr int kExitError = 1;
constexpr int kExitUsage = 2;

int Usage(const std::string& message) {
  std::cerr << "reds-control: " << message << " (--help for the flags)\n";
  return kExitUsage;
}

int Fail(const std::string& what, const absl::Status& status) {
  std::cerr << "reds-control: " << what << ": " << absl::StatusCodeToString(status.code()) << ": "
            << status.message() << "\n";
  return kExitError;
}

absl::StatusOr<std::vector<uint64_t>> ParseSeeds(const std::string& text) {
  std::vector<uint64_t> seeds;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
    std::vector<std::string> range = absl::StrSplit(part, '-');
    uint64_t a = 0, b = 0;
    if (range.size() == 1 && absl::SimpleAtoi(range[0], &a)) {
      seeds.push_back(a);
    } else if (range.size() == 2 && absl::SimpleAtoi(range[0], &a) &&
               absl::SimpleAtoi(range[1], &b) && a <= b && b - a < 100000) {
      for (uint64_t s = a; s <= b; ++s) seeds.push_back(s);
    } else {
      return absl::InvalidArgumentError(absl::StrCat("--seeds: cannot read '", part, "'"));
    }
  }
  if (seeds.empty()) return absl::InvalidArgumentError("--seeds names no seed");
  return seeds;
}

// A file-name-safe form of a reward name ("served:push@3" -> "served-push-3").
std::string Slug(std::string text) {
  for (char& c : text) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '_' && c != '.') c = '-';
  }
  return text;
}

PlannerOptions PlannerFromFlags() {
  PlannerOptions p;
  p.method = absl::GetFlag(FLAGS_method);
  p.candidates = absl::GetFlag(FLAGS_candidates);
  p.horizon = absl::GetFlag(FLAGS_horizon);
  p.replan_every = absl::GetFlag(FLAGS_replan_every);
  p.iterations = absl::GetFlag(FLAGS_iterations);
  p.init_std = absl::GetFlag(FLAGS_init_std);
  p.min_std = std::min(p.min_std, p.init_std);
  p.temperature = absl::GetFlag(FLAGS_temperature);
  p.elites = absl::GetFlag(FLAGS_elites);
  p.smoothing = absl::GetFlag(FLAGS_smoothing);
  p.keep_elites = absl::GetFlag(FLAGS_keep_elites);
  p.execute = absl::GetFlag(FLAGS_execute);
  p.score_chunks = absl::GetFlag(FLAGS_score_chunks);
  return p;
}

// The name a reward's records, cells and runs go under: the source's name,
// and the render detail where it is not the reference, so that fast frames
// make cells of their own (the reference keeps the names, and so the folders
// and summaries, of the records made before the detail existed).
std::string RewardLabel(const std::string& source_name, SimRenderDetail detail) {
  return detail == SimRenderDetail::kReference
             ? source_name
             : absl::StrCat(source_name, " render_", SimRenderDetailName(detail));
}

std::string PlannerSettings(const PlannerOptions& p, int max_steps, bool monotonic) {
  return absl::StrFormat(
      "method=%s candidates=%d horizon=%d replan_every=%d iterations=%d init_std=%g "
      "min_std=%g temperature=%g elites=%d keep_elites=%d execute=%s smoothing=%g discount=%g "
      "max_steps=%d monotonic=%d",
      p.method, p.candidates, p.horizon, p.replan_every, p.iterations, p.init_std, p.min_std,
      p.temperature, p.elites, p.keep_elites, p.execute, p.smoothing, p.discount, max_steps, monotonic ? 1 : 0);
}

// The reward of --reward for `task`; a served one connects (once) through
// *client and opens its own session.
absl::StatusOr<std::unique_ptr<RewardSource>> MakeSource(const RewardSpec& spec,
                                                         const SimTaskInfo& task,
                                                         std::unique_ptr<client::Client>* client) {
  if (spec.kind == RewardSpec::Kind::kDense) return MakeDenseReward();
  if (spec.kind == RewardSpec::Kind::kSparse) return MakeSparseReward();
  if (*client == nullptr) {
    client::Options options;
    absl::StatusOr<std::string> token = LoadAccessToken(absl::GetFlag(FLAGS_token_file));
    if (!token.ok()) return token.status();
    options.access_token = *std::move(token);
    options.call_deadline = absl::Seconds(120);
    absl::StatusOr<std::unique_ptr<client::Client>> connected =
        client::Client::Connect(absl::GetFlag(FLAGS_server), options);
    if (!connected.ok()) return connected.status();
    *client = *std::move(connected);
  }
  ServedRewardOptions served = spec.served;
  served.monotonic = absl::GetFlag(FLAGS_monotonic);
  served.confidence_penalty = absl::GetFlag(FLAGS_confidence_penalty);
  served.instructions = task.instructions;
  return MakeServedReward(client->get(), served);
}

int Summary(const std::string& dir) {
  absl::StatusOr<std::vector<EpisodeRecord>> records =
      std::filesystem::is_directory(dir + "/episodes") ? ReadRecords(dir + "/episodes")
                                          : std::vector<EpisodeRecord>();
  if (!records.ok()) return Fail("reading the records", records.status());
  absl::StatusOr<std::vector<LearnerRun>> runs = ReadLearnerRuns(dir);
  if (!runs.ok()) return Fail("reading the learning curves", runs.status());
  std::string md = absl::StrCat(
      "# Control campaign: ", dir, "\n\n", records->size(), " episode records (",
      "success = SimObservation::success at the last step; 95 % Wilson intervals; exploited = "
      "failed episodes whose return under the reward beats the median scripted-expert "
      "episode's under the same reward).\n\n",
      records->empty() ? "" : SummaryMarkdown(Summarise(*records)));
  if (!runs->empty()) {
    absl::StrAppend(&md, "## Learner runs\n\n", runs->size(), " runs (learn/<task>/<reward>/seed-<n>; "
                    "each task's curves together in learn/<task>/learning_curves.png).\n\n",
                    LearnerSummaryMarkdown(*runs));
    std::set<std::string> tasks;
    for (const LearnerRun& r : *runs) tasks.insert(r.task);
    for (const std::string& task : tasks) {
      const std::string png = absl::StrCat(dir, "/learn/", task, "/learning_curves.png");
      if (absl::Status s = WriteLearnerComparisonPlot(
              MeanCurves(*runs, task), absl::StrCat("SAC on ", task, ": every reward"), png);
          !s.ok()) {
        return Fail("drawing the learning curves", s);
      }
    }
  }
  if (absl::Status s = WriteFileAtomic(dir + "/summary.md", md); !s.ok()) {
    return Fail("writing summary.md", s);
  }
  std::cout << md << "wrote " << dir << "/summary.md\n";
  return 0;
}

int Plan() {
  absl::StatusOr<SimTaskInfo> task = FindSimTask(absl::GetFlag(FLAGS_task));
  if (!task.ok()) return Usage(std::string(task.status().message()));
  absl::StatusOr<RewardSpec> spec = ParseRewardSpec(absl::GetFlag(FLAGS_reward));
  if (!spec.ok()) return Usage(std::string(spec.status().message()));
  absl::StatusOr<std::vector<uint64_t>> seeds = ParseSeeds(absl::GetFlag(FLAGS_seeds));
  if (!seeds.ok()) return Usage(std::string(seeds.status().message()));
  const std::string agent = absl::GetFlag(FLAGS_agent);
  if (agent != "planner" && agent != "expert") return Usage("--agent must be planner or expert");
  const std::string videos = absl::GetFlag(FLAGS_videos);
  if (videos != "none" && videos != "failed" && videos != "all") {
    return Usage("--videos must be none, failed or all");
  }
  absl::StatusOr<RolloutLabels> rollout_labels = ParseRolloutLabels(absl::GetFlag(FLAGS_rollout_labels));
  if (!rollout_labels.ok()) return Usage(std::string(rollout_labels.status().message()));
  std::unique_ptr<DatasetWriter> rollouts;
  if (!absl::GetFlag(FLAGS_rollouts).empty()) {
    absl::StatusOr<std::unique_ptr<DatasetWriter>> writer = DatasetWriter::Create(absl::GetFlag(FLAGS_rollouts));
    if (!writer.ok()) return Fail("opening the --rollouts dataset", writer.status());
    rollouts = *std::move(writer);
  }
  const PlannerOptions planner_options = PlannerFromFlags();
  if (absl::Status s = planner_options.Validate(); !s.ok()) return Usage(std::string(s.message()));
  const int max_steps = absl::GetFlag(FLAGS_max_steps);
  const bool monotonic = absl::GetFlag(FLAGS_monotonic);

  // The reward source (a served one opens its session now: it names the
  // cameras to render).
  std::unique_ptr<client::Client> client;
  absl::StatusOr<std::unique_ptr<RewardSource>> made = MakeSource(*spec, *task, &client);
  if (!made.ok()) return Fail("opening the reward", made.status());
  std::unique_ptr<RewardSource> source = *std::move(made);
  absl::StatusOr<SimRenderDetail> detail = ParseSimRenderDetail(absl::GetFlag(FLAGS_render_detail));
  if (!detail.ok()) return Usage(std::string(detail.status().message()));
  SimOptions sim;
  sim.max_steps = max_steps;
  sim.render_detail = *detail;
  sim.cameras = source->cameras();
  if (source->frame_size() > 0) sim.image_size = source->frame_size();
  if (sim.cameras.empty() && (videos != "none" || rollouts != nullptr)) {
    sim.cameras = absl::StrSplit(absl::GetFlag(FLAGS_render_cameras), ',', absl::SkipEmpty());
    sim.image_size = absl::GetFlag(FLAGS_image_size);
  }
  absl::StatusOr<std::unique_ptr<SimEnvironment>> env = SimEnvironment::Create(task->name, sim);
  if (!env.ok()) return Fail("creating the simulation", env.status());
  if (!source->needs_frames()) (*env)->set_rendering(false);

  const std::string out = absl::GetFlag(FLAGS_out);
  const std::string split = absl::GetFlag(FLAGS_split);
  const std::string label = RewardLabel(source->name(), sim.render_detail);
  const std::string cell = absl::StrCat(out, "/episodes/", split, "/", task->name, "/", Slug(label));
  const std::string media = absl::StrCat(out, "/media/", split, "/", task->name, "/", Slug(label));
  const std::string settings = PlannerSettings(planner_options, max_steps, monotonic);
  Planner planner(planner_options);
  std::vector<std::string> agents = {agent};
  if (absl::GetFlag(FLAGS_expert_reference) && agent == "planner") agents.insert(agents.begin(), "expert");

  std::cout << absl::StrFormat("reds-control: %s on %s, reward %s, %d seeds (%s), cameras %s; "
                               "records in %s\n",
                               absl::StrJoin(agents, " + "), task->name, label,
                               seeds->size(), split,
                               sim.cameras.empty() ? "none" : absl::StrJoin(sim.cameras, ","), cell);
  const auto start = std::chrono::steady_clock::now();
  int done = 0, ran = 0, successes = 0;
  const int total = static_cast<int>(seeds->size() * agents.size());
  for (const std::string& who : agents) {
    const std::string who_settings = who == "expert" ? absl::StrCat("expert max_steps=", max_steps, " monotonic=", monotonic) : settings;
    for (uint64_t seed : *seeds) {
      const std::string path = absl::StrCat(cell, "/", who, "-", seed, ".json");
      absl::StatusOr<EpisodeRecord> existing = ReadRecord(path);
      if (existing.ok() && existing->settings == who_settings) {
        ++done;
        successes += existing->success;
        continue;  // resumed: already measured with these settings
      }
      const bool keep = videos != "none" || (rollouts != nullptr && who == "planner");
      absl::StatusOr<EpisodeResult> episode =
          who == "expert" ? RunExpertEpisode(**env, *source, seed, keep)
                          : RunPlannedEpisode(**env, *source, planner, seed,
                                              EpisodeOptions{keep, nullptr});
      if (!episode.ok()) return Fail(absl::StrCat(who, " episode, seed ", seed), episode.status());
      if (rollouts != nullptr && who == "planner") {
        // Written before the record: a resumed campaign never skips an
        // episode whose rollout is missing (it may write it twice instead).
        absl::StatusOr<std::string> id = AddRollout(*rollouts, *episode, *task, *rollout_labels);
        if (!id.ok()) return Fail("adding the rollout", id.status());
      }
      if (videos == "all" || (videos == "failed" && !episode->success)) {
        std::error_code ec;
        std::filesystem::create_directories(media, ec);
        const std::string title = absl::StrFormat("%s seed %d: %s on reward %s (%s)", task->name, seed, who,
                                                  label, episode->success ? "solved" : "failed");
        if (absl::Status s = WriteEpisodeMedia(*episode, *task, title,
                                               absl::StrCat(media, "/", who, "-", seed));
            !s.ok()) {
          return Fail("writing the episode's media", s);
        }
      }
      EpisodeRecord record = ToRecord(*episode, who, split, task->num_subtasks(), who_settings);
      record.source = label;
      if (absl::Status s = WriteRecord(record, path); !s.ok()) return Fail("writing a record", s);
      ++done;
      ++ran;
      successes += episode->success;
      const double elapsed =
          std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      const double eta = elapsed / ran * (total - done);
      if (!absl::GetFlag(FLAGS_quiet)) {
        std::cout << absl::StrFormat(
            "[%d/%d] %s seed %d: %s, subtasks %d/%d, return %.2f (dense %.1f), plan %.0f ms/step, "
            "%.0f windows/s, %.0f s; ETA %.0f s\n",
            done, total, who, seed, episode->success ? "solved" : "failed",
            episode->subtasks_reached, task->num_subtasks(), episode->episode_return,
            episode->dense_return, 1000 * episode->plan_s_per_step, episode->windows_per_s,
            episode->wall_s, eta);
        std::cout.flush();
      }
    }
  }
  std::cout << absl::StrFormat("reds-control: %d/%d episodes solved (%d run now, %d resumed)\n",
                               successes, total, ran, total - ran);
  return Summary(out);
}

int Learn() {
  absl::StatusOr<SimTaskInfo> task = FindSimTask(absl::GetFlag(FLAGS_task));
  if (!task.ok()) return Usage(std::string(task.status().message()));
  absl::StatusOr<RewardSpec> spec = ParseRewardSpec(absl::GetFlag(FLAGS_reward));
  if (!spec.ok()) return Usage(std::string(spec.status().message()));
  absl::StatusOr<SimRenderDetail> detail = ParseSimRenderDetail(absl::GetFlag(FLAGS_render_detail));
  if (!detail.ok()) return Usage(std::string(detail.status().message()));
  LearnerOptions options;
  options.task = task->name;
  options.sim.max_steps = absl::GetFlag(FLAGS_max_steps);
  options.sim.render_detail = *detail;
  options.total_steps = absl::GetFlag(FLAGS_total_steps);
  options.random_steps = absl::GetFlag(FLAGS_random_steps);
  options.eval_every = absl::GetFlag(FLAGS_eval_every);
  options.eval_episodes = absl::GetFlag(FLAGS_eval_episodes);
  options.checkpoint_every = absl::GetFlag(FLAGS_checkpoint_every);
  options.updates_per_step = absl::GetFlag(FLAGS_updates_per_step);
  options.eval_seed_base = absl::GetFlag(FLAGS_eval_seed_base);
  const uint64_t seed = absl::GetFlag(FLAGS_train_seed);
  options.sac.seed = seed;
  options.train_seed_base += 100000 * seed;
  const int hidden = absl::GetFlag(FLAGS_hidden);
  options.sac.actor_hidden = options.sac.critic_hidden = {hidden, hidden};
  options.sac.batch_size = absl::GetFlag(FLAGS_batch);
  options.sac.normalize_observations = true;
  std::unique_ptr<client::Client> client;
  // The source's name picks the folder: the factory's first source names it.
  absl::StatusOr<std::unique_ptr<RewardSource>> probe = MakeSource(*spec, *task, &client);
  if (!probe.ok()) return Fail("opening the reward", probe.status());
  const std::string name = (*probe)->name();
  probe->reset();
  options.out_dir = absl::StrCat(absl::GetFlag(FLAGS_out), "/learn/", task->name, "/",
                                 Slug(RewardLabel(name, options.sim.render_detail)), "/seed-", seed);
  if (absl::Status s = options.Validate(); !s.ok()) return Usage(std::string(s.message()));
  std::cout << absl::StrFormat("reds-control learn: SAC on %s, reward %s, %d steps, seed %d -> %s\n",
                               task->name, name, options.total_steps, seed, options.out_dir);
  const bool quiet = absl::GetFlag(FLAGS_quiet);
  absl::StatusOr<LearnerResult> result = RunLearner(
      options, [&] { return MakeSource(*spec, *task, &client); },
      [&](const LearnerProgress& p) {
        if (quiet && !p.evaluated) return;
        std::string line = absl::StrFormat("step %d/%d  %.0f steps/s  ETA %.0f s", p.env_steps,
                                           p.total_steps, p.steps_per_second, p.eta_seconds);
        if (p.has_losses) {
          absl::StrAppend(&line, absl::StrFormat("  critic %.3f actor %.3f alpha %.3f Q %.2f",
                                                 p.losses.critic, p.losses.actor, p.losses.alpha,
                                                 p.losses.mean_q));
        }
        if (p.evaluated) {
          absl::StrAppend(&line, absl::StrFormat("  | eval: success %.0f %%, return %.1f, dense %.1f",
                                                 100 * p.latest_eval.success_rate,
                                                 p.latest_eval.mean_return,
                                                 p.latest_eval.mean_dense_return));
        }
        std::cout << line << "\n";
        std::cout.flush();
      });
  if (!result.ok()) return Fail("learning", result.status());
  const LearningCurvePoint& last = result->curve.back();
  std::cout << absl::StrFormat("reds-control learn: final success %.0f %% at %d steps%s; wrote %s, %s\n",
                               100 * last.success_rate, last.env_steps,
                               result->resumed_from > 0
                                   ? absl::StrCat(" (resumed from ", result->resumed_from, ")")
                                   : "",
                               result->csv_path, result->png_path);
  return 0;
}

}  // namespace
}  // namespace reds::control

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "agents on a reward served by reds-server, or on the suite's dense or sparse reward:\n"
      "  reds-control plan --task TASK --reward dense|sparse|served:MODEL[@V|:LABEL]\n"
      "      --seeds A-B --split validation|test --out DIR [--expert_reference] [--videos failed]\n"
      "      [--method mppi|cem --candidates N --horizon H --replan_every R ...]\n"
      "  reds-control learn --task TASK --reward ... --total_steps N --train_seed S --out DIR\n"
      "  reds-control summary --in DIR");
  std::vector<char*> rest = absl::ParseCommandLine(argc, argv);
  if (rest.size() != 2) {
    std::cerr << "reds-control: give one command: plan, learn or summary (--help)\n";
    return 2;
  }
  const std::string command = rest[1];
  if (command == "plan") return reds::control::Plan();
  if (command == "learn") return reds::control::Learn();
  if (command == "summary") {
    const std::string in = absl::GetFlag(FLAGS_in).empty() ? absl::GetFlag(FLAGS_out) : absl::GetFlag(FLAGS_in);
    return reds::control::Summary(in);
  }
  std::cerr << "reds-control: unknown command '" << command << "' (plan, learn or summary)\n";
  return 2;
}
