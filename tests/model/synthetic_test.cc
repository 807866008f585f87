#include "model/synthetic.h"

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <set>
#include <string>
#include <unistd.h>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "model/dataset.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/imgproc.hpp"

namespace reds {
namespace {

namespace fs = std::filesystem;

// Every test folder lives under one per-process root, removed at exit.
std::string TestRoot();
class RemoveTestRoot : public ::testing::Environment {
 public:
  void TearDown() override { std::filesystem::remove_all(TestRoot()); }
};
std::string TestRoot() {
  static const std::string root =
      (std::filesystem::path(::testing::TempDir()) /
       absl::StrCat("reds_synthetic_test_", ::getpid(), "_", std::random_device{}()))
          .string();
  return root;
}
[[maybe_unused]] ::testing::Environment* const kRemoveTestRoot =
    ::testing::AddGlobalTestEnvironment(new RemoveTestRoot);

bool SamePixels(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

int MaxLabel(const EpisodeInfo& info) {
  return *std::max_element(info.labels.begin(), info.labels.end());
}


// Pixels that are clearly red (block), green (target) and blue (gripper).
int CountRed(const cv::Mat& f) {
  int n = 0;
  for (auto it = f.begin<cv::Vec3b>(); it != f.end<cv::Vec3b>(); ++it) {
    if ((*it)[0] > 150 && (*it)[1] < 90 && (*it)[2] < 90) ++n;
  }
  return n;
}
int CountBlue(const cv::Mat& f) {
  int n = 0;
  for (auto it = f.begin<cv::Vec3b>(); it != f.end<cv::Vec3b>(); ++it) {
    if ((*it)[2] > 150 && (*it)[0] < 100 && (*it)[1] < 130) ++n;
  }
  return n;
}
int CountGreen(const cv::Mat& f) {
  int n = 0;
  for (auto it = f.begin<cv::Vec3b>(); it != f.end<cv::Vec3b>(); ++it) {
    if ((*it)[1] > 170 && (*it)[0] < 160 && (*it)[2] < 160) ++n;
  }
  return n;
}

TEST(SyntheticTest, InstructionsAreThreeDistinct) {
  auto ins = SyntheticInstructions();
  ASSERT_EQ(ins.size(), 3u);
  EXPECT_EQ(std::set<std::string>(ins.begin(), ins.end()).size(), 3u);
  EXPECT_EQ(ins[0], "a robot gripper reaching the red block.");
}

TEST(SyntheticTest, DeterministicForSeed) {
  SyntheticOptions options;
  options.two_cameras = true;
  for (bool suboptimal : {false, true}) {
    options.suboptimal = suboptimal;
    SyntheticEpisode a = MakeSyntheticEpisode(options, 17);
    SyntheticEpisode b = MakeSyntheticEpisode(options, 17);
    EXPECT_TRUE(a.info == b.info);
    ASSERT_EQ(a.frames.size(), b.frames.size());
    for (size_t c = 0; c < a.frames.size(); ++c) {
      ASSERT_EQ(a.frames[c].size(), b.frames[c].size());
      for (size_t t = 0; t < a.frames[c].size(); ++t) {
        EXPECT_TRUE(SamePixels(a.frames[c][t], b.frames[c][t]));
      }
    }
    SyntheticEpisode other = MakeSyntheticEpisode(options, 18);
    EXPECT_FALSE(SamePixels(a.frames[0][0], other.frames[0][0]));
  }
}

TEST(SyntheticTest, ExpertsAreValidMonotoneAndSucceed) {
  SyntheticOptions options;
  for (uint64_t seed = 0; seed < 200; ++seed) {
    SyntheticEpisode ep = MakeSyntheticEpisode(options, seed);
    const EpisodeInfo& info = ep.info;
    ASSERT_TRUE(ValidateEpisodeInfo(info).ok()) << ValidateEpisodeInfo(info);
    EXPECT_EQ(info.source, EpisodeSource::kExpert);
    EXPECT_EQ(info.task, "synthetic_push");
    EXPECT_EQ(info.num_subtasks(), 3);
    EXPECT_LE(info.num_steps, options.max_steps);
    EXPECT_EQ(info.failed_from, -1);
    EXPECT_TRUE(std::is_sorted(info.labels.begin(), info.labels.end())) << "seed " << seed;
    EXPECT_EQ(info.labels.front(), 0) << "seed " << seed;
    EXPECT_EQ(info.labels.back(), 2) << "seed " << seed;
    EXPECT_GE(std::count(info.labels.begin(), info.labels.end(), 2), 8) << "seed " << seed;
    EXPECT_GE(std::count(info.labels.begin(), info.labels.end(), 1), 1) << "seed " << seed;
    EXPECT_TRUE(info.success) << "seed " << seed;
  }
}

TEST(SyntheticTest, ExpertsFitShortEpisodes) {
  SyntheticOptions options;
  options.max_steps = 36;
  for (uint64_t seed = 0; seed < 20; ++seed) {
    SyntheticEpisode ep = MakeSyntheticEpisode(options, seed);
    EXPECT_LE(ep.info.num_steps, 36);
    EXPECT_TRUE(ep.info.success) << "seed " << seed;
  }
}

TEST(SyntheticTest, SuboptimalReachASpreadOfSubtasks) {
  SyntheticOptions options;
  options.suboptimal = true;
  std::set<int> max_labels;
  int successes = 0, decreasing = 0;
  const int n = 40;
  for (uint64_t seed = 0; seed < n; ++seed) {
    SyntheticEpisode ep = MakeSyntheticEpisode(options, seed);
    const EpisodeInfo& info = ep.info;
    ASSERT_TRUE(ValidateEpisodeInfo(info).ok()) << ValidateEpisodeInfo(info);
    EXPECT_EQ(info.source, EpisodeSource::kRollout);
    EXPECT_EQ(info.failed_from, -1);
    EXPECT_LE(info.num_steps, options.max_steps);
    max_labels.insert(MaxLabel(info));
    successes += info.success;
    decreasing += !std::is_sorted(info.labels.begin(), info.labels.end());
  }
  EXPECT_EQ(max_labels, (std::set<int>{0, 1, 2}));
  EXPECT_LE(successes, n / 4);  // mostly failures
  EXPECT_GE(decreasing, 1);     // some go back
}

TEST(SyntheticTest, FramesAreRgbWithDistinctObjectsAndChangeWhenThingsMove) {
  SyntheticOptions options;
  options.frame_size = 64;
  options.two_cameras = true;
  SyntheticEpisode ep = MakeSyntheticEpisode(options, 3);
  ASSERT_EQ(ep.info.cameras, (std::vector<std::string>{"front", "wrist"}));
  ASSERT_EQ(ep.frames.size(), 2u);
  for (const auto& cam : ep.frames) {
    ASSERT_EQ(static_cast<int>(cam.size()), ep.info.num_steps);
    for (const cv::Mat& f : cam) {
      EXPECT_EQ(f.type(), CV_8UC3);
      EXPECT_EQ(f.rows, 64);
      EXPECT_EQ(f.cols, 64);
    }
  }
  const cv::Mat& first = ep.frames[0][0];
  EXPECT_GT(CountRed(first), 20);
  EXPECT_GT(CountGreen(first), 20);
  EXPECT_GT(CountBlue(first), 8);
  // The wrist camera is centred on the gripper: blue in the middle, bigger.
  const cv::Mat& wrist = ep.frames[1][0];
  EXPECT_GT(CountBlue(wrist), 3 * CountBlue(first));
  cv::Vec3b centre = wrist.at<cv::Vec3b>(32, 32);
  EXPECT_GT(centre[2], 150);
  EXPECT_LT(centre[0], 100);
  // Reaching: the gripper moves, so consecutive frames differ (both cameras).
  ASSERT_EQ(ep.info.labels[1], 0);
  EXPECT_FALSE(SamePixels(ep.frames[0][0], ep.frames[0][1]));
  EXPECT_FALSE(SamePixels(ep.frames[1][0], ep.frames[1][1]));
  EXPECT_FALSE(SamePixels(ep.frames[0][0], ep.frames[1][0]));
  // Holding: nothing moves.
  const int last = ep.info.num_steps - 1;
  EXPECT_TRUE(SamePixels(ep.frames[0][last], ep.frames[0][last - 1]));
}

TEST(SyntheticTest, OneCameraByDefault) {
  SyntheticEpisode ep = MakeSyntheticEpisode(SyntheticOptions{}, 0);
  EXPECT_EQ(ep.info.cameras, std::vector<std::string>{"front"});
  EXPECT_EQ(ep.frames.size(), 1u);
}

TEST(SyntheticTest, WritesAnOpenableDataset) {
  const std::string dir =
      (fs::path(TestRoot()) / "dataset").string();
  fs::remove_all(dir);
  SyntheticOptions options;
  options.episodes = 3;
  options.frame_size = 32;
  options.two_cameras = true;
  options.seed = 5;
  ASSERT_TRUE(WriteSyntheticDataset(dir, options).ok());
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ((*ds)->num_episodes(), 3);
  SyntheticEpisode expected = MakeSyntheticEpisode(options, 6);
  const Episode& ep = (*ds)->episode(1);
  EpisodeInfo info = expected.info;
  info.id = "ep_000001";
  EXPECT_TRUE(ep.info() == info);
  auto f = ep.LoadFrame(1, 4);
  ASSERT_TRUE(f.ok());
  EXPECT_TRUE(SamePixels(*f, expected.frames[1][4]));
  // Appends.
  ASSERT_TRUE(WriteSyntheticDataset(dir, options).ok());
  EXPECT_EQ((*Dataset::Open(dir))->num_episodes(), 6);
}

TEST(SyntheticTest, BadOptionsAreInvalidArgument) {
  SyntheticOptions options;
  options.frame_size = 4;
  EXPECT_EQ(WriteSyntheticDataset(TestRoot() + "/never", options).code(),
            absl::StatusCode::kInvalidArgument);
  options.frame_size = 64;
  options.max_steps = 0;
  EXPECT_EQ(WriteSyntheticDataset(TestRoot() + "/never", options).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(TestRoot() + "/never"));
}

// Writes a contact sheet to $REDS_SYNTHETIC_DUMP (for eyeballing; off in CI).
// Writes a contact sheet of expert and suboptimal episodes (both cameras,
// labels drawn on each cell) and checks that it reads back whole. Set
// REDS_SYNTHETIC_DUMP=/path/prefix to keep the pictures for a person to look at.
TEST(SyntheticTest, ContactSheetWritesReadablePng) {
  const char* dump = std::getenv("REDS_SYNTHETIC_DUMP");
  const std::string out =
      dump != nullptr ? std::string(dump)
                      : (std::filesystem::temp_directory_path() /
                         absl::StrCat("reds_synthetic_sheet_", getpid()))
                            .string();
  SyntheticOptions options;
  options.two_cameras = true;
  for (bool sub : {false, true}) {
    options.suboptimal = sub;
    std::vector<cv::Mat> rows;
    for (uint64_t seed = 0; seed < 6; ++seed) {
      SyntheticEpisode ep = MakeSyntheticEpisode(options, seed);
      std::vector<cv::Mat> cells;
      for (int t = 0; t < ep.info.num_steps; t += std::max(1, ep.info.num_steps / 8)) {
        cv::Mat cell;
        cv::vconcat(ep.frames[0][t], ep.frames[1][t], cell);
        cv::putText(cell, std::to_string(ep.info.labels[t]), {2, 10}, cv::FONT_HERSHEY_PLAIN,
                    0.8, {0, 0, 0});
        cells.push_back(cell);
      }
      cells.resize(9, cv::Mat(128, 64, CV_8UC3, cv::Scalar(0, 0, 0)));
      cv::Mat row;
      cv::hconcat(cells, row);
      rows.push_back(row);
    }
    cv::Mat sheet, bgr;
    cv::vconcat(rows, sheet);
    cv::cvtColor(sheet, bgr, cv::COLOR_RGB2BGR);
    const std::string path = absl::StrCat(out, sub ? "_suboptimal.png" : "_expert.png");
    ASSERT_TRUE(cv::imwrite(path, bgr)) << path;
    cv::Mat back = cv::imread(path, cv::IMREAD_COLOR);
    ASSERT_FALSE(back.empty()) << path;
    EXPECT_EQ(back.size(), bgr.size());
    EXPECT_EQ(back.rows, 6 * 128);
    EXPECT_EQ(back.cols, 9 * 64);
    if (dump == nullptr) std::filesystem::remove(path);
  }
}

}  // namespace
}  // namespace reds
