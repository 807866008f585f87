// Tests for model/plot.h: file output, band colours, input checks.
#include "model/plot.h"

#include <cmath>
#include <filesystem>
#include <limits>
#include <string>
#include <vector>

#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"

namespace reds {
namespace {

namespace fs = std::filesystem;

class PlotTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const testing::TestInfo* info = testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::path(testing::TempDir()) /
           (std::string("plot_test_") + info->name() + "_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path dir_;
};

// 90 steps: subtask 0 for steps 0-29, 1 for 30-59, 2 for 60-89; reward rises.
RewardPlotData ThreeBands() {
  RewardPlotData data;
  data.title = "door open: reward vs ground truth";
  data.subtask_names = {"reach the handle", "pull the door", "a very long subtask name that "
                                                             "must be cut short in the legend"};
  for (int t = 0; t < 90; ++t) {
    data.reward.push_back(0.05 * t + 0.3 * std::sin(t * 0.3));
    data.true_subtask.push_back(t / 30);
  }
  return data;
}

bool SameColor(const cv::Vec3b& p, const cv::Scalar& c) {
  return p[0] == c[0] && p[1] == c[1] && p[2] == c[2];
}

// Pixels in column x of exactly colour c.
int CountInColumn(const cv::Mat& img, int x, const cv::Scalar& c) {
  int count = 0;
  for (int y = 0; y < img.rows; ++y) count += SameColor(img.at<cv::Vec3b>(y, x), c);
  return count;
}

// Column near the centre of step t, assuming margins of at most ~100 px on the
// left and ~20 px on the right (the plot area is most of the width).
int ColumnOfStep(int width, int t, int num_steps) {
  const double left = 70.0, right = width - 16.0;
  return static_cast<int>(left + (right - left) * t / (num_steps - 1));
}

TEST_F(PlotTest, WritesPngThatReadsBackWithTheRequestedSize) {
  const std::string path = (dir_ / "plot.png").string();
  ASSERT_TRUE(WriteRewardPlot(ThreeBands(), path).ok());
  cv::Mat img = cv::imread(path, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 900);
  EXPECT_EQ(img.rows, 420);

  const std::string path2 = (dir_ / "small.png").string();
  ASSERT_TRUE(WriteRewardPlot(ThreeBands(), path2, 640, 300).ok());
  img = cv::imread(path2, cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  EXPECT_EQ(img.cols, 640);
  EXPECT_EQ(img.rows, 300);
}

TEST_F(PlotTest, DrawReturnsRequestedSizeAndType) {
  cv::Mat img = DrawRewardPlot(ThreeBands(), 700, 350);
  EXPECT_EQ(img.cols, 700);
  EXPECT_EQ(img.rows, 350);
  EXPECT_EQ(img.type(), CV_8UC3);
  // Below the layout minimum it still honours the size.
  img = DrawRewardPlot(ThreeBands(), 120, 80);
  EXPECT_EQ(img.cols, 120);
  EXPECT_EQ(img.rows, 80);
}

TEST_F(PlotTest, BandColoursAppearWhereTheLabelsSay) {
  const RewardPlotData data = ThreeBands();
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  for (int k = 0; k < 3; ++k) {
    const int x = ColumnOfStep(900, 15 + 30 * k, 90);  // middle of band k
    EXPECT_GT(CountInColumn(img, x, SubtaskBandColor(k)), 150) << "band " << k << " at x=" << x;
    for (int j = 0; j < 3; ++j) {
      if (j == k) continue;
      // Only a legend swatch (a few pixels) may show another band's colour.
      EXPECT_LT(CountInColumn(img, x, SubtaskBandColor(j)), 15)
          << "colour of band " << j << " in band " << k;
    }
  }
  // The three colours are distinct.
  EXPECT_NE(SubtaskBandColor(0), SubtaskBandColor(1));
  EXPECT_NE(SubtaskBandColor(1), SubtaskBandColor(2));
  EXPECT_NE(SubtaskBandColor(0), SubtaskBandColor(2));
}

TEST_F(PlotTest, BandsAreInLabelOrderAlongARow) {
  // Labels 2, 0, 1 (in thirds): along a row through the plot, band 2 comes
  // first, then 0, then 1.
  RewardPlotData data = ThreeBands();
  for (int t = 0; t < 90; ++t) data.true_subtask[t] = (t / 30 + 2) % 3;
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  // The row with the most band pixels.
  int best_row = -1, best = 0;
  for (int y = 0; y < img.rows; ++y) {
    int count = 0;
    for (int x = 0; x < img.cols; ++x) {
      const cv::Vec3b p = img.at<cv::Vec3b>(y, x);
      for (int k = 0; k < 3; ++k) count += SameColor(p, SubtaskBandColor(k));
    }
    if (count > best) {
      best = count;
      best_row = y;
    }
  }
  ASSERT_GE(best_row, 0);
  EXPECT_GT(best, 700);
  auto first_x = [&](int k) {
    for (int x = 0; x < img.cols; ++x) {
      if (SameColor(img.at<cv::Vec3b>(best_row, x), SubtaskBandColor(k))) return x;
    }
    return -1;
  };
  EXPECT_GE(first_x(2), 0);
  EXPECT_LT(first_x(2), first_x(0));
  EXPECT_LT(first_x(0), first_x(1));
}

TEST_F(PlotTest, UnlabelledStepsHaveNoBand) {
  RewardPlotData data = ThreeBands();
  for (int t = 0; t < 90; ++t) data.true_subtask[t] = t < 45 ? -1 : 1;
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  const int x_unlabelled = ColumnOfStep(900, 20, 90);
  const int x_labelled = ColumnOfStep(900, 70, 90);
  EXPECT_LT(CountInColumn(img, x_unlabelled, SubtaskBandColor(1)), 15);
  EXPECT_GT(CountInColumn(img, x_labelled, SubtaskBandColor(1)), 150);
}

TEST_F(PlotTest, FailureRegionIsGreyedOut) {
  RewardPlotData data = ThreeBands();
  for (int t = 0; t < 90; ++t) data.true_subtask[t] = 0;
  data.failed_from = 45;
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  EXPECT_GT(CountInColumn(img, ColumnOfStep(900, 20, 90), SubtaskBandColor(0)), 150);
  // After failed_from the band colour is covered by grey and hatching.
  EXPECT_LT(CountInColumn(img, ColumnOfStep(900, 70, 90), SubtaskBandColor(0)), 15);
}

TEST_F(PlotTest, InferredStripChangesOnlyTheAreaBelowThePlot) {
  RewardPlotData data = ThreeBands();
  const cv::Mat without = DrawRewardPlot(data, 900, 420);
  for (int t = 0; t < 90; ++t) data.inferred_subtask.push_back(std::min(2, t / 25));
  const cv::Mat with = DrawRewardPlot(data, 900, 420);
  cv::Mat diff;
  cv::absdiff(without, with, diff);
  EXPECT_GT(cv::countNonZero(diff.reshape(1)), 0);
  // The strip is not white in the middle of the plot's width near the bottom.
  const int x = 450;
  int coloured = 0;
  for (int y = with.rows / 2; y < with.rows; ++y) {
    const cv::Vec3b p = with.at<cv::Vec3b>(y, x);
    const bool saturated = std::max({p[0], p[1], p[2]}) - std::min({p[0], p[1], p[2]}) > 80;
    coloured += saturated;
  }
  EXPECT_GE(coloured, 6);  // strip height 10 minus its frame
}

TEST_F(PlotTest, ConfidenceStripIsRedWhereTheModelIsUnsure) {
  RewardPlotData data = ThreeBands();
  // Confident for the first half, unsure (0) for the second, unknown at step 45.
  for (int t = 0; t < 90; ++t) data.confidence.push_back(t < 45 ? 1.0 : 0.0);
  data.confidence[45] = std::numeric_limits<double>::quiet_NaN();
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  const cv::Scalar red(40, 40, 200);  // the strip's colour at confidence 0 (BGR)
  EXPECT_EQ(CountInColumn(img, ColumnOfStep(900, 20, 90), red), 0);
  EXPECT_GE(CountInColumn(img, ColumnOfStep(900, 70, 90), red), 6);  // strip height minus frame
  // Without confidence the strip is not drawn at all.
  data.confidence.clear();
  EXPECT_EQ(CountInColumn(DrawRewardPlot(data, 900, 420), ColumnOfStep(900, 70, 90), red), 0);
  // A wrong count is refused.
  data.confidence = {0.5, 0.5};
  EXPECT_EQ(WriteRewardPlot(data, (dir_ / "bad.png").string()).code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(PlotTest, MoreCurvesAreDrawnInTheirOwnColours) {
  RewardPlotData data = ThreeBands();
  // A flat second curve at the top of the range and a third at the bottom.
  data.more_curves.push_back({"flat high", std::vector<double>(90, 4.5)});
  data.more_curves.push_back({"flat low", std::vector<double>(90, -0.5)});
  data.curve_name = "rising";
  data.value_label = "scaled reward";
  const cv::Mat img = DrawRewardPlot(data, 900, 420);
  const cv::Scalar second(20, 20, 20), third(30, 30, 190);  // their colours (BGR)
  // Each curve crosses a column in the middle of the plot; without them
  // (or with a curve of the wrong length, left out) neither colour is there.
  const int x = ColumnOfStep(900, 45, 90);
  EXPECT_GE(CountInColumn(img, x, second), 1);
  EXPECT_GE(CountInColumn(img, x, third), 1);
  RewardPlotData alone = ThreeBands();
  alone.more_curves.push_back({"short", {1.0, 2.0}});
  const cv::Mat plain = DrawRewardPlot(alone, 900, 420);
  EXPECT_EQ(CountInColumn(plain, x, second), 0);
  EXPECT_EQ(WriteRewardPlot(alone, (dir_ / "bad.png").string()).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(WriteRewardPlot(data, (dir_ / "curves.png").string()).ok());
}

TEST_F(PlotTest, EmptyRewardIsInvalidArgument) {
  RewardPlotData data;
  const std::string path = (dir_ / "empty.png").string();
  EXPECT_EQ(WriteRewardPlot(data, path).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(path));
  // Drawing it anyway does not crash and keeps the size.
  const cv::Mat img = DrawRewardPlot(data, 400, 200);
  EXPECT_EQ(img.cols, 400);
  EXPECT_EQ(img.rows, 200);
}

TEST_F(PlotTest, MismatchedLabelsAreInvalidArgument) {
  const std::string path = (dir_ / "bad.png").string();
  RewardPlotData data = ThreeBands();
  data.true_subtask.pop_back();
  EXPECT_EQ(WriteRewardPlot(data, path).code(), absl::StatusCode::kInvalidArgument);
  data = ThreeBands();
  data.inferred_subtask = {0, 1, 2};
  EXPECT_EQ(WriteRewardPlot(data, path).code(), absl::StatusCode::kInvalidArgument);
  data = ThreeBands();
  data.failed_from = -7;
  EXPECT_EQ(WriteRewardPlot(data, path).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(WriteRewardPlot(ThreeBands(), path, 100, 50).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(path));
  // Labels may be left out entirely.
  data = ThreeBands();
  data.true_subtask.clear();
  EXPECT_TRUE(WriteRewardPlot(data, path).ok());
}

TEST_F(PlotTest, UnwritablePathIsInternal) {
  const std::string missing_dir = (dir_ / "no_such_dir" / "plot.png").string();
  EXPECT_EQ(WriteRewardPlot(ThreeBands(), missing_dir).code(), absl::StatusCode::kInternal);
  // A path that is a folder.
  EXPECT_EQ(WriteRewardPlot(ThreeBands(), dir_.string()).code(), absl::StatusCode::kInternal);
}

TEST_F(PlotTest, OddInputsStillDraw) {
  RewardPlotData data;
  data.reward = {1.0};  // one step
  data.true_subtask = {0};
  EXPECT_TRUE(WriteRewardPlot(data, (dir_ / "one.png").string()).ok());
  data.reward = {2.0, 2.0, 2.0};  // constant
  data.true_subtask = {0, 0, 0};
  EXPECT_TRUE(WriteRewardPlot(data, (dir_ / "flat.png").string()).ok());
  data.reward = {0.0, std::numeric_limits<double>::quiet_NaN(), 1.0, INFINITY};
  data.true_subtask = {0, 12, 1, -1};  // labels beyond the (empty) name list
  data.failed_from = 99;               // beyond the episode: nothing hatched
  EXPECT_TRUE(WriteRewardPlot(data, (dir_ / "nan.png").string()).ok());
  // Many subtasks: the legend wraps.
  data = ThreeBands();
  data.subtask_names.clear();
  for (int k = 0; k < 14; ++k) data.subtask_names.push_back("subtask number " + std::to_string(k));
  for (int t = 0; t < 90; ++t) data.true_subtask[t] = t * 14 / 90;
  EXPECT_TRUE(WriteRewardPlot(data, (dir_ / "many.png").string()).ok());
}

}  // namespace
}  // namespace reds
