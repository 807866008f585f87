// The model lifecycle from a client: uploading datasets, Train and Relabel
// jobs (watching their progress), and labels for rollouts. Shares a channel
// (MakeChannel, channel.h) or makes its own.
//
//   auto lifecycle = LifecycleClient::Create(MakeChannel("127.0.0.1:50051", options), options);
//   auto upload = lifecycle->BeginUpload("demos");     // then AddEpisode..., Commit()
//   auto job = lifecycle->Train(request);              // returns at once
//   lifecycle->WatchJob(job->id(), [](const v1::Job& j) { ... });  // until it ends
//   lifecycle->SetLabel("push", "stable", job->published_version());
//
// Thread safety: LifecycleClient is thread-safe; a DatasetUpload is used by
// one thread.
#ifndef REDS_CLIENT_LIFECYCLE_CLIENT_H_
#define REDS_CLIENT_LIFECYCLE_CLIENT_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "client/channel.h"
#include "grpcpp/grpcpp.h"
#include "reds/v1/reward.grpc.pb.h"

namespace reds {

// One UploadEpisodes stream. Nothing is stored unless Commit() succeeds;
// destroying an upload before that cancels it.
class DatasetUpload {
 public:
  ~DatasetUpload();
  // The header, then its num_steps steps (every camera each step).
  absl::Status AddEpisode(const v1::EpisodeHeader& header, const std::vector<v1::StepFrames>& steps);
  // Sends UploadCommit and returns the stored dataset (or the server's error).
  absl::StatusOr<v1::DatasetSummary> Commit();
  // Ends the stream without committing; returns the server's final status.
  absl::Status Abort();

 private:
  friend class LifecycleClient;
  DatasetUpload() = default;
  absl::Status Write(const v1::UploadEpisodesRequest& request);
  absl::Status FinishStream();

  std::unique_ptr<grpc::ClientContext> context_;
  v1::DatasetSummary response_;
  std::unique_ptr<grpc::ClientWriter<v1::UploadEpisodesRequest>> writer_;
  bool finished_ = false;
};

class LifecycleClient {
 public:
  static std::unique_ptr<LifecycleClient> Create(std::shared_ptr<grpc::Channel> channel,
                                                 ClientOptions options = {});

  // Datasets.
  absl::StatusOr<std::unique_ptr<DatasetUpload>> BeginUpload(const std::string& dataset);
  absl::StatusOr<v1::ListDatasetsResponse> ListDatasets();
  absl::StatusOr<v1::DatasetSummary> GetDataset(const std::string& name);
  absl::Status DeleteDataset(const std::string& name);

  // Jobs.
  absl::StatusOr<v1::Job> Train(const v1::TrainRequest& request);
  absl::StatusOr<v1::Job> Relabel(const v1::RelabelRequest& request);
  absl::StatusOr<v1::Job> GetJob(const std::string& id);
  absl::StatusOr<v1::ListJobsResponse> ListJobs();
  absl::StatusOr<v1::Job> CancelJob(const std::string& id);
  // Calls `on_update` with every message of WatchJob until the job ends;
  // returns the last message (its final state). The stream has no deadline
  // but options.stream_deadline. Follows the job across a restart of the
  // server: when the stream of a watch under way (at least one message
  // came) breaks (UNAVAILABLE, CANCELLED) or the job ends
  // FAILED interrupted (the server stopped it to resume it after its
  // restart), waits up to options.job_reconnect for the server and watches
  // again; returns the break, or the interrupted job, when it does not come
  // back in time.
  absl::StatusOr<v1::Job> WatchJob(const std::string& id,
                                   const std::function<void(const v1::Job&)>& on_update = nullptr);

  // Labels.
  absl::StatusOr<v1::ModelStatus> SetLabel(const std::string& model, const std::string& label,
                                           int64_t version);
  absl::StatusOr<v1::ModelStatus> DeleteLabel(const std::string& model, const std::string& label);
  // Rollouts: a canary split, then promote or roll back.
  absl::StatusOr<v1::ModelStatus> StartCanary(const std::string& model, int64_t version,
                                              double share);
  absl::StatusOr<v1::ModelStatus> Promote(const std::string& model);
  absl::StatusOr<v1::ModelStatus> Rollback(const std::string& model, const std::string& label = "");

 private:
  LifecycleClient(std::shared_ptr<grpc::Channel> channel, ClientOptions options);
  void SetDeadline(grpc::ClientContext* context, absl::Duration deadline) const;
  // One WatchJob stream: its messages to `on_update`, the last in `last`
  // (untouched when none came).
  absl::Status WatchOnce(const std::string& id, const std::function<void(const v1::Job&)>& on_update,
                         v1::Job* last, bool* any);

  const ClientOptions options_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::DatasetService::Stub> datasets_;
  std::unique_ptr<v1::JobService::Stub> jobs_;
  std::unique_ptr<v1::ModelAdminService::Stub> admin_;
};

}  // namespace reds

#endif  // REDS_CLIENT_LIFECYCLE_CLIENT_H_
