// Reward plots drawn with OpenCV (see plot.h).
//
// Layout, top to bottom: title, legend (one swatch per subtask, wrapping to
// more rows when needed), the plot area (ground-truth bands, failure hatching,
// grid, curves), the inferred-subtask strip, the confidence strip, x tick
// labels and the "step" label. The y tick labels and the rotated value label
// ("reward") sit left of the plot.
#include "model/plot.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <string>
#include <vector>

#include <glog/logging.h>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
constexpr double kTitleScale = 0.6;
constexpr double kLabelScale = 0.42;
constexpr double kTickScale = 0.38;
constexpr int kMaxLegendChars = 22;

const cv::Scalar kWhite(255, 255, 255);
const cv::Scalar kText(40, 40, 40);
const cv::Scalar kAxis(90, 90, 90);
const cv::Scalar kCurve(120, 40, 10);        // dark blue (BGR)
const cv::Scalar kFailGrey(185, 185, 185);   // blended over the failure region
const cv::Scalar kHatch(110, 110, 110);
const cv::Scalar kNoLabel(228, 228, 228);    // inferred strip where label < 0
const cv::Scalar kUnsure(40, 40, 200);       // confidence strip at confidence 0 (red)
// Curves after the first (RewardPlotData::more_curves): dark, distinct from
// each other and from the light subtask bands (BGR).
const cv::Scalar kMoreCurves[] = {
    {20, 20, 20}, {30, 30, 190}, {30, 130, 30}, {150, 40, 140}, {20, 110, 190}, {130, 130, 20},
    {80, 60, 140},
};
constexpr int kNumMoreCurves = sizeof(kMoreCurves) / sizeof(kMoreCurves[0]);
cv::Scalar CurveColor(int curve) {  // 0 = `reward`
  return curve == 0 ? kCurve : kMoreCurves[(curve - 1) % kNumMoreCurves];
}

// Strong hues, RGB; bands use a light tint of each, the strip the hue itself.
struct Rgb {
  int r, g, b;
};
constexpr Rgb kHues[] = {
    {31, 119, 180},  {255, 127, 14}, {44, 160, 44},  {214, 39, 40},  {148, 103, 189},
    {23, 190, 207},  {227, 119, 194}, {188, 189, 34}, {140, 86, 75},
};
constexpr int kNumHues = sizeof(kHues) / sizeof(kHues[0]);
constexpr double kBandTint = 0.33;  // share of the hue in a band colour

Rgb Hue(int subtask) {
  const int i = ((subtask % kNumHues) + kNumHues) % kNumHues;
  return kHues[i];
}

cv::Scalar StrongColor(int subtask) {
  const Rgb c = Hue(subtask);
  return cv::Scalar(c.b, c.g, c.r);
}

std::string Truncate(const std::string& s, size_t max_chars) {
  if (s.size() <= max_chars) return s;
  if (max_chars <= 2) return s.substr(0, max_chars);
  return s.substr(0, max_chars - 2) + "..";
}

cv::Size TextSize(const std::string& s, double scale, int* baseline = nullptr) {
  int b = 0;
  cv::Size size = cv::getTextSize(s, kFont, scale, 1, &b);
  if (baseline != nullptr) *baseline = b;
  return size;
}

void PutText(cv::Mat& img, const std::string& s, cv::Point origin, double scale,
             const cv::Scalar& color = kText) {
  cv::putText(img, s, origin, kFont, scale, color, 1, cv::LINE_AA);
}

// Shortens `s` with ".." until it fits in `max_width` pixels.
std::string FitText(const std::string& s, double scale, int max_width) {
  std::string out = s;
  size_t n = s.size();
  while (n > 3 && TextSize(out, scale).width > max_width) {
    --n;
    out = Truncate(s, n);
  }
  return out;
}

// A "nice" step (1, 2, 2.5 or 5 times a power of ten) of about `raw`.
double NiceStep(double raw) {
  if (!(raw > 0.0) || !std::isfinite(raw)) return 1.0;
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / p;
  double nice = 10.0;
  if (f <= 1.0) {
    nice = 1.0;
  } else if (f <= 2.0) {
    nice = 2.0;
  } else if (f <= 2.5) {
    nice = 2.5;
  } else if (f <= 5.0) {
    nice = 5.0;
  }
  return nice * p;
}

std::string FormatTick(double v, double step) {
  int decimals = 0;
  if (step < 1.0) decimals = static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  if (std::fabs(step * std::pow(10.0, decimals) - std::round(step * std::pow(10.0, decimals))) >
      1e-6) {
    ++decimals;  // e.g. 0.25
  }
  decimals = std::min(decimals, 6);
  if (std::fabs(v) < step * 1e-6) v = 0.0;  // no "-0.0"
  return absl::StrFormat("%.*f", decimals, v);
}

// Runs of equal labels: [begin, end) with label.
struct Run {
  int begin, end, label;
};
std::vector<Run> Runs(const std::vector<int>& labels, int n) {
  std::vector<Run> runs;
  for (int t = 0; t < n; ++t) {
    if (!runs.empty() && runs.back().label == labels[t]) {
      runs.back().end = t + 1;
    } else {
      runs.push_back({t, t + 1, labels[t]});
    }
  }
  return runs;
}

// Blends `color` over the pixels of `rect` with weight `alpha`.
void BlendRect(cv::Mat& img, cv::Rect rect, const cv::Scalar& color, double alpha) {
  rect &= cv::Rect(0, 0, img.cols, img.rows);
  if (rect.area() <= 0) return;
  cv::Mat roi = img(rect);
  cv::Mat overlay(roi.size(), roi.type(), color);
  cv::addWeighted(overlay, alpha, roi, 1.0 - alpha, 0.0, roi);
}

// Diagonal hatching clipped to `rect` (drawing on a ROI clips for us).
void Hatch(cv::Mat& img, cv::Rect rect, int spacing) {
  rect &= cv::Rect(0, 0, img.cols, img.rows);
  if (rect.area() <= 0) return;
  cv::Mat roi = img(rect);
  for (int x = -rect.height; x < rect.width; x += spacing) {
    cv::line(roi, cv::Point(x, rect.height), cv::Point(x + rect.height, 0), kHatch, 1,
             cv::LINE_AA);
  }
}

// Number of legend entries: the named subtasks, or more if labels go beyond.
int NumLegendSubtasks(const RewardPlotData& data) {
  int m = static_cast<int>(data.subtask_names.size());
  for (int l : data.true_subtask) m = std::max(m, l + 1);
  for (int l : data.inferred_subtask) m = std::max(m, l + 1);
  return m;
}

std::string LegendName(const RewardPlotData& data, int k) {
  if (k < static_cast<int>(data.subtask_names.size()) && !data.subtask_names[k].empty()) {
    return Truncate(data.subtask_names[k], kMaxLegendChars);
  }
  return absl::StrCat("subtask ", k);
}

cv::Mat Draw(const RewardPlotData& data, int width, int height) {
  cv::Mat img(height, width, CV_8UC3, kWhite);
  const int n = static_cast<int>(data.reward.size());
  const bool has_true = n > 0 && static_cast<int>(data.true_subtask.size()) >= n;
  const bool has_inferred = n > 0 && static_cast<int>(data.inferred_subtask.size()) >= n;
  const bool has_failure = n > 0 && data.failed_from >= 0 && data.failed_from < n;
  const bool has_confidence =
      n > 0 && static_cast<int>(data.confidence.size()) >= n &&
      std::any_of(data.confidence.begin(), data.confidence.end(), [](double c) { return std::isfinite(c); });

  // --- Y range and ticks (needed first: the tick labels set the left margin).
  std::vector<const std::vector<double>*> curves = {&data.reward};
  std::vector<std::string> curve_names = {data.curve_name};
  for (const RewardPlotData::Curve& c : data.more_curves) {
    if (static_cast<int>(c.values.size()) < n) continue;  // unchecked data: left out
    curves.push_back(&c.values);
    curve_names.push_back(c.name);
  }
  double lo = INFINITY, hi = -INFINITY;
  for (const std::vector<double>* curve : curves) {
    for (double r : *curve) {
      if (!std::isfinite(r)) continue;
      lo = std::min(lo, r);
      hi = std::max(hi, r);
    }
  }
  if (!(lo <= hi)) {
    lo = 0.0;
    hi = 1.0;
  }
  if (hi - lo < 1e-12) {
    const double pad = std::max(0.5, std::fabs(lo) * 0.1);
    lo -= pad;
    hi += pad;
  }
  const double pad = (hi - lo) * 0.04;
  const double y_step = NiceStep((hi - lo + 2 * pad) / 5.0);
  const double y_lo = std::floor((lo - pad) / y_step) * y_step;
  const double y_hi = std::ceil((hi + pad) / y_step) * y_step;
  std::vector<double> y_ticks;
  for (double v = y_lo; v <= y_hi + y_step * 1e-6; v += y_step) y_ticks.push_back(v);
  int tick_label_width = 0;
  for (double v : y_ticks) {
    tick_label_width = std::max(tick_label_width, TextSize(FormatTick(v, y_step), kTickScale).width);
  }

  // --- Title.
  int y_cursor = 10;
  if (!data.title.empty()) {
    const std::string title = FitText(data.title, kTitleScale, width - 20);
    int baseline = 0;
    const cv::Size ts = TextSize(title, kTitleScale, &baseline);
    PutText(img, title, cv::Point((width - ts.width) / 2, y_cursor + ts.height), kTitleScale);
    y_cursor += ts.height + baseline + 6;
  }

  // Left margin: rotated "reward" label, then the y tick labels (and room for
  // the strip's "inferred" label).
  int plot_left = 24 + tick_label_width + 10;
  if (has_inferred) plot_left = std::max(plot_left, TextSize("inferred", kTickScale).width + 14);
  if (has_confidence) plot_left = std::max(plot_left, TextSize("confidence", kTickScale).width + 14);
  const int plot_right = width - 16;

  // --- Legend: swatch + name per subtask, plus the failure swatch.
  const int num_legend = NumLegendSubtasks(data);
  {
    const int swatch_w = 16, swatch_h = 11, row_h = 18, gap = 16;
    int x = plot_left;
    int row_top = y_cursor;
    bool any = false;
    auto place = [&](const std::string& name, auto&& draw_swatch) {
      const int item_w = swatch_w + 5 + TextSize(name, kLabelScale).width;
      if (any && x + item_w > plot_right) {
        x = plot_left;
        row_top += row_h;
      }
      const cv::Rect swatch(x, row_top + (row_h - swatch_h) / 2, swatch_w, swatch_h);
      draw_swatch(swatch);
      cv::rectangle(img, swatch, kAxis, 1);
      const cv::Size ts = TextSize(name, kLabelScale);
      PutText(img, name, cv::Point(x + swatch_w + 5, row_top + (row_h + ts.height) / 2 - 1),
              kLabelScale);
      x += item_w + gap;
      any = true;
    };
    for (int k = 0; k < num_legend; ++k) {
      place(LegendName(data, k), [&](cv::Rect r) {
        cv::rectangle(img, r, SubtaskBandColor(k), cv::FILLED);
        if (has_inferred) {  // the strip's shade as a bar under the swatch
          cv::rectangle(img, cv::Rect(r.x, r.y + r.height - 3, r.width, 3), StrongColor(k),
                        cv::FILLED);
        }
      });
    }
    if (has_failure) {
      place("failed", [&](cv::Rect r) {
        BlendRect(img, r, kFailGrey, 1.0);
        Hatch(img, r, 5);
      });
    }
    if (curves.size() > 1) {
      for (size_t i = 0; i < curves.size(); ++i) {
        place(Truncate(curve_names[i], kMaxLegendChars), [&](cv::Rect r) {
          cv::line(img, cv::Point(r.x + 1, r.y + r.height / 2),
                   cv::Point(r.x + r.width - 2, r.y + r.height / 2), CurveColor(static_cast<int>(i)),
                   2, cv::LINE_AA);
        });
      }
    }
    if (any) y_cursor = row_top + row_h + 6;
  }

  // --- Vertical layout below the plot.
  const int strip_h = has_inferred ? 10 : 0;
  const int strip_gap = has_inferred ? 6 : 0;
  const int confidence_h = has_confidence ? 10 : 0;
  const int confidence_gap = has_confidence ? 4 : 0;
  const int x_ticks_h = 16;
  const int x_label_h = 18;
  const int plot_top = std::max(y_cursor, 8);
  const int plot_bottom =
      std::max(plot_top + 10, height - 6 - x_label_h - x_ticks_h - strip_gap - strip_h -
                                  confidence_gap - confidence_h);
  const cv::Rect plot(plot_left, plot_top, std::max(1, plot_right - plot_left),
                      std::max(1, plot_bottom - plot_top));

  // Step t's x pixel (centre); half steps give band edges.
  auto x_of = [&](double t) {
    if (n <= 1) return plot.x + plot.width / 2.0;
    return plot.x + t / (n - 1) * plot.width;
  };
  auto x_edge = [&](double t) {
    return std::clamp(static_cast<int>(std::lround(x_of(t))), plot.x, plot.x + plot.width);
  };
  auto y_of = [&](double v) { return plot.y + (y_hi - v) / (y_hi - y_lo) * plot.height; };

  // --- Ground-truth bands.
  if (has_true) {
    for (const Run& run : Runs(data.true_subtask, n)) {
      if (run.label < 0) continue;
      const int x0 = n <= 1 ? plot.x : x_edge(run.begin - 0.5);
      const int x1 = n <= 1 ? plot.x + plot.width : x_edge(run.end - 0.5);
      if (x1 <= x0) continue;
      cv::rectangle(img, cv::Rect(x0, plot.y, x1 - x0, plot.height), SubtaskBandColor(run.label),
                    cv::FILLED);
    }
  }

  // --- Failure region: greyed and hatched.
  if (has_failure) {
    const int x0 = n <= 1 ? plot.x : x_edge(data.failed_from - 0.5);
    const cv::Rect region(x0, plot.y, plot.x + plot.width - x0, plot.height);
    BlendRect(img, region, kFailGrey, 0.55);
    Hatch(img, region, 12);
  }

  // --- Horizontal grid (darkens what is under it) and y ticks.
  for (double v : y_ticks) {
    const int y = static_cast<int>(std::lround(y_of(v)));
    if (y > plot.y && y < plot.y + plot.height) {
      cv::Mat row = img(cv::Rect(plot.x, y, plot.width, 1));
      row.convertTo(row, -1, 0.86, 0.0);
    }
    cv::line(img, cv::Point(plot.x - 4, y), cv::Point(plot.x, y), kAxis, 1);
    const std::string label = FormatTick(v, y_step);
    const cv::Size ts = TextSize(label, kTickScale);
    PutText(img, label, cv::Point(plot.x - 7 - ts.width, y + ts.height / 2), kTickScale);
  }

  // --- X ticks (integer steps).
  const int tick_bottom_y =
      plot.y + plot.height + strip_gap + strip_h + confidence_gap + confidence_h;
  if (n > 0) {
    const int max_ticks = std::max(2, plot.width / 70);
    const int x_step = std::max(1, static_cast<int>(NiceStep(std::max(1.0, (n - 1.0) / max_ticks))));
    for (int t = 0; t <= std::max(0, n - 1); t += x_step) {
      const int x = static_cast<int>(std::lround(x_of(t)));
      cv::line(img, cv::Point(x, tick_bottom_y), cv::Point(x, tick_bottom_y + 4), kAxis, 1);
      const std::string label = absl::StrCat(t);
      const cv::Size ts = TextSize(label, kTickScale);
      PutText(img, label, cv::Point(x - ts.width / 2, tick_bottom_y + 6 + ts.height), kTickScale);
    }
  }

  // --- Axis labels.
  {
    const cv::Size ts = TextSize("step", kLabelScale);
    PutText(img, "step",
            cv::Point(plot.x + (plot.width - ts.width) / 2, tick_bottom_y + x_ticks_h + 4 +
                                                                ts.height),
            kLabelScale);
    // The value label, rotated: drawn on a small white canvas then turned.
    const std::string label = FitText(data.value_label, kLabelScale, std::max(40, plot.height));
    int baseline = 0;
    const cv::Size rs = TextSize(label, kLabelScale, &baseline);
    cv::Mat canvas(rs.height + baseline + 2, rs.width + 2, CV_8UC3, kWhite);
    PutText(canvas, label, cv::Point(1, rs.height + 1), kLabelScale);
    cv::Mat turned;
    cv::rotate(canvas, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int tx = 4;
    const int ty = plot.y + (plot.height - turned.rows) / 2;
    const cv::Rect target(tx, ty, turned.cols, turned.rows);
    if ((target & cv::Rect(0, 0, width, height)) == target) {
      turned.copyTo(img(target));
    }
  }

  // --- The curves, each broken at non-finite values; the first on top.
  auto draw_curve = [&](const std::vector<double>& values, const cv::Scalar& color) {
    if (n == 1 && std::isfinite(values[0])) {
      cv::circle(img, cv::Point(static_cast<int>(x_of(0)), static_cast<int>(y_of(values[0]))), 3,
                 color, cv::FILLED, cv::LINE_AA);
      return;
    }
    std::vector<cv::Point> segment;
    auto flush = [&] {
      if (segment.size() >= 2) {
        cv::polylines(img, segment, false, color, 2, cv::LINE_AA);
      } else if (segment.size() == 1) {
        cv::circle(img, segment[0], 2, color, cv::FILLED, cv::LINE_AA);
      }
      segment.clear();
    };
    for (int t = 0; t < n; ++t) {
      if (!std::isfinite(values[t])) {
        flush();
        continue;
      }
      segment.emplace_back(static_cast<int>(std::lround(x_of(t))),
                           static_cast<int>(std::lround(y_of(values[t]))));
    }
    flush();
  };
  for (size_t i = curves.size(); i-- > 0;) {
    if (n > 0) draw_curve(*curves[i], CurveColor(static_cast<int>(i)));
  }

  // --- Plot frame (on top of bands and curve ends).
  cv::rectangle(img, plot, kAxis, 1);

  // --- Inferred-subtask strip.
  if (has_inferred) {
    const int sy = plot.y + plot.height + strip_gap;
    for (const Run& run : Runs(data.inferred_subtask, n)) {
      const int x0 = n <= 1 ? plot.x : x_edge(run.begin - 0.5);
      const int x1 = n <= 1 ? plot.x + plot.width : x_edge(run.end - 0.5);
      if (x1 <= x0) continue;
      cv::rectangle(img, cv::Rect(x0, sy, x1 - x0, strip_h),
                    run.label < 0 ? kNoLabel : StrongColor(run.label), cv::FILLED);
    }
    cv::rectangle(img, cv::Rect(plot.x, sy, plot.width, strip_h), kAxis, 1);
    const cv::Size ts = TextSize("inferred", kTickScale);
    if (plot.x - 7 - ts.width >= 0) {
      PutText(img, "inferred", cv::Point(plot.x - 7 - ts.width, sy + (strip_h + ts.height) / 2),
              kTickScale);
    }
  }

  // --- Confidence strip: white where the model is confident, red where not.
  if (has_confidence) {
    const int sy = plot.y + plot.height + strip_gap + strip_h + confidence_gap;
    for (int t = 0; t < n; ++t) {
      const double c = data.confidence[static_cast<size_t>(t)];
      if (!std::isfinite(c)) continue;
      const int x0 = n <= 1 ? plot.x : x_edge(t - 0.5);
      const int x1 = n <= 1 ? plot.x + plot.width : x_edge(t + 0.5);
      if (x1 <= x0) continue;
      const double w = std::clamp(c, 0.0, 1.0);
      cv::rectangle(img, cv::Rect(x0, sy, x1 - x0, confidence_h), kUnsure * (1.0 - w) + kWhite * w,
                    cv::FILLED);
    }
    cv::rectangle(img, cv::Rect(plot.x, sy, plot.width, confidence_h), kAxis, 1);
    const cv::Size ts = TextSize("confidence", kTickScale);
    if (plot.x - 7 - ts.width >= 0) {
      PutText(img, "confidence",
              cv::Point(plot.x - 7 - ts.width, sy + (confidence_h + ts.height) / 2), kTickScale);
    }
  }

  if (n == 0) {
    const cv::Size ts = TextSize("no data", kLabelScale);
    PutText(img, "no data",
            cv::Point(plot.x + (plot.width - ts.width) / 2, plot.y + (plot.height + ts.height) / 2),
            kLabelScale);
  }
  return img;
}

absl::Status Validate(const RewardPlotData& data) {
  const size_t n = data.reward.size();
  if (n == 0) return absl::InvalidArgumentError("reward plot: empty reward");
  if (!data.true_subtask.empty() && data.true_subtask.size() != n) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "reward plot: %d ground-truth labels for %d steps", data.true_subtask.size(), n));
  }
  if (!data.inferred_subtask.empty() && data.inferred_subtask.size() != n) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "reward plot: %d inferred labels for %d steps", data.inferred_subtask.size(), n));
  }
  if (!data.confidence.empty() && data.confidence.size() != n) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "reward plot: %d confidence values for %d steps", data.confidence.size(), n));
  }
  for (const RewardPlotData::Curve& c : data.more_curves) {
    if (c.values.size() != n) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "reward plot: curve '%s' has %d values for %d steps", c.name, c.values.size(), n));
    }
  }
  if (data.failed_from < -1) {
    return absl::InvalidArgumentError(
        absl::StrFormat("reward plot: failed_from %d (use -1 for none)", data.failed_from));
  }
  return absl::OkStatus();
}

}  // namespace

cv::Scalar SubtaskBandColor(int subtask) {
  const Rgb c = Hue(subtask);
  auto tint = [](int v) {
    return static_cast<double>(std::lround(v * kBandTint + 255.0 * (1.0 - kBandTint)));
  };
  return cv::Scalar(tint(c.b), tint(c.g), tint(c.r));
}

cv::Mat CaptionedFrame(const cv::Mat& rgb, const std::vector<CaptionLine>& lines, double bar,
                       int size) {
  cv::Mat bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  cv::Mat big;
  cv::resize(bgr, big, cv::Size(size, size), 0, 0, cv::INTER_NEAREST);
  const int height = size + 20 * static_cast<int>(lines.size()) + 12;
  cv::Mat canvas(height, size, CV_8UC3, cv::Scalar(255, 255, 255));
  big.copyTo(canvas(cv::Rect(0, 0, size, size)));
  for (size_t i = 0; i < lines.size(); ++i) {
    cv::putText(canvas, lines[i].text, cv::Point(6, size + 16 + 20 * static_cast<int>(i)),
                cv::FONT_HERSHEY_SIMPLEX, 0.42, lines[i].colour, 1, cv::LINE_AA);
  }
  if (std::isfinite(bar)) {
    const double r = std::clamp(bar, 0.0, 1.0);
    cv::rectangle(canvas, cv::Rect(0, 0, size, 8), cv::Scalar(220, 220, 220), cv::FILLED);
    cv::rectangle(canvas, cv::Rect(0, 0, static_cast<int>(size * r), 8), cv::Scalar(60, 160, 60),
                  cv::FILLED);
  }
  return canvas;
}

cv::Mat DrawRewardPlot(const RewardPlotData& data, int width, int height) {
  // Below the minimum the layout does not fit: draw at the minimum and scale
  // down, so the caller still gets exactly width x height.
  const int w = std::max(width, kMinPlotWidth);
  const int h = std::max(height, kMinPlotHeight);
  cv::Mat img;
  try {
    img = Draw(data, w, h);
    if (w != width || h != height) {
      cv::Mat small;
      cv::resize(img, small, cv::Size(std::max(1, width), std::max(1, height)), 0, 0,
                 cv::INTER_AREA);
      img = small;
    }
  } catch (const cv::Exception& e) {
    LOG(ERROR) << "DrawRewardPlot: " << e.what();
    img = cv::Mat(std::max(1, height), std::max(1, width), CV_8UC3, kWhite);
  }
  return img;
}

absl::Status WriteRewardPlot(const RewardPlotData& data, const std::string& png_path) {
  return WriteRewardPlot(data, png_path, 900, 420);
}

absl::Status WriteRewardPlot(const RewardPlotData& data, const std::string& png_path, int width,
                             int height) {
  absl::Status valid = Validate(data);
  if (!valid.ok()) return valid;
  if (width < kMinPlotWidth || height < kMinPlotHeight) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "reward plot: size %dx%d is below the minimum %dx%d", width, height, kMinPlotWidth,
        kMinPlotHeight));
  }
  const cv::Mat img = DrawRewardPlot(data, width, height);
  std::vector<uchar> png;
  try {
    if (!cv::imencode(".png", img, png)) {
      return absl::InternalError("reward plot: PNG encoding failed");
    }
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("reward plot: PNG encoding failed: ", e.what()));
  }
  std::ofstream out(png_path, std::ios::binary | std::ios::trunc);
  if (!out) return absl::InternalError(absl::StrCat("cannot open ", png_path, " for writing"));
  out.write(reinterpret_cast<const char*>(png.data()), static_cast<std::streamsize>(png.size()));
  out.close();
  if (!out) return absl::InternalError(absl::StrCat("cannot write ", png_path));
  return absl::OkStatus();
}

}  // namespace reds
