// Tests of SimEnvironment::Snapshot / Restore: a restore followed by the same
// actions gives bit-identical observations and frames, on every task, with
// visual variants, across environments, and the errors.
#include <array>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "opencv2/core.hpp"
#include "sim/sim.h"

namespace reds {
namespace {

SimOptions Cameras(std::vector<std::string> cameras) {
  SimOptions options;
  options.cameras = std::move(cameras);
  return options;
}

// A fixed pseudo-random action sequence (the same for every call).
std::vector<std::array<double, 4>> Actions(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::vector<std::array<double, 4>> actions(n);
  for (auto& a : actions) a = {u(rng), u(rng), u(rng), u(rng)};
  return actions;
}

bool SameImage(const cv::Mat& a, const cv::Mat& b) {
  if (a.size() != b.size() || a.type() != b.type()) return false;
  return cv::countNonZero(cv::Mat(a != b).reshape(1)) == 0;
}

// Every field of two observations, bit for bit.
void ExpectSame(const SimObservation& a, const SimObservation& b, const std::string& where) {
  ASSERT_EQ(a.state.size(), b.state.size()) << where;
  for (size_t i = 0; i < a.state.size(); ++i) {
    // Bitwise: a restored state is the same state, not a close one.
    EXPECT_EQ(a.state[i], b.state[i]) << where << " state[" << i << "]";
  }
  EXPECT_EQ(a.dense_reward, b.dense_reward) << where;
  EXPECT_EQ(a.completed, b.completed) << where;
  EXPECT_EQ(a.subtask, b.subtask) << where;
  EXPECT_EQ(a.success, b.success) << where;
  EXPECT_EQ(a.done, b.done) << where;
  EXPECT_EQ(a.step, b.step) << where;
  ASSERT_EQ(a.frames.size(), b.frames.size()) << where;
  for (size_t c = 0; c < a.frames.size(); ++c) {
    EXPECT_TRUE(SameImage(a.frames[c], b.frames[c])) << where << " camera " << c;
  }
}

std::vector<SimObservation> StepAll(SimEnvironment& env,
                                    const std::vector<std::array<double, 4>>& actions) {
  std::vector<SimObservation> out;
  for (const auto& a : actions) {
    auto obs = env.Step(a);
    EXPECT_TRUE(obs.ok()) << obs.status();
    if (!obs.ok()) break;
    out.push_back(*std::move(obs));
  }
  return out;
}

// Expert-free: random actions reach contacts on most tasks within 40 steps
// (the gripper starts above the table and moves 1.2 cm per step).
TEST(SimSnapshotTest, RestoreThenSameActionsIsBitIdenticalOnEveryTask) {
  for (const SimTaskInfo& info : ListSimTasks()) {
    SCOPED_TRACE(info.name);
    auto env = SimEnvironment::Create(info.name, Cameras({}));
    ASSERT_TRUE(env.ok()) << env.status();
    ASSERT_TRUE((*env)->Reset(11).ok());
    ASSERT_TRUE(StepAll(**env, Actions(25, 1)).size() == 25u);
    auto snapshot = (*env)->Snapshot();
    ASSERT_TRUE(snapshot.ok()) << snapshot.status();
    EXPECT_EQ(snapshot->step(), 25);
    const auto tail = Actions(40, 2);
    const std::vector<SimObservation> first = StepAll(**env, tail);
    // Another episode in between: the restore must bring back its draws too.
    ASSERT_TRUE((*env)->Reset(12345).ok());
    StepAll(**env, Actions(5, 3));
    ASSERT_TRUE((*env)->Restore(*snapshot).ok());
    EXPECT_EQ((*env)->step_count(), 25);
    EXPECT_EQ((*env)->seed(), 11u);
    const std::vector<SimObservation> second = StepAll(**env, tail);
    ASSERT_EQ(first.size(), second.size());
    for (size_t t = 0; t < first.size(); ++t) {
      ExpectSame(first[t], second[t], info.name + " step " + std::to_string(t));
    }
  }
}

TEST(SimSnapshotTest, FramesAndVariantsAreRestoredIntoAnotherEnvironment) {
  SimOptions options = Cameras({"front", "wrist"});
  options.variants.lighting = options.variants.camera_pose = true;
  options.variants.table_colour = options.variants.distractors = true;
  auto a = SimEnvironment::Create("push", options);
  if (!a.ok() && a.status().code() == absl::StatusCode::kUnavailable) {
    GTEST_SKIP() << "no headless OpenGL: " << a.status();
  }
  ASSERT_TRUE(a.ok()) << a.status();
  auto b = SimEnvironment::Create("push", options);
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_TRUE((*a)->Reset(7).ok());
  StepAll(**a, Actions(10, 4));
  auto snapshot = (*a)->Snapshot();
  ASSERT_TRUE(snapshot.ok());
  // The observation at the snapshot itself is reproduced without a step.
  auto here = (*a)->Observe();
  ASSERT_TRUE(here.ok());
  ASSERT_TRUE((*b)->Reset(99).ok());  // other draws: other colours, camera, goal
  ASSERT_TRUE((*b)->Restore(*snapshot).ok());
  auto there = (*b)->Observe();
  ASSERT_TRUE(there.ok());
  ExpectSame(*here, *there, "at the snapshot");
  const auto tail = Actions(12, 5);
  const auto first = StepAll(**a, tail);
  const auto second = StepAll(**b, tail);
  ASSERT_EQ(first.size(), second.size());
  for (size_t t = 0; t < first.size(); ++t) {
    ExpectSame(first[t], second[t], "step " + std::to_string(t));
  }
  // A copy of a snapshot restores the same state.
  SimSnapshot copy = *snapshot;
  ASSERT_TRUE((*b)->Restore(copy).ok());
  ExpectSame(first.front(), StepAll(**b, {tail.front()}).front(), "from a copy");
}

TEST(SimSnapshotTest, RestoringAfterTheEpisodeEndedAllowsStepsAgain) {
  SimOptions options = Cameras({});
  options.max_steps = 6;
  auto env = SimEnvironment::Create("drawer_open", options);
  ASSERT_TRUE(env.ok());
  ASSERT_TRUE((*env)->Reset(3).ok());
  StepAll(**env, Actions(2, 6));
  auto snapshot = (*env)->Snapshot();
  ASSERT_TRUE(snapshot.ok());
  StepAll(**env, Actions(4, 7));
  EXPECT_EQ((*env)->Step({0, 0, 0, 0}).status().code(), absl::StatusCode::kFailedPrecondition);
  ASSERT_TRUE((*env)->Restore(*snapshot).ok());
  auto obs = (*env)->Step({0, 0, 0, 0});
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_EQ(obs->step, 3);
  EXPECT_FALSE(obs->done);
}

TEST(SimSnapshotTest, Errors) {
  auto drawer = SimEnvironment::Create("drawer_open", Cameras({}));
  auto closer = SimEnvironment::Create("drawer_close", Cameras({}));  // same scene, other task
  auto push = SimEnvironment::Create("push", Cameras({}));
  ASSERT_TRUE(drawer.ok() && closer.ok() && push.ok());
  EXPECT_EQ((*drawer)->Snapshot().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ((*drawer)->Observe().status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ((*drawer)->Restore(SimSnapshot()).code(), absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE((*drawer)->Reset(1).ok());
  auto snapshot = (*drawer)->Snapshot();
  ASSERT_TRUE(snapshot.ok());
  ASSERT_TRUE((*push)->Reset(1).ok());
  const auto before = (*push)->Observe();
  absl::Status wrong_task = (*push)->Restore(*snapshot);
  EXPECT_EQ(wrong_task.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(wrong_task.message().find("drawer_open"), std::string::npos) << wrong_task;
  EXPECT_EQ((*closer)->Restore(*snapshot).code(), absl::StatusCode::kInvalidArgument);
  // A refused restore leaves the environment as it was.
  const auto after = (*push)->Observe();
  ASSERT_TRUE(before.ok() && after.ok());
  ExpectSame(*before, *after, "after a refused restore");
}

}  // namespace
}  // namespace reds
