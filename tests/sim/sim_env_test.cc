// Tests of SimEnvironment: task list, errors, determinism, rendering, variants.
#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include <gtest/gtest.h>

#include "opencv2/core.hpp"
#include "sim/sim.h"
#include "tests/scratch_dir.h"

namespace reds {
namespace {

std::string TempDir(const std::string& name) { return testing_dirs::ScratchDir(name); }

std::string WriteFile(const std::string& dir, const std::string& name, const std::string& text) {
  std::string path = dir + "/" + name;
  std::ofstream(path) << text;
  return path;
}

SimOptions NoCameras() {
  SimOptions options;
  options.cameras.clear();
  return options;
}

double StdDev(const cv::Mat& image) {
  cv::Scalar mean, stddev;
  cv::meanStdDev(image.reshape(1), mean, stddev);
  return stddev[0];
}

TEST(SimTasksTest, ListsAtLeastSixTasksWithTwoToFourSubtasks) {
  const auto& tasks = ListSimTasks();
  ASSERT_GE(tasks.size(), 6u);
  std::set<std::string> names;
  for (const SimTaskInfo& task : tasks) {
    EXPECT_TRUE(names.insert(task.name).second) << task.name;
    EXPECT_GE(task.num_subtasks(), 2) << task.name;
    EXPECT_LE(task.num_subtasks(), 4) << task.name;
    EXPECT_EQ(task.predicates.size(), task.instructions.size()) << task.name;
    for (const std::string& instruction : task.instructions) EXPECT_FALSE(instruction.empty());
    EXPECT_GE(task.state_names.size(), 5u) << task.name;
  }
  // The pairs kept for generalisation tests.
  ASSERT_TRUE(FindSimTask("door_open").ok());
  ASSERT_TRUE(FindSimTask("door_close").ok());
  ASSERT_TRUE(FindSimTask("window_close").ok());
  EXPECT_EQ(FindSimTask("door_open")->object, FindSimTask("door_close")->object);
  EXPECT_NE(FindSimTask("door_close")->object, FindSimTask("window_close")->object);
}

TEST(SimEnvironmentTest, UnknownTaskIsNotFound) {
  auto env = SimEnvironment::Create("make_coffee", NoCameras());
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(env.status().message().find("drawer_open"), std::string::npos)
      << "the error should list the known tasks: " << env.status();
  EXPECT_EQ(FindSimTask("make_coffee").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(SimSceneXml("make_coffee").status().code(), absl::StatusCode::kNotFound);
}

TEST(SimEnvironmentTest, BadOptionsAreInvalidArgument) {
  std::vector<SimOptions> bad(6);
  bad[0].cameras = {"side"};
  bad[1].cameras = {"front", "front"};
  bad[2].image_size = 8;
  bad[3].image_size = kSimMaxImageSize + 1;
  bad[4].max_steps = 0;
  bad[5].action_repeat = 0;
  for (size_t i = 0; i < bad.size(); ++i) {
    auto env = SimEnvironment::Create("drawer_open", bad[i]);
    ASSERT_FALSE(env.ok()) << i;
    EXPECT_EQ(env.status().code(), absl::StatusCode::kInvalidArgument) << i << ": " << env.status();
  }
  EXPECT_EQ(ParseSimPolicyKind("random").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(SimEnvironmentTest, BrokenSceneFileIsInvalidArgumentWithMujocosMessage) {
  const std::string dir = TempDir("sim_broken_scene");
  SimOptions options = NoCameras();
  options.scene_file = WriteFile(dir, "broken.xml", "<mujoco><worldbody><geom type=\"box\"");
  auto env = SimEnvironment::Create("push", options);
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(env.status().message().find("MuJoCo"), std::string::npos) << env.status();
  EXPECT_NE(env.status().message().find("broken.xml"), std::string::npos) << env.status();
}

TEST(SimEnvironmentTest, SceneWithoutTheTaskBodiesIsInvalidArgument) {
  const std::string dir = TempDir("sim_empty_scene");
  SimOptions options = NoCameras();
  options.scene_file = WriteFile(
      dir, "empty.xml", "<mujoco><worldbody><geom type=\"plane\" size=\"1 1 0.1\"/></worldbody></mujoco>");
  auto env = SimEnvironment::Create("push", options);
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(env.status().message().find("'hand'"), std::string::npos) << env.status();
}

TEST(SimEnvironmentTest, MissingSceneFileIsNotFound) {
  SimOptions options = NoCameras();
  options.scene_file = "/nonexistent/scene.xml";
  auto env = SimEnvironment::Create("push", options);
  ASSERT_FALSE(env.ok());
  EXPECT_EQ(env.status().code(), absl::StatusCode::kNotFound);
}

TEST(SimEnvironmentTest, BuiltinSceneRoundTripsThroughAFile) {
  const std::string dir = TempDir("sim_scene_roundtrip");
  auto xml = SimSceneXml("door_close");
  ASSERT_TRUE(xml.ok()) << xml.status();
  SimOptions options = NoCameras();
  options.scene_file = WriteFile(dir, "door.xml", *xml);
  auto env = SimEnvironment::Create("door_close", options);
  ASSERT_TRUE(env.ok()) << env.status();
  auto obs = (*env)->Reset(4);
  ASSERT_TRUE(obs.ok()) << obs.status();
  EXPECT_EQ(obs->state.size(), (*env)->task().state_names.size());
}

TEST(SimEnvironmentTest, StepErrorsHaveExactCodes) {
  SimOptions options = NoCameras();
  options.max_steps = 2;
  auto env = SimEnvironment::Create("button_press", options);
  ASSERT_TRUE(env.ok()) << env.status();
  EXPECT_EQ((*env)->Step({0, 0, 0, 0}).status().code(), absl::StatusCode::kFailedPrecondition);
  ASSERT_TRUE((*env)->Reset(1).ok());
  EXPECT_EQ((*env)->Step({0, std::nan(""), 0, 0}).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto first = (*env)->Step({5, -5, 0, 1});  // clamped, fine
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_FALSE(first->done);
  auto second = (*env)->Step({0, 0, 0, 1});
  ASSERT_TRUE(second.ok());
  EXPECT_TRUE(second->done);
  EXPECT_EQ((*env)->Step({0, 0, 0, 1}).status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST(SimEnvironmentTest, ActionMovesTheTcpByTheDocumentedStep) {
  auto env = SimEnvironment::Create("push", NoCameras());
  ASSERT_TRUE(env.ok());
  auto obs = (*env)->Reset(2);
  ASSERT_TRUE(obs.ok());
  const double x0 = obs->state[0];
  for (int i = 0; i < 5; ++i) obs = (*env)->Step({1, 0, 0, 0});
  ASSERT_TRUE(obs.ok());
  // The servo lags the set-point by about a centimetre at full speed...
  EXPECT_GT(obs->state[0] - x0, 3 * kSimMaxStep);
  for (int i = 0; i < 5; ++i) obs = (*env)->Step({0, 0, 0, 0});
  ASSERT_TRUE(obs.ok());
  // ...and settles where 5 steps of +1 put it: 5 * kSimMaxStep further.
  EXPECT_NEAR(obs->state[0] - x0, 5 * kSimMaxStep, 0.002);
}

TEST(SimEnvironmentTest, SameSeedGivesIdenticalFramesStatesAndLabels) {
  SimOptions options;
  options.cameras = {"front", "wrist"};
  options.max_steps = 25;
  auto a = SimEnvironment::Create("drawer_open", options);
  auto b = SimEnvironment::Create("drawer_open", options);
  ASSERT_TRUE(a.ok() && b.ok());
  auto ea = RunSimEpisode(**a, SimPolicyKind::kSuboptimal, 7);
  auto eb = RunSimEpisode(**b, SimPolicyKind::kSuboptimal, 7);
  ASSERT_TRUE(ea.ok() && eb.ok()) << ea.status() << eb.status();
  EXPECT_EQ(ea->info.labels, eb->info.labels);
  EXPECT_EQ(ea->states, eb->states);
  ASSERT_EQ(ea->frames.size(), 2u);
  for (size_t c = 0; c < 2; ++c) {
    ASSERT_EQ(ea->frames[c].size(), eb->frames[c].size());
    for (size_t t = 0; t < ea->frames[c].size(); ++t) {
      ASSERT_EQ(cv::norm(ea->frames[c][t], eb->frames[c][t], cv::NORM_L1), 0.0) << c << " " << t;
    }
  }
  // Another seed draws another scene.
  auto other = (*a)->Reset(8);
  auto again = (*b)->Reset(7);
  ASSERT_TRUE(other.ok() && again.ok());
  EXPECT_NE(other->state, again->state);
  EXPECT_GT(cv::norm(other->frames[0], again->frames[0], cv::NORM_L1), 0.0);
}

TEST(SimEnvironmentTest, FramesAreNotBlankAndChangeWhenTheObjectMoves) {
  SimOptions options;
  options.cameras = {"front"};
  options.max_steps = 90;
  auto env = SimEnvironment::Create("drawer_open", options);
  ASSERT_TRUE(env.ok()) << env.status();
  auto episode = RunSimEpisode(**env, SimPolicyKind::kExpert, 3);
  ASSERT_TRUE(episode.ok()) << episode.status();
  const auto& frames = episode->frames[0];
  EXPECT_EQ(frames[0].type(), CV_8UC3);
  EXPECT_GT(StdDev(frames[0]), 15.0);
  // Find a stretch where the drawer (state[4]) moves while the TCP moves
  // with it, and one where nothing moves: pixels change only in the first.
  const int q = 4;
  int moving = -1;
  for (size_t t = 1; t < episode->states.size(); ++t) {
    if (episode->states[t][q] - episode->states[t - 1][q] > 0.004) {
      moving = static_cast<int>(t);
      break;
    }
  }
  ASSERT_GT(moving, 0) << "the drawer never moved";
  EXPECT_GT(cv::norm(frames[moving], frames[moving - 1], cv::NORM_L1) / frames[0].total(), 0.5);
  const int last = static_cast<int>(frames.size()) - 1;
  EXPECT_NEAR(episode->states[last][q], episode->states[last - 1][q], 1e-4);
  EXPECT_LT(cv::norm(frames[last], frames[last - 1], cv::NORM_L1) / frames[0].total(), 0.5);
  EXPECT_GT(cv::norm(frames[last], frames[0], cv::NORM_L1) / frames[0].total(), 3.0);
}

TEST(SimEnvironmentTest, EveryCameraAndSizeRenders) {
  const std::vector<std::vector<std::string>> camera_sets = {{"front"}, {"wrist"}, {"wrist", "front"}};
  for (int size : {64, 224}) {
    for (const auto& cameras : camera_sets) {
      SimOptions options;
      options.cameras = cameras;
      options.image_size = size;
      auto env = SimEnvironment::Create("peg_insert", options);
      ASSERT_TRUE(env.ok()) << env.status();
      auto obs = (*env)->Reset(5);
      ASSERT_TRUE(obs.ok()) << obs.status();
      ASSERT_EQ(obs->frames.size(), cameras.size());
      for (const cv::Mat& frame : obs->frames) {
        EXPECT_EQ(frame.rows, size);
        EXPECT_EQ(frame.cols, size);
        EXPECT_EQ(frame.type(), CV_8UC3);
        EXPECT_GT(StdDev(frame), 10.0) << cameras[0] << " " << size;
      }
      if (cameras.size() == 2) {  // wrist and front differ
        EXPECT_GT(cv::norm(obs->frames[0], obs->frames[1], cv::NORM_L1), 0.0);
      }
    }
  }
}

TEST(SimEnvironmentTest, VariantsAreOffByDefaultAndChangePixelsNotPhysics) {
  EXPECT_FALSE(SimOptions().variants.any());
  SimOptions plain;
  SimOptions varied;
  varied.variants.lighting = varied.variants.table_colour = true;
  varied.variants.camera_pose = varied.variants.distractors = true;
  auto a = SimEnvironment::Create("window_close", plain);
  auto b = SimEnvironment::Create("window_close", varied);
  ASSERT_TRUE(a.ok() && b.ok());
  auto oa = (*a)->Reset(11);
  auto ob = (*b)->Reset(11);
  ASSERT_TRUE(oa.ok() && ob.ok());
  EXPECT_EQ(oa->state, ob->state);
  EXPECT_GT(cv::norm(oa->frames[0], ob->frames[0], cv::NORM_L1) / oa->frames[0].total(), 5.0);
}

TEST(SimEnvironmentTest, RenderDetailParsesItsTwoNames) {
  auto reference = ParseSimRenderDetail("reference");
  auto fast = ParseSimRenderDetail("fast");
  ASSERT_TRUE(reference.ok() && fast.ok());
  EXPECT_EQ(*reference, SimRenderDetail::kReference);
  EXPECT_EQ(*fast, SimRenderDetail::kFast);
  EXPECT_STREQ(SimRenderDetailName(*fast), "fast");
  EXPECT_EQ(SimOptions().render_detail, SimRenderDetail::kReference);
  EXPECT_EQ(ParseSimRenderDetail("coarse").status().code(), absl::StatusCode::kInvalidArgument);
}

// The fast detail draws the same scene more coarsely: the same physics, frames
// that differ (it does something) but stay within about a grey level of the
// reference on average. Without the table's tiles the table alone would move
// the front camera's mean by several levels (its lighting follows the quads).
TEST(SimEnvironmentTest, FastRenderDetailStaysCloseToTheReference) {
  for (const std::string task : {"push", "drawer_open"}) {
    SimOptions reference;
    reference.cameras = {"front", "wrist"};
    reference.max_steps = 40;
    reference.variants.lighting = reference.variants.distractors = true;
    SimOptions fast = reference;
    fast.render_detail = SimRenderDetail::kFast;
    auto a = SimEnvironment::Create(task, reference);
    auto b = SimEnvironment::Create(task, fast);
    auto c = SimEnvironment::Create(task, fast);
    ASSERT_TRUE(a.ok() && b.ok() && c.ok());
    auto ea = RunSimEpisode(**a, SimPolicyKind::kExpert, 4);
    auto eb = RunSimEpisode(**b, SimPolicyKind::kExpert, 4);
    auto ec = RunSimEpisode(**c, SimPolicyKind::kExpert, 4);
    ASSERT_TRUE(ea.ok() && eb.ok() && ec.ok());
    EXPECT_EQ(ea->states, eb->states);
    EXPECT_EQ(ea->info.labels, eb->info.labels);
    for (size_t cam = 0; cam < 2; ++cam) {
      double sum = 0;
      size_t values = 0;
      for (size_t t = 0; t < ea->frames[cam].size(); ++t) {
        ASSERT_EQ(eb->frames[cam][t].size(), ea->frames[cam][t].size());
        sum += cv::norm(ea->frames[cam][t], eb->frames[cam][t], cv::NORM_L1);
        values += ea->frames[cam][t].total() * 3;
        // Fast frames are as deterministic as the reference's.
        ASSERT_EQ(cv::norm(eb->frames[cam][t], ec->frames[cam][t], cv::NORM_L1), 0.0) << t;
      }
      const double mean_difference = sum / values;
      EXPECT_GT(mean_difference, 0.0) << task << " camera " << cam;
      EXPECT_LT(mean_difference, 1.5) << task << " camera " << cam;
    }
  }
}

}  // namespace
}  // namespace reds
