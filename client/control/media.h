// Pictures of an agent's episode: the reward over time with the true and
// inferred subtasks shaded (PNG) and a video with the reward and both
// subtasks drawn on the frames (MP4).
#ifndef REDS_CLIENT_CONTROL_MEDIA_H_
#define REDS_CLIENT_CONTROL_MEDIA_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "client/control/planner.h"

namespace reds::control {

// Writes `stem`.png and `stem`.csv (one row per step: reward, subtasks,
// dense reward, action, state named by `task`), and `stem`.mp4 when the
// episode kept its frames. INTERNAL when a file cannot be written.
absl::Status WriteEpisodeMedia(const EpisodeResult& episode, const SimTaskInfo& task,
                               const std::string& title, const std::string& stem);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_MEDIA_H_
