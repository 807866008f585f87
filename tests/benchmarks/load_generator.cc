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
//    (DEADLINE_EXCEEDED) without a model call.
// Optional pinning: --server_cpus / --client_cpus (e.g. "1" and "0").
// Prints Markdown (docs/BENCHMARKS.md has the command and results).
//
//   load_generator [--server_binary PATH] [--streams 1,8,32,128] [--seconds 3]
//                  [--weight_precision fp32|bf16] [--server_cpus L] [--client_cpus L]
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
#include <fstream>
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
ABSL_FLAG(int, max_batch_size, 32, "Server --max_batch_size (and the in-process batch limit).");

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
};

// Every stream is a control loop of period `period_ms`. The streams are
// split over `groups` client threads with staggered phases (independent
// loops, not one lock-step round); each group's round sends one step on
// each of its sessions, receives every reply, and waits for its next
// period (a round that overruns starts the next at once, so without a
// budget the offered load falls to what the server serves). A refused or
// expired step is sent again in the next round (it was not consumed).
// Counts start after a warm-up of 3 rounds per group.
OverloadRow DriveOverload(std::vector<std::unique_ptr<client::Session>>& sessions,
                          const client::ImageView& frame, double seconds, double period_ms,
                          int groups) {
  groups = std::max(1, std::min<int>(groups, static_cast<int>(sessions.size())));
  std::mutex mu;
  OverloadRow row;
  std::vector<double> admitted, rounds;
  double measured_s = 0;  // the longest group's counted time
  auto drive = [&](int g) {
    OverloadRow mine;
    std::vector<double> my_admitted, my_rounds;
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
        if (!sessions[i]->Send({&frame, 1}).ok()) ++mine.other_errors;
      }
      for (size_t i = g; i < sessions.size(); i += groups) {
        if (sessions[i]->in_flight() == 0) continue;
        auto r = sessions[i]->Receive();
        if (!record) continue;
        if (r.ok()) {
          ++mine.scored;
          my_admitted.push_back(static_cast<double>(r->server_us));
        } else if (r.status().code() == absl::StatusCode::kResourceExhausted) {
          ++mine.refused;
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
  std::vector<double> local;
  for (int n : counts) {
    if (absl::GetFlag(FLAGS_only_overload)) break;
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
    execl(binary.c_str(), binary.c_str(), repo.c_str(), addr.c_str(), "--metrics_address=",
          "--max_sessions=4096", "--idle_timeout=10m", "--max_queue=8192", batch.c_str(),
          precision.c_str(), static_cast<char*>(nullptr));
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
    printf("| streams | offered steps/s | step budget | goodput (scored steps/s) | admitted server time p50 | p99 | round p99 | scored | refused on arrival | dropped in queue | other errors |\n"
           "|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (int n : overload_counts) {
      for (int b : {0, budget}) {
        config.step_timeout_ms = b;
        std::vector<std::unique_ptr<client::Session>> sessions;
        if (!open(n, &sessions)) break;
        OverloadRow row = DriveOverload(sessions, view, absl::GetFlag(FLAGS_seconds), period,
                                        absl::GetFlag(FLAGS_overload_threads));
        printf("| %d | %.0f | %s | %.0f | %.1f ms | %.1f ms | %.1f ms | %lld | %lld | %lld | %lld |\n", n, n * 1000.0 / period,
               b == 0 ? "server default (5 s)" : absl::StrCat(b, " ms").c_str(), row.goodput,
               row.admitted_p50_us / 1000, row.admitted_p99_us / 1000, row.round_p99_ms,
               static_cast<long long>(row.scored), static_cast<long long>(row.refused),
               static_cast<long long>(row.expired), static_cast<long long>(row.other_errors));
        fflush(stdout);
        for (auto& s : sessions) (void)s->Close();
      }
    }
    config.step_timeout_ms = 0;
    printf("\n");
  }
  if (absl::GetFlag(FLAGS_only_overload)) {
    connection.reset();
    kill(server, SIGTERM);
    int status = 0;
    waitpid(server, &status, 0);
    fs::remove_all(root);
    return 0;
  }
  printf("model: default architecture, 64x64 raw frames, 1 camera; max_batch_size %d; weights %s; "
         "server CPUs %s, client CPUs %s\n\n", max_batch,
         load.weight_precision.empty() ? "manifest (fp32)" : load.weight_precision.c_str(),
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
