// The RL learner: Soft Actor-Critic (sac.h) on one suite task's
// low-dimensional state, rewarded by any RewardSource (the served REDS model,
// the dense reward, the sparse success), with periodic evaluation episodes
// and a learning curve written as CSV and PNG.
//
//   LearnerOptions options;
//   options.task = "drawer_open";
//   options.total_steps = 100'000;
//   options.out_dir = "runs/drawer_open_dense_s0";
//   ASSIGN_OR_RETURN(LearnerResult result,
//                    RunLearner(options, [] { return absl::StatusOr<std::unique_ptr<RewardSource>>(
//                                                 MakeDenseReward()); }, nullptr));
//
// The loop: reset a training episode (BeginEpisode on the source), act
// (uniform random actions for the first `random_steps` steps, then the
// exploring SAC policy), step the simulator, take the reward of that step
// from the source (Step), store (state, action, reward, next state, terminal
// = false: an episode ends only at the time limit, which SAC bootstraps
// through) and, once random_steps are done, run `updates_per_step` SAC
// updates per environment step. Every `eval_every` environment steps (and at
// step 0 and at the end) it runs `eval_episodes` episodes on fixed
// evaluation seeds with the deterministic policy, on an environment and a
// reward source of their own. The simulator renders frames only when the
// source needs_frames(); the dense and sparse sources run without rendering.
//
// Thread safety: RunLearner is reentrant; the sources it makes are used from
// the calling thread only (as are the environments, which own OpenGL contexts
// when they render).
#ifndef REDS_CLIENT_CONTROL_LEARNER_H_
#define REDS_CLIENT_CONTROL_LEARNER_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/control/reward_source.h"
#include "client/control/sac.h"
#include "sim/sim.h"

namespace reds::control {

struct LearnerOptions {
  std::string task = "drawer_open";
  // The simulator's options. Cameras are rendered only when the reward
  // source needs frames: then the source's cameras() and frame_size() (where
  // it names them) replace `cameras` and `image_size`. max_steps is the
  // episode length.
  SimOptions sim;
  // The agent's options; state_dim and action_dim are set from the task.
  // `sac.seed` seeds the networks, the exploration and the replay sampling.
  SacOptions sac;
  int64_t total_steps = 100'000;   // environment steps of training
  int64_t random_steps = 5'000;    // uniform random actions first (no updates meanwhile)
  int updates_per_step = 1;        // SAC updates per environment step after that (UTD)
  int64_t eval_every = 5'000;      // environment steps between evaluations
  int eval_episodes = 10;
  // Evaluation episode i resets with seed eval_seed_base + i (the same
  // seeds at every evaluation); training episode e with train_seed_base + e.
  // Both lie far from the seeds the suite's datasets are generated with.
  uint64_t eval_seed_base = 20'000'000;
  uint64_t train_seed_base = 10'000'000;
  // Folder for learning_curve.csv, learning_curve.png and checkpoint/ (each
  // rewritten after every evaluation); empty: nothing is written.
  std::string out_dir;
  // Save the agent (replay buffer included) and the learner's progress to
  // out_dir/checkpoint at the end of the first episode after every
  // `checkpoint_every` environment steps, and at the end of the run;
  // 0: never. Requires out_dir.
  int64_t checkpoint_every = 0;
  // With a checkpoint in out_dir, continue from it (a run cut at an
  // episode's end continues exactly as if it had never stopped, and so does
  // one extended to a larger total_steps from a total reached mid-episode:
  // the end-of-run checkpoint keeps that episode's actions, replayed on
  // resume); false: start over (the checkpoint is replaced at the next save).
  bool resume = true;
  int64_t progress_every = 1'000;  // environment steps between progress reports
  // INVALID_ARGUMENT naming the offending option.
  absl::Status Validate() const;
};

// One evaluation.
struct LearningCurvePoint {
  int64_t env_steps = 0;       // training steps taken before it
  int64_t updates = 0;         // SAC updates so far
  int64_t episodes = 0;        // training episodes started so far
  double success_rate = 0;     // share of episodes with SimObservation::success at the last step
  double mean_return = 0;      // mean undiscounted return under the training reward source
  double mean_dense_return = 0;  // mean sum of SimObservation::dense_reward over the steps
  double mean_subtasks = 0;    // mean over episodes of the most subtasks completed at once
  double mean_final_dense = 0; // mean dense reward at the last step
  // Mean source return of the last (up to) 10 finished training episodes
  // (exploring policy), NaN before the first.
  double train_return = 0;
  double wall_seconds = 0;     // since the run started (resumed runs: all sessions together)
};

// Reported every progress_every steps and after each evaluation.
struct LearnerProgress {
  int64_t env_steps = 0;
  int64_t total_steps = 0;
  int64_t episodes = 0;
  int64_t updates = 0;
  double elapsed_seconds = 0;   // this session
  double eta_seconds = 0;       // at this session's pace; NaN before it has one
  double steps_per_second = 0;  // this session, evaluations included
  bool has_losses = false;      // false during the random steps
  SacLosses losses;             // means over the updates since the last report
  // The latest evaluation (`evaluated` says whether it just happened).
  bool evaluated = false;
  LearningCurvePoint latest_eval;
};

struct LearnerResult {
  std::vector<LearningCurvePoint> curve;  // in order of env_steps, the first at 0
  std::string csv_path;  // empty without out_dir
  std::string png_path;
  int64_t resumed_from = 0;  // env steps of the checkpoint continued from, 0 = fresh start
  double wall_seconds = 0;   // this session
};

// Makes a reward source; RunLearner calls it twice (training and
// evaluation each get their own).
using RewardSourceFactory = std::function<absl::StatusOr<std::unique_ptr<RewardSource>>()>;
using LearnerProgressCallback = std::function<void(const LearnerProgress&)>;

// Trains and evaluates as described at the top. `progress` may be empty.
// Errors: INVALID_ARGUMENT for bad options; the factory's, the simulator's
// and the source's errors as they are (a served source that becomes
// UNAVAILABLE ends the run: resume it from its checkpoint);
// FAILED_PRECONDITION when the checkpoint in out_dir belongs to another
// task or other options; INTERNAL if the agent's update diverges or a file
// cannot be written (RESOURCE_EXHAUSTED for a full disk).
absl::StatusOr<LearnerResult> RunLearner(const LearnerOptions& options,
                                         const RewardSourceFactory& make_source,
                                         const LearnerProgressCallback& progress);

// The curve as CSV (a header line, then one line per point) and as a PNG
// (success rate above, returns below, against environment steps).
std::string LearningCurveCsv(const std::vector<LearningCurvePoint>& curve);
// INVALID_ARGUMENT for an empty curve; INTERNAL if the file cannot be written.
absl::Status WriteLearningCurvePlot(const std::vector<LearningCurvePoint>& curve,
                                    const std::string& title, const std::string& png_path);

// Reads what LearningCurveCsv wrote (empty fields are NaN); DATA_LOSS for
// anything else.
absl::StatusOr<std::vector<LearningCurvePoint>> ParseLearningCurveCsv(const std::string& text);

// The learner runs of a campaign folder, as `reds-control learn --out DIR`
// lays them out: DIR/learn/<task>/<reward>/seed-<n>/learning_curve.csv
// (reward: the source's name as a folder name, e.g. "dense",
// "served-push-1"). Sorted by task, reward, seed; none without DIR/learn.
struct LearnerRun {
  std::string task, reward;
  uint64_t seed = 0;
  std::vector<LearningCurvePoint> curve;
};
absl::StatusOr<std::vector<LearnerRun>> ReadLearnerRuns(const std::string& campaign_dir);

// The success rate of one task and reward, averaged over its seeds at the
// evaluation steps every one of them has reached.
struct MeanCurve {
  std::string reward;
  int seeds = 0;
  std::vector<int64_t> env_steps;
  std::vector<double> success_rate;
};
std::vector<MeanCurve> MeanCurves(const std::vector<LearnerRun>& runs, const std::string& task);
// The curves of one task in one plot (PNG). INVALID_ARGUMENT without curves.
absl::Status WriteLearnerComparisonPlot(const std::vector<MeanCurve>& curves,
                                        const std::string& title, const std::string& png_path);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_LEARNER_H_
