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

// What the data holds to draw (a series shorter than the reward is left out).
struct PlotContents {
  int n = 0;  // steps
  bool has_true = false, has_inferred = false, has_failure = false, has_confidence = false;
  std::vector<const std::vector<double>*> curves;  // `reward` first
  std::vector<std::string> curve_names;
};

PlotContents Contents(const RewardPlotData& data) {
  PlotContents c;
  c.n = static_cast<int>(data.reward.size());
  const int n = c.n;
  c.has_true = n > 0 && static_cast<int>(data.true_subtask.size()) >= n;
  c.has_inferred = n > 0 && static_cast<int>(data.inferred_subtask.size()) >= n;
  c.has_failure = n > 0 && data.failed_from >= 0 && data.failed_from < n;
  c.has_confidence =
      n > 0 && static_cast<int>(data.confidence.size()) >= n &&
      std::any_of(data.confidence.begin(), data.confidence.end(), [](double v) { return std::isfinite(v); });
  c.curves = {&data.reward};
  c.curve_names = {data.curve_name};
  for (const RewardPlotData::Curve& curve : data.more_curves) {
    if (static_cast<int>(curve.values.size()) < n) continue;  // unchecked data: left out
    c.curves.push_back(&curve.values);
    c.curve_names.push_back(curve.name);
  }
  return c;
}

// The value axis: [lo, hi] with nice ticks, and the widest tick label.
struct YAxis {
  double lo = 0.0, hi = 1.0, step = 1.0;
  std::vector<double> ticks;
  int label_width = 0;
};

// The range of every finite value of the curves, padded by 4 % (a constant
// curve gets a range of its own), rounded out to a nice tick step.
YAxis ValueAxis(const std::vector<const std::vector<double>*>& curves) {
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
  YAxis axis;
  axis.step = NiceStep((hi - lo + 2 * pad) / 5.0);
  axis.lo = std::floor((lo - pad) / axis.step) * axis.step;
  axis.hi = std::ceil((hi + pad) / axis.step) * axis.step;
  for (double v = axis.lo; v <= axis.hi + axis.step * 1e-6; v += axis.step) axis.ticks.push_back(v);
  for (double v : axis.ticks) {
    axis.label_width = std::max(axis.label_width, TextSize(FormatTick(v, axis.step), kTickScale).width);
  }
  return axis;
}

// The title, centred; returns the y below it.
int DrawTitle(cv::Mat& img, const std::string& text, int y_cursor) {
  if (text.empty()) return y_cursor;
  const std::string title = FitText(text, kTitleScale, img.cols - 20);
  int baseline = 0;
  const cv::Size ts = TextSize(title, kTitleScale, &baseline);
  PutText(img, title, cv::Point((img.cols - ts.width) / 2, y_cursor + ts.height), kTitleScale);
  return y_cursor + ts.height + baseline + 6;
}

// The legend from `left` to `right`, wrapping to more rows: a swatch and
// name per subtask (with the inferred strip's shade under it), the failure
// swatch, and a line per curve when there is more than one. Returns the y
// below it.
int DrawLegend(cv::Mat& img, const RewardPlotData& data, const PlotContents& c, int left, int right,
               int y_cursor) {
  const int swatch_w = 16, swatch_h = 11, row_h = 18, gap = 16;
  int x = left;
  int row_top = y_cursor;
  bool any = false;
  auto place = [&](const std::string& name, auto&& draw_swatch) {
    const int item_w = swatch_w + 5 + TextSize(name, kLabelScale).width;
    if (any && x + item_w > right) {
      x = left;
      row_top += row_h;
    }
    const cv::Rect swatch(x, row_top + (row_h - swatch_h) / 2, swatch_w, swatch_h);
    draw_swatch(swatch);
    cv::rectangle(img, swatch, kAxis, 1);
    const cv::Size ts = TextSize(name, kLabelScale);
    PutText(img, name, cv::Point(x + swatch_w + 5, row_top + (row_h + ts.height) / 2 - 1), kLabelScale);
    x += item_w + gap;
    any = true;
  };
  const int num_legend = NumLegendSubtasks(data);
  for (int k = 0; k < num_legend; ++k) {
    place(LegendName(data, k), [&](cv::Rect r) {
      cv::rectangle(img, r, SubtaskBandColor(k), cv::FILLED);
      if (c.has_inferred) {  // the strip's shade as a bar under the swatch
        cv::rectangle(img, cv::Rect(r.x, r.y + r.height - 3, r.width, 3), StrongColor(k), cv::FILLED);
      }
    });
  }
  if (c.has_failure) {
    place("failed", [&](cv::Rect r) {
      BlendRect(img, r, kFailGrey, 1.0);
      Hatch(img, r, 5);
    });
  }
  if (c.curves.size() > 1) {
    for (size_t i = 0; i < c.curves.size(); ++i) {
      place(Truncate(c.curve_names[i], kMaxLegendChars), [&](cv::Rect r) {
        cv::line(img, cv::Point(r.x + 1, r.y + r.height / 2),
                 cv::Point(r.x + r.width - 2, r.y + r.height / 2), CurveColor(static_cast<int>(i)), 2,
                 cv::LINE_AA);
      });
    }
  }
  return any ? row_top + row_h + 6 : y_cursor;
}

// The plot area and its coordinates: step t's x pixel (centre; half steps
// give band edges) and value v's y pixel.
struct PlotFrame {
  cv::Rect plot;
  int n = 0;
  double y_lo = 0.0, y_hi = 1.0;
  // Heights of what sits under the plot (0 when absent).
  int strip_h = 0, strip_gap = 0, confidence_h = 0, confidence_gap = 0;

  double x_of(double t) const {
    if (n <= 1) return plot.x + plot.width / 2.0;
    return plot.x + t / (n - 1) * plot.width;
  }
  int x_edge(double t) const {
    return std::clamp(static_cast<int>(std::lround(x_of(t))), plot.x, plot.x + plot.width);
  }
  // The pixel columns [x0, x1) of steps [begin, end).
  int run_x0(int begin) const { return n <= 1 ? plot.x : x_edge(begin - 0.5); }
  int run_x1(int end) const { return n <= 1 ? plot.x + plot.width : x_edge(end - 0.5); }
  double y_of(double v) const { return plot.y + (y_hi - v) / (y_hi - y_lo) * plot.height; }
  int bottom() const { return plot.y + plot.height; }
  int strips_bottom() const { return bottom() + strip_gap + strip_h + confidence_gap + confidence_h; }
};

constexpr int kXTicksHeight = 16;
constexpr int kXLabelHeight = 18;

// Where the plot goes between `left`, `right`, `top` and the strips, ticks
// and label under it.
PlotFrame Frame(const PlotContents& c, const YAxis& axis, int left, int right, int top, int height) {
  PlotFrame f;
  f.n = c.n;
  f.y_lo = axis.lo;
  f.y_hi = axis.hi;
  f.strip_h = c.has_inferred ? 10 : 0;
  f.strip_gap = c.has_inferred ? 6 : 0;
  f.confidence_h = c.has_confidence ? 10 : 0;
  f.confidence_gap = c.has_confidence ? 4 : 0;
  const int plot_top = std::max(top, 8);
  const int plot_bottom =
      std::max(plot_top + 10, height - 6 - kXLabelHeight - kXTicksHeight - f.strip_gap - f.strip_h -
                                  f.confidence_gap - f.confidence_h);
  f.plot = cv::Rect(left, plot_top, std::max(1, right - left), std::max(1, plot_bottom - plot_top));
  return f;
}

// Ground-truth bands, one per run of a label.
void DrawBands(cv::Mat& img, const PlotFrame& f, const std::vector<int>& labels) {
  for (const Run& run : Runs(labels, f.n)) {
    if (run.label < 0) continue;
    const int x0 = f.run_x0(run.begin);
    const int x1 = f.run_x1(run.end);
    if (x1 <= x0) continue;
    cv::rectangle(img, cv::Rect(x0, f.plot.y, x1 - x0, f.plot.height), SubtaskBandColor(run.label),
                  cv::FILLED);
  }
}

// The failure region from `failed_from` on: greyed and hatched.
void DrawFailure(cv::Mat& img, const PlotFrame& f, int failed_from) {
  const int x0 = f.run_x0(failed_from);
  const cv::Rect region(x0, f.plot.y, f.plot.x + f.plot.width - x0, f.plot.height);
  BlendRect(img, region, kFailGrey, 0.55);
  Hatch(img, region, 12);
}

// The horizontal grid (darkens what is under it) and the y ticks.
void DrawValueTicks(cv::Mat& img, const PlotFrame& f, const YAxis& axis) {
  const cv::Rect& plot = f.plot;
  for (double v : axis.ticks) {
    const int y = static_cast<int>(std::lround(f.y_of(v)));
    if (y > plot.y && y < plot.y + plot.height) {
      cv::Mat row = img(cv::Rect(plot.x, y, plot.width, 1));
      row.convertTo(row, -1, 0.86, 0.0);
    }
    cv::line(img, cv::Point(plot.x - 4, y), cv::Point(plot.x, y), kAxis, 1);
    const std::string label = FormatTick(v, axis.step);
    const cv::Size ts = TextSize(label, kTickScale);
    PutText(img, label, cv::Point(plot.x - 7 - ts.width, y + ts.height / 2), kTickScale);
  }
}

// X ticks at integer steps, under the strips.
void DrawStepTicks(cv::Mat& img, const PlotFrame& f) {
  if (f.n <= 0) return;
  const int tick_y = f.strips_bottom();
  const int max_ticks = std::max(2, f.plot.width / 70);
  const int x_step = std::max(1, static_cast<int>(NiceStep(std::max(1.0, (f.n - 1.0) / max_ticks))));
  for (int t = 0; t <= std::max(0, f.n - 1); t += x_step) {
    const int x = static_cast<int>(std::lround(f.x_of(t)));
    cv::line(img, cv::Point(x, tick_y), cv::Point(x, tick_y + 4), kAxis, 1);
    const std::string label = absl::StrCat(t);
    const cv::Size ts = TextSize(label, kTickScale);
    PutText(img, label, cv::Point(x - ts.width / 2, tick_y + 6 + ts.height), kTickScale);
  }
}

// "step" under the ticks and the value label, rotated, left of the plot
// (drawn on a small white canvas then turned).
void DrawAxisLabels(cv::Mat& img, const PlotFrame& f, const std::string& value_label) {
  const cv::Rect& plot = f.plot;
  const cv::Size ts = TextSize("step", kLabelScale);
  PutText(img, "step",
          cv::Point(plot.x + (plot.width - ts.width) / 2, f.strips_bottom() + kXTicksHeight + 4 + ts.height),
          kLabelScale);
  const std::string label = FitText(value_label, kLabelScale, std::max(40, plot.height));
  int baseline = 0;
  const cv::Size rs = TextSize(label, kLabelScale, &baseline);
  cv::Mat canvas(rs.height + baseline + 2, rs.width + 2, CV_8UC3, kWhite);
  PutText(canvas, label, cv::Point(1, rs.height + 1), kLabelScale);
  cv::Mat turned;
  cv::rotate(canvas, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
  const int tx = 4;
  const int ty = plot.y + (plot.height - turned.rows) / 2;
  const cv::Rect target(tx, ty, turned.cols, turned.rows);
  if ((target & cv::Rect(0, 0, img.cols, img.rows)) == target) turned.copyTo(img(target));
}

// One curve, broken at non-finite values (a lone finite step is a dot).
void DrawCurve(cv::Mat& img, const PlotFrame& f, const std::vector<double>& values,
               const cv::Scalar& color) {
  if (f.n == 1 && std::isfinite(values[0])) {
    cv::circle(img, cv::Point(static_cast<int>(f.x_of(0)), static_cast<int>(f.y_of(values[0]))), 3, color,
               cv::FILLED, cv::LINE_AA);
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
  for (int t = 0; t < f.n; ++t) {
    if (!std::isfinite(values[t])) {
      flush();
      continue;
    }
    segment.emplace_back(static_cast<int>(std::lround(f.x_of(t))),
                         static_cast<int>(std::lround(f.y_of(values[t]))));
  }
  flush();
}

// A strip's label left of the plot, when it fits.
void DrawStripLabel(cv::Mat& img, const PlotFrame& f, const char* label, int strip_y, int strip_h) {
  const cv::Size ts = TextSize(label, kTickScale);
  if (f.plot.x - 7 - ts.width >= 0) {
    PutText(img, label, cv::Point(f.plot.x - 7 - ts.width, strip_y + (strip_h + ts.height) / 2), kTickScale);
  }
}

// The inferred-subtask strip under the plot: each run in its subtask's
// strong shade.
void DrawInferredStrip(cv::Mat& img, const PlotFrame& f, const std::vector<int>& inferred) {
  const int sy = f.bottom() + f.strip_gap;
  for (const Run& run : Runs(inferred, f.n)) {
    const int x0 = f.run_x0(run.begin);
    const int x1 = f.run_x1(run.end);
    if (x1 <= x0) continue;
    cv::rectangle(img, cv::Rect(x0, sy, x1 - x0, f.strip_h),
                  run.label < 0 ? kNoLabel : StrongColor(run.label), cv::FILLED);
  }
  cv::rectangle(img, cv::Rect(f.plot.x, sy, f.plot.width, f.strip_h), kAxis, 1);
  DrawStripLabel(img, f, "inferred", sy, f.strip_h);
}

// The confidence strip: white where the model is confident, red where not.
void DrawConfidenceStrip(cv::Mat& img, const PlotFrame& f, const std::vector<double>& confidence) {
  const int sy = f.bottom() + f.strip_gap + f.strip_h + f.confidence_gap;
  for (int t = 0; t < f.n; ++t) {
    const double c = confidence[static_cast<size_t>(t)];
    if (!std::isfinite(c)) continue;
    const int x0 = f.n <= 1 ? f.plot.x : f.x_edge(t - 0.5);
    const int x1 = f.n <= 1 ? f.plot.x + f.plot.width : f.x_edge(t + 0.5);
    if (x1 <= x0) continue;
    const double w = std::clamp(c, 0.0, 1.0);
    cv::rectangle(img, cv::Rect(x0, sy, x1 - x0, f.confidence_h), kUnsure * (1.0 - w) + kWhite * w,
                  cv::FILLED);
  }
  cv::rectangle(img, cv::Rect(f.plot.x, sy, f.plot.width, f.confidence_h), kAxis, 1);
  DrawStripLabel(img, f, "confidence", sy, f.confidence_h);
}

// The whole plot, in the layout of the file comment; later layers draw over
// earlier ones.
cv::Mat Draw(const RewardPlotData& data, int width, int height) {
  cv::Mat img(height, width, CV_8UC3, kWhite);
  const PlotContents c = Contents(data);
  // The y tick labels set the left margin: rotated value label, then the
  // tick labels (and room for the strips' labels).
  const YAxis axis = ValueAxis(c.curves);
  int plot_left = 24 + axis.label_width + 10;
  if (c.has_inferred) plot_left = std::max(plot_left, TextSize("inferred", kTickScale).width + 14);
  if (c.has_confidence) plot_left = std::max(plot_left, TextSize("confidence", kTickScale).width + 14);
  const int plot_right = width - 16;
  int y_cursor = DrawTitle(img, data.title, 10);
  y_cursor = DrawLegend(img, data, c, plot_left, plot_right, y_cursor);
  const PlotFrame f = Frame(c, axis, plot_left, plot_right, y_cursor, height);

  if (c.has_true) DrawBands(img, f, data.true_subtask);
  if (c.has_failure) DrawFailure(img, f, data.failed_from);
  DrawValueTicks(img, f, axis);
  DrawStepTicks(img, f);
  DrawAxisLabels(img, f, data.value_label);
  for (size_t i = c.curves.size(); i-- > 0;) {  // the first curve on top
    if (c.n > 0) DrawCurve(img, f, *c.curves[i], CurveColor(static_cast<int>(i)));
  }
  cv::rectangle(img, f.plot, kAxis, 1);  // on top of bands and curve ends
  if (c.has_inferred) DrawInferredStrip(img, f, data.inferred_subtask);
  if (c.has_confidence) DrawConfidenceStrip(img, f, data.confidence);
  if (c.n == 0) {
    const cv::Size ts = TextSize("no data", kLabelScale);
    PutText(img, "no data",
            cv::Point(f.plot.x + (f.plot.width - ts.width) / 2, f.plot.y + (f.plot.height + ts.height) / 2),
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
