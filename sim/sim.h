// The MuJoCo task suite: multi-subtask tabletop manipulation tasks with a
// mocap-driven two-finger gripper, code-based subtask predicates, scripted
// experts, perturbed (suboptimal) rollouts and headless rendering (EGL
// surfaceless, Mesa). Start here; the tasks and the action space are described
// in docs/SIM.md.
//
// Action space (every task): a = (dx, dy, dz, grip) in [-1, 1]^4 (values
// outside are clamped; NaN/Inf is INVALID_ARGUMENT). The tool centre point
// (TCP, the point between the fingers) moves by (dx, dy, dz) * kSimMaxStep
// metres in world coordinates per environment step, spread evenly over
// `action_repeat` physics steps of 2 ms, and is clamped to the workspace box.
// grip = -1 opens the fingers fully (8.2 cm), +1 closes them; values between
// command a proportional opening (position-controlled fingers).
// World frame: z up, table top at z = 0, the front camera looks along +y.
//
// Thread safety: the free functions are thread-safe. A SimEnvironment is not:
// use each one from one thread at a time (with cameras: from the thread that
// first rendered it, since it owns an OpenGL context). Environments of the
// same task share one immutable mjModel; each has its own mjData, so distinct
// environments may run in parallel threads.
#ifndef REDS_SIM_SIM_H_
#define REDS_SIM_SIM_H_

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/dataset.h"
#include "opencv2/core.hpp"

struct mjModel_;
struct mjData_;

namespace reds {

// Maximum TCP displacement per environment step along each axis (metres).
inline constexpr double kSimMaxStep = 0.012;
// Physics time step (seconds); one environment step lasts
// action_repeat * kSimTimestep.
inline constexpr double kSimTimestep = 0.002;
// Largest supported image size (the offscreen buffer is this big).
inline constexpr int kSimMaxImageSize = 256;

// A task of the suite.
struct SimTaskInfo {
  std::string name;         // e.g. "drawer_open"
  std::string description;  // one line
  std::string object;       // the scene object, e.g. "drawer" (shared by pairs)
  // Ordered one-sentence instructions x_0..x_{m-1}, 2 <= m <= 4.
  std::vector<std::string> instructions;
  // What each completed subtask means in code (same order; the last one of a
  // "hold" task is "(stays there)").
  std::vector<std::string> predicates;
  // Names of the entries of SimObservation::state.
  std::vector<std::string> state_names;
  int num_subtasks() const { return static_cast<int>(instructions.size()); }
};

// All tasks, in a fixed order.
const std::vector<SimTaskInfo>& ListSimTasks();
// NOT_FOUND (listing the known tasks) for an unknown name.
absl::StatusOr<SimTaskInfo> FindSimTask(const std::string& name);

// Visual variants for robustness tests; all off by default. Each one is drawn
// per seed at Reset and changes pixels only, never the physics.
struct SimVariants {
  bool lighting = false;      // light intensity, colour and direction
  bool table_colour = false;  // table and floor colours
  bool camera_pose = false;   // front camera lookat/azimuth/elevation/distance
  bool distractors = false;   // three coloured visual-only objects on the table
  bool any() const { return lighting || table_colour || camera_pose || distractors; }
};

// How finely the renderer tessellates the scene (docs/SIM.md, "Render detail").
//  kReference: the frames every measured model of the project was trained on.
//  kFast: boxes drawn with one quad per face (a box with two half-sizes of at
//    least 0.2 m, the table, is drawn as 4 x 4 tiles so that its
//    per-vertex lighting stays that of the reference grid) and spheres,
//    cylinders and capsules with 14 slices and 8 stacks instead of 28 and 16:
//    a two-camera 64 px step 1.75x faster (docs/BENCHMARKS.md), frames within
//    half a grey level of the reference on average (not identical: train and evaluate a
//    model on one detail).
enum class SimRenderDetail { kReference, kFast };
// "reference" / "fast"; INVALID_ARGUMENT otherwise.
absl::StatusOr<SimRenderDetail> ParseSimRenderDetail(const std::string& name);
const char* SimRenderDetailName(SimRenderDetail detail);

struct SimOptions {
  // Cameras to render, in this order: any of "front" (fixed, in front of the
  // table) and "wrist" (mounted on the gripper). Empty: no rendering at all
  // (fast; frames are empty).
  std::vector<std::string> cameras = {"front"};
  int image_size = 64;      // square frames, 16..kSimMaxImageSize (224 on request)
  SimVariants variants;
  int max_steps = 150;      // Step calls per episode; done after this many
  int action_repeat = 10;   // physics steps per environment step, 1..100
  // Optional MJCF file replacing the task's built-in scene (it must define the
  // bodies, joints, sites and actuators the task uses; see `reds-sim scene`).
  std::string scene_file;
  bool shadows = true;      // 1024 px shadow map; off renders ~2x faster
  SimRenderDetail render_detail = SimRenderDetail::kReference;
};
// INVALID_ARGUMENT naming the offending option.
absl::Status ValidateSimOptions(const SimOptions& options);

struct SimObservation {
  std::vector<cv::Mat> frames;  // per camera of options.cameras: (size x size) CV_8UC3 RGB
  std::vector<double> state;    // low-dimensional state, see SimTaskInfo::state_names
  int completed = 0;    // subtasks whose predicates hold now (honest, may go back)
  int subtask = 0;      // ongoing subtask = min(completed, m - 1)
  bool success = false; // every predicate of the task holds now
  // Hand-engineered staged reward of the current state, in [0, m]: the number
  // of subtasks completed now (honest) plus the progress within the ongoing
  // one, from distances and joint values (formulas in docs/SIM.md).
  double dense_reward = 0;
  bool done = false;    // max_steps reached
  int step = 0;         // Step calls since Reset
};

// A frozen copy of a SimEnvironment's state (SimEnvironment::Snapshot).
// Copyable and movable; usable from any thread, restorable into the
// environment that made it or any other of the same task and scene.
class SimSnapshot {
 public:
  SimSnapshot();
  ~SimSnapshot();
  SimSnapshot(const SimSnapshot& other);
  SimSnapshot& operator=(const SimSnapshot& other);
  SimSnapshot(SimSnapshot&& other) noexcept;
  SimSnapshot& operator=(SimSnapshot&& other) noexcept;
  bool valid() const { return state_ != nullptr; }
  int step() const;       // SimObservation::step at the snapshot
  uint64_t seed() const;  // the episode's seed

  struct State;

 private:
  friend class SimEnvironment;
  std::unique_ptr<State> state_;
};

class SimEnvironment {
 public:
  // NOT_FOUND for an unknown task; INVALID_ARGUMENT for a bad option or a
  // broken scene file (with MuJoCo's message); NOT_FOUND for a missing scene
  // file; UNAVAILABLE when no headless OpenGL context can be created.
  static absl::StatusOr<std::unique_ptr<SimEnvironment>> Create(const std::string& task,
                                                                const SimOptions& options = {});
  ~SimEnvironment();
  SimEnvironment(const SimEnvironment&) = delete;
  SimEnvironment& operator=(const SimEnvironment&) = delete;

  // Starts an episode: object, target and gripper positions (and the visual
  // variants) are drawn from `seed`; the same seed gives the same episode.
  absl::StatusOr<SimObservation> Reset(uint64_t seed);
  // Applies one action (see the top of this file). FAILED_PRECONDITION before
  // Reset or after done; INVALID_ARGUMENT for a non-finite action; INTERNAL
  // when MuJoCo reports an error or the simulation becomes unstable.
  absl::StatusOr<SimObservation> Step(const std::array<double, 4>& action);

  // Exact snapshots (planners branch candidate futures from one): the whole
  // simulation state (mjData: positions, velocities, actuation, mocap
  // targets, solver warm start and everything derived), the task's
  // per-episode draws (goal, initial poses), the step count, the seed and the
  // visual-variant and camera draws. Restore followed by the same actions
  // gives bit-identical observations and frames to those that followed
  // Snapshot. A snapshot is tied to the environment's model: Restore into an
  // environment of another task or scene is INVALID_ARGUMENT; Snapshot before
  // Reset is FAILED_PRECONDITION. Restoring does not render; the next Step
  // does. A snapshot holds one mjData copy.
  absl::StatusOr<SimSnapshot> Snapshot() const;
  absl::Status Restore(const SimSnapshot& snapshot);
  // The observation of the current state (renders the cameras), as Reset or
  // the last Step returned it. FAILED_PRECONDITION before Reset.
  absl::StatusOr<SimObservation> Observe();

  // Rendering for the following Steps and Observes: on by default (when the
  // options name cameras); off leaves SimObservation::frames empty, e.g. for
  // a planner's candidate futures under a reward that reads no frames.
  void set_rendering(bool on);
  bool rendering() const;

  const SimTaskInfo& task() const;
  const SimOptions& options() const;
  uint64_t seed() const;
  int step_count() const;
  // The shared immutable model and this environment's data (valid until the
  // environment is destroyed; do not modify the data between Steps unless you
  // know what you do).
  const mjModel_* model() const;
  const mjData_* data() const;

  class Impl;
  Impl* impl() { return impl_.get(); }
  const Impl* impl() const { return impl_.get(); }

 private:
  explicit SimEnvironment(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// A policy that acts in one environment (it reads privileged state from it).
// kExpert: the scripted expert. kSuboptimal: the expert perturbed in the
// ways training data uses (modes "noise", "stop", "stop_retreat", "back",
// "wrong_target", "random"). kUnseenFailure: the expert perturbed in ways no
// training data uses, for testing only (modes "slip", "drop", "overshoot",
// "late_stall"; docs/SIM.md, "Policies").
enum class SimPolicyKind { kExpert, kSuboptimal, kUnseenFailure };
// "expert" | "suboptimal" | "unseen"; INVALID_ARGUMENT listing them otherwise.
absl::StatusOr<SimPolicyKind> ParseSimPolicyKind(const std::string& name);
const char* SimPolicyKindName(SimPolicyKind kind);  // the name ParseSimPolicyKind takes

class SimPolicy {
 public:
  virtual ~SimPolicy() = default;
  // The next action given the latest observation of the environment.
  virtual std::array<double, 4> Act(const SimObservation& observation) = 0;
  // How a perturbed policy fails: suboptimal ("noise", "stop",
  // "stop_retreat", "back", "wrong_target", "random") or unseen-failure
  // ("slip", "drop", "overshoot", "late_stall"); "expert" for experts.
  virtual std::string mode() const = 0;
  // Step at which the perturbation began, -1 while none has.
  virtual int perturbed_from() const = 0;
};
// `env` must outlive the policy; create it right after env.Reset. `seed`
// drives the perturbations of suboptimal policies.
std::unique_ptr<SimPolicy> MakeSimPolicy(const SimEnvironment& env, SimPolicyKind kind,
                                         uint64_t seed);

// One recorded episode, ready for DatasetWriter::Add(info, frames).
struct SimEpisode {
  // labels: latched for experts, honest for rollouts; dense_reward: one
  // SimObservation::dense_reward per frame (never latched).
  EpisodeInfo info;
  std::vector<std::vector<cv::Mat>> frames;  // [camera][step], max_steps + 1 frames
  std::vector<std::vector<double>> states;   // [step] low-dimensional state
  std::vector<std::array<double, 4>> actions;  // [step] max_steps actions
  std::vector<int> honest_labels;            // [step] min(completed, m - 1)
  std::string mode;                          // SimPolicy::mode()
};
// Resets `env` with `seed` and runs a policy for options().max_steps steps.
// Labels are the ongoing subtask per frame: experts latch completed subtasks
// (labels never decrease; Add() rejects otherwise), rollouts use the honest
// predicates. source is kExpert / kRollout; failed_from is -1 for successful
// episodes, else the step where the failure phase begins.
absl::StatusOr<SimEpisode> RunSimEpisode(SimEnvironment& env, SimPolicyKind kind, uint64_t seed);

// The failure phase of a finished episode (the rule RunSimEpisode uses): -1
// for a successful one, else the step after the last rise of `labels`, and
// not before `perturbed_from` (SimPolicy::perturbed_from, -1 = none).
int SimFailedFrom(const std::vector<int>& labels, bool success, int perturbed_from);

// The built-in MJCF scene of a task (to inspect or to edit and pass back as
// SimOptions::scene_file). NOT_FOUND for an unknown task.
absl::StatusOr<std::string> SimSceneXml(const std::string& task);

}  // namespace reds

#endif  // REDS_SIM_SIM_H_
