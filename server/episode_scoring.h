// The unary scoring calls without gRPC: ScoreEpisode (every step of whole
// episodes, optionally through a monotonic cursor) and InferSubtask (the
// subtask of one window), from the API's request to its response. They run
// on a worker thread (the RPC adapter schedules them, rpc/reward_service.cc)
// and check between episodes whether the caller still waits.
//
// Thread safety: thread-safe (the options are constant; the registry is).
#ifndef REDS_SERVER_EPISODE_SCORING_H_
#define REDS_SERVER_EPISODE_SCORING_H_

#include <cstdint>
#include <functional>

#include "absl/status/status.h"
#include "reds/v1/reward.pb.h"
#include "server/frames.h"
#include "server/limits.h"
#include "server/version_registry.h"

namespace reds {

struct EpisodeScoringOptions {
  int64_t max_frame_bytes = 4 << 20;  // per frame
  RequestLimits limits;               // episodes and steps per call, instructions
  int default_episode_batch = 64;     // windows per model batch when the request says 0
  int score_threads = 0;              // LibTorch threads of the calling thread; 0 = every core
  FrameDecoder decoder;               // empty: DecodeFrame
};

// OK while the caller still waits for the answer, else CANCELLED or
// DEADLINE_EXCEEDED (checked before the work and between episodes).
using StillWanted = std::function<absl::Status()>;

// INVALID_ARGUMENT for no episodes, an episode without steps, a batch_size
// outside [0, kMaxEpisodeBatch], bad frames (naming episode and step);
// RESOURCE_EXHAUSTED for more episodes or steps than `options.limits`;
// ResolveRequest's errors (scoring.h); the model's.
absl::Status ScoreEpisodes(const VersionRegistry& registry, const EpisodeScoringOptions& options,
                           const v1::ScoreEpisodeRequest& request, const StillWanted& still_wanted,
                           v1::ScoreEpisodeResponse* response);

// INVALID_ARGUMENT for no frames or more steps than the model's window, bad
// frames; ResolveRequest's errors; the model's.
absl::Status InferSubtask(const VersionRegistry& registry, const EpisodeScoringOptions& options,
                          const v1::InferSubtaskRequest& request, const StillWanted& still_wanted,
                          v1::InferSubtaskResponse* response);

}  // namespace reds

#endif  // REDS_SERVER_EPISODE_SCORING_H_
