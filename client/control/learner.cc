// The SAC learner loop, its evaluations, checkpoints and learning-curve files
// (see learner.h). No torch here: the agent is behind sac.h.
#include "client/control/learner.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <deque>
#include <filesystem>
#include <limits>
#include <map>
#include <random>
#include <set>
#include <sstream>
#include <tuple>
#include <utility>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/status_macros.h"
#include "nlohmann/json.hpp"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds::control {
namespace fs = std::filesystem;

namespace {

constexpr char kCsvName[] = "learning_curve.csv";
constexpr char kPngName[] = "learning_curve.png";
constexpr char kCheckpointName[] = "checkpoint";
constexpr int kRecentEpisodes = 10;  // LearningCurvePoint::train_return's window
constexpr int kStateFormat = 1;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

using Clock = std::chrono::steady_clock;
double SecondsSince(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

// JSON has no NaN: null stands for it.
nlohmann::json Num(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }
double NumOf(const nlohmann::json& j) { return j.is_null() ? kNaN : j.get<double>(); }

nlohmann::json PointToJson(const LearningCurvePoint& p) {
  return {{"env_steps", p.env_steps},         {"updates", p.updates},
          {"episodes", p.episodes},           {"success_rate", Num(p.success_rate)},
          {"mean_return", Num(p.mean_return)}, {"mean_dense_return", Num(p.mean_dense_return)},
          {"mean_subtasks", Num(p.mean_subtasks)}, {"mean_final_dense", Num(p.mean_final_dense)},
          {"train_return", Num(p.train_return)}, {"wall_seconds", Num(p.wall_seconds)}};
}
LearningCurvePoint PointFromJson(const nlohmann::json& j) {
  LearningCurvePoint p;
  p.env_steps = j.at("env_steps").get<int64_t>();
  p.updates = j.at("updates").get<int64_t>();
  p.episodes = j.at("episodes").get<int64_t>();
  p.success_rate = NumOf(j.at("success_rate"));
  p.mean_return = NumOf(j.at("mean_return"));
  p.mean_dense_return = NumOf(j.at("mean_dense_return"));
  p.mean_subtasks = NumOf(j.at("mean_subtasks"));
  p.mean_final_dense = NumOf(j.at("mean_final_dense"));
  p.train_return = NumOf(j.at("train_return"));
  p.wall_seconds = NumOf(j.at("wall_seconds"));
  return p;
}

// The options a checkpoint must have been made with to be continued
// (total_steps may grow; the reporting and checkpoint cadences may change).
nlohmann::json Fingerprint(const LearnerOptions& o, const std::string& source) {
  const SacOptions& s = o.sac;
  nlohmann::json fingerprint = {{"task", o.task},
          {"source", source},
          {"max_steps", o.sim.max_steps},
          {"action_repeat", o.sim.action_repeat},
          {"scene_file", o.sim.scene_file},
          {"random_steps", o.random_steps},
          {"updates_per_step", o.updates_per_step},
          {"eval_every", o.eval_every},
          {"eval_episodes", o.eval_episodes},
          {"eval_seed_base", o.eval_seed_base},
          {"train_seed_base", o.train_seed_base},
          {"sac",
           {{"seed", s.seed},
            {"actor_hidden", s.actor_hidden},
            {"critic_hidden", s.critic_hidden},
            {"actor_lr", s.actor_lr},
            {"critic_lr", s.critic_lr},
            {"alpha_lr", s.alpha_lr},
            {"gamma", s.gamma},
            {"tau", s.tau},
            {"batch_size", s.batch_size},
            {"initial_alpha", s.initial_alpha},
            {"auto_alpha", s.auto_alpha},
            {"target_entropy", Num(s.target_entropy)},
            {"replay_capacity", s.replay_capacity},
            {"normalize_observations", s.normalize_observations}}}};
  // Another render detail is another run (its frames differ); the reference
  // adds nothing, so the checkpoints of runs from before the detail resume.
  if (o.sim.render_detail != SimRenderDetail::kReference) {
    fingerprint["render_detail"] = SimRenderDetailName(o.sim.render_detail);
  }
  return fingerprint;
}

// The learner's own progress, saved with the agent.
struct LoopState {
  int64_t env_steps = 0;
  int64_t episodes = 0;  // training episodes started (the next one's index)
  int64_t last_checkpoint = 0;
  std::vector<LearningCurvePoint> curve;
  std::deque<double> recent_returns;  // the last kRecentEpisodes training returns
  double wall_seconds_before = 0;     // earlier sessions
  std::mt19937_64 rng;                // random-phase actions
  // The actions taken so far in the training episode in progress when the
  // state was saved: empty at an episode's end (every checkpoint but the one a
  // run saves when it reaches total_steps mid-episode). A resume replays them
  // through the environment and the reward source, so a run extended to a
  // larger total_steps continues that episode as the uninterrupted run does.
  std::vector<std::array<double, 4>> partial_actions;
};

std::string SerializeLoopState(const LoopState& s, const nlohmann::json& fingerprint,
                               double wall_seconds) {
  nlohmann::json curve = nlohmann::json::array();
  for (const LearningCurvePoint& p : s.curve) curve.push_back(PointToJson(p));
  std::ostringstream rng;
  rng << s.rng;
  return nlohmann::json({{"format", kStateFormat},
                         {"fingerprint", fingerprint},
                         {"env_steps", s.env_steps},
                         {"episodes", s.episodes},
                         {"curve", curve},
                         {"recent_returns", std::vector<double>(s.recent_returns.begin(),
                                                                s.recent_returns.end())},
                         {"wall_seconds", wall_seconds},
                         {"rng", rng.str()},
                         {"partial_actions", s.partial_actions}})
      .dump();
}

absl::Status ParseLoopState(const std::string& text, const nlohmann::json& fingerprint,
                            const std::string& dir, LoopState* out) {
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object()) {
    return absl::DataLossError(absl::StrCat("the learner state in ", dir, " is not JSON"));
  }
  try {
    if (j.at("format").get<int>() != kStateFormat) {
      return absl::FailedPreconditionError(
          absl::StrCat("the learner state in ", dir, " has format ", j.at("format").dump()));
    }
    if (j.at("fingerprint") != fingerprint) {
      return absl::FailedPreconditionError(absl::StrCat(
          "the checkpoint in ", dir, " belongs to another run (", j.at("fingerprint").dump(),
          " vs this run's ", fingerprint.dump(),
          "); remove it, set resume = false, or use the options it was made with"));
    }
    LoopState s;
    s.env_steps = j.at("env_steps").get<int64_t>();
    s.episodes = j.at("episodes").get<int64_t>();
    s.last_checkpoint = s.env_steps;
    for (const nlohmann::json& p : j.at("curve")) s.curve.push_back(PointFromJson(p));
    for (double r : j.at("recent_returns").get<std::vector<double>>()) s.recent_returns.push_back(r);
    s.wall_seconds_before = j.at("wall_seconds").get<double>();
    std::istringstream rng(j.at("rng").get<std::string>());
    rng >> s.rng;
    if (rng.fail()) return absl::DataLossError(absl::StrCat("bad generator state in ", dir));
    // Absent from the states of earlier builds, which saved only at episode ends
    // or dropped the episode in progress.
    if (j.contains("partial_actions")) {
      s.partial_actions = j.at("partial_actions").get<std::vector<std::array<double, 4>>>();
    }
    if (!s.partial_actions.empty() && s.episodes < 1) {
      return absl::DataLossError(absl::StrCat("the learner state in ", dir,
                                              " has an episode in progress but none started"));
    }
    *out = std::move(s);
  } catch (const nlohmann::json::exception& e) {
    return absl::DataLossError(absl::StrCat("cannot read the learner state in ", dir, ": ", e.what()));
  }
  return absl::OkStatus();
}

std::array<double, 4> ToAction(const std::vector<double>& a) {
  std::array<double, 4> out{};
  for (size_t i = 0; i < out.size() && i < a.size(); ++i) out[i] = a[i];
  return out;
}

// `episodes` evaluation episodes with the deterministic policy.
absl::StatusOr<LearningCurvePoint> Evaluate(const LearnerOptions& o, SimEnvironment& env,
                                            RewardSource& source, Sac& agent) {
  LearningCurvePoint p;
  double successes = 0, returns = 0, dense = 0, subtasks = 0, final_dense = 0;
  for (int i = 0; i < o.eval_episodes; ++i) {
    ASSIGN_OR_RETURN(SimObservation obs, env.Reset(o.eval_seed_base + static_cast<uint64_t>(i)));
    RETURN_IF_ERROR(source.BeginEpisode(obs));
    int most_completed = obs.completed;
    double episode_return = 0, episode_dense = 0;
    while (!obs.done) {
      ASSIGN_OR_RETURN(std::vector<double> action, agent.Act(obs.state, /*deterministic=*/true));
      ASSIGN_OR_RETURN(obs, env.Step(ToAction(action)));
      ASSIGN_OR_RETURN(StepReward reward, source.Step(obs));
      episode_return += reward.reward;
      episode_dense += obs.dense_reward;
      most_completed = std::max(most_completed, obs.completed);
    }
    successes += obs.success ? 1 : 0;
    returns += episode_return;
    dense += episode_dense;
    subtasks += most_completed;
    final_dense += obs.dense_reward;
  }
  const double n = std::max(o.eval_episodes, 1);
  p.success_rate = successes / n;
  p.mean_return = returns / n;
  p.mean_dense_return = dense / n;
  p.mean_subtasks = subtasks / n;
  p.mean_final_dense = final_dense / n;
  return p;
}

double MeanOf(const std::deque<double>& v) {
  if (v.empty()) return kNaN;
  double s = 0;
  for (double x : v) s += x;
  return s / static_cast<double>(v.size());
}

// Running means of the losses between two progress reports.
struct LossMeans {
  void Add(const SacLosses& l) {
    ++n;
    sum.critic += l.critic;
    sum.actor += l.actor;
    sum.alpha_loss += l.alpha_loss;
    sum.alpha += l.alpha;
    sum.mean_q += l.mean_q;
    sum.entropy += l.entropy;
  }
  SacLosses Mean() const {
    SacLosses m;
    if (n == 0) return m;
    const double k = static_cast<double>(n);
    m.critic = sum.critic / k;
    m.actor = sum.actor / k;
    m.alpha_loss = sum.alpha_loss / k;
    m.alpha = sum.alpha / k;
    m.mean_q = sum.mean_q / k;
    m.entropy = sum.entropy / k;
    return m;
  }
  int64_t n = 0;
  SacLosses sum;
};

// ---------------------------------------------------------------------------
// The learning-curve plot, in the style of model/plot.cc (white background,
// Hershey simplex text, light grid, nice ticks).

constexpr int kFont = cv::FONT_HERSHEY_SIMPLEX;
const cv::Scalar kWhite(255, 255, 255);
const cv::Scalar kText(40, 40, 40);
const cv::Scalar kAxis(90, 90, 90);
const cv::Scalar kGrid(225, 225, 225);
// BGR: dark blue, red, green, grey.
const cv::Scalar kSeriesColors[] = {{120, 40, 10},  {30, 30, 190}, {30, 130, 30},
                                    {130, 130, 130}, {170, 60, 170}, {20, 140, 200}};
constexpr size_t kNumSeriesColors = sizeof(kSeriesColors) / sizeof(kSeriesColors[0]);

double NiceStep(double raw) {
  if (!(raw > 0.0) || !std::isfinite(raw)) return 1.0;
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  const double f = raw / p;
  const double nice = f <= 1.0 ? 1.0 : f <= 2.0 ? 2.0 : f <= 2.5 ? 2.5 : f <= 5.0 ? 5.0 : 10.0;
  return nice * p;
}

std::string FormatTick(double v, double step) {
  if (std::fabs(v) < step * 1e-6) v = 0.0;
  if (step >= 1000 && std::fabs(std::fmod(v, 1000.0)) < 1e-6) {
    return absl::StrFormat("%.0fk", v / 1000.0);
  }
  int decimals = 0;
  if (step < 1.0) decimals = static_cast<int>(std::ceil(-std::log10(step) - 1e-9));
  if (std::fabs(step * std::pow(10.0, decimals) - std::round(step * std::pow(10.0, decimals))) > 1e-6) {
    ++decimals;
  }
  return absl::StrFormat("%.*f", std::min(decimals, 6), v);
}

void PutText(cv::Mat& img, const std::string& s, cv::Point at, double scale,
             const cv::Scalar& color = kText) {
  cv::putText(img, s, at, kFont, scale, color, 1, cv::LINE_AA);
}

struct Series {
  std::string name;
  std::vector<double> values;  // one per point; non-finite ones left out
};

// One panel: axes in `area`, x = env steps, curves with a dot per point.
void DrawPanel(cv::Mat& img, cv::Rect area, const std::string& title, const std::string& y_label,
               const std::vector<double>& x, const std::vector<Series>& series, double y_lo,
               double y_hi, bool fixed_range) {
  if (!fixed_range) {
    y_lo = std::numeric_limits<double>::infinity();
    y_hi = -y_lo;
    for (const Series& s : series) {
      for (double v : s.values) {
        if (!std::isfinite(v)) continue;
        y_lo = std::min(y_lo, v);
        y_hi = std::max(y_hi, v);
      }
    }
    if (!std::isfinite(y_lo)) y_lo = 0, y_hi = 1;
    y_lo = std::min(y_lo, 0.0);
    if (y_hi - y_lo < 1e-9) y_hi = y_lo + 1;
    const double pad = 0.05 * (y_hi - y_lo);
    y_hi += pad;
  }
  const double y_step = NiceStep((y_hi - y_lo) / 5);
  if (!fixed_range) {
    y_lo = std::floor(y_lo / y_step) * y_step;
    y_hi = std::ceil(y_hi / y_step) * y_step;
  }
  const double x_hi = std::max(x.empty() ? 1.0 : x.back(), 1.0);
  const double x_step = NiceStep(x_hi / 6);

  const int left = 62, right = 12, top = 26, bottom = 34;
  const cv::Rect plot(area.x + left, area.y + top, area.width - left - right,
                      area.height - top - bottom);
  auto px = [&](double v) { return plot.x + static_cast<int>(std::lround(v / x_hi * plot.width)); };
  auto py = [&](double v) {
    return plot.y + static_cast<int>(std::lround((y_hi - v) / (y_hi - y_lo) * plot.height));
  };

  PutText(img, title, {plot.x, area.y + 17}, 0.5);
  for (double v = y_lo; v <= y_hi + 1e-9 * y_step; v += y_step) {
    cv::line(img, {plot.x, py(v)}, {plot.x + plot.width, py(v)}, kGrid, 1);
    const std::string label = FormatTick(v, y_step);
    const cv::Size size = cv::getTextSize(label, kFont, 0.38, 1, nullptr);
    PutText(img, label, {plot.x - 6 - size.width, py(v) + size.height / 2}, 0.38);
  }
  for (double v = 0; v <= x_hi + 1e-9 * x_step; v += x_step) {
    cv::line(img, {px(v), plot.y}, {px(v), plot.y + plot.height}, kGrid, 1);
    const std::string label = FormatTick(v, x_step);
    const cv::Size size = cv::getTextSize(label, kFont, 0.38, 1, nullptr);
    PutText(img, label, {px(v) - size.width / 2, plot.y + plot.height + 16}, 0.38);
  }
  cv::rectangle(img, plot, kAxis, 1);
  PutText(img, "environment steps", {plot.x + plot.width / 2 - 55, plot.y + plot.height + 31}, 0.42);
  // The y label, rotated.
  {
    const cv::Size size = cv::getTextSize(y_label, kFont, 0.42, 1, nullptr);
    cv::Mat label(size.height + 8, size.width + 4, CV_8UC3, kWhite);
    PutText(label, y_label, {2, size.height + 2}, 0.42);
    cv::Mat turned;
    cv::rotate(label, turned, cv::ROTATE_90_COUNTERCLOCKWISE);
    const int ty = std::max(area.y, plot.y + (plot.height - turned.rows) / 2);
    const cv::Rect at(area.x + 2, ty, turned.cols, std::min(turned.rows, img.rows - ty));
    if (at.width > 0 && at.height > 0 && at.x + at.width <= img.cols) {
      turned(cv::Rect(0, 0, at.width, at.height)).copyTo(img(at));
    }
  }
  // Curves, then the legend (top left inside the plot).
  for (size_t k = 0; k < series.size(); ++k) {
    const cv::Scalar color = kSeriesColors[k % kNumSeriesColors];
    const std::vector<double>& v = series[k].values;
    bool have_last = false;
    cv::Point last;
    for (size_t i = 0; i < v.size() && i < x.size(); ++i) {
      if (!std::isfinite(v[i])) {
        have_last = false;
        continue;
      }
      const cv::Point p(px(x[i]), py(std::clamp(v[i], y_lo, y_hi)));
      // Earlier curves are drawn wider, so that one hidden under a later
      // one (equal values) still shows at its edges.
      const int thickness = k == 0 && series.size() > 1 ? 4 : 2;
      if (have_last) cv::line(img, last, p, color, thickness, cv::LINE_AA);
      cv::circle(img, p, 3, color, cv::FILLED, cv::LINE_AA);
      last = p;
      have_last = true;
    }
    const cv::Point swatch(plot.x + 10, plot.y + 16 + 16 * static_cast<int>(k));
    cv::line(img, swatch - cv::Point(0, 4), swatch + cv::Point(18, -4), color, 2, cv::LINE_AA);
    PutText(img, series[k].name, swatch + cv::Point(24, 0), 0.4);
  }
}

cv::Mat DrawLearningCurve(const std::vector<LearningCurvePoint>& curve, const std::string& title) {
  const int width = 900, height = 640;
  cv::Mat img(height, width, CV_8UC3, kWhite);
  PutText(img, title, {14, 24}, 0.6);
  std::vector<double> x;
  Series success{"evaluation success rate", {}};
  Series eval_return{"evaluation return (training reward)", {}};
  Series dense_return{"evaluation dense return", {}};
  Series train_return{"training return (last 10 episodes)", {}};
  for (const LearningCurvePoint& p : curve) {
    x.push_back(static_cast<double>(p.env_steps));
    success.values.push_back(p.success_rate);
    eval_return.values.push_back(p.mean_return);
    dense_return.values.push_back(p.mean_dense_return);
    train_return.values.push_back(p.train_return);
  }
  DrawPanel(img, cv::Rect(0, 34, width, 290), "success rate (deterministic policy)", "success",
            x, {success}, 0.0, 1.0, /*fixed_range=*/true);
  DrawPanel(img, cv::Rect(0, 334, width, 300), "return per episode", "return", x,
            {eval_return, dense_return, train_return}, 0, 0, /*fixed_range=*/false);
  return img;
}

absl::Status WriteOutputs(const std::string& dir, const std::vector<LearningCurvePoint>& curve,
                          const std::string& title) {
  RETURN_IF_ERROR(WriteFileAtomic((fs::path(dir) / kCsvName).string(), LearningCurveCsv(curve)));
  return WriteLearningCurvePlot(curve, title, (fs::path(dir) / kPngName).string());
}

}  // namespace

absl::Status LearnerOptions::Validate() const {
  auto bad = [](const std::string& what) { return absl::InvalidArgumentError(what); };
  if (total_steps < 0) return bad(absl::StrCat("total_steps must be >= 0, got ", total_steps));
  if (random_steps < 0) return bad(absl::StrCat("random_steps must be >= 0, got ", random_steps));
  if (updates_per_step < 0) {
    return bad(absl::StrCat("updates_per_step must be >= 0, got ", updates_per_step));
  }
  if (eval_every <= 0) return bad(absl::StrCat("eval_every must be > 0, got ", eval_every));
  if (eval_episodes <= 0) return bad(absl::StrCat("eval_episodes must be > 0, got ", eval_episodes));
  if (progress_every <= 0) return bad(absl::StrCat("progress_every must be > 0, got ", progress_every));
  if (checkpoint_every < 0) {
    return bad(absl::StrCat("checkpoint_every must be >= 0, got ", checkpoint_every));
  }
  if (checkpoint_every > 0 && out_dir.empty()) return bad("checkpoint_every needs out_dir");
  RETURN_IF_ERROR(ValidateSimOptions(sim));
  SacOptions sac_checked = sac;
  sac_checked.state_dim = std::max(sac.state_dim, 1);  // set from the task
  sac_checked.action_dim = 4;
  return ValidateSacOptions(sac_checked);
}

std::string LearningCurveCsv(const std::vector<LearningCurvePoint>& curve) {
  std::string out =
      "env_steps,updates,episodes,success_rate,mean_return,mean_dense_return,mean_subtasks,"
      "mean_final_dense,train_return,wall_seconds\n";
  auto num = [](double v) { return std::isfinite(v) ? absl::StrFormat("%.6g", v) : std::string(); };
  for (const LearningCurvePoint& p : curve) {
    absl::StrAppend(&out, p.env_steps, ",", p.updates, ",", p.episodes, ",", num(p.success_rate),
                    ",", num(p.mean_return), ",", num(p.mean_dense_return), ",",
                    num(p.mean_subtasks), ",", num(p.mean_final_dense), ",", num(p.train_return),
                    ",", absl::StrFormat("%.3f", p.wall_seconds), "\n");
  }
  return out;
}

absl::Status WriteLearningCurvePlot(const std::vector<LearningCurvePoint>& curve,
                                    const std::string& title, const std::string& png_path) {
  if (curve.empty()) return absl::InvalidArgumentError("an empty learning curve");
  std::vector<uchar> png;
  try {
    const cv::Mat img = DrawLearningCurve(curve, title);
    if (!cv::imencode(".png", img, png)) return absl::InternalError("cannot encode the PNG");
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("cannot draw the learning curve: ", e.what()));
  }
  return WriteFileAtomic(png_path, std::string(png.begin(), png.end()));
}

absl::StatusOr<std::vector<LearningCurvePoint>> ParseLearningCurveCsv(const std::string& text) {
  std::vector<std::string> lines = absl::StrSplit(text, '\n', absl::SkipEmpty());
  if (lines.empty() || !absl::StartsWith(lines[0], "env_steps,")) {
    return absl::DataLossError("not a learning curve: the header is missing");
  }
  std::vector<LearningCurvePoint> curve;
  for (size_t i = 1; i < lines.size(); ++i) {
    std::vector<std::string> f = absl::StrSplit(lines[i], ',');
    if (f.size() != 10) {
      return absl::DataLossError(absl::StrCat("line ", i + 1, " has ", f.size(), " fields, not 10"));
    }
    auto real = [&](const std::string& v, double* out) {
      if (v.empty()) {
        *out = std::numeric_limits<double>::quiet_NaN();
        return true;
      }
      return absl::SimpleAtod(v, out);
    };
    LearningCurvePoint p;
    if (!absl::SimpleAtoi(f[0], &p.env_steps) || !absl::SimpleAtoi(f[1], &p.updates) ||
        !absl::SimpleAtoi(f[2], &p.episodes) || !real(f[3], &p.success_rate) ||
        !real(f[4], &p.mean_return) || !real(f[5], &p.mean_dense_return) ||
        !real(f[6], &p.mean_subtasks) || !real(f[7], &p.mean_final_dense) ||
        !real(f[8], &p.train_return) || !real(f[9], &p.wall_seconds)) {
      return absl::DataLossError(absl::StrCat("line ", i + 1, " has a field that is not a number"));
    }
    curve.push_back(p);
  }
  return curve;
}

absl::StatusOr<std::vector<LearnerRun>> ReadLearnerRuns(const std::string& campaign_dir) {
  std::vector<LearnerRun> runs;
  const fs::path learn = fs::path(campaign_dir) / "learn";
  std::error_code ec;
  if (!fs::is_directory(learn, ec)) return runs;
  // learn/<task>/<reward>/seed-<n>/learning_curve.csv
  for (const auto& entry : fs::recursive_directory_iterator(learn, ec)) {
    if (entry.path().filename() != kCsvName) continue;
    const fs::path seed_dir = entry.path().parent_path();
    const fs::path reward_dir = seed_dir.parent_path();
    const fs::path task_dir = reward_dir.parent_path();
    if (task_dir.parent_path() != learn) continue;
    LearnerRun run;
    run.task = task_dir.filename().string();
    run.reward = reward_dir.filename().string();
    const std::string seed = seed_dir.filename().string();
    if (!absl::StartsWith(seed, "seed-") || !absl::SimpleAtoi(seed.substr(5), &run.seed)) continue;
    ASSIGN_OR_RETURN(std::string text, ReadFile(entry.path().string()));
    absl::StatusOr<std::vector<LearningCurvePoint>> curve = ParseLearningCurveCsv(text);
    if (!curve.ok()) {
      return absl::DataLossError(absl::StrCat(entry.path().string(), ": ", curve.status().message()));
    }
    run.curve = *std::move(curve);
    if (!run.curve.empty()) runs.push_back(std::move(run));
  }
  if (ec) return absl::InternalError(absl::StrCat("cannot list ", learn.string(), ": ", ec.message()));
  std::sort(runs.begin(), runs.end(), [](const LearnerRun& a, const LearnerRun& b) {
    return std::tie(a.task, a.reward, a.seed) < std::tie(b.task, b.reward, b.seed);
  });
  return runs;
}

std::vector<MeanCurve> MeanCurves(const std::vector<LearnerRun>& runs, const std::string& task) {
  std::map<std::string, std::map<int64_t, std::pair<double, int>>> sums;  // reward -> step -> (sum, n)
  std::map<std::string, std::set<uint64_t>> seeds;
  for (const LearnerRun& run : runs) {
    if (run.task != task) continue;
    seeds[run.reward].insert(run.seed);
    for (const LearningCurvePoint& p : run.curve) {
      auto& [sum, n] = sums[run.reward][p.env_steps];
      sum += p.success_rate;
      ++n;
    }
  }
  std::vector<MeanCurve> out;
  for (const auto& [reward, by_step] : sums) {
    MeanCurve c;
    c.reward = reward;
    c.seeds = static_cast<int>(seeds[reward].size());
    for (const auto& [step, sn] : by_step) {
      // Only the steps every seed of the reward has reached.
      if (sn.second != c.seeds) continue;
      c.env_steps.push_back(step);
      c.success_rate.push_back(sn.first / sn.second);
    }
    out.push_back(std::move(c));
  }
  return out;
}

absl::Status WriteLearnerComparisonPlot(const std::vector<MeanCurve>& curves,
                                        const std::string& title, const std::string& png_path) {
  if (curves.empty()) return absl::InvalidArgumentError("no learning curves to compare");
  // One x axis: the union of the evaluation steps; a curve is NaN where it
  // has no point.
  std::set<int64_t> steps;
  for (const MeanCurve& c : curves) steps.insert(c.env_steps.begin(), c.env_steps.end());
  std::vector<double> x(steps.begin(), steps.end());
  std::vector<Series> series;
  for (const MeanCurve& c : curves) {
    Series s{absl::StrCat(c.reward, " (", c.seeds, c.seeds == 1 ? " seed)" : " seeds)"), {}};
    for (int64_t step : steps) {
      auto it = std::find(c.env_steps.begin(), c.env_steps.end(), step);
      s.values.push_back(it == c.env_steps.end()
                             ? std::numeric_limits<double>::quiet_NaN()
                             : c.success_rate[static_cast<size_t>(it - c.env_steps.begin())]);
    }
    series.push_back(std::move(s));
  }
  std::vector<uchar> png;
  try {
    const int width = 900, height = 420;
    cv::Mat img(height, width, CV_8UC3, kWhite);
    PutText(img, title, {14, 24}, 0.6);
    DrawPanel(img, cv::Rect(0, 34, width, height - 40), "evaluation success rate, mean over seeds",
              "success", x, series, 0.0, 1.0, /*fixed_range=*/true);
    if (!cv::imencode(".png", img, png)) return absl::InternalError("cannot encode the PNG");
  } catch (const cv::Exception& e) {
    return absl::InternalError(absl::StrCat("cannot draw the learning curves: ", e.what()));
  }
  return WriteFileAtomic(png_path, std::string(png.begin(), png.end()));
}

absl::StatusOr<LearnerResult> RunLearner(const LearnerOptions& options,
                                         const RewardSourceFactory& make_source,
                                         const LearnerProgressCallback& progress) {
  RETURN_IF_ERROR(options.Validate());
  if (!make_source) return absl::InvalidArgumentError("no reward source factory");
  const Clock::time_point start = Clock::now();
  ASSIGN_OR_RETURN(SimTaskInfo task, FindSimTask(options.task));
  ASSIGN_OR_RETURN(std::unique_ptr<RewardSource> source, make_source());
  ASSIGN_OR_RETURN(std::unique_ptr<RewardSource> eval_source, make_source());
  if (source == nullptr || eval_source == nullptr) {
    return absl::InvalidArgumentError("the reward source factory returned no source");
  }
  // Rendering only for sources that read frames, with the cameras and size
  // they read.
  SimOptions sim = options.sim;
  if (source->needs_frames() || eval_source->needs_frames()) {
    if (!source->cameras().empty()) sim.cameras = source->cameras();
    if (source->frame_size() > 0) sim.image_size = source->frame_size();
  } else {
    sim.cameras.clear();
  }
  ASSIGN_OR_RETURN(std::unique_ptr<SimEnvironment> env, SimEnvironment::Create(options.task, sim));
  ASSIGN_OR_RETURN(std::unique_ptr<SimEnvironment> eval_env,
                   SimEnvironment::Create(options.task, sim));

  SacOptions sac_options = options.sac;
  sac_options.state_dim = static_cast<int>(task.state_names.size());
  sac_options.action_dim = 4;
  ASSIGN_OR_RETURN(std::unique_ptr<Sac> agent, Sac::Create(sac_options));
  const nlohmann::json fingerprint = Fingerprint(options, source->name());
  const std::string title =
      absl::StrCat("SAC on ", options.task, ", reward ", source->name(), ", seed ", options.sac.seed);

  LoopState state;
  state.rng.seed(options.sac.seed ^ 0x9e3779b97f4a7c15ULL);
  LearnerResult result;
  const std::string checkpoint_dir =
      options.out_dir.empty() ? "" : (fs::path(options.out_dir) / kCheckpointName).string();
  if (!options.out_dir.empty()) {
    std::error_code ec;
    fs::create_directories(options.out_dir, ec);
    if (ec) {
      return absl::InternalError(absl::StrCat("cannot create ", options.out_dir, ": ", ec.message()));
    }
    result.csv_path = (fs::path(options.out_dir) / kCsvName).string();
    result.png_path = (fs::path(options.out_dir) / kPngName).string();
    if (options.resume && Sac::HasSaved(checkpoint_dir)) {
      std::string saved;
      RETURN_IF_ERROR(agent->Load(checkpoint_dir, &saved));
      RETURN_IF_ERROR(ParseLoopState(saved, fingerprint, checkpoint_dir, &state));
      result.resumed_from = state.env_steps;
      LOG(INFO) << "resuming " << options.task << " from " << checkpoint_dir << " at step "
                << state.env_steps;
    }
  }
  auto wall = [&] { return state.wall_seconds_before + SecondsSince(start); };
  // The training episode in progress, if any, and its actions so far.
  bool in_episode = false;
  std::vector<std::array<double, 4>> episode_actions;
  auto save_checkpoint = [&]() -> absl::Status {
    state.last_checkpoint = state.env_steps;
    state.partial_actions =
        in_episode ? episode_actions : std::vector<std::array<double, 4>>{};
    return agent->Save(checkpoint_dir, /*with_replay=*/true,
                       SerializeLoopState(state, fingerprint, wall()));
  };

  const int64_t session_start_steps = state.env_steps;
  LossMeans losses;
  auto report = [&](bool evaluated) {
    if (!progress) return;
    LearnerProgress p;
    p.env_steps = state.env_steps;
    p.total_steps = options.total_steps;
    p.episodes = state.episodes;
    p.updates = agent->updates();
    p.elapsed_seconds = SecondsSince(start);
    const int64_t done = state.env_steps - session_start_steps;
    p.steps_per_second = p.elapsed_seconds > 0 ? done / p.elapsed_seconds : 0;
    p.eta_seconds = p.steps_per_second > 0
                        ? std::max<int64_t>(options.total_steps - state.env_steps, 0) /
                              p.steps_per_second
                        : kNaN;
    p.has_losses = losses.n > 0;
    p.losses = losses.Mean();
    p.evaluated = evaluated;
    if (!state.curve.empty()) p.latest_eval = state.curve.back();
    progress(p);
    losses = LossMeans();
  };
  auto evaluate = [&]() -> absl::Status {
    ASSIGN_OR_RETURN(LearningCurvePoint point, Evaluate(options, *eval_env, *eval_source, *agent));
    point.env_steps = state.env_steps;
    point.updates = agent->updates();
    point.episodes = state.episodes;
    point.train_return = MeanOf(state.recent_returns);
    point.wall_seconds = wall();
    state.curve.push_back(point);
    if (!options.out_dir.empty()) RETURN_IF_ERROR(WriteOutputs(options.out_dir, state.curve, title));
    report(/*evaluated=*/true);
    return absl::OkStatus();
  };

  if (state.curve.empty() || state.curve.back().env_steps != state.env_steps) {
    RETURN_IF_ERROR(evaluate());
  }
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  SimObservation obs;
  double episode_return = 0;
  if (!state.partial_actions.empty()) {
    // The episode the saved run stopped in: the same reset and actions give the
    // same states and frames (the suite is deterministic), hence the same rewards.
    const uint64_t seed = options.train_seed_base + static_cast<uint64_t>(state.episodes - 1);
    ASSIGN_OR_RETURN(obs, env->Reset(seed));
    RETURN_IF_ERROR(source->BeginEpisode(obs));
    for (const std::array<double, 4>& a : state.partial_actions) {
      ASSIGN_OR_RETURN(obs, env->Step(a));
      ASSIGN_OR_RETURN(StepReward reward, source->Step(obs));
      episode_return += reward.reward;
      // A saved episode is one in progress: its actions never reach its end.
      if (obs.done) {
        return absl::DataLossError(absl::StrCat("the checkpoint in ", checkpoint_dir,
                                                " replays an episode to its end"));
      }
    }
    episode_actions = std::move(state.partial_actions);
    state.partial_actions.clear();
    in_episode = true;
  }
  while (state.env_steps < options.total_steps) {
    if (!in_episode) {
      ASSIGN_OR_RETURN(obs, env->Reset(options.train_seed_base + static_cast<uint64_t>(state.episodes)));
      RETURN_IF_ERROR(source->BeginEpisode(obs));
      ++state.episodes;
      episode_return = 0;
      episode_actions.clear();
      in_episode = true;
    }
    std::vector<double> action(4);
    if (state.env_steps < options.random_steps) {
      for (double& a : action) a = uniform(state.rng);
    } else {
      ASSIGN_OR_RETURN(action, agent->Act(obs.state, /*deterministic=*/false));
    }
    episode_actions.push_back(ToAction(action));
    ASSIGN_OR_RETURN(SimObservation next, env->Step(episode_actions.back()));
    ASSIGN_OR_RETURN(StepReward reward, source->Step(next));
    episode_return += reward.reward;
    // An episode ends only at the time limit: never terminal for SAC.
    RETURN_IF_ERROR(agent->Observe(obs.state, action, reward.reward, next.state, /*terminal=*/false));
    ++state.env_steps;
    if (state.env_steps > options.random_steps &&
        agent->replay().size() >= options.sac.batch_size) {
      for (int k = 0; k < options.updates_per_step; ++k) {
        ASSIGN_OR_RETURN(SacLosses l, agent->Update());
        losses.Add(l);
      }
    }
    obs = std::move(next);
    if (obs.done) {
      in_episode = false;
      state.recent_returns.push_back(episode_return);
      if (static_cast<int>(state.recent_returns.size()) > kRecentEpisodes) {
        state.recent_returns.pop_front();
      }
    }
    const bool evaluate_now =
        state.env_steps % options.eval_every == 0 || state.env_steps == options.total_steps;
    if (evaluate_now) {
      RETURN_IF_ERROR(evaluate());
    } else if (state.env_steps % options.progress_every == 0) {
      report(/*evaluated=*/false);
    }
    if (!in_episode && options.checkpoint_every > 0 &&
        state.env_steps - state.last_checkpoint >= options.checkpoint_every &&
        state.env_steps < options.total_steps) {
      RETURN_IF_ERROR(save_checkpoint());
    }
  }
  if (options.checkpoint_every > 0 && state.last_checkpoint != state.env_steps) {
    RETURN_IF_ERROR(save_checkpoint());
  }
  result.curve = state.curve;
  result.wall_seconds = SecondsSince(start);
  return result;
}

}  // namespace reds::control
