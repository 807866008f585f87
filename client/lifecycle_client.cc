#include "client/lifecycle_client.h"

#include <algorithm>
#include <utility>

namespace reds {

DatasetUpload::~DatasetUpload() {
  if (!finished_ && context_ != nullptr) {
    context_->TryCancel();
    (void)writer_->Finish();
  }
}

absl::Status DatasetUpload::Write(const v1::UploadEpisodesRequest& request) {
  if (finished_) return absl::FailedPreconditionError("the upload is finished");
  if (!writer_->Write(request)) {
    // The server ended the stream (an error): its status says why.
    return FinishStream();
  }
  return absl::OkStatus();
}

absl::Status DatasetUpload::FinishStream() {
  finished_ = true;
  writer_->WritesDone();
  absl::Status status = FromGrpcStatus(writer_->Finish());
  if (status.ok()) return absl::InternalError("the server ended the upload early without an error");
  return status;
}

absl::Status DatasetUpload::AddEpisode(const v1::EpisodeHeader& header,
                                       const std::vector<v1::StepFrames>& steps) {
  v1::UploadEpisodesRequest request;
  *request.mutable_episode() = header;
  if (absl::Status s = Write(request); !s.ok()) return s;
  for (const v1::StepFrames& step : steps) {
    v1::UploadEpisodesRequest message;
    *message.mutable_step() = step;
    if (absl::Status s = Write(message); !s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::DatasetSummary> DatasetUpload::Commit() {
  v1::UploadEpisodesRequest request;
  request.mutable_commit();
  if (absl::Status s = Write(request); !s.ok()) return s;
  finished_ = true;
  writer_->WritesDone();
  absl::Status status = FromGrpcStatus(writer_->Finish());
  if (!status.ok()) return status;
  return response_;
}

absl::Status DatasetUpload::Abort() {
  if (finished_) return absl::OkStatus();
  finished_ = true;
  writer_->WritesDone();
  return FromGrpcStatus(writer_->Finish());
}

LifecycleClient::LifecycleClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options)
    : options_(options),
      channel_(std::move(channel)),
      datasets_(v1::DatasetService::NewStub(channel_)),
      jobs_(v1::JobService::NewStub(channel_)),
      admin_(v1::ModelAdminService::NewStub(channel_)) {}

std::unique_ptr<LifecycleClient> LifecycleClient::Create(std::shared_ptr<grpc::Channel> channel,
                                                         ClientOptions options) {
  return std::unique_ptr<LifecycleClient>(new LifecycleClient(std::move(channel), options));
}

void LifecycleClient::SetDeadline(grpc::ClientContext* context, absl::Duration deadline) const {
  PrepareContext(context, options_, deadline);
}

absl::StatusOr<std::unique_ptr<DatasetUpload>> LifecycleClient::BeginUpload(
    const std::string& dataset) {
  std::unique_ptr<DatasetUpload> upload(new DatasetUpload());
  upload->context_ = std::make_unique<grpc::ClientContext>();
  SetDeadline(upload->context_.get(), options_.stream_deadline);
  upload->writer_ = datasets_->UploadEpisodes(upload->context_.get(), &upload->response_);
  v1::UploadEpisodesRequest start;
  start.mutable_start()->set_dataset(dataset);
  if (absl::Status s = upload->Write(start); !s.ok()) return s;
  return upload;
}

// One unary call with the default deadline.
#define REDS_UNARY(stub, method, request, Response)                                \
  do {                                                                             \
    grpc::ClientContext context;                                                   \
    SetDeadline(&context, options_.deadline);                                      \
    Response response;                                                             \
    absl::Status status = FromGrpcStatus(stub->method(&context, request, &response)); \
    if (!status.ok()) return status;                                               \
    return response;                                                               \
  } while (false)

absl::StatusOr<v1::ListDatasetsResponse> LifecycleClient::ListDatasets() {
  REDS_UNARY(datasets_, ListDatasets, v1::ListDatasetsRequest(), v1::ListDatasetsResponse);
}

absl::StatusOr<v1::DatasetSummary> LifecycleClient::GetDataset(const std::string& name) {
  v1::GetDatasetRequest request;
  request.set_name(name);
  REDS_UNARY(datasets_, GetDataset, request, v1::DatasetSummary);
}

absl::Status LifecycleClient::DeleteDataset(const std::string& name) {
  v1::DeleteDatasetRequest request;
  request.set_name(name);
  grpc::ClientContext context;
  SetDeadline(&context, options_.deadline);
  v1::DeleteDatasetResponse response;
  return FromGrpcStatus(datasets_->DeleteDataset(&context, request, &response));
}

absl::StatusOr<v1::Job> LifecycleClient::Train(const v1::TrainRequest& request) {
  REDS_UNARY(jobs_, Train, request, v1::Job);
}

absl::StatusOr<v1::Job> LifecycleClient::Relabel(const v1::RelabelRequest& request) {
  REDS_UNARY(jobs_, Relabel, request, v1::Job);
}

absl::StatusOr<v1::Job> LifecycleClient::GetJob(const std::string& id) {
  v1::GetJobRequest request;
  request.set_id(id);
  REDS_UNARY(jobs_, GetJob, request, v1::Job);
}

absl::StatusOr<v1::ListJobsResponse> LifecycleClient::ListJobs() {
  REDS_UNARY(jobs_, ListJobs, v1::ListJobsRequest(), v1::ListJobsResponse);
}

absl::StatusOr<v1::Job> LifecycleClient::CancelJob(const std::string& id) {
  v1::CancelJobRequest request;
  request.set_id(id);
  REDS_UNARY(jobs_, CancelJob, request, v1::Job);
}

absl::StatusOr<v1::ModelStatus> LifecycleClient::SetLabel(const std::string& model,
                                                          const std::string& label,
                                                          int64_t version) {
  v1::SetLabelRequest request;
  request.set_model(model);
  request.set_label(label);
  request.set_version(version);
  REDS_UNARY(admin_, SetLabel, request, v1::ModelStatus);
}

absl::StatusOr<v1::ModelStatus> LifecycleClient::DeleteLabel(const std::string& model,
                                                             const std::string& label) {
  v1::DeleteLabelRequest request;
  request.set_model(model);
  request.set_label(label);
  REDS_UNARY(admin_, DeleteLabel, request, v1::ModelStatus);
}

absl::StatusOr<v1::ModelStatus> LifecycleClient::StartCanary(const std::string& model,
                                                             int64_t version, double share) {
  v1::StartCanaryRequest request;
  request.set_model(model);
  request.set_version(version);
  request.set_share(share);
  REDS_UNARY(admin_, StartCanary, request, v1::ModelStatus);
}

absl::StatusOr<v1::ModelStatus> LifecycleClient::Promote(const std::string& model) {
  v1::PromoteRequest request;
  request.set_model(model);
  REDS_UNARY(admin_, Promote, request, v1::ModelStatus);
}

absl::StatusOr<v1::ModelStatus> LifecycleClient::Rollback(const std::string& model,
                                                          const std::string& label) {
  v1::RollbackRequest request;
  request.set_model(model);
  request.set_label(label);
  REDS_UNARY(admin_, Rollback, request, v1::ModelStatus);
}

#undef REDS_UNARY

absl::Status LifecycleClient::WatchOnce(const std::string& id,
                                        const std::function<void(const v1::Job&)>& on_update,
                                        v1::Job* last, bool* any) {
  grpc::ClientContext context;
  SetDeadline(&context, options_.stream_deadline);
  v1::WatchJobRequest request;
  request.set_id(id);
  std::unique_ptr<grpc::ClientReader<v1::Job>> reader = jobs_->WatchJob(&context, request);
  v1::Job job;
  while (reader->Read(&job)) {
    *any = true;
    if (on_update) on_update(job);
    *last = job;
  }
  return FromGrpcStatus(reader->Finish());
}

absl::StatusOr<v1::Job> LifecycleClient::WatchJob(
    const std::string& id, const std::function<void(const v1::Job&)>& on_update) {
  const absl::Time give_up = absl::Now() + options_.job_reconnect;
  v1::Job last;
  bool any = false;
  while (true) {
    absl::Status status = WatchOnce(id, on_update, &last, &any);
    // Only a watch that was under way follows the job: a first call that
    // fails (wrong address, TLS, a server that is down) returns at once.
    const bool broken = any && (status.code() == absl::StatusCode::kUnavailable ||
                                status.code() == absl::StatusCode::kCancelled);
    const bool interrupted =
        status.ok() && any && last.state() == v1::JOB_STATE_FAILED && last.interrupted();
    if (!broken && !interrupted) {
      if (!status.ok()) return status;
      if (!any) return absl::InternalError("WatchJob ended without a message");
      return last;
    }
    // The server is going away or restarting: wait for it, then watch again
    // (it queues an interrupted training job again when it starts).
    const absl::Time now = absl::Now();
    if (now >= give_up) return interrupted ? absl::StatusOr<v1::Job>(last) : status;
    absl::SleepFor(std::min(absl::Milliseconds(500), give_up - now));
    channel_->WaitForConnected(absl::ToChronoTime(give_up));
  }
}

}  // namespace reds
