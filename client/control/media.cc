// Reward plots and annotated videos of agents' episodes.
#include "client/control/media.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "model/file_util.h"
#include "model/plot.h"
#include "opencv2/videoio.hpp"

namespace reds::control {

absl::Status WriteEpisodeMedia(const EpisodeResult& episode, const SimTaskInfo& task,
                               const std::string& title, const std::string& stem) {
  const std::vector<std::string>& instructions = task.instructions;
  {
    std::string csv = absl::StrCat(
        "step,reward,inferred_subtask,true_subtask,completed,dense_reward,success,failed_flag,"
        "action_x,action_y,action_z,action_grip,", absl::StrJoin(task.state_names, ","), "\n");
    for (size_t t = 0; t < episode.steps.size(); ++t) {
      const PlannedStep& s = episode.steps[t];
      absl::StrAppend(&csv, absl::StrFormat("%d,%.6g,%d,%d,%d,%.6g,%d,%d,%.4f,%.4f,%.4f,%.4f", t,
                                            s.reward, s.inferred_subtask, s.true_subtask,
                                            s.completed, s.dense_reward, s.success ? 1 : 0,
                                            s.flagged_failed ? 1 : 0, s.action[0], s.action[1],
                                            s.action[2], s.action[3]));
      for (double v : s.state) absl::StrAppend(&csv, absl::StrFormat(",%.6g", v));
      absl::StrAppend(&csv, "\n");
    }
    if (absl::Status s = WriteFileAtomic(stem + ".csv", csv); !s.ok()) return s;
  }
  RewardPlotData plot;
  plot.title = title;
  plot.subtask_names = instructions;
  plot.curve_name = episode.source;
  bool inferred = false;
  for (const PlannedStep& s : episode.steps) {
    plot.reward.push_back(s.reward);
    plot.true_subtask.push_back(s.true_subtask);
    plot.inferred_subtask.push_back(s.inferred_subtask);
    inferred = inferred || s.inferred_subtask >= 0;
  }
  if (!inferred) plot.inferred_subtask.clear();
  if (episode.source != "dense") {
    RewardPlotData::Curve dense{"dense (suite)", {}};
    for (const PlannedStep& s : episode.steps) dense.values.push_back(s.dense_reward);
    plot.more_curves.push_back(std::move(dense));
  }
  if (absl::Status s = WriteRewardPlot(plot, stem + ".png"); !s.ok()) return s;
  if (episode.frames.empty() || episode.frames[0].empty()) return absl::OkStatus();

  const auto name = [&](int k) {
    return k >= 0 && k < static_cast<int>(instructions.size()) ? instructions[k] : std::string("-");
  };
  double top = 0;
  for (const PlannedStep& s : episode.steps) top = std::max(top, s.reward);
  cv::VideoWriter video;
  for (size_t t = 0; t < episode.frames[0].size() && t < episode.steps.size(); ++t) {
    const PlannedStep& s = episode.steps[t];
    std::vector<CaptionLine> lines;
    lines.push_back({absl::StrFormat("step %d  reward %.3f  dense %.2f%s", t, s.reward,
                                     s.dense_reward, s.success ? "  SOLVED" : "")});
    lines.push_back({absl::StrCat("inferred ", s.inferred_subtask, ": ", name(s.inferred_subtask))
                         .substr(0, 60),
                     s.inferred_subtask > s.true_subtask ? cv::Scalar(0, 0, 200)
                                                         : SubtaskBandColor(std::max(0, s.inferred_subtask)) * 0.6});
    lines.push_back({absl::StrCat("true     ", s.true_subtask, ": ", name(s.true_subtask)).substr(0, 60)});
    const cv::Mat frame =
        CaptionedFrame(episode.frames[0][t], lines, top > 0 ? s.reward / top : std::nan(""));
    if (!video.isOpened()) {
      video.open(stem + ".mp4", cv::VideoWriter::fourcc('m', 'p', '4', 'v'), 15, frame.size());
      if (!video.isOpened()) return absl::InternalError(absl::StrCat("OpenCV cannot open ", stem, ".mp4"));
    }
    video.write(frame);
  }
  return absl::OkStatus();
}

}  // namespace reds::control
