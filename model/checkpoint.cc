// Training checkpoints (see internal/checkpoint.h).
#include "model/internal/checkpoint.h"

#include <chrono>
#include <filesystem>
#include <mutex>
#include <sstream>
#include <utility>

#include <ATen/CPUGeneratorImpl.h>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/status_macros.h"

namespace reds {
namespace {

namespace fs = std::filesystem;

constexpr char kStateJson[] = "checkpoint.json";
constexpr char kStateTensors[] = "state.pt";
constexpr int kFormat = 1;

// Training options that change nothing a step computes.
constexpr const char* kNotFingerprinted[] = {
    "threads", "log_every", "frozen_feature_cache_mb", "frozen_feature_cache_dir",
    "checkpoint_every", "checkpoint_dir", "resume"};

// Training options added after checkpoints were first written, each with the
// value that computes what runs did before it: at that value an option is
// left out of the fingerprint, so a checkpoint written before it still
// resumes. A new option whose default keeps the old behaviour goes here.
struct AddedOption {
  const char* name;
  const char* old_behaviour;
};
constexpr AddedOption kAddedLater[] = {{"anchor_sampling", "frames"}, {"train_precision", "fp32"}};

std::string TensorKey(const char* group, size_t i) { return absl::StrCat(group, "/", i); }

// The first JSON pointer at which `a` and `b` differ, with both values.
std::string FirstDifference(const nlohmann::json& a, const nlohmann::json& b) {
  const nlohmann::json fa = a.flatten(), fb = b.flatten();
  for (auto it = fa.begin(); it != fa.end(); ++it) {
    auto other = fb.find(it.key());
    if (other == fb.end()) return absl::StrCat(it.key(), " (", it.value().dump(), " vs absent)");
    if (*other != it.value()) {
      return absl::StrCat(it.key(), " (", it.value().dump(), " vs ", other->dump(), ")");
    }
  }
  for (auto it = fb.begin(); it != fb.end(); ++it) {
    if (!fa.contains(it.key())) return absl::StrCat(it.key(), " (absent vs ", it.value().dump(), ")");
  }
  return "";
}

}  // namespace

nlohmann::json CheckpointFingerprint(const std::string& data_digest,
                                     const nlohmann::json& architecture,
                                     const nlohmann::json& training) {
  nlohmann::json train = training;
  for (const char* key : kNotFingerprinted) train.erase(key);
  for (const AddedOption& added : kAddedLater) {
    if (train.value(added.name, added.old_behaviour) == added.old_behaviour) train.erase(added.name);
  }
  return {{"data_digest", data_digest}, {"architecture", architecture}, {"training", train}};
}

torch::Tensor CaptureGeneratorState() {
  at::Generator generator = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(generator.mutex());
  return generator.get_state();
}

void RestoreGeneratorState(const torch::Tensor& state) {
  at::Generator generator = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(generator.mutex());
  generator.set_state(state);
}

bool HasCheckpoint(const std::string& dir) {
  std::error_code ec;
  return fs::is_regular_file(fs::path(dir) / kStateJson, ec);
}

bool RecoverReplacedCheckpoint(const std::string& dir) {
  std::error_code ec;
  fs::path target(dir);
  if (target.filename().empty()) target = target.parent_path();
  if (fs::exists(target, ec)) return false;
  const std::string prefix = target.filename().string() + ".old-";
  fs::path newest;
  fs::file_time_type newest_time;
  const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
  for (fs::directory_iterator it(parent, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.rfind(prefix, 0) != 0 || !HasCheckpoint(it->path().string())) continue;
    std::error_code time_ec;
    const fs::file_time_type t = fs::last_write_time(it->path(), time_ec);
    if (!time_ec && (newest.empty() || t > newest_time)) {
      newest = it->path();
      newest_time = t;
    }
  }
  if (newest.empty()) return false;
  fs::rename(newest, target, ec);
  if (ec) return false;
  LOG(WARNING) << "put back the checkpoint " << newest.string() << " as " << target.string()
               << " (a save was killed while replacing it)";
  return true;
}

absl::Status SaveCheckpoint(const TrainingCheckpoint& c, const torch::optim::Optimizer& optimizer,
                            const std::string& dir) {
  std::ostringstream tensors;
  try {
    torch::serialize::OutputArchive archive;
    for (size_t i = 0; i < c.weights.size(); ++i) archive.write(TensorKey("weights", i), c.weights[i]);
    for (size_t i = 0; i < c.best.size(); ++i) archive.write(TensorKey("best", i), c.best[i]);
    archive.write("generator", c.generator_state);
    torch::serialize::OutputArchive adamw;
    optimizer.save(adamw);
    archive.write("optimizer", adamw);
    archive.save_to(tensors);
  } catch (const c10::Error& e) {
    return absl::InternalError(absl::StrCat("cannot serialise the checkpoint: ", e.what_without_backtrace()));
  }
  nlohmann::json state = {{"format", kFormat},
                          {"fingerprint", c.fingerprint},
                          {"step", c.step},
                          {"weights", c.weights.size()},
                          {"best", c.best.size()},
                          {"best_step", c.best_step},
                          {"evals_without_gain", c.evals_without_gain},
                          {"seconds", c.seconds},
                          {"resumed_at", c.resumed_at},
                          {"sampler_state", c.sampler_state}};
  if (!c.best.empty()) state["best_selection"] = c.best_selection;

  ASSIGN_OR_RETURN(std::string staging, MakeStagingDir(dir));
  absl::Status status = WriteFileAtomic((fs::path(staging) / kStateTensors).string(), tensors.str());
  if (status.ok()) {
    status = WriteFileAtomic((fs::path(staging) / kStateJson).string(), state.dump(1) + "\n");
  }
  if (status.ok()) status = CommitStagingDir(staging, dir);
  if (!status.ok()) {
    std::error_code ec;
    fs::remove_all(staging, ec);
    return absl::Status(status.code(), absl::StrCat("cannot write the checkpoint ", dir, ": ",
                                                    status.message()));
  }
  return absl::OkStatus();
}

absl::Status LoadCheckpoint(const std::string& dir, const nlohmann::json& fingerprint,
                            TrainingCheckpoint* c, torch::optim::Optimizer* optimizer) {
  if (!HasCheckpoint(dir)) return absl::NotFoundError(absl::StrCat("no checkpoint in ", dir));
  ASSIGN_OR_RETURN(std::string text, ReadFile((fs::path(dir) / kStateJson).string()));
  const nlohmann::json state = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (state.is_discarded() || !state.is_object()) {
    return absl::DataLossError(absl::StrCat(dir, "/", kStateJson, " is not JSON"));
  }
  try {
    if (state.at("format").get<int>() != kFormat) {
      return absl::FailedPreconditionError(absl::StrCat(
          "the checkpoint in ", dir, " has format ", state.at("format").dump(), ", this build reads ", kFormat));
    }
    const std::string difference = FirstDifference(state.at("fingerprint"), fingerprint);
    if (!difference.empty()) {
      return absl::FailedPreconditionError(absl::StrCat(
          "the checkpoint in ", dir, " belongs to another run (checkpoint vs this run: ", difference,
          "); remove it, or resume with the options it was made with"));
    }
    TrainingCheckpoint out;
    out.fingerprint = state.at("fingerprint");
    out.step = state.at("step").get<int>();
    out.best_step = state.at("best_step").get<int>();
    out.evals_without_gain = state.at("evals_without_gain").get<int>();
    out.seconds = state.at("seconds").get<double>();
    out.resumed_at = state.at("resumed_at").get<std::vector<int>>();
    out.sampler_state = state.at("sampler_state").get<std::string>();
    const size_t weights = state.at("weights").get<size_t>(), best = state.at("best").get<size_t>();
    if (best > 0) out.best_selection = state.at("best_selection").get<double>();

    torch::serialize::InputArchive archive;
    archive.load_from((fs::path(dir) / kStateTensors).string());
    for (size_t i = 0; i < weights; ++i) {
      out.weights.emplace_back();
      archive.read(TensorKey("weights", i), out.weights.back());
    }
    for (size_t i = 0; i < best; ++i) {
      out.best.emplace_back();
      archive.read(TensorKey("best", i), out.best.back());
    }
    archive.read("generator", out.generator_state);
    torch::serialize::InputArchive adamw;
    archive.read("optimizer", adamw);
    optimizer->load(adamw);
    *c = std::move(out);
  } catch (const nlohmann::json::exception& e) {
    return absl::DataLossError(absl::StrCat("cannot read the checkpoint in ", dir, ": ", e.what()));
  } catch (const c10::Error& e) {
    return absl::DataLossError(
        absl::StrCat("cannot read the checkpoint in ", dir, ": ", e.what_without_backtrace()));
  }
  return absl::OkStatus();
}

std::vector<torch::Tensor> SnapshotWeights(RedsNet& net) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> out;
  for (auto& p : net->parameters()) out.push_back(p.detach().clone());
  for (auto& b : net->buffers()) out.push_back(b.detach().clone());
  return out;
}

void RestoreWeights(RedsNet& net, const std::vector<torch::Tensor>& snapshot) {
  torch::NoGradGuard no_grad;
  size_t i = 0;
  for (auto& p : net->parameters()) p.copy_(snapshot[i++]);
  for (auto& b : net->buffers()) b.copy_(snapshot[i++]);
}

namespace {

double SecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

// Puts a loaded checkpoint's weights, sampler and generator in place (the
// optimizer was loaded by LoadCheckpoint).
absl::Status RestoreCheckpoint(const TrainingCheckpoint& c, const TrainOptions& train, RedsNet& net,
                               std::mt19937_64* rng) {
  const size_t expected = net->parameters().size() + net->buffers().size();
  if (c.weights.size() != expected) {
    return absl::DataLossError(absl::StrCat("the checkpoint in ", train.checkpoint_dir, " holds ",
                                            c.weights.size(), " tensors, the network has ", expected));
  }
  if (c.step < 0 || c.step > train.steps) {
    return absl::DataLossError(absl::StrCat("the checkpoint in ", train.checkpoint_dir,
                                            " is at step ", c.step, " of ", train.steps));
  }
  std::vector<torch::Tensor> current = net->parameters();
  for (const torch::Tensor& b : net->buffers()) current.push_back(b);
  for (size_t i = 0; i < current.size(); ++i) {
    if (c.weights[i].sizes() != current[i].sizes() || c.weights[i].scalar_type() != current[i].scalar_type()) {
      return absl::DataLossError(absl::StrCat("the checkpoint in ", train.checkpoint_dir,
                                              " does not fit the network (tensor ", i, ")"));
    }
  }
  RestoreWeights(net, c.weights);
  std::istringstream sampler(c.sampler_state);
  sampler >> *rng;
  if (sampler.fail()) {
    return absl::DataLossError(absl::StrCat("the checkpoint in ", train.checkpoint_dir,
                                            " has an unreadable sampler state"));
  }
  RestoreGeneratorState(c.generator_state);
  return absl::OkStatus();
}

}  // namespace

absl::Status ResumeFromCheckpoint(const TrainOptions& train, const nlohmann::json& fingerprint,
                                  RedsNet& net, std::mt19937_64* rng,
                                  torch::optim::Optimizer* optimizer, TrainingRunState* run) {
  if (train.checkpoint_dir.empty()) return absl::OkStatus();
  RecoverReplacedCheckpoint(train.checkpoint_dir);
  if (!HasCheckpoint(train.checkpoint_dir)) return absl::OkStatus();
  if (!train.resume) {
    return absl::FailedPreconditionError(absl::StrCat(
        train.checkpoint_dir, " holds a checkpoint: resume to continue from it, or remove it"));
  }
  TrainingCheckpoint& c = run->resumed;
  RETURN_IF_ERROR(LoadCheckpoint(train.checkpoint_dir, fingerprint, &c, optimizer));
  RETURN_IF_ERROR(RestoreCheckpoint(c, train, net, rng));
  run->best = c.best;
  if (!run->best.empty()) run->best_selection = c.best_selection;
  run->result.best_step = c.best_step;
  run->result.steps_run = c.step;
  run->evals_without_gain = c.evals_without_gain;
  c.resumed_at.push_back(c.step);
  LOG(INFO) << "resuming from the checkpoint in " << train.checkpoint_dir << " at step " << c.step
            << " of " << train.steps;
  return absl::OkStatus();
}

absl::Status WriteRunCheckpoint(const TrainOptions& train, const nlohmann::json& fingerprint,
                                int steps_done, double seconds, const TrainingRunState& run,
                                RedsNet& net, const std::mt19937_64& rng,
                                const torch::optim::Optimizer& optimizer) {
  const auto write_start = std::chrono::steady_clock::now();
  TrainingCheckpoint c;
  c.fingerprint = fingerprint;
  c.step = steps_done;
  c.weights = SnapshotWeights(net);
  c.best = run.best;
  c.best_selection = run.best_selection;
  c.best_step = run.result.best_step;
  c.evals_without_gain = run.evals_without_gain;
  c.seconds = run.resumed.seconds + seconds;
  c.resumed_at = run.resumed.resumed_at;
  std::ostringstream sampler;
  sampler << rng;
  c.sampler_state = sampler.str();
  c.generator_state = CaptureGeneratorState();
  RETURN_IF_ERROR(SaveCheckpoint(c, optimizer, train.checkpoint_dir));
  LOG(INFO) << "checkpoint at step " << steps_done << " in " << train.checkpoint_dir << " ("
            << absl::StrFormat("%.0f", 1000 * SecondsSince(write_start)) << " ms)";
  return absl::OkStatus();
}

}  // namespace reds
