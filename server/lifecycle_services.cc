#include "server/lifecycle_services.h"

#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/names.h"
#include "model/status_macros.h"
#include "server/dataset_store.h"
#include "server/frames.h"
#include "server/hand_off.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/limits.h"

namespace reds {
namespace {

constexpr int kMaxUploadSteps = 100000;                  // steps of one uploaded episode
constexpr int64_t kMaxUploadEpisodeBytes = int64_t{1} << 30;  // decoded pixels held per episode

v1::JobState ToProto(JobState state) {
  switch (state) {
    case JobState::kQueued:
      return v1::JOB_STATE_QUEUED;
    case JobState::kRunning:
      return v1::JOB_STATE_RUNNING;
    case JobState::kSucceeded:
      return v1::JOB_STATE_SUCCEEDED;
    case JobState::kFailed:
      return v1::JOB_STATE_FAILED;
    case JobState::kCancelled:
      return v1::JOB_STATE_CANCELLED;
  }
  return v1::JOB_STATE_UNKNOWN;
}

// `r` as a client sees it: its error, request and result without the
// server's paths.
void FillJob(const JobRecord& r, bool with_episodes, const ServerPaths& paths, v1::Job* out) {
  out->set_id(r.id);
  out->set_kind(r.spec.kind);
  out->set_state(ToProto(r.state));
  out->set_model(r.spec.model);
  for (const std::string& d : r.spec.datasets) out->add_datasets(d);
  out->set_error(ScrubPaths(paths.Relative(r.error)));
  out->set_created_unix_ms(r.created_ms);
  out->set_started_unix_ms(r.started_ms);
  out->set_finished_unix_ms(r.finished_ms);
  v1::JobProgress* p = out->mutable_progress();
  p->set_step(r.progress.step);
  p->set_total_steps(r.progress.total_steps);
  p->set_loss(r.progress.loss);
  p->set_epic(r.progress.epic);
  p->set_progressive(r.progress.progressive);
  p->set_contrastive(r.progress.contrastive);
  p->set_failure_ranking(r.progress.failure_ranking);
  p->set_steps_per_second(r.progress.steps_per_second);
  p->set_eta_seconds(r.progress.eta_seconds);
  p->set_validated(r.progress.validated);
  p->set_validated_step(r.progress.validated_step);
  p->set_val_epic(r.progress.val_epic);
  p->set_val_precision(r.progress.val_precision);
  p->set_episodes_done(r.progress.episodes_done);
  p->set_episodes_total(r.progress.episodes_total);
  out->set_published_version(r.outcome.published_version);
  out->set_model_version(r.spec.model_version);
  out->set_output_dataset(r.spec.output_dataset);
  out->set_request_json(paths.ClientJson(r.spec.request.dump()));
  out->set_restarts(r.restarts);
  out->set_interrupted(r.interrupted);
  if (r.spec.kind == "train" && !r.outcome.result.is_null()) {
    out->set_result_json(paths.ClientJson(r.outcome.result.dump()));
  }
  if (r.spec.kind == "relabel" && r.outcome.result.is_object()) {
    nlohmann::json summary = r.outcome.result;
    const nlohmann::json episodes = summary.value("episodes", nlohmann::json::array());
    summary.erase("episodes");
    out->set_result_json(paths.ClientJson(summary.dump()));
    if (with_episodes) {
      for (const nlohmann::json& e : episodes) {
        v1::RelabelledEpisode* re = out->add_episodes();
        re->set_id(e.value("id", ""));
        re->set_source(e.value("source", ""));
        re->set_relabelled(e.value("relabelled", false));
        for (int label : e.value("labels", std::vector<int>{})) re->add_labels(label);
        re->set_failed_from(e.value("failed_from", -1));
      }
    }
  }
}

void FillSummary(const DatasetSummaryInfo& s, v1::DatasetSummary* out) {
  out->set_name(s.name);
  out->set_episodes(s.episodes);
  out->set_steps(s.steps);
  for (const std::string& t : s.tasks) out->add_tasks(t);
  for (const std::string& c : s.cameras) out->add_cameras(c);
  out->set_bytes(s.bytes);
  for (const auto& [source, n] : s.sources) (*out->mutable_sources())[source] = n;
  out->set_frame_size(s.frame_size);
  for (const std::string& j : s.used_by) out->add_used_by_jobs(j);
}

absl::Status LifecycleEnabled(const ServiceCore& core) {
  if (core.lifecycle == nullptr) {
    return absl::FailedPreconditionError("this server runs without --data_root: no datasets or jobs");
  }
  return absl::OkStatus();
}

// Builds episodes from headers and steps (an upload stream, or the inline
// episodes of a Relabel request) with the model library's checks, into a
// DatasetWriter: the header is validated before any frame arrives, the
// first frame fixes the (square) frame size, and the episode is written
// when its last step arrived.
class EpisodeAssembler {
 public:
  EpisodeAssembler(DatasetWriter* writer, int64_t max_frame_bytes, const RequestLimits& limits)
      : writer_(writer), max_frame_bytes_(max_frame_bytes), limits_(limits) {}
  int episodes_done() const { return episodes_done_; }
  void Clear() {
    episode_.reset();
    frames_.clear();
  }

  absl::Status NoOpenEpisode(const char* what) const {
    if (episode_.has_value()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "episode ", episodes_done_, ": ", frames_.empty() ? 0 : frames_[0].size(), " of ",
          episode_->num_steps, " steps were sent before ", what));
    }
    return absl::OkStatus();
  }

  absl::Status Begin(const v1::EpisodeHeader& h) {
    // The request's bounds before the library's rules, whose messages
    // repeat the values.
    const std::string where = absl::StrCat("episode ", episodes_done_, ": ");
    RETURN_IF_ERROR(PrefixStatus(where, CheckTaskName(h.task())));
    RETURN_IF_ERROR(PrefixStatus(where, CheckInstructions(h.instructions(), limits_)));
    for (const std::string& camera : h.cameras()) {
      RETURN_IF_ERROR(PrefixStatus(where, ValidateName("camera", camera)));
    }
    if (h.source().size() > kMaxNameLength) {
      return QuotingError(absl::StatusCode::kInvalidArgument,
                          absl::StrCat(where, "unknown episode source '"), h.source(),
                          "' (expected expert, rollout or relabelled)");
    }
    EpisodeInfo info;
    info.task = h.task();
    info.instructions.assign(h.instructions().begin(), h.instructions().end());
    info.cameras.assign(h.cameras().begin(), h.cameras().end());
    info.num_steps = h.num_steps();
    info.labels.assign(h.labels().begin(), h.labels().end());
    info.failed_from = h.has_failed_from() ? h.failed_from() : -1;
    info.success = h.success();
    ASSIGN_OR_RETURN(info.source, ParseEpisodeSource(h.source().empty() ? "expert" : h.source()));
    info.dense_reward.assign(h.dense_reward().begin(), h.dense_reward().end());
    if (info.num_steps < 1 || info.num_steps > kMaxUploadSteps) {
      return absl::InvalidArgumentError(absl::StrCat("episode ", episodes_done_, ": num_steps ",
                                                     info.num_steps, " is not in [1, ",
                                                     kMaxUploadSteps, "]"));
    }
    // The library's rules, checked before any frame arrives (the frame size
    // is checked with the frames).
    info.height = info.width = 1;
    absl::Status valid = ValidateEpisodeInfo(info);
    if (!valid.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("episode ", episodes_done_, ": ", valid.message()));
    }
    info.height = info.width = 0;
    episode_ = std::move(info);
    frames_.assign(episode_->cameras.size(), {});
    return absl::OkStatus();
  }

  absl::Status AddStep(const v1::StepFrames& step) {
    if (!episode_.has_value()) return absl::InvalidArgumentError("StepFrames before an EpisodeHeader");
    const int t = static_cast<int>(frames_[0].size());
    const std::string what = absl::StrCat("episode ", episodes_done_, " step ", t);
    if (episode_->height == 0) {
      // The first frame decides the episode's frame size.
      if (step.frames_size() == 0) return absl::InvalidArgumentError(absl::StrCat(what, ": no frames"));
      const v1::Frame& f = step.frames(0);
      int width = 0, height = 0;
      if (f.has_raw()) {
        height = f.raw().height();
        width = f.raw().width();
      } else {
        const ImageHeader header = PeekImageHeader(f.encoded(), &width, &height);
        if (header == ImageHeader::kNotAnImage) {
          return absl::InvalidArgumentError(
              absl::StrCat(what, ": the first frame is neither raw RGB nor a PNG / JPEG file"));
        }
        if (header == ImageHeader::kCorrupt) {
          return absl::InvalidArgumentError(absl::StrCat(
              what, ": the first frame could not be decoded (corrupt PNG/JPEG header)"));
        }
      }
      if (height < 1 || height != width) {
        return absl::InvalidArgumentError(absl::StrCat(
            what, ": frames must be square (height x width ", height, "x", width, ")"));
      }
      const int64_t bytes = int64_t{episode_->num_steps} * static_cast<int64_t>(frames_.size()) *
                            height * width * 3;
      if (bytes > kMaxUploadEpisodeBytes) {
        return absl::ResourceExhaustedError(absl::StrCat(
            what, ": the episode would hold ", bytes, " bytes of pixels, over the limit of ",
            kMaxUploadEpisodeBytes, ": split it"));
      }
      episode_->height = episode_->width = height;
      google::protobuf::RepeatedPtrField<std::string> names(episode_->cameras.begin(),
                                                            episode_->cameras.end());
      ASSIGN_OR_RETURN(layout_, MakeCameraLayout(names, episode_->cameras, height,
                                                 max_frame_bytes_));
    }
    StepFrames converted;
    RETURN_IF_ERROR(ConvertStep(step, layout_, what, &converted));
    for (size_t c = 0; c < converted.size(); ++c) frames_[c].push_back(converted[c].clone());
    if (static_cast<int>(frames_[0].size()) < episode_->num_steps) return absl::OkStatus();
    absl::StatusOr<std::string> added = writer_->Add(*episode_, frames_);
    if (!added.ok()) {
      return absl::Status(added.status().code(),
                          absl::StrCat("episode ", episodes_done_, ": ", added.status().message()));
    }
    ++episodes_done_;
    episode_.reset();
    frames_.clear();
    return absl::OkStatus();
  }

 private:
  DatasetWriter* const writer_;
  const int64_t max_frame_bytes_;
  const RequestLimits limits_;
  std::optional<EpisodeInfo> episode_;
  std::vector<std::vector<cv::Mat>> frames_;  // [camera][step] of the open episode
  CameraLayout layout_;
  int episodes_done_ = 0;
};

// ---------------------------------------------------------------------------
// UploadEpisodes: messages are handled one at a time on the worker pool (the
// next read starts when the previous message is done), so decoding and
// writing never run on a gRPC thread.
class UploadReactor : public grpc::ServerReadReactor<v1::UploadEpisodesRequest> {
 public:
  UploadReactor(ServiceCore* core, grpc::CallbackServerContext* context,
                v1::DatasetSummary* response)
      : core_(core), response_(response), start_ns_(absl::GetCurrentTimeNanos()) {
    core_->metrics->requests->Get({"UploadEpisodes"})->Increment();
    absl::Status enabled = Authorize(*core_, context, Scope::kAdmin).status();
    if (enabled.ok()) enabled = LifecycleEnabled(*core_);
    if (!enabled.ok()) {
      End(enabled);
    } else if (core_->sessions->draining()) {
      End(absl::UnavailableError("server is shutting down"));
    } else {
      HandOff(this);
      StartRead(&request_);
    }
  }

  // Each message is handled on a pool thread; the next read starts when it
  // is done, so the reactor's state passes from one thread to the next.
  void OnReadDone(bool ok) override {
    TakeOver(this);
    if (!ok) {
      End(absl::InvalidArgumentError(
          "the upload ended without UploadCommit: nothing was stored"));
      return;
    }
    auto message = std::make_shared<v1::UploadEpisodesRequest>(std::move(request_));
    request_.Clear();
    absl::Status scheduled = core_->pool->Schedule([this, message] {
      absl::Status status = GuardedCall([this, &message] { return Handle(*message); });
      if (!status.ok()) {
        End(status);
      } else if (committed_) {
        End(absl::OkStatus());
      } else {
        HandOff(this);
        StartRead(&request_);
      }
    });
    if (!scheduled.ok()) End(scheduled);
  }

  void OnDone() override {
    TakeOver(this);
    delete this;
  }

 private:
  absl::Status Handle(const v1::UploadEpisodesRequest& message) {
    switch (message.kind_case()) {
      case v1::UploadEpisodesRequest::kStart: {
        if (upload_ != nullptr) return absl::InvalidArgumentError("a second UploadStart");
        ASSIGN_OR_RETURN(upload_, core_->datasets->BeginUpload(message.start().dataset()));
        assembler_.emplace(&upload_->writer(), core_->options.max_frame_bytes,
                           core_->options.limits);
        return absl::OkStatus();
      }
      case v1::UploadEpisodesRequest::kEpisode:
        RETURN_IF_ERROR(NeedStart());
        RETURN_IF_ERROR(assembler_->NoOpenEpisode("the next EpisodeHeader"));
        return assembler_->Begin(message.episode());
      case v1::UploadEpisodesRequest::kStep:
        RETURN_IF_ERROR(NeedStart());
        return assembler_->AddStep(message.step());
      case v1::UploadEpisodesRequest::kCommit: {
        RETURN_IF_ERROR(NeedStart());
        RETURN_IF_ERROR(assembler_->NoOpenEpisode("UploadCommit"));
        const std::string name = upload_->name();
        absl::Status committed = upload_->Commit();
        upload_.reset();
        RETURN_IF_ERROR(committed);
        ASSIGN_OR_RETURN(DatasetSummaryInfo summary, core_->datasets->Get(name));
        FillSummary(summary, response_);
        committed_ = true;
        LOG(INFO) << "dataset " << name << " uploaded: " << summary.episodes << " episodes, "
                  << summary.steps << " steps";
        return absl::OkStatus();
      }
      default:
        return absl::InvalidArgumentError("an UploadEpisodesRequest with nothing set");
    }
  }

  absl::Status NeedStart() const {
    if (upload_ == nullptr) return absl::InvalidArgumentError("UploadStart must come first");
    return absl::OkStatus();
  }

  // Finishes the call; an unfinished upload is removed first.
  void End(const absl::Status& status) {
    assembler_.reset();
    upload_.reset();
    if (!status.ok()) core_->metrics->RecordError("UploadEpisodes", static_cast<int>(status.code()));
    core_->metrics->latency->Get({"UploadEpisodes"})
        ->Observe(static_cast<double>(absl::GetCurrentTimeNanos() - start_ns_) * 1e-9);
    HandOff(this);
    Finish(ToGrpcStatus(status));
  }

  ServiceCore* const core_;
  v1::DatasetSummary* const response_;
  const int64_t start_ns_;
  v1::UploadEpisodesRequest request_;
  std::unique_ptr<DatasetStore::Upload> upload_;
  std::optional<EpisodeAssembler> assembler_;  // writes into upload_
  bool committed_ = false;
};

// ---------------------------------------------------------------------------
// WatchJob: the job manager pushes every change; the newest one not yet
// written waits in `pending_` (older ones are dropped), one write at a time.
class WatchReactor : public grpc::ServerWriteReactor<v1::Job> {
 public:
  WatchReactor(ServiceCore* core, grpc::CallbackServerContext* context, const std::string& id)
      : core_(core) {
    core_->metrics->requests->Get({"WatchJob"})->Increment();
    absl::Status enabled = AllowCall(*core_, context, Scope::kAdmin);
    if (enabled.ok()) enabled = LifecycleEnabled(*core_);
    if (!enabled.ok()) {
      FinishWith(enabled);
      return;
    }
    absl::StatusOr<int64_t> token =
        core_->jobs->Subscribe(id, [this](const JobRecord& record) { OnRecord(record); });
    if (!token.ok()) {
      FinishWith(token.status());
      return;
    }
    absl::MutexLock lock(&mu_);
    token_ = *token;
    started_ = true;
    WriteNextLocked();
  }

  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    writing_ = false;
    if (!ok || wrote_final_) {
      FinishLocked(grpc::Status::OK);
      return;
    }
    WriteNextLocked();
  }

  void OnDone() override {
    if (token_ > 0) core_->jobs->Unsubscribe(token_);
    delete this;
  }

 private:
  void OnRecord(const JobRecord& record) {
    v1::Job job;
    FillJob(record, /*with_episodes=*/IsFinal(record.state), core_->paths, &job);
    absl::MutexLock lock(&mu_);
    pending_ = std::move(job);
    if (started_ && !writing_) WriteNextLocked();
  }

  void WriteNextLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finished_ || !pending_.has_value()) return;
    current_ = *std::move(pending_);
    pending_.reset();
    wrote_final_ = current_.state() == v1::JOB_STATE_SUCCEEDED ||
                   current_.state() == v1::JOB_STATE_FAILED ||
                   current_.state() == v1::JOB_STATE_CANCELLED;
    writing_ = true;
    StartWrite(&current_);
  }

  void FinishLocked(const grpc::Status& status) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finished_) return;
    finished_ = true;
    Finish(status);
  }

  void FinishWith(const absl::Status& status) {
    core_->metrics->RecordError("WatchJob", static_cast<int>(status.code()));
    absl::MutexLock lock(&mu_);
    FinishLocked(ToGrpcStatus(status));
  }

  ServiceCore* const core_;
  absl::Mutex mu_;
  int64_t token_ = 0;  // written before any write starts, read in OnDone
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool wrote_final_ ABSL_GUARDED_BY(mu_) = false;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
  std::optional<v1::Job> pending_ ABSL_GUARDED_BY(mu_);
  v1::Job current_;
};

// The inline episodes of a Relabel request into a dataset folder.
absl::Status WriteInline(const v1::RelabelRequest& request, const std::string& dir,
                         int64_t max_frame_bytes, const RequestLimits& limits) {
  ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer, DatasetWriter::Create(dir));
  EpisodeAssembler assembler(writer.get(), max_frame_bytes, limits);
  for (const v1::InlineEpisode& episode : request.episodes()) {
    RETURN_IF_ERROR(assembler.Begin(episode.header()));
    if (episode.steps_size() != episode.header().num_steps()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "episode ", assembler.episodes_done(), ": ", episode.steps_size(), " steps for num_steps ",
          episode.header().num_steps()));
    }
    for (const v1::StepFrames& step : episode.steps()) RETURN_IF_ERROR(assembler.AddStep(step));
  }
  return absl::OkStatus();
}

TrainJobRequest FromProto(const v1::TrainRequest& r) {
  TrainJobRequest out;
  out.model = r.model();
  out.datasets.assign(r.datasets().begin(), r.datasets().end());
  const v1::TrainingOptions& o = r.options();
  if (!o.preset().empty()) out.preset = o.preset();
  if (o.has_steps()) out.steps = o.steps();
  if (o.has_batch_size()) out.batch_size = o.batch_size();
  if (o.has_lr()) out.lr = o.lr();
  if (o.has_seed()) out.seed = o.seed();
  out.cameras.assign(o.cameras().begin(), o.cameras().end());
  if (o.has_failure_reward()) out.failure_reward = o.failure_reward();
  if (o.has_failure_ranking()) out.failure_ranking = o.failure_ranking();
  if (o.has_val_fraction()) out.val_fraction = o.val_fraction();
  if (o.has_eval_every()) out.eval_every = o.eval_every();
  if (o.has_patience()) out.patience = o.patience();
  if (o.has_calibration()) out.calibration = o.calibration();
  if (o.has_schedule()) out.schedule = o.schedule();
  if (o.has_canonical_pool()) out.canonical_pool = o.canonical_pool();
  if (o.has_shift_pad()) out.shift_pad = o.shift_pad();
  if (o.has_color_jitter()) out.color_jitter = o.color_jitter();
  if (o.has_window()) out.window = o.window();
  if (o.has_failure_contrastive()) out.failure_contrastive = o.failure_contrastive();
  if (o.has_failure_head()) out.failure_head = o.failure_head();
  if (o.has_failure_signal()) out.failure_signal = o.failure_signal();
  if (o.has_failure_onset()) out.failure_onset = o.failure_onset();
  if (o.has_method()) out.method = o.method();
  if (o.has_encoder()) out.encoder = o.encoder();
  if (o.has_encoder_file()) out.encoder_file = o.encoder_file();
  if (o.has_encoder_input_size()) out.encoder_input_size = o.encoder_input_size();
  if (o.has_encoder_normalisation()) out.encoder_normalisation = o.encoder_normalisation();
  if (o.has_encoder_pooling()) out.encoder_pooling = o.encoder_pooling();
  if (o.has_text_encoder_file()) out.text_encoder_file = o.text_encoder_file();
  if (o.has_tokenizer_file()) out.tokenizer_file = o.tokenizer_file();
  out.base_version = r.base_version();
  return out;
}

// Who made a change, for the audit log: the token's caller name (or the peer
// address on a server without tokens). Only used after RunUnary authorised.
std::string Who(const ServiceCore& core, const grpc::CallbackServerContext* context) {
  absl::StatusOr<Caller> caller = Authorize(core, context, Scope::kAdmin);
  return caller.ok() ? caller->name : context->peer();
}

}  // namespace

// --- DatasetService ----------------------------------------------------------

grpc::ServerReadReactor<v1::UploadEpisodesRequest>* DatasetServiceImpl::UploadEpisodes(
    grpc::CallbackServerContext* context, v1::DatasetSummary* response) {
  return new UploadReactor(core_, context, response);
}

grpc::ServerUnaryReactor* DatasetServiceImpl::ListDatasets(grpc::CallbackServerContext* context,
                                                           const v1::ListDatasetsRequest*,
                                                           v1::ListDatasetsResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "ListDatasets", Scope::kAdmin, [core, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    for (const DatasetSummaryInfo& s : core->datasets->List()) FillSummary(s, response->add_datasets());
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* DatasetServiceImpl::GetDataset(grpc::CallbackServerContext* context,
                                                         const v1::GetDatasetRequest* request,
                                                         v1::DatasetSummary* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "GetDataset", Scope::kAdmin, [core, request, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    ASSIGN_OR_RETURN(DatasetSummaryInfo summary, core->datasets->Get(request->name()));
    FillSummary(summary, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* DatasetServiceImpl::DeleteDataset(grpc::CallbackServerContext* context,
                                                            const v1::DeleteDatasetRequest* request,
                                                            v1::DeleteDatasetResponse*) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "DeleteDataset", Scope::kAdmin, [core, request]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    return core->datasets->Delete(request->name());
  });
}

// --- JobService --------------------------------------------------------------

grpc::ServerUnaryReactor* JobServiceImpl::Train(grpc::CallbackServerContext* context,
                                                const v1::TrainRequest* request, v1::Job* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "Train", Scope::kAdmin, [core, request, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    ASSIGN_OR_RETURN(JobRecord record, core->lifecycle->SubmitTrain(FromProto(*request)));
    FillJob(record, false, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* JobServiceImpl::Relabel(grpc::CallbackServerContext* context,
                                                  const v1::RelabelRequest* request,
                                                  v1::Job* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "Relabel", Scope::kAdmin, [core, request, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    RelabelJobRequest r;
    r.model = request->model().name();
    if (request->model().version_choice_case() == v1::ModelSpec::kVersion) {
      if (request->model().version() <= 0) return absl::InvalidArgumentError("model.version must be > 0");
      r.version = request->model().version();
    }
    if (request->model().version_choice_case() == v1::ModelSpec::kLabel) {
      if (request->model().label().empty()) return absl::InvalidArgumentError("model.label is empty");
      r.label = request->model().label();
    }
    r.dataset = request->dataset();
    r.output_dataset = request->output_dataset();
    if (!request->keep().empty()) r.keep = request->keep();
    if (!request->failure_rule().empty()) r.failure_rule = request->failure_rule();
    if (request->episodes_size() > 0) {
      if (!r.dataset.empty()) return absl::InvalidArgumentError("give a dataset or inline episodes, not both");
      ASSIGN_OR_RETURN(r.inline_dir, core->datasets->MakeScratchDir());
      absl::Status written = WriteInline(*request, r.inline_dir, core->options.max_frame_bytes,
                                            core->options.limits);
      if (!written.ok()) {
        std::error_code ec;
        std::filesystem::remove_all(r.inline_dir, ec);
        return written;
      }
    }
    ASSIGN_OR_RETURN(JobRecord record, core->lifecycle->SubmitRelabel(r));
    FillJob(record, false, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* JobServiceImpl::GetJob(grpc::CallbackServerContext* context,
                                                 const v1::GetJobRequest* request, v1::Job* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "GetJob", Scope::kAdmin, [core, request, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    ASSIGN_OR_RETURN(JobRecord record, core->jobs->Get(request->id()));
    FillJob(record, true, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* JobServiceImpl::ListJobs(grpc::CallbackServerContext* context,
                                                   const v1::ListJobsRequest*,
                                                   v1::ListJobsResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "ListJobs", Scope::kAdmin, [core, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    for (const JobRecord& record : core->jobs->List()) FillJob(record, false, core->paths, response->add_jobs());
    return absl::OkStatus();
  });
}

grpc::ServerWriteReactor<v1::Job>* JobServiceImpl::WatchJob(grpc::CallbackServerContext* context,
                                                            const v1::WatchJobRequest* request) {
  return new WatchReactor(core_, context, request->id());
}

grpc::ServerUnaryReactor* JobServiceImpl::CancelJob(grpc::CallbackServerContext* context,
                                                    const v1::CancelJobRequest* request,
                                                    v1::Job* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "CancelJob", Scope::kAdmin, [core, request, response]() -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(*core));
    ASSIGN_OR_RETURN(JobRecord record, core->jobs->Cancel(request->id()));
    FillJob(record, false, core->paths, response);
    return absl::OkStatus();
  });
}

// --- ModelAdminService -------------------------------------------------------

grpc::ServerUnaryReactor* ModelAdminServiceImpl::SetLabel(grpc::CallbackServerContext* context,
                                                          const v1::SetLabelRequest* request,
                                                          v1::ModelStatus* response) {
  ServiceCore* core = core_;
  const std::string who = Who(*core, context);
  return RunUnary(core, context, "SetLabel", Scope::kAdmin, [core, request, response, who]() -> absl::Status {
    ASSIGN_OR_RETURN(ModelInfo info, core->registry->SetLabel(request->model(), request->label(),
                                                              request->version(), who));
    FillModelStatus(info, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::DeleteLabel(grpc::CallbackServerContext* context,
                                                             const v1::DeleteLabelRequest* request,
                                                             v1::ModelStatus* response) {
  ServiceCore* core = core_;
  const std::string who = Who(*core, context);
  return RunUnary(core, context, "DeleteLabel", Scope::kAdmin, [core, request, response, who]() -> absl::Status {
    ASSIGN_OR_RETURN(ModelInfo info,
                     core->registry->DeleteLabel(request->model(), request->label(), who));
    FillModelStatus(info, core->paths, response);
    return absl::OkStatus();
  });
}

// One rollout change through the registry on the worker pool.
template <typename Change>
grpc::ServerUnaryReactor* RolloutCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                      const char* method, v1::ModelStatus* response,
                                      Change change) {
  const std::string who = Who(*core, context);
  return RunUnary(core, context, method, Scope::kAdmin, [core, response, who, change]() -> absl::Status {
    ASSIGN_OR_RETURN(ModelInfo info, change(*core->registry, who));
    FillModelStatus(info, core->paths, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::StartCanary(grpc::CallbackServerContext* context,
                                                             const v1::StartCanaryRequest* request,
                                                             v1::ModelStatus* response) {
  return RolloutCall(core_, context, "StartCanary", response,
                     [request](VersionRegistry& registry, const std::string& who) {
                       return registry.StartCanary(request->model(), request->version(),
                                                   request->share(), who);
                     });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::Promote(grpc::CallbackServerContext* context,
                                                         const v1::PromoteRequest* request,
                                                         v1::ModelStatus* response) {
  return RolloutCall(core_, context, "Promote", response,
                     [request](VersionRegistry& registry, const std::string& who) {
                       return registry.Promote(request->model(), who);
                     });
}

grpc::ServerUnaryReactor* ModelAdminServiceImpl::Rollback(grpc::CallbackServerContext* context,
                                                          const v1::RollbackRequest* request,
                                                          v1::ModelStatus* response) {
  return RolloutCall(core_, context, "Rollback", response,
                     [request](VersionRegistry& registry, const std::string& who) {
                       return registry.Rollback(request->model(), request->label(), who);
                     });
}

}  // namespace reds
