#include "model/file_util.h"

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"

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
       absl::StrCat("reds_file_util_test_", ::getpid(), "_", std::random_device{}()))
          .string();
  return root;
}
[[maybe_unused]] ::testing::Environment* const kRemoveTestRoot =
    ::testing::AddGlobalTestEnvironment(new RemoveTestRoot);

// A fresh empty folder under the test temp dir.
std::string FreshDir(const std::string& name) {
  static std::mt19937_64 rng(std::random_device{}());
  fs::path dir = fs::path(TestRoot()) / absl::StrCat(name, "_", rng());
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir.string();
}

std::vector<std::string> ListDir(const std::string& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

TEST(Sha256Test, KnownVectors) {
  EXPECT_EQ(Sha256Hex("abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  EXPECT_EQ(Sha256Hex(""), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
}

TEST(Sha256Test, FileMatchesBytesIncludingLargeFiles) {
  const std::string dir = FreshDir("sha");
  std::string big(300000, '\0');
  for (size_t i = 0; i < big.size(); ++i) big[i] = static_cast<char>(i * 31 + 7);
  ASSERT_TRUE(WriteFileAtomic(dir + "/big", big).ok());
  auto digest = Sha256File(dir + "/big");
  ASSERT_TRUE(digest.ok()) << digest.status();
  EXPECT_EQ(*digest, Sha256Hex(big));
  EXPECT_NE(*digest, Sha256Hex(big.substr(1)));
}

TEST(Sha256Test, MissingFileIsNotFound) {
  const std::string dir = FreshDir("sha_missing");
  EXPECT_EQ(Sha256File(dir + "/nope").status().code(), absl::StatusCode::kNotFound);
}

TEST(ReadFileTest, MissingFileIsNotFound) {
  const std::string dir = FreshDir("read_missing");
  EXPECT_EQ(ReadFile(dir + "/nope").status().code(), absl::StatusCode::kNotFound);
}

TEST(WriteFileAtomicTest, WritesAndReplacesLeavingNoTempFiles) {
  const std::string dir = FreshDir("atomic");
  const std::string path = dir + "/manifest.json";
  ASSERT_TRUE(WriteFileAtomic(path, "first").ok());
  ASSERT_TRUE(WriteFileAtomic(path, std::string("sec\0ond", 7)).ok());
  auto read = ReadFile(path);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(*read, std::string("sec\0ond", 7));
  EXPECT_EQ(ListDir(dir), std::vector<std::string>{"manifest.json"});
}

TEST(WriteFileAtomicTest, MissingParentFailsWithoutCreatingFiles) {
  const std::string dir = FreshDir("atomic_parent");
  absl::Status s = WriteFileAtomic(dir + "/no/such/file", "x");
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(ListDir(dir).empty());
}

TEST(StagingDirTest, StagingIsSiblingAndCommitMovesIt) {
  const std::string dir = FreshDir("staging");
  const std::string final_dir = dir + "/model";
  auto staging = MakeStagingDir(final_dir);
  ASSERT_TRUE(staging.ok()) << staging.status();
  EXPECT_EQ(fs::path(*staging).parent_path(), fs::path(dir));
  EXPECT_TRUE(fs::is_directory(*staging));
  EXPECT_TRUE(fs::is_empty(*staging));
  ASSERT_TRUE(WriteFileAtomic(*staging + "/a", "A").ok());
  ASSERT_TRUE(CommitStagingDir(*staging, final_dir).ok());
  EXPECT_FALSE(fs::exists(*staging));
  EXPECT_EQ(*ReadFile(final_dir + "/a"), "A");
  EXPECT_EQ(ListDir(dir), std::vector<std::string>{"model"});
}

TEST(StagingDirTest, CommitReplacesExistingFolder) {
  const std::string dir = FreshDir("staging_replace");
  const std::string final_dir = dir + "/model";
  fs::create_directories(final_dir + "/sub");
  ASSERT_TRUE(WriteFileAtomic(final_dir + "/old_only", "old").ok());
  ASSERT_TRUE(WriteFileAtomic(final_dir + "/sub/x", "old").ok());

  auto staging = MakeStagingDir(final_dir);
  ASSERT_TRUE(staging.ok()) << staging.status();
  ASSERT_TRUE(WriteFileAtomic(*staging + "/new_only", "new").ok());
  ASSERT_TRUE(CommitStagingDir(*staging, final_dir).ok());

  EXPECT_EQ(ListDir(final_dir), std::vector<std::string>{"new_only"});
  EXPECT_EQ(*ReadFile(final_dir + "/new_only"), "new");
  // The old version was removed, not left next to the new one.
  EXPECT_EQ(ListDir(dir), std::vector<std::string>{"model"});
}

TEST(StagingDirTest, TwoStagingDirsAreDistinct) {
  const std::string dir = FreshDir("staging_two");
  auto a = MakeStagingDir(dir + "/m");
  auto b = MakeStagingDir(dir + "/m");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_NE(*a, *b);
}

TEST(StagingDirTest, CommitOfMissingStagingIsNotFoundAndKeepsTarget) {
  const std::string dir = FreshDir("staging_missing");
  const std::string final_dir = dir + "/model";
  fs::create_directories(final_dir);
  ASSERT_TRUE(WriteFileAtomic(final_dir + "/keep", "k").ok());
  EXPECT_EQ(CommitStagingDir(dir + "/model.staging-none", final_dir).code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(*ReadFile(final_dir + "/keep"), "k");
}

TEST(StagingDirTest, StagingLeftByAKilledSaveIsRemovedAfterADayOthersStay) {
  const std::string dir = FreshDir("staging_stale");
  const std::string final_dir = dir + "/3";
  const std::string stale = final_dir + ".staging-dead", recent = final_dir + ".staging-live";
  const std::string old_version = final_dir + ".old-kept", other = dir + "/4.staging-dead";
  for (const std::string& d : {stale, recent, old_version, other}) fs::create_directories(d);
  const auto two_days_ago = fs::file_time_type::clock::now() - std::chrono::hours(48);
  for (const std::string& d : {stale, old_version, other}) fs::last_write_time(d, two_days_ago);
  auto staging = MakeStagingDir(final_dir);
  ASSERT_TRUE(staging.ok()) << staging.status();
  EXPECT_FALSE(fs::exists(stale)) << "a day-old staging folder of this version stays";
  EXPECT_TRUE(fs::exists(recent)) << "a recent one may be a save in progress";
  EXPECT_TRUE(fs::exists(old_version)) << "an .old- folder holds a previous version";
  EXPECT_TRUE(fs::exists(other)) << "another version's folders are not this save's business";
  EXPECT_TRUE(fs::exists(*staging));
}

}  // namespace
}  // namespace reds
