// The model lifecycle behind the Train and Relabel RPCs, without gRPC:
// requests become jobs (job_manager.h) that read uploaded datasets
// (dataset_store.h, pinned while the job is queued or running), train with
// the model library and publish the next version of a model into the
// repository atomically (the registry then loads it), or relabel a dataset
// with a served version's stored thresholds, optionally into a new dataset.
//
// Thread safety: thread-safe (the state is in the registry, store and job
// manager, and in the version reservations guarded here).
#ifndef REDS_SERVER_LIFECYCLE_H_
#define REDS_SERVER_LIFECYCLE_H_

#include <cstdint>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "model/options.h"
#include "server/dataset_store.h"
#include "server/job_manager.h"
#include "server/version_registry.h"

namespace reds {

// A Train request: a preset and the options that override it.
struct TrainJobRequest {
  std::string model;
  std::vector<std::string> datasets;
  std::string preset = "quick";
  // The training options given (model/options.h TrainOptionList, by name;
  // none that names a local path). Cameras not given: the data's.
  TrainOverrides overrides;
  // Frozen encoders: file names inside LifecycleOptions::encoder_dir.
  std::optional<std::string> encoder_file, text_encoder_file, tokenizer_file;
  int64_t base_version = 0;          // fine-tune from this version; 0 = from scratch
};

struct RelabelJobRequest {
  std::string model;
  int64_t version = 0;               // or a label; neither = the default version
  std::string label;
  std::string dataset;
  // Instead of `dataset`: a scratch dataset folder (DatasetStore::
  // MakeScratchDir) the job takes over and removes when it ends.
  std::string inline_dir;
  std::string output_dataset;        // empty: labels only (in the job's result)
  std::string keep = "all";          // RelabelOptions::keep
  std::string failure_rule = "cursor";  // RelabelOptions::failure_rule
};

struct LifecycleOptions {
  std::string repository;            // the registry's root
  int train_threads = 1;             // LibTorch threads of a training job
  // Encoder files (TorchScript towers, tokenizer vocabularies) a Train
  // request may name; empty: requests cannot name any.
  std::string encoder_dir;
  // Frozen encoders' frame features on disk, shared by jobs (TrainOptions::
  // frozen_feature_cache_dir); empty: in memory only.
  std::string feature_cache_dir;
  // Training jobs' checkpoints: one folder per job in checkpoint_dir,
  // written every checkpoint_every steps (either empty / 0: none), so that a
  // job stopped by a shutdown or a crash continues after the restart.
  std::string checkpoint_dir;
  int checkpoint_every = 0;
};

// How many times ResumeInterruptedJobs runs one job again.
inline constexpr int kMaxJobRestarts = 3;

class Lifecycle {
 public:
  Lifecycle(LifecycleOptions options, VersionRegistry* registry, DatasetStore* datasets,
            JobManager* jobs);

  // Removes leftover staging folders of versions that a killed server was
  // writing (<repository>/<model>/<N>.staging-*): never visible, never loaded.
  void CleanUpStaging() const;

  // Runs the training jobs that the last shutdown or crash interrupted again
  // (JobManager::ResumeInterrupted), each from its checkpoint if it has one:
  // the version it publishes has the weights the uninterrupted job would
  // have had. Other interrupted jobs (relabelling) stay FAILED, as do jobs
  // whose datasets are gone or that ran kMaxJobRestarts times already.
  // Removes the checkpoints of jobs that do not go on. Call once at start,
  // before requests are accepted.
  void ResumeInterruptedJobs();

  // Checks the request (names, datasets exist, options valid, steps >= 1,
  // base version exists), pins the datasets and queues the job.
  // INVALID_ARGUMENT, NOT_FOUND, RESOURCE_EXHAUSTED (queue full) or
  // UNAVAILABLE (stopping); a refused request takes no job id. The version
  // it publishes names its base by model and version (training.parent),
  // never by folder.
  absl::StatusOr<JobRecord> SubmitTrain(const TrainJobRequest& request);
  // Resolves the version now (so the job labels with the version the caller
  // saw; errors as VersionRegistry::Resolve), pins the dataset, reserves the
  // output name (ALREADY_EXISTS) and queues the job.
  absl::StatusOr<JobRecord> SubmitRelabel(const RelabelJobRequest& request);

  // The options a Train request resolves to (for checks and tests): the
  // preset and the options given (ApplyTrainOverrides), the data's frame
  // size and cameras, the encoder files and what the server decides
  // (threads, feature cache, logging, the base version). INVALID_ARGUMENT
  // for invalid options, an option naming a local path, or fewer than one
  // step; as EncoderFile for the encoder files.
  absl::StatusOr<TrainSetup> ResolveTrainOptions(const TrainJobRequest& request,
                                                 const Dataset& data) const;

 private:
  // A file of the encoder folder named by request field `field`: its path;
  // FAILED_PRECONDITION without a folder, INVALID_ARGUMENT for an unsafe
  // name, NOT_FOUND for a file not there.
  absl::StatusOr<std::string> EncoderFile(absl::string_view field, const std::string& name) const;
  // The request's encoder fields into `arch`.
  absl::Status ResolveEncoders(const TrainJobRequest& r, ArchitectureOptions* arch) const;
  // Checks `request`, pins its datasets for job `id` and returns the job's
  // work (SubmitTrain; ResumeInterruptedJobs with the recorded request).
  absl::StatusOr<JobWork> TrainWork(const TrainJobRequest& request, const std::string& id);
  // Job `id`'s checkpoint folder; empty when checkpoints are off.
  std::string CheckpointDirOf(const std::string& job_id) const;
  // The next free version number of `model`, reserved on disk so that
  // every server on the repository agrees: a marker folder
  // <repository>/<model>/.reserved-<N>, made with mkdir (which one process
  // wins), is taken only when no version folder or marker at or above N
  // exists. The job trains into the marker (ReservedDirOf) and publishes by
  // a rename that never replaces a version (PublishReserved); ReleaseVersion
  // removes the marker and what is left in it. The marker names its
  // `owner` (JobOwnerOf the job): a server killed meanwhile leaves it, and
  // the job, queued again after the restart, takes the same number again;
  // for every other job that number is skipped (docs/DEPLOY.md).
  absl::StatusOr<int64_t> ReserveVersion(const std::string& model, const std::string& owner);
  // Who holds a reservation for job `id`: unique to this server's data root
  // (its checkpoint folder of the job, whether checkpoints are on or not);
  // empty without a data root.
  std::string JobOwnerOf(const std::string& job_id) const;
  std::string ReservedDirOf(const std::string& model, int64_t version) const;
  // Moves the trained version out of its marker to <model>/<N>, whole.
  // ALREADY_EXISTS (nothing replaced) if a version N appeared meanwhile.
  absl::Status PublishReserved(const std::string& model, int64_t version);
  void ReleaseVersion(const std::string& model, int64_t version);

  const LifecycleOptions options_;
  VersionRegistry* const registry_;
  DatasetStore* const datasets_;
  JobManager* const jobs_;
  absl::Mutex mu_;
  std::map<std::string, std::set<int64_t>> reserved_ ABSL_GUARDED_BY(mu_);
};

}  // namespace reds

#endif  // REDS_SERVER_LIFECYCLE_H_
