// Tests for model/reward_metrics.h.
#include "model/reward_metrics.h"

#include <cmath>
#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

const std::vector<double> kReward = {0.0, 1.0, 0.5, 2.0, 3.5, 3.0, 4.0};

std::vector<double> Affine(const std::vector<double>& r, double a, double b) {
  std::vector<double> out;
  for (double x : r) out.push_back(a * x + b);
  return out;
}

TEST(EpicDistanceTest, PositiveAffineTransformGivesZero) {
  for (double a : {0.01, 0.5, 1.0, 3.0, 250.0}) {
    for (double b : {-100.0, -1.0, 0.0, 2.5, 1e4}) {
      absl::StatusOr<double> rho = PearsonCorrelation(Affine(kReward, a, b), kReward);
      ASSERT_TRUE(rho.ok()) << rho.status();
      EXPECT_NEAR(*rho, 1.0, 1e-8) << "a=" << a << " b=" << b;
      absl::StatusOr<double> d = EpicDistance(Affine(kReward, a, b), kReward);
      ASSERT_TRUE(d.ok()) << d.status();
      // The 1e-10 in rho's denominator leaves rho = 1 - O(1e-10 / (sd_a sd_b));
      // the square root turns that into D of up to ~5e-5 for a = 0.01.
      EXPECT_NEAR(*d, 0.0, 1e-4) << "a=" << a << " b=" << b;
    }
  }
}

TEST(EpicDistanceTest, NegatedRewardGivesOne) {
  absl::StatusOr<double> d = EpicDistance(Affine(kReward, -1.0, 0.0), kReward);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_NEAR(*d, 1.0, 1e-9);
  // Any negative scale and shift is still perfectly anti-correlated.
  d = EpicDistance(Affine(kReward, -7.0, 3.0), kReward);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_NEAR(*d, 1.0, 1e-9);
}

TEST(EpicDistanceTest, SmallCaseByHand) {
  // a = {1, 2, 3}, b = {1, 3, 2}: both means are 2, so the deviations are
  // da = {-1, 0, 1} and db = {-1, 1, 0}.
  // cov = ((-1)(-1) + 0*1 + 1*0) / 3 = 1/3; var_a = var_b = (1 + 0 + 1) / 3 = 2/3.
  // rho = (1/3) / (sqrt(2/3) * sqrt(2/3)) = (1/3) / (2/3) = 0.5.
  // D = sqrt((1 - 0.5) / 2) = sqrt(0.25) = 0.5.
  const std::vector<double> a = {1.0, 2.0, 3.0};
  const std::vector<double> b = {1.0, 3.0, 2.0};
  absl::StatusOr<double> rho = PearsonCorrelation(a, b);
  ASSERT_TRUE(rho.ok()) << rho.status();
  EXPECT_NEAR(*rho, 0.5, 1e-9);
  absl::StatusOr<double> d = EpicDistance(a, b);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_NEAR(*d, 0.5, 1e-9);
}

TEST(EpicDistanceTest, SymmetricInItsArguments) {
  const std::vector<double> other = {3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0};
  absl::StatusOr<double> d1 = EpicDistance(other, kReward);
  absl::StatusOr<double> d2 = EpicDistance(kReward, other);
  ASSERT_TRUE(d1.ok() && d2.ok());
  EXPECT_NEAR(*d1, *d2, 1e-12);
  EXPECT_GT(*d1, 0.0);
  EXPECT_LT(*d1, 1.0);
}

TEST(EpicDistanceTest, SizeMismatchIsInvalidArgument) {
  absl::StatusOr<double> d = EpicDistance({1.0, 2.0, 3.0}, {1.0, 2.0});
  EXPECT_EQ(d.status().code(), absl::StatusCode::kInvalidArgument);
  absl::StatusOr<double> rho = PearsonCorrelation({1.0, 2.0}, {1.0, 2.0, 3.0});
  EXPECT_EQ(rho.status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(EpicDistanceTest, TooShortIsInvalidArgument) {
  EXPECT_EQ(EpicDistance({1.0}, {2.0}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(EpicDistance({}, {}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(PearsonCorrelation({1.0}, {1.0}).status().code(),
            absl::StatusCode::kInvalidArgument);
  // Two values are enough.
  EXPECT_TRUE(EpicDistance({1.0, 2.0}, {3.0, 5.0}).ok());
}

TEST(EpicDistanceTest, ConstantInputHasZeroCorrelation) {
  const std::vector<double> constant(kReward.size(), 4.2);
  absl::StatusOr<double> rho = PearsonCorrelation(constant, kReward);
  ASSERT_TRUE(rho.ok()) << rho.status();
  EXPECT_DOUBLE_EQ(*rho, 0.0);
  absl::StatusOr<double> d = EpicDistance(constant, kReward);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_NEAR(*d, std::sqrt(0.5), 1e-12);
  // Both constant: still rho = 0, not NaN.
  d = EpicDistance(constant, constant);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_NEAR(*d, std::sqrt(0.5), 1e-12);
}

TEST(PearsonCorrelationTest, StaysInRange) {
  // Large magnitudes must not push rho outside [-1, 1].
  const std::vector<double> big = Affine(kReward, 1e12, 1e12);
  absl::StatusOr<double> rho = PearsonCorrelation(big, big);
  ASSERT_TRUE(rho.ok());
  EXPECT_LE(*rho, 1.0);
  EXPECT_GE(*rho, 1.0 - 1e-9);
}

TEST(GroundTruthRewardTest, LabelPlusOneOrMinusOneWhenFailed) {
  EXPECT_DOUBLE_EQ(GroundTruthReward(0, false), 1.0);
  EXPECT_DOUBLE_EQ(GroundTruthReward(2, false), 3.0);
  EXPECT_DOUBLE_EQ(GroundTruthReward(0, true), -1.0);
  EXPECT_DOUBLE_EQ(GroundTruthReward(3, true), -1.0);
}

TEST(SubtaskPrecisionTest, CountsMatchesOverLabelledPositions) {
  // 4 of 5 correct.
  EXPECT_DOUBLE_EQ(SubtaskPrecision({0, 0, 1, 1, 2}, {0, 0, 1, 2, 2}), 0.8);
  EXPECT_DOUBLE_EQ(SubtaskPrecision({0, 1, 2}, {0, 1, 2}), 1.0);
  EXPECT_DOUBLE_EQ(SubtaskPrecision({1, 2, 0}, {0, 1, 2}), 0.0);
}

TEST(SubtaskPrecisionTest, SkipsUnlabelledPositions) {
  // Positions 1 and 3 are unlabelled (-1) and wrong; they must not count:
  // 3 labelled, 2 correct.
  EXPECT_DOUBLE_EQ(SubtaskPrecision({0, 5, 1, 5, 0}, {0, -1, 1, -1, 2}), 2.0 / 3.0);
  // Predicting -1 where the truth is -1 is not a "match" that counts either.
  EXPECT_DOUBLE_EQ(SubtaskPrecision({-1, -1, 1}, {-1, -1, 0}), 0.0);
}

TEST(SubtaskPrecisionTest, NoLabelledPositionsGivesZero) {
  EXPECT_DOUBLE_EQ(SubtaskPrecision({}, {}), 0.0);
  EXPECT_DOUBLE_EQ(SubtaskPrecision({0, 1}, {-1, -1}), 0.0);
}

TEST(SubtaskPrecisionTest, MissingPredictionCountsAsWrong) {
  EXPECT_DOUBLE_EQ(SubtaskPrecision({0}, {0, 1}), 0.5);
}

TEST(PercentileTest, LinearInterpolationMatchesNumpy) {
  // numpy.percentile([1, 2, 3, 4], q): position q/100 * 3.
  const std::vector<double> v = {1.0, 2.0, 3.0, 4.0};
  EXPECT_DOUBLE_EQ(Percentile(v, 75.0), 3.25);  // pos 2.25 -> 3 + 0.25 * (4 - 3)
  EXPECT_DOUBLE_EQ(Percentile(v, 50.0), 2.5);   // pos 1.5
  EXPECT_DOUBLE_EQ(Percentile(v, 25.0), 1.75);  // pos 0.75
  EXPECT_DOUBLE_EQ(Percentile(v, 10.0), 1.3);   // pos 0.3
  EXPECT_DOUBLE_EQ(Percentile(v, 0.0), 1.0);
  EXPECT_DOUBLE_EQ(Percentile(v, 100.0), 4.0);
}

TEST(PercentileTest, SortsItsInput) {
  // Unsorted input {10, 0, 30, 20}: sorted {0, 10, 20, 30}; 75th -> pos 2.25
  // -> 20 + 0.25 * 10 = 22.5.
  EXPECT_DOUBLE_EQ(Percentile({10.0, 0.0, 30.0, 20.0}, 75.0), 22.5);
}

TEST(PercentileTest, PercentilesSortOnceAndEqualOneAtATime) {
  const std::vector<double> v = {10.0, 0.0, 30.0, 20.0, 5.0};
  const std::vector<double> qs = {0.0, 10.0, 37.5, 50.0, 99.0, 100.0, 150.0};
  const std::vector<double> all = Percentiles(v, qs);
  ASSERT_EQ(all.size(), qs.size());
  for (size_t i = 0; i < qs.size(); ++i) EXPECT_DOUBLE_EQ(all[i], Percentile(v, qs[i])) << qs[i];
  EXPECT_DOUBLE_EQ(all[6], 30.0);  // q clamped to 100
  const std::vector<double> none = Percentiles({}, {50.0});
  ASSERT_EQ(none.size(), 1u);
  EXPECT_TRUE(std::isnan(none[0]));
  EXPECT_TRUE(Percentiles(v, {}).empty());
}

TEST(PercentileTest, SingleValueAndEmpty) {
  EXPECT_DOUBLE_EQ(Percentile({7.0}, 75.0), 7.0);
  EXPECT_DOUBLE_EQ(Percentile({7.0}, 0.0), 7.0);
  EXPECT_TRUE(std::isnan(Percentile({}, 50.0)));
}

}  // namespace
}  // namespace reds
