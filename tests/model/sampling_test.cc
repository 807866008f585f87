// Tests for model/internal/sampling.h: contrastive classes follow the
// distinct instruction, progressive partners skip failure phases, the
// validation split is stratified, the failure-phase target reward, and
// anchors drawn by frame or by subtask group.
#include "model/internal/sampling.h"

#include <algorithm>
#include <cstdint>
#include <random>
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

// 90 windows of a long subtask and 10 of a short one, as in an expert
// episode that holds its last subtask for most of its steps.
std::vector<int64_t> LongAndShortGroups() {
  std::vector<int64_t> group_of(90, 7);
  group_of.insert(group_of.begin() + 40, 10, -3);  // the short group in the middle
  return group_of;
}

double ShareOfShortGroup(const AnchorSampler& sampler, const std::vector<int64_t>& group_of) {
  std::mt19937_64 rng(11);
  int in_short = 0;
  const int draws = 20000;
  for (int i = 0; i < draws; ++i) in_short += group_of[sampler.Draw(rng)] == -3 ? 1 : 0;
  return static_cast<double>(in_short) / draws;
}

TEST(AnchorSamplerTest, ByFrameDrawsAGroupAsOftenAsItHasWindows) {
  const std::vector<int64_t> group_of = LongAndShortGroups();
  const AnchorSampler sampler(group_of, /*by_group=*/false);
  EXPECT_NEAR(ShareOfShortGroup(sampler, group_of), 0.10, 0.01);
}

TEST(AnchorSamplerTest, ByGroupDrawsEveryGroupAlikeAndEveryWindowOfIt) {
  const std::vector<int64_t> group_of = LongAndShortGroups();
  const AnchorSampler sampler(group_of, /*by_group=*/true);
  EXPECT_EQ(sampler.num_groups(), 2u);
  EXPECT_NEAR(ShareOfShortGroup(sampler, group_of), 0.50, 0.02);
  // Every window is drawn, those of the long group too.
  std::mt19937_64 rng(3);
  std::vector<int> seen(group_of.size(), 0);
  for (int i = 0; i < 20000; ++i) ++seen[sampler.Draw(rng)];
  EXPECT_EQ(std::count(seen.begin(), seen.end(), 0), 0);
}

TEST(AnchorSamplerTest, OneGroupByGroupIsByFrame) {
  const std::vector<int64_t> group_of(5, 1);
  const AnchorSampler sampler(group_of, /*by_group=*/true);
  std::mt19937_64 rng(5);
  std::vector<int> seen(5, 0);
  for (int i = 0; i < 5000; ++i) ++seen[sampler.Draw(rng)];
  for (int n : seen) EXPECT_NEAR(n, 1000, 150);
}

}  // namespace
}  // namespace reds
