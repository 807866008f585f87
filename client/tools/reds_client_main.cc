// reds-client: a command-line client of the REDS reward server, built on
// client/reward_client.h. `reds-client --help` lists the commands and every
// flag:
//   reds-client score   --model NAME --episode DATASET_DIR/EPISODE_ID  (a Score stream, step by step)
//   reds-client episode --model NAME --episode DATASET_DIR/EPISODE_ID  (one ScoreEpisode call)
//   reds-client list                                                   (models, versions, states, labels)
//   reds-client upload | datasets | train | jobs | watch | cancel | relabel | label | unlabel
//                                                  (the lifecycle: tools/lifecycle_commands.h)
// Exit codes: 0 ok, 1 RPC error (the gRPC code name and message are printed),
// 2 bad usage (unknown command or flag, bad flag value, unreadable episode,
// episode cameras that do not match the model, unwritable CSV file).
//
// Flags are parsed here (not by absl::ParseCommandLine, which exits with 1 on
// a bad flag) through the public absl flag reflection API, so that bad usage
// exits with 2 and --help with 0.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <iterator>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/flags/commandlineflag.h"
#include "absl/flags/flag.h"
#include "absl/flags/reflection.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/time/time.h"
#include "client/frames_opencv.h"
#include "client/reward_client.h"
#include "client/tools/lifecycle_commands.h"
#include "model/dataset.h"
#include "model/file_util.h"
#include "nlohmann/json.hpp"
#include "opencv2/core.hpp"

ABSL_FLAG(std::string, server, "127.0.0.1:50051", "Reward server address host:port.");
ABSL_FLAG(std::string, model, "", "Model name (a folder of the server's repository). Required "
          "for score and episode.");
ABSL_FLAG(int64_t, version, 0, "Model version to use (> 0). 0 = the label, or else the latest "
          "ready version. Not together with --label.");
ABSL_FLAG(std::string, label, "", "Model version label (labels.json), e.g. stable. Not together "
          "with --version.");
ABSL_FLAG(std::string, episode, "", "The episode to score: DATASET_DIR/EPISODE_ID, a dataset "
          "folder (docs/DATASET_FORMAT.md) and an episode id in it, e.g. data/drawer/ep_000003. "
          "Required for score and episode.");
ABSL_FLAG(std::string, load_balancing, "", "gRPC load balancing over the --server target's "
          "addresses (ipv4:H:P1,H:P2 or dns:///NAME:PORT): empty (pick_first) or round_robin.");
ABSL_FLAG(std::string, service, "", "health: the service to check (e.g. reds.v1.RewardService); "
          "empty = the whole server.");
ABSL_FLAG(std::string, task, "", "Score the model's training task of this name. Empty = the "
          "episode's own subtask instructions.");
ABSL_FLAG(bool, monotonic, false, "Monotonic subtask cursor (the subtask only advances).");
ABSL_FLAG(bool, raw, false, "Report the raw reward-head output as `reward` instead of the "
          "normalised reward.");
ABSL_FLAG(bool, png, false, "Send frames as PNG bytes instead of raw RGB.");
ABSL_FLAG(std::string, csv, "", "Write one CSV row per step to this file (step, reward, "
          "raw_reward, normalized_reward, subtask, true_subtask, similarity_0..) instead of "
          "printing a line per step. The summary is still printed.");
ABSL_FLAG(std::string, tls_ca, "", "PEM CA bundle that signed the server's certificate: connect with TLS.");
ABSL_FLAG(bool, tls, false, "Connect with TLS using the system's root certificates.");
ABSL_FLAG(std::string, tls_cert, "", "PEM client certificate for mutual TLS (with --tls_key).");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert.");
ABSL_FLAG(std::string, tls_server_name, "", "Expected server name in its certificate (override).");
ABSL_FLAG(std::string, token_file, "",
          "File holding the access token (sent as \"authorization: Bearer ...\"); or set REDS_TOKEN.");
ABSL_FLAG(int64_t, deadline_ms, 10000, "Deadline of each call in milliseconds: list and "
          "episode calls; a score stream gets this much per step (and for its start).");

namespace reds {
namespace {

constexpr int kExitOk = 0;
constexpr int kExitRpc = 1;
constexpr int kExitUsage = 2;
constexpr char kThisFile[] = "reds_client_main.cc";

constexpr char kUsage[] =
    "reds-client: command-line client of the REDS reward server (reds-server).\n"
    "\n"
    "Usage:\n"
    "  reds-client score   --model NAME [--version N | --label L] --episode DATASET_DIR/EPISODE_ID\n"
    "                      [--monotonic] [--raw] [--png] [--csv OUT.csv] [--task T]\n"
    "      Opens a Score stream and sends the episode's frames step by step; prints one line\n"
    "      per step (step, reward, subtask, model version, server time) and a summary.\n"
    "  reds-client episode --model NAME [--version N | --label L] --episode DATASET_DIR/EPISODE_ID\n"
    "                      [--monotonic] [--raw] [--png] [--csv OUT.csv] [--task T]\n"
    "      Scores the whole episode with one ScoreEpisode call; same output.\n"
    "  reds-client list\n"
    "      Lists the models, their versions with state (READY, LOADING, FAILED + reason,\n"
    "      UNLOADED) and labels.\n"
    "  reds-client health [--service NAME]\n"
    "      gRPC health check (grpc.health.v1): prints SERVING and exits 0, else exits 1\n"
    "      (for container health checks and readiness probes).\n"
    "Every command takes --server (default 127.0.0.1:50051), --deadline_ms, and for a secured\n"
    "server --tls_ca CA.pem [--tls_cert C --tls_key K] and --token_file F (or $REDS_TOKEN).\n"
    "Exit codes: 0 ok, 1 RPC error (gRPC code name and message printed), 2 bad usage.\n";

// ------------------------------ flag parsing ------------------------------

bool IsOurFlag(const absl::CommandLineFlag& flag) {
  return absl::EndsWith(flag.Filename(), kThisFile) ||
         absl::EndsWith(flag.Filename(), "lifecycle_commands.cc");
}

void PrintHelp(std::ostream& out) {
  out << kUsage << kLifecycleUsage << "\nFlags:\n";
  std::vector<const absl::CommandLineFlag*> flags;
  for (const auto& [name, flag] : absl::GetAllFlags()) {
    if (IsOurFlag(*flag)) flags.push_back(flag);
  }
  std::sort(flags.begin(), flags.end(),
            [](const auto* a, const auto* b) { return a->Name() < b->Name(); });
  for (const absl::CommandLineFlag* flag : flags) {
    std::string def = flag->DefaultValue();
    if (flag->IsOfType<std::string>()) def = absl::StrCat("\"", def, "\"");
    out << "  --" << flag->Name() << "  " << flag->Help() << " (default: " << def << ")\n";
  }
}

enum class ParseResult { kOk, kHelp, kError };

// Parses --name=value, --name value (non-bool), --name / --noname (bool);
// "--" ends the flags. Everything else is a positional argument.
ParseResult ParseFlags(int argc, char** argv, std::vector<std::string>* positional,
                       std::string* error) {
  bool flags_done = false;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (flags_done || arg.size() < 2 || arg[0] != '-') {
      positional->push_back(arg);
      continue;
    }
    if (arg == "--") {
      flags_done = true;
      continue;
    }
    std::string body = arg.substr(arg[1] == '-' ? 2 : 1);
    std::optional<std::string> value;
    const size_t eq = body.find('=');
    if (eq != std::string::npos) {
      value = body.substr(eq + 1);
      body = body.substr(0, eq);
    }
    if (body == "help" || body == "helpfull" || body == "helpshort" || body == "h") {
      return ParseResult::kHelp;
    }
    absl::CommandLineFlag* flag = absl::FindCommandLineFlag(body);
    bool negated = false;
    if ((flag == nullptr || !IsOurFlag(*flag)) && absl::StartsWith(body, "no")) {
      flag = absl::FindCommandLineFlag(body.substr(2));
      negated = true;
    }
    if (flag == nullptr || !IsOurFlag(*flag) || (negated && !flag->IsOfType<bool>())) {
      *error = absl::StrCat("unknown flag ", arg);
      return ParseResult::kError;
    }
    if (negated) {
      if (value.has_value()) {
        *error = absl::StrCat("flag ", arg, " takes no value");
        return ParseResult::kError;
      }
      value = "false";
    } else if (!value.has_value()) {
      if (flag->IsOfType<bool>()) {
        value = "true";
      } else if (i + 1 < argc) {
        value = argv[++i];
      } else {
        *error = absl::StrCat("flag ", arg, " needs a value");
        return ParseResult::kError;
      }
    }
    std::string parse_error;
    if (!flag->ParseFrom(*value, &parse_error)) {
      *error = absl::StrCat("bad value for --", flag->Name(), ": ", parse_error);
      return ParseResult::kError;
    }
  }
  return ParseResult::kOk;
}

// ------------------------------ errors ------------------------------

int UsageError(const std::string& message) {
  std::cerr << "reds-client: " << message << "\n(reds-client --help lists commands and flags)\n";
  return kExitUsage;
}

int RpcError(const std::string& what, const absl::Status& status) {
  std::cerr << "reds-client: " << what << " failed: " << absl::StatusCodeToString(status.code())
            << ": " << status.message() << "\n";
  return kExitRpc;
}

// TLS files and the token into `options`; false (after printing why) if a
// file cannot be read.
bool AddSecurity(ClientOptions* options) {
  auto read = [](const std::string& path, std::string* out) {
    absl::StatusOr<std::string> text = ReadFile(path);
    if (!text.ok()) {
      std::cerr << "reds-client: cannot read " << path << ": " << text.status().message() << "\n";
      return false;
    }
    *out = *std::move(text);
    return true;
  };
  options->use_tls = absl::GetFlag(FLAGS_tls);
  if (!absl::GetFlag(FLAGS_tls_ca).empty() && !read(absl::GetFlag(FLAGS_tls_ca), &options->tls_root_certs)) return false;
  if (!absl::GetFlag(FLAGS_tls_cert).empty() && !read(absl::GetFlag(FLAGS_tls_cert), &options->tls_client_cert)) return false;
  if (!absl::GetFlag(FLAGS_tls_key).empty() && !read(absl::GetFlag(FLAGS_tls_key), &options->tls_client_key)) return false;
  options->use_tls |= !options->tls_client_cert.empty();
  options->tls_server_name = absl::GetFlag(FLAGS_tls_server_name);
  absl::StatusOr<std::string> token = LoadAccessToken(absl::GetFlag(FLAGS_token_file));
  if (!token.ok()) {
    std::cerr << "reds-client: " << token.status().message() << "\n";
    return false;
  }
  options->access_token = *std::move(token);
  return true;
}

ClientOptions MakeClientOptions(int64_t steps) {
  ClientOptions options;
  if (!AddSecurity(&options)) std::exit(kExitUsage);
  options.load_balancing = absl::GetFlag(FLAGS_load_balancing);
  const absl::Duration per_call = absl::Milliseconds(absl::GetFlag(FLAGS_deadline_ms));
  options.deadline = per_call;
  options.stream_deadline = per_call * (steps + 1);
  return options;
}

// ------------------------------ episodes ------------------------------

struct LoadedEpisode {
  std::unique_ptr<Dataset> dataset;
  const Episode* episode = nullptr;
};

// Opens DATASET_DIR/EPISODE_ID.
absl::StatusOr<LoadedEpisode> OpenEpisode(const std::string& spec) {
  std::filesystem::path path(spec);
  if (!path.has_filename()) path = path.parent_path();  // trailing '/'
  const std::string id = path.filename().string();
  std::string dir = path.parent_path().string();
  if (id.empty()) return absl::InvalidArgumentError("--episode must be DATASET_DIR/EPISODE_ID");
  if (dir.empty()) dir = ".";
  DatasetOptions options;
  options.frame_cache_bytes = 0;  // each frame is read once
  absl::StatusOr<std::unique_ptr<Dataset>> dataset = Dataset::Open(dir, options);
  if (!dataset.ok()) return dataset.status();
  const int index = (*dataset)->FindEpisode(id);
  if (index < 0) {
    return absl::NotFoundError(absl::StrCat("no episode ", id, " in dataset ", dir));
  }
  LoadedEpisode out;
  out.episode = &(*dataset)->episode(index);
  out.dataset = std::move(*dataset);
  return out;
}

// For each model camera, the index of the episode camera of that name.
absl::StatusOr<std::vector<int>> MapCameras(const EpisodeInfo& info,
                                            const std::vector<std::string>& model_cameras) {
  std::vector<int> out;
  for (const std::string& name : model_cameras) {
    auto it = std::find(info.cameras.begin(), info.cameras.end(), name);
    if (it == info.cameras.end()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "the model's camera \"", name, "\" is not in episode ", info.id, " (model cameras: ",
          absl::StrJoin(model_cameras, ", "), "; episode cameras: ",
          absl::StrJoin(info.cameras, ", "), ")"));
    }
    out.push_back(static_cast<int>(it - info.cameras.begin()));
  }
  return out;
}

// Step `step`'s frames in the order of `camera_index` (named).
absl::StatusOr<v1::StepFrames> StepFramesOf(const Episode& episode, int step,
                                            const std::vector<int>& camera_index, bool png) {
  v1::StepFrames out;
  for (int c : camera_index) {
    absl::StatusOr<cv::Mat> rgb = episode.LoadFrame(c, step);
    if (!rgb.ok()) return rgb.status();
    const std::string& name = episode.info().cameras[static_cast<size_t>(c)];
    *out.add_frames() = png ? PngFrame(*rgb, name) : RawFrame(*rgb, name);
  }
  return out;
}

// ------------------------------ output ------------------------------

// Writes per-step lines or CSV rows and keeps what the summary needs.
class ResultPrinter {
 public:
  ResultPrinter(const EpisodeInfo& info, std::ofstream* csv) : info_(info), csv_(csv) {}

  void Add(const v1::StepResult& r, std::optional<int64_t> server_us) {
    rewards_.push_back(r.reward());
    last_ = r;
    const int step = static_cast<int>(r.step_index());
    const int true_subtask =
        step >= 0 && step < static_cast<int>(info_.labels.size()) ? info_.labels[step] : kUnlabelled;
    if (csv_ != nullptr) {
      if (!header_written_) {
        *csv_ << "step,reward,raw_reward,normalized_reward,subtask,true_subtask";
        for (int k = 0; k < r.similarity_size(); ++k) *csv_ << ",similarity_" << k;
        *csv_ << ",confidence\n";
        header_written_ = true;
      }
      *csv_ << absl::StrFormat("%d,%.9g,%.9g,%.9g,%d,%d", r.step_index(), r.reward(),
                               r.raw_reward(), r.normalized_reward(), r.subtask(), true_subtask);
      for (double s : r.similarity()) *csv_ << absl::StrFormat(",%.9g", s);
      *csv_ << "," << (r.has_confidence() ? absl::StrFormat("%.6g", r.confidence()) : "nan") << "\n";
      return;
    }
    std::cout << absl::StrFormat(
        "step %4d  reward %10.6f  subtask %d \"%s\"  confidence %s  version %d  server %s%s\n",
        r.step_index(), r.reward(), r.subtask(), r.subtask_instruction(),
        r.has_confidence() ? absl::StrFormat("%.3f", r.confidence()) : "-", r.model_version(),
        server_us.has_value() ? absl::StrCat(*server_us, " us") : "-",
        r.failed() ? "  FAILED" : "");
  }

  // `round_trip_us`: one value per call (stream step, or the one episode call).
  void PrintSummary(std::vector<int64_t> round_trip_us) const {
    double mean = 0, max = -INFINITY;
    for (double r : rewards_) {
      mean += r;
      max = std::max(max, r);
    }
    if (!rewards_.empty()) mean /= static_cast<double>(rewards_.size());
    std::cout << absl::StrFormat("summary: steps %d  mean reward %.6f  max reward %.6f",
                                 rewards_.size(), mean, rewards_.empty() ? 0.0 : max);
    if (last_.has_value()) {
      std::cout << absl::StrFormat("  final subtask %d \"%s\"  version %d", last_->subtask(),
                                   last_->subtask_instruction(), last_->model_version());
    }
    std::cout << "\n";
    std::sort(round_trip_us.begin(), round_trip_us.end());
    std::cout << absl::StrFormat("round trip: p50 %d us  p99 %d us  (%d call%s)\n",
                                 Percentile(round_trip_us, 50), Percentile(round_trip_us, 99),
                                 round_trip_us.size(), round_trip_us.size() == 1 ? "" : "s");
  }

 private:
  // Nearest-rank percentile of sorted values; 0 when empty.
  static int64_t Percentile(const std::vector<int64_t>& sorted, double p) {
    if (sorted.empty()) return 0;
    size_t rank = static_cast<size_t>(std::ceil(p / 100.0 * static_cast<double>(sorted.size())));
    rank = std::clamp<size_t>(rank, 1, sorted.size());
    return sorted[rank - 1];
  }

  const EpisodeInfo& info_;
  std::ofstream* csv_;
  bool header_written_ = false;
  std::vector<double> rewards_;
  std::optional<v1::StepResult> last_;
};

int64_t MicrosSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now() -
                                                               start)
      .count();
}

// ------------------------------ commands ------------------------------

// What score and episode share: flags checked, episode open, CSV open.
struct ScoringSetup {
  v1::ModelSpec model;
  v1::TaskSpec task;
  v1::ScoreOptions options;
  bool png = false;  // frames as PNG bytes
  LoadedEpisode episode;
  std::unique_ptr<std::ofstream> csv;
};

// Returns an exit code != kExitOk on bad usage.
int PrepareScoring(ScoringSetup* setup) {
  const std::string model = absl::GetFlag(FLAGS_model);
  const int64_t version = absl::GetFlag(FLAGS_version);
  const std::string label = absl::GetFlag(FLAGS_label);
  if (model.empty()) return UsageError("--model is required");
  if (absl::GetFlag(FLAGS_episode).empty()) return UsageError("--episode is required");
  if (version < 0) return UsageError("--version must be > 0");
  if (version > 0 && !label.empty()) return UsageError("give --version or --label, not both");
  if (absl::GetFlag(FLAGS_deadline_ms) <= 0) return UsageError("--deadline_ms must be > 0");
  setup->model.set_name(model);
  if (version > 0) setup->model.set_version(version);
  if (!label.empty()) setup->model.set_label(label);

  absl::StatusOr<LoadedEpisode> episode = OpenEpisode(absl::GetFlag(FLAGS_episode));
  if (!episode.ok()) {
    return UsageError(absl::StrCat("cannot read --episode: ", episode.status().ToString()));
  }
  setup->episode = std::move(*episode);
  const EpisodeInfo& info = setup->episode.episode->info();
  if (absl::GetFlag(FLAGS_task).empty()) {
    for (const std::string& x : info.instructions) setup->task.add_instructions(x);
  } else {
    setup->task.set_task(absl::GetFlag(FLAGS_task));
  }
  setup->png = absl::GetFlag(FLAGS_png);
  setup->options.set_monotonic(absl::GetFlag(FLAGS_monotonic));
  setup->options.set_reward_kind(absl::GetFlag(FLAGS_raw) ? v1::REWARD_KIND_RAW
                                                          : v1::REWARD_KIND_NORMALIZED);
  const std::string csv = absl::GetFlag(FLAGS_csv);
  if (!csv.empty()) {
    setup->csv = std::make_unique<std::ofstream>(csv, std::ios::trunc);
    if (!*setup->csv) return UsageError(absl::StrCat("cannot write --csv file ", csv));
  }
  return kExitOk;
}

int FinishCsv(const ScoringSetup& setup) {
  if (setup.csv == nullptr) return kExitOk;
  setup.csv->flush();
  if (!*setup.csv) return UsageError("writing the --csv file failed");
  return kExitOk;
}

int RunScore() {
  ScoringSetup setup;
  if (int code = PrepareScoring(&setup); code != kExitOk) return code;
  const Episode& episode = *setup.episode.episode;
  const EpisodeInfo& info = episode.info();
  auto client =
      RewardClient::Connect(absl::GetFlag(FLAGS_server), MakeClientOptions(info.num_steps));

  v1::SessionStart start;
  *start.mutable_model() = setup.model;
  *start.mutable_task() = setup.task;
  *start.mutable_options() = setup.options;
  absl::StatusOr<std::unique_ptr<ScoreStream>> stream = client->OpenScoreStream(start);
  if (!stream.ok()) return RpcError("Score (session start)", stream.status());
  const v1::SessionStarted& started = (*stream)->started();
  const std::vector<std::string> model_cameras(started.cameras().begin(), started.cameras().end());
  absl::StatusOr<std::vector<int>> cameras = MapCameras(info, model_cameras);
  if (!cameras.ok()) return UsageError(std::string(cameras.status().message()));

  ResultPrinter printer(info, setup.csv.get());
  std::vector<int64_t> round_trip_us;
  for (int t = 0; t < info.num_steps; ++t) {
    absl::StatusOr<v1::StepFrames> frames = StepFramesOf(episode, t, *cameras, setup.png);
    if (!frames.ok()) {
      return UsageError(absl::StrCat("cannot read --episode: ", frames.status().ToString()));
    }
    const auto sent = std::chrono::steady_clock::now();
    absl::StatusOr<v1::StepResult> result = (*stream)->Step(*frames);
    round_trip_us.push_back(MicrosSince(sent));
    if (!result.ok()) return RpcError(absl::StrCat("Score step ", t), result.status());
    printer.Add(*result, result->timing().total_us());
  }
  absl::Status closed = (*stream)->Close();
  if (!closed.ok()) return RpcError("Score (close)", closed);
  if (int code = FinishCsv(setup); code != kExitOk) return code;
  std::cout << absl::StrFormat("model %s version %d, %d subtasks: %s\n", started.model_name(),
                               started.model_version(), started.instructions_size(),
                               absl::StrJoin(started.instructions(), " | "));
  printer.PrintSummary(std::move(round_trip_us));
  return kExitOk;
}

// The cameras of the version a request for `spec` would get, from its
// manifest; nullopt when the server cannot tell (the ScoreEpisode call then
// reports why).
absl::StatusOr<std::optional<std::vector<std::string>>> ModelCameras(RewardClient& client,
                                                                     const v1::ModelSpec& spec) {
  absl::StatusOr<v1::ModelStatus> model = client.GetModel(spec.name());
  if (!model.ok()) return model.status();
  int64_t version = model->default_version();
  if (spec.has_version()) version = spec.version();
  if (spec.version_choice_case() == v1::ModelSpec::kLabel) {
    auto it = model->labels().find(spec.label());
    if (it == model->labels().end()) return std::nullopt;
    version = it->second;
  }
  for (const v1::VersionStatus& v : model->versions()) {
    if (v.version() != version || v.manifest_json().empty()) continue;
    nlohmann::json json = nlohmann::json::parse(v.manifest_json(), nullptr, /*allow_exceptions=*/false);
    if (json.is_discarded()) return std::nullopt;
    try {
      return json.at("architecture").at("cameras").get<std::vector<std::string>>();
    } catch (const nlohmann::json::exception&) {
      return std::nullopt;
    }
  }
  return std::nullopt;
}

int RunEpisode() {
  ScoringSetup setup;
  if (int code = PrepareScoring(&setup); code != kExitOk) return code;
  const Episode& episode = *setup.episode.episode;
  const EpisodeInfo& info = episode.info();
  auto client = RewardClient::Connect(absl::GetFlag(FLAGS_server), MakeClientOptions(1));

  absl::StatusOr<std::optional<std::vector<std::string>>> model_cameras =
      ModelCameras(*client, setup.model);
  if (!model_cameras.ok()) return RpcError("GetModel", model_cameras.status());
  v1::ScoreEpisodeRequest request;
  std::vector<int> cameras;
  if (model_cameras->has_value()) {
    absl::StatusOr<std::vector<int>> mapped = MapCameras(info, **model_cameras);
    if (!mapped.ok()) return UsageError(std::string(mapped.status().message()));
    cameras = *mapped;
  } else {
    // Unknown to us: send every episode camera and let the server judge.
    for (int c = 0; c < static_cast<int>(info.cameras.size()); ++c) {
      cameras.push_back(c);
      request.add_cameras(info.cameras[static_cast<size_t>(c)]);
    }
  }
  *request.mutable_model() = setup.model;
  *request.mutable_task() = setup.task;
  *request.mutable_options() = setup.options;
  v1::Episode* proto_episode = request.add_episodes();
  for (int t = 0; t < info.num_steps; ++t) {
    absl::StatusOr<v1::StepFrames> frames = StepFramesOf(episode, t, cameras, setup.png);
    if (!frames.ok()) {
      return UsageError(absl::StrCat("cannot read --episode: ", frames.status().ToString()));
    }
    *proto_episode->add_steps() = std::move(*frames);
  }

  const auto sent = std::chrono::steady_clock::now();
  absl::StatusOr<v1::ScoreEpisodeResponse> response = client->ScoreEpisode(request);
  const int64_t round_trip = MicrosSince(sent);
  if (!response.ok()) return RpcError("ScoreEpisode", response.status());
  if (response->episodes_size() != 1) {
    return RpcError("ScoreEpisode", absl::InternalError("expected one episode in the reply"));
  }
  ResultPrinter printer(info, setup.csv.get());
  for (const v1::StepResult& r : response->episodes(0).steps()) printer.Add(r, std::nullopt);
  if (int code = FinishCsv(setup); code != kExitOk) return code;
  std::cout << absl::StrFormat("model %s version %d, %d subtasks: %s; server compute %d us\n",
                               response->model_name(), response->model_version(),
                               response->instructions_size(),
                               absl::StrJoin(response->instructions(), " | "),
                               response->compute_us());
  printer.PrintSummary({round_trip});
  return kExitOk;
}

const char* StateName(v1::VersionState state) {
  switch (state) {
    case v1::VERSION_STATE_LOADING: return "LOADING";
    case v1::VERSION_STATE_READY: return "READY";
    case v1::VERSION_STATE_FAILED: return "FAILED";
    case v1::VERSION_STATE_UNLOADED: return "UNLOADED";
    default: return "UNKNOWN";
  }
}

int RunList() {
  if (absl::GetFlag(FLAGS_deadline_ms) <= 0) return UsageError("--deadline_ms must be > 0");
  auto client = RewardClient::Connect(absl::GetFlag(FLAGS_server), MakeClientOptions(1));
  absl::StatusOr<v1::ListModelsResponse> list = client->ListModels();
  if (!list.ok()) return RpcError("ListModels", list.status());
  if (list->models_size() == 0) std::cout << "no models\n";
  for (const v1::ModelStatus& model : list->models()) {
    // labels: sorted by name for a stable output.
    std::map<std::string, int64_t> labels(model.labels().begin(), model.labels().end());
    std::vector<std::string> label_text;
    for (const auto& [name, v] : labels) label_text.push_back(absl::StrCat(name, "=", v));
    std::cout << "model " << model.name() << "  default version "
              << (model.default_version() > 0 ? std::to_string(model.default_version()) : "none")
              << "  labels: " << (label_text.empty() ? "-" : absl::StrJoin(label_text, ", "))
              << "\n";
    for (const v1::VersionStatus& v : model.versions()) {
      std::vector<std::string> own_labels;
      for (const auto& [name, lv] : labels) {
        if (lv == v.version()) own_labels.push_back(name);
      }
      std::cout << absl::StrFormat("  version %d  %s", v.version(), StateName(v.state()));
      if (!own_labels.empty()) std::cout << "  [" << absl::StrJoin(own_labels, ", ") << "]";
      if (v.state() == v1::VERSION_STATE_FAILED) {
        std::cout << absl::StrFormat("  (after %d attempts) %s", v.load_attempts(), v.error());
      }
      std::cout << "\n";
    }
  }
  return kExitOk;
}

int RunHealth() {
  if (absl::GetFlag(FLAGS_deadline_ms) <= 0) return UsageError("--deadline_ms must be > 0");
  const ClientOptions options = MakeClientOptions(1);
  const absl::Status health =
      CheckHealth(MakeChannel(absl::GetFlag(FLAGS_server), options), options,
                  absl::GetFlag(FLAGS_service));
  if (!health.ok()) return RpcError("Health/Check", health);
  std::cout << "SERVING\n";
  return kExitOk;
}

int Main(int argc, char** argv) {
  std::vector<std::string> args;
  std::string error;
  switch (ParseFlags(argc, argv, &args, &error)) {
    case ParseResult::kHelp:
      PrintHelp(std::cout);
      return kExitOk;
    case ParseResult::kError:
      return UsageError(error);
    case ParseResult::kOk:
      break;
  }
  if (args.empty()) return UsageError("missing command: score, episode, list, health, or a lifecycle command (--help)");
  if (args.size() > 1) return UsageError(absl::StrCat("unexpected argument ", args[1]));
  if (args[0] == "score") return RunScore();
  if (args[0] == "episode") return RunEpisode();
  if (args[0] == "list") return RunList();
  if (args[0] == "health") return RunHealth();
  if (IsLifecycleCommand(args[0])) {
    if (absl::GetFlag(FLAGS_deadline_ms) <= 0) return UsageError("--deadline_ms must be > 0");
    CliContext context;
    context.server = absl::GetFlag(FLAGS_server);
    context.model = absl::GetFlag(FLAGS_model);
    context.version = absl::GetFlag(FLAGS_version);
    context.label = absl::GetFlag(FLAGS_label);
    context.png = absl::GetFlag(FLAGS_png);
    context.options = MakeClientOptions(1);
    context.options.stream_deadline = absl::Hours(72);  // uploads and watched jobs
    return RunLifecycleCommand(args[0], context);
  }
  if (args[0] == "help") {
    PrintHelp(std::cout);
    return kExitOk;
  }
  return UsageError(absl::StrCat("unknown command ", args[0]));
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) { return reds::Main(argc, argv); }
