// Synthetic episodes as the lifecycle's RPCs take them (16 x 16 frames, 36
// steps): the EpisodeHeader of an episode, its steps as raw frames, and an
// expert or suboptimal episode from a seed. For the tests that upload and
// train over RPC.
#ifndef REDS_TESTS_SERVER_SYNTHETIC_UPLOAD_H_
#define REDS_TESTS_SERVER_SYNTHETIC_UPLOAD_H_

#include <cstdint>
#include <vector>

#include "client/frames_opencv.h"
#include "model/dataset.h"
#include "model/synthetic.h"
#include "reds/v1/reward.pb.h"

namespace reds {
namespace testing_util {

inline constexpr int kUploadFrameSize = 16;

inline v1::EpisodeHeader Header(const EpisodeInfo& info) {
  v1::EpisodeHeader h;
  h.set_task(info.task);
  for (const auto& x : info.instructions) h.add_instructions(x);
  for (const auto& c : info.cameras) h.add_cameras(c);
  h.set_num_steps(info.num_steps);
  for (int l : info.labels) h.add_labels(l);
  if (info.failed_from >= 0) h.set_failed_from(info.failed_from);
  h.set_success(info.success);
  h.set_source(EpisodeSourceName(info.source));
  for (float d : info.dense_reward) h.add_dense_reward(d);
  return h;
}

inline std::vector<v1::StepFrames> Steps(const SyntheticEpisode& episode) {
  std::vector<v1::StepFrames> steps(static_cast<size_t>(episode.info.num_steps));
  for (int t = 0; t < episode.info.num_steps; ++t) {
    for (size_t c = 0; c < episode.frames.size(); ++c) {
      *steps[t].add_frames() = RawFrame(episode.frames[c][t], episode.info.cameras[c]);
    }
  }
  return steps;
}

inline SyntheticEpisode Episode(bool suboptimal, uint64_t seed) {
  SyntheticOptions options;
  options.frame_size = kUploadFrameSize;
  options.max_steps = 36;
  options.suboptimal = suboptimal;
  return MakeSyntheticEpisode(options, seed);
}

}  // namespace testing_util
}  // namespace reds

#endif  // REDS_TESTS_SERVER_SYNTHETIC_UPLOAD_H_
