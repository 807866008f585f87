// Tests for model/cursor.h on hand-built similarity sequences.
#include "model/cursor.h"

#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

using Scores = std::vector<std::vector<double>>;

TEST(SubtaskCursorTest, StartsAtZero) {
  SubtaskCursor cursor(3, CursorOptions{});
  EXPECT_EQ(cursor.subtask(), 0);
  EXPECT_FALSE(cursor.failed());
}

TEST(SubtaskCursorTest, AdvancesOneStepAtATimeWithoutSkipping) {
  SubtaskCursor cursor(3, CursorOptions{});
  // Subtask 2 scores highest, but the next subtask (1) does not beat the
  // current one (0): no move, and certainly no jump to 2.
  EXPECT_EQ(cursor.Update({0.5, 0.1, 0.9}), 0);
  // Subtask 1 beats 0 and subtask 2 is even higher: move to 1 only.
  EXPECT_EQ(cursor.Update({0.1, 0.2, 0.9}), 1);
  EXPECT_EQ(cursor.subtask(), 1);
  // Now 2 beats 1.
  EXPECT_EQ(cursor.Update({0.1, 0.2, 0.9}), 2);
}

TEST(SubtaskCursorTest, TieDoesNotAdvance) {
  SubtaskCursor cursor(2, CursorOptions{});
  EXPECT_EQ(cursor.Update({0.4, 0.4}), 0);
}

TEST(SubtaskCursorTest, ThresholdBlocksAnAdvance) {
  CursorOptions options;
  options.advance_thresholds = {0.0, 0.6, 0.6};
  SubtaskCursor cursor(3, options);
  // s_1 = 0.5 beats s_0 = 0.1 but not T_1 = 0.6.
  EXPECT_EQ(cursor.Update({0.1, 0.5, 0.0}), 0);
  // Equal to the threshold is not above it.
  EXPECT_EQ(cursor.Update({0.1, 0.6, 0.0}), 0);
  EXPECT_EQ(cursor.Update({0.1, 0.7, 0.0}), 1);
  // s_2 = 0.55 beats s_1 = 0.3 but not T_2.
  EXPECT_EQ(cursor.Update({0.0, 0.3, 0.55}), 1);
  EXPECT_EQ(cursor.Update({0.0, 0.3, 0.65}), 2);
}

TEST(SubtaskCursorTest, NeverGoesBack) {
  SubtaskCursor cursor(3, CursorOptions{});
  EXPECT_EQ(cursor.Update({0.0, 1.0, 0.0}), 1);
  // Subtask 0 now scores far higher: the cursor stays on 1.
  EXPECT_EQ(cursor.Update({1.0, 0.0, 0.0}), 1);
  EXPECT_EQ(cursor.Update({0.0, 0.0, 1.0}), 2);
  EXPECT_EQ(cursor.Update({1.0, 0.5, 0.0}), 2);
  EXPECT_EQ(cursor.Update({1.0, 1.0, -1.0}), 2);
}

TEST(SubtaskCursorTest, StaysAtLastSubtask) {
  SubtaskCursor cursor(2, CursorOptions{});
  EXPECT_EQ(cursor.Update({0.0, 1.0}), 1);
  // nxt = min(1 + 1, m - 1) = 1: nowhere further to go.
  for (int i = 0; i < 5; ++i) EXPECT_EQ(cursor.Update({0.0, 5.0}), 1);
  EXPECT_FALSE(cursor.failed());
}

TEST(SubtaskCursorTest, FailureFreezesTheCursor) {
  CursorOptions options;
  options.failure_thresholds = {0.2, 0.2, 0.2};
  SubtaskCursor cursor(3, options);
  EXPECT_EQ(cursor.Update({0.5, 0.1, 0.0}), 0);
  EXPECT_FALSE(cursor.failed());
  EXPECT_EQ(cursor.Update({0.1, 0.6, 0.0}), 1);
  EXPECT_FALSE(cursor.failed());
  // s_1 = 0.1 < F_1 = 0.2: failed on subtask 1.
  EXPECT_EQ(cursor.Update({0.0, 0.1, 0.05}), 1);
  EXPECT_TRUE(cursor.failed());
  // Frozen: even a clear advance signal does not move it, and it stays failed
  // when the score recovers.
  EXPECT_EQ(cursor.Update({0.0, 0.3, 0.9}), 1);
  EXPECT_TRUE(cursor.failed());
  EXPECT_EQ(cursor.Update({0.0, 0.9, 0.0}), 1);
  EXPECT_TRUE(cursor.failed());
}

TEST(SubtaskCursorTest, AdvancingStepIsJudgedOnTheNewSubtask) {
  CursorOptions options;
  options.failure_thresholds = {0.2, 0.2};
  SubtaskCursor cursor(2, options);
  // s_0 = 0.1 is below F_0, but the cursor moves to 1 in this step and
  // s_1 = 0.5 clears F_1: progress, not failure.
  EXPECT_EQ(cursor.Update({0.1, 0.5}), 1);
  EXPECT_FALSE(cursor.failed());
}

TEST(SubtaskCursorTest, AdvanceResetsTheRunOfLowScores) {
  CursorOptions options;
  options.failure_thresholds = {0.3, 0.3, 0.3};
  options.failure_patience = 2;
  SubtaskCursor cursor(3, options);
  // Step 0: s_0 low, the next subtask not winning: a run of low scores starts.
  EXPECT_EQ(cursor.Update({0.1, 0.05, 0.0}), 0);
  // Step 1: the cursor advances to 1, whose score is low too. That is the
  // first low step of subtask 1, not the second of a run begun in subtask 0.
  EXPECT_EQ(cursor.Update({0.1, 0.2, 0.0}), 1);
  EXPECT_FALSE(cursor.failed());
  // Step 2: the second low step in subtask 1 fails it, dated at step 1.
  EXPECT_EQ(cursor.Update({0.0, 0.2, 0.0}), 1);
  EXPECT_TRUE(cursor.failed());
  EXPECT_EQ(cursor.failed_from(), 1);
}

TEST(SubtaskCursorTest, PeakOnsetDatesTheFailureAfterTheSignalsHighestValue) {
  // The current subtask's score rises to 0.8 at step 2, slides, drops below
  // F_0 = 0.3 at step 5 and stays low: failed at step 6 (patience 2). The
  // run starts at step 5; progress stopped after step 2.
  const Scores scores = {{0.5, 0.0}, {0.7, 0.0}, {0.8, 0.0}, {0.6, 0.0},
                         {0.4, 0.0}, {0.2, 0.0}, {0.1, 0.0}, {0.9, 0.0}};
  CursorOptions options;
  options.failure_thresholds = {0.3, 0.3};
  options.failure_patience = 2;
  const RelabelResult run_start = RelabelScores(scores, options);
  EXPECT_EQ(run_start.failed_from, 5);
  options.failure_onset = FailureOnset::kPeak;
  const RelabelResult peak = RelabelScores(scores, options);
  EXPECT_EQ(peak.failed_from, 3);
  // Only the date moves: the cursor's subtasks are the same.
  EXPECT_EQ(peak.labels, run_start.labels);
  SubtaskCursor cursor(2, options);
  for (int t = 0; t < 5; ++t) cursor.Update(scores[static_cast<size_t>(t)]);
  EXPECT_FALSE(cursor.failed());
  EXPECT_EQ(cursor.failed_from(), -1);
  cursor.Update(scores[5]);
  cursor.Update(scores[6]);
  EXPECT_TRUE(cursor.failed());
  EXPECT_EQ(cursor.failed_from(), 3);
  cursor.Reset();
  EXPECT_EQ(cursor.failed_from(), -1);
}

TEST(SubtaskCursorTest, PeakOnsetIsNeverBeforeTheAdvanceOrAfterTheRunStart) {
  CursorOptions options;
  options.failure_thresholds = {0.3, 0.3};
  options.failure_patience = 2;
  options.failure_onset = FailureOnset::kPeak;
  // Subtask 0 peaks at 0.9 (step 0); the cursor advances at step 1, where
  // subtask 1 scores its highest; it then falls: dated at step 2, the step
  // after subtask 1's peak, not after subtask 0's.
  EXPECT_EQ(RelabelScores({{0.9, 0.1}, {0.2, 0.5}, {0.1, 0.2}, {0.0, 0.1}}, options).failed_from, 2);
  // The signal's highest value inside the low run (nothing before it was
  // higher): dated at the run start, never later.
  EXPECT_EQ(RelabelScores({{0.1, 0.0}, {0.2, 0.0}, {0.25, 0.0}}, options).failed_from, 0);
  // A plateau at the highest value dates the failure after its last step.
  EXPECT_EQ(RelabelScores({{0.8, 0.0}, {0.8, 0.0}, {0.8, 0.0}, {0.1, 0.0}, {0.1, 0.0}}, options)
                .failed_from,
            3);
}

TEST(FailureOnsetTest, NamesRoundTrip) {
  for (FailureOnset onset : {FailureOnset::kRunStart, FailureOnset::kPeak}) {
    FailureOnset parsed = onset == FailureOnset::kPeak ? FailureOnset::kRunStart : FailureOnset::kPeak;
    ASSERT_TRUE(ParseFailureOnset(FailureOnsetName(onset), &parsed));
    EXPECT_EQ(parsed, onset);
  }
  EXPECT_STREQ(FailureOnsetName(FailureOnset::kRunStart), "run_start");
  EXPECT_STREQ(FailureOnsetName(FailureOnset::kPeak), "peak");
  FailureOnset onset = FailureOnset::kPeak;
  EXPECT_FALSE(ParseFailureOnset("Peak", &onset));
  EXPECT_EQ(onset, FailureOnset::kPeak);
}

TEST(SubtaskCursorTest, RewardSignalFailsOnTheCurrentSubtasksReward) {
  CursorOptions options;
  options.failure_thresholds = {0.5, 1.5};  // on f(v, z_k), not on s_k
  options.failure_signal = FailureSignal::kReward;
  options.failure_patience = 2;
  ASSERT_TRUE(options.needs_signal_values());
  SubtaskCursor cursor(2, options);
  // Scores far below any similarity threshold do not matter: s_0 = 0.01.
  EXPECT_EQ(cursor.Update({0.01, 0.0}, {1.0, -3.0}), 0);
  EXPECT_FALSE(cursor.failed());
  // Advance to 1; its reward 2.0 clears F_1 = 1.5 (subtask 0's 0.2 is not
  // the one judged any more).
  EXPECT_EQ(cursor.Update({0.1, 0.9}, {0.2, 2.0}), 1);
  EXPECT_FALSE(cursor.failed());
  // Two steps with f(v, z_1) below 1.5 while s_1 stays high: failed, dated
  // at the first of them; a high reward of another subtask does not help.
  EXPECT_EQ(cursor.Update({0.0, 0.9}, {5.0, 1.0}), 1);
  EXPECT_FALSE(cursor.failed());
  EXPECT_EQ(cursor.Update({0.0, 0.9}, {5.0, 1.4}), 1);
  EXPECT_TRUE(cursor.failed());
  EXPECT_EQ(cursor.failed_from(), 2);
}

TEST(SubtaskCursorTest, RewardSignalNeedsOneRewardPerSubtask) {
  CursorOptions options;
  options.failure_thresholds = {0.5, 0.5};
  options.failure_signal = FailureSignal::kReward;
  SubtaskCursor cursor(2, options);
  EXPECT_DEATH(cursor.Update({0.5, 0.5}), "reward failure signal needs one value per subtask");
  // Without failure thresholds the rewards are not needed.
  options.failure_thresholds.clear();
  EXPECT_FALSE(options.needs_signal_values());
  SubtaskCursor silent(2, options);
  EXPECT_EQ(silent.Update({0.1, 0.5}), 1);
}

TEST(FailureSignalTest, NamesRoundTrip) {
  for (FailureSignal signal :
       {FailureSignal::kSimilarity, FailureSignal::kReward, FailureSignal::kHead}) {
    FailureSignal parsed = signal == FailureSignal::kReward ? FailureSignal::kSimilarity
                                                            : FailureSignal::kReward;
    ASSERT_TRUE(ParseFailureSignal(FailureSignalName(signal), &parsed));
    EXPECT_EQ(parsed, signal);
  }
  FailureSignal unchanged = FailureSignal::kReward;
  EXPECT_FALSE(ParseFailureSignal("Reward", &unchanged));
  EXPECT_EQ(unchanged, FailureSignal::kReward);
}

TEST(SubtaskCursorTest, NoFailureThresholdsNeverFails) {
  SubtaskCursor cursor(2, CursorOptions{});
  for (int i = 0; i < 4; ++i) cursor.Update({-100.0, -200.0});
  EXPECT_FALSE(cursor.failed());
  EXPECT_EQ(cursor.subtask(), 0);
}

TEST(SubtaskCursorTest, ResetStartsOver) {
  CursorOptions options;
  options.failure_thresholds = {0.0, 0.0};
  SubtaskCursor cursor(2, options);
  cursor.Update({0.0, 1.0});
  cursor.Update({0.0, -1.0});
  ASSERT_EQ(cursor.subtask(), 1);
  ASSERT_TRUE(cursor.failed());
  cursor.Reset();
  EXPECT_EQ(cursor.subtask(), 0);
  EXPECT_FALSE(cursor.failed());
  EXPECT_EQ(cursor.Update({0.0, 1.0}), 1);
}

TEST(SubtaskCursorTest, SingleSubtask) {
  SubtaskCursor cursor(1, CursorOptions{});
  EXPECT_EQ(cursor.Update({0.3}), 0);
  EXPECT_EQ(cursor.Update({9.0}), 0);
  EXPECT_FALSE(cursor.failed());

  CursorOptions options;
  options.advance_thresholds = {0.5};
  options.failure_thresholds = {0.1};
  SubtaskCursor failing(1, options);
  EXPECT_EQ(failing.Update({0.3}), 0);
  EXPECT_FALSE(failing.failed());
  EXPECT_EQ(failing.Update({0.05}), 0);
  EXPECT_TRUE(failing.failed());
}

TEST(RelabelScoresTest, LabelsAreCumulativeSubtaskIndices) {
  // Advances at steps 2 and 4 and holds in between. The reference script's
  // defect (storing 0/1 "advanced" flags) would give {0, 0, 1, 0, 1, 0}.
  const Scores scores = {
      {0.9, 0.1, 0.0},  // 0
      {0.8, 0.2, 0.1},  // 0
      {0.2, 0.7, 0.1},  // -> 1
      {0.1, 0.6, 0.2},  // 1
      {0.0, 0.3, 0.8},  // -> 2
      {0.0, 0.2, 0.9},  // 2
  };
  const RelabelResult result = RelabelScores(scores, CursorOptions{});
  EXPECT_EQ(result.labels, (std::vector<int>{0, 0, 1, 1, 2, 2}));
  EXPECT_EQ(result.failed_from, -1);
  // Steps after an advance keep the higher index.
  EXPECT_EQ(result.labels[3], 1);
  EXPECT_EQ(result.labels[5], 2);
}

TEST(RelabelScoresTest, ThresholdsDelayTheLabels) {
  const Scores scores = {
      {0.5, 0.55, 0.0},  // 0.55 > 0.5 but not > T_1 = 0.6
      {0.4, 0.65, 0.0},  // -> 1
      {0.1, 0.6, 0.7},   // 0.7 not > T_2 = 0.8
      {0.1, 0.5, 0.85},  // -> 2
  };
  CursorOptions options;
  options.advance_thresholds = {0.0, 0.6, 0.8};
  EXPECT_EQ(RelabelScores(scores, options).labels, (std::vector<int>{0, 1, 1, 2}));
  // Without thresholds the same scores advance earlier.
  EXPECT_EQ(RelabelScores(scores, CursorOptions{}).labels, (std::vector<int>{1, 1, 2, 2}));
}

TEST(RelabelScoresTest, FailureMarksTheRestOfTheEpisode) {
  const Scores scores = {
      {0.9, 0.1, 0.0},  // 0
      {0.2, 0.8, 0.0},  // -> 1
      {0.1, 0.1, 0.0},  // s_1 = 0.1 < F_1 = 0.3: failed from here
      {0.0, 0.1, 0.9},  // frozen at 1
      {0.0, 0.9, 0.95},
  };
  CursorOptions options;
  options.failure_thresholds = {0.3, 0.3, 0.3};
  const RelabelResult result = RelabelScores(scores, options);
  EXPECT_EQ(result.labels, (std::vector<int>{0, 1, 1, 1, 1}));
  EXPECT_EQ(result.failed_from, 2);
}

TEST(RelabelScoresTest, FailureAtTheFirstStep) {
  CursorOptions options;
  options.failure_thresholds = {0.5, 0.5};
  const RelabelResult result = RelabelScores({{0.1, 0.0}, {0.0, 1.0}}, options);
  EXPECT_EQ(result.labels, (std::vector<int>{0, 0}));
  EXPECT_EQ(result.failed_from, 0);
}

TEST(RelabelScoresTest, SingleSubtaskAndEmptyEpisode) {
  EXPECT_EQ(RelabelScores({{0.1}, {0.9}, {0.2}}, CursorOptions{}).labels,
            (std::vector<int>{0, 0, 0}));
  const RelabelResult empty = RelabelScores({}, CursorOptions{});
  EXPECT_TRUE(empty.labels.empty());
  EXPECT_EQ(empty.failed_from, -1);
}

}  // namespace
}  // namespace reds
