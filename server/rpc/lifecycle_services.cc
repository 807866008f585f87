#include "server/rpc/lifecycle_services.h"

#include <memory>
#include <optional>
#include <string>

#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "model/status_macros.h"
#include "server/dataset_store.h"
#include "server/episode_upload.h"
#include "server/hand_off.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/rpc/conversions.h"

namespace reds {
namespace {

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
    absl::StatusOr<CallScope> call = AllowCall(*core_, context, Scope::kAdmin, "UploadEpisodes");
    absl::Status enabled = call.ok() ? LifecycleEnabled(*call->space) : call.status();
    if (!enabled.ok()) {
      End(enabled);
    } else {
      upload_ = std::make_unique<UploadSession>(call->space->datasets.get(), core_->uploads);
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
      absl::Status status = GuardedCall([this, &message] { return upload_->Handle(*message); });
      if (!status.ok()) {
        End(status);
      } else if (upload_->committed()) {
        FillSummary(upload_->summary(), response_);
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
  // Finishes the call; an unfinished upload is removed first.
  void End(const absl::Status& status) {
    upload_.reset();
    if (!status.ok()) core_->metrics->RecordError("UploadEpisodes", status.code());
    core_->metrics->latency->Get({"UploadEpisodes"})
        ->Observe(static_cast<double>(absl::GetCurrentTimeNanos() - start_ns_) * 1e-9);
    HandOff(this);
    Finish(ToGrpcStatus(status));
  }

  ServiceCore* const core_;
  v1::DatasetSummary* const response_;
  const int64_t start_ns_;
  v1::UploadEpisodesRequest request_;
  std::unique_ptr<UploadSession> upload_;  // the upload's protocol and data (episode_upload.h)
};

// ---------------------------------------------------------------------------
// WatchJob: the job manager pushes every change; the newest one not yet
// written waits in `pending_` (older ones are dropped), one write at a time.
class WatchReactor : public grpc::ServerWriteReactor<v1::Job> {
 public:
  WatchReactor(ServiceCore* core, grpc::CallbackServerContext* context, const std::string& id)
      : core_(core) {
    core_->metrics->requests->Get({"WatchJob"})->Increment();
    absl::StatusOr<CallScope> call = AllowCall(*core_, context, Scope::kAdmin, "WatchJob");
    absl::Status enabled = call.ok() ? LifecycleEnabled(*call->space) : call.status();
    if (!enabled.ok()) {
      FinishWith(enabled);
      return;
    }
    jobs_ = call->space->jobs.get();
    absl::StatusOr<int64_t> token =
        jobs_->Subscribe(id, [this](const JobRecord& record) { OnRecord(record); });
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
    if (token_ > 0) jobs_->Unsubscribe(token_);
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
    core_->metrics->RecordError("WatchJob", status.code());
    absl::MutexLock lock(&mu_);
    FinishLocked(ToGrpcStatus(status));
  }

  ServiceCore* const core_;
  JobManager* jobs_ = nullptr;  // the caller's tenant's
  absl::Mutex mu_;
  int64_t token_ = 0;  // written before any write starts, read in OnDone
  bool started_ ABSL_GUARDED_BY(mu_) = false;
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool wrote_final_ ABSL_GUARDED_BY(mu_) = false;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
  std::optional<v1::Job> pending_ ABSL_GUARDED_BY(mu_);
  v1::Job current_;
};

// A job call of the lifecycle: `call` (given the caller's tenant's space)
// returns the job record the answer shows.
template <typename Call>
grpc::ServerUnaryReactor* JobCall(ServiceCore* core, grpc::CallbackServerContext* context,
                                  const char* method, v1::Job* response, bool with_episodes,
                                  Call call) {
  return RunUnary(core, context, method, Scope::kAdmin,
                  [core, response, with_episodes, call](TenantSpace& space) -> absl::Status {
                    RETURN_IF_ERROR(LifecycleEnabled(space));
                    ASSIGN_OR_RETURN(JobRecord record, call(space));
                    FillJob(record, with_episodes, core->paths, response);
                    return absl::OkStatus();
                  });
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
  return RunUnary(core, context, "ListDatasets", Scope::kAdmin,
                  [response](TenantSpace& space) -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(space));
    for (const DatasetSummaryInfo& s : space.datasets->List()) FillSummary(s, response->add_datasets());
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* DatasetServiceImpl::GetDataset(grpc::CallbackServerContext* context,
                                                         const v1::GetDatasetRequest* request,
                                                         v1::DatasetSummary* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "GetDataset", Scope::kAdmin,
                  [request, response](TenantSpace& space) -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(space));
    ASSIGN_OR_RETURN(DatasetSummaryInfo summary, space.datasets->Get(request->name()));
    FillSummary(summary, response);
    return absl::OkStatus();
  });
}

grpc::ServerUnaryReactor* DatasetServiceImpl::DeleteDataset(grpc::CallbackServerContext* context,
                                                            const v1::DeleteDatasetRequest* request,
                                                            v1::DeleteDatasetResponse*) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "DeleteDataset", Scope::kAdmin,
                  [request](TenantSpace& space) -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(space));
    return space.datasets->Delete(request->name());
  });
}

// --- JobService --------------------------------------------------------------

grpc::ServerUnaryReactor* JobServiceImpl::Train(grpc::CallbackServerContext* context,
                                                const v1::TrainRequest* request, v1::Job* response) {
  ServiceCore* core = core_;
  return JobCall(core, context, "Train", response, false, [request](TenantSpace& space) {
    return space.lifecycle->SubmitTrain(TrainRequestFromProto(*request));
  });
}

grpc::ServerUnaryReactor* JobServiceImpl::Relabel(grpc::CallbackServerContext* context,
                                                  const v1::RelabelRequest* request,
                                                  v1::Job* response) {
  ServiceCore* core = core_;
  return JobCall(core, context, "Relabel", response, false,
                 [core, request](TenantSpace& space) -> absl::StatusOr<JobRecord> {
                   ASSIGN_OR_RETURN(RelabelJobRequest r, RelabelRequestFromProto(*request));
                   return SubmitRelabel(*space.lifecycle, *space.datasets, std::move(r),
                                        request->episodes(), core->uploads);
                 });
}

grpc::ServerUnaryReactor* JobServiceImpl::GetJob(grpc::CallbackServerContext* context,
                                                 const v1::GetJobRequest* request, v1::Job* response) {
  ServiceCore* core = core_;
  return JobCall(core, context, "GetJob", response, true,
                 [request](TenantSpace& space) { return space.jobs->Get(request->id()); });
}

grpc::ServerUnaryReactor* JobServiceImpl::ListJobs(grpc::CallbackServerContext* context,
                                                   const v1::ListJobsRequest*,
                                                   v1::ListJobsResponse* response) {
  ServiceCore* core = core_;
  return RunUnary(core, context, "ListJobs", Scope::kAdmin,
                  [core, response](TenantSpace& space) -> absl::Status {
    RETURN_IF_ERROR(LifecycleEnabled(space));
    for (const JobRecord& record : space.jobs->List()) {
      FillJob(record, false, core->paths, response->add_jobs());
    }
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
  return JobCall(core, context, "CancelJob", response, false,
                 [request](TenantSpace& space) { return space.jobs->Cancel(request->id()); });
}

}  // namespace reds
