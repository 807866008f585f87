#include "model/dataset.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <glog/logging.h>
#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "model/file_util.h"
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
       absl::StrCat("reds_dataset_test_", ::getpid(), "_", std::random_device{}()))
          .string();
  return root;
}
[[maybe_unused]] ::testing::Environment* const kRemoveTestRoot =
    ::testing::AddGlobalTestEnvironment(new RemoveTestRoot);
using json = nlohmann::json;
using ::testing::HasSubstr;
using ::testing::Not;

std::string FreshDir(const std::string& name) {
  static std::mt19937_64 rng(std::random_device{}());
  fs::path dir = fs::path(TestRoot()) / absl::StrCat(name, "_", rng());
  fs::remove_all(dir);
  return dir.string();
}

std::vector<std::string> ListDir(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

EpisodeInfo MakeInfo(int steps = 4, int height = 6, int width = 8) {
  EpisodeInfo info;
  info.task = "toy";
  info.instructions = {"reach", "grasp", "lift"};
  info.cameras = {"front", "wrist"};
  info.num_steps = steps;
  info.height = height;
  info.width = width;
  for (int t = 0; t < steps; ++t) info.labels.push_back(std::min(2, t * 3 / steps));
  info.failed_from = -1;
  info.success = true;
  info.source = EpisodeSource::kExpert;
  return info;
}

// Random RGB frames for every camera and step of `info`.
std::vector<std::vector<cv::Mat>> MakeFrames(const EpisodeInfo& info, uint64_t seed) {
  cv::RNG rng(seed);
  std::vector<std::vector<cv::Mat>> frames(info.cameras.size());
  for (auto& cam : frames) {
    for (int t = 0; t < info.num_steps; ++t) {
      cv::Mat f(info.height, info.width, CV_8UC3);
      rng.fill(f, cv::RNG::UNIFORM, 0, 256);
      cam.push_back(f);
    }
  }
  return frames;
}

bool SamePixels(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && cv::norm(a, b, cv::NORM_INF) == 0;
}

// Writes a dataset with `n` episodes; returns the dir.
std::string WriteDataset(const std::string& name, int n) {
  const std::string dir = FreshDir(name);
  auto writer = DatasetWriter::Create(dir);
  CHECK(writer.ok()) << writer.status();
  for (int i = 0; i < n; ++i) {
    EpisodeInfo info = MakeInfo();
    auto id = (*writer)->Add(info, MakeFrames(info, 100 + i));
    CHECK(id.ok()) << id.status();
  }
  return dir;
}

json ReadJson(const std::string& path) { return json::parse(*ReadFile(path)); }
void WriteJson(const std::string& path, const json& j) {
  CHECK(WriteFileAtomic(path, j.dump(2)).ok());
}

// ------------------------------------------------------------ sources ----

TEST(EpisodeSourceTest, NamesRoundTrip) {
  for (EpisodeSource s :
       {EpisodeSource::kExpert, EpisodeSource::kRollout, EpisodeSource::kRelabelled}) {
    auto parsed = ParseEpisodeSource(EpisodeSourceName(s));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, s);
  }
  EXPECT_STREQ(EpisodeSourceName(EpisodeSource::kRelabelled), "relabelled");
  EXPECT_EQ(ParseEpisodeSource("teleop").status().code(), absl::StatusCode::kInvalidArgument);
}

// ---------------------------------------------------------- validation ----

class ValidateTest : public ::testing::Test {
 protected:
  void SetUp() override {
    info_ = MakeInfo();
    info_.id = "ep_000042";
  }
  void ExpectInvalid(const std::string& fragment) {
    absl::Status s = ValidateEpisodeInfo(info_);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    EXPECT_THAT(std::string(s.message()), HasSubstr("ep_000042"));
    EXPECT_THAT(std::string(s.message()), HasSubstr(fragment));
  }
  EpisodeInfo info_;
};

TEST_F(ValidateTest, GoodInfoPasses) { EXPECT_TRUE(ValidateEpisodeInfo(info_).ok()); }

TEST_F(ValidateTest, EmptyIdIsAllowed) {
  info_.id = "";
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
}

TEST_F(ValidateTest, UnsafeIdFails) {
  info_.id = "../x";
  EXPECT_EQ(ValidateEpisodeInfo(info_).code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(ValidateTest, LabelTooLargeFails) {
  info_.labels[2] = 3;
  ExpectInvalid("step 2");
}

TEST_F(ValidateTest, LabelBelowMinusOneFails) {
  info_.labels[1] = -2;
  ExpectInvalid("step 1");
}

TEST_F(ValidateTest, LabelCountMismatchFails) {
  info_.labels.push_back(2);
  ExpectInvalid("labels");
}

TEST_F(ValidateTest, NonMonotonicExpertFailsIgnoringUnlabelled) {
  info_.labels = {0, -1, 2, -1};
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
  info_.labels = {0, 2, -1, 1};
  ExpectInvalid("step 3");
}

TEST_F(ValidateTest, NonMonotonicRolloutIsAllowed) {
  info_.labels = {0, 2, -1, 1};
  info_.source = EpisodeSource::kRollout;
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
  info_.source = EpisodeSource::kRelabelled;
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
}

TEST_F(ValidateTest, NoInstructionsFails) {
  info_.instructions.clear();
  info_.labels.assign(info_.num_steps, kUnlabelled);
  ExpectInvalid("instruction");
}

TEST_F(ValidateTest, EmptyInstructionFails) {
  info_.instructions[1] = "";
  ExpectInvalid("instruction 1");
}

TEST_F(ValidateTest, NoCamerasFails) {
  info_.cameras.clear();
  ExpectInvalid("camera");
}

TEST_F(ValidateTest, DuplicateCameraFails) {
  info_.cameras = {"front", "front"};
  ExpectInvalid("front");
}

TEST_F(ValidateTest, NoStepsFails) {
  info_.num_steps = 0;
  info_.labels.clear();
  ExpectInvalid("num_steps");
}

TEST_F(ValidateTest, BadFrameSizeFails) {
  info_.height = 0;
  ExpectInvalid("frame size");
}

TEST_F(ValidateTest, FailedFromOutOfRangeFails) {
  info_.failed_from = 4;
  ExpectInvalid("failed_from");
  info_.failed_from = -2;
  ExpectInvalid("failed_from");
  info_.failed_from = 3;
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
  EXPECT_TRUE(info_.failed_at(3));
  EXPECT_FALSE(info_.failed_at(2));
}

TEST_F(ValidateTest, DenseRewardIsEmptyOrOnePerStep) {
  ASSERT_TRUE(info_.dense_reward.empty());
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
  info_.dense_reward = {0.0f, 0.5f, 1.5f, 2.0f};
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
  info_.dense_reward = {0.0f, 0.5f, 1.5f};
  ExpectInvalid("3 dense rewards for num_steps = 4");
  info_.dense_reward = {0.0f, 0.5f, 1.5f, 2.0f, 2.0f};
  ExpectInvalid("5 dense rewards for num_steps = 4");
}

TEST_F(ValidateTest, NonFiniteDenseRewardFailsNamingTheStep) {
  info_.dense_reward = {0.0f, 0.5f, std::nanf(""), 2.0f};
  ExpectInvalid("step 2: dense reward nan");
  info_.dense_reward = {std::numeric_limits<float>::infinity(), 0.5f, 1.0f, 2.0f};
  ExpectInvalid("step 0: dense reward inf");
  // Negative values are fine: the field holds any finite reward.
  info_.dense_reward = {-3.0f, 0.5f, 1.0f, 2.0f};
  EXPECT_TRUE(ValidateEpisodeInfo(info_).ok());
}

TEST(EpisodeInfoTest, EqualityComparesTheDenseReward) {
  EpisodeInfo a = MakeInfo();
  EpisodeInfo b = a;
  EXPECT_TRUE(a == b);
  b.dense_reward = {0.0f, 1.0f, 2.0f, 3.0f};
  EXPECT_TRUE(a != b);
  a.dense_reward = b.dense_reward;
  EXPECT_TRUE(a == b);
  a.dense_reward[3] = 2.5f;
  EXPECT_TRUE(a != b);
}

// ---------------------------------------------------------- round trip ----

TEST(DatasetTest, RoundTripKeepsInfoAndPixels) {
  const std::string dir = FreshDir("roundtrip");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok()) << writer.status();
  std::vector<EpisodeInfo> infos;
  std::vector<std::vector<std::vector<cv::Mat>>> all_frames;
  for (int i = 0; i < 3; ++i) {
    EpisodeInfo info = MakeInfo(3 + i);
    if (i == 1) {
      info.source = EpisodeSource::kRollout;
      info.success = false;
      info.labels = {1, 0, -1, 0};
      info.failed_from = 2;
    }
    if (i == 2) info.source = EpisodeSource::kRelabelled;
    auto frames = MakeFrames(info, i);
    auto id = (*writer)->Add(info, frames);
    ASSERT_TRUE(id.ok()) << id.status();
    EXPECT_EQ(*id, absl::StrCat("ep_00000", i));
    info.id = *id;
    infos.push_back(info);
    all_frames.push_back(frames);
  }
  EXPECT_EQ((*writer)->num_episodes(), 3);

  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ((*ds)->num_episodes(), 3);
  EXPECT_EQ((*ds)->dir(), dir);
  for (int i = 0; i < 3; ++i) {
    const Episode& ep = (*ds)->episode(i);
    EXPECT_TRUE(ep.info() == infos[i]) << i;
    EXPECT_EQ((*ds)->FindEpisode(infos[i].id), i);
    for (int c = 0; c < 2; ++c) {
      for (int t = 0; t < ep.info().num_steps; ++t) {
        auto f = ep.LoadFrame(c, t);
        ASSERT_TRUE(f.ok()) << f.status();
        EXPECT_EQ(f->type(), CV_8UC3);
        EXPECT_TRUE(SamePixels(*f, all_frames[i][c][t])) << i << " " << c << " " << t;
      }
    }
  }
  EXPECT_EQ((*ds)->FindEpisode("ep_999999"), -1);
  EXPECT_EQ((*ds)->digest().size(), 64u);
}

TEST(DatasetTest, DenseRewardRoundTripsExactlyAsShortDecimals) {
  const std::string dir = FreshDir("dense_reward");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok()) << writer.status();
  EpisodeInfo info = MakeInfo(6);
  // Values with float noise (none is exact in binary except 0 and 2.5).
  info.dense_reward = {0.0f, 0.1f, 1.37f, 2.5f, 2.9999998f, 1.0e-7f};
  auto id = (*writer)->Add(info, MakeFrames(info, 7));
  ASSERT_TRUE(id.ok()) << id.status();
  info.id = *id;

  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  const EpisodeInfo& read = (*ds)->episode(0).info();
  EXPECT_EQ(read.dense_reward, info.dense_reward);
  EXPECT_TRUE(read == info);
  // Stored as the shortest decimals that read back as the same floats.
  const std::string text = *ReadFile(dir + "/ep_000000/episode.json");
  EXPECT_THAT(text, HasSubstr("\"dense_reward\""));
  const json stored = json::parse(text)["dense_reward"];
  ASSERT_EQ(stored.size(), 6u);
  EXPECT_EQ(stored[1].dump(), "0.1");
  EXPECT_EQ(stored[2].dump(), "1.37");
  EXPECT_EQ(stored[3].dump(), "2.5");
}

TEST(DatasetTest, EpisodeWithoutDenseRewardHasNoKeyAndOldFilesRewriteByteIdentical) {
  // An episode.json as written before the field existed.
  const json old_meta = {{"id", "ep_000000"},
                         {"task", "toy"},
                         {"instructions", {"reach", "grasp", "lift"}},
                         {"cameras", {"front", "wrist"}},
                         {"num_steps", 4},
                         {"height", 6},
                         {"width", 8},
                         {"labels", {0, 0, 1, 2}},
                         {"failed_from", -1},
                         {"success", true},
                         {"source", "expert"}};
  const std::string old_text = old_meta.dump(2) + "\n";
  const std::string dir = FreshDir("old_meta");
  {
    auto writer = DatasetWriter::Create(dir);
    ASSERT_TRUE(writer.ok()) << writer.status();
    EpisodeInfo info = MakeInfo();
    ASSERT_TRUE((*writer)->Add(info, MakeFrames(info, 3)).ok());
  }
  ASSERT_TRUE(WriteFileAtomic(dir + "/ep_000000/episode.json", old_text).ok());
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  const Episode& episode = (*ds)->episode(0);
  EXPECT_TRUE(episode.info().dense_reward.empty());

  // Rewriting it (as relabelling or copying does) gives the same bytes.
  const std::string copy = FreshDir("old_meta_copy");
  auto writer = DatasetWriter::Create(copy);
  ASSERT_TRUE(writer.ok()) << writer.status();
  std::vector<std::vector<cv::Mat>> frames(2);
  for (int c = 0; c < 2; ++c) {
    for (int t = 0; t < 4; ++t) {
      auto f = episode.LoadFrame(c, t);
      ASSERT_TRUE(f.ok()) << f.status();
      frames[c].push_back(*f);
    }
  }
  ASSERT_TRUE((*writer)->Add(episode.info(), frames).ok());
  const std::string rewritten = *ReadFile(copy + "/ep_000000/episode.json");
  EXPECT_EQ(rewritten, old_text);
  EXPECT_THAT(rewritten, Not(HasSubstr("dense_reward")));
}

TEST(DatasetTest, FilesOnDiskAreRgbPngsInBgrOrder) {
  const std::string dir = FreshDir("rgb");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo(1, 2, 2);
  std::vector<std::vector<cv::Mat>> frames(2, {cv::Mat(2, 2, CV_8UC3, cv::Scalar(255, 0, 0))});
  auto id = (*writer)->Add(info, frames);
  ASSERT_TRUE(id.ok());
  cv::Mat on_disk = cv::imread(dir + "/ep_000000/front/000000.png", cv::IMREAD_UNCHANGED);
  ASSERT_EQ(on_disk.type(), CV_8UC3);
  // Red in RGB is (0, 0, 255) in OpenCV's BGR order.
  EXPECT_EQ(on_disk.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 255));
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok());
  auto f = (*ds)->episode(0).LoadFrame(0, 0);
  ASSERT_TRUE(f.ok());
  EXPECT_EQ(f->at<cv::Vec3b>(1, 1), cv::Vec3b(255, 0, 0));
}

TEST(DatasetTest, EmptyDatasetOpens) {
  const std::string dir = FreshDir("empty");
  ASSERT_TRUE(DatasetWriter::Create(dir).ok());
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  EXPECT_EQ((*ds)->num_episodes(), 0);
}

TEST(DatasetTest, LoadFrameIndexOutOfRangeIsInvalidArgument) {
  auto ds = Dataset::Open(WriteDataset("range", 1));
  ASSERT_TRUE(ds.ok());
  const Episode& ep = (*ds)->episode(0);
  EXPECT_EQ(ep.LoadFrame(2, 0).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ep.LoadFrame(-1, 0).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ep.LoadFrame(0, 4).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ep.LoadFrame(0, -1).status().code(), absl::StatusCode::kInvalidArgument);
}

// -------------------------------------------------------------- writer ----

TEST(DatasetWriterTest, FreshIdsContinueAfterLargestExisting) {
  const std::string dir = WriteDataset("ids", 2);
  {
    auto writer = DatasetWriter::Create(dir);
    ASSERT_TRUE(writer.ok());
    EXPECT_EQ((*writer)->num_episodes(), 2);
    EpisodeInfo info = MakeInfo();
    info.id = "ep_000010";
    EXPECT_EQ(*(*writer)->Add(info, MakeFrames(info, 1)), "ep_000010");
    info.id = "";
    EXPECT_EQ(*(*writer)->Add(info, MakeFrames(info, 2)), "ep_000011");
    info.id = "custom_name";
    EXPECT_EQ(*(*writer)->Add(info, MakeFrames(info, 3)), "custom_name");
    EXPECT_EQ((*writer)->num_episodes(), 5);
  }
  // A folder left on disk by a crash (not in the manifest) is skipped too.
  fs::create_directories(dir + "/ep_000020");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo();
  EXPECT_EQ(*(*writer)->Add(info, MakeFrames(info, 4)), "ep_000021");
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  EXPECT_EQ((*ds)->num_episodes(), 6);
  EXPECT_EQ((*ds)->episode(4).info().id, "custom_name");
}

TEST(DatasetWriterTest, DuplicateIdIsAlreadyExists) {
  const std::string dir = WriteDataset("dup", 1);
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo();
  info.id = "ep_000000";
  EXPECT_EQ((*writer)->Add(info, MakeFrames(info, 1)).status().code(),
            absl::StatusCode::kAlreadyExists);
}

TEST(DatasetWriterTest, LeavesNoTemporaryFiles) {
  const std::string dir = WriteDataset("notmp", 3);
  EXPECT_EQ(ListDir(dir),
            (std::vector<std::string>{"ep_000000", "ep_000001", "ep_000002", "manifest.json"}));
  EXPECT_EQ(ListDir(dir + "/ep_000001"),
            (std::vector<std::string>{"episode.json", "front", "wrist"}));
  EXPECT_EQ(ListDir(dir + "/ep_000001/front"),
            (std::vector<std::string>{"000000.png", "000001.png", "000002.png", "000003.png"}));
  json manifest = ReadJson(dir + "/manifest.json");
  EXPECT_EQ(manifest["format"], "reds-dataset");
  EXPECT_EQ(manifest["format_version"], 1);
  EXPECT_EQ(manifest["episodes"], (std::vector<std::string>{"ep_000000", "ep_000001", "ep_000002"}));
}

TEST(DatasetWriterTest, CreateOnBadManifestIsInvalidArgument) {
  const std::string dir = FreshDir("badmanifest_writer");
  fs::create_directories(dir);
  ASSERT_TRUE(WriteFileAtomic(dir + "/manifest.json", "{not json").ok());
  EXPECT_EQ(DatasetWriter::Create(dir).status().code(), absl::StatusCode::kInvalidArgument);
}

class AddRejectsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = WriteDataset("add_rejects", 1);
    auto writer = DatasetWriter::Create(dir_);
    ASSERT_TRUE(writer.ok());
    writer_ = std::move(*writer);
    info_ = MakeInfo();
    info_.id = "ep_000077";
    frames_ = MakeFrames(info_, 7);
    before_ = ListDir(dir_);
    manifest_before_ = *ReadFile(dir_ + "/manifest.json");
  }
  // Expects Add to fail with INVALID_ARGUMENT naming the episode and each of
  // `fragments`, and to have written nothing.
  void ExpectRejected(const std::vector<std::string>& fragments) {
    auto id = writer_->Add(info_, frames_);
    ASSERT_EQ(id.status().code(), absl::StatusCode::kInvalidArgument) << id.status();
    const std::string msg(id.status().message());
    EXPECT_THAT(msg, HasSubstr("ep_000077"));
    for (const auto& f : fragments) EXPECT_THAT(msg, HasSubstr(f));
    EXPECT_EQ(ListDir(dir_), before_);
    EXPECT_EQ(*ReadFile(dir_ + "/manifest.json"), manifest_before_);
    EXPECT_EQ(writer_->num_episodes(), 1);
  }
  std::string dir_;
  std::unique_ptr<DatasetWriter> writer_;
  EpisodeInfo info_;
  std::vector<std::vector<cv::Mat>> frames_;
  std::vector<std::string> before_;
  std::string manifest_before_;
};

TEST_F(AddRejectsTest, CamerasOfUnequalLength) {
  frames_[1].pop_back();
  ExpectRejected({"wrist", "equal length"});
}

TEST_F(AddRejectsTest, WrongNumberOfCameras) {
  frames_.pop_back();
  ExpectRejected({"camera"});
}

TEST_F(AddRejectsTest, FrameOfWrongSize) {
  frames_[0][2] = cv::Mat(7, 8, CV_8UC3, cv::Scalar(1, 2, 3));
  ExpectRejected({"front", "step 2"});
}

TEST_F(AddRejectsTest, FrameOfWrongChannelCount) {
  frames_[1][3] = cv::Mat(6, 8, CV_8UC1, cv::Scalar(1));
  ExpectRejected({"wrist", "step 3"});
  frames_[1][3] = cv::Mat(6, 8, CV_8UC4, cv::Scalar(1, 2, 3, 4));
  ExpectRejected({"wrist", "step 3"});
}

TEST_F(AddRejectsTest, FrameOfWrongDepth) {
  frames_[0][0] = cv::Mat(6, 8, CV_32FC3, cv::Scalar(0.5, 0.5, 0.5));
  ExpectRejected({"front", "step 0"});
}

TEST_F(AddRejectsTest, EmptyFrame) {
  frames_[0][1] = cv::Mat();
  ExpectRejected({"front", "step 1"});
}

TEST_F(AddRejectsTest, BadInfo) {
  info_.labels[1] = 5;
  ExpectRejected({"step 1"});
}

TEST_F(AddRejectsTest, NonMonotonicExpert) {
  info_.labels = {1, 1, 0, 2};
  ExpectRejected({"step 2"});
}

// ----------------------------------------------------- bad data at Open ----

TEST(DatasetOpenTest, MissingDirIsNotFound) {
  EXPECT_EQ(Dataset::Open(FreshDir("missing")).status().code(), absl::StatusCode::kNotFound);
}

TEST(DatasetOpenTest, MissingManifestIsNotFound) {
  const std::string dir = FreshDir("nomanifest");
  fs::create_directories(dir);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kNotFound);
}

TEST(DatasetOpenTest, BadManifestJsonIsInvalidArgument) {
  const std::string dir = WriteDataset("badjson", 1);
  ASSERT_TRUE(WriteFileAtomic(dir + "/manifest.json", "{\"format\": ").ok());
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(DatasetOpenTest, WrongFormatIsInvalidArgument) {
  const std::string dir = WriteDataset("badformat", 1);
  json m = ReadJson(dir + "/manifest.json");
  m["format"] = "something-else";
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
  m.erase("format");
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(DatasetOpenTest, WrongFormatVersionIsInvalidArgument) {
  const std::string dir = WriteDataset("badversion", 1);
  json m = ReadJson(dir + "/manifest.json");
  m["format_version"] = 2;
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
  m["format_version"] = "1";
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(DatasetOpenTest, DuplicateOrUnsafeManifestIdsAreInvalidArgument) {
  const std::string dir = WriteDataset("dupmanifest", 1);
  json m = ReadJson(dir + "/manifest.json");
  m["episodes"] = {"ep_000000", "ep_000000"};
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
  m["episodes"] = {"../ep_000000"};
  WriteJson(dir + "/manifest.json", m);
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(DatasetOpenTest, MissingEpisodeFolderIsDataLoss) {
  const std::string dir = WriteDataset("noepisode", 2);
  fs::remove_all(dir + "/ep_000001");
  absl::Status s = Dataset::Open(dir).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(s.message()), HasSubstr("ep_000001"));
}

// Opening after one edit of ep_000001/episode.json.
class EpisodeJsonTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = WriteDataset("episode_json", 2);
    path_ = dir_ + "/ep_000001/episode.json";
    meta_ = ReadJson(path_);
  }
  absl::Status OpenEdited() {
    WriteJson(path_, meta_);
    return Dataset::Open(dir_).status();
  }
  void ExpectInvalid(const std::vector<std::string>& fragments = {}) {
    absl::Status s = OpenEdited();
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    const std::string msg(s.message());
    EXPECT_THAT(msg, HasSubstr("ep_000001"));
    for (const auto& f : fragments) EXPECT_THAT(msg, HasSubstr(f));
  }
  std::string dir_, path_;
  json meta_;
};

TEST_F(EpisodeJsonTest, UnchangedOpens) { EXPECT_TRUE(OpenEdited().ok()); }

TEST_F(EpisodeJsonTest, BadJson) {
  ASSERT_TRUE(WriteFileAtomic(path_, "[1, 2").ok());
  absl::Status s = Dataset::Open(dir_).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(s.message()), HasSubstr("ep_000001"));
}

TEST_F(EpisodeJsonTest, MissingField) {
  meta_.erase("num_steps");
  ExpectInvalid({"num_steps"});
}

TEST_F(EpisodeJsonTest, WrongFieldType) {
  meta_["labels"] = {0, "one", 2, 2};
  ExpectInvalid({"labels"});
}

TEST_F(EpisodeJsonTest, IdDoesNotMatchFolder) {
  meta_["id"] = "ep_000000";
  ExpectInvalid({"folder"});
}

TEST_F(EpisodeJsonTest, LabelOutOfRange) {
  meta_["labels"][3] = 3;
  ExpectInvalid({"step 3"});
  meta_["labels"][3] = -2;
  ExpectInvalid({"step 3"});
}

TEST_F(EpisodeJsonTest, LabelCountMismatch) {
  meta_["labels"] = {0, 0, 1};
  ExpectInvalid({"labels"});
}

TEST_F(EpisodeJsonTest, NonMonotonicExpert) {
  meta_["labels"] = {0, 2, -1, 1};
  ExpectInvalid({"step 3"});
  meta_["source"] = "rollout";
  EXPECT_TRUE(OpenEdited().ok());
}

TEST_F(EpisodeJsonTest, EmptyInstruction) {
  meta_["instructions"][0] = "";
  ExpectInvalid({"instruction 0"});
}

TEST_F(EpisodeJsonTest, NoInstructions) {
  meta_["instructions"] = json::array();
  meta_["labels"] = {-1, -1, -1, -1};
  ExpectInvalid({"instruction"});
}

TEST_F(EpisodeJsonTest, NoCameras) {
  meta_["cameras"] = json::array();
  ExpectInvalid({"camera"});
}

TEST_F(EpisodeJsonTest, DuplicateCameras) {
  meta_["cameras"] = {"front", "front"};
  ExpectInvalid({"duplicate camera"});
}

TEST_F(EpisodeJsonTest, NoSteps) {
  meta_["num_steps"] = 0;
  meta_["labels"] = json::array();
  ExpectInvalid({"num_steps"});
}

TEST_F(EpisodeJsonTest, FailedFromOutOfRange) {
  meta_["failed_from"] = 4;
  ExpectInvalid({"failed_from"});
  meta_["failed_from"] = 3;
  EXPECT_TRUE(OpenEdited().ok());
}

TEST_F(EpisodeJsonTest, UnknownSource) {
  meta_["source"] = "teleop";
  ExpectInvalid({"teleop"});
}

TEST_F(EpisodeJsonTest, DenseRewardPresentOpens) {
  meta_["dense_reward"] = {0, 0.5, 1.25, 3};  // integers are numbers too
  ASSERT_TRUE(OpenEdited().ok());
  auto ds = Dataset::Open(dir_);
  ASSERT_TRUE(ds.ok());
  EXPECT_EQ((*ds)->episode(1).info().dense_reward, std::vector<float>({0.0f, 0.5f, 1.25f, 3.0f}));
  EXPECT_TRUE((*ds)->episode(0).info().dense_reward.empty());
}

TEST_F(EpisodeJsonTest, DenseRewardCountMismatch) {
  meta_["dense_reward"] = {0.0, 0.5, 1.0};
  ExpectInvalid({"3 dense rewards for num_steps = 4"});
  meta_["dense_reward"] = json::array();  // an empty list counts as none
  EXPECT_TRUE(OpenEdited().ok());
}

TEST_F(EpisodeJsonTest, DenseRewardWrongType) {
  meta_["dense_reward"] = {0.0, "half", 1.0, 2.0};
  ExpectInvalid({"dense_reward", "a list of numbers"});
  meta_["dense_reward"] = 1.0;
  ExpectInvalid({"dense_reward", "a list of numbers"});
  // JSON has no NaN: a writer that emits NaN gives null.
  meta_["dense_reward"] = {0.0, nullptr, 1.0, 2.0};
  ExpectInvalid({"dense_reward"});
}

TEST_F(EpisodeJsonTest, DenseRewardOutOfFloatRangeIsNotFinite) {
  meta_["dense_reward"] = {0.0, 0.5, 1e300, 2.0};
  ExpectInvalid({"step 2", "not finite"});
}

TEST_F(EpisodeJsonTest, MoreStepsThanFramesIsDataLoss) {
  meta_["num_steps"] = 5;
  meta_["labels"] = {0, 0, 1, 2, 2};
  absl::Status s = OpenEdited();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(s.message()), HasSubstr("step 4"));
}

TEST(DatasetOpenTest, MissingFrameFileIsDataLossNamingCameraAndStep) {
  const std::string dir = WriteDataset("noframe", 2);
  fs::remove(dir + "/ep_000001/wrist/000002.png");
  absl::Status s = Dataset::Open(dir).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(s.message()), HasSubstr("ep_000001"));
  EXPECT_THAT(std::string(s.message()), HasSubstr("wrist"));
  EXPECT_THAT(std::string(s.message()), HasSubstr("step 2"));
}

TEST(DatasetOpenTest, MissingCameraFolderIsDataLoss) {
  const std::string dir = WriteDataset("nocamera", 1);
  fs::remove_all(dir + "/ep_000000/front");
  EXPECT_EQ(Dataset::Open(dir).status().code(), absl::StatusCode::kDataLoss);
}

// ------------------------------------------------ bad frame files on disk ----

class BadFrameFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = WriteDataset("badframe", 1);
    path_ = dir_ + "/ep_000000/wrist/000001.png";
  }
  void ExpectDataLoss() {
    // Lazily: Open succeeds, LoadFrame reports.
    auto ds = Dataset::Open(dir_);
    ASSERT_TRUE(ds.ok()) << ds.status();
    EXPECT_TRUE((*ds)->episode(0).LoadFrame(1, 0).ok());
    absl::Status s = (*ds)->episode(0).LoadFrame(1, 1).status();
    EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
    const std::string msg(s.message());
    EXPECT_THAT(msg, HasSubstr("ep_000000"));
    EXPECT_THAT(msg, HasSubstr("wrist"));
    EXPECT_THAT(msg, HasSubstr("step 1"));
    // Eagerly: Open with verify_all_frames reports.
    DatasetOptions options;
    options.verify_all_frames = true;
    EXPECT_EQ(Dataset::Open(dir_, options).status().code(), absl::StatusCode::kDataLoss);
  }
  std::string dir_, path_;
};

TEST_F(BadFrameFileTest, Undecodable) {
  ASSERT_TRUE(WriteFileAtomic(path_, "definitely not a png").ok());
  ExpectDataLoss();
}

TEST_F(BadFrameFileTest, WrongSize) {
  ASSERT_TRUE(cv::imwrite(path_, cv::Mat(6, 9, CV_8UC3, cv::Scalar(1, 2, 3))));
  ExpectDataLoss();
}

TEST_F(BadFrameFileTest, Grayscale) {
  ASSERT_TRUE(cv::imwrite(path_, cv::Mat(6, 8, CV_8UC1, cv::Scalar(9))));
  ExpectDataLoss();
}

TEST_F(BadFrameFileTest, WithAlpha) {
  ASSERT_TRUE(cv::imwrite(path_, cv::Mat(6, 8, CV_8UC4, cv::Scalar(1, 2, 3, 4))));
  ExpectDataLoss();
}

TEST_F(BadFrameFileTest, SixteenBit) {
  ASSERT_TRUE(cv::imwrite(path_, cv::Mat(6, 8, CV_16UC3, cv::Scalar(1, 2, 3))));
  ExpectDataLoss();
}

TEST_F(BadFrameFileTest, DeletedAfterOpen) {
  auto ds = Dataset::Open(dir_);
  ASSERT_TRUE(ds.ok());
  fs::remove(path_);
  EXPECT_EQ((*ds)->episode(0).LoadFrame(1, 1).status().code(), absl::StatusCode::kDataLoss);
}

// --------------------------------------------------------------- cache ----

TEST(FrameCacheTest, ZeroBytesDisablesCachingButLoads) {
  const std::string dir = FreshDir("cache0");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo();
  auto frames = MakeFrames(info, 5);
  ASSERT_TRUE((*writer)->Add(info, frames).ok());
  DatasetOptions options;
  options.frame_cache_bytes = 0;
  auto ds = Dataset::Open(dir, options);
  ASSERT_TRUE(ds.ok());
  for (int rep = 0; rep < 2; ++rep) {
    auto f = (*ds)->episode(0).LoadFrame(0, 1);
    ASSERT_TRUE(f.ok());
    EXPECT_TRUE(SamePixels(*f, frames[0][1]));
  }
  FrameCacheStats stats = (*ds)->frame_cache_stats();
  EXPECT_EQ(stats.entries, 0);
  EXPECT_EQ(stats.bytes, 0);
  EXPECT_EQ(stats.hits, 0);
  EXPECT_EQ(stats.misses, 2);
}

TEST(FrameCacheTest, BoundedLruAcrossEpisodes) {
  const std::string dir = WriteDataset("cachebound", 2);
  const int64_t frame_bytes = 6 * 8 * 3;
  DatasetOptions options;
  options.frame_cache_bytes = frame_bytes * 5 / 2;  // room for two frames
  auto ds = Dataset::Open(dir, options);
  ASSERT_TRUE(ds.ok());
  const Episode& a = (*ds)->episode(0);
  const Episode& b = (*ds)->episode(1);
  ASSERT_TRUE(a.LoadFrame(0, 0).ok());  // miss
  ASSERT_TRUE(b.LoadFrame(0, 0).ok());  // miss (a different episode, same key otherwise)
  ASSERT_TRUE(a.LoadFrame(0, 0).ok());  // hit; a becomes most recent
  ASSERT_TRUE(b.LoadFrame(1, 3).ok());  // miss; evicts b(0,0)
  FrameCacheStats stats = (*ds)->frame_cache_stats();
  EXPECT_EQ(stats.capacity_bytes, frame_bytes * 5 / 2);
  EXPECT_EQ(stats.entries, 2);
  EXPECT_EQ(stats.bytes, 2 * frame_bytes);
  EXPECT_EQ(stats.hits, 1);
  EXPECT_EQ(stats.misses, 3);
  ASSERT_TRUE(a.LoadFrame(0, 0).ok());  // still cached
  EXPECT_EQ((*ds)->frame_cache_stats().hits, 2);
  ASSERT_TRUE(b.LoadFrame(0, 0).ok());  // was evicted
  EXPECT_EQ((*ds)->frame_cache_stats().misses, 4);
  EXPECT_LE((*ds)->frame_cache_stats().bytes, options.frame_cache_bytes);
}

TEST(FrameCacheTest, CachedFramesAreDistinctFromEachOtherAndUnaliased) {
  const std::string dir = FreshDir("cachealias");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo();
  auto frames = MakeFrames(info, 11);
  ASSERT_TRUE((*writer)->Add(info, frames).ok());
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok());
  auto first = (*ds)->episode(0).LoadFrame(0, 2);
  ASSERT_TRUE(first.ok());
  first->setTo(cv::Scalar(0, 0, 0));  // must not reach the cache
  auto second = (*ds)->episode(0).LoadFrame(0, 2);
  ASSERT_TRUE(second.ok());
  EXPECT_EQ((*ds)->frame_cache_stats().hits, 1);
  EXPECT_TRUE(SamePixels(*second, frames[0][2]));
  auto other = (*ds)->episode(0).LoadFrame(1, 2);
  ASSERT_TRUE(other.ok());
  EXPECT_TRUE(SamePixels(*other, frames[1][2]));
}

TEST(FrameCacheTest, ConcurrentLoadsAreCorrect) {
  const std::string dir = FreshDir("cachethreads");
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  std::vector<std::vector<std::vector<cv::Mat>>> all;
  for (int i = 0; i < 2; ++i) {
    EpisodeInfo info = MakeInfo(8);
    all.push_back(MakeFrames(info, 20 + i));
    ASSERT_TRUE((*writer)->Add(info, all.back()).ok());
  }
  DatasetOptions options;
  options.frame_cache_bytes = 6 * 8 * 3 * 7;  // smaller than the 32 frames: evictions race
  auto ds = Dataset::Open(dir, options);
  ASSERT_TRUE(ds.ok());
  std::atomic<int> wrong{0};
  std::vector<std::thread> threads;
  for (int k = 0; k < 4; ++k) {
    threads.emplace_back([&, k] {
      std::mt19937 rng(k);
      for (int n = 0; n < 300; ++n) {
        int e = rng() % 2, c = rng() % 2, t = rng() % 8;
        auto f = (*ds)->episode(e).LoadFrame(c, t);
        if (!f.ok() || !SamePixels(*f, all[e][c][t])) ++wrong;
      }
    });
  }
  for (auto& th : threads) th.join();
  EXPECT_EQ(wrong.load(), 0);
  FrameCacheStats stats = (*ds)->frame_cache_stats();
  EXPECT_EQ(stats.hits + stats.misses, 1200);
  EXPECT_LE(stats.bytes, options.frame_cache_bytes);
}

// -------------------------------------------------------------- digest ----

TEST(DigestTest, StableForSameMetadata) {
  const std::string a = WriteDataset("digest_a", 2);
  const std::string b = WriteDataset("digest_b", 2);
  auto da = Dataset::Open(a);
  auto da2 = Dataset::Open(a);
  auto db = Dataset::Open(b);
  ASSERT_TRUE(da.ok() && da2.ok() && db.ok());
  EXPECT_EQ((*da)->digest(), (*da2)->digest());
  // Same metadata written elsewhere (different pixels) gives the same digest.
  EXPECT_EQ((*da)->digest(), (*db)->digest());
}

TEST(DigestTest, ChangesWithMetadata) {
  const std::string dir = WriteDataset("digest_change", 2);
  const std::string before = (*Dataset::Open(dir))->digest();
  const std::string path = dir + "/ep_000001/episode.json";
  json meta = ReadJson(path);
  meta["labels"] = {0, 1, 1, 2};
  WriteJson(path, meta);
  auto after = Dataset::Open(dir);
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_NE((*after)->digest(), before);

  const std::string before_add = (*after)->digest();
  auto writer = DatasetWriter::Create(dir);
  ASSERT_TRUE(writer.ok());
  EpisodeInfo info = MakeInfo();
  ASSERT_TRUE((*writer)->Add(info, MakeFrames(info, 0)).ok());
  EXPECT_NE((*Dataset::Open(dir))->digest(), before_add);
}

TEST(DigestTest, EpisodeOrderMatters) {
  const std::string dir = WriteDataset("digest_order", 2);
  const std::string before = (*Dataset::Open(dir))->digest();
  json m = ReadJson(dir + "/manifest.json");
  m["episodes"] = {"ep_000001", "ep_000000"};
  WriteJson(dir + "/manifest.json", m);
  auto ds = Dataset::Open(dir);
  ASSERT_TRUE(ds.ok());
  EXPECT_NE((*ds)->digest(), before);
  EXPECT_EQ((*ds)->episode(0).info().id, "ep_000001");
}

}  // namespace
}  // namespace reds
