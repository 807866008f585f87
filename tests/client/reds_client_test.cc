// Integration tests of the reds-client command line: a real RewardServer on
// 127.0.0.1 (tiny untrained model, in-process) and a tiny dataset written
// with DatasetWriter; the built reds-client binary runs as a subprocess.
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/dataset.h"
#include "model/synthetic.h"
#include "model/reward_model.h"
#include "server/reward_server.h"
#include "tests/server/server_test_util.h"
#include "tests/server/test_server.h"

#ifndef REDS_CLIENT_BIN
#error "REDS_CLIENT_BIN (the path of the reds-client binary) must be defined"
#endif

namespace reds {
namespace {
namespace fs = std::filesystem;
using testing_util::RandomEpisode;
using testing_util::TinyManifest;
using testing_util::WriteVersion;
using ::testing::HasSubstr;

constexpr int kSize = 16;
constexpr int kSteps = 6;

struct RunResult {
  int exit_code = -1;
  std::string output;  // stdout and stderr
};

// Runs `args` through the shell (stderr merged into stdout).
RunResult RunClient(const std::string& args) {
  const std::string command = absl::StrCat(REDS_CLIENT_BIN, " ", args, " 2>&1");
  RunResult result;
  FILE* pipe = ::popen(command.c_str(), "r");
  if (pipe == nullptr) return result;
  char buffer[4096];
  size_t n;
  while ((n = fread(buffer, 1, sizeof(buffer), pipe)) > 0) result.output.append(buffer, n);
  const int status = ::pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

int CountLinesStartingWith(const std::string& text, const std::string& prefix) {
  int count = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (absl::StartsWith(line, prefix)) ++count;
  }
  return count;
}

struct CsvTable {
  std::vector<std::string> header;
  std::vector<std::vector<double>> rows;
};

CsvTable ReadCsv(const std::string& path) {
  CsvTable table;
  std::ifstream in(path);
  std::string line;
  if (!std::getline(in, line)) return table;
  table.header = absl::StrSplit(line, ',');
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    std::vector<double> row;
    for (absl::string_view cell : absl::StrSplit(line, ',')) {
      double v = 0;
      EXPECT_TRUE(absl::SimpleAtod(cell, &v)) << "cell " << cell;
      row.push_back(v);
    }
    table.rows.push_back(row);
  }
  return table;
}

class RedsClientTest : public testing_util::ServerTest {
 protected:
  RedsClientTest() : ServerTest("reds_client") {}
  void SetUp() override {
    ServerTest::SetUp();
    WriteVersion(models_, "tiny", 1, /*seed=*/1);

    // One episode of the model's task, cameras in the reverse of the model's
    // order (the client must map them by name).
    const ModelManifest manifest = TinyManifest(kSize);
    EpisodeInfo info;
    info.task = manifest.tasks[0].name;
    info.instructions = manifest.tasks[0].instructions;
    info.cameras = {"wrist", "front"};
    info.num_steps = kSteps;
    info.height = kSize;
    info.width = kSize;
    info.labels = {0, 0, 1, 1, 2, 2};
    info.success = true;
    std::vector<StepFrames> steps = RandomEpisode(kSteps, 2, kSize, /*seed=*/7);
    std::vector<std::vector<cv::Mat>> frames(2);  // [camera][step]
    for (const StepFrames& step : steps) {
      frames[0].push_back(step[0]);
      frames[1].push_back(step[1]);
    }
    dataset_ = dir_ + "/data";
    auto writer = DatasetWriter::Create(dataset_);
    ASSERT_TRUE(writer.ok()) << writer.status();
    auto id = (*writer)->Add(info, frames);
    ASSERT_TRUE(id.ok()) << id.status();
    episode_ = dataset_ + "/" + *id;
    labels_ = info.labels;

    ServerOptions options = testing_util::TestServerOptions(models_);
    options.sessions.idle_timeout = absl::Seconds(30);
    options.data_root = dir_ + "/server_data";
    StartServer(options);
    if (server_ == nullptr) return;
    address_ = Address();
  }

  std::string Common() const { return absl::StrCat("--server ", address_, " --deadline_ms 20000"); }

  // The model library's scores of the dataset episode's frames (read back
  // from the dataset, in the model's camera order).
  std::vector<StepScore> LibraryScores(bool monotonic) {
    auto model = RewardModel::Load(models_ + "/tiny/1");
    EXPECT_TRUE(model.ok()) << model.status();
    auto dataset = Dataset::Open(dataset_);
    EXPECT_TRUE(dataset.ok()) << dataset.status();
    const Episode& episode = (*dataset)->episode(0);
    std::vector<StepFrames> frames;
    for (int t = 0; t < kSteps; ++t) {
      StepFrames step;
      for (const std::string& camera : (*model)->architecture().cameras) {
        const auto& names = episode.info().cameras;
        const int c = static_cast<int>(std::find(names.begin(), names.end(), camera) - names.begin());
        auto frame = episode.LoadFrame(c, t);
        EXPECT_TRUE(frame.ok()) << frame.status();
        step.push_back(*frame);
      }
      frames.push_back(step);
    }
    auto subtasks = (*model)->TaskSubtasks("stack");
    EXPECT_TRUE(subtasks.ok()) << subtasks.status();
    SessionOptions options;
    options.monotonic = monotonic;
    auto scores = (*model)->ScoreEpisode(frames, **subtasks, 64, nullptr, options);
    EXPECT_TRUE(scores.ok()) << scores.status();
    return scores.ok() ? *scores : std::vector<StepScore>{};
  }

  // Checks a CSV written by reds-client against the library's scores;
  // `raw`: the reward column holds the raw reward.
  void ExpectCsvMatchesLibrary(const std::string& csv, bool monotonic, bool raw) {
    const CsvTable table = ReadCsv(csv);
    const std::vector<std::string> want_header = {"step",    "reward",       "raw_reward",
                                                  "normalized_reward", "subtask", "true_subtask",
                                                  "similarity_0", "similarity_1", "similarity_2",
                                                  "confidence"};
    EXPECT_EQ(table.header, want_header);
    const std::vector<StepScore> want = LibraryScores(monotonic);
    ASSERT_EQ(table.rows.size(), want.size());
    ASSERT_EQ(want.size(), static_cast<size_t>(kSteps));
    for (size_t t = 0; t < want.size(); ++t) {
      const std::vector<double>& row = table.rows[t];
      ASSERT_EQ(row.size(), want_header.size()) << "row " << t;
      EXPECT_EQ(row[0], static_cast<double>(t));
      EXPECT_NEAR(row[1], raw ? want[t].reward : want[t].normalized_reward, 1e-4) << "step " << t;
      EXPECT_NEAR(row[2], want[t].reward, 1e-4) << "step " << t;
      EXPECT_NEAR(row[3], want[t].normalized_reward, 1e-4) << "step " << t;
      EXPECT_EQ(row[4], want[t].subtask) << "step " << t;
      EXPECT_EQ(row[5], labels_[t]) << "step " << t;
      for (size_t k = 0; k < 3; ++k) {
        EXPECT_NEAR(row[6 + k], want[t].similarity[k], 1e-4) << "step " << t << " subtask " << k;
      }
      if (std::isnan(want[t].confidence)) {
        EXPECT_TRUE(std::isnan(row[9])) << "step " << t;
      } else {
        EXPECT_NEAR(row[9], want[t].confidence, 1e-5) << "step " << t;
      }
    }
  }

  std::string dataset_, episode_, address_;
  std::vector<int> labels_;
};

TEST_F(RedsClientTest, ScorePrintsOneLinePerStepAndSummary) {
  const RunResult r = RunClient(absl::StrCat("score ", Common(), " --model tiny --episode ", episode_));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(CountLinesStartingWith(r.output, "step "), kSteps) << r.output;
  EXPECT_NE(r.output.find("version 1"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("server "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("summary: steps 6"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("round trip: p50"), std::string::npos) << r.output;
}

TEST_F(RedsClientTest, ScoreCsvEqualsLibraryScoreEpisode) {
  const std::string csv = dir_ + "/out.csv";
  const RunResult r = RunClient(
      absl::StrCat("score ", Common(), " --model tiny --episode ", episode_, " --csv ", csv));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(CountLinesStartingWith(r.output, "step "), 0) << r.output;  // rows go to the CSV
  EXPECT_NE(r.output.find("summary: steps 6"), std::string::npos) << r.output;
  ExpectCsvMatchesLibrary(csv, /*monotonic=*/false, /*raw=*/false);
}

TEST_F(RedsClientTest, ScorePngMonotonicRawCsvEqualsLibrary) {
  const std::string csv = dir_ + "/out.csv";
  const RunResult r = RunClient(absl::StrCat("score ", Common(), " --model tiny --version 1",
                                             " --episode ", episode_,
                                             " --png --monotonic --raw --csv ", csv));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  ExpectCsvMatchesLibrary(csv, /*monotonic=*/true, /*raw=*/true);
}

TEST_F(RedsClientTest, EpisodeCsvEqualsLibraryScoreEpisode) {
  const std::string csv = dir_ + "/out.csv";
  const RunResult r = RunClient(
      absl::StrCat("episode ", Common(), " --model tiny --episode ", episode_, " --csv ", csv));
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("summary: steps 6"), std::string::npos) << r.output;
  ExpectCsvMatchesLibrary(csv, /*monotonic=*/false, /*raw=*/false);
}

TEST_F(RedsClientTest, EpisodePrintsOneLinePerStep) {
  const RunResult r = RunClient(absl::StrCat("episode ", Common(), " --model tiny --episode ", episode_));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_EQ(CountLinesStartingWith(r.output, "step "), kSteps) << r.output;
}

TEST_F(RedsClientTest, ListShowsModelReady) {
  const RunResult r = RunClient(absl::StrCat("list ", Common()));
  EXPECT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("model tiny"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("version 1  READY"), std::string::npos) << r.output;
}

TEST_F(RedsClientTest, UnknownModelExitsOneWithNotFound) {
  for (const char* command : {"score", "episode"}) {
    const RunResult r =
        RunClient(absl::StrCat(command, " ", Common(), " --model nosuch --episode ", episode_));
    EXPECT_EQ(r.exit_code, 1) << command << ": " << r.output;
    EXPECT_NE(r.output.find("NOT_FOUND"), std::string::npos) << command << ": " << r.output;
  }
}

TEST_F(RedsClientTest, UnreachableServerExitsOneWithUnavailable) {
  server_.reset();
  const RunResult r = RunClient(absl::StrCat("list --server ", address_, " --deadline_ms 3000"));
  EXPECT_EQ(r.exit_code, 1) << r.output;
  EXPECT_NE(r.output.find("UNAVAILABLE"), std::string::npos) << r.output;
}

TEST_F(RedsClientTest, BadUsageExitsTwo) {
  EXPECT_EQ(RunClient(absl::StrCat("score ", Common(), " --model tiny")).exit_code, 2);  // no --episode
  EXPECT_EQ(RunClient(absl::StrCat("score ", Common(), " --episode ", episode_)).exit_code, 2);
  EXPECT_EQ(RunClient(absl::StrCat("score ", Common(), " --model tiny --version 1 --label stable",
                                   " --episode ", episode_))
                .exit_code,
            2);
  EXPECT_EQ(RunClient(absl::StrCat("score ", Common(), " --model tiny --episode ", dataset_,
                                   "/ep_999999"))
                .exit_code,
            2);
  EXPECT_EQ(RunClient(absl::StrCat("frobnicate ", Common())).exit_code, 2);
  EXPECT_EQ(RunClient("").exit_code, 2);
  EXPECT_EQ(RunClient(absl::StrCat("list ", Common(), " --no_such_flag")).exit_code, 2);
  EXPECT_EQ(RunClient(absl::StrCat("list ", Common(), " --version=abc")).exit_code, 2);
}

TEST_F(RedsClientTest, TheLifecycleFromTheCommandLine) {
  SyntheticOptions synthetic;
  synthetic.frame_size = kSize;
  synthetic.max_steps = 36;
  synthetic.episodes = 4;
  const std::string local = dir_ + "/local_demos";
  ASSERT_TRUE(WriteSyntheticDataset(local, synthetic).ok());
  synthetic.suboptimal = true;
  synthetic.episodes = 2;
  synthetic.seed = 50;
  ASSERT_TRUE(WriteSyntheticDataset(local, synthetic).ok());

  RunResult upload = RunClient(absl::StrCat("upload ", Common(), " --data ", local, " --dataset demos"));
  ASSERT_EQ(upload.exit_code, 0) << upload.output;
  EXPECT_THAT(upload.output, HasSubstr("dataset demos: 6 episodes"));
  RunResult datasets = RunClient(absl::StrCat("datasets ", Common()));
  ASSERT_EQ(datasets.exit_code, 0) << datasets.output;
  EXPECT_THAT(datasets.output, HasSubstr("demos  6 episodes (expert=4, rollout=2)"));

  RunResult train = RunClient(absl::StrCat("train ", Common(), " --model synth --datasets demos --steps 6 --batch 4"));
  ASSERT_EQ(train.exit_code, 0) << train.output;
  EXPECT_THAT(train.output, HasSubstr("step 6/6"));
  EXPECT_THAT(train.output, HasSubstr("val EPIC"));
  EXPECT_THAT(train.output, HasSubstr("SUCCEEDED: published model synth version 1"));

  RunResult relabel = RunClient(absl::StrCat("relabel ", Common(),
                                             " --model synth --version 1 --dataset demos --output_dataset demos_m0"));
  ASSERT_EQ(relabel.exit_code, 0) << relabel.output;
  EXPECT_THAT(relabel.output, HasSubstr("wrote dataset demos_m0"));
  EXPECT_EQ(CountLinesStartingWith(relabel.output, "  ep_"), 2) << relabel.output;  // the two rollouts

  RunResult jobs = RunClient(absl::StrCat("jobs ", Common()));
  ASSERT_EQ(jobs.exit_code, 0) << jobs.output;
  EXPECT_EQ(CountLinesStartingWith(jobs.output, "job-"), 2) << jobs.output;
  EXPECT_THAT(jobs.output, HasSubstr("-> version 1"));

  RunResult label = RunClient(absl::StrCat("label ", Common(), " --model synth --label stable --version 1"));
  ASSERT_EQ(label.exit_code, 0) << label.output;
  EXPECT_THAT(label.output, HasSubstr("labels: stable=1"));
  RunResult bad_label = RunClient(absl::StrCat("label ", Common(), " --model synth --label stable --version 5"));
  EXPECT_EQ(bad_label.exit_code, 1) << bad_label.output;
  EXPECT_THAT(bad_label.output, HasSubstr("NOT_FOUND"));
  RunResult unlabel = RunClient(absl::StrCat("unlabel ", Common(), " --model synth --label stable"));
  ASSERT_EQ(unlabel.exit_code, 0) << unlabel.output;
  EXPECT_THAT(unlabel.output, HasSubstr("labels: -"));

  RunResult bad_train = RunClient(absl::StrCat("train ", Common(), " --model synth --datasets demos --preset fastest"));
  EXPECT_EQ(bad_train.exit_code, 1) << bad_train.output;
  EXPECT_THAT(bad_train.output, HasSubstr("INVALID_ARGUMENT"));
  RunResult cancel = RunClient(absl::StrCat("cancel ", Common(), " --job job-999999"));
  EXPECT_EQ(cancel.exit_code, 1) << cancel.output;
  EXPECT_THAT(cancel.output, HasSubstr("NOT_FOUND"));
  RunResult usage = RunClient(absl::StrCat("train ", Common(), " --model synth"));
  EXPECT_EQ(usage.exit_code, 2) << usage.output;
}

TEST_F(RedsClientTest, HelpDocumentsEveryFlagAndExitsZero) {
  const RunResult r = RunClient("--help");
  EXPECT_EQ(r.exit_code, 0) << r.output;
  for (const char* flag : {"--server", "--model", "--version", "--label", "--episode", "--task",
                           "--monotonic", "--raw", "--png", "--csv", "--deadline_ms", "--dataset",
                           "--data", "--datasets", "--preset", "--steps", "--base_version",
                           "--output_dataset", "--job", "--no_wait"}) {
    EXPECT_NE(r.output.find(flag), std::string::npos) << flag;
  }
  for (const char* command : {"score", "episode", "list", "upload", "datasets", "train", "relabel",
                              "jobs", "watch", "cancel", "label", "unlabel"}) {
    EXPECT_NE(r.output.find(absl::StrCat("reds-client ", command)), std::string::npos) << command;
  }
}

}  // namespace
}  // namespace reds
