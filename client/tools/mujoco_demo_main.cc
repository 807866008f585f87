// reds-mujoco-demo: a live client. It runs one episode of a MuJoCo task of
// the suite (expert, suboptimal or random policy), streams every step's
// camera frames to the reward server as it simulates (reds/client.h, with
// --pipeline N steps in flight), prints step, reward, inferred and true
// subtask, and writes a reward plot (PNG, true subtasks shaded, failure
// phase hatched), an MP4 with reward and subtask drawn on the frames, and a
// CSV. The control-loop latency it saw (send -> reply) is printed at the end.
//
//   reds-mujoco-demo --server 127.0.0.1:50051 --model drawer_open --task drawer_open
//                    --policy suboptimal --seed 7 --out demo-live
//
// Exit codes: 0 ok, 1 RPC or simulation error, 2 bad usage.
#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <cctype>
#include <cstdlib>
#include <random>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "client/channel.h"
#include "model/file_util.h"
#include "model/plot.h"
#include "opencv2/imgproc.hpp"
#include "opencv2/videoio.hpp"
#include "reds/client.h"
#include "sim/sim.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051",
          "Server target: host:port, ipv4:HOST:P1,HOST:P2 or dns:///NAME:PORT.");
ABSL_FLAG(std::string, load_balancing, "", "gRPC load balancing over the target's addresses: "
          "empty (pick_first) or round_robin.");
ABSL_FLAG(std::string, model, "", "Model name on the server (required).");
ABSL_FLAG(int64_t, version, 0, "Model version (> 0); 0 = --label or the default.");
ABSL_FLAG(std::string, label, "", "Model version label, e.g. stable.");
ABSL_FLAG(std::string, task, "drawer_open", "Suite task to simulate (reds-sim tasks).");
ABSL_FLAG(std::string, policy, "expert", "expert, suboptimal, unseen (failures no training "
          "data shows: docs/SIM.md) or random.");
ABSL_FLAG(uint64_t, seed, 1, "Episode seed (scene and perturbations).");
ABSL_FLAG(std::string, cameras, "", "Cameras to render and send; empty = the model's.");
ABSL_FLAG(std::string, variants, "", "Visual variants: lighting, table, camera, distractors "
          "or all (comma-separated).");
ABSL_FLAG(int, max_steps, 150, "Environment steps per episode; below the suite's 150 the "
          "episode has no failure phase (it is cut short, not failed).");
ABSL_FLAG(int, pipeline, 1, "Steps in flight: 1 waits for each reply before the next step; "
          "N > 1 sends step t + 1 before the reply to t arrived.");
ABSL_FLAG(bool, monotonic, false, "Use the monotonic subtask cursor (failure detection).");
ABSL_FLAG(int, step_deadline_ms, 5000, "Longest wait for one step's reply.");
ABSL_FLAG(std::string, out, "mujoco-demo-out", "Output folder: reward.png, episode.mp4, steps.csv.");
ABSL_FLAG(bool, quiet, false, "Only the summary, no line per step.");
ABSL_FLAG(std::string, tls_ca, "", "PEM CA file: connect with TLS.");
ABSL_FLAG(std::string, token_file, "", "File with the access token (or $REDS_TOKEN).");

namespace reds {
namespace {

constexpr int kExitRpc = 1;
constexpr int kExitUsage = 2;

int Usage(const std::string& message) {
  std::cerr << "reds-mujoco-demo: " << message << " (--help for the flags)\n";
  return kExitUsage;
}

int Fail(const std::string& what, const absl::Status& status) {
  std::cerr << "reds-mujoco-demo: " << what << ": " << absl::StatusCodeToString(status.code())
            << ": " << status.message() << "\n";
  return kExitRpc;
}

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(std::ceil(q * v.size())) - 1);
  return v[i];
}

// One step as the episode went: what was sent and what came back.
struct StepRecord {
  cv::Mat frame;  // first camera, RGB (for the video)
  int true_subtask = 0;
  double dense_reward = 0;
  client::StepReply reply;
  double latency_ms = 0;  // send -> reply
  bool answered = false;
};

// The video frame of step t: the first camera scaled up, with the reward,
// the inferred and true subtask, and a reward bar drawn on it.
cv::Mat VideoFrame(const StepRecord& s, int t, const std::vector<std::string>& instructions) {
  const auto name = [&](int k) {
    return k >= 0 && k < static_cast<int>(instructions.size()) ? instructions[k] : std::string("?");
  };
  std::vector<CaptionLine> lines;
  lines.push_back(
      {absl::StrFormat("step %d  reward %.3f  confidence %s%s", t, s.reply.reward,
                       std::isnan(s.reply.confidence) ? "-"
                                                      : absl::StrFormat("%.2f", s.reply.confidence),
                       s.reply.failed ? "  FAILED" : ""),
       s.reply.failed ? cv::Scalar(0, 0, 200) : cv::Scalar(30, 30, 30)});
  lines.push_back({absl::StrCat("inferred ", s.reply.subtask, ": ", name(s.reply.subtask)).substr(0, 60),
                   SubtaskBandColor(s.reply.subtask) * 0.6});
  lines.push_back({absl::StrCat("true     ", s.true_subtask, ": ", name(s.true_subtask)).substr(0, 60)});
  // The bar over the top of the image: the normalised reward in [0, 1].
  return CaptionedFrame(s.frame, lines, s.reply.normalized_reward);
}

// Checks the flags that need no connection; 0 or the usage exit code.
int CheckFlags() {
  if (absl::GetFlag(FLAGS_model).empty()) return Usage("--model is required");
  const int pipeline = absl::GetFlag(FLAGS_pipeline);
  if (pipeline < 1 || pipeline > 64) return Usage("--pipeline must be in [1, 64]");
  if (absl::GetFlag(FLAGS_step_deadline_ms) <= 0) return Usage("--step_deadline_ms must be > 0");
  const std::string policy = absl::GetFlag(FLAGS_policy);
  if (policy != "expert" && policy != "suboptimal" && policy != "unseen" && policy != "random") {
    return Usage("--policy must be expert, suboptimal, unseen or random");
  }
  return 0;
}

// The client the flags describe (deadline, load balancing, TLS, token);
// 0 or the usage exit code.
int Connect(std::unique_ptr<client::Client>* client) {
  client::Options options;
  options.step_deadline = absl::Milliseconds(absl::GetFlag(FLAGS_step_deadline_ms));
  options.load_balancing = absl::GetFlag(FLAGS_load_balancing);
  if (!absl::GetFlag(FLAGS_tls_ca).empty()) {
    absl::StatusOr<std::string> ca = ReadFile(absl::GetFlag(FLAGS_tls_ca));
    if (!ca.ok()) return Usage(std::string(ca.status().message()));
    options.use_tls = true;
    options.tls_root_certs = *ca;
  }
  // reds/client.h takes the token itself; the channel helper reads the file
  // or $REDS_TOKEN as every command-line tool of the project does.
  absl::StatusOr<std::string> token = LoadAccessToken(absl::GetFlag(FLAGS_token_file));
  if (!token.ok()) return Usage(std::string(token.status().message()));
  options.access_token = *std::move(token);
  absl::StatusOr<std::unique_ptr<client::Client>> connected =
      client::Client::Connect(absl::GetFlag(FLAGS_server), options);
  if (!connected.ok()) return Usage(std::string(connected.status().message()));
  *client = *std::move(connected);
  return 0;
}

// The session of the flags' model for `task` as the simulator states it.
client::SessionConfig SessionFor(const SimTaskInfo& task) {
  client::SessionConfig config;
  config.model = absl::GetFlag(FLAGS_model);
  config.version = absl::GetFlag(FLAGS_version);
  config.label = absl::GetFlag(FLAGS_label);
  config.instructions = task.instructions;  // the task as the simulator states it
  config.monotonic = absl::GetFlag(FLAGS_monotonic);
  config.max_in_flight = absl::GetFlag(FLAGS_pipeline);
  config.routing_key = absl::StrCat(task.name, "-", absl::GetFlag(FLAGS_seed));
  for (absl::string_view c : absl::StrSplit(absl::GetFlag(FLAGS_cameras), ',', absl::SkipEmpty())) {
    config.cameras.emplace_back(c);
  }
  return config;
}

// What to render: the session's cameras and frame size, the flags' episode
// length and visual variants.
SimOptions SimulationFor(const client::SessionInfo& info) {
  SimOptions sim;
  sim.cameras = info.cameras;
  sim.image_size = info.frame_size;
  sim.max_steps = absl::GetFlag(FLAGS_max_steps);
  for (absl::string_view v : absl::StrSplit(absl::GetFlag(FLAGS_variants), ',', absl::SkipEmpty())) {
    if (v == "lighting" || v == "all") sim.variants.lighting = true;
    if (v == "table" || v == "all") sim.variants.table_colour = true;
    if (v == "camera" || v == "all") sim.variants.camera_pose = true;
    if (v == "distractors" || v == "all") sim.variants.distractors = true;
  }
  return sim;
}

// One episode simulated and streamed step by step: every step's frames are
// sent as they are rendered, with up to `pipeline` steps in flight, and each
// reply is matched to its step.
class LiveEpisode {
 public:
  LiveEpisode(client::Session* session, int pipeline, int num_subtasks, bool expert, bool quiet)
      : session_(*session), pipeline_(pipeline), num_subtasks_(num_subtasks), expert_(expert),
        quiet_(quiet) {}

  // Runs the episode from `obs` (the reset observation) until the
  // environment is done; `policy` acts, or uniform random actions without
  // one. 0 or the RPC / simulation exit code.
  int Run(SimEnvironment& env, SimPolicy* policy, uint64_t seed, SimObservation obs) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> uniform(-1.0, 1.0);
    const auto start = std::chrono::steady_clock::now();
    for (int t = 0;; ++t) {
      Record(obs);
      if (session_.in_flight() >= pipeline_) {
        if (absl::Status s = ReceiveOne(); !s.ok()) return Fail(absl::StrCat("step ", received_), s);
      }
      sent_at_.push_back(std::chrono::steady_clock::now());
      if (absl::Status s = session_.Send(Views(obs)); !s.ok()) return Fail(absl::StrCat("sending step ", t), s);
      if (pipeline_ == 1) {
        if (absl::Status s = ReceiveOne(); !s.ok()) return Fail(absl::StrCat("step ", t), s);
      }
      if (obs.done) break;
      std::array<double, 4> action;
      if (policy != nullptr) {
        action = policy->Act(obs);
      } else {
        for (double& a : action) a = uniform(rng);
      }
      absl::StatusOr<SimObservation> next = env.Step(action);
      if (!next.ok()) return Fail("simulating", next.status());
      obs = *std::move(next);
    }
    while (session_.in_flight() > 0) {
      if (absl::Status s = ReceiveOne(); !s.ok()) return Fail(absl::StrCat("step ", received_), s);
    }
    wall_s_ = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    success_ = obs.success;
    return 0;
  }

  const std::vector<StepRecord>& steps() const { return steps_; }
  const std::vector<int>& labels() const { return labels_; }
  bool success() const { return success_; }
  double wall_seconds() const { return wall_s_; }

 private:
  // The step's record before it is sent: its first camera's frame, its true
  // subtask (experts latch completed subtasks, others are honest), the
  // suite's dense reward.
  void Record(const SimObservation& obs) {
    latched_ = std::max(latched_, std::min(obs.completed, num_subtasks_ - 1));
    labels_.push_back(expert_ ? latched_ : obs.subtask);
    StepRecord record;
    record.frame = obs.frames[0].clone();
    record.true_subtask = labels_.back();
    record.dense_reward = obs.dense_reward;
    steps_.push_back(std::move(record));
  }

  std::vector<client::ImageView> Views(const SimObservation& obs) const {
    const std::vector<std::string>& cameras = session_.info().cameras;
    std::vector<client::ImageView> views;
    for (size_t c = 0; c < obs.frames.size(); ++c) {
      const cv::Mat& f = obs.frames[c];
      views.push_back({f.data, f.rows, f.cols, f.step[0], client::PixelFormat::kRGB, cameras[c]});
    }
    return views;
  }

  // The oldest reply, into its step's record (and a line unless quiet).
  absl::Status ReceiveOne() {
    absl::StatusOr<client::StepReply> reply = session_.Receive();
    if (!reply.ok()) return reply.status();
    StepRecord& s = steps_[received_];
    s.reply = *reply;
    s.answered = true;
    s.latency_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() -
                                                             sent_at_[received_]).count();
    if (reply->episode_restarted) {
      std::cout << "  (the session was reopened at step " << received_
                << ": the server's window history restarted)\n";
    }
    if (!quiet_) {
      std::cout << absl::StrFormat("step %3d  reward %7.3f  subtask %d (true %d)%s  %.1f ms\n",
                                   received_, s.reply.reward, s.reply.subtask, s.true_subtask,
                                   s.reply.failed ? "  FAILED" : "", s.latency_ms);
    }
    ++received_;
    return absl::OkStatus();
  }

  client::Session& session_;
  const int pipeline_;
  const int num_subtasks_;
  const bool expert_;
  const bool quiet_;
  std::vector<StepRecord> steps_;
  std::vector<std::chrono::steady_clock::time_point> sent_at_;
  std::vector<int> labels_;
  int latched_ = 0;
  size_t received_ = 0;
  double wall_s_ = 0.0;
  bool success_ = false;
};

// What the outputs report besides the steps.
struct EpisodeSummary {
  std::string title;
  std::vector<std::string> instructions;
  int failed_from = -1;
};

// steps.csv: one row per step; also collects the latencies and the subtask
// precision before the failure phase. Returns false when it cannot be written.
bool WriteStepsCsv(const std::string& path, const std::vector<StepRecord>& steps, int failed_from,
                   std::vector<double>* latencies, int* correct, int* counted) {
  std::ofstream csv(path);
  csv << "step,reward,normalized_reward,raw_reward,subtask,true_subtask,dense_reward,failed,"
         "in_failure_phase,latency_ms,server_us,confidence\n";
  for (size_t t = 0; t < steps.size(); ++t) {
    const StepRecord& s = steps[t];
    latencies->push_back(s.latency_ms);
    const bool in_failure = failed_from >= 0 && static_cast<int>(t) >= failed_from;
    if (!in_failure) {
      ++*counted;
      *correct += s.reply.subtask == s.true_subtask;
    }
    csv << absl::StrFormat("%d,%.6f,%.6f,%.6f,%d,%d,%.6f,%d,%d,%.3f,%d,%.6g\n", t, s.reply.reward,
                           s.reply.normalized_reward, s.reply.raw_reward, s.reply.subtask,
                           s.true_subtask, s.dense_reward, s.reply.failed ? 1 : 0,
                           in_failure ? 1 : 0, s.latency_ms, s.reply.server_us,
                           s.reply.confidence);
  }
  csv.close();
  return static_cast<bool>(csv);
}

// reward.png: the reward, true subtasks shaded, inferred strip, confidence
// strip, failure phase hatched.
absl::Status WritePlot(const std::string& path, const std::vector<StepRecord>& steps,
                       const EpisodeSummary& summary) {
  RewardPlotData plot;
  plot.title = summary.title;
  plot.subtask_names = summary.instructions;
  plot.failed_from = summary.failed_from;
  for (const StepRecord& s : steps) {
    plot.reward.push_back(s.reply.reward);
    plot.true_subtask.push_back(s.true_subtask);
    plot.inferred_subtask.push_back(s.reply.subtask);
    plot.confidence.push_back(s.reply.confidence);  // NaN steps are left blank
  }
  return WriteRewardPlot(plot, path);
}

// episode.mp4: every step's VideoFrame at 15 frames per second.
absl::Status WriteVideo(const std::string& path, const std::vector<StepRecord>& steps,
                        const std::vector<std::string>& instructions) {
  cv::VideoWriter video;
  const cv::Mat first = VideoFrame(steps[0], 0, instructions);
  video.open(path, cv::VideoWriter::fourcc('m', 'p', '4', 'v'), 15, first.size());
  if (!video.isOpened()) return absl::InternalError("OpenCV cannot open " + path);
  for (size_t t = 0; t < steps.size(); ++t) video.write(VideoFrame(steps[t], static_cast<int>(t), instructions));
  video.release();
  return absl::OkStatus();
}

// The CSV, the plot and the video in --out, then the summary lines; 0 or the
// exit code.
int WriteOutputs(const LiveEpisode& episode, const EpisodeSummary& summary, int64_t reconnects) {
  const std::string out = absl::GetFlag(FLAGS_out);
  std::error_code ec;
  std::filesystem::create_directories(out, ec);
  if (ec) return Usage(absl::StrCat("cannot create --out ", out, ": ", ec.message()));
  const std::vector<StepRecord>& steps = episode.steps();
  std::vector<double> latencies;
  int correct = 0, counted = 0;
  if (!WriteStepsCsv(out + "/steps.csv", steps, summary.failed_from, &latencies, &correct, &counted)) {
    return Usage(absl::StrCat("cannot write ", out, "/steps.csv"));
  }
  if (absl::Status s = WritePlot(out + "/reward.png", steps, summary); !s.ok()) {
    return Fail("writing the plot", s);
  }
  if (absl::Status s = WriteVideo(out + "/episode.mp4", steps, summary.instructions); !s.ok()) {
    return Fail("writing the video", s);
  }
  std::cout << absl::StrFormat(
      "episode: %d steps, %s%s; subtask precision %.1f %% (frames before the failure phase)\n"
      "control loop: send -> reply p50 %.2f ms, p99 %.2f ms, max %.2f ms (pipeline %d); "
      "%.1f steps/s with simulation and rendering; %d reconnects\n"
      "wrote %s/reward.png, %s/episode.mp4, %s/steps.csv\n",
      steps.size(), episode.success() ? "solved" : "not solved",
      summary.failed_from >= 0 ? absl::StrCat(", failure phase from step ", summary.failed_from) : "",
      counted > 0 ? 100.0 * correct / counted : NAN, Percentile(latencies, 0.5),
      Percentile(latencies, 0.99), Percentile(latencies, 1.0), absl::GetFlag(FLAGS_pipeline),
      steps.size() / episode.wall_seconds(), reconnects, out, out, out);
  return 0;
}

int Run() {
  if (int bad = CheckFlags(); bad != 0) return bad;
  // Connect and open the session first: it says which cameras and frame
  // size the model takes, and so what to render.
  std::unique_ptr<client::Client> client;
  if (int bad = Connect(&client); bad != 0) return bad;
  absl::StatusOr<SimTaskInfo> task = FindSimTask(absl::GetFlag(FLAGS_task));
  if (!task.ok()) return Usage(std::string(task.status().message()));
  absl::StatusOr<std::unique_ptr<client::Session>> opened = client->OpenSession(SessionFor(*task));
  if (!opened.ok()) return Fail("opening the session", opened.status());
  client::Session& session = **opened;
  const client::SessionInfo& info = session.info();

  const SimOptions sim = SimulationFor(info);
  absl::StatusOr<std::unique_ptr<SimEnvironment>> env = SimEnvironment::Create(task->name, sim);
  if (!env.ok()) return Fail("creating the simulation", env.status());
  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  absl::StatusOr<SimObservation> obs = (*env)->Reset(seed);
  if (!obs.ok()) return Fail("resetting the simulation", obs.status());
  const std::string policy_name = absl::GetFlag(FLAGS_policy);
  std::unique_ptr<SimPolicy> policy;
  if (policy_name != "random") policy = MakeSimPolicy(**env, *ParseSimPolicyKind(policy_name), seed);

  std::cout << absl::StrFormat(
      "reds-mujoco-demo: %s, %s policy, seed %d -> model %s version %d (cameras %s, %dx%d, "
      "pipeline %d, session %s)\n",
      task->name, policy_name, seed, info.model, info.version, absl::StrJoin(info.cameras, ","),
      info.frame_size, info.frame_size, absl::GetFlag(FLAGS_pipeline), info.session_id);
  LiveEpisode episode(&session, absl::GetFlag(FLAGS_pipeline), task->num_subtasks(),
                      policy_name == "expert", absl::GetFlag(FLAGS_quiet));
  if (int bad = episode.Run(**env, policy.get(), seed, *std::move(obs)); bad != 0) return bad;
  const absl::Status closed = session.Close();
  if (!closed.ok()) return Fail("closing the session", closed);

  EpisodeSummary summary;
  summary.title = absl::StrFormat("%s, %s policy, seed %d: model %s v%d (live)", task->name,
                                  policy_name, seed, info.model, info.version);
  summary.instructions = info.instructions;
  // The suite's failure phase needs the whole episode: one cut short by
  // --max_steps is not solved yet, not failed.
  const int perturbed = policy != nullptr ? policy->perturbed_from() : 0;
  summary.failed_from = sim.max_steps >= SimOptions().max_steps
                            ? SimFailedFrom(episode.labels(), episode.success(), perturbed)
                            : -1;
  return WriteOutputs(episode, summary, session.reconnects());
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "streams a live MuJoCo episode to the reward server:\n"
      "  reds-mujoco-demo --server HOST:PORT --model NAME --task TASK --policy expert|suboptimal|random\n"
      "      [--seed N] [--cameras front,wrist] [--variants all] [--pipeline N] [--out DIR]");
  std::vector<char*> rest = absl::ParseCommandLine(argc, argv);
  if (rest.size() > 1) {
    std::cerr << "reds-mujoco-demo: unexpected argument " << rest[1] << "\n";
    return 2;
  }
  return reds::Run();
}
