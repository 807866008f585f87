// Pictures for people: the reward of an episode over time with the subtasks
// shaded, drawn with OpenCV and written as PNG. Thread-safe (no shared state).
#ifndef REDS_MODEL_PLOT_H_
#define REDS_MODEL_PLOT_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "opencv2/core.hpp"

namespace reds {

struct RewardPlotData {
  std::string title;
  std::vector<std::string> subtask_names;  // legend, one per subtask (m)
  std::vector<double> reward;              // (T) the curve
  // (T) ground-truth subtask per step (shaded bands), or empty / -1 = none.
  std::vector<int> true_subtask;
  // (T) inferred subtask per step (a thin strip under the curve), or empty.
  std::vector<int> inferred_subtask;
  int failed_from = -1;  // hatched from this step on, -1 if none
  // (T) the confidence signal in [0, 1] per step (a strip under the inferred
  // one, white when confident, red when not; NaN steps blank), or empty.
  std::vector<double> confidence;
  // Further curves over the same steps (e.g. other models' rewards on this
  // episode), each in its own colour. With any, the legend gets a line per
  // curve, `reward` first under `curve_name`.
  struct Curve {
    std::string name;
    std::vector<double> values;  // (T), non-finite steps left out
  };
  std::vector<Curve> more_curves;
  std::string curve_name = "reward";
  std::string value_label = "reward";  // the y axis's label
};

// Draws the plot (BGR, CV_8UC3, width x height pixels).
cv::Mat DrawRewardPlot(const RewardPlotData& data, int width = 900, int height = 420);

// Draws and writes a PNG. INVALID_ARGUMENT for empty data or mismatched sizes
// (a further curve of another length included);
// INTERNAL if the file cannot be written.
absl::Status WriteRewardPlot(const RewardPlotData& data, const std::string& png_path);
// The same at a chosen size; also INVALID_ARGUMENT if width < kMinPlotWidth
// or height < kMinPlotHeight.
inline constexpr int kMinPlotWidth = 240;
inline constexpr int kMinPlotHeight = 160;
absl::Status WriteRewardPlot(const RewardPlotData& data, const std::string& png_path, int width,
                             int height);

// The light colour (BGR) of ground-truth subtask `subtask`'s band; the palette
// repeats after a handful of subtasks. The inferred strip uses a stronger
// shade of the same hue.
cv::Scalar SubtaskBandColor(int subtask);

// One video frame for people: a camera image (CV_8UC3 RGB) scaled up to
// `size` x `size` (nearest neighbour), a bar across its top filled to `bar`
// in [0, 1] (none when NaN), and text lines under it (each in its colour,
// BGR). Returns BGR, size wide and size + 20 * lines + 12 tall.
struct CaptionLine {
  std::string text;
  cv::Scalar colour = cv::Scalar(30, 30, 30);
};
cv::Mat CaptionedFrame(const cv::Mat& rgb, const std::vector<CaptionLine>& lines, double bar,
                       int size = 384);

}  // namespace reds

#endif  // REDS_MODEL_PLOT_H_
