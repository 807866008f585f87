// The fair load generator (not a test): a `reds-server` in its own process,
// driven by ONE client thread through the public client library
// (reds/client.h, gRPC's callback API) for any number of streams, so the
// client's cost is small and measured rather than guessed. Measures, beside
// the in-process rate of the same model in the same run:
//  - per stream count: steps/s through the network and in-process (the same
//    model and batch limit, stepped directly), their ratio, the round's
//    latency p50 / p99, the server's own time per step (p50), and the CPU
//    the client process and the server process used per second of wall time;
//  - the server's memory: RSS with the model loaded and no session, with 100
//    and 1,000 idle open sessions (each has stepped once, so its window is
//    held), while those 1,000 step, and over a soak of 32 stepping streams.
//  - overload (--overload_streams): more closed-loop streams than the model
//    serves at the server's default step budget and at --overload_budget_ms:
//    goodput, the admitted steps' server time p50 / p99, and the steps
//    refused on arrival (RESOURCE_EXHAUSTED) or dropped in the queue
//    (DEADLINE_EXCEEDED) without a model call; with the budget, once with
//    loops that resend a refused step in their next round, once with
//    loops that wait out the refusal's retry estimate (client::RetryAfter),
//    and once with loops that back off from it exponentially.
//  - soak with rollouts (--rollout_soak_streams): N streams x M steps in
//    episodes (each stream reopens its session every --rollout_episode_steps
//    steps) while a new version is written every --rollout_every_s seconds
//    and one broken version (a weights file failing its checksum) once:
//    failed steps, which versions new sessions got after each rollout, and
//    the server's RSS over the run.
// Optional pinning: --server_cpus / --client_cpus (e.g. "1" and "0").
// Prints Markdown (docs/BENCHMARKS.md has the command and results).
//
//   load_generator [--server_binary PATH] [--streams 1,8,32,128] [--seconds 3]
//                  [--weight_precision fp32|bf16] [--server_cpus L] [--client_cpus L]
//                  [--score_threads N]
#include <sched.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <netinet/in.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <atomic>
#include <fstream>
#include <map>
#include <mutex>
#include <numeric>
#include <thread>
#include <sstream>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "model/artefact.h"
#include "model/reward_model.h"
#include "opencv2/core.hpp"
#include "reds/client.h"
#include "server/reward_server.h"

ABSL_FLAG(std::string, server_binary, "", "reds-server to start (default: next to this binary's build tree).");
ABSL_FLAG(std::string, streams, "1,8,32,128", "Concurrent stream counts to measure.");
ABSL_FLAG(double, seconds, 3.0, "Measurement window per stream count.");
ABSL_FLAG(double, soak_seconds, 20.0, "Soak: 32 streams stepping this long, RSS sampled.");
ABSL_FLAG(std::string, idle_sessions, "100,1000", "Idle open sessions for the memory rows.");
ABSL_FLAG(std::string, weight_precision, "", "Passed to reds-server and the in-process model.");
ABSL_FLAG(std::string, server_cpus, "", "Pin the server to these CPUs (e.g. \"1\"); empty = all.");
ABSL_FLAG(std::string, client_cpus, "", "Pin the load generator to these CPUs; empty = all.");
ABSL_FLAG(std::string, overload_streams, "",
          "Overload rows: stream counts past the model's capacity (e.g. 256,1024); empty = none.");
ABSL_FLAG(int, overload_budget_ms, 50, "Overload rows: the sessions' step_timeout_ms.");
ABSL_FLAG(double, overload_period_ms, 50, "Overload rows: each stream's control period (20 Hz).");
ABSL_FLAG(int, overload_threads, 8, "Overload rows: client threads (stream groups with staggered phases).");
ABSL_FLAG(bool, only_overload, false, "Measure the overload rows only.");
ABSL_FLAG(int, rollout_soak_streams, 0, "Soak with rollouts: streams (e.g. 256); 0 = no soak.");
ABSL_FLAG(int, rollout_soak_steps, 2000, "Soak with rollouts: steps per stream.");
ABSL_FLAG(int, rollout_episode_steps, 250, "Soak with rollouts: steps per session before it reopens.");
ABSL_FLAG(double, rollout_every_s, 30, "Soak with rollouts: seconds between new versions.");
ABSL_FLAG(int, max_batch_size, 32, "Server --max_batch_size (and the in-process batch limit).");
ABSL_FLAG(bool, forward_team, false, "Server --forward_team, and the same for the in-process column.");
ABSL_FLAG(int, score_threads, reds::DefaultScoreThreads(),
          "Server --score_threads, and the LibTorch threads of the in-process column (0 = every "
          "core; default: the server's, half the cores).");

namespace reds {
namespace {

using Clock = std::chrono::steady_clock;

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * (v.size() - 1) + 0.5))];
}

bool Pin(pid_t pid, const std::string& cpus) {
  if (cpus.empty()) return true;
  cpu_set_t set;
  CPU_ZERO(&set);
  for (absl::string_view part : absl::StrSplit(cpus, ',')) {
    int cpu = 0;
    if (!absl::SimpleAtoi(part, &cpu)) return false;
    CPU_SET(cpu, &set);
  }
  return sched_setaffinity(pid, sizeof(set), &set) == 0;
}

// CPU seconds (user + system) a process has used, from /proc.
double ProcessCpuSeconds(pid_t pid) {
  std::ifstream in(absl::StrCat("/proc/", pid, "/stat"));
  std::string line;
  std::getline(in, line);
  const size_t close = line.rfind(')');  // the command may hold spaces
  if (close == std::string::npos) return 0;
  std::istringstream fields(line.substr(close + 2));
  std::string field;
  double utime = 0, stime = 0;
  for (int i = 3; fields >> field; ++i) {
    if (i == 14) utime = std::stod(field);
    if (i == 15) {
      stime = std::stod(field);
      break;
    }
  }
  return (utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

double SelfCpuSeconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return u.ru_utime.tv_sec + u.ru_utime.tv_usec * 1e-6 + u.ru_stime.tv_sec + u.ru_stime.tv_usec * 1e-6;
}

double RssMiB(pid_t pid) {
  std::ifstream in(absl::StrCat("/proc/", pid, "/status"));
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stod(line.substr(6)) / 1024.0;
  }
  return 0;
}

int FreePort() {
  int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  const int port = ntohs(addr.sin_port);
  close(fd);
  return port;
}

// In-process: n sessions stepped together in batches of at most max_batch.
double InProcessStepsPerSecond(const std::shared_ptr<const RewardModel>& model,
                               const std::shared_ptr<const Subtasks>& subtasks, int n,
                               int max_batch, double seconds, const StepFrames& frames) {
  std::vector<std::unique_ptr<StreamSession>> sessions;
  for (int i = 0; i < n; ++i) sessions.push_back(StreamSession::Create(model, subtasks));
  auto round = [&] {
    for (int b = 0; b < n; b += max_batch) {
      std::vector<RewardModel::StreamStep> batch;
      for (int i = b; i < std::min(n, b + max_batch); ++i) {
        batch.push_back({sessions[static_cast<size_t>(i)].get(), &frames});
      }
      std::vector<absl::StatusOr<StepScore>> results;
      (void)model->ScoreStreamSteps(batch, &results);
    }
  };
  for (int i = 0; i < 5; ++i) round();
  int64_t steps = 0;
  const auto start = Clock::now();
  double elapsed = 0;
  do {
    round();
    steps += n;
    elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  } while (elapsed < seconds);
  return steps / elapsed;
}

struct NetworkRow {
  double steps_per_second = 0, round_p50_ms = 0, round_p99_ms = 0, server_p50_us = 0;
  double client_cpu = 0, server_cpu = 0;  // CPU seconds per wall second
  int errors = 0;
};

// One thread, n sessions: every round sends one step on each session, then
// receives every reply (closed loop: each stream has one step in flight).
NetworkRow DriveSessions(std::vector<std::unique_ptr<client::Session>>& sessions,
                         const client::ImageView& frame, double seconds, pid_t server) {
  NetworkRow row;
  std::vector<double> rounds, server_us;
  auto one_round = [&](bool record) {
    const auto t0 = Clock::now();
    for (auto& s : sessions) {
      if (!s->Send({&frame, 1}).ok()) ++row.errors;
    }
    for (auto& s : sessions) {
      auto r = s->Receive();
      if (!r.ok()) {
        ++row.errors;
      } else if (record) {
        server_us.push_back(static_cast<double>(r->server_us));
      }
    }
    if (record) rounds.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  };
  for (int i = 0; i < 5; ++i) one_round(false);
  const double client0 = SelfCpuSeconds(), server0 = ProcessCpuSeconds(server);
  const auto start = Clock::now();
  int64_t steps = 0;
  double elapsed = 0;
  do {
    one_round(true);
    steps += static_cast<int64_t>(sessions.size());
    elapsed = std::chrono::duration<double>(Clock::now() - start).count();
  } while (elapsed < seconds);
  row.steps_per_second = steps / elapsed;
  row.client_cpu = (SelfCpuSeconds() - client0) / elapsed;
  row.server_cpu = (ProcessCpuSeconds(server) - server0) / elapsed;
  row.round_p50_ms = Percentile(rounds, 50);
  row.round_p99_ms = Percentile(rounds, 99);
  row.server_p50_us = Percentile(server_us, 50);
  return row;
}

struct OverloadRow {
  double goodput = 0;  // scored steps/s
  double admitted_p50_us = 0, admitted_p99_us = 0;  // server time of scored steps
  double round_p99_ms = 0;
  int64_t scored = 0, refused = 0, expired = 0, other_errors = 0;
  int64_t with_retry = 0;  // refusals that carried a retry estimate
  int64_t deferred = 0;    // rounds a session skipped, waiting out a retry estimate
};

// Every stream is a control loop of period `period_ms`. The streams are
// split over `groups` client threads with staggered phases (independent
// loops, not one lock-step round); each group's round sends one step on
// each of its sessions, receives every reply, and waits for its next
// period (a round that overruns starts the next at once, so without a
// budget the offered load falls to what the server serves). A refused or
// expired step is sent again in the next round (it was not consumed). After
// a refusal with a retry estimate (client::RetryAfter), `retry` decides:
// kResend ignores it; kWait sends nothing on that session until the estimate
// has passed; kBackOff is the library's own back-off (sessions opened with
// SessionConfig::back_off: the estimate x 2^(k-1) for the k-th refusal in a
// row, at most 2 s, +-25 % jitter), whose local refusals count as deferred.
// Counts start after a warm-up of 3 rounds per group.
enum class RetryPolicy { kResend, kWait, kBackOff };

OverloadRow DriveOverload(std::vector<std::unique_ptr<client::Session>>& sessions,
                          const client::ImageView& frame, double seconds, double period_ms,
                          int groups, RetryPolicy retry) {
  groups = std::max(1, std::min<int>(groups, static_cast<int>(sessions.size())));
  std::mutex mu;
  OverloadRow row;
  std::vector<double> admitted, rounds;
  double measured_s = 0;  // the longest group's counted time
  auto drive = [&](int g) {
    OverloadRow mine;
    std::vector<double> my_admitted, my_rounds;
    std::vector<Clock::time_point> send_after(sessions.size(), Clock::time_point::min());
    absl::SleepFor(absl::Microseconds(static_cast<int64_t>(period_ms * 1000 * g / groups)));
    const auto start = Clock::now();
    Clock::time_point counted_from = start;
    double elapsed = 0;
    int round = 0;
    do {
      const bool record = round >= 3;
      if (round == 3) counted_from = Clock::now();
      const auto t0 = Clock::now();
      for (size_t i = g; i < sessions.size(); i += groups) {
        if (send_after[i] > t0) {
          if (record) ++mine.deferred;
          continue;
        }
        const absl::Status sent = sessions[i]->Send({&frame, 1});
        if (sent.code() == absl::StatusCode::kResourceExhausted && retry == RetryPolicy::kBackOff) {
          if (record) ++mine.deferred;  // the library is backing off
        } else if (!sent.ok()) {
          ++mine.other_errors;
        }
      }
      for (size_t i = g; i < sessions.size(); i += groups) {
        if (sessions[i]->in_flight() == 0) continue;
        auto r = sessions[i]->Receive();
        const absl::Duration wait = r.ok() ? absl::ZeroDuration() : client::RetryAfter(r.status());
        if (wait > absl::ZeroDuration() && retry == RetryPolicy::kWait) {
          send_after[i] = Clock::now() + absl::ToChronoNanoseconds(wait);
        }
        if (!record) continue;
        if (r.ok()) {
          ++mine.scored;
          my_admitted.push_back(static_cast<double>(r->server_us));
        } else if (r.status().code() == absl::StatusCode::kResourceExhausted) {
          ++mine.refused;
          if (client::RetryAfter(r.status()) > absl::ZeroDuration()) ++mine.with_retry;
        } else if (r.status().code() == absl::StatusCode::kDeadlineExceeded) {
          ++mine.expired;
        } else {
          ++mine.other_errors;
        }
      }
      const double took_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
      if (took_ms < period_ms) {
        absl::SleepFor(absl::Microseconds(static_cast<int64_t>((period_ms - took_ms) * 1000)));
      }
      if (record) my_rounds.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
      ++round;
      elapsed = std::chrono::duration<double>(Clock::now() - start).count();
    } while (elapsed < seconds || round < 6);
    std::lock_guard<std::mutex> lock(mu);
    row.scored += mine.scored;
    row.refused += mine.refused;
    row.expired += mine.expired;
    row.other_errors += mine.other_errors;
    row.deferred += mine.deferred;
    row.with_retry += mine.with_retry;
    admitted.insert(admitted.end(), my_admitted.begin(), my_admitted.end());
    rounds.insert(rounds.end(), my_rounds.begin(), my_rounds.end());
    measured_s = std::max(measured_s, std::chrono::duration<double>(Clock::now() - counted_from).count());
  };
  std::vector<std::thread> threads;
  for (int g = 0; g < groups; ++g) threads.emplace_back(drive, g);
  for (auto& t : threads) t.join();
  row.goodput = measured_s > 0 ? row.scored / measured_s : 0;
  row.admitted_p50_us = Percentile(admitted, 50);
  row.admitted_p99_us = Percentile(admitted, 99);
  row.round_p99_ms = Percentile(rounds, 99);
  return row;
}

struct RolloutEvent {
  double at_s;  // since the soak's start
  int64_t version;
  bool broken;
};

// The soak with rollouts (see the header). Returns false when it failed.
bool RolloutSoak(client::Client& connection, client::SessionConfig config,
                 const client::ImageView& frame, const std::string& root,
                 const ModelManifest& manifest, pid_t server) {
  namespace fs = std::filesystem;
  const int streams = absl::GetFlag(FLAGS_rollout_soak_streams);
  const int steps_per_stream = absl::GetFlag(FLAGS_rollout_soak_steps);
  const int episode_steps = std::max(1, absl::GetFlag(FLAGS_rollout_episode_steps));
  const double every_s = absl::GetFlag(FLAGS_rollout_every_s);
  const int groups = std::min(8, streams);
  const auto start = Clock::now();
  auto since = [&] { return std::chrono::duration<double>(Clock::now() - start).count(); };
  std::mutex mu;
  std::vector<RolloutEvent> events = {{0.0, 1, false}};
  struct Opened {
    double at_s;
    int64_t version;  // of its first reply
  };
  std::vector<Opened> opened;
  int64_t ok_steps = 0, failed_steps = 0, failed_opens = 0;
  std::map<int64_t, int64_t> steps_by_version;
  std::string first_error;
  std::atomic<bool> done{false};

  // New versions: every `every_s`, the third one broken.
  std::thread roller([&] {
    int64_t version = 1;
    int rollouts = 0;
    while (!done.load()) {
      const double next = (rollouts + 1) * every_s;
      while (!done.load() && since() < next) absl::SleepFor(absl::Milliseconds(100));
      if (done.load()) break;
      ++version;
      ++rollouts;
      const std::string dir = absl::StrCat(root, "/default/", version);
      const bool broken = rollouts == 3;
      absl::Status written = WriteInitialModel(manifest, static_cast<uint64_t>(version), dir);
      if (written.ok() && broken) {
        // A complete folder whose weights fail their checksum: it must fail
        // to load and the previous version keep serving. (Written aside and
        // renamed in, as a publisher would.)
        const std::string aside = dir + ".tmp";
        fs::rename(dir, aside);
        std::fstream weights(aside + "/weights.pt", std::ios::in | std::ios::out | std::ios::binary);
        weights.seekp(100);
        weights.write("BROKEN", 6);
        weights.close();
        fs::rename(aside, dir);
      }
      std::lock_guard<std::mutex> lock(mu);
      if (!written.ok() && first_error.empty()) first_error = written.ToString();
      events.push_back({since(), version, broken});
    }
  });

  auto drive = [&](int g) {
    std::vector<std::unique_ptr<client::Session>> mine;
    std::vector<int> in_episode, total;
    for (int i = g; i < streams; i += groups) {
      mine.emplace_back();
      in_episode.push_back(0);
      total.push_back(0);
    }
    auto reopen = [&](size_t i) {
      if (mine[i] != nullptr) (void)mine[i]->Close();
      mine[i].reset();
      auto s = connection.OpenSession(config);
      if (!s.ok()) {
        std::lock_guard<std::mutex> lock(mu);
        ++failed_opens;
        if (first_error.empty()) first_error = s.status().ToString();
        return;
      }
      mine[i] = *std::move(s);
      in_episode[i] = 0;
    };
    for (size_t i = 0; i < mine.size(); ++i) reopen(i);
    int64_t my_ok = 0, my_failed = 0;
    std::map<int64_t, int64_t> my_versions;
    std::vector<Opened> my_opened;
    while (true) {
      bool any = false;
      for (size_t i = 0; i < mine.size(); ++i) {
        if (total[i] >= steps_per_stream || mine[i] == nullptr) continue;
        any = true;
        if (!mine[i]->Send({&frame, 1}).ok()) ++my_failed;
      }
      if (!any) break;
      for (size_t i = 0; i < mine.size(); ++i) {
        if (mine[i] == nullptr || mine[i]->in_flight() == 0) continue;
        auto r = mine[i]->Receive();
        if (!r.ok()) {
          ++my_failed;
          std::lock_guard<std::mutex> lock(mu);
          if (first_error.empty()) first_error = r.status().ToString();
          continue;
        }
        ++my_ok;
        ++my_versions[r->model_version];
        if (in_episode[i] == 0) my_opened.push_back({since(), r->model_version});
        ++total[i];
        if (++in_episode[i] >= episode_steps && total[i] < steps_per_stream) reopen(i);
      }
    }
    for (auto& s : mine) {
      if (s != nullptr) (void)s->Close();
    }
    std::lock_guard<std::mutex> lock(mu);
    ok_steps += my_ok;
    failed_steps += my_failed;
    for (auto& [v, n] : my_versions) steps_by_version[v] += n;
    opened.insert(opened.end(), my_opened.begin(), my_opened.end());
  };
  std::vector<std::thread> threads;
  for (int g = 0; g < groups; ++g) threads.emplace_back(drive, g);
  // RSS every 5 s meanwhile.
  std::vector<std::pair<double, double>> rss;
  std::atomic<int> finished{0};
  std::thread sampler([&] {
    while (!done.load()) {
      rss.emplace_back(since(), RssMiB(server));
      for (int i = 0; i < 50 && !done.load(); ++i) absl::SleepFor(absl::Milliseconds(100));
    }
  });
  for (auto& t : threads) t.join();
  const double elapsed = since();
  done = true;
  roller.join();
  sampler.join();
  (void)finished;

  // New sessions after each good rollout (10 s to be seen, loaded and warmed
  // up) must have the new version or a later one.
  int64_t stale = 0, checked = 0;
  for (const Opened& o : opened) {
    int64_t want = 1;
    for (const RolloutEvent& e : events) {
      if (!e.broken && e.at_s + 10.0 <= o.at_s) want = std::max(want, e.version);
    }
    ++checked;
    if (o.version < want) ++stale;
  }
  int64_t broken_served = 0;
  for (const RolloutEvent& e : events) {
    if (e.broken) broken_served += steps_by_version.count(e.version) ? steps_by_version[e.version] : 0;
  }
  printf("### Soak with rollouts: %d streams x %d steps, sessions of %d steps, a version every %.0f s\n\n",
         streams, steps_per_stream, episode_steps, every_s);
  printf("| steps scored | failed steps | failed session opens | duration | steps/s | sessions opened | opened on an older version than a rollout 10 s before | steps on the broken version |\n"
         "|---|---|---|---|---|---|---|---|\n");
  printf("| %lld | %lld | %lld | %.0f s | %.0f | %lld | %lld | %lld |\n\n", static_cast<long long>(ok_steps),
         static_cast<long long>(failed_steps), static_cast<long long>(failed_opens), elapsed,
         ok_steps / elapsed, static_cast<long long>(checked), static_cast<long long>(stale),
         static_cast<long long>(broken_served));
  printf("Versions written (s since start): ");
  for (const RolloutEvent& e : events) {
    printf("%lld%s at %.0f; ", static_cast<long long>(e.version), e.broken ? " (broken)" : "", e.at_s);
  }
  printf("\n\nSteps per version: ");
  for (auto& [v, n] : steps_by_version) printf("v%lld %lld; ", static_cast<long long>(v), static_cast<long long>(n));
  // RSS: after a warm-up of the first 20 % of the run, first vs last sample.
  double warm = 0, last = 0, peak = 0;
  for (auto& [t, m] : rss) {
    if (t >= 0.2 * elapsed && warm == 0) warm = m;
    if (t >= 0.2 * elapsed) peak = std::max(peak, m);
    last = m;
  }
  printf("\n\nServer RSS: after warm-up %.1f MiB, at the end %.1f MiB (%+.1f %%), peak %.1f MiB; samples: ", warm,
         last, warm > 0 ? 100.0 * (last - warm) / warm : 0.0, peak);
  for (auto& [t, m] : rss) printf("%.0fs %.0f; ", t, m);
  printf("\n");
  if (!first_error.empty()) printf("\nfirst error: %s\n", first_error.c_str());
  fflush(stdout);
  return failed_steps == 0 && failed_opens == 0 && stale == 0 && broken_served == 0;
}

std::vector<int> Ints(const std::string& list) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(list, ',')) {
    int n = 0;
    if (absl::SimpleAtoi(part, &n) && n > 0) out.push_back(n);
  }
  return out;
}

int Main(const char* argv0) {
  namespace fs = std::filesystem;
  std::string binary = absl::GetFlag(FLAGS_server_binary);
  if (binary.empty()) {
    binary = (fs::canonical(fs::path(argv0)).parent_path() / "../../server/reds-server").lexically_normal().string();
  }
  if (!fs::exists(binary)) {
    fprintf(stderr, "no reds-server at %s (--server_binary)\n", binary.c_str());
    return 1;
  }
  const std::string root = (fs::temp_directory_path() / absl::StrCat("reds_loadgen_", getpid())).string();
  fs::remove_all(root);
  ModelManifest manifest;  // the default architecture, 64x64 frames, one camera
  TaskInfo task;
  task.name = "bench";
  task.instructions = {"reach", "grasp", "lift"};
  manifest.tasks = {task};
  if (absl::Status s = WriteInitialModel(manifest, 1, root + "/default/1"); !s.ok()) {
    fprintf(stderr, "%s\n", s.ToString().c_str());
    return 1;
  }
  LoadOptions load;
  load.weight_precision = absl::GetFlag(FLAGS_weight_precision);
  auto model = RewardModel::Load(root + "/default/1", load);
  if (!model.ok()) {
    fprintf(stderr, "%s\n", model.status().ToString().c_str());
    return 1;
  }
  auto subtasks = *(*model)->TaskSubtasks("bench");
  cv::Mat image(64, 64, CV_8UC3);
  cv::randu(image, cv::Scalar::all(0), cv::Scalar::all(255));
  const StepFrames frames = {image};
  client::ImageView view;
  view.data = image.data;
  view.height = view.width = 64;

  const std::vector<int> counts = Ints(absl::GetFlag(FLAGS_streams));
  const int max_batch = absl::GetFlag(FLAGS_max_batch_size);
  // In-process rates first, on the CPUs the server will get.
  if (!Pin(0, absl::GetFlag(FLAGS_server_cpus))) fprintf(stderr, "cannot pin to --server_cpus\n");
  const int score_threads = absl::GetFlag(FLAGS_score_threads);
  SetComputeThreadsForThisThread(score_threads);
  SetPackedForwardTeams(absl::GetFlag(FLAGS_forward_team));
  std::vector<double> local;
  for (int n : counts) {
    if (absl::GetFlag(FLAGS_only_overload) || absl::GetFlag(FLAGS_rollout_soak_streams) > 0) break;
    local.push_back(InProcessStepsPerSecond(*model, subtasks, n, max_batch, absl::GetFlag(FLAGS_seconds), frames));
  }
  model->reset();

  const int port = FreePort();
  const std::string address = absl::StrCat("127.0.0.1:", port);
  const pid_t server = fork();
  if (server == 0) {
    Pin(0, absl::GetFlag(FLAGS_server_cpus));
    const std::string repo = "--repository=" + root, addr = "--address=" + address;
    const std::string batch = absl::StrCat("--max_batch_size=", max_batch);
    const std::string precision = "--weight_precision=" + absl::GetFlag(FLAGS_weight_precision);
    const std::string threads = absl::StrCat("--score_threads=", score_threads);
    const std::string team = absl::StrCat("--forward_team=", absl::GetFlag(FLAGS_forward_team) ? "true" : "false");
    execl(binary.c_str(), binary.c_str(), repo.c_str(), addr.c_str(), "--metrics_address=",
          "--max_sessions=4096", "--idle_timeout=10m", "--max_queue=8192", batch.c_str(),
          precision.c_str(), threads.c_str(), team.c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  if (!Pin(0, absl::GetFlag(FLAGS_client_cpus))) fprintf(stderr, "cannot pin to --client_cpus\n");
  client::Options options;
  options.step_deadline = absl::Seconds(60);
  std::unique_ptr<client::Client> connection;
  for (int i = 0; i < 600 && connection == nullptr; ++i) {
    auto c = client::Client::Connect(address, options);
    if (c.ok() && (*c)->CheckHealth().ok()) {
      connection = *std::move(c);
    } else {
      absl::SleepFor(absl::Milliseconds(100));
    }
  }
  if (connection == nullptr) {
    fprintf(stderr, "reds-server did not become healthy at %s\n", address.c_str());
    kill(server, SIGTERM);
    return 1;
  }
  client::SessionConfig config;
  config.model = "default";
  auto open = [&](int n, std::vector<std::unique_ptr<client::Session>>* out) {
    while (static_cast<int>(out->size()) < n) {
      auto s = connection->OpenSession(config);
      if (!s.ok()) {
        fprintf(stderr, "open: %s\n", s.status().ToString().c_str());
        return false;
      }
      out->push_back(*std::move(s));
    }
    return true;
  };

  printf("## Load generator: reds-server in its own process, one client thread\n\n");
  const std::vector<int> overload_counts = Ints(absl::GetFlag(FLAGS_overload_streams));
  if (!overload_counts.empty()) {
    const int budget = absl::GetFlag(FLAGS_overload_budget_ms);
    const double period = absl::GetFlag(FLAGS_overload_period_ms);
    printf("### Overload: control loops of %.0f ms past capacity (max_batch_size %d, %d client threads)\n\n",
           period, max_batch, absl::GetFlag(FLAGS_overload_threads));
    printf("| streams | offered steps/s | step budget | after a refusal | goodput (scored steps/s) | admitted server time p50 | p99 | round p99 | scored | refused on arrival (with a retry estimate) | dropped in queue | sends deferred | other errors |\n"
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    struct Mode {
      int budget_ms;
      RetryPolicy retry;
    };
    for (int n : overload_counts) {
      for (Mode mode : {Mode{0, RetryPolicy::kResend}, Mode{budget, RetryPolicy::kResend},
                        Mode{budget, RetryPolicy::kWait}, Mode{budget, RetryPolicy::kBackOff}}) {
        config.step_timeout_ms = mode.budget_ms;
        config.back_off = mode.retry == RetryPolicy::kBackOff;
        std::vector<std::unique_ptr<client::Session>> sessions;
        if (!open(n, &sessions)) break;
        OverloadRow row = DriveOverload(sessions, view, absl::GetFlag(FLAGS_seconds), period,
                                        absl::GetFlag(FLAGS_overload_threads), mode.retry);
        printf("| %d | %.0f | %s | %s | %.0f | %.1f ms | %.1f ms | %.1f ms | %lld | %lld (%lld) | %lld | %lld | %lld |\n", n,
               n * 1000.0 / period,
               mode.budget_ms == 0 ? "server default (5 s)" : absl::StrCat(mode.budget_ms, " ms").c_str(),
               mode.budget_ms == 0                     ? "-"
               : mode.retry == RetryPolicy::kResend    ? "resends next round"
               : mode.retry == RetryPolicy::kWait      ? "waits retry_after"
                                                       : "backs off (SessionConfig::back_off)",
               row.goodput,
               row.admitted_p50_us / 1000, row.admitted_p99_us / 1000, row.round_p99_ms,
               static_cast<long long>(row.scored), static_cast<long long>(row.refused),
               static_cast<long long>(row.with_retry), static_cast<long long>(row.expired),
               static_cast<long long>(row.deferred), static_cast<long long>(row.other_errors));
        fflush(stdout);
        for (auto& s : sessions) (void)s->Close();
      }
    }
    config.step_timeout_ms = 0;
    config.back_off = false;
    printf("\n");
  }
  int soak_rc = 0;
  if (absl::GetFlag(FLAGS_rollout_soak_streams) > 0) {
    soak_rc = RolloutSoak(*connection, config, view, root, manifest, server) ? 0 : 3;
  }
  if (absl::GetFlag(FLAGS_only_overload) || absl::GetFlag(FLAGS_rollout_soak_streams) > 0) {
    connection.reset();
    kill(server, SIGTERM);
    int status = 0;
    waitpid(server, &status, 0);
    fs::remove_all(root);
    return soak_rc;
  }
  printf("model: default architecture, 64x64 raw frames, 1 camera; max_batch_size %d; weights %s; "
         "score_threads %d; server CPUs %s, client CPUs %s\n\n", max_batch,
         load.weight_precision.empty() ? "manifest (fp32)" : load.weight_precision.c_str(), score_threads,
         absl::GetFlag(FLAGS_server_cpus).empty() ? "all" : absl::GetFlag(FLAGS_server_cpus).c_str(),
         absl::GetFlag(FLAGS_client_cpus).empty() ? "all" : absl::GetFlag(FLAGS_client_cpus).c_str());
  printf("| streams | in-process steps/s | network steps/s | ratio | round p50 | round p99 | server time/step p50 | client CPU | server CPU | errors |\n"
         "|---|---|---|---|---|---|---|---|---|---|\n");
  for (size_t i = 0; i < counts.size(); ++i) {
    std::vector<std::unique_ptr<client::Session>> sessions;
    if (!open(counts[i], &sessions)) break;
    NetworkRow row = DriveSessions(sessions, view, absl::GetFlag(FLAGS_seconds), server);
    printf("| %d | %.0f | %.0f | %.2f | %.2f ms | %.2f ms | %.0f us | %.2f cores | %.2f cores | %d |\n",
           counts[i], local[i], row.steps_per_second, row.steps_per_second / local[i], row.round_p50_ms,
           row.round_p99_ms, row.server_p50_us, row.client_cpu, row.server_cpu, row.errors);
    fflush(stdout);
    for (auto& s : sessions) (void)s->Close();
  }

  // Memory.
  absl::SleepFor(absl::Milliseconds(500));
  const double base = RssMiB(server);
  printf("\n### Server memory (RSS)\n\n| state | RSS | above no sessions | per session |\n|---|---|---|---|\n");
  printf("| model loaded, no session | %.1f MiB | - | - |\n", base);
  std::vector<std::unique_ptr<client::Session>> idle;
  for (int n : Ints(absl::GetFlag(FLAGS_idle_sessions))) {
    const size_t before = idle.size();
    if (!open(n, &idle)) break;
    for (size_t i = before; i < idle.size(); ++i) (void)idle[i]->Step({&view, 1});
    absl::SleepFor(absl::Milliseconds(300));
    const double rss = RssMiB(server);
    printf("| %d idle sessions (each stepped once) | %.1f MiB | %.1f MiB | %.1f KiB |\n", n, rss, rss - base,
           (rss - base) * 1024.0 / n);
  }
  if (!idle.empty()) {
    NetworkRow row = DriveSessions(idle, view, 2.0, server);
    const double rss = RssMiB(server);
    printf("| %zu sessions stepping (%.0f steps/s) | %.1f MiB | %.1f MiB | %.1f KiB |\n", idle.size(),
           row.steps_per_second, rss, rss - base, (rss - base) * 1024.0 / idle.size());
    for (auto& s : idle) (void)s->Close();
    idle.clear();
  }
  {
    std::vector<std::unique_ptr<client::Session>> soak;
    if (open(32, &soak)) {
      const double soak_seconds = absl::GetFlag(FLAGS_soak_seconds);
      std::vector<double> samples;
      for (int part = 0; part < 4; ++part) {
        DriveSessions(soak, view, soak_seconds / 4, server);
        samples.push_back(RssMiB(server));
      }
      printf("| soak: 32 streams stepping %.0f s, RSS at each quarter | %.1f / %.1f / %.1f / %.1f MiB | %+.1f MiB first to last | - |\n",
             soak_seconds, samples[0], samples[1], samples[2], samples[3], samples[3] - samples[0]);
      for (auto& s : soak) (void)s->Close();
    }
  }
  connection.reset();
  kill(server, SIGTERM);
  int status = 0;
  waitpid(server, &status, 0);
  fs::remove_all(root);
  return 0;
}

}  // namespace
}  // namespace reds

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return reds::Main(argv[0]);
}
