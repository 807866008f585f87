// The hand-engineered staged dense reward of every task (no rendering): in
// [0, m], rising clearly and nearly monotonically along expert episodes,
// lower at the end of failed rollouts, and falling when a rollout undoes work.
#include <algorithm>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "sim/sim.h"

namespace reds {
namespace {

SimOptions NoCameras() {
  SimOptions options;
  options.cameras.clear();
  return options;
}

// The largest fall of `r` below its running maximum.
double LargestDrop(const std::vector<float>& r) {
  double peak = r.front(), drop = 0;
  for (float v : r) {
    peak = std::max<double>(peak, v);
    drop = std::max(drop, peak - v);
  }
  return drop;
}

void ExpectWithin(const std::vector<float>& r, int m, const std::string& what) {
  for (size_t t = 0; t < r.size(); ++t) {
    ASSERT_GE(r[t], 0.0f) << what << " step " << t;
    ASSERT_LE(r[t], static_cast<float>(m)) << what << " step " << t;
  }
}

// Predicates that must hold for success: all but a final "hold" subtask's.
int NumPredicates(const SimTaskInfo& task) {
  return static_cast<int>(std::count_if(task.predicates.begin(), task.predicates.end(),
                                        [](const std::string& p) { return p != "(stays there)"; }));
}

class SimDenseRewardTest : public ::testing::TestWithParam<std::string> {};

TEST_P(SimDenseRewardTest, ExpertRewardRisesClearlyAndNearlyMonotonicallyWithinZeroToM) {
  auto env = SimEnvironment::Create(GetParam(), NoCameras());
  ASSERT_TRUE(env.ok()) << env.status();
  const int m = (*env)->task().num_subtasks();
  for (uint64_t seed = 100; seed < 120; ++seed) {
    auto episode = RunSimEpisode(**env, SimPolicyKind::kExpert, seed);
    ASSERT_TRUE(episode.ok()) << episode.status();
    const EpisodeInfo& info = episode->info;
    const std::vector<float>& r = info.dense_reward;
    ASSERT_EQ(static_cast<int>(r.size()), info.num_steps) << "one value per frame";
    ExpectWithin(r, m, "seed " + std::to_string(seed));
    EXPECT_LT(r.front(), 1.0f) << "the reset frame is in the first stage, seed " << seed;
    EXPECT_GE(r.back() - r.front(), 0.5f * m) << "seed " << seed;
    // A solved task has completed every predicate: the last stage
    // (m - 1 + closeness for "hold" tasks, m for button_press).
    if (info.success) {
      EXPECT_GE(r.back(), static_cast<float>(NumPredicates((*env)->task()))) << "seed " << seed;
    }
    // Experts settle a few millimetres off the goal after passing through it
    // (up to 0.125 below the peak); nothing worse.
    EXPECT_LE(LargestDrop(r), 0.2) << "seed " << seed;
  }
}

TEST_P(SimDenseRewardTest, FailedRolloutsEndBelowTheExpertOfTheSameSeed) {
  auto env = SimEnvironment::Create(GetParam(), NoCameras());
  ASSERT_TRUE(env.ok()) << env.status();
  const int m = (*env)->task().num_subtasks();
  int failures = 0;
  for (uint64_t seed = 0; seed < 12; ++seed) {
    auto rollout = RunSimEpisode(**env, SimPolicyKind::kSuboptimal, seed);
    ASSERT_TRUE(rollout.ok()) << rollout.status();
    const std::vector<float>& r = rollout->info.dense_reward;
    ASSERT_EQ(static_cast<int>(r.size()), rollout->info.num_steps);
    ExpectWithin(r, m, "rollout seed " + std::to_string(seed));
    if (rollout->info.success) continue;
    ++failures;
    auto expert = RunSimEpisode(**env, SimPolicyKind::kExpert, seed);
    ASSERT_TRUE(expert.ok()) << expert.status();
    ASSERT_TRUE(expert->info.success) << "seed " << seed;
    EXPECT_LT(r.back(), expert->info.dense_reward.back())
        << "seed " << seed << " mode " << rollout->mode;
    // Unsolved: some predicate does not hold at the end.
    EXPECT_LT(r.back(), static_cast<float>(NumPredicates((*env)->task()))) << "seed " << seed;
  }
  EXPECT_GE(failures, 8) << GetParam();
}

std::vector<std::string> TaskNames() {
  std::vector<std::string> names;
  for (const SimTaskInfo& task : ListSimTasks()) names.push_back(task.name);
  return names;
}

INSTANTIATE_TEST_SUITE_P(AllTasks, SimDenseRewardTest, ::testing::ValuesIn(TaskNames()),
                         [](const auto& info) { return info.param; });

TEST(SimDenseRewardRegressionTest, UndoingWorkLowersTheReward) {
  // The reward follows the state (it is not latched like expert labels):
  // rollouts that push the drawer back, slide the cube away or drop the peg
  // fall well below their peak.
  int fell = 0;
  for (const char* task : {"drawer_open", "push", "peg_insert"}) {
    auto env = SimEnvironment::Create(task, NoCameras());
    ASSERT_TRUE(env.ok()) << env.status();
    int fell_here = 0;
    for (uint64_t seed = 0; seed < 15; ++seed) {
      auto rollout = RunSimEpisode(**env, SimPolicyKind::kSuboptimal, seed);
      ASSERT_TRUE(rollout.ok()) << rollout.status();
      if (LargestDrop(rollout->info.dense_reward) >= 0.75) ++fell_here;
    }
    EXPECT_GE(fell_here, 1) << task;
    fell += fell_here;
  }
  EXPECT_GE(fell, 5);
}

// That observations carry the recorded dense reward step by step is checked
// in sim_policy_test (StepByStepPolicyMatchesRunSimEpisode).

}  // namespace
}  // namespace reds
