// Tests for model/internal/sampling.h: contrastive classes follow the
// distinct instruction, progressive partners skip failure phases, the
// validation split is stratified, and the failure-phase target reward.
#include "model/internal/sampling.h"

#include <algorithm>
#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

TEST(SubtaskClassesTest, SharedInstructionsShareAClass) {
  // door_open and door_close start with the same instruction.
  const SubtaskClasses classes = BuildSubtaskClasses({
      {"a robot arm grabbing the door handle.", "opening a door.", "holding after opening."},
      {"a robot arm grabbing the door handle.", "closing a door.", "holding after closing."},
  });
  ASSERT_EQ(classes.instructions.size(), 5u);
  EXPECT_EQ(classes.classes[0], (std::vector<int>{0, 1, 2}));
  EXPECT_EQ(classes.classes[1], (std::vector<int>{0, 3, 4}));
  EXPECT_EQ(classes.instructions[3], "closing a door.");
}

TEST(SubtaskClassesTest, RepeatedInstructionWithinATask) {
  const SubtaskClasses classes = BuildSubtaskClasses({{"push.", "push.", "hold."}});
  EXPECT_EQ(classes.classes[0], (std::vector<int>{0, 0, 1}));
  EXPECT_EQ(classes.instructions.size(), 2u);
}

EpisodeInfo Info(int steps, int failed_from) {
  EpisodeInfo info;
  info.num_steps = steps;
  info.labels.assign(static_cast<size_t>(steps), 0);
  info.failed_from = failed_from;
  return info;
}

TEST(ProgressivePartnerTest, LaterStepClampedToTheEnd) {
  const EpisodeInfo info = Info(10, -1);
  EXPECT_EQ(ProgressivePartnerStep(info, 2, 3), 5);
  EXPECT_EQ(ProgressivePartnerStep(info, 8, 19), 9);
  EXPECT_EQ(ProgressivePartnerStep(info, 9, 5), -1);  // no later step
}

TEST(ProgressivePartnerTest, PartnerInAFailurePhaseIsRejected) {
  const EpisodeInfo info = Info(20, 8);
  EXPECT_EQ(ProgressivePartnerStep(info, 2, 5), 7);
  EXPECT_EQ(ProgressivePartnerStep(info, 2, 6), -1);
  EXPECT_EQ(ProgressivePartnerStep(info, 5, 19), -1);
}

TEST(ProgressivePartnerTest, UnlabelledPartnerIsRejected) {
  EpisodeInfo info = Info(10, -1);
  info.labels[6] = kUnlabelled;
  EXPECT_EQ(ProgressivePartnerStep(info, 3, 3), -1);
}

TEST(ValidationSplitTest, StratifiedBySourceAndSeeded) {
  std::vector<EpisodeSource> sources(30, EpisodeSource::kExpert);
  sources.resize(40, EpisodeSource::kRollout);
  const std::vector<int> val = ValidationSplit(sources, 0.1, 7);
  int experts = 0, rollouts = 0;
  for (int i : val) (i < 30 ? experts : rollouts)++;
  EXPECT_EQ(experts, 3);
  EXPECT_EQ(rollouts, 1);
  EXPECT_TRUE(std::is_sorted(val.begin(), val.end()));
  EXPECT_EQ(ValidationSplit(sources, 0.1, 7), val);
  EXPECT_NE(ValidationSplit(sources, 0.1, 8), val);
}

TEST(ValidationSplitTest, SmallAndDisabledCases) {
  EXPECT_TRUE(ValidationSplit({EpisodeSource::kExpert}, 0.5, 0).empty());
  EXPECT_TRUE(ValidationSplit(std::vector<EpisodeSource>(5, EpisodeSource::kExpert), 0.0, 0).empty());
  // One expert and one rollout: each group is too small to give one away.
  EXPECT_TRUE(ValidationSplit({EpisodeSource::kExpert, EpisodeSource::kRollout}, 0.5, 0).empty());
  // Never the whole dataset.
  EXPECT_EQ(ValidationSplit(std::vector<EpisodeSource>(3, EpisodeSource::kExpert), 0.9, 0).size(), 2u);
}

TEST(TrainingTargetRewardTest, FailurePhaseByConvention) {
  EpisodeInfo info = Info(6, 3);
  info.labels = {0, 1, 1, 1, 0, 0};
  EXPECT_EQ(TrainingTargetReward(info, 1, true), 2.0f);
  EXPECT_EQ(TrainingTargetReward(info, 4, true), -1.0f);
  EXPECT_EQ(TrainingTargetReward(info, 3, false), 2.0f);
  EXPECT_EQ(TrainingTargetReward(info, 4, false), 1.0f);
}

}  // namespace
}  // namespace reds
