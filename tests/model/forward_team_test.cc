// ForwardTeam (model/internal/forward_team.h): every index of a loop is run
// exactly once, by the caller and the helpers together, over many loops of
// one Scope (where a race between jobs would show); the Scope makes the
// team current only when teams are on and there is more than one thread.
#include "model/internal/forward_team.h"

#include <atomic>
#include <chrono>
#include <cstdint>
#include <thread>
#include <vector>

#include "gtest/gtest.h"

namespace reds {
namespace {

class ForwardTeamTest : public ::testing::Test {
 protected:
  void SetUp() override { SetForwardTeamsEnabled(true); }
  void TearDown() override { SetForwardTeamsEnabled(false); }
};

TEST_F(ForwardTeamTest, EveryIndexRunsOnce) {
  for (int threads : {2, 4}) {
    SCOPED_TRACE(threads);
    ForwardTeam::Scope scope(threads);
    ForwardTeam* team = ForwardTeam::Current();
    ASSERT_NE(team, nullptr);
    EXPECT_EQ(team->threads(), threads);
    for (int loop = 0; loop < 3000; ++loop) {
      const int64_t n = 1 + loop % 97, grain = 1 + loop % 5;
      std::vector<std::atomic<int>> hits(static_cast<size_t>(n));
      team->ParallelFor(n, grain, [&](int64_t b, int64_t e) {
        ASSERT_LE(0, b);
        ASSERT_LT(b, e);
        ASSERT_LE(e, n);
        for (int64_t i = b; i < e; ++i) hits[static_cast<size_t>(i)].fetch_add(1);
      });
      for (int64_t i = 0; i < n; ++i) {
        ASSERT_EQ(hits[static_cast<size_t>(i)].load(), 1) << "loop " << loop << " index " << i << " of " << n;
      }
    }
    EXPECT_GT(team->split_loops(), 0);
  }
}

// The caller stays inside its first chunk until a helper has run another
// (small loops may otherwise all be taken by the caller, which is allowed).
TEST_F(ForwardTeamTest, HelpersRunTheChunksTheCallerLeaves) {
  ForwardTeam::Scope scope(2);
  ForwardTeam* team = ForwardTeam::Current();
  ASSERT_NE(team, nullptr);
  const std::thread::id caller = std::this_thread::get_id();
  std::atomic<bool> helper_ran{false};
  team->ParallelFor(2, 1, [&](int64_t, int64_t) {
    if (std::this_thread::get_id() != caller) {
      helper_ran.store(true);
      return;
    }
    const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(30);
    while (!helper_ran.load() && std::chrono::steady_clock::now() < give_up) std::this_thread::yield();
  });
  EXPECT_TRUE(helper_ran.load()) << "no helper ran a chunk in 30 s";
}

TEST_F(ForwardTeamTest, ScopeIsTheOnlyWayInAndNestsUnderTheOuterOne) {
  EXPECT_EQ(ForwardTeam::Current(), nullptr);
  {
    ForwardTeam::Scope one(1);
    EXPECT_EQ(ForwardTeam::Current(), nullptr) << "one thread needs no team";
  }
  SetForwardTeamsEnabled(false);
  {
    ForwardTeam::Scope off(2);
    EXPECT_EQ(ForwardTeam::Current(), nullptr) << "teams are off";
  }
  SetForwardTeamsEnabled(true);
  {
    ForwardTeam::Scope outer(2);
    ForwardTeam* team = ForwardTeam::Current();
    ASSERT_NE(team, nullptr);
    {
      ForwardTeam::Scope inner(2);
      EXPECT_EQ(ForwardTeam::Current(), team);
    }
    EXPECT_EQ(ForwardTeam::Current(), team) << "an inner scope ended the outer one's team";
  }
  EXPECT_EQ(ForwardTeam::Current(), nullptr);
}

}  // namespace
}  // namespace reds
