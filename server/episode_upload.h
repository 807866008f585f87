// Episodes that arrive through the API, without gRPC: the UploadEpisodes
// stream's protocol (UploadSession: a start, then headers and steps, then a
// commit) and the inline episodes of a Relabel request, both assembled by
// EpisodeAssembler with the model library's checks into a dataset: a
// header is validated before any frame arrives, the first frame fixes the
// (square) frame size, and an episode is written when its last step
// arrived.
//
// Thread safety: an UploadSession or EpisodeAssembler is used by one thread
// at a time; SubmitRelabel is thread-safe.
#ifndef REDS_SERVER_EPISODE_UPLOAD_H_
#define REDS_SERVER_EPISODE_UPLOAD_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "reds/v1/reward.pb.h"
#include "server/dataset_store.h"
#include "server/frames.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/limits.h"

namespace reds {

inline constexpr int kMaxUploadSteps = 100000;                    // steps of one uploaded episode
inline constexpr int64_t kMaxUploadEpisodeBytes = int64_t{1} << 30;  // decoded pixels held per episode

// What an uploaded episode may hold and how its frames are decoded.
struct EpisodeRules {
  int64_t max_frame_bytes = 4 << 20;  // per frame
  RequestLimits limits;               // task name and instructions of a header
  FrameDecoder decoder;               // empty: DecodeFrame
};

// Builds episodes from headers and steps into `writer`.
class EpisodeAssembler {
 public:
  EpisodeAssembler(DatasetWriter* writer, EpisodeRules rules)
      : writer_(writer), rules_(std::move(rules)) {}
  int episodes_done() const { return episodes_done_; }

  // INVALID_ARGUMENT (naming the episode) when an episode is open: `what`
  // came before its last step.
  absl::Status NoOpenEpisode(const char* what) const;
  // Opens an episode: INVALID_ARGUMENT for a header that breaks the request
  // limits or the dataset rules (ValidateEpisodeInfo), or num_steps outside
  // [1, kMaxUploadSteps].
  absl::Status Begin(const v1::EpisodeHeader& header);
  // Adds a step; the episode's last step writes it. INVALID_ARGUMENT for a
  // step without an open episode, non-square or bad frames;
  // RESOURCE_EXHAUSTED for an episode over kMaxUploadEpisodeBytes of pixels;
  // the writer's errors.
  absl::Status AddStep(const v1::StepFrames& step);

 private:
  DatasetWriter* const writer_;
  const EpisodeRules rules_;
  std::optional<EpisodeInfo> episode_;
  std::vector<std::vector<cv::Mat>> frames_;  // [camera][step] of the open episode
  CameraLayout layout_;
  int episodes_done_ = 0;
};

// One UploadEpisodes stream: UploadStart, then EpisodeHeader / StepFrames
// messages, then UploadCommit. An upload that ends uncommitted (this object
// destroyed before) leaves nothing behind.
class UploadSession {
 public:
  UploadSession(DatasetStore* datasets, EpisodeRules rules)
      : datasets_(datasets), rules_(std::move(rules)) {}

  // One message; an error ends the stream. INVALID_ARGUMENT for a message
  // out of order (a second start, anything before it, a header or the
  // commit while an episode is open, an empty message) and the assembler's
  // and the store's errors.
  absl::Status Handle(const v1::UploadEpisodesRequest& message);
  // After a successful commit: the dataset as stored.
  bool committed() const { return summary_.has_value(); }
  const DatasetSummaryInfo& summary() const { return *summary_; }

 private:
  absl::Status NeedStart() const;

  DatasetStore* const datasets_;
  const EpisodeRules rules_;
  std::unique_ptr<DatasetStore::Upload> upload_;
  std::optional<EpisodeAssembler> assembler_;  // writes into upload_
  std::optional<DatasetSummaryInfo> summary_;
  static constexpr int64_t kQuotaCheckSteps = 32;
  int64_t steps_ = 0;
};

// Lifecycle::SubmitRelabel, with `episodes` (a Relabel request's inline
// episodes, when there are any) written into a scratch dataset the job
// takes over. INVALID_ARGUMENT for inline episodes beside a dataset, an
// episode whose step count differs from its header, and the assembler's
// errors; then SubmitRelabel's.
absl::StatusOr<JobRecord> SubmitRelabel(
    Lifecycle& lifecycle, DatasetStore& datasets, RelabelJobRequest request,
    const google::protobuf::RepeatedPtrField<v1::InlineEpisode>& episodes,
    const EpisodeRules& rules);

}  // namespace reds

#endif  // REDS_SERVER_EPISODE_UPLOAD_H_
