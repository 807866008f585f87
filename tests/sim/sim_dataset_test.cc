// Episodes of the task suite written through DatasetWriter open with
// Dataset::Open; the reds-sim tool writes datasets, videos and sheets.
#include <cstdlib>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

#include "model/dataset.h"
#include "sim/sim.h"
#include "tests/scratch_dir.h"

namespace reds {
namespace {

std::string TempDir(const std::string& name) { return testing_dirs::ScratchDir(name); }

TEST(SimDatasetTest, ExpertAndRolloutEpisodesRoundTripThroughDatasetWriter) {
  const std::string dir = TempDir("sim_dataset") + "/data";
  SimOptions options;
  options.cameras = {"front", "wrist"};
  options.max_steps = 30;
  auto env = SimEnvironment::Create("door_open", options);
  ASSERT_TRUE(env.ok()) << env.status();
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok()) << writer.status();
  std::vector<SimEpisode> episodes;
  for (SimPolicyKind kind : {SimPolicyKind::kExpert, SimPolicyKind::kSuboptimal}) {
    for (uint64_t seed : {1, 2}) {
      auto episode = RunSimEpisode(**env, kind, seed);
      ASSERT_TRUE(episode.ok()) << episode.status();
      auto id = (*writer)->Add(episode->info, episode->frames);
      ASSERT_TRUE(id.ok()) << id.status();
      episodes.push_back(std::move(*episode));
    }
  }
  auto dataset = Dataset::Open(dir);
  ASSERT_TRUE(dataset.ok()) << dataset.status();
  ASSERT_EQ((*dataset)->num_episodes(), 4);
  for (int i = 0; i < 4; ++i) {
    const Episode& episode = (*dataset)->episode(i);
    const EpisodeInfo& info = episode.info();
    EXPECT_EQ(info.task, "door_open");
    EXPECT_EQ(info.labels, episodes[i].info.labels);
    EXPECT_EQ(info.dense_reward, episodes[i].info.dense_reward);
    EXPECT_EQ(static_cast<int>(info.dense_reward.size()), info.num_steps);
    EXPECT_EQ(info.cameras, options.cameras);
    EXPECT_EQ(info.source, i < 2 ? EpisodeSource::kExpert : EpisodeSource::kRollout);
    for (int camera = 0; camera < 2; ++camera) {
      auto frame = episode.LoadFrame(camera, info.num_steps - 1);
      ASSERT_TRUE(frame.ok()) << frame.status();
      EXPECT_EQ(cv::norm(*frame, episodes[i].frames[camera].back(), cv::NORM_L1), 0.0);
    }
  }
}

int RunCommand(const std::string& command) { return std::system((command + " > /dev/null 2>&1").c_str()); }

TEST(SimToolTest, GenerateWritesADatasetThatOpens) {
  const std::string dir = TempDir("sim_tool") + "/data";
  const std::string tool = REDS_SIM_TOOL;
  ASSERT_EQ(RunCommand(tool + " tasks"), 0);
  ASSERT_EQ(RunCommand(tool + " generate --task button_press --episodes 2 --policy suboptimal --seed 3 "
                       "--max_steps 20 --size 32 --out " + dir),
            0);
  ASSERT_EQ(RunCommand(tool + " generate --task button_press --episodes 1 --policy expert --seed 3 "
                       "--max_steps 20 --size 32 --cameras front --out " + dir + "_front"),
            0);
  auto dataset = Dataset::Open(dir);
  ASSERT_TRUE(dataset.ok()) << dataset.status();
  ASSERT_EQ((*dataset)->num_episodes(), 2);
  EXPECT_EQ((*dataset)->episode(0).info().source, EpisodeSource::kRollout);
  EXPECT_EQ((*dataset)->episode(0).info().cameras, (std::vector<std::string>{"front", "wrist"}));
  EXPECT_EQ((*dataset)->episode(0).info().height, 32);
  auto front = Dataset::Open(dir + "_front");
  ASSERT_TRUE(front.ok()) << front.status();
  EXPECT_EQ((*front)->episode(0).info().source, EpisodeSource::kExpert);
  const EpisodeInfo& expert = (*front)->episode(0).info();
  ASSERT_EQ(static_cast<int>(expert.dense_reward.size()), expert.num_steps);
  EXPECT_GT(expert.dense_reward.back(), expert.dense_reward.front());
  // Errors give a non-zero exit status.
  EXPECT_NE(RunCommand(tool + " generate --task nope --episodes 1 --out " + dir), 0);
  EXPECT_NE(RunCommand(tool + " generate --task push --episodes 1 --size 7 --out " + dir), 0);
}

TEST(SimToolTest, RenderWritesAVideoAndAContactSheet) {
  const std::string dir = TempDir("sim_render");
  const std::string tool = REDS_SIM_TOOL;
  ASSERT_EQ(RunCommand(tool + " render --task push --seed 1 --max_steps 20 --size 64 --video " + dir +
                "/push.mp4 --sheet " + dir + "/push.png"),
            0);
  EXPECT_GT(std::filesystem::file_size(dir + "/push.mp4"), 1000u);
  EXPECT_GT(std::filesystem::file_size(dir + "/push.png"), 1000u);
}

}  // namespace
}  // namespace reds
