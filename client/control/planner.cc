// The sampling planner (MPPI / CEM) and the planned and expert episodes.
#include "client/control/planner.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <future>
#include <limits>
#include <numeric>
#include <utility>

#include "absl/strings/str_cat.h"
#include "model/status_macros.h"

namespace reds::control {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

double StandardNormal(std::mt19937_64& rng) {
  // Box-Muller on the generator's raw bits: the same draws on every platform.
  const double u1 = (static_cast<double>(rng() >> 11) + 1.0) * (1.0 / 9007199254740993.0);
  const double u2 = static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

// Restores the environment's rendering switch when it goes out of scope.
class RenderingScope {
 public:
  RenderingScope(SimEnvironment& env, bool on) : env_(env), before_(env.rendering()) {
    env_.set_rendering(on);
  }
  ~RenderingScope() { env_.set_rendering(before_); }

 private:
  SimEnvironment& env_;
  bool before_;
};

// The indices of `candidates` with the k highest returns, best first.
std::vector<size_t> Best(std::vector<size_t> candidates, const std::vector<double>& returns,
                         size_t k) {
  k = std::min(k, candidates.size());
  std::partial_sort(candidates.begin(), candidates.begin() + k, candidates.end(),
                    [&](size_t a, size_t b) { return returns[a] > returns[b]; });
  candidates.resize(k);
  return candidates;
}

PlannedStep Record(const SimObservation& obs, const StepReward& reward) {
  PlannedStep s;
  s.reward = reward.reward;
  s.inferred_subtask = reward.subtask;
  s.flagged_failed = reward.failed;
  s.true_subtask = obs.subtask;
  s.completed = obs.completed;
  s.dense_reward = obs.dense_reward;
  s.success = obs.success;
  s.state = obs.state;
  return s;
}

void Keep(const SimObservation& obs, EpisodeResult* result) {
  result->frames.resize(obs.frames.size());
  for (size_t c = 0; c < obs.frames.size(); ++c) result->frames[c].push_back(obs.frames[c].clone());
}

void Finish(const SimObservation& last, EpisodeResult* result) {
  result->success = last.success;
  for (const PlannedStep& s : result->steps) {
    result->subtasks_reached = std::max(result->subtasks_reached, s.completed);
    result->dense_return += s.dense_reward;
  }
  for (size_t t = 1; t < result->steps.size(); ++t) result->episode_return += result->steps[t].reward;
}

}  // namespace

absl::Status PlannerOptions::Validate() const {
  if (method != "mppi" && method != "cem") {
    return absl::InvalidArgumentError(absl::StrCat("method must be mppi or cem, got '", method, "'"));
  }
  if (candidates < 2 || candidates > 4096) {
    return absl::InvalidArgumentError(absl::StrCat("candidates must be in [2, 4096], got ", candidates));
  }
  if (horizon < 1 || horizon > 1000) {
    return absl::InvalidArgumentError(absl::StrCat("horizon must be in [1, 1000], got ", horizon));
  }
  if (replan_every < 1 || replan_every > horizon) {
    return absl::InvalidArgumentError(
        absl::StrCat("replan_every must be in [1, horizon = ", horizon, "], got ", replan_every));
  }
  if (iterations < 1 || iterations > 100) {
    return absl::InvalidArgumentError(absl::StrCat("iterations must be in [1, 100], got ", iterations));
  }
  if (!(init_std > 0) || !(min_std >= 0) || min_std > init_std) {
    return absl::InvalidArgumentError("need init_std > 0 and 0 <= min_std <= init_std");
  }
  if (!(temperature > 0)) return absl::InvalidArgumentError("temperature must be > 0");
  if (keep_elites < 0 || keep_elites >= candidates) {
    return absl::InvalidArgumentError(
        absl::StrCat("keep_elites must be in [0, candidates), got ", keep_elites));
  }
  if (elites < 1 || elites > candidates) {
    return absl::InvalidArgumentError(absl::StrCat("elites must be in [1, candidates], got ", elites));
  }
  if (!(smoothing >= 0 && smoothing < 1)) {
    return absl::InvalidArgumentError("smoothing must be in [0, 1)");
  }
  if (execute != "mean" && execute != "best") {
    return absl::InvalidArgumentError(absl::StrCat("execute must be mean or best, got '", execute, "'"));
  }
  if (!(discount > 0 && discount <= 1)) return absl::InvalidArgumentError("discount must be in (0, 1]");
  if (score_chunks < 1 || score_chunks > 1024) {
    return absl::InvalidArgumentError(absl::StrCat("score_chunks must be in [1, 1024], got ", score_chunks));
  }
  return absl::OkStatus();
}

Planner::Planner(PlannerOptions options) : options_(std::move(options)) {}

void Planner::Reset(uint64_t seed) {
  rng_.seed(seed ^ 0xC0FFEE1234567ull);
  mean_.clear();
  std_.clear();
  kept_.clear();
}

std::vector<Action> Planner::Sample(const std::vector<Action>& mean,
                                    const std::vector<Action>& std) {
  std::vector<Action> out(mean.size());
  Action noise = {0, 0, 0, 0};
  const double a = options_.smoothing;
  const double b = std::sqrt(1.0 - a * a);
  for (size_t t = 0; t < mean.size(); ++t) {
    for (int k = 0; k < 4; ++k) {
      noise[k] = t == 0 ? StandardNormal(rng_) : a * noise[k] + b * StandardNormal(rng_);
      out[t][k] = std::clamp(mean[t][k] + std[t][k] * noise[k], -1.0, 1.0);
    }
  }
  return out;
}

absl::StatusOr<std::vector<Action>> Planner::Plan(SimEnvironment& env, RewardSource& source,
                                                  PlanStats* stats) {
  RETURN_IF_ERROR(options_.Validate());
  const int steps_left = env.options().max_steps - env.step_count();
  if (steps_left <= 0) return absl::FailedPreconditionError("the episode is done");
  const int horizon = std::min(options_.horizon, steps_left);
  ASSIGN_OR_RETURN(SimSnapshot snapshot, env.Snapshot());
  // The warm start: the previous plan shifted (Plan drops what was
  // executed), extended with zeros; new steps start at the full spread.
  mean_.resize(horizon, Action{0, 0, 0, 0});
  const Action init = {options_.init_std, options_.init_std, options_.init_std, options_.init_std};
  std_.assign(horizon, init);
  PlanStats local;
  std::vector<Action> best_sequence;
  double best_seen = -std::numeric_limits<double>::infinity();
  {
    RenderingScope rendering(env, source.needs_frames());
    for (int iteration = 0; iteration < options_.iterations; ++iteration) {
      std::vector<std::vector<Action>> sequences;
      sequences.push_back(mean_);  // the current plan itself competes too
      if (iteration == 0) {
        for (std::vector<Action>& seq : kept_) {
          seq.resize(horizon, seq.empty() ? Action{0, 0, 0, 0} : seq.back());
          if (static_cast<int>(sequences.size()) < options_.candidates) sequences.push_back(seq);
        }
        kept_.clear();
      }
      while (static_cast<int>(sequences.size()) < options_.candidates) {
        sequences.push_back(Sample(mean_, std_));
      }
      // Simulate the candidates from the snapshot in `score_chunks` batches;
      // while the reward source scores one batch (on another thread: the
      // service does the work), the next one is simulated and rendered.
      const size_t n = sequences.size();
      const size_t chunks =
          source.needs_frames() ? std::clamp<size_t>(options_.score_chunks, 1, n) : 1;
      std::vector<std::vector<size_t>> chunk_ids(chunks);  // candidates with >= 1 step
      std::vector<std::vector<std::vector<SimObservation>>> chunk_futures(chunks);
      std::vector<absl::StatusOr<std::vector<std::vector<StepReward>>>> chunk_rewards(
          chunks, absl::InternalError("not scored"));
      std::vector<double> chunk_score_s(chunks, 0.0);
      auto score = [&](size_t c) {
        const auto t = Clock::now();
        chunk_rewards[c] = source.ScoreCandidates(chunk_futures[c]);
        chunk_score_s[c] = Seconds(t);
      };
      {
        std::future<void> in_flight;  // declared after what it reads: joined first
        for (size_t c = 0; c < chunks; ++c) {
          const auto t0 = Clock::now();
          for (size_t k = c * n / chunks; k < (c + 1) * n / chunks; ++k) {
            RETURN_IF_ERROR(env.Restore(snapshot));
            std::vector<SimObservation> future;
            for (const Action& a : sequences[k]) {
              absl::StatusOr<SimObservation> obs = env.Step(a);
              if (!obs.ok()) break;  // an unstable future ends there
              future.push_back(*std::move(obs));
            }
            if (future.empty()) continue;
            chunk_ids[c].push_back(k);
            chunk_futures[c].push_back(std::move(future));
          }
          local.simulate_s += Seconds(t0);
          if (in_flight.valid()) in_flight.wait();
          if (chunk_futures[c].empty()) continue;
          if (chunks == 1) {
            score(c);
          } else {
            in_flight = std::async(std::launch::async, score, c);
          }
        }
      }
      std::vector<size_t> scored;
      std::vector<std::vector<StepReward>> scored_rewards;
      absl::Status failure;
      for (size_t c = 0; c < chunks; ++c) {
        local.score_s += chunk_score_s[c];
        if (chunk_ids[c].empty()) continue;
        if (!chunk_rewards[c].ok()) {
          failure = chunk_rewards[c].status();
          break;
        }
        for (size_t i = 0; i < chunk_ids[c].size(); ++i) {
          scored.push_back(chunk_ids[c][i]);
          scored_rewards.push_back(std::move((*chunk_rewards[c])[i]));
        }
      }
      if (!failure.ok()) {
        RETURN_IF_ERROR(env.Restore(snapshot));
        return failure;
      }
      if (scored.empty()) {
        RETURN_IF_ERROR(env.Restore(snapshot));
        return absl::InternalError("every candidate future failed to simulate");
      }
      std::vector<double> returns(sequences.size(), -std::numeric_limits<double>::infinity());
      for (size_t i = 0; i < scored.size(); ++i) {
        double j = 0, w = 1;
        for (const StepReward& r : scored_rewards[i]) {
          j += w * r.reward;
          w *= options_.discount;
          ++local.windows;
        }
        returns[scored[i]] = j;
      }
      // The update.
      double best = -std::numeric_limits<double>::infinity();
      double worst = std::numeric_limits<double>::infinity();
      double sum = 0;
      for (size_t k : scored) {
        best = std::max(best, returns[k]);
        worst = std::min(worst, returns[k]);
        sum += returns[k];
      }
      local.best_return = std::max(best, best_seen);
      local.mean_return = sum / scored.size();
      for (size_t k : scored) {
        if (returns[k] > best_seen) {
          best_seen = returns[k];
          best_sequence = sequences[k];
        }
      }
      std::vector<double> weight(sequences.size(), 0.0);
      if (options_.method == "mppi") {
        const double lambda = options_.temperature * std::max(best - worst, 1e-9);
        for (size_t k : scored) weight[k] = std::exp((returns[k] - best) / lambda);
      } else {
        for (size_t k : Best(scored, returns, options_.elites)) weight[k] = 1.0;
      }
      const double total = std::accumulate(weight.begin(), weight.end(), 0.0);
      std::vector<Action> mean(horizon, Action{0, 0, 0, 0});
      std::vector<Action> var(horizon, Action{0, 0, 0, 0});
      for (size_t k = 0; k < sequences.size(); ++k) {
        if (weight[k] == 0) continue;
        for (int t = 0; t < horizon; ++t) {
          for (int d = 0; d < 4; ++d) mean[t][d] += weight[k] / total * sequences[k][t][d];
        }
      }
      if (options_.method == "cem") {
        for (size_t k = 0; k < sequences.size(); ++k) {
          if (weight[k] == 0) continue;
          for (int t = 0; t < horizon; ++t) {
            for (int d = 0; d < 4; ++d) {
              const double e = sequences[k][t][d] - mean[t][d];
              var[t][d] += weight[k] / total * e * e;
            }
          }
        }
        for (int t = 0; t < horizon; ++t) {
          for (int d = 0; d < 4; ++d) {
            std_[t][d] = std::clamp(std::sqrt(var[t][d]), options_.min_std, options_.init_std);
          }
        }
      }
      mean_ = std::move(mean);
      if (options_.keep_elites > 0 && iteration + 1 == options_.iterations) {
        for (size_t k : Best(scored, returns, options_.keep_elites)) kept_.push_back(sequences[k]);
      }
    }
  }
  RETURN_IF_ERROR(env.Restore(snapshot));
  // The best sequence stays the plan the next replan warm-starts from.
  if (options_.execute == "best" && !best_sequence.empty()) mean_ = best_sequence;
  const int execute = std::min(options_.replan_every, horizon);
  std::vector<Action> actions(mean_.begin(), mean_.begin() + execute);
  mean_.erase(mean_.begin(), mean_.begin() + execute);
  for (std::vector<Action>& seq : kept_) seq.erase(seq.begin(), seq.begin() + std::min<size_t>(execute, seq.size()));
  if (stats != nullptr) *stats = local;
  return actions;
}

namespace {

// One episode: Reset(seed), then `act` chooses the next actions (one or
// more) from the latest observation until the episode is done; each step's
// observation goes to the reward source. `act` may add to *plan_s, *score_s
// and *windows (planners).
using ActFn = std::function<absl::StatusOr<std::vector<Action>>(const SimObservation&, double* plan_s,
                                                                double* score_s, int64_t* windows)>;
absl::StatusOr<EpisodeResult> RunEpisode(SimEnvironment& env, RewardSource& source, uint64_t seed,
                                         const EpisodeOptions& options,
                                         const std::function<void(const SimObservation&)>& on_reset,
                                         const ActFn& act) {
  const auto start = Clock::now();
  RenderingScope rendering(env, source.needs_frames() || options.keep_frames);
  ASSIGN_OR_RETURN(SimObservation obs, env.Reset(seed));
  on_reset(obs);
  RETURN_IF_ERROR(source.BeginEpisode(obs));
  EpisodeResult result;
  result.task = env.task().name;
  result.seed = seed;
  result.source = source.name();
  result.cameras = env.options().cameras;
  result.steps.push_back(Record(obs, StepReward{}));
  if (options.keep_frames) Keep(obs, &result);
  double plan_s = 0, score_s = 0;
  const int total = env.options().max_steps;
  while (!obs.done) {
    ASSIGN_OR_RETURN(std::vector<Action> actions, act(obs, &plan_s, &score_s, &result.windows));
    for (const Action& a : actions) {
      result.steps.back().action = a;
      ASSIGN_OR_RETURN(obs, env.Step(a));
      ASSIGN_OR_RETURN(StepReward reward, source.Step(obs));
      result.steps.push_back(Record(obs, reward));
      if (options.keep_frames) Keep(obs, &result);
      if (options.progress) options.progress(obs.step, total);
      if (obs.done) break;
    }
  }
  Finish(obs, &result);
  const int control_steps = static_cast<int>(result.steps.size()) - 1;
  result.plan_s_per_step = control_steps > 0 ? plan_s / control_steps : 0;
  // Only a source that reads frames scores windows; the others read the state.
  result.windows_per_s = source.needs_frames() && score_s > 0 ? result.windows / score_s : 0;
  result.wall_s = Seconds(start);
  return result;
}

}  // namespace

absl::StatusOr<EpisodeResult> RunPlannedEpisode(SimEnvironment& env, RewardSource& source,
                                                Planner& planner, uint64_t seed,
                                                const EpisodeOptions& options) {
  return RunEpisode(
      env, source, seed, options, [&](const SimObservation&) { planner.Reset(seed); },
      [&](const SimObservation&, double* plan_s, double* score_s,
          int64_t* windows) -> absl::StatusOr<std::vector<Action>> {
        PlanStats stats;
        const auto t0 = Clock::now();
        absl::StatusOr<std::vector<Action>> actions = planner.Plan(env, source, &stats);
        *plan_s += Seconds(t0);
        *score_s += stats.score_s;
        *windows += stats.windows;
        return actions;
      });
}

absl::StatusOr<EpisodeResult> RunExpertEpisode(SimEnvironment& env, RewardSource& source,
                                               uint64_t seed, bool keep_frames) {
  std::unique_ptr<SimPolicy> expert;
  EpisodeOptions options;
  options.keep_frames = keep_frames;
  return RunEpisode(
      env, source, seed, options,
      [&](const SimObservation&) { expert = MakeSimPolicy(env, SimPolicyKind::kExpert, seed); },
      [&](const SimObservation& obs, double*, double*,
          int64_t*) -> absl::StatusOr<std::vector<Action>> {
        return std::vector<Action>{expert->Act(obs)};
      });
}

}  // namespace reds::control
