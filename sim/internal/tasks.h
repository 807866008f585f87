// The tasks of the suite: per-episode randomisation, honest subtask
// predicates, low-dimensional state and a scripted (waypoint state machine)
// expert for each. A SimTask instance belongs to one environment (it holds
// that episode's draws); not thread-safe.
#ifndef REDS_SIM_INTERNAL_TASKS_H_
#define REDS_SIM_INTERNAL_TASKS_H_

#include <cstdint>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <mujoco/mujoco.h>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "sim/sim.h"

namespace reds {

// Deterministic, implementation-independent draws.
double Uniform(std::mt19937_64& rng, double lo, double hi);
double Normal(std::mt19937_64& rng);

// Ids of the parts every scene has (resolved once per model).
struct CommonIds {
  int hand_body = -1;
  int hand_qpos[3] = {-1, -1, -1};  // slide joints x, y, z: qpos = TCP position
  int hand_dof[3] = {-1, -1, -1};
  int hand_act[3] = {-1, -1, -1};   // position servos on the slide joints
  int target_mocap = -1;
  int finger_qpos[2] = {-1, -1};
  int finger_act[2] = {-1, -1};
  int table_geom = -1;
  int floor_geom = -1;
  int distractor_body[3] = {-1, -1, -1};
  int distractor_mocap[3] = {-1, -1, -1};
  int distractor_geom[3] = {-1, -1, -1};
  int wrist_camera = -1;
};
absl::StatusOr<CommonIds> BindCommon(const mjModel* m);

// Position of the TCP (the hand's slide joints), opening of one finger (m).
Eigen::Vector3d Tcp(const CommonIds& ids, const mjData* d);
double FingerOpening(const CommonIds& ids, const mjData* d);
// The hand servos' current set-point (where the TCP is being driven to).
Eigen::Vector3d Setpoint(const CommonIds& ids, const mjData* d);

class SimExpert {
 public:
  virtual ~SimExpert() = default;
  // Where the TCP should go next and the grip command in [-1, 1].
  virtual void Plan(const mjModel* m, const mjData* d, Eigen::Vector3d* target, double* grip) = 0;
  // Makes the expert pursue a plausible but wrong goal (for suboptimal rollouts).
  virtual void UseWrongGoal(std::mt19937_64& rng) = 0;
};

class SimTask {
 public:
  virtual ~SimTask() = default;
  const SimTaskInfo& info() const { return info_; }
  const CommonIds& common() const { return common_; }
  // Resolves the names the task needs in `m`; INVALID_ARGUMENT naming the
  // first missing one.
  absl::Status Bind(const mjModel* m);
  // Draws the episode's object/target poses; d was just mj_resetData'ed. The
  // caller runs mj_forward afterwards.
  virtual void Reset(std::mt19937_64& rng, const mjModel* m, mjData* d) = 0;
  // Number of subtasks whose predicates hold in the current state (honest).
  virtual int Completed(const mjModel* m, const mjData* d) const = 0;
  // The task is solved when Completed() == num_predicates() (m - 1 for tasks
  // whose last subtask is "hold", m otherwise).
  virtual int num_predicates() const = 0;
  // The staged dense reward of the current state, in [0, m]: Completed() plus
  // the progress in [0, 1] within the ongoing subtask (see docs/SIM.md).
  virtual double DenseReward(const mjModel* m, const mjData* d) const = 0;
  // Appends the task-specific state (after the common TCP + opening).
  virtual void State(const mjModel* m, const mjData* d, std::vector<double>* state) const = 0;
  virtual std::unique_ptr<SimExpert> MakeExpert() const = 0;
  // A copy of this task: its bindings and the episode's draws (for
  // SimSnapshot).
  virtual std::unique_ptr<SimTask> Clone() const = 0;
  // Takes the draws (and bindings) of `other`, a task of the same name and
  // class; false (nothing changed) for a task of another class.
  virtual bool CopyFrom(const SimTask& other) = 0;

 protected:
  explicit SimTask(SimTaskInfo info) : info_(std::move(info)) {}
  SimTask(const SimTask&) = default;
  SimTask& operator=(const SimTask&) = default;
  virtual absl::Status BindTask(const mjModel* m) = 0;
  SimTaskInfo info_;
  CommonIds common_;
};

// Clone and CopyFrom for a task class T that derives from CopyableTask<T>
// (every task's state is plain values: ids, draws, its spec).
template <typename T>
class CopyableTask : public SimTask {
 public:
  std::unique_ptr<SimTask> Clone() const override {
    return std::make_unique<T>(static_cast<const T&>(*this));
  }
  bool CopyFrom(const SimTask& other) override {
    const T* same = dynamic_cast<const T*>(&other);
    if (same == nullptr) return false;
    static_cast<T&>(*this) = *same;
    return true;
  }

 protected:
  using SimTask::SimTask;
};

// NOT_FOUND for an unknown name.
absl::StatusOr<std::unique_ptr<SimTask>> MakeSimTask(const std::string& name);
const std::vector<SimTaskInfo>& AllTaskInfos();

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_TASKS_H_
