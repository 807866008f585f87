// Tests of the framework-free version registry with a fake loader.
#include "server/version_registry.h"

#include <atomic>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <thread>

#include "absl/synchronization/mutex.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "tests/scratch_dir.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

struct FakeServable : public Servable {
  FakeServable(std::string m, int64_t v) : model(std::move(m)), version(v) {}
  std::string DescribeJson() const override { return "{\"version\": " + std::to_string(version) + "}"; }
  std::string model;
  int64_t version;
};

// Loads a version unless its folder holds a file named BROKEN (then fails
// with a message that contains the absolute path).
class FakeLoader : public ServableLoader {
 public:
  explicit FakeLoader(std::atomic<int>* loads) : loads_(loads) {}
  absl::StatusOr<std::shared_ptr<const Servable>> Load(const std::string& model, int64_t version,
                                                       const std::string& dir) override {
    loads_->fetch_add(1);
    if (fs::exists(fs::path(dir) / "BROKEN")) {
      return absl::DataLossError("checksum mismatch in " + dir + "/weights.pt");
    }
    return std::make_shared<FakeServable>(model, version);
  }

 private:
  std::atomic<int>* loads_;
};

class VersionRegistryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    root_ = testing_dirs::ScratchDir(std::string("registry_") +
                                     ::testing::UnitTest::GetInstance()->current_test_info()->name());
  }

  void AddVersion(const std::string& model, int64_t version, bool broken = false) {
    fs::path dir = root_ / model / std::to_string(version);
    fs::create_directories(dir);
    if (broken) std::ofstream(dir / "BROKEN") << "x";
  }

  std::unique_ptr<VersionRegistry> Make(const std::string& policy = "latest:1",
                                        int attempts = 1) {
    RegistryOptions options;
    options.root = root_.string();
    options.policy = *ParseVersionPolicy(policy);
    options.poll_interval = absl::ZeroDuration();
    options.max_load_attempts = attempts;
    auto registry = VersionRegistry::Create(options, std::make_unique<FakeLoader>(&loads_));
    EXPECT_TRUE(registry.ok()) << registry.status();
    return std::move(*registry);
  }

  static std::set<int64_t> Ready(const VersionRegistry& registry, const std::string& model) {
    std::set<int64_t> out;
    auto info = registry.GetModel(model);
    if (!info.ok()) return out;
    for (const VersionInfo& v : info->versions) {
      if (v.state == VersionState::kReady) out.insert(v.version);
    }
    return out;
  }

  fs::path root_;
  std::atomic<int> loads_{0};
};

TEST(VersionPolicyTest, ParsesEveryForm) {
  EXPECT_EQ(ParseVersionPolicy("latest")->latest, 1);
  EXPECT_EQ(ParseVersionPolicy("latest:3")->latest, 3);
  EXPECT_EQ(ParseVersionPolicy("all")->kind, VersionPolicy::Kind::kAll);
  auto specific = ParseVersionPolicy("specific:2,5");
  ASSERT_TRUE(specific.ok());
  EXPECT_EQ(specific->kind, VersionPolicy::Kind::kSpecific);
  EXPECT_EQ(specific->versions, (std::vector<int64_t>{2, 5}));
  EXPECT_EQ(VersionPolicyToString(*specific), "specific:2,5");
  EXPECT_EQ(ParseVersionPolicy("latest:0").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseVersionPolicy("specific:").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseVersionPolicy("specific:a").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ParseVersionPolicy("newest").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(VersionRegistryTest, MissingRootIsNotFound) {
  RegistryOptions options;
  options.root = (root_ / "nope").string();
  auto registry = VersionRegistry::Create(options, std::make_unique<FakeLoader>(&loads_));
  EXPECT_EQ(registry.status().code(), absl::StatusCode::kNotFound);
}

TEST_F(VersionRegistryTest, LatestOneLoadsOnlyTheNewestAndIgnoresOtherFolders) {
  AddVersion("m", 1);
  AddVersion("m", 2);
  fs::create_directories(root_ / "m" / "tmp-3");  // not a version
  fs::create_directories(root_ / ".hidden" / "1");
  auto registry = Make("latest:1");
  ASSERT_TRUE(registry->Start().ok());
  EXPECT_EQ(Ready(*registry, "m"), (std::set<int64_t>{2}));
  EXPECT_EQ(registry->ListModels().size(), 1u);
  auto handle = registry->Resolve("m", 0, "");
  ASSERT_TRUE(handle.ok()) << handle.status();
  EXPECT_EQ(handle->version, 2);
  EXPECT_EQ(static_cast<const FakeServable&>(*handle->servable).version, 2);
  EXPECT_EQ(registry->Resolve("m", 1, "").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(VersionRegistryTest, AllAndSpecificPolicies) {
  AddVersion("m", 1);
  AddVersion("m", 2);
  AddVersion("m", 3);
  auto all = Make("all");
  ASSERT_TRUE(all->Start().ok());
  EXPECT_EQ(Ready(*all, "m"), (std::set<int64_t>{1, 2, 3}));
  EXPECT_EQ(all->Resolve("m", 1, "")->version, 1);
  EXPECT_EQ(all->Resolve("m", 0, "")->version, 3);
  auto specific = Make("specific:1,3,9");
  ASSERT_TRUE(specific->Start().ok());
  EXPECT_EQ(Ready(*specific, "m"), (std::set<int64_t>{1, 3}));
  auto latest2 = Make("latest:2");
  ASSERT_TRUE(latest2->Start().ok());
  EXPECT_EQ(Ready(*latest2, "m"), (std::set<int64_t>{2, 3}));
}

TEST_F(VersionRegistryTest, NewVersionLoadsBeforeOldUnloadsAndPinnedHandlesSurvive) {
  AddVersion("m", 1);
  auto registry = Make("latest:1");
  ASSERT_TRUE(registry->Start().ok());
  auto old_handle = registry->Resolve("m", 0, "");
  ASSERT_TRUE(old_handle.ok());
  AddVersion("m", 2);
  ASSERT_TRUE(registry->PollNow().ok());
  auto new_handle = registry->Resolve("m", 0, "");
  ASSERT_TRUE(new_handle.ok());
  EXPECT_EQ(new_handle->version, 2);
  EXPECT_EQ(Ready(*registry, "m"), (std::set<int64_t>{2}));
  // The old version is listed as unloaded and no longer resolvable, but the
  // pinned handle still holds the servable.
  auto info = registry->GetModel("m");
  ASSERT_TRUE(info.ok());
  ASSERT_EQ(info->versions.size(), 2u);
  EXPECT_EQ(info->versions[0].state, VersionState::kUnloaded);
  EXPECT_EQ(registry->Resolve("m", 1, "").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(static_cast<const FakeServable&>(*old_handle->servable).version, 1);
}

TEST_F(VersionRegistryTest, FailedNewVersionKeepsOldServingAndReportsReason) {
  AddVersion("m", 1);
  AddVersion("other", 1);
  auto registry = Make("latest:1", /*attempts=*/2);
  ASSERT_TRUE(registry->Start().ok());
  AddVersion("m", 2, /*broken=*/true);
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(Ready(*registry, "m"), (std::set<int64_t>{1}));
  EXPECT_EQ(registry->Resolve("m", 0, "")->version, 1);
  EXPECT_EQ(registry->Resolve("other", 0, "")->version, 1);
  auto failed = registry->Resolve("m", 2, "");
  EXPECT_EQ(failed.status().code(), absl::StatusCode::kFailedPrecondition);
  auto info = registry->GetModel("m");
  ASSERT_TRUE(info.ok());
  const VersionInfo& v2 = info->versions.back();
  EXPECT_EQ(v2.state, VersionState::kFailed);
  EXPECT_NE(v2.error.find("checksum mismatch"), std::string::npos) << v2.error;
  // The registry keeps the full reason; the gRPC adapter scrubs server paths
  // (RewardServerTest checks what ModelService sends).
  EXPECT_EQ(v2.load_attempts, 1);
  // Bounded retries: one more attempt, then it stays failed.
  ASSERT_TRUE(registry->PollNow().ok());
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->GetModel("m")->versions.back().load_attempts, 2);
  EXPECT_EQ(info->default_version, 1);
}

TEST_F(VersionRegistryTest, RetryLoadsAVersionThatWasFixed) {
  AddVersion("m", 1, /*broken=*/true);
  auto registry = Make("latest:1", /*attempts=*/3);
  ASSERT_TRUE(registry->Start().ok());
  EXPECT_EQ(registry->Resolve("m", 0, "").status().code(),
            absl::StatusCode::kFailedPrecondition);
  fs::remove(root_ / "m" / "1" / "BROKEN");
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->Resolve("m", 0, "")->version, 1);
}

TEST_F(VersionRegistryTest, ResolveErrorsHaveExactCodes) {
  AddVersion("m", 3);
  std::ofstream(root_ / "m" / "labels.json") << R"({"stable": 3, "canary": 4})";
  auto registry = Make("latest:1");
  ASSERT_TRUE(registry->Start().ok());
  EXPECT_EQ(registry->Resolve("nope", 0, "").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(registry->Resolve("m", 7, "").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(registry->Resolve("m", 0, "beta").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry->Resolve("m", 0, "canary").status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(registry->Resolve("m", 3, "stable").status().code(),
            absl::StatusCode::kInvalidArgument);
  auto stable = registry->Resolve("m", 0, "stable");
  ASSERT_TRUE(stable.ok()) << stable.status();
  EXPECT_EQ(stable->version, 3);
  EXPECT_EQ(registry->GetModel("m")->labels.at("canary"), 4);
  EXPECT_EQ(registry->GetModel("zzz").status().code(), absl::StatusCode::kNotFound);
}

TEST_F(VersionRegistryTest, LabelsAreReReadOnPoll) {
  AddVersion("m", 1);
  AddVersion("m", 2);
  auto registry = Make("all");
  ASSERT_TRUE(registry->Start().ok());
  std::ofstream(root_ / "m" / "labels.json") << R"({"stable": 1})";
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->Resolve("m", 0, "stable")->version, 1);
  std::ofstream(root_ / "m" / "labels.json") << R"({"stable": 2})";
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->Resolve("m", 0, "stable")->version, 2);
}

TEST_F(VersionRegistryTest, RemovedFoldersAreDropped) {
  AddVersion("m", 1);
  AddVersion("gone", 1);
  auto registry = Make("all");
  ASSERT_TRUE(registry->Start().ok());
  fs::remove_all(root_ / "gone");
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->Resolve("gone", 0, "").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(registry->ListModels().size(), 1u);
}

TEST_F(VersionRegistryTest, BackgroundPollingPicksUpNewVersions) {
  AddVersion("m", 1);
  RegistryOptions options;
  options.root = root_.string();
  options.poll_interval = absl::Milliseconds(20);
  auto registry = VersionRegistry::Create(options, std::make_unique<FakeLoader>(&loads_));
  ASSERT_TRUE(registry.ok());
  ASSERT_TRUE((*registry)->Start().ok());
  AddVersion("m", 2);
  const absl::Time deadline = absl::Now() + absl::Seconds(5);
  while (absl::Now() < deadline && (*registry)->Resolve("m", 0, "")->version != 2) {
    absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ((*registry)->Resolve("m", 0, "")->version, 2);
  (*registry)->Stop();
}

TEST_F(VersionRegistryTest, ConcurrentResolveDuringPolls) {
  AddVersion("m", 1);
  auto registry = Make("latest:1");
  ASSERT_TRUE(registry->Start().ok());
  std::atomic<bool> stop{false};
  std::atomic<int> failures{0};
  std::vector<std::thread> readers;
  for (int i = 0; i < 4; ++i) {
    readers.emplace_back([&] {
      while (!stop.load()) {
        if (!registry->Resolve("m", 0, "").ok()) failures.fetch_add(1);
      }
    });
  }
  for (int v = 2; v <= 20; ++v) {
    AddVersion("m", v);
    ASSERT_TRUE(registry->PollNow().ok());
  }
  stop.store(true);
  for (auto& t : readers) t.join();
  // Load-before-unload: a reader never finds the model without a ready version.
  EXPECT_EQ(failures.load(), 0);
  EXPECT_EQ(registry->Resolve("m", 0, "")->version, 20);
}

TEST_F(VersionRegistryTest, CanarySplitRoutesItsShareAndEachKeyStaysOnOneSide) {
  AddVersion("m", 1);
  AddVersion("m", 2);
  auto registry = Make("all");
  ASSERT_TRUE(registry->Start().ok());
  // No stable label yet: no split.
  EXPECT_EQ(registry->StartCanary("m", 2, 0.1, "t").status().code(),
            absl::StatusCode::kFailedPrecondition);
  ASSERT_TRUE(registry->SetLabel("m", "stable", 1, "t").ok());
  EXPECT_EQ(registry->StartCanary("m", 2, 1.5, "t").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(registry->StartCanary("m", 1, 0.1, "t").status().code(),
            absl::StatusCode::kFailedPrecondition);  // already stable
  auto started = registry->StartCanary("m", 2, 0.1, "t");
  ASSERT_TRUE(started.ok()) << started.status();
  EXPECT_EQ(started->labels.at("canary"), 2);
  EXPECT_DOUBLE_EQ(started->rollout.canary_share, 0.1);
  int canary = 0;
  for (uint64_t key = 1; key <= 1000; ++key) {
    auto handle = registry->Resolve("m", 0, "", key);
    ASSERT_TRUE(handle.ok());
    canary += handle->version == 2;
    // The same key always lands on the same side, default or "stable".
    EXPECT_EQ(registry->Resolve("m", 0, "stable", key)->version, handle->version);
  }
  EXPECT_NEAR(canary / 1000.0, 0.1, 0.03);
  // Explicit versions and other labels are not routed.
  EXPECT_EQ(registry->Resolve("m", 1, "", 7)->version, 1);
  EXPECT_EQ(registry->Resolve("m", 0, "canary", 7)->version, 2);
  // While the split runs, its labels cannot be deleted.
  EXPECT_EQ(registry->DeleteLabel("m", "canary", "t").status().code(),
            absl::StatusCode::kFailedPrecondition);

  // The split survives a restart (labels.json + rollout.json).
  registry.reset();
  registry = Make("all");
  ASSERT_TRUE(registry->Start().ok());
  EXPECT_DOUBLE_EQ(registry->GetModel("m")->rollout.canary_share, 0.1);

  // Promote: stable -> 2, no canary label, no split; rollback moves stable back to 1.
  auto promoted = registry->Promote("m", "t");
  ASSERT_TRUE(promoted.ok()) << promoted.status();
  EXPECT_EQ(promoted->labels, (std::map<std::string, int64_t>{{"stable", 2}}));
  EXPECT_EQ(promoted->rollout.canary_share, 0);
  for (uint64_t key = 1; key <= 50; ++key) EXPECT_EQ(registry->Resolve("m", 0, "stable", key)->version, 2);
  EXPECT_EQ(registry->Promote("m", "t").status().code(), absl::StatusCode::kFailedPrecondition);
  auto rolled = registry->Rollback("m", "", "t");
  ASSERT_TRUE(rolled.ok()) << rolled.status();
  EXPECT_EQ(rolled->labels.at("stable"), 1);

  // Rollback during a split ends it and keeps stable.
  ASSERT_TRUE(registry->StartCanary("m", 2, 0.5, "t").ok());
  auto ended = registry->Rollback("m", "", "t");
  ASSERT_TRUE(ended.ok());
  EXPECT_EQ(ended->labels, (std::map<std::string, int64_t>{{"stable", 1}}));
  EXPECT_EQ(ended->rollout.canary_share, 0);
  for (uint64_t key = 1; key <= 50; ++key) EXPECT_EQ(registry->Resolve("m", 0, "", key)->version, 2)
      << "no split: the default is the latest ready version again";

  // Every change is in the audit log, one JSON object per line.
  std::ifstream audit(root_ / "m" / "audit.log");
  std::string line;
  std::vector<std::string> actions;
  while (std::getline(audit, line)) actions.push_back(nlohmann::json::parse(line).at("action"));
  EXPECT_EQ(actions, (std::vector<std::string>{"set_label", "start_canary", "promote", "rollback",
                                               "start_canary", "rollback"}));
}

TEST_F(VersionRegistryTest, ALabelNamesOnlyAReadyVersion) {
  AddVersion("m", 1);
  AddVersion("m", 2, /*broken=*/true);
  auto registry = Make("all");
  ASSERT_TRUE(registry->Start().ok());
  EXPECT_EQ(registry->SetLabel("m", "stable", 2, "t").status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(registry->SetLabel("m", "stable", 3, "t").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(registry->SetLabel("nope", "stable", 1, "t").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(registry->SetLabel("m", "../x", 1, "t").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(root_ / "m" / "labels.json"));
  ASSERT_TRUE(registry->SetLabel("m", "stable", 1, "t").ok());
  // A poll re-reads the file and keeps the label.
  ASSERT_TRUE(registry->PollNow().ok());
  EXPECT_EQ(registry->GetModel("m")->labels.at("stable"), 1);
}

TEST(VersionPolicyDecisionTest, DesiredVersionsFollowThePolicy) {
  const std::set<int64_t> disk = {1, 2, 5, 9};
  EXPECT_EQ(DesiredVersions(*ParseVersionPolicy("latest"), disk), (std::set<int64_t>{9}));
  EXPECT_EQ(DesiredVersions(*ParseVersionPolicy("latest:2"), disk), (std::set<int64_t>{5, 9}));
  EXPECT_EQ(DesiredVersions(*ParseVersionPolicy("all"), disk), disk);
  EXPECT_EQ(DesiredVersions(*ParseVersionPolicy("specific:2,3"), disk), (std::set<int64_t>{2}));
  EXPECT_TRUE(DesiredVersions(*ParseVersionPolicy("latest"), {}).empty());
}

TEST(VersionPolicyDecisionTest, UnloadOnlyOnceAWantedVersionIsReadyAndNoneLoads) {
  using S = VersionState;
  // The new version 2 is still loading: keep 1.
  EXPECT_TRUE(VersionsToUnload({2}, {{1, S::kReady}, {2, S::kLoading}}).empty());
  // 2 is ready: unload 1.
  EXPECT_EQ(VersionsToUnload({2}, {{1, S::kReady}, {2, S::kReady}}), (std::set<int64_t>{1}));
  // 2 failed: nothing wanted is ready, keep 1 serving.
  EXPECT_TRUE(VersionsToUnload({2}, {{1, S::kReady}, {2, S::kFailed}}).empty());
  // latest:2 with 3 ready and 2 still loading: wait for 2 as well.
  EXPECT_TRUE(VersionsToUnload({2, 3}, {{1, S::kReady}, {2, S::kLoading}, {3, S::kReady}}).empty());
  // Only ready versions are unloaded (failed and unloaded ones stay as they are).
  EXPECT_EQ(VersionsToUnload({3}, {{1, S::kFailed}, {2, S::kReady}, {3, S::kReady}, {4, S::kUnloaded}}),
            (std::set<int64_t>{2}));
}

}  // namespace
}  // namespace reds
