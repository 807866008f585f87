// reds-mujoco-demo against a real server: a live suite episode streamed step
// by step, its CSV, plot and video, and the pipelined mode giving the same
// rewards as the unpipelined one.
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "gtest/gtest.h"
#include "opencv2/imgcodecs.hpp"
#include "opencv2/videoio.hpp"
#include "server/reward_server.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

namespace reds {
namespace {

namespace fs = std::filesystem;

struct DemoRun {
  int exit_code = -1;
  std::string output;
};

DemoRun RunDemo(const std::string& args) {
  const std::string command = absl::StrCat(REDS_MUJOCO_DEMO_BIN, " ", args, " 2>&1");
  DemoRun run;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return run;
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) run.output.append(buffer, n);
  const int status = pclose(pipe);
  run.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return run;
}

// The CSV as rows of fields (header dropped).
std::vector<std::vector<std::string>> ReadRows(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  std::vector<std::vector<std::string>> rows;
  while (std::getline(in, line)) rows.push_back(absl::StrSplit(line, ','));
  return rows;
}

class MujocoDemoTest : public testing_util::ServerTest {
 protected:
  MujocoDemoTest() : ServerTest("reds_mujoco_demo") {}
  void SetUp() override {
    ServerTest::SetUp();
    // An untrained model taking the suite's 64 x 64 front + wrist frames.
    testing_util::WriteVersion(models_, "drawer", 1, /*seed=*/5,
                               testing_util::TinyManifest(64, {"front", "wrist"}));
    ServerOptions options = testing_util::TestServerOptions(models_);
    options.grace_period = absl::ZeroDuration();
    StartServer(options);
  }
  std::string Args(const std::string& out, const std::string& extra) const {
    return absl::StrCat("--server ", Address(),
                        " --model drawer --task drawer_open --policy suboptimal --seed 3"
                        " --max_steps 20 --quiet --out ", out, " ", extra);
  }
};

TEST_F(MujocoDemoTest, StreamsALiveEpisodeAndWritesCsvPlotAndVideo) {
  const std::string out = dir_ + "/live";
  const DemoRun run = RunDemo(Args(out, ""));
  ASSERT_EQ(run.exit_code, 0) << run.output;
  EXPECT_NE(run.output.find("control loop: send -> reply p50"), std::string::npos) << run.output;
  EXPECT_NE(run.output.find("21 steps"), std::string::npos) << run.output;

  // One CSV row per step (Reset + 20 Steps), steps numbered in order, the
  // true subtask in range.
  const auto rows = ReadRows(out + "/steps.csv");
  ASSERT_EQ(rows.size(), 21u);
  for (size_t t = 0; t < rows.size(); ++t) {
    ASSERT_EQ(rows[t].size(), 12u);  // ..., server_us, confidence
    EXPECT_EQ(rows[t][11], "nan");      // an untrained model has no confidence references
    EXPECT_EQ(rows[t][0], std::to_string(t));
    const int true_subtask = std::stoi(rows[t][5]);
    EXPECT_GE(true_subtask, 0);
    EXPECT_LT(true_subtask, 3);
  }

  // The plot is a picture, not a blank canvas: many distinct colours.
  const cv::Mat plot = cv::imread(out + "/reward.png");
  ASSERT_FALSE(plot.empty());
  EXPECT_GE(plot.cols, 600);
  cv::Scalar mean, stddev;
  cv::meanStdDev(plot, mean, stddev);
  EXPECT_GT(stddev[0] + stddev[1] + stddev[2], 30.0);

  // The video: one frame per step.
  cv::VideoCapture video(out + "/episode.mp4");
  ASSERT_TRUE(video.isOpened());
  int frames = 0;
  cv::Mat frame;
  while (video.read(frame)) ++frames;
  EXPECT_EQ(frames, 21);
}

TEST_F(MujocoDemoTest, PipelinedRunScoresLikeTheUnpipelinedOne) {
  const DemoRun one = RunDemo(Args(dir_ + "/p1", "--pipeline 1"));
  ASSERT_EQ(one.exit_code, 0) << one.output;
  const DemoRun four = RunDemo(Args(dir_ + "/p4", "--pipeline 4"));
  ASSERT_EQ(four.exit_code, 0) << four.output;
  EXPECT_NE(four.output.find("(pipeline 4)"), std::string::npos) << four.output;
  const auto a = ReadRows(dir_ + "/p1/steps.csv");
  const auto b = ReadRows(dir_ + "/p4/steps.csv");
  ASSERT_EQ(a.size(), b.size());
  for (size_t t = 0; t < a.size(); ++t) {
    EXPECT_NEAR(std::stod(a[t][3]), std::stod(b[t][3]), 1e-6) << "raw reward, step " << t;
    EXPECT_EQ(a[t][4], b[t][4]) << "subtask, step " << t;
    EXPECT_EQ(a[t][5], b[t][5]) << "true subtask, step " << t;
  }
}

TEST_F(MujocoDemoTest, BadUsageAndUnknownModel) {
  EXPECT_EQ(RunDemo("--task drawer_open").exit_code, 2);  // no --model
  EXPECT_EQ(RunDemo(Args(dir_ + "/x", "--pipeline 0")).exit_code, 2);
  EXPECT_EQ(RunDemo(Args(dir_ + "/x", "--policy sideways")).exit_code, 2);
  const DemoRun unknown = RunDemo(absl::StrCat("--server 127.0.0.1:", server_->port(),
                                           " --model nope --task drawer_open --quiet"));
  EXPECT_EQ(unknown.exit_code, 1);
  EXPECT_NE(unknown.output.find("NOT_FOUND"), std::string::npos) << unknown.output;
}

}  // namespace
}  // namespace reds
