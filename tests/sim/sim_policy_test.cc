// Scripted experts and suboptimal rollouts of every task (no rendering).
#include <algorithm>
#include <map>
#include <set>
#include <string>

#include <gtest/gtest.h>

#include "sim/sim.h"

namespace reds {
namespace {

SimOptions NoCameras() {
  SimOptions options;
  options.cameras.clear();
  return options;
}

class SimTaskPolicyTest : public ::testing::TestWithParam<std::string> {};

TEST_P(SimTaskPolicyTest, ExpertSucceedsOnAtLeast95PercentOf20Seeds) {
  auto env = SimEnvironment::Create(GetParam(), NoCameras());
  ASSERT_TRUE(env.ok()) << env.status();
  const int m = (*env)->task().num_subtasks();
  int successes = 0;
  for (uint64_t seed = 100; seed < 120; ++seed) {
    auto episode = RunSimEpisode(**env, SimPolicyKind::kExpert, seed);
    ASSERT_TRUE(episode.ok()) << episode.status();
    const EpisodeInfo& info = episode->info;
    successes += info.success;
    EXPECT_EQ(info.source, EpisodeSource::kExpert);
    EXPECT_EQ(info.num_steps, (*env)->options().max_steps + 1);
    EXPECT_EQ(info.labels.front(), 0) << "seed " << seed;
    EXPECT_TRUE(std::is_sorted(info.labels.begin(), info.labels.end()))
        << "expert labels must not decrease, seed " << seed;
    EXPECT_EQ(info.labels.back(), m - 1) << "seed " << seed;
    // The honest predicates agree with the latched labels: an expert never
    // undoes a subtask (the peg grasp once flickered off mid-carry).
    EXPECT_EQ(episode->honest_labels, info.labels) << "seed " << seed;
    // Every subtask appears: the segmentation has m segments.
    EXPECT_EQ(std::set<int>(info.labels.begin(), info.labels.end()).size(),
              static_cast<size_t>(m))
        << "seed " << seed;
    if (info.success) {
      EXPECT_EQ(info.failed_from, -1);
    }
  }
  EXPECT_GE(successes, 19) << GetParam();
}

TEST_P(SimTaskPolicyTest, SuboptimalRolloutsMostlyFailAndReachASpreadOfSubtasks) {
  auto env = SimEnvironment::Create(GetParam(), NoCameras());
  ASSERT_TRUE(env.ok()) << env.status();
  const int m = (*env)->task().num_subtasks();
  int failures = 0;
  std::set<int> max_labels;
  for (uint64_t seed = 0; seed < 12; ++seed) {
    auto episode = RunSimEpisode(**env, SimPolicyKind::kSuboptimal, seed);
    ASSERT_TRUE(episode.ok()) << episode.status();
    const EpisodeInfo& info = episode->info;
    EXPECT_EQ(info.source, EpisodeSource::kRollout);
    EXPECT_EQ(info.labels, episode->honest_labels) << "rollouts are labelled honestly";
    for (int label : info.labels) {
      EXPECT_GE(label, 0);
      EXPECT_LT(label, m);
    }
    max_labels.insert(*std::max_element(info.labels.begin(), info.labels.end()));
    if (!info.success) {
      ++failures;
      EXPECT_GE(info.failed_from, 0);
      EXPECT_LT(info.failed_from, info.num_steps);
    }
  }
  EXPECT_GE(failures, 8) << GetParam();
  EXPECT_GE(max_labels.size(), 2u) << GetParam();
}

std::vector<std::string> TaskNames() {
  std::vector<std::string> names;
  for (const SimTaskInfo& task : ListSimTasks()) names.push_back(task.name);
  return names;
}

INSTANTIATE_TEST_SUITE_P(AllTasks, SimTaskPolicyTest, ::testing::ValuesIn(TaskNames()),
                         [](const auto& info) { return info.param; });

TEST(SimSuboptimalTest, FailuresComeInVariedWaysAndLabelsCanGoBack) {
  std::map<std::string, int> modes;
  int went_back = 0;
  for (const char* task : {"drawer_open", "peg_insert", "door_close"}) {
    auto env = SimEnvironment::Create(task, NoCameras());
    ASSERT_TRUE(env.ok());
    for (uint64_t seed = 0; seed < 15; ++seed) {
      auto episode = RunSimEpisode(**env, SimPolicyKind::kSuboptimal, seed);
      ASSERT_TRUE(episode.ok());
      modes[episode->mode]++;
      const auto& labels = episode->info.labels;
      for (size_t t = 1; t < labels.size(); ++t) {
        if (labels[t] < labels[t - 1]) {
          ++went_back;
          break;
        }
      }
    }
  }
  EXPECT_GE(modes.size(), 5u);  // noise, stop(_retreat), back, wrong_target, random
  EXPECT_GE(went_back, 3);
}

// Driving the environment step by step with the policy reproduces the
// recorded episode: actions, states, and the dense reward of every frame
// (stage index = subtasks completed now, plus progress in [0, 1]).
TEST(SimPolicyTest, StepByStepPolicyMatchesRunSimEpisode) {
  struct Case {
    const char* task;
    uint64_t seed;
    int steps;
  };
  for (const Case& c : {Case{"button_press", 9, 60}, Case{"peg_insert", 4, 80}}) {
    SCOPED_TRACE(c.task);
    SimOptions options = NoCameras();
    options.max_steps = c.steps;
    auto env = SimEnvironment::Create(c.task, options);
    ASSERT_TRUE(env.ok());
    auto episode = RunSimEpisode(**env, SimPolicyKind::kExpert, c.seed);
    ASSERT_TRUE(episode.ok());
    auto obs = (*env)->Reset(c.seed);
    ASSERT_TRUE(obs.ok());
    EXPECT_EQ(static_cast<float>(obs->dense_reward), episode->info.dense_reward[0]);
    auto policy = MakeSimPolicy(**env, SimPolicyKind::kExpert, c.seed);
    EXPECT_EQ(policy->mode(), "expert");
    for (int t = 0; t < options.max_steps; ++t) {
      auto action = policy->Act(*obs);
      EXPECT_EQ(action, episode->actions[t]) << t;
      obs = (*env)->Step(action);
      ASSERT_TRUE(obs.ok());
      ASSERT_EQ(static_cast<float>(obs->dense_reward), episode->info.dense_reward[t + 1]) << t;
      EXPECT_GE(obs->dense_reward, obs->completed) << t;
      EXPECT_LE(obs->dense_reward, obs->completed + 1) << t;
    }
    EXPECT_EQ(obs->state, episode->states.back());
  }
}

}  // namespace
}  // namespace reds
