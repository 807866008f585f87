// synthetic_push: a scripted 2-D pushing task rendered with OpenCV.
//
// World: the unit square, x to the right, y down. A gripper disc (blue) is
// moved by a scripted policy; a red block is pushed when the gripper touches
// it (disc-disc contact: the block is moved along the line of centres until
// the two are just touching); a green target square is fixed. Labels come
// from predicates of the state, like a simulator's:
//   2  gripper touching the block and the block within kOnTargetTol of target
//   1  gripper touching the block, or the block moved from where it started
//   0  otherwise.
// Success: the last kSuccessHoldSteps steps are all labelled 2.
#include "model/synthetic.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <utility>

#include <glog/logging.h>

#include "absl/strings/str_cat.h"
#include "model/status_macros.h"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

constexpr char kTaskName[] = "synthetic_push";
constexpr double kGripperRadius = 0.045;
constexpr double kBlockHalf = 0.06;  // the block is drawn as a square, collides as a disc
constexpr double kContact = kGripperRadius + kBlockHalf;
constexpr double kTouchTol = 0.012;   // touching: centre distance <= kContact + kTouchTol
constexpr double kOnTargetTol = 0.03;  // block centre within this of the target centre
constexpr double kDisplacedTol = 0.02;
constexpr double kTargetHalf = 0.075;
constexpr double kOrbitClearance = 0.04;
constexpr double kWorldLo = 0.03, kWorldHi = 0.97;
constexpr double kWristSpan = 0.4;  // world units seen by the wrist camera
constexpr int kSuccessHoldSteps = 8;
constexpr int kShift = 4;  // fixed-point bits for sub-pixel drawing
constexpr double kPi = 3.14159265358979323846;

struct Vec {
  double x = 0, y = 0;
};
Vec operator+(Vec a, Vec b) { return {a.x + b.x, a.y + b.y}; }
Vec operator-(Vec a, Vec b) { return {a.x - b.x, a.y - b.y}; }
Vec operator*(Vec a, double s) { return {a.x * s, a.y * s}; }
double Norm(Vec a) { return std::hypot(a.x, a.y); }
double Dist(Vec a, Vec b) { return Norm(a - b); }
Vec Normalized(Vec a) {
  double n = Norm(a);
  return n < 1e-12 ? Vec{1, 0} : a * (1.0 / n);
}
Vec Clamp(Vec p) {
  return {std::clamp(p.x, kWorldLo, kWorldHi), std::clamp(p.y, kWorldLo, kWorldHi)};
}
// Distance from p to the segment a-b.
double SegmentDist(Vec p, Vec a, Vec b) {
  Vec ab = b - a;
  double len2 = ab.x * ab.x + ab.y * ab.y;
  double s = len2 < 1e-12 ? 0 : std::clamp(((p - a).x * ab.x + (p - a).y * ab.y) / len2, 0.0, 1.0);
  return Dist(p, a + ab * s);
}

// Deterministic random numbers (own distributions: the standard library's are
// implementation-defined).
class Rng {
 public:
  explicit Rng(uint64_t seed) : gen_(seed) {}
  double Uniform(double lo, double hi) {
    return lo + (hi - lo) * static_cast<double>(gen_() >> 11) * 0x1.0p-53;
  }
  int Int(int lo, int hi) {  // inclusive
    return lo + static_cast<int>(gen_() % static_cast<uint64_t>(hi - lo + 1));
  }
  Vec Point(double margin) { return {Uniform(margin, 1 - margin), Uniform(margin, 1 - margin)}; }

 private:
  std::mt19937_64 gen_;
};

// Per-episode appearance.
struct Style {
  cv::Scalar background, edge, mark, target, target_border, block, block_border, gripper,
      gripper_border;
  std::vector<std::pair<Vec, double>> marks;  // static clutter on the table
};

Style MakeStyle(Rng& rng) {
  auto jitter = [&rng](double r, double g, double b, double amount) {
    return cv::Scalar(std::clamp(r + rng.Uniform(-amount, amount), 0.0, 255.0),
                      std::clamp(g + rng.Uniform(-amount, amount), 0.0, 255.0),
                      std::clamp(b + rng.Uniform(-amount, amount), 0.0, 255.0));
  };
  // Colours are R, G, B (frames are RGB).
  Style s;
  const double shade = rng.Uniform(-12, 12);
  s.background = jitter(200 + shade, 195 + shade, 180 + shade, 6);
  s.edge = jitter(90, 80, 70, 8);
  s.mark = s.background - cv::Scalar(18, 18, 18);
  s.target = jitter(120, 210, 120, 12);
  s.target_border = s.target - cv::Scalar(60, 80, 60);
  s.block = jitter(215, 35, 35, 15);
  s.block_border = s.block * 0.6;
  s.gripper = jitter(40, 80, 225, 15);
  s.gripper_border = s.gripper * 0.5;
  const int marks = rng.Int(0, 4);
  for (int i = 0; i < marks; ++i) s.marks.push_back({rng.Point(0.05), rng.Uniform(0.01, 0.03)});
  return s;
}

struct State {
  Vec gripper, block, target, block_start;
};

bool Touching(const State& s) { return Dist(s.gripper, s.block) <= kContact + kTouchTol; }
bool OnTarget(const State& s) { return Dist(s.block, s.target) <= kOnTargetTol; }
int Label(const State& s) {
  if (Touching(s) && OnTarget(s)) return 2;
  if (Touching(s) || Dist(s.block, s.block_start) > kDisplacedTol) return 1;
  return 0;
}

// The block is at `goal` (within the on-target tolerance) and held.
bool Delivered(const State& s, Vec goal) {
  return Touching(s) && Dist(s.block, goal) <= kOnTargetTol;
}

// Moves the gripper by `delta`; a block it overlaps is pushed out of it.
void MoveGripper(State& s, Vec delta) {
  s.gripper = Clamp(s.gripper + delta);
  if (Dist(s.gripper, s.block) < kContact) {
    s.block = Clamp(s.gripper + Normalized(s.block - s.gripper) * kContact);
    // A block stopped by the world edge stops the gripper too.
    if (Dist(s.gripper, s.block) < kContact) {
      s.gripper = Clamp(s.block + Normalized(s.gripper - s.block) * kContact);
    }
  }
}

// ------------------------------------------------------------- policies ----

// Where the gripper must be to push the block straight towards `goal`.
Vec ApproachPoint(const State& s, Vec goal) {
  return s.block - Normalized(goal - s.block) * kContact;
}

// One step towards the approach point for `goal`, orbiting around the block
// rather than bumping into it.
Vec ReachDelta(const State& s, Vec goal, double speed) {
  const Vec a = ApproachPoint(s, goal);
  const Vec to_a = a - s.gripper;
  const double dist_a = Norm(to_a);
  if (dist_a <= speed) return to_a;
  const Vec candidate = s.gripper + to_a * (speed / dist_a);
  const Vec rg = s.gripper - s.block, ra = a - s.block;
  const double angle_g = std::atan2(rg.y, rg.x), angle_a = std::atan2(ra.y, ra.x);
  double dtheta = std::remainder(angle_a - angle_g, 2 * kPi);
  if (std::abs(dtheta) > 0.35 && Dist(candidate, s.block) < kContact + kOrbitClearance) {
    const double radius = std::max(Norm(rg), kContact + kOrbitClearance);
    const double step = std::copysign(std::min(std::abs(dtheta), speed / radius), dtheta);
    const Vec next = s.block + Vec{std::cos(angle_g + step), std::sin(angle_g + step)} * radius;
    return next - s.gripper;
  }
  return to_a * (speed / dist_a);
}

// Expert pushing towards `goal`: realign when off the approach point,
// otherwise push (exactly onto the goal on the last step).
Vec PushDelta(const State& s, Vec goal, double speed) {
  if (Dist(s.gripper, ApproachPoint(s, goal)) > 0.01) return ReachDelta(s, goal, speed);
  const double remaining = Dist(s.block, goal);
  return Normalized(goal - s.block) * std::min(speed, remaining);
}

// Random walk with momentum.
class Wanderer {
 public:
  Wanderer(Rng& rng, double speed) : rng_(rng), speed_(speed) {}
  Vec Delta() {
    velocity_ = velocity_ * 0.7 +
                Vec{rng_.Uniform(-1, 1), rng_.Uniform(-1, 1)} * (0.6 * speed_);
    if (Norm(velocity_) > speed_) velocity_ = Normalized(velocity_) * speed_;
    return velocity_;
  }

 private:
  Rng& rng_;
  double speed_;
  Vec velocity_;
};

// ------------------------------------------------------------ rendering ----

cv::Point ToPixel(Vec p, Vec center, double span, int size) {
  const double scale = size / span;
  const double x = (p.x - center.x) * scale + size / 2.0;
  const double y = (p.y - center.y) * scale + size / 2.0;
  return cv::Point(static_cast<int>(std::lround(x * (1 << kShift))),
                   static_cast<int>(std::lround(y * (1 << kShift))));
}

void FillSquare(cv::Mat& img, Vec c, double half, const cv::Scalar& fill,
                const cv::Scalar& border, Vec center, double span, int size) {
  std::vector<cv::Point> pts = {ToPixel({c.x - half, c.y - half}, center, span, size),
                                ToPixel({c.x + half, c.y - half}, center, span, size),
                                ToPixel({c.x + half, c.y + half}, center, span, size),
                                ToPixel({c.x - half, c.y + half}, center, span, size)};
  cv::fillConvexPoly(img, pts, fill, cv::LINE_AA, kShift);
  cv::polylines(img, pts, true, border, 1, cv::LINE_AA, kShift);
}

// Renders the scene seen through a square window of `span` world units
// centred on `center`, as a (size x size) CV_8UC3 RGB image.
cv::Mat Render(const State& s, const Style& style, Vec center, double span, int size) {
  cv::Mat img(size, size, CV_8UC3, style.edge);
  const cv::Point lo = ToPixel({0, 0}, center, span, size);
  const cv::Point hi = ToPixel({1, 1}, center, span, size);
  cv::rectangle(img, lo, hi, style.background, cv::FILLED, cv::LINE_8, kShift);
  const double px = size / span;  // pixels per world unit
  for (const auto& [p, r] : style.marks) {
    cv::circle(img, ToPixel(p, center, span, size), static_cast<int>(r * px * (1 << kShift)),
               style.mark, cv::FILLED, cv::LINE_AA, kShift);
  }
  FillSquare(img, s.target, kTargetHalf, style.target, style.target_border, center, span, size);
  FillSquare(img, s.block, kBlockHalf, style.block, style.block_border, center, span, size);
  const cv::Point g = ToPixel(s.gripper, center, span, size);
  cv::circle(img, g, static_cast<int>(kGripperRadius * px * (1 << kShift)), style.gripper,
             cv::FILLED, cv::LINE_AA, kShift);
  cv::circle(img, g, static_cast<int>(kGripperRadius * px * (1 << kShift)), style.gripper_border,
             1, cv::LINE_AA, kShift);
  return img;
}

// ------------------------------------------------------------- episodes ----

enum class Perturbation { kNone, kStopEarly, kRandomMotion, kGoBack, kWrongPlace };

// Records the state (labels and frames) step by step.
class Recorder {
 public:
  Recorder(const SyntheticOptions& options, const Style& style)
      : options_(options), style_(style), frames_(options.two_cameras ? 2 : 1) {}

  void Record(const State& s) {
    labels_.push_back(Label(s));
    const int size = options_.frame_size;
    frames_[0].push_back(Render(s, style_, {0.5, 0.5}, 1.0, size));
    if (options_.two_cameras) frames_[1].push_back(Render(s, style_, s.gripper, kWristSpan, size));
  }
  int steps() const { return static_cast<int>(labels_.size()); }
  std::vector<int>& labels() { return labels_; }
  std::vector<std::vector<cv::Mat>>& frames() { return frames_; }

 private:
  const SyntheticOptions& options_;
  const Style& style_;
  std::vector<int> labels_;
  std::vector<std::vector<cv::Mat>> frames_;
};

}  // namespace

std::vector<std::string> SyntheticInstructions() {
  return {"a robot gripper reaching the red block.",
          "a robot gripper pushing the red block to the green target.",
          "a robot gripper holding the red block on the green target."};
}

SyntheticEpisode MakeSyntheticEpisode(const SyntheticOptions& raw_options, uint64_t seed) {
  SyntheticOptions options = raw_options;
  options.frame_size = std::max(8, options.frame_size);
  options.max_steps = std::max(1, options.max_steps);
  // Experts and suboptimal episodes of one seed share the layout.
  Rng rng(seed * 0x9E3779B97F4A7C15ULL + 0x2545F4914F6CDD1DULL);

  // Layout: block 0.25-0.45 from the target, gripper >= 0.25 from the block.
  State s;
  for (int attempt = 0; attempt < 1000; ++attempt) {
    s.target = rng.Point(0.15);
    s.block = rng.Point(0.18);
    s.gripper = rng.Point(0.08);
    const double bt = Dist(s.block, s.target);
    if (bt >= 0.25 && bt <= 0.45 && Dist(s.gripper, s.block) >= 0.25 &&
        Dist(s.gripper, s.target) >= 0.1) {
      break;
    }
  }
  s.block_start = s.block;
  const Style style = MakeStyle(rng);
  const int hold_steps = rng.Int(10, 14);
  // Speed so that an expert fits comfortably in max_steps.
  const double path = 1.4 * Dist(s.gripper, ApproachPoint(s, s.target)) + Dist(s.block, s.target);
  const int budget = std::max(4, options.max_steps - hold_steps - 6);
  const double speed = std::max(0.04, path / budget) * rng.Uniform(0.9, 1.1);

  // Which perturbation (drawn from a separate stream so the layout does not
  // depend on `suboptimal`).
  Rng prng(seed * 0xD1B54A32D192ED03ULL + 0x8CB92BA72F3D8DD7ULL);
  Perturbation kind = Perturbation::kNone;
  int stop_after = 0;          // kStopEarly: last subtask completed before stopping
  bool idle = false;           // kStopEarly: stay still instead of wandering
  int hold_before_back = 0;    // kGoBack
  Vec goal = s.target;         // where the policy pushes the block
  int length = options.max_steps;
  if (options.suboptimal) {
    kind = static_cast<Perturbation>(prng.Int(1, 4));
    length = prng.Int(std::max(1, options.max_steps * 2 / 3), options.max_steps);
    stop_after = prng.Int(0, 1);
    idle = stop_after == 0 && prng.Int(0, 1) == 1;
    hold_before_back = prng.Int(2, 5);
    if (kind == Perturbation::kWrongPlace) {
      // A goal far from the target whose straight path avoids it.
      Vec best = s.block;
      for (int attempt = 0; attempt < 200; ++attempt) {
        Vec g = prng.Point(0.15);
        if (Dist(g, s.target) >= 0.25 && Dist(g, s.block) >= 0.15 &&
            SegmentDist(s.target, s.block, g) > kOnTargetTol + 0.06) {
          best = g;
          break;
        }
      }
      goal = best;
    }
  }
  Wanderer wanderer(prng, speed);

  Recorder rec(options, style);
  // Expert phases: 0 reach/push to `goal`, 1 hold, then perturbation phases.
  enum class Phase { kPushing, kHolding, kWandering, kIdle, kPushingBack };
  Phase phase = kind == Perturbation::kRandomMotion ? Phase::kWandering : Phase::kPushing;
  int held = 0;
  Vec back_goal = s.target;
  while (true) {
    rec.Record(s);
    if (rec.steps() >= length) break;
    if (kind == Perturbation::kNone && phase == Phase::kHolding && held >= hold_steps) break;

    // Perturbation transitions.
    if (kind == Perturbation::kStopEarly && phase == Phase::kPushing) {
      const bool done = stop_after == 0 ? Touching(s) : Delivered(s, goal);
      if (done) phase = idle ? Phase::kIdle : Phase::kWandering;
    }
    if (kind == Perturbation::kGoBack && phase == Phase::kHolding && held >= hold_before_back) {
      // Push the block away from the target, to a point 0.25-0.4 from it.
      const double angle = prng.Uniform(0, 2 * kPi);
      const double r = prng.Uniform(0.25, 0.4);
      back_goal = Clamp(s.target + Vec{std::cos(angle), std::sin(angle)} * r);
      back_goal = {std::clamp(back_goal.x, 0.15, 0.85), std::clamp(back_goal.y, 0.15, 0.85)};
      phase = Phase::kPushingBack;
    }

    switch (phase) {
      case Phase::kPushing:
        MoveGripper(s, PushDelta(s, goal, speed));
        if (Delivered(s, goal) &&
            !(kind == Perturbation::kStopEarly && stop_after == 1)) {
          phase = Phase::kHolding;
        }
        break;
      case Phase::kHolding:
        ++held;
        break;
      case Phase::kWandering:
        MoveGripper(s, wanderer.Delta());
        break;
      case Phase::kIdle:
        break;
      case Phase::kPushingBack:
        if (Dist(s.block, back_goal) > 1e-6) {
          MoveGripper(s, PushDelta(s, back_goal, speed));
        } else {
          MoveGripper(s, wanderer.Delta());
        }
        break;
    }
  }

  SyntheticEpisode ep;
  EpisodeInfo& info = ep.info;
  info.task = kTaskName;
  info.instructions = SyntheticInstructions();
  info.cameras = options.two_cameras ? std::vector<std::string>{"front", "wrist"}
                                     : std::vector<std::string>{"front"};
  info.num_steps = rec.steps();
  info.height = options.frame_size;
  info.width = options.frame_size;
  info.labels = std::move(rec.labels());
  info.failed_from = -1;
  info.source = options.suboptimal ? EpisodeSource::kRollout : EpisodeSource::kExpert;
  info.success = info.num_steps >= kSuccessHoldSteps &&
                 std::all_of(info.labels.end() - kSuccessHoldSteps, info.labels.end(),
                             [](int l) { return l == 2; });
  ep.frames = std::move(rec.frames());
  return ep;
}

absl::Status WriteSyntheticDataset(const std::string& dir, const SyntheticOptions& options) {
  if (options.episodes < 0 || options.frame_size < 8 || options.max_steps < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("bad synthetic options: episodes = ", options.episodes, ", frame_size = ",
                     options.frame_size, " (>= 8), max_steps = ", options.max_steps, " (>= 1)"));
  }
  ASSIGN_OR_RETURN(std::unique_ptr<DatasetWriter> writer, DatasetWriter::Create(dir));
  for (int i = 0; i < options.episodes; ++i) {
    SyntheticEpisode ep = MakeSyntheticEpisode(options, options.seed + static_cast<uint64_t>(i));
    ASSIGN_OR_RETURN(std::string id, writer->Add(std::move(ep.info), ep.frames));
    VLOG(1) << "wrote synthetic episode " << id;
  }
  return absl::OkStatus();
}

}  // namespace reds
