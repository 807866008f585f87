// Tests for model/calibration.h on constructed score sequences: thresholds
// from the fit episodes only, the advance percentile and failure rule chosen
// on the select episodes, detection counts, and the reward normalisation.
#include "model/calibration.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

// An expert of two subtasks: `switch_at` steps of subtask 0 then subtask 1.
// Subtask 0's score falls from 0.9 to 0.5 over its phase, subtask 1's rises
// from 0.5 to 0.9; a late-rising s_1 is what a 75th percentile waits for.
ScoredEpisode Expert(int steps, int switch_at) {
  ScoredEpisode e;
  e.expert = true;
  for (int t = 0; t < steps; ++t) {
    const bool first = t < switch_at;
    const double phase = first ? static_cast<double>(t) / switch_at
                               : static_cast<double>(t - switch_at) / (steps - switch_at);
    const double s0 = first ? 0.9 - 0.4 * phase : 0.3;
    const double s1 = first ? 0.2 + 0.2 * phase : 0.5 + 0.4 * phase;
    e.scores.push_back({s0, s1});
    e.rewards.push_back(first ? 1.0 + phase : 2.0 + phase);
    e.labels.push_back(first ? 0 : 1);
  }
  return e;
}

// A rollout that does subtask 0 well, then fails: from `fail_at` on every
// score collapses to 0.05 (the state looks like no subtask at all).
ScoredEpisode Failing(int steps, int fail_at) {
  ScoredEpisode e;
  for (int t = 0; t < steps; ++t) {
    e.scores.push_back(t < fail_at ? std::vector<double>{0.8, 0.25} : std::vector<double>{0.05, 0.05});
    e.rewards.push_back(1.0);
    e.labels.push_back(0);
  }
  e.failed_from = fail_at;
  return e;
}

// The paper's fixed rule: 75th percentile to advance and to fail, patience 1.
CursorCalibrationOptions PaperRule() {
  CursorCalibrationOptions options;
  options.choose = false;
  options.advance_percentile = 75;
  options.failure_percentile = 75;
  options.failure_patience = 1;
  return options;
}

TEST(ScoreThresholdsTest, PercentileOfTheLabelledExpertFramesOnly) {
  ScoredEpisode e;
  e.expert = true;
  e.scores = {{0.1, 0.0}, {0.3, 0.0}, {0.5, 0.0}, {0.0, 0.7}, {0.0, 0.9}};
  e.labels = {0, 0, 0, 1, -1};
  ScoredEpisode rollout = e;
  rollout.expert = false;
  rollout.scores = {{5, 5}, {5, 5}, {5, 5}, {5, 5}, {5, 5}};
  EXPECT_EQ(ScoreThresholds({e, rollout}, 2, 50.0), (std::vector<double>{0.3, 0.7}));
  // A failure phase never sets a threshold; a subtask without frames gets 0.
  e.failed_from = 3;
  EXPECT_EQ(ScoreThresholds({e}, 2, 100.0), (std::vector<double>{0.5, 0.0}));
}

TEST(CalibrateCursorTest, FixedRuleUsesTheGivenPercentiles) {
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20)};
  const CursorCalibration cal = CalibrateCursor(fit, {}, 2, PaperRule());
  EXPECT_EQ(cal.advance_percentile, 75);
  EXPECT_EQ(cal.failure_patience, 1);
  EXPECT_EQ(cal.cursor.advance_thresholds, ScoreThresholds(fit, 2, 75));
  EXPECT_EQ(cal.cursor.failure_thresholds, ScoreThresholds(fit, 2, 75));
}

TEST(CalibrateCursorTest, ChoosesAnAdvancePercentileTheExpertsClear) {
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20)};
  const std::vector<ScoredEpisode> select = {Expert(40, 20)};
  CursorCalibrationOptions fixed;
  fixed.choose = false;
  const CursorCalibration paper = CalibrateCursor(fit, select, 2, fixed);
  CursorCalibrationOptions options;
  const CursorCalibration chosen = CalibrateCursor(fit, select, 2, options);
  // With T_1 at the 75th percentile of s_1, the cursor waits three quarters of
  // subtask 1 before it moves; a low percentile follows the labels.
  EXPECT_LT(chosen.advance_percentile, 75);
  EXPECT_GT(chosen.expert_precision, paper.expert_precision + 0.2);
  EXPECT_GE(chosen.expert_precision, 0.95);
}

TEST(CalibrateCursorTest, ChoosesAFailureRuleThatFindsTheFailures) {
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20)};
  const std::vector<ScoredEpisode> select = {Expert(40, 20), Failing(40, 15), Failing(40, 25)};
  CursorCalibrationOptions options;
  const CursorCalibration cal = CalibrateCursor(fit, select, 2, options);
  EXPECT_GE(cal.failure_f1, 0.95);
  // The chosen rule raises no alarm on the expert and dates both failures.
  EXPECT_EQ(RelabelScores(select[0].scores, cal.cursor).failed_from, -1);
  EXPECT_NEAR(RelabelScores(select[1].scores, cal.cursor).failed_from, 15, 1);
  EXPECT_NEAR(RelabelScores(select[2].scores, cal.cursor).failed_from, 25, 1);
}

TEST(CalibrateCursorTest, NoFailureRuleThatFiresOnExperts) {
  // A training expert sags (s_0 at 0.55 for 18 steps, the next subtask not
  // winning) and a validation rollout fails softly (s_0 at 0.6 from step 15
  // on). Every rule that catches the soft failure (F_0 > 0.6, patience <= 16)
  // also fails the sagging expert, so the best-F1 rule would fail an expert.
  // The calibration must stay silent on every expert instead, and say that it
  // catches nothing on the validation rollouts.
  ScoredEpisode sagging = Expert(40, 20);
  for (int t = 2; t < 20; ++t) sagging.scores[static_cast<size_t>(t)] = {0.55, 0.2};
  ScoredEpisode soft = Failing(40, 15);
  for (size_t t = 15; t < soft.scores.size(); ++t) soft.scores[t] = {0.6, 0.2};
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20), sagging};
  const std::vector<ScoredEpisode> select = {Expert(40, 20), soft};
  const CursorCalibration cal = CalibrateCursor(fit, select, 2, CursorCalibrationOptions());
  for (const ScoredEpisode& e : {fit[0], sagging, select[0]}) {
    EXPECT_EQ(RelabelScores(e.scores, cal.cursor).failed_from, -1);
  }
  EXPECT_EQ(RelabelScores(soft.scores, cal.cursor).failed_from, -1);
  EXPECT_EQ(cal.failure_f1, 0.0);
}

// Every subtask's reward for the helpers' episodes: on an expert f(v, z_k)
// is k + 1 for the frame's own subtask and 0 otherwise; on a failing
// rollout's failure phase every reward is -1.
void AddSubtaskRewards(ScoredEpisode* e) {
  e->subtask_rewards.clear();
  for (size_t t = 0; t < e->scores.size(); ++t) {
    const bool failed = e->failed_from >= 0 && static_cast<int>(t) >= e->failed_from;
    std::vector<double> rewards(e->scores[t].size(), 0.0);
    for (size_t k = 0; k < rewards.size(); ++k) {
      rewards[k] = failed ? -1.0 : (static_cast<int>(k) == e->labels[t] ? k + 1.0 : 0.0);
    }
    e->subtask_rewards.push_back(rewards);
  }
}

TEST(CalibrateCursorTest, ChoosesTheRewardSignalWhereTheSimilarityCannotSeeTheFailure) {
  // The soft failure of NoFailureRuleThatFiresOnExperts: no similarity rule
  // separates it from the sagging expert, but the reward of the failed
  // subtask drops to -1 while every expert frame's stays at k + 1.
  ScoredEpisode sagging = Expert(40, 20);
  for (int t = 2; t < 20; ++t) sagging.scores[static_cast<size_t>(t)] = {0.55, 0.2};
  ScoredEpisode soft = Failing(40, 15);
  for (size_t t = 15; t < soft.scores.size(); ++t) soft.scores[t] = {0.6, 0.2};
  std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20), sagging};
  std::vector<ScoredEpisode> select = {Expert(40, 20), soft};
  for (auto* set : {&fit, &select}) {
    for (ScoredEpisode& e : *set) AddSubtaskRewards(&e);
  }
  CursorCalibrationOptions options;
  options.failure_signals = {FailureSignal::kSimilarity, FailureSignal::kReward};
  const CursorCalibration cal = CalibrateCursor(fit, select, 2, options);
  EXPECT_EQ(cal.failure_signal, FailureSignal::kReward);
  EXPECT_EQ(cal.cursor.failure_signal, FailureSignal::kReward);
  EXPECT_EQ(cal.cursor.failure_thresholds,
            ScoreThresholds(fit, 2, cal.failure_percentile, FailureSignal::kReward));
  EXPECT_GE(cal.failure_f1, 0.95);
  // fit[2] is the sagging expert, select[1] the soft failure.
  for (const ScoredEpisode& e : {fit[0], fit[2], select[0]}) {
    EXPECT_EQ(RelabelScores(e.scores, cal.cursor, e.subtask_rewards).failed_from, -1);
  }
  EXPECT_EQ(RelabelScores(select[1].scores, cal.cursor, select[1].subtask_rewards).failed_from, 15);
  // Offered the similarity only, the calibration cannot do it.
  options.failure_signals = {FailureSignal::kSimilarity};
  EXPECT_EQ(CalibrateCursor(fit, select, 2, options).failure_f1, 0.0);
}

TEST(CalibrateCursorTest, TiesKeepTheFirstSignal) {
  // A hard failure both signals date exactly: the earlier signal of the
  // list is kept.
  std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20)};
  std::vector<ScoredEpisode> select = {Expert(40, 20), Failing(40, 15)};
  for (auto* set : {&fit, &select}) {
    for (ScoredEpisode& e : *set) AddSubtaskRewards(&e);
  }
  CursorCalibrationOptions options;
  options.failure_signals = {FailureSignal::kSimilarity, FailureSignal::kReward};
  EXPECT_EQ(CalibrateCursor(fit, select, 2, options).failure_signal, FailureSignal::kSimilarity);
  options.failure_signals = {FailureSignal::kReward, FailureSignal::kSimilarity};
  EXPECT_EQ(CalibrateCursor(fit, select, 2, options).failure_signal, FailureSignal::kReward);
}

// A rollout whose progress stops at `fail_at` (the labelled failure) while
// the score of subtask 0 slides for 6 steps before collapsing: a rule that
// dates failures at the first low step is 6 steps late.
ScoredEpisode SlidingFailure(int steps, int fail_at) {
  ScoredEpisode e;
  for (int t = 0; t < steps; ++t) {
    const double rising = 0.6 + 0.2 * std::min(t, fail_at - 1) / (fail_at - 1);  // up to 0.8
    if (t < fail_at + 6) {
      e.scores.push_back({t < fail_at ? rising : 0.75 - 0.02 * (t - fail_at), 0.2});
    } else {
      e.scores.push_back({0.05, 0.05});  // collapsed, as in Failing
    }
    e.rewards.push_back(1.0);
    e.labels.push_back(0);
  }
  e.failed_from = fail_at;
  return e;
}

TEST(CalibrateCursorTest, ChoosesThePeakOnsetWhereTheSignalSlidesBeforeItDrops) {
  std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20), SlidingFailure(40, 12)};
  std::vector<ScoredEpisode> select = {Expert(40, 20), SlidingFailure(40, 15)};
  CursorCalibrationOptions options;
  const CursorCalibration run_start = CalibrateCursor(fit, select, 2, options);
  EXPECT_EQ(run_start.failure_onset, FailureOnset::kRunStart);
  EXPECT_GT(RelabelScores(select[1].scores, run_start.cursor).failed_from, 15);
  options.failure_onsets = {FailureOnset::kRunStart, FailureOnset::kPeak};
  const CursorCalibration cal = CalibrateCursor(fit, select, 2, options);
  EXPECT_EQ(cal.failure_onset, FailureOnset::kPeak);
  EXPECT_EQ(cal.cursor.failure_onset, FailureOnset::kPeak);
  EXPECT_GT(cal.failure_f1, run_start.failure_f1);
  // The peak is the last rising step (14): dated at the labelled failure.
  EXPECT_EQ(RelabelScores(select[1].scores, cal.cursor).failed_from, 15);
  // Hard failures both onsets date exactly: the first of the list is kept.
  fit[2] = Failing(40, 12);
  select[1] = Failing(40, 15);
  EXPECT_EQ(CalibrateCursor(fit, select, 2, options).failure_onset, FailureOnset::kRunStart);
}

TEST(ScoreThresholdsTest, RewardSignalUsesTheLabelledSubtasksReward) {
  ScoredEpisode e = Expert(40, 20);
  AddSubtaskRewards(&e);
  EXPECT_EQ(ScoreThresholds({e}, 2, 50.0, FailureSignal::kReward), (std::vector<double>{1.0, 2.0}));
  // An episode scored without them contributes nothing.
  e.subtask_rewards.clear();
  EXPECT_EQ(ScoreThresholds({e}, 2, 50.0, FailureSignal::kReward), (std::vector<double>{0.0, 0.0}));
}

TEST(CalibrateCursorTest, FitRolloutsBreakTiesWhenNoRuleSeesTheSelectFailure) {
  // The selection split's only failure looks exactly like an expert, so
  // every rule that raises no alarm scores F1 0 on it. A training rollout
  // fails softly from step 15 (s_0 at 0.56: below the experts' 25th
  // percentile of s_0, above their 10th); only a threshold at the 25th
  // percentile with a patience the experts' own dip (5 steps below it)
  // does not reach catches it.
  ScoredEpisode invisible = Expert(40, 20);
  invisible.expert = false;
  invisible.failed_from = 25;
  ScoredEpisode soft = Failing(40, 15);
  for (size_t t = 15; t < soft.scores.size(); ++t) soft.scores[t] = {0.56, 0.2};
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20), soft};
  const std::vector<ScoredEpisode> select = {Expert(40, 20), invisible};
  const CursorCalibration cal = CalibrateCursor(fit, select, 2, CursorCalibrationOptions());
  EXPECT_EQ(cal.failure_f1, 0.0);
  EXPECT_EQ(RelabelScores(fit[0].scores, cal.cursor).failed_from, -1);
  EXPECT_EQ(RelabelScores(soft.scores, cal.cursor).failed_from, 15);
}

TEST(CalibrateCursorTest, ThePapersRuleFailsExperts) {
  // 75 / 75 / 1: a quarter of every expert subtask is below its threshold,
  // so the first low step fails the expert.
  const std::vector<ScoredEpisode> fit = {Expert(40, 20), Expert(40, 20)};
  const CursorCalibration cal = CalibrateCursor(fit, {}, 2, PaperRule());
  EXPECT_GE(RelabelScores(fit[0].scores, cal.cursor).failed_from, 0);
}

TEST(CalibrateCursorTest, ThresholdsComeFromTheFitEpisodesOnly) {
  const std::vector<ScoredEpisode> fit = {Expert(40, 20)};
  ScoredEpisode shifted = Expert(40, 20);
  for (auto& row : shifted.scores) row = {row[0] + 10, row[1] + 10};
  CursorCalibrationOptions options;
  const CursorCalibration cal = CalibrateCursor(fit, {shifted}, 2, options);
  EXPECT_EQ(cal.cursor.advance_thresholds, ScoreThresholds(fit, 2, cal.advance_percentile));
  EXPECT_LT(cal.cursor.advance_thresholds[1], 1.0);
}

TEST(DetectionCountsTest, CountsFramesAndHandlesEmptyCases) {
  DetectionCounts d;
  EXPECT_TRUE(std::isnan(d.precision()));
  EXPECT_TRUE(std::isnan(d.recall()));
  EXPECT_EQ(d.f1(), 0.0);
  d.Add(/*detected_from=*/6, /*failed_from=*/4, /*num_steps=*/10);
  EXPECT_EQ(d.true_positive, 4);
  EXPECT_EQ(d.false_negative, 2);
  EXPECT_EQ(d.false_positive, 0);
  EXPECT_EQ(d.true_negative, 4);
  d.Add(-1, -1, 5);
  EXPECT_EQ(d.true_negative, 9);
  d.Add(3, -1, 5);
  EXPECT_EQ(d.false_positive, 2);
  EXPECT_DOUBLE_EQ(d.precision(), 4.0 / 6.0);
  EXPECT_DOUBLE_EQ(d.recall(), 4.0 / 6.0);
  EXPECT_DOUBLE_EQ(d.f1(), 4.0 / 6.0);
}

TEST(RewardNormalizationTest, ExpertsStartAtZeroAndReachOne) {
  ScoredEpisode a, b;
  a.expert = b.expert = true;
  a.rewards = {-3.0, -2.0, 1.0};
  b.rewards = {-5.0, 0.0, 0.5};
  const RewardNormalization n = FitRewardNormalization({a, b});
  EXPECT_DOUBLE_EQ(n.offset, -4.0);
  EXPECT_DOUBLE_EQ(n.scale, 5.0);
  EXPECT_DOUBLE_EQ((1.0 - n.offset) / n.scale, 1.0);
}

TEST(RewardNormalizationTest, AlwaysDefined) {
  // Largest reward at the start: the span is 0, the spread takes over.
  ScoredEpisode falling;
  falling.expert = true;
  falling.rewards = {2.0, 1.0, 0.0};
  const RewardNormalization n = FitRewardNormalization({falling});
  EXPECT_DOUBLE_EQ(n.offset, 2.0);
  EXPECT_NEAR(n.scale, std::sqrt(2.0 / 3.0), 1e-12);
  // Constant, tiny, or no experts at all: scale 1.
  ScoredEpisode flat;
  flat.expert = true;
  flat.rewards = {1e-9, 1e-9};
  EXPECT_EQ(FitRewardNormalization({flat}).scale, 1.0);
  EXPECT_EQ(FitRewardNormalization({}).scale, 1.0);
  EXPECT_EQ(FitRewardNormalization({}).offset, 0.0);
}

}  // namespace
}  // namespace reds
