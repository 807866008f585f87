// A procedurally drawn two-dimensional task ("synthetic_push") for tests and
// for running the whole pipeline without the simulator: a gripper dot reaches
// a red block, pushes it onto a green target and holds it there. Expert
// episodes are scripted; suboptimal ones stop early, wander, go back or push
// to the wrong place. Labels come from geometric predicates, like the
// simulator's. Thread-safe (no shared state).
#ifndef REDS_MODEL_SYNTHETIC_H_
#define REDS_MODEL_SYNTHETIC_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "model/dataset.h"

namespace reds {

struct SyntheticOptions {
  int episodes = 8;
  int frame_size = 64;             // square frames
  bool two_cameras = false;        // adds a "wrist" view centred on the dot
  bool suboptimal = false;         // perturbed experts instead of experts
  uint64_t seed = 0;
  int max_steps = 60;              // episode length upper bound
};

// Subtask instructions of synthetic_push (m = 3).
std::vector<std::string> SyntheticInstructions();

// One episode (info + frames[camera][step]) for `seed`; deterministic.
struct SyntheticEpisode {
  EpisodeInfo info;
  std::vector<std::vector<cv::Mat>> frames;
};
SyntheticEpisode MakeSyntheticEpisode(const SyntheticOptions& options, uint64_t seed);

// Writes options.episodes episodes (seeds seed, seed+1, ...) to `dir` through
// DatasetWriter (appending if it exists).
absl::Status WriteSyntheticDataset(const std::string& dir, const SyntheticOptions& options);

}  // namespace reds

#endif  // REDS_MODEL_SYNTHETIC_H_
