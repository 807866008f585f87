// Scripted experts, perturbed (suboptimal) policies, unseen failures and
// episode recording.
#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include <glog/logging.h>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "model/status_macros.h"
#include "sim/internal/env_impl.h"
#include "sim/sim.h"

namespace reds {
namespace {

using Eigen::Vector2d;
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

// ---------------------------------------------------------------------------
// Failures that no training data has (SimPolicyKind::kUnseenFailure): the
// expert, perturbed in ways the suboptimal policy never is (docs/SIM.md,
// "Policies"). It reads the objects from the observation's state (by the
// names of SimTaskInfo::state_names) and the joint geometry from the model.

// Predicate tolerances of the articulated tasks (|q - goal| < tol; the specs
// in sim/internal/tasks.cc), and how the expert holds each handle.
struct ArticulatedTraits {
  double tol;
  // The hand can drive the joint both ways once it holds the handle (a hook
  // with slack on both sides, or a pinch); false for a bar pushed from one
  // side.
  bool reversible;
  // Joint units the hand must cross to drive the joint the other way (the
  // hook's play), added to its lead.
  double play;
  double max_lead;  // joint units the hand leads the handle by at most
};

ArticulatedTraits TraitsOf(const std::string& object) {
  if (object == "door") return {0.08, true, 0.0, 0.06};
  if (object == "drawer") return {0.02, true, 0.03, 0.03};
  return {0.02, false, 0.0, 0.03};  // window
}

int StateIndex(const SimTaskInfo& task, const std::string& name) {
  const auto it = std::find(task.state_names.begin(), task.state_names.end(), name);
  CHECK(it != task.state_names.end()) << task.name << " has no state entry " << name;
  return static_cast<int>(it - task.state_names.begin());
}

Vector3d At(const std::vector<double>& state, int index) {
  return Vector3d(state[index], state[index + 1], state[index + 2]);
}

// An expert that fails in one of four ways no training episode shows:
// `slip` (loses its hold part way and goes on as if it still held the object),
// `drop` (lets go of a lifted object or of the handle part way and waits
// above), `overshoot` (drives the object past its goal, the articulated ones
// back and forth through it), `late_stall` (stops just short of the last
// predicate). Which modes a task has depends on its object; the mode and its
// parameters are drawn from the seed and the task.
class UnseenFailurePolicy : public SimPolicy {
 public:
  enum class Mode { kSlip, kDrop, kOvershoot, kLateStall };
  enum class Family { kArticulated, kButton, kCube, kPeg };

  UnseenFailurePolicy(const SimEnvironment& env, uint64_t seed)
      : env_(env),
        task_(env.task()),
        rng_((seed ^ 0x9E3779B97F4A7C15ull) * 0xD1B54A32D192ED03ull + TaskSalt(env.task().name)),
        expert_(env.impl()->task->MakeExpert()) {
    const std::string& object = task_.object;
    std::vector<Mode> modes;
    if (object == "drawer" || object == "door" || object == "window") {
      family_ = Family::kArticulated;
      BindArticulated();
      modes = {Mode::kSlip, Mode::kDrop, Mode::kLateStall};
      if (OvershootRoom() >= traits_.tol + 0.01) modes.push_back(Mode::kOvershoot);
    } else if (object == "button") {
      family_ = Family::kButton;
      depth_ = StateIndex(task_, "button_depth");
      modes = {Mode::kSlip};
    } else if (object == "cube") {
      family_ = Family::kCube;
      cube_ = StateIndex(task_, "cube_x");
      target_ = StateIndex(task_, "target_x");
      modes = {Mode::kSlip, Mode::kDrop, Mode::kOvershoot, Mode::kLateStall};
    } else {
      CHECK_EQ(object, "peg") << "no unseen failures for task " << task_.name;
      family_ = Family::kPeg;
      peg_ = StateIndex(task_, "peg_x");
      bottom_ = StateIndex(task_, "peg_bottom_z");
      hole_ = StateIndex(task_, "hole_x");
      modes = {Mode::kSlip, Mode::kDrop, Mode::kLateStall};
    }
    mode_ = modes[rng_() % modes.size()];
    DrawParameters();
  }

  std::array<double, 4> Act(const SimObservation& obs) override {
    const Vector3d tcp = TcpOf(obs);
    if (obs.step == 0) Start(obs);
    if (perturbed_from_ < 0) {
      if (!Triggered(obs)) {
        Vector3d target;
        double grip = 0;
        expert_->Plan(env_.model(), env_.data(), &target, &grip);
        last_grip_ = grip;
        Remember(obs);
        return ToAction(target, SetpointOf(env_), grip);
      }
      perturbed_from_ = obs.step;
      tcp_at_ = tcp;
      setpoint_at_ = SetpointOf(env_);
      state_at_ = obs.state;
      if (family_ == Family::kArticulated) {
        ghost_q_ = obs.state[q_];
        previous_q_ = recent_q_.empty() ? ghost_q_ : recent_q_.back();
      }
      if (family_ == Family::kCube) ghost_ = At(obs.state, cube_);
    }
    return Perturbed(obs);
  }

  std::string mode() const override {
    switch (mode_) {
      case Mode::kSlip: return "slip";
      case Mode::kDrop: return "drop";
      case Mode::kOvershoot: return "overshoot";
      case Mode::kLateStall: return "late_stall";
    }
    return "unknown";
  }
  int perturbed_from() const override { return perturbed_from_; }

 private:
  void BindArticulated() {
    traits_ = TraitsOf(task_.object);
    joint_ = mj_name2id(env_.model(), mjOBJ_JOINT, task_.object.c_str());
    CHECK_GE(joint_, 0) << "the scene has no joint " << task_.object;
    hinge_ = env_.model()->jnt_type[joint_] == mjJNT_HINGE;
    lo_ = env_.model()->jnt_range[2 * joint_];
    hi_ = env_.model()->jnt_range[2 * joint_ + 1];
    q_ = StateIndex(task_, task_.object + "_q");
    goal_ = StateIndex(task_, "goal_q");
    // The policy is made right after Reset: the state is the reset state.
    std::vector<double> state;
    for (int k = 0; k < 4; ++k) state.push_back(0);
    env_.impl()->task->State(env_.model(), env_.data(), &state);
    goal_q_ = state[goal_];
    direction_ = goal_q_ > state[q_] ? 1.0 : -1.0;
  }

  // Joint units between the goal and the joint limit beyond it (less a margin).
  double OvershootRoom() const {
    return direction_ > 0 ? (hi_ - 0.004) - goal_q_ : goal_q_ - (lo_ + 0.004);
  }

  void DrawParameters() {
    switch (mode_) {
      case Mode::kSlip:
        // The grip opens partly: wide enough to let go of the peg, the cube,
        // the door bar; never a full opening.
        partial_grip_ = family_ == Family::kCube  ? Uniform(rng_, -0.6, -0.3)
                        : family_ == Family::kPeg ? Uniform(rng_, -0.3, 0.0)
                                                  : Uniform(rng_, -0.2, 0.4);
        fraction_ = Uniform(rng_, 0.25, 0.6);
        if (family_ == Family::kPeg) fraction_ = Uniform(rng_, 0.0, 0.6);
        if (family_ == Family::kButton) {
          threshold_ = Uniform(rng_, 0.002, 0.008);  // depth at which it slides off
          const double angle = Uniform(rng_, 0, 2 * M_PI);
          slide_ = Vector3d(std::cos(angle), std::sin(angle), 0) * Uniform(rng_, 0.045, 0.06);
        }
        break;
      case Mode::kDrop:
        // Mid-way (the suboptimal stop_retreat lets go at the grab or just
        // after it).
        fraction_ = Uniform(rng_, 0.4, 0.75);
        if (family_ == Family::kPeg) fraction_ = Uniform(rng_, 0.0, 0.7);
        break;
      case Mode::kOvershoot: {
        fraction_ = Uniform(rng_, 0.5, 0.8);
        if (family_ == Family::kCube) {
          beyond_ = Uniform(rng_, 0.06, 0.1);  // past the target (m; the tolerance is 0.03)
          break;
        }
        // Swings alternately beyond the goal and short of it, ending outside
        // the tolerance on either side.
        const int swings = traits_.reversible ? 1 + static_cast<int>(rng_() % 3) : 1;
        const double far = goal_q_ + direction_ * std::min(traits_.tol * Uniform(rng_, 1.4, 2.5),
                                                           OvershootRoom());
        const double near = goal_q_ - direction_ * traits_.tol * Uniform(rng_, 1.5, 2.5);
        for (int i = 0; i < swings; ++i) aims_.push_back(i % 2 == 0 ? far : near);
        break;
      }
      case Mode::kLateStall:
        // Stops this far outside the tolerance (joint units, m, m below the rim).
        if (family_ == Family::kArticulated) {
          fraction_ = Uniform(rng_, 0.2, 0.35);
          aims_.push_back(goal_q_ - direction_ * traits_.tol * Uniform(rng_, 1.25, 1.6));
        }
        if (family_ == Family::kCube) threshold_ = Uniform(rng_, 0.006, 0.015);
        if (family_ == Family::kPeg) threshold_ = Uniform(rng_, -0.012, 0.0);
        break;
    }
  }

  void Start(const SimObservation& obs) {
    start_state_ = obs.state;
    if (family_ == Family::kCube) {
      start_distance_ = (At(obs.state, cube_) - At(obs.state, target_)).head<2>().norm();
    }
  }

  void Remember(const SimObservation& obs) {
    if (family_ == Family::kArticulated) {
      recent_q_.push_back(obs.state[q_]);
      if (recent_q_.size() > 6) recent_q_.erase(recent_q_.begin());
    }
    if (family_ == Family::kPeg && obs.completed >= 2 && lift_offset_ < 0) {
      lift_offset_ = (At(obs.state, peg_) - At(obs.state, hole_)).head<2>().norm();
    }
  }

  // Share of the way to the goal covered so far, in [0, 1] (articulated and
  // cube: from the reset state; peg: of the carry, from where it was lifted).
  double Progress(const SimObservation& obs) const {
    const std::vector<double>& s = obs.state;
    switch (family_) {
      case Family::kArticulated:
        return std::clamp((s[q_] - start_state_[q_]) / (goal_q_ - start_state_[q_]), 0.0, 1.0);
      case Family::kCube: {
        const double d = (At(s, cube_) - At(s, target_)).head<2>().norm();
        return std::clamp(1.0 - d / std::max(start_distance_, 1e-6), 0.0, 1.0);
      }
      case Family::kPeg: {
        if (lift_offset_ <= 0) return 0.0;
        const double d = (At(s, peg_) - At(s, hole_)).head<2>().norm();
        return std::clamp(1.0 - d / lift_offset_, 0.0, 1.0);
      }
      case Family::kButton:
        return 0.0;
    }
    return 0.0;
  }

  bool Triggered(const SimObservation& obs) const {
    const std::vector<double>& s = obs.state;
    switch (family_) {
      case Family::kArticulated:
        if (obs.completed < 1) return false;
        return Progress(obs) >= fraction_;
      case Family::kCube:
        if (obs.completed < 1) return false;
        if (mode_ == Mode::kLateStall) {
          return (At(s, cube_) - At(s, target_)).head<2>().norm() < 0.03 + threshold_;
        }
        return Progress(obs) >= fraction_;
      case Family::kPeg: {
        if (obs.completed < 2) return false;
        const Vector3d peg = At(s, peg_), hole = At(s, hole_);
        if (mode_ == Mode::kLateStall) {
          return (peg - hole).head<2>().norm() < 0.006 && hole.z() - s[bottom_] >= threshold_;
        }
        // Well clear of the table (lifted 8 cm), some way along the carry, and
        // at least 11 cm before the hole: a peg let go of at carrying speed
        // flies on about 7 cm as it falls.
        return peg.z() > start_state_[peg_ + 2] + 0.08 &&
               (Progress(obs) >= fraction_ || (peg - hole).head<2>().norm() < 0.11);
      }
      case Family::kButton:
        return obs.completed >= 1 && s[depth_] >= threshold_;
    }
    return false;
  }

  // A point fixed to the articulated object's moving part: where `p`, seen at
  // joint value `q_ref`, is when the joint is at `q`.
  Vector3d PointAt(const Vector3d& p, double q_ref, double q) const {
    const mjData* d = env_.data();
    const Vector3d axis(d->xaxis[3 * joint_], d->xaxis[3 * joint_ + 1], d->xaxis[3 * joint_ + 2]);
    if (!hinge_) return p + axis * (q - q_ref);
    const Vector3d anchor(d->xanchor[3 * joint_], d->xanchor[3 * joint_ + 1],
                          d->xanchor[3 * joint_ + 2]);
    return anchor + Eigen::AngleAxisd(q - q_ref, axis.normalized()) * (p - anchor);
  }

  std::array<double, 4> Perturbed(const SimObservation& obs) {
    const Vector3d tcp = TcpOf(obs);
    const Vector3d setpoint = SetpointOf(env_);
    const std::vector<double>& s = obs.state;
    ++since_;
    switch (family_) {
      case Family::kArticulated: {
        const double q = s[q_];
        const double q_at = state_at_[q_];
        if (mode_ == Mode::kSlip) {
          // Rises off the handle and then goes on along the path the handle
          // would take, at the speed it had, to the goal; the object stays.
          double speed = 0;
          for (size_t i = 1; i < recent_q_.size(); ++i) {
            speed = std::max(speed, std::abs(recent_q_[i] - recent_q_[i - 1]));
          }
          speed = std::max(speed, hinge_ ? 0.02 : 0.003);
          if (tcp.z() > tcp_at_.z() + 0.06) {
            ghost_q_ += std::clamp(0.3 * (goal_q_ - ghost_q_), -speed, speed);
          }
          const Vector3d target = PointAt(tcp_at_, q_at, ghost_q_) + Vector3d(0, 0, 0.11);
          return ToAction(target, setpoint, partial_grip_);
        }
        if (mode_ == Mode::kDrop) {
          return ToAction(tcp_at_ + Vector3d(0, 0, 0.1), setpoint, -1.0);
        }
        // Overshoot and late stall: drive the joint to each aim in turn along
        // the handle's path (the expert's lead law), in closed loop, so that
        // an object coasting past the aim is brought back (where the hand
        // can push it back); on to the next aim once it settled, after a
        // pause; the last one is held to the end.
        // No new swing that the episode could end in the middle of.
        const int last = env_.options().max_steps - obs.step > 30
                             ? static_cast<int>(aims_.size()) - 1
                             : swing_;
        if (pause_ > 0) {
          --pause_;
          return ToAction(stay_, setpoint, last_grip_);
        }
        const double error = aims_[swing_] - q;
        // Once the hand stops, the object coasts on for about 3 steps' worth
        // of its speed (joint damping, the hook's play): the hand stops where
        // the object would come to rest at the aim.
        const double rest = q + 3.0 * (q - previous_q_);
        previous_q_ = q;
        const double deadband = 0.2 * traits_.tol;
        const double toward = error > 0 ? 1.0 : -1.0;
        // Settled once the object would rest at or past the aim; a bar pushed
        // from one side cannot be brought back.
        if ((aims_[swing_] - rest) * toward < deadband ||
            (!traits_.reversible && error * direction_ < 0)) {
          if (settled_ == 0) stay_ = tcp;
          if (++settled_ >= 3 && swing_ < last) {
            ++swing_;
            settled_ = 0;
            swing_steps_ = 0;
            pause_ = 4;
          }
          return ToAction(stay_, setpoint, last_grip_);
        }
        settled_ = 0;
        if (++swing_steps_ > 45 && swing_ < last) {
          ++swing_;
          swing_steps_ = 0;
        }
        double lead = std::clamp(0.4 * error, -traits_.max_lead, traits_.max_lead);
        // Against the way it pulled, a hook first crosses its play.
        if (error * direction_ < 0) lead -= direction_ * traits_.play;
        return ToAction(PointAt(tcp_at_, q_at, q + lead), setpoint, last_grip_);
      }
      case Family::kCube: {
        const Vector3d cube = At(s, cube_);
        const Vector3d target = At(s, target_);
        const Vector2d goal(target.x(), target.y());
        if (mode_ == Mode::kSlip) {
          // Opens partly, rises over the cube and goes on to the target as if
          // it still pushed the cube there (once the fingers are above it).
          Vector2d step = goal - ghost_.head<2>();
          if (step.norm() > kSimMaxStep) step *= kSimMaxStep / step.norm();
          if (tcp.z() > tcp_at_.z() + 0.04) ghost_.head<2>() += step;
          const Vector3d aim = ghost_ + (tcp_at_ - At(state_at_, cube_)) + Vector3d(0, 0, 0.05);
          return ToAction(aim, setpoint, partial_grip_);
        }
        if (mode_ == Mode::kDrop) {
          // Lifts the cube off the table, lets it fall from there and waits.
          const Vector3d up(tcp_at_.x(), tcp_at_.y(), 0.13);
          if (!released_ && (tcp.z() > 0.12 || since_ > 20)) released_ = true;
          return ToAction(up, setpoint, released_ ? -1.0 : last_grip_);
        }
        if (mode_ == Mode::kLateStall) return ToAction(tcp_at_, setpoint, last_grip_);
        // Overshoot: pushes on along the start-to-target direction past the
        // target, then holds the cube there.
        const Vector2d start(start_state_[cube_], start_state_[cube_ + 1]);
        const Vector2d beyond = goal + (goal - start).normalized() * beyond_;
        Vector2d step = beyond - cube.head<2>();
        if (step.norm() > 0.02) step *= 0.02 / step.norm();
        return ToAction(Vector3d(tcp.x() + step.x(), tcp.y() + step.y(), setpoint_at_.z()),
                        setpoint, last_grip_);
      }
      case Family::kPeg: {
        const Vector3d hole = At(s, hole_);
        if (mode_ == Mode::kSlip) {
          // The peg slips out of the partly opened fingers; the hand goes on
          // above the hole and down to where it would hold the inserted peg.
          const Vector3d offset = tcp_at_ - At(state_at_, peg_);
          const Vector2d xy = hole.head<2>() + offset.head<2>();
          const bool above = (tcp.head<2>() - xy).norm() < 0.006;
          if (above) lowering_ = true;
          const double z = lowering_ ? hole.z() + kInsertedTcpHeight : tcp_at_.z();
          return ToAction(Vector3d(xy.x(), xy.y(), z), setpoint, partial_grip_);
        }
        if (mode_ == Mode::kDrop) {
          return ToAction(tcp_at_ + Vector3d(0, 0, 0.05), setpoint, -1.0);
        }
        return ToAction(tcp_at_, setpoint, last_grip_);  // late stall, the peg at the rim
      }
      case Family::kButton: {
        // Slides off the edge of the cap while pressing on, and stays beside it.
        const Vector3d aim = tcp_at_ + slide_ + Vector3d(0, 0, -0.012);
        return ToAction(aim, setpoint, 1.0);
      }
    }
    return {0.0, 0.0, 0.0, last_grip_};
  }

  // TCP height above the rim with the peg held fully inserted (the expert's
  // lowest TCP: fingers just above the box walls).
  static constexpr double kInsertedTcpHeight = 0.03;

  const SimEnvironment& env_;
  const SimTaskInfo& task_;
  std::mt19937_64 rng_;
  std::unique_ptr<SimExpert> expert_;
  Family family_ = Family::kArticulated;
  Mode mode_ = Mode::kSlip;
  // State indices.
  int q_ = -1, goal_ = -1, depth_ = -1, cube_ = -1, target_ = -1, peg_ = -1, bottom_ = -1,
      hole_ = -1;
  // Articulated objects.
  ArticulatedTraits traits_{};
  int joint_ = -1;
  bool hinge_ = false;
  double lo_ = 0, hi_ = 0, goal_q_ = 0, direction_ = 1;
  std::vector<double> recent_q_;
  double ghost_q_ = 0;
  double previous_q_ = 0;  // joint value at the previous step
  std::vector<double> aims_;
  int swing_ = 0, swing_steps_ = 0, pause_ = 0, settled_ = 0;
  Vector3d stay_ = Vector3d::Zero();  // where the hand stays after a swing
  // Drawn parameters.
  double fraction_ = 0, threshold_ = 0, partial_grip_ = 0, beyond_ = 0;
  Vector3d slide_ = Vector3d::Zero();
  // Episode state.
  std::vector<double> start_state_, state_at_;
  double start_distance_ = 0;
  double lift_offset_ = -1;
  int perturbed_from_ = -1;
  int since_ = 0;
  double last_grip_ = 1.0;
  bool released_ = false, lowering_ = false;
  Vector3d tcp_at_ = Vector3d::Zero(), setpoint_at_ = Vector3d::Zero(), ghost_ = Vector3d::Zero();
};

}  // namespace

absl::StatusOr<SimPolicyKind> ParseSimPolicyKind(const std::string& name) {
  if (name == "expert") return SimPolicyKind::kExpert;
  if (name == "suboptimal") return SimPolicyKind::kSuboptimal;
  if (name == "unseen") return SimPolicyKind::kUnseenFailure;
  return absl::InvalidArgumentError(
      absl::StrCat("unknown policy '", name, "' (known: expert, suboptimal, unseen)"));
}

const char* SimPolicyKindName(SimPolicyKind kind) {
  switch (kind) {
    case SimPolicyKind::kExpert: return "expert";
    case SimPolicyKind::kSuboptimal: return "suboptimal";
    case SimPolicyKind::kUnseenFailure: return "unseen";
  }
  return "unknown";
}

std::unique_ptr<SimPolicy> MakeSimPolicy(const SimEnvironment& env, SimPolicyKind kind,
                                         uint64_t seed) {
  switch (kind) {
    case SimPolicyKind::kExpert: return std::make_unique<ExpertPolicy>(env);
    case SimPolicyKind::kSuboptimal: return std::make_unique<SuboptimalPolicy>(env, seed);
    case SimPolicyKind::kUnseenFailure: return std::make_unique<UnseenFailurePolicy>(env, seed);
  }
  LOG(FATAL) << "unknown policy kind " << static_cast<int>(kind);
  return nullptr;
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
