// The model lifecycle over gRPC: reds.v1.DatasetService (the UploadEpisodes
// client stream, list, get, delete) and reds.v1.JobService (Train, Relabel,
// jobs and the WatchJob server stream). Each handler checks the request's
// shape, makes one call into the gRPC-free core (episode_upload.h,
// dataset_store.h, lifecycle.h, job_manager.h) on the worker pool and
// converts the status once; upload messages are handled on the pool one at
// a time.
//
// Thread safety: thread-safe.
#ifndef REDS_SERVER_RPC_LIFECYCLE_SERVICES_H_
#define REDS_SERVER_RPC_LIFECYCLE_SERVICES_H_

#include "reds/v1/reward.grpc.pb.h"
#include "server/rpc/call.h"

namespace reds {

class DatasetServiceImpl final : public v1::DatasetService::CallbackService {
 public:
  explicit DatasetServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerReadReactor<v1::UploadEpisodesRequest>* UploadEpisodes(
      grpc::CallbackServerContext* context, v1::DatasetSummary* response) override;
  grpc::ServerUnaryReactor* ListDatasets(grpc::CallbackServerContext* context,
                                         const v1::ListDatasetsRequest* request,
                                         v1::ListDatasetsResponse* response) override;
  grpc::ServerUnaryReactor* GetDataset(grpc::CallbackServerContext* context,
                                       const v1::GetDatasetRequest* request,
                                       v1::DatasetSummary* response) override;
  grpc::ServerUnaryReactor* DeleteDataset(grpc::CallbackServerContext* context,
                                          const v1::DeleteDatasetRequest* request,
                                          v1::DeleteDatasetResponse* response) override;

 private:
  ServiceCore* const core_;
};

class JobServiceImpl final : public v1::JobService::CallbackService {
 public:
  explicit JobServiceImpl(ServiceCore* core) : core_(core) {}
  grpc::ServerUnaryReactor* Train(grpc::CallbackServerContext* context,
                                  const v1::TrainRequest* request, v1::Job* response) override;
  grpc::ServerUnaryReactor* Relabel(grpc::CallbackServerContext* context,
                                    const v1::RelabelRequest* request,
                                    v1::Job* response) override;
  grpc::ServerUnaryReactor* GetJob(grpc::CallbackServerContext* context,
                                   const v1::GetJobRequest* request, v1::Job* response) override;
  grpc::ServerUnaryReactor* ListJobs(grpc::CallbackServerContext* context,
                                     const v1::ListJobsRequest* request,
                                     v1::ListJobsResponse* response) override;
  grpc::ServerWriteReactor<v1::Job>* WatchJob(grpc::CallbackServerContext* context,
                                              const v1::WatchJobRequest* request) override;
  grpc::ServerUnaryReactor* CancelJob(grpc::CallbackServerContext* context,
                                      const v1::CancelJobRequest* request,
                                      v1::Job* response) override;

 private:
  ServiceCore* const core_;
};

}  // namespace reds

#endif  // REDS_SERVER_RPC_LIFECYCLE_SERVICES_H_
