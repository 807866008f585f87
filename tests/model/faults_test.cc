// Faults while the library writes and reads its files: a full disk while a
// model version or a dataset episode is saved (simulated with RLIMIT_FSIZE,
// which makes write() fail with EFBIG past the limit, as ENOSPC would on a
// full file system) is a clear RESOURCE_EXHAUSTED naming the file, leaves
// nothing partial and keeps what was stored; a frame file corrupted while a
// training run reads the dataset ends it with DATA_LOSS naming the file and
// writes no model. (SIGKILL while saving: tests/scripts/kill_while_saving.sh.)
#include <signal.h>
#include <sys/resource.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/dataset.h"
#include "model/evaluation.h"
#include "model/file_util.h"
#include "model/reward_model.h"
#include "model/trainer.h"
#include "tests/model/testing_util.h"

namespace reds {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;
using testutil::ColourDataOptions;
using testutil::FreshTempDir;
using testutil::OpenOrDie;
using testutil::TinyArchitecture;

// While alive, files of this process cannot grow past `bytes` (write()
// fails with EFBIG instead of raising SIGXFSZ): a disk that fills up.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) {
    old_handler_ = ::signal(SIGXFSZ, SIG_IGN);
    ::getrlimit(RLIMIT_FSIZE, &old_);
    rlimit limit = old_;
    limit.rlim_cur = bytes;
    ::setrlimit(RLIMIT_FSIZE, &limit);
  }
  ~FileSizeLimit() {
    ::setrlimit(RLIMIT_FSIZE, &old_);
    ::signal(SIGXFSZ, old_handler_);
  }

 private:
  rlimit old_{};
  sighandler_t old_handler_ = SIG_DFL;
};

TrainOptions OneStep() {
  TrainOptions t;
  t.steps = 2;
  t.batch_size = 4;
  t.epic_samples = 2;
  t.val_fraction = 0;
  t.warmup_steps = 1;
  t.threads = 2;
  t.log_every = 1000;
  return t;
}

std::vector<std::string> Entries(const std::string& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::directory_iterator(dir)) out.push_back(e.path().filename().string());
  std::sort(out.begin(), out.end());
  return out;
}

std::string WriteData(const std::string& name, int episodes) {
  const std::string dir = (fs::path(FreshTempDir(name)) / "data").string();
  ColourDataOptions o;
  o.episodes = episodes;
  o.steps = 12;
  absl::Status s = testutil::WriteColourDataset(dir, o);
  CHECK(s.ok()) << s;
  return dir;
}

TEST(FaultsTest, AFullDiskWhileSavingAModelIsResourceExhaustedAndKeepsTheOldVersion) {
  auto data = OpenOrDie(WriteData("fulldisk_model", 4));
  const fs::path repo = fs::path(FreshTempDir("fulldisk_repo")) / "colour";
  auto v1 = Train(*data, TinyArchitecture(), OneStep(), InferenceOptions(), (repo / "1").string(), nullptr);
  ASSERT_TRUE(v1.ok()) << v1.status();
  const auto weights_size = fs::file_size(repo / "1" / "weights.pt");
  const std::string v1_weights = *ReadFile((repo / "1" / "weights.pt").string());
  ASSERT_GT(weights_size, 8192u) << "the limit below must cut the weights file";

  absl::StatusOr<TrainResult> v2 = absl::UnknownError("not run");
  {
    FileSizeLimit full(4096);
    v2 = Train(*data, TinyArchitecture(), OneStep(), InferenceOptions(), (repo / "2").string(), nullptr);
  }
  ASSERT_FALSE(v2.ok());
  EXPECT_EQ(v2.status().code(), absl::StatusCode::kResourceExhausted) << v2.status();
  EXPECT_THAT(std::string(v2.status().message()), HasSubstr("weights.pt")) << v2.status();
  // Nothing partial: no version 2, no staging folder left beside version 1.
  EXPECT_EQ(Entries(repo.string()), std::vector<std::string>({"1"}));
  // Version 1 is byte for byte what it was, and loads.
  EXPECT_EQ(*ReadFile((repo / "1" / "weights.pt").string()), v1_weights);
  EXPECT_TRUE(RewardModel::Load((repo / "1").string()).ok());
  // With space again, the same save succeeds.
  auto retried = Train(*data, TinyArchitecture(), OneStep(), InferenceOptions(), (repo / "2").string(), nullptr);
  EXPECT_TRUE(retried.ok()) << retried.status();
  EXPECT_TRUE(RewardModel::Load((repo / "2").string()).ok());
}

TEST(FaultsTest, AFullDiskWhileWritingAnEpisodeKeepsTheEpisodesWrittenBefore) {
  const std::string dir = WriteData("fulldisk_data", 2);
  ColourDataOptions o;
  o.steps = 12;
  testutil::ColourEpisode e = testutil::MakeColourEpisode(o, 7);
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok()) << writer.status();
  absl::StatusOr<std::string> added = absl::UnknownError("not run");
  {
    FileSizeLimit full(256);  // below one 16x16 PNG
    added = (*writer)->Add(e.info, e.frames);
  }
  EXPECT_FALSE(added.ok());
  EXPECT_EQ(added.status().code(), absl::StatusCode::kResourceExhausted) << added.status();
  // The dataset still opens, with the two episodes written before and no
  // partial episode folder.
  auto data = Dataset::Open(dir);
  ASSERT_TRUE(data.ok()) << data.status();
  EXPECT_EQ((*data)->num_episodes(), 2);
  for (const std::string& name : Entries(dir)) {
    EXPECT_THAT(name, ::testing::AnyOf("manifest.json", "ep_000000", "ep_000001")) << "left behind";
  }
}

TEST(FaultsTest, AFrameCorruptedDuringTrainingIsDataLossNamingTheFile) {
  const std::string dir = WriteData("corrupt_during_training", 6);
  DatasetOptions options;
  options.frame_cache_bytes = 0;  // every step reads its frames from disk
  auto data = Dataset::Open(dir, options);
  ASSERT_TRUE(data.ok()) << data.status();
  const std::string out = (fs::path(FreshTempDir("corrupt_out")) / "model").string();
  TrainOptions t = OneStep();
  t.steps = 50;
  t.log_every = 1;
  std::vector<std::string> corrupted;
  auto result = Train(**data, TinyArchitecture(), t, InferenceOptions(), out,
                      [&](const TrainProgress& p) {
                        if (p.step != 2) return;
                        // Every frame file of every episode goes bad on disk.
                        for (const auto& f : fs::recursive_directory_iterator(dir)) {
                          if (f.path().extension() != ".png") continue;
                          std::ofstream(f.path(), std::ios::trunc) << "not a png any more";
                          corrupted.push_back(f.path().string());
                        }
                      });
  ASSERT_FALSE(corrupted.empty());
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kDataLoss) << result.status();
  const std::string message(result.status().message());
  bool names_a_file = false;
  for (const std::string& path : corrupted) names_a_file |= message.find(path) != std::string::npos;
  EXPECT_TRUE(names_a_file) << message;
  EXPECT_FALSE(fs::exists(out)) << "a model was written from a failed run";
}

}  // namespace
}  // namespace reds
