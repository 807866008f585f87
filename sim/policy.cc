// Scripted experts, perturbed (suboptimal) policies and episode recording.
#include <algorithm>
#include <cmath>

#include <glog/logging.h>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "model/status_macros.h"
#include "sim/internal/env_impl.h"
#include "sim/sim.h"

namespace reds {
namespace {

using Eigen::Vector3d;

// Proportional, per-axis saturated step towards `target` (dead-beat when the
// target is within one step).
std::array<double, 4> ToAction(const Vector3d& target, const Vector3d& tcp, double grip) {
  std::array<double, 4> a;
  for (int k = 0; k < 3; ++k) a[k] = std::clamp((target[k] - tcp[k]) / kSimMaxStep, -1.0, 1.0);
  a[3] = std::clamp(grip, -1.0, 1.0);
  return a;
}

Vector3d TcpOf(const SimObservation& obs) { return Vector3d(obs.state[0], obs.state[1], obs.state[2]); }

// Scripted policies steer the servo set-point (dead-beat, no oscillation
// from the servo lag); the TCP follows within a few millimetres.
Vector3d SetpointOf(const SimEnvironment& env) {
  return Setpoint(env.impl()->task->common(), env.data());
}

class ExpertPolicy : public SimPolicy {
 public:
  explicit ExpertPolicy(const SimEnvironment& env)
      : env_(env), expert_(env.impl()->task->MakeExpert()) {}

  std::array<double, 4> Act(const SimObservation& obs) override {
    Vector3d target;
    double grip = 0;
    expert_->Plan(env_.model(), env_.data(), &target, &grip);
    return ToAction(target, SetpointOf(env_), grip);
  }
  std::string mode() const override { return "expert"; }
  int perturbed_from() const override { return -1; }

 private:
  const SimEnvironment& env_;
  std::unique_ptr<SimExpert> expert_;
};

// Different tasks draw different failure modes for the same seed.
uint64_t TaskSalt(const std::string& task) {
  uint64_t h = 0x5851F42D4C957F2Dull;
  for (char c : task) h = (h ^ static_cast<unsigned char>(c)) * 1099511628211ull;
  return h;
}

// Correlated (Ornstein-Uhlenbeck) noise in [-inf, inf]^4.
class OuNoise {
 public:
  OuNoise(double sigma, double rho) : sigma_(sigma), rho_(rho) {}
  std::array<double, 4> Next(std::mt19937_64& rng) {
    const double innovation = sigma_ * std::sqrt(1.0 - rho_ * rho_);
    for (double& v : value_) v = rho_ * v + innovation * Normal(rng);
    return value_;
  }

 private:
  double sigma_, rho_;
  std::array<double, 4> value_ = {0, 0, 0, 0};
};

// An expert perturbed in one of five ways, drawn from the seed.
class SuboptimalPolicy : public SimPolicy {
 public:
  enum class Mode { kNoise, kStop, kBack, kWrongTarget, kRandom };

  SuboptimalPolicy(const SimEnvironment& env, uint64_t seed)
      : env_(env),
        rng_(seed * 0x2545F4914F6CDD1Dull + TaskSalt(env.task().name)),
        expert_(env.impl()->task->MakeExpert()),
        noise_(Uniform(rng_, 0.7, 1.2), 0.75),
        random_(1.0, 0.9) {
    const int predicates = env.impl()->task->num_predicates();
    mode_ = static_cast<Mode>(rng_() % 5);
    switch (mode_) {
      case Mode::kNoise:
        perturbed_from_ = 0;
        break;
      case Mode::kStop:
        threshold_ = static_cast<int>(rng_() % predicates);  // 0 .. predicates-1
        min_step_ = static_cast<int>(Uniform(rng_, 3, 35));
        retreat_ = rng_() % 2 == 0;
        break;
      case Mode::kBack:
        threshold_ = 1 + static_cast<int>(rng_() % predicates);  // 1 .. predicates
        wait_ = static_cast<int>(Uniform(rng_, 0, 12));
        break;
      case Mode::kWrongTarget:
        expert_->UseWrongGoal(rng_);
        perturbed_from_ = 0;
        break;
      case Mode::kRandom:
        // Random motion from the start or after the first subtask.
        threshold_ = rng_() % 2 == 0 ? 0 : 1;
        min_step_ = threshold_ == 0 ? 0 : 1;
        break;
    }
  }

  std::array<double, 4> Act(const SimObservation& obs) override {
    const Vector3d tcp = TcpOf(obs);
    if (obs.step == 0) start_ = tcp;
    Vector3d target;
    double grip = 0;
    switch (mode_) {
      case Mode::kNoise: {
        expert_->Plan(env_.model(), env_.data(), &target, &grip);
        std::array<double, 4> a = ToAction(target, SetpointOf(env_), grip);
        std::array<double, 4> n = noise_.Next(rng_);
        for (int k = 0; k < 4; ++k) a[k] = std::clamp(a[k] + n[k], -1.0, 1.0);
        return a;
      }
      case Mode::kStop: {
        if (perturbed_from_ < 0 && obs.completed >= threshold_ && obs.step >= min_step_) {
          perturbed_from_ = obs.step;
          hold_ = tcp;
          retreat_target_ = Vector3d(start_.x() + Uniform(rng_, -0.1, 0.1),
                                     start_.y() + Uniform(rng_, -0.05, 0.05), start_.z());
        }
        if (perturbed_from_ < 0) {
          expert_->Plan(env_.model(), env_.data(), &target, &grip);
          last_grip_ = grip;
          return ToAction(target, SetpointOf(env_), grip);
        }
        if (retreat_) {
          // Lift first, then go back towards the start, fingers open.
          Vector3d up(hold_.x(), hold_.y(), std::max(hold_.z() + 0.08, 0.15));
          if (!lifted_ && (tcp - up).norm() < 0.01) lifted_ = true;
          return ToAction(lifted_ ? retreat_target_ : up, SetpointOf(env_), -1.0);
        }
        return {0.0, 0.0, 0.0, last_grip_};
      }
      case Mode::kBack: {
        if (perturbed_from_ < 0) {
          if (obs.completed >= threshold_ && ++waited_ > wait_) {
            perturbed_from_ = obs.step;
            replay_ = static_cast<int>(history_.size()) - 1;
          } else {
            expert_->Plan(env_.model(), env_.data(), &target, &grip);
            history_.push_back(tcp);
            grips_.push_back(grip);
            return ToAction(target, SetpointOf(env_), grip);
          }
        }
        if (replay_ < 0) return ToAction(start_, SetpointOf(env_), -1.0);
        // Retrace the recorded path backwards, one recorded step per step.
        const int index = replay_;
        replay_ = std::max(replay_ - 1, -1);
        return ToAction(history_[index], SetpointOf(env_), grips_[index]);
      }
      case Mode::kWrongTarget:
        expert_->Plan(env_.model(), env_.data(), &target, &grip);
        return ToAction(target, SetpointOf(env_), grip);
      case Mode::kRandom: {
        if (perturbed_from_ < 0 && obs.completed >= threshold_ && obs.step >= min_step_) {
          perturbed_from_ = obs.step;
        }
        if (perturbed_from_ < 0) {
          expert_->Plan(env_.model(), env_.data(), &target, &grip);
          return ToAction(target, SetpointOf(env_), grip);
        }
        std::array<double, 4> a = random_.Next(rng_);
        if (Uniform(rng_, 0, 1) < 0.08) random_grip_ = -random_grip_;
        a[3] = random_grip_;
        for (double& v : a) v = std::clamp(v, -1.0, 1.0);
        return a;
      }
    }
    return {0, 0, 0, 0};
  }

  std::string mode() const override {
    switch (mode_) {
      case Mode::kNoise: return "noise";
      case Mode::kStop: return retreat_ ? "stop_retreat" : "stop";
      case Mode::kBack: return "back";
      case Mode::kWrongTarget: return "wrong_target";
      case Mode::kRandom: return "random";
    }
    return "unknown";
  }
  int perturbed_from() const override { return perturbed_from_; }

 private:
  const SimEnvironment& env_;
  std::mt19937_64 rng_;
  std::unique_ptr<SimExpert> expert_;
  OuNoise noise_;
  OuNoise random_;
  Mode mode_ = Mode::kNoise;
  int threshold_ = 0;
  int min_step_ = 0;
  int wait_ = 0;
  int waited_ = 0;
  bool retreat_ = false;
  bool lifted_ = false;
  int perturbed_from_ = -1;
  double last_grip_ = 1.0;
  double random_grip_ = 1.0;
  int replay_ = -1;
  Vector3d start_ = Vector3d::Zero();
  Vector3d hold_ = Vector3d::Zero();
  Vector3d retreat_target_ = Vector3d::Zero();
  std::vector<Vector3d> history_;
  std::vector<double> grips_;
};

}  // namespace

absl::StatusOr<SimPolicyKind> ParseSimPolicyKind(const std::string& name) {
  if (name == "expert") return SimPolicyKind::kExpert;
  if (name == "suboptimal") return SimPolicyKind::kSuboptimal;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown policy '", name, "' (known: expert, suboptimal)"));
}

const char* SimPolicyKindName(SimPolicyKind kind) {
  return kind == SimPolicyKind::kExpert ? "expert" : "suboptimal";
}

std::unique_ptr<SimPolicy> MakeSimPolicy(const SimEnvironment& env, SimPolicyKind kind,
                                         uint64_t seed) {
  if (kind == SimPolicyKind::kExpert) return std::make_unique<ExpertPolicy>(env);
  return std::make_unique<SuboptimalPolicy>(env, seed);
}

int SimFailedFrom(const std::vector<int>& labels, bool success, int perturbed_from) {
  if (success || labels.empty()) return -1;
  // The failure phase starts after the last progress, and not before the
  // perturbation began.
  const int steps = static_cast<int>(labels.size());
  int last_increase = -1;
  for (int t = 1; t < steps; ++t) {
    if (labels[t] > labels[t - 1]) last_increase = t;
  }
  return std::clamp(std::max(perturbed_from, last_increase + 1), 0, steps - 1);
}

absl::StatusOr<SimEpisode> RunSimEpisode(SimEnvironment& env, SimPolicyKind kind, uint64_t seed) {
  const SimOptions& options = env.options();
  const SimTaskInfo& task = env.task();
  const int m = task.num_subtasks();
  ASSIGN_OR_RETURN(SimObservation obs, env.Reset(seed));
  std::unique_ptr<SimPolicy> policy = MakeSimPolicy(env, kind, seed);
  SimEpisode episode;
  episode.frames.resize(options.cameras.size());
  auto record = [&](SimObservation& o) {
    for (size_t c = 0; c < o.frames.size(); ++c) episode.frames[c].push_back(std::move(o.frames[c]));
    episode.states.push_back(o.state);
    episode.honest_labels.push_back(o.subtask);
    episode.info.dense_reward.push_back(static_cast<float>(o.dense_reward));
  };
  int latched = 0;
  std::vector<int> labels;
  auto label = [&](const SimObservation& o) {
    latched = std::max(latched, std::min(o.completed, m - 1));
    labels.push_back(kind == SimPolicyKind::kExpert ? latched : o.subtask);
  };
  label(obs);
  record(obs);
  for (int t = 0; t < options.max_steps; ++t) {
    std::array<double, 4> action = policy->Act(obs);
    episode.actions.push_back(action);
    ASSIGN_OR_RETURN(obs, env.Step(action));
    label(obs);
    record(obs);
  }
  EpisodeInfo& info = episode.info;
  info.task = task.name;
  info.instructions = task.instructions;
  info.cameras = options.cameras;
  info.num_steps = static_cast<int>(labels.size());
  info.height = options.image_size;
  info.width = options.image_size;
  info.labels = labels;
  info.success = obs.success;
  info.source = kind == SimPolicyKind::kExpert ? EpisodeSource::kExpert : EpisodeSource::kRollout;
  info.failed_from = SimFailedFrom(labels, info.success, policy->perturbed_from());
  episode.mode = policy->mode();
  return episode;
}

}  // namespace reds
