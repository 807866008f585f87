#include "server/lifecycle.h"

#include <fcntl.h>
#include <stdio.h>
#include <sys/stat.h>

#include <algorithm>
#include <filesystem>
#include <memory>
#include <optional>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/relabel.h"
#include "model/names.h"
#include "model/status_macros.h"
#include "model/reward_model.h"
#include "model/trainer.h"
#include "server/model_servable.h"

namespace reds {
namespace fs = std::filesystem;

namespace {

absl::StatusOr<std::shared_ptr<Dataset>> OpenDatasets(const DatasetStore& store,
                                                      const std::vector<std::string>& names) {
  std::vector<std::unique_ptr<Dataset>> parts;
  for (const std::string& name : names) {
    absl::StatusOr<std::unique_ptr<Dataset>> part = Dataset::Open(store.PathOf(name));
    if (!part.ok()) {
      return absl::Status(part.status().code(),
                          absl::StrCat("dataset '", name, "': ", part.status().message()));
    }
    parts.push_back(*std::move(part));
  }
  ASSIGN_OR_RETURN(std::unique_ptr<Dataset> merged, MergeDatasets(std::move(parts)));
  return std::shared_ptr<Dataset>(std::move(merged));
}

JobProgress FromTrainProgress(const TrainProgress& p) {
  JobProgress out;
  out.step = p.step;
  out.total_steps = p.total_steps;
  out.loss = p.loss;
  out.epic = p.epic;
  out.progressive = p.progressive;
  out.contrastive = p.contrastive;
  out.failure_ranking = p.failure_ranking;
  out.steps_per_second = p.steps_per_second;
  out.eta_seconds = p.eta_seconds;
  out.validated = p.validated;
  if (p.validated) {
    out.validated_step = p.step;
    out.val_epic = p.val_epic;
    out.val_precision = p.val_precision;
  }
  return out;
}

nlohmann::json TrainRequestToJson(const TrainJobRequest& r) {
  nlohmann::json j = {{"model", r.model}, {"datasets", r.datasets}, {"preset", r.preset},
                      {"base_version", r.base_version}};
  if (!r.overrides.empty()) j["options"] = TrainOverridesToJson(r.overrides);
  // The encoder files beside the options, as the request gave them.
  auto put = [&j](const char* field, const std::optional<std::string>& file) {
    if (file) j["options"][field] = *file;
  };
  put("encoder_file", r.encoder_file);
  put("text_encoder_file", r.text_encoder_file);
  put("tokenizer_file", r.tokenizer_file);
  return j;
}

// The inverse of TrainRequestToJson (a job record's request, for resuming).
absl::StatusOr<TrainJobRequest> TrainRequestFromJson(const nlohmann::json& j) {
  try {
    TrainJobRequest r;
    r.model = j.at("model").get<std::string>();
    r.datasets = j.at("datasets").get<std::vector<std::string>>();
    r.preset = j.value("preset", "quick");
    r.base_version = j.value("base_version", int64_t{0});
    nlohmann::json options = j.value("options", nlohmann::json::object());
    auto take = [&options](const char* field, std::optional<std::string>* file) {
      if (!options.contains(field)) return;
      *file = options.at(field).get<std::string>();
      options.erase(field);
    };
    take("encoder_file", &r.encoder_file);
    take("text_encoder_file", &r.text_encoder_file);
    take("tokenizer_file", &r.tokenizer_file);
    absl::StatusOr<TrainOverrides> overrides = TrainOverridesFromJson(options);
    if (!overrides.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("the job's recorded request does not read back: ",
                                                     overrides.status().message()));
    }
    r.overrides = *std::move(overrides);
    return r;
  } catch (const nlohmann::json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat("the job's recorded request does not read back: ", e.what()));
  }
}

}  // namespace

Lifecycle::Lifecycle(LifecycleOptions options, VersionRegistry* registry, DatasetStore* datasets,
                     JobManager* jobs)
    : options_(std::move(options)), registry_(registry), datasets_(datasets), jobs_(jobs) {}

void Lifecycle::CleanUpStaging() const {
  std::error_code ec;
  for (fs::directory_iterator m(options_.repository, ec), end; !ec && m != end; m.increment(ec)) {
    std::error_code dir_ec;
    if (!IsSafeName(m->path().filename().string()) || !m->is_directory(dir_ec)) continue;
    for (fs::directory_iterator v(m->path(), dir_ec); !dir_ec && v != end; v.increment(dir_ec)) {
      const std::string name = v->path().filename().string();
      const size_t at = name.find(".staging-");
      int64_t version = 0;
      if (at != std::string::npos && ParseVersionFolder(name.substr(0, at), &version)) {
        LOG(INFO) << "removing an unfinished version of model " << m->path().filename() << ": "
                  << name;
        std::error_code rm_ec;
        fs::remove_all(v->path(), rm_ec);
      }
    }
  }
}

namespace {

constexpr absl::string_view kReservedPrefix = ".reserved-";
constexpr char kReservedOwnerFile[] = "owner";  // in a marker: the job that holds it

// The version of a reservation marker's name (".reserved-<N>"); false for
// any other name.
bool ParseReservedFolder(const std::string& name, int64_t* version) {
  if (!absl::StartsWith(name, kReservedPrefix)) return false;
  return ParseVersionFolder(name.substr(kReservedPrefix.size()), version);
}

}  // namespace

absl::StatusOr<int64_t> Lifecycle::ReserveVersion(const std::string& model,
                                                  const std::string& owner) {
  absl::MutexLock lock(&mu_);
  const fs::path dir = fs::path(options_.repository) / model;
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create the model folder of ", model));
  std::set<int64_t>& reserved = reserved_[model];
  int64_t next = 1;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    int64_t version = 0;
    const std::string name = it->path().filename().string();
    if (ParseVersionFolder(name, &version)) next = std::max(next, version + 1);
    if (!ParseReservedFolder(name, &version)) continue;
    next = std::max(next, version + 1);
    // The marker this job left when its server was killed mid-training: the
    // job takes its number again (what the killed run left in it goes).
    if (owner.empty() || reserved.count(version) > 0) continue;
    absl::StatusOr<std::string> marked = ReadFile((it->path() / kReservedOwnerFile).string());
    if (!marked.ok() || *marked != owner) continue;
    std::error_code rm_ec;
    fs::remove_all(it->path() / "version", rm_ec);
    reserved.insert(version);
    LOG(INFO) << "version " << version << " of " << model << " is reserved for " << owner
              << " since before a restart: taken again";
    return version;
  }
  if (!reserved.empty()) next = std::max(next, *reserved.rbegin() + 1);
  // mkdir is the reservation: of two servers that chose the same number,
  // one gets EEXIST and takes the next.
  for (int attempt = 0; attempt < 1000; ++attempt, ++next) {
    if (fs::exists(dir / std::to_string(next), ec)) continue;
    const fs::path marker = dir / absl::StrCat(kReservedPrefix, next);
    if (::mkdir(marker.c_str(), 0755) == 0) {
      reserved.insert(next);
      // Whose it is, so that the job takes it again after a kill. Without
      // the file the number is only skipped, as before.
      if (!owner.empty()) {
        absl::Status written = WriteFileAtomic((marker / kReservedOwnerFile).string(), owner);
        if (!written.ok()) LOG(WARNING) << "reservation " << marker << ": " << written;
      }
      return next;
    }
    if (errno != EEXIST) return absl::InternalError(absl::StrCat("cannot reserve version ", next, " of ", model));
  }
  return absl::InternalError(absl::StrCat("no free version number for ", model));
}

std::string Lifecycle::ReservedDirOf(const std::string& model, int64_t version) const {
  return (fs::path(options_.repository) / model / absl::StrCat(kReservedPrefix, version) / "version").string();
}

absl::Status Lifecycle::PublishReserved(const std::string& model, int64_t version) {
  const std::string from = ReservedDirOf(model, version);
  const std::string to = (fs::path(options_.repository) / model / std::to_string(version)).string();
  if (::renameat2(AT_FDCWD, from.c_str(), AT_FDCWD, to.c_str(), RENAME_NOREPLACE) != 0) {
    if (errno == EEXIST) {
      return absl::AlreadyExistsError(absl::StrCat("version ", version, " of ", model,
                                                   " appeared while it was reserved; nothing replaced"));
    }
    return absl::InternalError(absl::StrCat("cannot publish version ", version, " of ", model));
  }
  return absl::OkStatus();
}

void Lifecycle::ReleaseVersion(const std::string& model, int64_t version) {
  absl::MutexLock lock(&mu_);
  reserved_[model].erase(version);
  std::error_code ec;
  fs::remove_all(fs::path(options_.repository) / model / absl::StrCat(kReservedPrefix, version), ec);
}

absl::StatusOr<std::string> Lifecycle::EncoderFile(absl::string_view field,
                                                 const std::string& name) const {
  if (options_.encoder_dir.empty()) {
    return absl::FailedPreconditionError(absl::StrCat(
        field, " names a file, but this server has no encoder folder (start it with --encoder_dir)"));
  }
  RETURN_IF_ERROR(ValidateName(field, name));
  const fs::path path = fs::path(options_.encoder_dir) / name;
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) {
    return absl::NotFoundError(absl::StrCat(field, " '", QuoteForMessage(name),
                                            "' is not in the server's encoder folder"));
  }
  return path.string();
}

absl::Status Lifecycle::ResolveEncoders(const TrainJobRequest& r, ArchitectureOptions* arch) const {
  if (r.encoder_file) {
    ASSIGN_OR_RETURN(arch->encoder_path, EncoderFile("encoder_file", *r.encoder_file));
    if (r.overrides.count("encoder") == 0) arch->encoder = "torchscript";
  }
  if (arch->encoder == "torchscript" && arch->encoder_path.empty()) {
    return absl::InvalidArgumentError("encoder torchscript needs encoder_file");
  }
  if (arch->encoder == "conv" && r.encoder_file) {
    return absl::InvalidArgumentError("encoder_file is for encoder torchscript, not conv");
  }
  if (r.text_encoder_file.has_value() != r.tokenizer_file.has_value()) {
    return absl::InvalidArgumentError("text_encoder_file and tokenizer_file go together");
  }
  if (r.text_encoder_file) {
    arch->text_encoder = "torchscript";
    ASSIGN_OR_RETURN(arch->text_encoder_path, EncoderFile("text_encoder_file", *r.text_encoder_file));
    ASSIGN_OR_RETURN(arch->text_vocab_path, EncoderFile("tokenizer_file", *r.tokenizer_file));
  }
  return absl::OkStatus();
}

absl::StatusOr<TrainSetup> Lifecycle::ResolveTrainOptions(const TrainJobRequest& r,
                                                          const Dataset& data) const {
  for (const auto& [name, value] : r.overrides) {
    const TrainOption* option = FindTrainOption(name);
    if (option != nullptr && option->local_path) {
      return absl::InvalidArgumentError(absl::StrCat(
          "option ", name, " names a path of the server: a Train request cannot set it"));
    }
  }
  ASSIGN_OR_RETURN(TrainSetup setup, ApplyTrainOverrides(r.preset.empty() ? "quick" : r.preset, r.overrides));
  ArchitectureOptions& arch = setup.architecture;
  TrainOptions& train = setup.train;
  if (data.num_episodes() == 0) return absl::InvalidArgumentError("the datasets hold no episodes");
  const EpisodeInfo& first = data.episode(0).info();
  arch.frame_size = first.height;
  if (r.overrides.count("cameras") == 0) arch.cameras = first.cameras;
  if (train.steps < 1) {
    // The library's 0 steps would publish the untrained network.
    return absl::InvalidArgumentError(absl::StrCat(
        "steps must be >= 1, not ", train.steps, ": a Train job publishes a trained version"));
  }
  RETURN_IF_ERROR(ResolveEncoders(r, &arch));
  train.frozen_feature_cache_dir = options_.feature_cache_dir;
  train.threads = options_.train_threads;
  // Progress often enough for a watcher's progress bar.
  train.log_every = std::max(1, std::min(train.log_every, std::max(1, train.steps / 100)));
  if (r.base_version > 0) {
    train.init_model =
        (fs::path(options_.repository) / r.model / std::to_string(r.base_version)).string();
    // The manifest names the parent, not its folder.
    train.parent_model = r.model;
    train.parent_version = r.base_version;
  }
  RETURN_IF_ERROR(Validate(arch));
  RETURN_IF_ERROR(Validate(train));
  RETURN_IF_ERROR(Validate(setup.inference));
  if (setup.inference.failure_signal == "head" && !arch.failure_head && r.base_version == 0) {
    return absl::InvalidArgumentError(
        "failure_signal head needs a network with a failure head (failure_head: true)");
  }
  for (const std::string& camera : arch.cameras) {
    if (std::find(first.cameras.begin(), first.cameras.end(), camera) == first.cameras.end()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "camera '", QuoteForMessage(camera), "' is not in the data (episode ", first.id, ")"));
    }
  }
  return setup;
}

absl::StatusOr<JobRecord> Lifecycle::SubmitTrain(const TrainJobRequest& request) {
  JobSpec spec;
  spec.kind = "train";
  spec.model = request.model;
  spec.datasets = request.datasets;
  spec.model_version = request.base_version;
  spec.request = TrainRequestToJson(request);
  return jobs_->SubmitPrepared(std::move(spec), [this, &request](const std::string& id) {
    return TrainWork(request, id);
  });
}

std::string Lifecycle::JobOwnerOf(const std::string& job_id) const {
  if (options_.checkpoint_dir.empty()) return "";
  std::error_code ec;
  const fs::path dir = fs::absolute(fs::path(options_.checkpoint_dir) / job_id, ec);
  return ec ? "" : dir.lexically_normal().string();
}

std::string Lifecycle::CheckpointDirOf(const std::string& job_id) const {
  return options_.checkpoint_every > 0 ? JobOwnerOf(job_id) : "";
}

void Lifecycle::ResumeInterruptedJobs() {
  const std::vector<std::string> resumed = jobs_->ResumeInterrupted(
      [this](const JobRecord& record) -> absl::StatusOr<JobWork> {
        if (record.spec.kind != "train") {
          return absl::FailedPreconditionError("only training jobs are resumed: submit it again");
        }
        ASSIGN_OR_RETURN(TrainJobRequest request, TrainRequestFromJson(record.spec.request));
        return TrainWork(request, record.id);
      },
      kMaxJobRestarts);
  if (options_.checkpoint_dir.empty()) return;
  // Checkpoints of jobs that will not go on (ended, or not resumed), and the
  // staging folders of interrupted checkpoint writes.
  std::error_code ec;
  for (fs::directory_iterator it(options_.checkpoint_dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const std::string id = name.substr(0, name.find('.'));
    const bool continues = std::find(resumed.begin(), resumed.end(), id) != resumed.end() &&
                           name.find(".staging-") == std::string::npos;
    if (continues) continue;
    std::error_code remove_ec;
    fs::remove_all(it->path(), remove_ec);
    if (!remove_ec) LOG(INFO) << "removed the checkpoint " << name << " of a job that does not go on";
  }
}

absl::StatusOr<JobWork> Lifecycle::TrainWork(const TrainJobRequest& request, const std::string& id) {
  RETURN_IF_ERROR(ValidateName("model", request.model));
  if (request.datasets.empty()) return absl::InvalidArgumentError("a Train request names no dataset");
  if (request.base_version < 0) return absl::InvalidArgumentError("base_version must be >= 0");
  if (request.base_version > 0) {
    std::error_code ec;
    const fs::path base =
        fs::path(options_.repository) / request.model / std::to_string(request.base_version);
    if (!fs::is_directory(base, ec)) {
      return absl::NotFoundError(absl::StrCat("model '", request.model, "' has no version ",
                                              request.base_version, " to fine-tune from"));
    }
  }
  ASSIGN_OR_RETURN(std::shared_ptr<DatasetStore::Pins> pins, datasets_->Pin(request.datasets, id));
  ASSIGN_OR_RETURN(std::shared_ptr<Dataset> data, OpenDatasets(*datasets_, request.datasets));
  ASSIGN_OR_RETURN(TrainSetup setup, ResolveTrainOptions(request, *data));
  const ArchitectureOptions arch = setup.architecture;
  TrainOptions train = setup.train;
  const InferenceOptions inference = setup.inference;
  // A checkpoint of its own: a job the server's shutdown (or death) stops
  // continues from it after the restart (ResumeInterruptedJobs).
  train.checkpoint_dir = CheckpointDirOf(id);
  if (!train.checkpoint_dir.empty()) {
    train.checkpoint_every = options_.checkpoint_every;
    train.resume = true;
  }
  const std::string model = request.model;
  return JobWork([this, pins, data, arch, train, inference, model](
                     JobContext& context) -> absl::StatusOr<JobOutcome> {
    ASSIGN_OR_RETURN(const int64_t version, ReserveVersion(model, JobOwnerOf(context.job_id())));
    // Trained inside its reservation, published whole by one rename.
    const std::string out_dir = ReservedDirOf(model, version);
    LOG(INFO) << "job " << context.job_id() << ": training model " << model << " version "
              << version << " (" << train.steps << " steps, " << data->num_episodes()
              << " episodes)";
    absl::StatusOr<TrainResult> result =
        Train(*data, arch, train, inference, out_dir,
              [&context](const TrainProgress& p) { context.Report(FromTrainProgress(p)); },
              [&context] { return context.cancelled(); });
    absl::Status published = result.ok() ? PublishReserved(model, version) : absl::OkStatus();
    ReleaseVersion(model, version);
    if (result.ok() && !published.ok()) return published;
    if (!result.ok()) {
      // Kept only for a job that a shutdown stopped (it goes on after the
      // restart); a failed or cancelled one never will.
      if (!train.checkpoint_dir.empty() && !context.shutting_down()) {
        std::error_code ec;
        fs::remove_all(train.checkpoint_dir, ec);
      }
      return result.status();
    }
    // Load it now so the job ends with the version served (or its load error).
    absl::Status polled = registry_->PollNow();
    if (!polled.ok()) LOG(WARNING) << "repository poll after publishing: " << polled;
    JobOutcome outcome;
    outcome.published_version = version;
    outcome.result = {{"metrics", result->metrics},
                      {"steps_run", result->steps_run},
                      {"best_step", result->best_step},
                      {"stopped_early", result->stopped_early}};
    return outcome;
  });
}

absl::StatusOr<JobRecord> Lifecycle::SubmitRelabel(const RelabelJobRequest& request) {
  // Inline episodes: a scratch folder owned from here on (removed on any
  // error below, or when the job ends).
  std::shared_ptr<const std::string> scratch;
  if (!request.inline_dir.empty()) {
    scratch = std::shared_ptr<const std::string>(new std::string(request.inline_dir),
                                                 [](const std::string* dir) {
                                                   std::error_code ec;
                                                   fs::remove_all(*dir, ec);
                                                   delete dir;
                                                 });
  }
  RETURN_IF_ERROR(ValidateName("model", request.model));
  ASSIGN_OR_RETURN(ServableHandle handle,
                   registry_->Resolve(request.model, request.version, request.label));
  const auto* servable = dynamic_cast<const RewardServable*>(handle.servable.get());
  if (servable == nullptr) return absl::InternalError("servable is not a reward model");
  std::shared_ptr<const RewardModel> model = servable->model();
  if (!request.dataset.empty() && scratch != nullptr) {
    return absl::InvalidArgumentError("give a dataset or inline episodes, not both");
  }
  if (request.dataset.empty() && scratch == nullptr) {
    return absl::InvalidArgumentError("a Relabel request names no dataset and has no episodes");
  }
  std::shared_ptr<Dataset> inline_data;
  if (scratch != nullptr) {
    ASSIGN_OR_RETURN(std::unique_ptr<Dataset> opened, Dataset::Open(*scratch));
    inline_data = std::move(opened);
  }
  JobSpec spec;
  spec.kind = "relabel";
  spec.model = request.model;
  if (!request.dataset.empty()) spec.datasets = {request.dataset};
  spec.model_version = handle.version;
  spec.output_dataset = request.output_dataset;
  spec.request = {{"model", request.model},   {"version", request.version},
                  {"label", request.label},   {"dataset", request.dataset},
                  {"output_dataset", request.output_dataset},
                  {"keep", request.keep},     {"failure_rule", request.failure_rule},
                  {"inline_episodes", inline_data != nullptr ? inline_data->num_episodes() : 0}};
  const int threads = options_.train_threads;
  auto prepare = [&](const std::string& id) -> absl::StatusOr<JobWork> {
    std::shared_ptr<DatasetStore::Pins> pins;
    std::shared_ptr<Dataset> data = inline_data;
    if (data == nullptr) {
      ASSIGN_OR_RETURN(pins, datasets_->Pin({request.dataset}, id));
      ASSIGN_OR_RETURN(data, OpenDatasets(*datasets_, {request.dataset}));
    }
    RelabelOptions relabel;
    relabel.keep = request.keep;
    relabel.failure_rule = request.failure_rule;
    RETURN_IF_ERROR(CheckRelabelOptions(*model, *data, relabel));
    std::shared_ptr<DatasetStore::Upload> upload;
    if (!request.output_dataset.empty()) {
      ASSIGN_OR_RETURN(std::unique_ptr<DatasetStore::Upload> reserved,
                       datasets_->BeginUpload(request.output_dataset));
      upload = std::move(reserved);
    }
    return JobWork([pins, data, model, upload, threads, scratch, relabel](
                       JobContext& context) -> absl::StatusOr<JobOutcome> {
      SetComputeThreadsForThisThread(threads);  // the job's budget, not the scoring threads'
      RelabelOptions options = relabel;
      options.writer = upload ? &upload->writer() : nullptr;
      options.cancel = [&context] { return context.cancelled(); };
      options.progress = [&context](int done, int total) {
        JobProgress p;
        p.episodes_done = done;
        p.episodes_total = total;
        context.Report(p);
      };
      ASSIGN_OR_RETURN(std::vector<RelabelledEpisodeReport> reports,
                       RelabelEpisodes(*model, *data, options));
      JobOutcome outcome;
      if (upload) {
        RETURN_IF_ERROR(upload->Commit());
        outcome.output_dataset = upload->name();
      }
      nlohmann::json episodes = nlohmann::json::array();
      int relabelled = 0, failed = 0;
      for (const RelabelledEpisodeReport& r : reports) {
        episodes.push_back({{"id", r.id},
                            {"source", EpisodeSourceName(r.source)},
                            {"relabelled", r.relabelled},
                            {"labels", r.labels},
                            {"failed_from", r.failed_from}});
        relabelled += r.relabelled;
        failed += r.relabelled && r.failed_from >= 0;
      }
      outcome.result = {{"episodes", episodes},
                        {"relabelled", relabelled},
                        {"failed", failed}};
      return outcome;
    });
  };
  return jobs_->SubmitPrepared(std::move(spec), prepare);
}

}  // namespace reds
