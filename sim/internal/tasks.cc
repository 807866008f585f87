#include "sim/internal/tasks.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "model/status_macros.h"
#include "sim/internal/scene.h"

namespace reds {

double Uniform(std::mt19937_64& rng, double lo, double hi) {
  const double u = static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);  // [0, 1)
  return lo + (hi - lo) * u;
}

double Normal(std::mt19937_64& rng) {
  // Box-Muller; independent of the standard library's distributions.
  double u1 = Uniform(rng, 1e-12, 1.0);
  double u2 = Uniform(rng, 0.0, 1.0);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

namespace {

using Eigen::Vector2d;
using Eigen::Vector3d;

const char* TypeName(int type) {
  switch (type) {
    case mjOBJ_BODY: return "body";
    case mjOBJ_JOINT: return "joint";
    case mjOBJ_SITE: return "site";
    case mjOBJ_GEOM: return "geom";
    case mjOBJ_ACTUATOR: return "actuator";
    case mjOBJ_CAMERA: return "camera";
    default: return "object";
  }
}

absl::StatusOr<int> FindId(const mjModel* m, int type, const std::string& name) {
  int id = mj_name2id(m, type, name.c_str());
  if (id < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("the scene has no ", TypeName(type), " named '", name, "'"));
  }
  return id;
}

absl::StatusOr<int> FindMocap(const mjModel* m, const std::string& body) {
  ASSIGN_OR_RETURN(int id, FindId(m, mjOBJ_BODY, body));
  int mocap = m->body_mocapid[id];
  if (mocap < 0) {
    return absl::InvalidArgumentError(absl::StrCat("body '", body, "' must be a mocap body"));
  }
  return mocap;
}

absl::StatusOr<int> FindQpos(const mjModel* m, const std::string& joint, int type) {
  ASSIGN_OR_RETURN(int id, FindId(m, mjOBJ_JOINT, joint));
  if (m->jnt_type[id] != type) {
    return absl::InvalidArgumentError(absl::StrCat("joint '", joint, "' has the wrong type"));
  }
  return m->jnt_qposadr[id];
}

Vector3d SitePos(const mjData* d, int site) {
  return Vector3d(d->site_xpos[3 * site], d->site_xpos[3 * site + 1], d->site_xpos[3 * site + 2]);
}

Vector3d BodyPos(const mjData* d, int body) {
  return Vector3d(d->xpos[3 * body], d->xpos[3 * body + 1], d->xpos[3 * body + 2]);
}

void SetMocap(mjData* d, int mocap, const Vector3d& p) {
  for (int k = 0; k < 3; ++k) d->mocap_pos[3 * mocap + k] = p[k];
}

bool Near(const Vector3d& a, const Vector3d& b, double tol) { return (a - b).norm() < tol; }

// A uniformly random unit vector in the xy plane.
Vector2d RandomDirection(std::mt19937_64& rng) {
  double angle = Uniform(rng, 0, 2 * M_PI);
  return Vector2d(std::cos(angle), std::sin(angle));
}

constexpr double kReachTol = 0.008;  // waypoint reached (m)

// Building blocks of the staged dense rewards (docs/SIM.md, "Dense reward").
// Each task's reward is Completed() plus a progress term in [0, 1] for the
// ongoing subtask, chosen so that it meets the next stage's value where the
// predicate switches (continuous for an expert, except small steps up).

// Length scale of the reach terms (m): 0.2 leaves a few percent of progress
// at the usual start distance of 0.3-0.45 m.
constexpr double kReachScale = 0.2;

// 1 when `excess` (distance beyond a predicate's radius) is <= 0, falling
// smoothly towards 0 with distance.
double Closeness(double excess, double scale = kReachScale) {
  return 1.0 - std::tanh(std::max(excess, 0.0) / scale);
}

// How much of the way from `from` to `to` the value `x` has covered, clamped
// to [0, 1] (1 for an empty way).
double Fraction(double x, double from, double to) {
  const double way = to - from;
  if (std::abs(way) < 1e-9) return 1.0;
  return std::clamp((x - from) / way, 0.0, 1.0);
}

// Stage index plus in-stage progress.
double Staged(int stage, double progress) {
  return static_cast<double>(stage) + std::clamp(progress, 0.0, 1.0);
}

// ----------------------------------------------------------------------------
// Articulated objects: drawer (slide), door (hinge), window (slide).

struct ArticulatedSpec {
  std::string base_body, joint, site;
  int joint_type = mjJNT_SLIDE;
  double init_lo = 0, init_hi = 0;  // initial joint value
  double goal_lo = 0, goal_hi = 0;  // goal joint value (predicate centre)
  double tol = 0.02;                // |q - goal| < tol
  double aim_margin = 0.005;        // the expert aims this far inside the joint range
  Vector3d approach_offset = Vector3d::Zero();  // TCP approach point - handle site (world)
  double slack = 0.0;      // joint units the TCP leads the handle before contact
  double max_lead = 0.15;  // joint units the TCP may lead beyond contact
  double grab_radius = 0.03;
  bool pinch = false;      // grasp the handle bar between the fingers (else hook it)
  double above_z = 0.2;    // TCP height when flying to the approach point
  double base_x_lo = 0, base_x_hi = 0, base_y_lo = 0, base_y_hi = 0;
};

class ArticulatedTask : public CopyableTask<ArticulatedTask> {
 public:
  ArticulatedTask(SimTaskInfo info, ArticulatedSpec spec)
      : CopyableTask(std::move(info)), spec_(std::move(spec)) {}

  absl::Status BindTask(const mjModel* m) override {
    ASSIGN_OR_RETURN(base_mocap_, FindMocap(m, spec_.base_body));
    ASSIGN_OR_RETURN(joint_, FindId(m, mjOBJ_JOINT, spec_.joint));
    ASSIGN_OR_RETURN(qpos_, FindQpos(m, spec_.joint, spec_.joint_type));
    ASSIGN_OR_RETURN(site_, FindId(m, mjOBJ_SITE, spec_.site));
    lo_ = m->jnt_range[2 * joint_];
    hi_ = m->jnt_range[2 * joint_ + 1];
    return absl::OkStatus();
  }

  void Reset(std::mt19937_64& rng, const mjModel* m, mjData* d) override {
    Vector3d base(Uniform(rng, spec_.base_x_lo, spec_.base_x_hi),
                  Uniform(rng, spec_.base_y_lo, spec_.base_y_hi), 0.0);
    SetMocap(d, base_mocap_, base);
    d->qpos[qpos_] = Uniform(rng, spec_.init_lo, spec_.init_hi);
    goal_ = Uniform(rng, spec_.goal_lo, spec_.goal_hi);
    init_ = d->qpos[qpos_];
    // The target marker shows where the handle is at the goal.
    mj_kinematics(m, d);
    SetMocap(d, common_.target_mocap, HandleAt(d, goal_));
  }

  int Completed(const mjModel* m, const mjData* d) const override {
    const double q = d->qpos[qpos_];
    bool grabbed = Near(Tcp(common_, d), Approach(d, q), spec_.grab_radius);
    if (!grabbed) return 0;
    return std::abs(q - goal_) < spec_.tol ? 2 : 1;
  }
  int num_predicates() const override { return 2; }

  // Reach the approach point, bring the joint from its start distance to the
  // goal down to the goal tolerance, then the closeness of the joint to the
  // goal.
  double DenseReward(const mjModel* m, const mjData* d) const override {
    const int stage = Completed(m, d);
    const double q = d->qpos[qpos_];
    if (stage == 0) {
      const double distance = (Tcp(common_, d) - Approach(d, q)).norm();
      return Staged(0, Closeness(distance - spec_.grab_radius));
    }
    if (stage == 1) {
      // Distance-based, so that overshooting the goal lowers it too.
      return Staged(1, Fraction(std::abs(q - goal_), std::abs(init_ - goal_), spec_.tol));
    }
    return Staged(2, 1.0 - std::abs(q - goal_) / spec_.tol);
  }

  void State(const mjModel* m, const mjData* d, std::vector<double>* state) const override {
    state->push_back(d->qpos[qpos_]);
    Vector3d handle = SitePos(d, site_);
    state->insert(state->end(), handle.data(), handle.data() + 3);
    state->push_back(goal_);
  }

  std::unique_ptr<SimExpert> MakeExpert() const override;

  // World position of the handle site if the joint were at `q` (the rest of
  // the state unchanged).
  Vector3d HandleAt(const mjData* d, double q) const {
    const Vector3d p = SitePos(d, site_);
    const double dq = q - d->qpos[qpos_];
    Vector3d axis(d->xaxis[3 * joint_], d->xaxis[3 * joint_ + 1], d->xaxis[3 * joint_ + 2]);
    if (spec_.joint_type == mjJNT_SLIDE) return p + axis * dq;
    Vector3d anchor(d->xanchor[3 * joint_], d->xanchor[3 * joint_ + 1],
                    d->xanchor[3 * joint_ + 2]);
    return anchor + Eigen::AngleAxisd(dq, axis.normalized()) * (p - anchor);
  }
  Vector3d Approach(const mjData* d, double q) const {
    return HandleAt(d, q) + spec_.approach_offset;
  }
  double q(const mjData* d) const { return d->qpos[qpos_]; }
  double goal() const { return goal_; }
  double init() const { return init_; }
  double lo() const { return lo_; }
  double hi() const { return hi_; }
  const ArticulatedSpec& spec() const { return spec_; }

 private:
  ArticulatedSpec spec_;
  int base_mocap_ = -1, joint_ = -1, qpos_ = -1, site_ = -1;
  double lo_ = 0, hi_ = 0;
  double goal_ = 0, init_ = 0;
};

// Flies above the approach point, descends onto it, then drags/pushes the
// handle along its path (closed loop on the joint value) and holds it there.
class ArticulatedExpert : public SimExpert {
 public:
  explicit ArticulatedExpert(const ArticulatedTask* task)
      : task_(task), aim_(std::clamp(task->goal(), task->lo() + task->spec().aim_margin,
                                     task->hi() - task->spec().aim_margin)) {}

  void Plan(const mjModel* m, const mjData* d, Vector3d* target, double* grip) override {
    const ArticulatedSpec& spec = task_->spec();
    const Vector3d tcp = Tcp(task_->common(), d);
    const double q = task_->q(d);
    // Closed fingers hook the handle; for a pinch they open around it first.
    *grip = spec.pinch && phase_ < 2 ? -1.0 : 1.0;
    if (phase_ == 0) {
      Vector3d approach = task_->Approach(d, q);
      *target = Vector3d(approach.x(), approach.y(), std::max(spec.above_z, approach.z() + 0.05));
      if (Near(tcp, *target, kReachTol)) phase_ = 1;
      return;
    }
    if (phase_ == 1) {
      *target = task_->Approach(d, q);
      if (Near(tcp, *target, 0.005)) phase_ = spec.pinch ? 2 : 3;
      return;
    }
    if (phase_ == 2) {  // close the fingers on the bar
      *target = task_->Approach(d, q);
      if (++wait_ >= 8) phase_ = 3;
      return;
    }
    const double direction = task_->goal() > task_->init() ? 1.0 : -1.0;
    // Lead the handle by a fraction of the remaining way, so that the object
    // slows down near the goal instead of coasting past it.
    const double step = std::clamp(0.4 * (aim_ - q), -spec.max_lead, spec.max_lead);
    *target = task_->Approach(d, q + step + direction * spec.slack);
  }

  void UseWrongGoal(std::mt19937_64& rng) override {
    // Stop part way (30-60% of the way from the start to the goal).
    aim_ = task_->init() + (task_->goal() - task_->init()) * Uniform(rng, 0.3, 0.6);
  }

 private:
  const ArticulatedTask* task_;
  double aim_;
  int phase_ = 0;
  int wait_ = 0;
};

std::unique_ptr<SimExpert> ArticulatedTask::MakeExpert() const {
  return std::make_unique<ArticulatedExpert>(this);
}

ArticulatedSpec DrawerSpec(bool open) {
  ArticulatedSpec s;
  s.base_body = "drawer_base";
  s.joint = "drawer";
  s.site = "drawer_hook";
  s.joint_type = mjJNT_SLIDE;
  if (open) {
    s.init_lo = 0.0, s.init_hi = 0.01;
    s.goal_lo = 0.09, s.goal_hi = 0.14;
    s.slack = (scene::kDrawerHookY - scene::kDrawerBarInnerY) - scene::kFingerHalfY + 0.001;
  } else {
    s.init_lo = 0.1, s.init_hi = 0.15;
    s.goal_lo = 0.0, s.goal_hi = 0.0;
    s.slack = (scene::kDrawerFrontY - scene::kDrawerHookY) - scene::kFingerHalfY + 0.001;
  }
  s.tol = 0.02;
  s.aim_margin = 0.004;
  s.grab_radius = 0.03;
  s.above_z = 0.15;
  s.base_x_lo = -0.15, s.base_x_hi = 0.15, s.base_y_lo = 0.16, s.base_y_hi = 0.24;
  return s;
}

ArticulatedSpec DoorSpec(bool open) {
  ArticulatedSpec s;
  s.base_body = "door_base";
  s.joint = "door";
  s.site = "door_handle";
  s.joint_type = mjJNT_HINGE;
  s.pinch = true;
  if (open) {
    s.init_lo = 0.0, s.init_hi = 0.05;
    s.goal_lo = 0.9, s.goal_hi = 1.3;
  } else {
    s.init_lo = 0.9, s.init_hi = 1.3;
    s.goal_lo = 0.0, s.goal_hi = 0.0;
  }
  s.slack = 0.0;  // the bar is held between the fingers
  // Small leads keep the chord the TCP moves along close to the handle's arc
  // (a long chord cuts inside the arc and slips off the bar).
  s.max_lead = 0.06;
  s.tol = 0.08;
  s.aim_margin = 0.02;
  s.grab_radius = 0.03;
  s.above_z = 0.22;
  s.base_x_lo = -0.2, s.base_x_hi = -0.05, s.base_y_lo = 0.14, s.base_y_hi = 0.22;
  return s;
}

ArticulatedSpec WindowSpec(bool open) {
  ArticulatedSpec s;
  s.base_body = "window_base";
  s.joint = "window";
  s.site = "window_handle";
  s.joint_type = mjJNT_SLIDE;
  const double side = 0.03;  // the TCP waits this far beside the handle bar
  const double contact = scene::kWindowBarRadius + scene::kFingerHalfX + 0.006;
  if (open) {
    s.init_lo = -0.005, s.init_hi = 0.0;
    s.goal_lo = -0.17, s.goal_hi = -0.11;
    s.approach_offset = Vector3d(side, 0, 0);  // pushes the bar to the left
  } else {
    s.init_lo = -0.18, s.init_hi = -0.1;
    s.goal_lo = 0.0, s.goal_hi = 0.0;
    s.approach_offset = Vector3d(-side, 0, 0);  // pushes the bar to the right
  }
  s.slack = side - contact + 0.001;
  s.tol = 0.02;
  s.aim_margin = 0.004;
  s.grab_radius = 0.035;
  s.above_z = 0.2;
  s.base_x_lo = -0.08, s.base_x_hi = 0.08, s.base_y_lo = 0.2, s.base_y_hi = 0.26;
  return s;
}

// ----------------------------------------------------------------------------
// Button press (2 subtasks, no hold).

class ButtonTask : public CopyableTask<ButtonTask> {
 public:
  explicit ButtonTask(SimTaskInfo info) : CopyableTask(std::move(info)) {}

  absl::Status BindTask(const mjModel* m) override {
    ASSIGN_OR_RETURN(base_mocap_, FindMocap(m, "button_base"));
    ASSIGN_OR_RETURN(qpos_, FindQpos(m, "button", mjJNT_SLIDE));
    ASSIGN_OR_RETURN(site_, FindId(m, mjOBJ_SITE, "button_top"));
    return absl::OkStatus();
  }

  void Reset(std::mt19937_64& rng, const mjModel* m, mjData* d) override {
    Vector3d base(Uniform(rng, -0.15, 0.15), Uniform(rng, 0.0, 0.18), 0.0);
    SetMocap(d, base_mocap_, base);
    SetMocap(d, common_.target_mocap, Vector3d(0, 0, -0.5));  // unused: under the table
    mj_kinematics(m, d);
    rest_top_ = SitePos(d, site_);
  }

  double Depth(const mjData* d) const { return -d->qpos[qpos_]; }
  Vector3d RestTop() const { return rest_top_; }
  Vector3d Top(const mjData* d) const { return SitePos(d, site_); }

  int Completed(const mjModel* m, const mjData* d) const override {
    if (Depth(d) > kPressedDepth) return 2;
    const Vector3d tcp = Tcp(common_, d);
    const bool above = (tcp.head<2>() - rest_top_.head<2>()).norm() < 0.02 &&
                       tcp.z() < rest_top_.z() + scene::kFingerHalfZ + 0.02;
    return above ? 1 : 0;
  }
  int num_predicates() const override { return 2; }

  // Reach the region above the button top (the first predicate), then press
  // it the predicate's depth; 2 once pressed.
  double DenseReward(const mjModel* m, const mjData* d) const override {
    const int stage = Completed(m, d);
    if (stage == 0) {
      const Vector3d tcp = Tcp(common_, d);
      const double side = (tcp.head<2>() - rest_top_.head<2>()).norm() - 0.02;
      const double high = tcp.z() - (rest_top_.z() + scene::kFingerHalfZ + 0.02);
      const double excess = std::hypot(std::max(side, 0.0), std::max(high, 0.0));
      return Staged(0, Closeness(excess));
    }
    if (stage == 1) return Staged(1, Fraction(Depth(d), 0.0, kPressedDepth));
    return 2.0;
  }

  void State(const mjModel* m, const mjData* d, std::vector<double>* state) const override {
    state->push_back(Depth(d));
    Vector3d top = Top(d);
    state->insert(state->end(), top.data(), top.data() + 3);
  }

  std::unique_ptr<SimExpert> MakeExpert() const override;

 private:
  static constexpr double kPressedDepth = 0.015;
  int base_mocap_ = -1, qpos_ = -1, site_ = -1;
  Vector3d rest_top_ = Vector3d::Zero();
};

class ButtonExpert : public SimExpert {
 public:
  explicit ButtonExpert(const ButtonTask* task) : task_(task) {}

  void Plan(const mjModel* m, const mjData* d, Vector3d* target, double* grip) override {
    const Vector3d tcp = Tcp(task_->common(), d);
    const Vector3d top = task_->RestTop() + offset_;
    *grip = 1.0;
    const double touch_z = top.z() + scene::kFingerHalfZ + 0.002;
    if (phase_ == 0) {
      *target = Vector3d(top.x(), top.y(), touch_z + 0.07);
      if (Near(tcp, *target, kReachTol)) phase_ = 1;
      return;
    }
    if (phase_ == 1) {
      *target = Vector3d(top.x(), top.y(), touch_z);
      if (Near(tcp, *target, 0.004)) phase_ = 2;
      return;
    }
    *target = Vector3d(top.x(), top.y(), touch_z - depth_);
  }

  void UseWrongGoal(std::mt19937_64& rng) override {
    if (rng() % 2 == 0) {
      depth_ = Uniform(rng, 0.004, 0.01);  // presses too softly
    } else {
      Vector2d dir = RandomDirection(rng);  // presses beside the button
      offset_ = Vector3d(dir.x(), dir.y(), 0) * Uniform(rng, 0.035, 0.05);
    }
  }

 private:
  const ButtonTask* task_;
  int phase_ = 0;
  double depth_ = 0.026;  // beyond the 0.02 travel: the end stop holds the button
  Vector3d offset_ = Vector3d::Zero();
};

std::unique_ptr<SimExpert> ButtonTask::MakeExpert() const {
  return std::make_unique<ButtonExpert>(this);
}

// ----------------------------------------------------------------------------
// Push the cube onto the target.

class PushTask : public CopyableTask<PushTask> {
 public:
  explicit PushTask(SimTaskInfo info) : CopyableTask(std::move(info)) {}

  absl::Status BindTask(const mjModel* m) override {
    ASSIGN_OR_RETURN(body_, FindId(m, mjOBJ_BODY, "cube"));
    ASSIGN_OR_RETURN(qpos_, FindQpos(m, "cube", mjJNT_FREE));
    return absl::OkStatus();
  }

  void Reset(std::mt19937_64& rng, const mjModel* m, mjData* d) override {
    Vector2d cube(Uniform(rng, -0.12, 0.12), Uniform(rng, -0.06, 0.04));
    Vector2d goal;
    do {
      goal = Vector2d(Uniform(rng, -0.2, 0.2), Uniform(rng, 0.1, 0.22));
    } while ((goal - cube).norm() < 0.12);
    double yaw = Uniform(rng, -0.3, 0.3);
    double* q = d->qpos + qpos_;
    q[0] = cube.x(), q[1] = cube.y(), q[2] = scene::kCubeHalf;
    q[3] = std::cos(yaw / 2), q[4] = 0, q[5] = 0, q[6] = std::sin(yaw / 2);
    goal_ = goal;
    start_distance_ = (goal - cube).norm();
    SetMocap(d, common_.target_mocap, Vector3d(goal.x(), goal.y(), 0.004));
  }

  Vector3d Cube(const mjData* d) const { return BodyPos(d, body_); }
  Vector2d goal() const { return goal_; }

  int Completed(const mjModel* m, const mjData* d) const override {
    const Vector3d cube = Cube(d);
    if (!Near(Tcp(common_, d), cube, kGrabRadius)) return 0;
    return (cube.head<2>() - goal_).norm() < kGoalTol ? 2 : 1;
  }
  int num_predicates() const override { return 2; }

  // Reach the cube, slide it from its start distance to the edge of the goal
  // tolerance, then the closeness of the cube to the goal.
  double DenseReward(const mjModel* m, const mjData* d) const override {
    const int stage = Completed(m, d);
    const Vector3d cube = Cube(d);
    const double to_goal = (cube.head<2>() - goal_).norm();
    if (stage == 0) {
      return Staged(0, Closeness((Tcp(common_, d) - cube).norm() - kGrabRadius));
    }
    if (stage == 1) return Staged(1, Fraction(to_goal, start_distance_, kGoalTol));
    return Staged(2, 1.0 - to_goal / kGoalTol);
  }

  void State(const mjModel* m, const mjData* d, std::vector<double>* state) const override {
    Vector3d cube = Cube(d);
    state->insert(state->end(), cube.data(), cube.data() + 3);
    state->push_back(goal_.x());
    state->push_back(goal_.y());
  }

  std::unique_ptr<SimExpert> MakeExpert() const override;

 private:
  static constexpr double kGrabRadius = 0.05;  // TCP to cube centre
  static constexpr double kGoalTol = 0.03;     // cube to goal (xy)
  int body_ = -1, qpos_ = -1;
  Vector2d goal_ = Vector2d::Zero();
  double start_distance_ = 0;  // cube to goal (xy) at Reset
};

class PushExpert : public SimExpert {
 public:
  explicit PushExpert(const PushTask* task) : task_(task), goal_(task->goal()) {}

  // Grabs the cube between the fingers and slides it along the table onto
  // the goal (closed loop on the cube position), then stays there.
  void Plan(const mjModel* m, const mjData* d, Vector3d* target, double* grip) override {
    constexpr double kPushZ = 0.03;
    const Vector3d tcp = Tcp(task_->common(), d);
    const Vector2d cube = task_->Cube(d).head<2>();
    const Vector2d error = goal_ - cube;
    switch (phase_) {
      case 0:  // above the cube, fingers open
        *grip = -1;
        *target = Vector3d(cube.x(), cube.y(), 0.09);
        if (Near(tcp, *target, kReachTol)) phase_ = 1;
        return;
      case 1:  // down around it
        *grip = -1;
        *target = Vector3d(cube.x(), cube.y(), kPushZ);
        if (Near(tcp, *target, 0.004)) phase_ = 2;
        return;
      case 2:  // close on it
        *grip = 1;
        *target = Vector3d(cube.x(), cube.y(), kPushZ);
        if (++wait_ >= 12) phase_ = 3;
        return;
      default: {  // slide it onto the goal and stay
        *grip = 1;
        Vector2d step = error;
        if (step.norm() > 0.02) step *= 0.02 / step.norm();
        *target = Vector3d(tcp.x() + step.x(), tcp.y() + step.y(), kPushZ);
        return;
      }
    }
  }

  void UseWrongGoal(std::mt19937_64& rng) override {
    Vector2d wrong;
    do {
      wrong = Vector2d(Uniform(rng, -0.25, 0.25), Uniform(rng, -0.05, 0.24));
    } while ((wrong - goal_).norm() < 0.1);
    goal_ = wrong;
  }

 private:
  const PushTask* task_;
  Vector2d goal_;
  int phase_ = 0;
  int wait_ = 0;
};

std::unique_ptr<SimExpert> PushTask::MakeExpert() const {
  return std::make_unique<PushExpert>(this);
}

// ----------------------------------------------------------------------------
// Peg insertion: grasp, lift, insert, hold.

class PegTask : public CopyableTask<PegTask> {
 public:
  explicit PegTask(SimTaskInfo info) : CopyableTask(std::move(info)) {}

  absl::Status BindTask(const mjModel* m) override {
    ASSIGN_OR_RETURN(body_, FindId(m, mjOBJ_BODY, "peg"));
    ASSIGN_OR_RETURN(qpos_, FindQpos(m, "peg", mjJNT_FREE));
    ASSIGN_OR_RETURN(grasp_site_, FindId(m, mjOBJ_SITE, "peg_grasp"));
    ASSIGN_OR_RETURN(bottom_site_, FindId(m, mjOBJ_SITE, "peg_bottom"));
    ASSIGN_OR_RETURN(hole_site_, FindId(m, mjOBJ_SITE, "hole_center"));
    ASSIGN_OR_RETURN(hole_mocap_, FindMocap(m, "hole_base"));
    return absl::OkStatus();
  }

  void Reset(std::mt19937_64& rng, const mjModel* m, mjData* d) override {
    Vector2d peg, hole;
    do {
      peg = Vector2d(Uniform(rng, -0.2, 0.2), Uniform(rng, -0.08, 0.16));
      hole = Vector2d(Uniform(rng, -0.2, 0.2), Uniform(rng, -0.04, 0.2));
    } while ((peg - hole).norm() < 0.16);
    double yaw = Uniform(rng, -0.25, 0.25);
    double* q = d->qpos + qpos_;
    q[0] = peg.x(), q[1] = peg.y(), q[2] = scene::kPegHalfZ;
    q[3] = std::cos(yaw / 2), q[4] = 0, q[5] = 0, q[6] = std::sin(yaw / 2);
    SetMocap(d, hole_mocap_, Vector3d(hole.x(), hole.y(), 0));
    SetMocap(d, common_.target_mocap, Vector3d(0, 0, -0.5));  // the hole is the target
    peg_z0_ = scene::kPegHalfZ;
    start_offset_ = (peg - hole).norm();
  }

  Vector3d Peg(const mjData* d) const { return BodyPos(d, body_); }
  Vector3d GraspPoint(const mjData* d) const { return SitePos(d, grasp_site_); }
  Vector3d Bottom(const mjData* d) const { return SitePos(d, bottom_site_); }
  Vector3d Hole(const mjData* d) const { return SitePos(d, hole_site_); }

  bool Grasped(const mjData* d) const {
    const double opening = FingerOpening(common_, d);
    return Near(Tcp(common_, d), GraspPoint(d), kGraspRadius) && opening > kEmptyOpening &&
           opening < kClosedOpening;
  }
  bool Inserted(const mjData* d) const {
    const Vector3d hole = Hole(d);
    return (Peg(d).head<2>() - hole.head<2>()).norm() < kAxisTol &&
           Bottom(d).z() < hole.z() - kInsertDepth;
  }

  int Completed(const mjModel* m, const mjData* d) const override {
    if (Inserted(d)) return 3;
    if (!Grasped(d)) return 0;
    const bool lifted = Peg(d).z() > peg_z0_ + kLift ||
                        (Peg(d).head<2>() - Hole(d).head<2>()).norm() < 0.03;
    return lifted ? 2 : 1;
  }
  int num_predicates() const override { return 3; }

  // Reach the grasp point (half) and close the fingers (half, weighted by
  // the reach), lift the peg 0.05, carry it over the hole and lower it to
  // the insertion depth, then the closeness to the hole axis and the depth.
  double DenseReward(const mjModel* m, const mjData* d) const override {
    const int stage = Completed(m, d);
    const Vector3d hole = Hole(d);
    const double offset = (Peg(d).head<2>() - hole.head<2>()).norm();
    const double below_rim = hole.z() - Bottom(d).z();
    if (stage == 0) {
      const double reach =
          Closeness((Tcp(common_, d) - GraspPoint(d)).norm() - kGraspRadius);
      const double closed = Fraction(FingerOpening(common_, d), scene::kFingerOpen, kClosedOpening);
      return Staged(0, reach * (0.5 + 0.5 * closed));
    }
    if (stage == 1) return Staged(1, Fraction(Peg(d).z(), peg_z0_, peg_z0_ + kLift));
    if (stage == 2) {
      // Lowering counts once the peg is over the hole (the gate), from 6 cm
      // above the rim down to the insertion depth.
      const double over = Fraction(offset, start_offset_, kAxisTol);
      const double gate = Closeness(offset - kAxisTol, 0.01);
      const double lower = Fraction(below_rim, -0.06, kInsertDepth);
      return Staged(2, 0.7 * over + 0.3 * gate * lower);
    }
    const double centred = std::clamp(1.0 - offset / kAxisTol, 0.0, 1.0);
    const double deeper = Fraction(below_rim, kInsertDepth, 2 * kInsertDepth);
    return Staged(3, 0.5 * centred + 0.5 * deeper);
  }

  void State(const mjModel* m, const mjData* d, std::vector<double>* state) const override {
    Vector3d peg = Peg(d);
    state->insert(state->end(), peg.data(), peg.data() + 3);
    state->push_back(Bottom(d).z());
    Vector3d hole = Hole(d);
    state->insert(state->end(), hole.data(), hole.data() + 3);
  }

  std::unique_ptr<SimExpert> MakeExpert() const override;

 private:
  static constexpr double kGraspRadius = 0.025;    // TCP to the grasp point
  static constexpr double kClosedOpening = 0.016;  // finger opening below this: closed on the peg,
  // unless below this too: closed on nothing. A squeezed peg leaves ~0.0057;
  // with 0.006 the honest grasp flickered off mid-carry in 12 of 50 experts.
  static constexpr double kEmptyOpening = 0.003;
  static constexpr double kLift = 0.05;          // lifted this far
  static constexpr double kAxisTol = 0.012;      // peg centre to hole axis (xy)
  static constexpr double kInsertDepth = 0.015;  // peg bottom below the rim
  int body_ = -1, qpos_ = -1, grasp_site_ = -1, bottom_site_ = -1, hole_site_ = -1;
  int hole_mocap_ = -1;
  double peg_z0_ = 0;
  double start_offset_ = 0;  // peg to hole axis (xy) at Reset
};

class PegExpert : public SimExpert {
 public:
  explicit PegExpert(const PegTask* task) : task_(task) {}

  void Plan(const mjModel* m, const mjData* d, Vector3d* target, double* grip) override {
    constexpr double kCarryZ = 0.17;
    const Vector3d tcp = Tcp(task_->common(), d);
    const Vector3d grasp = task_->GraspPoint(d);
    const Vector3d hole = task_->Hole(d) + hole_offset_;
    const Vector3d peg = task_->Peg(d);
    const Vector2d correction = hole.head<2>() - peg.head<2>();
    switch (phase_) {
      case 0:  // above the peg, fingers open
        *grip = -1;
        *target = Vector3d(grasp.x(), grasp.y(), 0.16);
        if (Near(tcp, *target, kReachTol)) phase_ = 1;
        return;
      case 1:  // down around the peg
        *grip = -1;
        *target = grasp;
        if (Near(tcp, *target, 0.004)) phase_ = 2;
        return;
      case 2:  // close and wait for the fingers
        *grip = 1;
        *target = tcp;
        if (++wait_ >= 10) phase_ = 3;
        return;
      case 3:  // lift
        *grip = 1;
        *target = Vector3d(tcp.x(), tcp.y(), kCarryZ);
        if (tcp.z() > kCarryZ - 0.005) phase_ = 4;
        return;
      case 4:  // carry above the hole (closed loop on the peg position)
        *grip = 1;
        *target = Vector3d(tcp.x() + correction.x(), tcp.y() + correction.y(), kCarryZ);
        if (correction.norm() < 0.003) phase_ = 5;
        return;
      default: {  // lower into the hole and hold
        *grip = 1;
        const double bottom = task_->Bottom(d).z();
        const double goal_bottom = hole.z() - 0.03;
        const double min_tcp_z = hole.z() + scene::kFingerHalfZ + 0.004;  // fingers above the walls
        Vector2d xy = tcp.head<2>() + correction;
        double z = std::max(tcp.z() + std::max(goal_bottom - bottom, -0.008), min_tcp_z);
        if (correction.norm() > 0.006) z = tcp.z();  // re-centre before going lower
        *target = Vector3d(xy.x(), xy.y(), z);
        return;
      }
    }
  }

  void UseWrongGoal(std::mt19937_64& rng) override {
    Vector2d dir = RandomDirection(rng);
    hole_offset_ = Vector3d(dir.x(), dir.y(), 0) * Uniform(rng, 0.04, 0.07);
  }

 private:
  const PegTask* task_;
  int phase_ = 0;
  int wait_ = 0;
  Vector3d hole_offset_ = Vector3d::Zero();
};

std::unique_ptr<SimExpert> PegTask::MakeExpert() const {
  return std::make_unique<PegExpert>(this);
}

// ----------------------------------------------------------------------------
// The task table.

std::vector<std::string> CommonState() { return {"tcp_x", "tcp_y", "tcp_z", "finger_opening"}; }

std::vector<std::string> With(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

SimTaskInfo Articulated(const std::string& name, const std::string& object,
                        const std::string& description, std::vector<std::string> instructions,
                        std::vector<std::string> predicates) {
  SimTaskInfo info;
  info.name = name;
  info.object = object;
  info.description = description;
  info.instructions = std::move(instructions);
  info.predicates = std::move(predicates);
  info.state_names = With(CommonState(), {object + "_q", "handle_x", "handle_y", "handle_z",
                                          "goal_q"});
  return info;
}

std::vector<SimTaskInfo> BuildInfos() {
  std::vector<SimTaskInfo> infos;
  infos.push_back(Articulated(
      "drawer_open", "drawer", "Pull the drawer open to the green target and hold it.",
      {"a robot arm grabbing the drawer handle.",
       "a robot arm opening a drawer to the green target point.",
       "a robot arm holding the drawer handle near the green target point after opening."},
      {"gripper within 0.03 of the drawer handle", "and drawer within 0.02 of the open target",
       "(stays there)"}));
  infos.push_back(Articulated(
      "drawer_close", "drawer", "Push the open drawer closed and hold it.",
      {"a robot arm grabbing the handle of the open drawer.",
       "a robot arm pushing the drawer closed to the green target point.",
       "a robot arm holding the drawer handle after closing the drawer."},
      {"gripper within 0.03 of the drawer handle", "and drawer within 0.02 of closed",
       "(stays there)"}));
  infos.push_back(Articulated(
      "door_open", "door", "Pull the hinged door open to the green target and hold it.",
      {"a robot arm grabbing the door handle.",
       "a robot arm opening a door to the green target point.",
       "a robot arm holding the door handle near the green target point after opening."},
      {"gripper within 0.03 of the door handle", "and door angle within 0.08 rad of the target",
       "(stays there)"}));
  infos.push_back(Articulated(
      "door_close", "door", "Push the open hinged door closed and hold it.",
      {"a robot arm grabbing the door handle.",
       "a robot arm closing a door to the green target point.",
       "a robot arm holding the door handle near the green target point after closing."},
      {"gripper within 0.03 of the door handle", "and door angle within 0.08 rad of closed",
       "(stays there)"}));
  infos.push_back(Articulated(
      "window_open", "window", "Slide the window open to the left and hold it.",
      {"a robot arm grabbing the window handle.",
       "a robot arm opening a window from right to left.",
       "a robot arm holding the window handle after opening the window."},
      {"gripper within 0.035 of the window handle's right side",
       "and window within 0.02 of the open target", "(stays there)"}));
  infos.push_back(Articulated(
      "window_close", "window", "Slide the open window closed to the right and hold it.",
      {"a robot arm grabbing the window handle.",
       "a robot arm closing a window from left to right.",
       "a robot arm holding the window handle after closing the window."},
      {"gripper within 0.035 of the window handle's left side",
       "and window within 0.02 of closed", "(stays there)"}));
  {
    SimTaskInfo info;
    info.name = "button_press";
    info.object = "button";
    info.description = "Press the red spring-loaded button down from above.";
    info.instructions = {"a robot arm reaching the top of the red button.",
                         "a robot arm pressing the red button down."};
    info.predicates = {"fingertips within 0.02 above the button top (xy within 0.02)",
                       "button pressed more than 0.015 deep"};
    info.state_names = With(CommonState(), {"button_depth", "button_x", "button_y", "button_z"});
    infos.push_back(info);
  }
  {
    SimTaskInfo info;
    info.name = "push";
    info.object = "cube";
    info.description = "Grab the red cube and push it along the table onto the green target.";
    info.instructions = {"a robot arm grabbing the red cube.",
                         "a robot arm pushing the grabbed red cube to the green target point.",
                         "a robot arm holding the red cube near the green target point."};
    info.predicates = {"gripper within 0.05 of the cube", "and cube within 0.03 of the target",
                       "(stays there)"};
    info.state_names = With(CommonState(), {"cube_x", "cube_y", "cube_z", "target_x", "target_y"});
    infos.push_back(info);
  }
  {
    SimTaskInfo info;
    info.name = "peg_insert";
    info.object = "peg";
    info.description = "Grasp the green peg, lift it and insert it into the red box's hole.";
    info.instructions = {"a robot arm grabbing the green peg.",
                         "a robot arm lifting the green peg from the table.",
                         "a robot arm inserting the green peg into the hole of the red box.",
                         "a robot arm holding the green peg after inserting."};
    info.predicates = {"fingers closed on the peg (within 0.025 of its grasp point)",
                       "and peg lifted 0.05 (or above the hole)",
                       "peg within 0.012 of the hole axis and 0.015 deep", "(stays there)"};
    info.state_names = With(CommonState(), {"peg_x", "peg_y", "peg_z", "peg_bottom_z", "hole_x",
                                            "hole_y", "hole_z"});
    infos.push_back(info);
  }
  return infos;
}

}  // namespace

const std::vector<SimTaskInfo>& AllTaskInfos() {
  static const std::vector<SimTaskInfo>* infos = new std::vector<SimTaskInfo>(BuildInfos());
  return *infos;
}

absl::StatusOr<CommonIds> BindCommon(const mjModel* m) {
  CommonIds ids;
  ASSIGN_OR_RETURN(ids.hand_body, FindId(m, mjOBJ_BODY, "hand"));
  const char* axes[3] = {"hand_x", "hand_y", "hand_z"};
  for (int k = 0; k < 3; ++k) {
    ASSIGN_OR_RETURN(ids.hand_qpos[k], FindQpos(m, axes[k], mjJNT_SLIDE));
    ASSIGN_OR_RETURN(int joint, FindId(m, mjOBJ_JOINT, axes[k]));
    ids.hand_dof[k] = m->jnt_dofadr[joint];
    ASSIGN_OR_RETURN(ids.hand_act[k], FindId(m, mjOBJ_ACTUATOR, axes[k]));
  }
  ASSIGN_OR_RETURN(ids.target_mocap, FindMocap(m, "target"));
  ASSIGN_OR_RETURN(ids.finger_qpos[0], FindQpos(m, "finger_left", mjJNT_SLIDE));
  ASSIGN_OR_RETURN(ids.finger_qpos[1], FindQpos(m, "finger_right", mjJNT_SLIDE));
  ASSIGN_OR_RETURN(ids.finger_act[0], FindId(m, mjOBJ_ACTUATOR, "finger_left"));
  ASSIGN_OR_RETURN(ids.finger_act[1], FindId(m, mjOBJ_ACTUATOR, "finger_right"));
  ASSIGN_OR_RETURN(ids.table_geom, FindId(m, mjOBJ_GEOM, "table"));
  ASSIGN_OR_RETURN(ids.floor_geom, FindId(m, mjOBJ_GEOM, "floor"));
  ASSIGN_OR_RETURN(ids.wrist_camera, FindId(m, mjOBJ_CAMERA, "wrist"));
  for (int i = 0; i < 3; ++i) {
    std::string name = absl::StrCat("distractor", i);
    ASSIGN_OR_RETURN(ids.distractor_body[i], FindId(m, mjOBJ_BODY, name));
    ASSIGN_OR_RETURN(ids.distractor_mocap[i], FindMocap(m, name));
    ASSIGN_OR_RETURN(ids.distractor_geom[i], FindId(m, mjOBJ_GEOM, name));
  }
  return ids;
}

Eigen::Vector3d Tcp(const CommonIds& ids, const mjData* d) {
  return Vector3d(d->qpos[ids.hand_qpos[0]], d->qpos[ids.hand_qpos[1]], d->qpos[ids.hand_qpos[2]]);
}

Eigen::Vector3d Setpoint(const CommonIds& ids, const mjData* d) {
  return Vector3d(d->ctrl[ids.hand_act[0]], d->ctrl[ids.hand_act[1]], d->ctrl[ids.hand_act[2]]);
}

double FingerOpening(const CommonIds& ids, const mjData* d) {
  return 0.5 * (d->qpos[ids.finger_qpos[0]] + d->qpos[ids.finger_qpos[1]]);
}

absl::Status SimTask::Bind(const mjModel* m) {
  ASSIGN_OR_RETURN(common_, BindCommon(m));
  return BindTask(m);
}

absl::StatusOr<std::unique_ptr<SimTask>> MakeSimTask(const std::string& name) {
  for (const SimTaskInfo& info : AllTaskInfos()) {
    if (info.name != name) continue;
    if (name == "drawer_open") return std::make_unique<ArticulatedTask>(info, DrawerSpec(true));
    if (name == "drawer_close") return std::make_unique<ArticulatedTask>(info, DrawerSpec(false));
    if (name == "door_open") return std::make_unique<ArticulatedTask>(info, DoorSpec(true));
    if (name == "door_close") return std::make_unique<ArticulatedTask>(info, DoorSpec(false));
    if (name == "window_open") return std::make_unique<ArticulatedTask>(info, WindowSpec(true));
    if (name == "window_close") return std::make_unique<ArticulatedTask>(info, WindowSpec(false));
    if (name == "button_press") return std::make_unique<ButtonTask>(info);
    if (name == "push") return std::make_unique<PushTask>(info);
    if (name == "peg_insert") return std::make_unique<PegTask>(info);
  }
  std::vector<std::string> names;
  for (const SimTaskInfo& info : AllTaskInfos()) names.push_back(info.name);
  return absl::NotFoundError(absl::StrCat("unknown task '", name,
                                          "'; known tasks: ", absl::StrJoin(names, ", ")));
}

}  // namespace reds
