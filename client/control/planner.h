// A sampling planner that acts on any RewardSource: model-predictive path
// integral control (MPPI) or the cross-entropy method (CEM), both with a
// warm start, planning from exact simulator snapshots.
//
// At every replan it takes a SimSnapshot of the episode's state, samples
// `candidates` action sequences of `horizon` steps around its current plan
// (the previous plan shifted by the steps executed since), simulates each
// candidate from the snapshot (rendering only when the reward reads frames),
// has the reward source score all candidates in one call, updates the plan
// (MPPI: exponentially weighted mean; CEM: mean and spread of the elites,
// `iterations` times), restores the snapshot and returns the first
// `replan_every` actions to execute.
//
// The planner never reads the task's privileged state: what it maximises is
// the reward source alone.
#ifndef REDS_CLIENT_CONTROL_PLANNER_H_
#define REDS_CLIENT_CONTROL_PLANNER_H_

#include <array>
#include <cstdint>
#include <functional>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "client/control/reward_source.h"
#include "opencv2/core.hpp"
#include "sim/sim.h"

namespace reds::control {

using Action = std::array<double, 4>;

struct PlannerOptions {
  std::string method = "mppi";  // "mppi" or "cem"
  int candidates = 32;          // sampled sequences per iteration
  int horizon = 12;             // steps per candidate
  int replan_every = 5;         // executed steps per plan
  int iterations = 1;           // sample / update rounds per replan
  double init_std = 0.6;        // sampling spread at the start of an episode
  double min_std = 0.08;        // CEM: the spread never shrinks below this
  double temperature = 0.05;    // MPPI: weights exp((J - max J) / (temperature * spread of J))
  int elites = 6;               // CEM: candidates the update keeps
  // Both: the best `keep_elites` sequences of the last plan, shifted by the
  // steps executed since, compete again in the next plan's first iteration
  // (as iCEM keeps its elites; 0 = off).
  int keep_elites = 0;
  // What the plan executes: "mean" (the updated mean of the last iteration)
  // or "best" (the best sequence any iteration simulated, as iCEM does).
  std::string execute = "mean";
  double smoothing = 0.5;       // noise correlation between consecutive steps, in [0, 1)
  double discount = 1.0;        // candidate return = sum_t discount^t r_t
  // Sources that read frames: the candidates of an iteration are simulated
  // and scored in this many batches, each batch scored while the next is
  // simulated and rendered (1: simulate all, then score). The returns do not
  // depend on it beyond the service's batch-size rounding.
  int score_chunks = 4;
  // Errors name the offending option (INVALID_ARGUMENT).
  absl::Status Validate() const;
};

// What one replan cost.
struct PlanStats {
  double simulate_s = 0;  // stepping (and rendering) the candidates
  double score_s = 0;     // the reward source's ScoreCandidates
  int64_t windows = 0;    // candidate steps scored
  double best_return = 0;
  double mean_return = 0;
};

class Planner {
 public:
  explicit Planner(PlannerOptions options);
  const PlannerOptions& options() const { return options_; }
  // A new episode: an empty plan, the initial spread, the planner's own
  // random draws from `seed`.
  void Reset(uint64_t seed);
  // Plans from the environment's current state (restored before returning)
  // and returns the next min(replan_every, steps left) actions.
  absl::StatusOr<std::vector<Action>> Plan(SimEnvironment& env, RewardSource& source,
                                           PlanStats* stats);

 private:
  std::vector<Action> Sample(const std::vector<Action>& mean, const std::vector<Action>& std);
  PlannerOptions options_;
  std::mt19937_64 rng_;
  std::vector<Action> mean_;  // the current plan (horizon steps)
  std::vector<Action> std_;
  std::vector<std::vector<Action>> kept_;  // the last plan's best sequences, shifted
};

// One planned episode, step by step.
struct PlannedStep {
  double reward = 0;        // the source's reward for the step (0 at step 0)
  int inferred_subtask = -1;  // the source's subtask (-1: none)
  bool flagged_failed = false;
  int true_subtask = 0;     // honest: min(completed, m - 1)
  int completed = 0;
  double dense_reward = 0;
  bool success = false;
  Action action = {0, 0, 0, 0};  // the action taken after this step (none at the last)
  std::vector<double> state;     // SimObservation::state
};

struct EpisodeResult {
  std::string task;
  uint64_t seed = 0;
  std::string source;
  bool success = false;      // SimObservation::success at the last step
  int subtasks_reached = 0;  // the most predicates that held at once
  double episode_return = 0;   // sum of the source's rewards over the steps taken
  double dense_return = 0;     // sum of the suite's dense reward
  double plan_s_per_step = 0;  // planning wall time per control step
  double windows_per_s = 0;    // candidate windows scored per second of scoring
  double wall_s = 0;
  int64_t windows = 0;
  std::vector<PlannedStep> steps;          // max_steps + 1
  // frames[c][t]: camera c of the environment at step t, when asked for.
  std::vector<std::string> cameras;
  std::vector<std::vector<cv::Mat>> frames;
};

struct EpisodeOptions {
  bool keep_frames = false;  // fill EpisodeResult::frames (renders every step)
  // Called after every executed step (step index, steps in the episode).
  std::function<void(int, int)> progress;
};

// Resets `env` with `seed`, then plans and acts until the episode is done.
absl::StatusOr<EpisodeResult> RunPlannedEpisode(SimEnvironment& env, RewardSource& source,
                                                Planner& planner, uint64_t seed,
                                                const EpisodeOptions& options = {});

// The scripted expert's episode on `seed`, scored step by step by `source`
// (the reference a learned reward's return is normalised by).
absl::StatusOr<EpisodeResult> RunExpertEpisode(SimEnvironment& env, RewardSource& source,
                                               uint64_t seed, bool keep_frames = false);

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_PLANNER_H_
