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
    // No back-off (it would run most of these small loops on the caller
    // alone, where no race between jobs can show).
    ForwardTeam own(threads - 1, /*min_backoff_ns=*/0);
    ForwardTeam* team = &own;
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

// A helper that holds its chunk (as one the machine has descheduled would)
// stalls the caller; the team then runs its loops on the caller alone for its
// back-off, and tries its helpers again after it.
TEST_F(ForwardTeamTest, BacksOffWhenAHelperStallsTheCaller) {
  constexpr int64_t kBackoffNs = 300'000'000;  // 0.3 s, long beside the test's steps
  ForwardTeam team(1, kBackoffNs);
  const std::thread::id caller = std::this_thread::get_id();
  const auto busy = [](std::chrono::microseconds d) {
    const auto end = std::chrono::steady_clock::now() + d;
    while (std::chrono::steady_clock::now() < end) {
    }
  };
  // The caller's chunks take 1 ms each, so that the helper wakes and claims
  // one; the helper keeps its chunk 5 ms, far past kStallMicros.
  for (int attempt = 0; attempt < 50 && team.stalls() == 0; ++attempt) {
    team.ParallelFor(8, 1, [&](int64_t, int64_t) {
      if (std::this_thread::get_id() == caller) {
        busy(std::chrono::milliseconds(1));
      } else {
        std::this_thread::sleep_for(std::chrono::milliseconds(5));
      }
    });
  }
  ASSERT_EQ(team.stalls(), 1) << "the helper never stalled the caller in 50 loops";
  EXPECT_EQ(team.backoffs(), 1);
  const int64_t split = team.split_loops();
  std::atomic<int> helper_chunks{0};
  std::atomic<int> indices{0};
  team.ParallelFor(64, 1, [&](int64_t b, int64_t e) {
    if (std::this_thread::get_id() != caller) helper_chunks.fetch_add(1);
    indices.fetch_add(static_cast<int>(e - b));
  });
  EXPECT_EQ(indices.load(), 64);
  EXPECT_EQ(helper_chunks.load(), 0) << "a helper ran during the back-off";
  EXPECT_EQ(team.backed_off_loops(), 1);
  EXPECT_EQ(team.split_loops(), split);
  std::this_thread::sleep_for(std::chrono::nanoseconds(kBackoffNs + 50'000'000));
  team.ParallelFor(64, 1, [&](int64_t b, int64_t e) { indices.fetch_add(static_cast<int>(e - b)); });
  EXPECT_EQ(indices.load(), 128);
  EXPECT_EQ(team.split_loops(), split + 1) << "the team was not tried again after its back-off";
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
