// Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
// Applications"): a tanh-squashed Gaussian actor, twin Q critics with
// Polyak-averaged target copies, and an entropy temperature alpha tuned
// automatically towards a target entropy (-action_dim by default). Networks
// are LibTorch MLPs on a low-dimensional state; actions lie in [-1, 1]^A.
// No torch in this header: the networks live in sac.cc.
//
//   ASSIGN_OR_RETURN(std::unique_ptr<Sac> agent, Sac::Create(options));
//   agent->Act(state, /*deterministic=*/false)      -> an exploring action
//   agent->Observe(state, action, reward, next_state, terminal)
//   agent->Update()                                  -> one gradient step, its losses
//   agent->Save(dir) / agent->Load(dir)              -> resume a long run
//
// Determinism: the same options (seed included) and the same calls give the
// same actions and weights, in one process or across processes with the same
// number of torch threads. Create seeds the network initialisation through
// torch::manual_seed (the process-wide generator; create agents one at a
// time); everything after that draws from the agent's own generators.
//
// Thread safety: a Sac is not thread-safe; use each from one thread at a time.
// Distinct agents may be used from distinct threads once created.
#ifndef REDS_CLIENT_CONTROL_SAC_H_
#define REDS_CLIENT_CONTROL_SAC_H_

#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"

namespace reds::control {

// One stored transition (a copy; see ReplayBuffer::Get).
struct Transition {
  std::vector<float> state;       // (state_dim)
  std::vector<float> action;      // (action_dim)
  float reward = 0;
  std::vector<float> next_state;  // (state_dim)
  // True only when the episode truly ended at next_state (no bootstrapping
  // from it). An episode cut by a time limit is NOT terminal: its value goes
  // on, so the learner stores such steps with terminal = false.
  bool terminal = false;
};

// A ring buffer of transitions: once `capacity` are held, each Add replaces
// the oldest. Memory grows with use, up to capacity. Thread-compatible.
class ReplayBuffer {
 public:
  ReplayBuffer(int64_t capacity, int state_dim, int action_dim);

  // INVALID_ARGUMENT for a state or action of the wrong size or a non-finite
  // value (nothing is stored then).
  absl::Status Add(absl::Span<const double> state, absl::Span<const double> action, double reward,
                   absl::Span<const double> next_state, bool terminal);

  int64_t size() const { return size_; }
  int64_t capacity() const { return capacity_; }
  int64_t total_added() const { return total_added_; }  // every Add, also the overwritten
  int state_dim() const { return state_dim_; }
  int action_dim() const { return action_dim_; }

  // The i-th transition held, 0 = the oldest, size() - 1 = the newest.
  // Requires 0 <= i < size().
  Transition Get(int64_t i) const;

  // Copies the transitions at storage slots `slots` (each in [0, size()),
  // in any order; uniform sampling draws slots directly) into row-major
  // arrays of slots.size() rows: states and next_states (rows x state_dim),
  // actions (rows x action_dim), rewards and terminals (rows; 1 = terminal).
  void Gather(const std::vector<int64_t>& slots, float* states, float* actions, float* rewards,
              float* next_states, float* terminals) const;

  // A binary image of the buffer (dimensions, ring position, contents) and
  // its inverse. Deserialize: DATA_LOSS for a truncated or foreign image,
  // FAILED_PRECONDITION for other dimensions or a smaller capacity than held.
  std::string Serialize() const;
  absl::Status Deserialize(const std::string& bytes);

 private:
  int64_t capacity_;
  int state_dim_;
  int action_dim_;
  int64_t size_ = 0;
  int64_t next_ = 0;  // storage slot the next Add writes
  int64_t total_added_ = 0;
  std::vector<float> states_, actions_, rewards_, next_states_, terminals_;
};

struct SacOptions {
  int state_dim = 0;   // required, > 0
  int action_dim = 4;  // the suite's (dx, dy, dz, grip)
  std::vector<int> actor_hidden = {256, 256};   // ReLU MLP layer widths
  std::vector<int> critic_hidden = {256, 256};  // each of the twin critics
  double actor_lr = 3e-4;   // Adam
  double critic_lr = 3e-4;  // Adam
  double alpha_lr = 3e-4;   // Adam on log(alpha)
  double gamma = 0.99;      // discount
  double tau = 0.005;       // Polyak rate of the target critics (per update)
  int batch_size = 256;
  double initial_alpha = 0.1;
  bool auto_alpha = true;   // false: alpha stays initial_alpha
  // NaN: -action_dim (the paper's heuristic).
  double target_entropy = std::numeric_limits<double>::quiet_NaN();
  int64_t replay_capacity = 1'000'000;
  // Standardise states by running mean and variance of the states observed
  // (updated by Observe; saved with the agent), clipped to +-10.
  bool normalize_observations = false;
  double log_std_min = -5.0;  // actor's log standard deviation range
  double log_std_max = 2.0;
  uint64_t seed = 0;
  // > 0: Create sets LibTorch's intra-op thread count to this, for the
  // calling thread and process-wide (at::set_num_threads). These MLPs are
  // small: one thread is the fastest beside other work (two were 15x slower
  // than one on 2 busy cores, spinning in OpenMP). 0 leaves it as it is.
  int torch_threads = 1;
};
// INVALID_ARGUMENT naming the offending option.
absl::Status ValidateSacOptions(const SacOptions& options);

// What one Update did (each a mean over the batch).
struct SacLosses {
  double critic = 0;     // MSE of Q1 + MSE of Q2 against the soft Bellman target
  double actor = 0;      // E[alpha log pi(a|s) - min Q(s, a)], a ~ pi
  double alpha_loss = 0; // -E[log alpha (log pi(a|s) + target_entropy)] (0 when fixed)
  double alpha = 0;      // alpha after the step
  double mean_q = 0;     // mean Q1(s, a) on the batch's stored actions
  double entropy = 0;    // -E[log pi(a|s)] of the actor's samples
};

class Sac {
 public:
  // INVALID_ARGUMENT for bad options (ValidateSacOptions).
  static absl::StatusOr<std::unique_ptr<Sac>> Create(const SacOptions& options);
  ~Sac();
  Sac(const Sac&) = delete;
  Sac& operator=(const Sac&) = delete;

  // An action in [-1, 1]^action_dim for `state` (state_dim raw values):
  // tanh of the actor's mean when deterministic, else tanh of a sample.
  // INVALID_ARGUMENT for a wrong size or a non-finite value.
  absl::StatusOr<std::vector<double>> Act(absl::Span<const double> state, bool deterministic);

  // Stores a transition (raw states) and, with normalize_observations,
  // updates the running statistics with `state`. Errors as ReplayBuffer::Add.
  absl::Status Observe(absl::Span<const double> state, absl::Span<const double> action,
                       double reward, absl::Span<const double> next_state, bool terminal);

  // One gradient step of the critics, the actor and alpha on a uniformly
  // sampled batch, then the Polyak update of the target critics.
  // FAILED_PRECONDITION while the buffer holds fewer than batch_size
  // transitions; INTERNAL if LibTorch fails or a loss becomes non-finite.
  absl::StatusOr<SacLosses> Update();

  // min(Q1, Q2)(state, action) of the online critics (diagnostics, tests).
  absl::StatusOr<double> QValue(absl::Span<const double> state, absl::Span<const double> action);

  // Writes the agent to folder `dir` atomically (a complete previous version
  // stays until the new one is in place): networks, target critics, log
  // alpha, the optimisers' moments, the normaliser, the generators' states,
  // the update count and, with `with_replay`, the replay buffer. A loaded
  // agent continues exactly where the saved one was. `user_state` is stored
  // beside it in the same atomic commit (a caller's own progress, so that it
  // can never disagree with the agent's). INTERNAL or RESOURCE_EXHAUSTED
  // (full disk) on failure.
  absl::Status Save(const std::string& dir, bool with_replay = true,
                    const std::string& user_state = "") const;
  // Replaces this agent's state with the one saved in `dir` (the replay
  // buffer too if it was saved; else the buffer is left as it is) and, when
  // `user_state` is given, sets it to what Save stored. NOT_FOUND if `dir`
  // holds no agent; FAILED_PRECONDITION if it was saved with other
  // dimensions or network sizes; DATA_LOSS for damaged files. On error this
  // agent is unchanged.
  absl::Status Load(const std::string& dir, std::string* user_state = nullptr);
  // Whether `dir` holds a saved agent.
  static bool HasSaved(const std::string& dir);

  const SacOptions& options() const { return options_; }
  const ReplayBuffer& replay() const { return replay_; }
  int64_t updates() const { return updates_; }
  double alpha() const;

  class Impl;

 private:
  Sac(const SacOptions& options, std::unique_ptr<Impl> impl);

  const SacOptions options_;  // target_entropy resolved
  std::unique_ptr<Impl> impl_;
  ReplayBuffer replay_;
  std::mt19937_64 sampler_;  // replay batch draws
  int64_t updates_ = 0;
};

}  // namespace reds::control

#endif  // REDS_CLIENT_CONTROL_SAC_H_
