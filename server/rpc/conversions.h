// The conversions between the API's messages and the core's types for the
// model, dataset and job services: what a client sees of a model, a
// dataset and a job (never a server path: ServerPaths, status_util.h), and
// Train / Relabel requests as the lifecycle takes them (lifecycle.h).
// Thread-safe (pure functions).
#ifndef REDS_SERVER_RPC_CONVERSIONS_H_
#define REDS_SERVER_RPC_CONVERSIONS_H_

#include "absl/status/statusor.h"
#include "reds/v1/reward.pb.h"
#include "server/dataset_store.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/status_util.h"
#include "server/version_registry.h"

namespace reds {

// `info` as a client sees it: load errors and manifests without the
// server's paths.
void FillModelStatus(const ModelInfo& info, const ServerPaths& paths, v1::ModelStatus* out);

// `record` as a client sees it: its error, request and result without the
// server's paths; a relabelling's episodes only `with_episodes`.
void FillJob(const JobRecord& record, bool with_episodes, const ServerPaths& paths, v1::Job* out);

void FillSummary(const DatasetSummaryInfo& summary, v1::DatasetSummary* out);

// The fields of TrainingOptions that are parts of the request rather than
// training options: the preset and the encoder files.
inline constexpr const char* kTrainRequestFields[] = {"preset", "encoder_file", "text_encoder_file",
                                                      "tokenizer_file"};

// The request's preset and encoder files, and every other TrainingOptions
// field it sets as the training option of the same name (model/options.h
// TrainOptionList; a repeated field's values joined with commas). Unset
// fields stay unset; the values are checked when the job is submitted.
TrainJobRequest TrainRequestFromProto(const v1::TrainRequest& request);

// INVALID_ARGUMENT for a version <= 0 or an empty label. The inline
// episodes are not converted (episode_upload.h SubmitRelabel writes them).
absl::StatusOr<RelabelJobRequest> RelabelRequestFromProto(const v1::RelabelRequest& request);

}  // namespace reds

#endif  // REDS_SERVER_RPC_CONVERSIONS_H_
