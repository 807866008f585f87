// ForwardTeam (model/internal/forward_team.h): every index of a loop is run
// exactly once, by the caller and the helpers together, over many loops of
// one Scope (where a race between jobs would show); a team backs off by
// either of its rules (a stalled caller, helpers that run too few chunks);
// the Scope makes the team current only when teams are on and there is more
// than one thread.
#include "model/internal/forward_team.h"

#include <atomic>
#include <chrono>
#include <cstdint>
#include <thread>
#include <vector>

#if defined(__linux__)
#include <sched.h>
#endif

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

#if defined(__linux__)
// Helpers that the machine starves (here: pinned to the caller's one CPU, so
// they run only when the scheduler preempts the caller) leave the caller to
// run nearly every chunk without stalling it; after a window of kShareWindow
// such loops the team backs off by the share rule alone (no stall counted).
// A helper preempted while it holds a chunk stalls the caller instead (the
// other rule); such attempts start again with a new team.
TEST_F(ForwardTeamTest, BacksOffWhenItsHelpersRunTooFewChunks) {
  cpu_set_t allowed;
  CPU_ZERO(&allowed);
  ASSERT_EQ(sched_getaffinity(0, sizeof(allowed), &allowed), 0);
  int cpu = 0;
  while (cpu < CPU_SETSIZE && !CPU_ISSET(cpu, &allowed)) ++cpu;
  ASSERT_LT(cpu, CPU_SETSIZE);
  cpu_set_t one;
  CPU_ZERO(&one);
  CPU_SET(cpu, &one);
  ASSERT_EQ(sched_setaffinity(0, sizeof(one), &one), 0);  // the team's helpers inherit it
  struct Restore {
    const cpu_set_t& mask;
    ~Restore() { sched_setaffinity(0, sizeof(mask), &mask); }
  } restore{allowed};
  const auto busy = [](int64_t b, int64_t e) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::microseconds(2 * (e - b));
    while (std::chrono::steady_clock::now() < end) {
    }
  };
  int share_backoffs = 0, stall_attempts = 0;
  for (int attempt = 0; attempt < 20 && share_backoffs == 0; ++attempt) {
    ForwardTeam team(1, /*min_backoff_ns=*/300'000'000);
    for (int loop = 0; loop < 4 * ForwardTeam::kShareWindow && team.backoffs() == 0; ++loop) {
      team.ParallelFor(8, 1, busy);
    }
    if (team.stalls() > 0) {
      ++stall_attempts;
      continue;
    }
    ASSERT_EQ(team.backoffs(), 1) << "the caller ran nearly every chunk for " << team.split_loops()
                                  << " loops and the team did not back off";
    ++share_backoffs;
    EXPECT_EQ(team.split_loops() % ForwardTeam::kShareWindow, 0)
        << "the share rule acts at the end of a window of loops";
    const int64_t split = team.split_loops();
    team.ParallelFor(8, 1, busy);
    EXPECT_EQ(team.backed_off_loops(), 1);
    EXPECT_EQ(team.split_loops(), split);
  }
  EXPECT_EQ(share_backoffs, 1) << "every attempt stalled (" << stall_attempts << ")";
}
#endif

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
