// Tests of the framework-free serving core: batcher, session manager,
// Prometheus metrics text, status conversion, quoting of client values and
// request limits.
#include <atomic>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include "absl/strings/cord.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "gtest/gtest.h"
#include "model/names.h"
#include "nlohmann/json.hpp"
#include "server/batcher.h"
#include "server/limits.h"
#include "server/metrics.h"
#include "server/session_manager.h"
#include "server/rpc/grpc_status.h"
#include "server/status_util.h"

namespace reds {
namespace {

// ------------------------------- batcher ----------------------------------

struct Recorder {
  absl::Mutex mu;
  std::vector<std::vector<const void*>> batches;  // sessions per batch
  std::vector<std::vector<int64_t>> waits_ns;
  absl::Duration work = absl::ZeroDuration();
  void Run(std::vector<std::unique_ptr<BatchItem>>& batch) {
    const int64_t now = absl::GetCurrentTimeNanos();
    std::vector<const void*> sessions;
    std::vector<int64_t> waits;
    const void* group = batch.front()->group;
    for (auto& item : batch) {
      EXPECT_EQ(item->group, group);
      sessions.push_back(item->session);
      waits.push_back(now - item->enqueued_ns);
    }
    if (work > absl::ZeroDuration()) absl::SleepFor(work);
    absl::MutexLock lock(&mu);
    batches.push_back(sessions);
    waits_ns.push_back(waits);
  }
  size_t items() {
    absl::MutexLock lock(&mu);
    size_t n = 0;
    for (auto& b : batches) n += b.size();
    return n;
  }
};

std::unique_ptr<BatchItem> Item(const void* group, const void* session) {
  auto item = std::make_unique<BatchItem>();
  item->group = group;
  item->session = session;
  return item;
}

TEST(BatcherTest, SingleSessionRunsWithoutWaiting) {
  Recorder rec;
  BatcherOptions options;
  options.max_queue_delay = absl::Milliseconds(200);  // would be visible if used
  StepBatcher batcher(options, [&](auto& b) { rec.Run(b); });
  int group = 0, session = 0;
  batcher.AddSession(&group);
  for (int i = 0; i < 20; ++i) {
    auto item = Item(&group, &session);
    ASSERT_TRUE(batcher.Submit(item).ok());
    while (rec.items() < static_cast<size_t>(i + 1)) absl::SleepFor(absl::Microseconds(20));
  }
  batcher.Stop();
  ASSERT_EQ(rec.batches.size(), 20u);
  for (auto& waits : rec.waits_ns) EXPECT_LT(waits[0], 50'000'000) << "waited for the delay";
}

TEST(BatcherTest, NeverTwoStepsOfOneSessionInABatch) {
  Recorder rec;
  rec.work = absl::Milliseconds(2);
  BatcherOptions options;
  options.max_batch_size = 8;
  StepBatcher batcher(options, [&](auto& b) { rec.Run(b); });
  int group = 0;
  int sessions[3];
  for (int i = 0; i < 3; ++i) batcher.AddSession(&group);
  // Queue several steps of each session at once.
  for (int round = 0; round < 4; ++round) {
    for (int s = 0; s < 3; ++s) {
      auto item = Item(&group, &sessions[s]);
      ASSERT_TRUE(batcher.Submit(item).ok());
    }
  }
  batcher.Stop();  // runs everything queued
  EXPECT_EQ(rec.items(), 12u);
  for (auto& batch : rec.batches) {
    std::set<const void*> distinct(batch.begin(), batch.end());
    EXPECT_EQ(distinct.size(), batch.size());
  }
}

TEST(BatcherTest, BatchesManySessionsAndKeepsGroupsApart) {
  Recorder rec;
  BatcherOptions options;
  options.max_batch_size = 16;
  options.max_queue_delay = absl::Milliseconds(50);
  StepBatcher batcher(options, [&](auto& b) { rec.Run(b); });
  int group_a = 0, group_b = 0;
  int sessions[16];
  for (int i = 0; i < 8; ++i) batcher.AddSession(&group_a);
  for (int i = 0; i < 8; ++i) batcher.AddSession(&group_b);
  for (int i = 0; i < 16; ++i) {
    auto item = Item(i % 2 ? &group_a : &group_b, &sessions[i]);
    ASSERT_TRUE(batcher.Submit(item).ok());
  }
  batcher.Stop();
  EXPECT_EQ(rec.items(), 16u);
  // Every batch holds one group (checked in Run); with all items queued
  // within the delay, each group runs as one batch of 8.
  ASSERT_EQ(rec.batches.size(), 2u);
  EXPECT_EQ(rec.batches[0].size(), 8u);
  EXPECT_EQ(rec.batches[1].size(), 8u);
}

TEST(BatcherTest, WaitsAtMostTheQueueDelayForMissingSessions) {
  Recorder rec;
  BatcherOptions options;
  options.max_queue_delay = absl::Milliseconds(30);
  StepBatcher batcher(options, [&](auto& b) { rec.Run(b); });
  int group = 0, session = 0;
  for (int i = 0; i < 4; ++i) batcher.AddSession(&group);  // 3 never send
  auto item = Item(&group, &session);
  const absl::Time start = absl::Now();
  ASSERT_TRUE(batcher.Submit(item).ok());
  while (rec.items() < 1) absl::SleepFor(absl::Microseconds(100));
  const absl::Duration took = absl::Now() - start;
  EXPECT_GE(took, absl::Milliseconds(25));
  EXPECT_LT(took, absl::Seconds(2));
}

TEST(BatcherTest, FullQueueIsResourceExhaustedAndStoppedIsUnavailable) {
  absl::Notification release;
  BatcherOptions options;
  options.max_queued = 2;
  options.max_batch_size = 1;
  std::atomic<int> ran{0};
  StepBatcher batcher(options, [&](auto& b) {
    release.WaitForNotification();
    ran.fetch_add(static_cast<int>(b.size()));
  });
  int group = 0;
  int sessions[4];
  auto first = Item(&group, &sessions[0]);
  ASSERT_TRUE(batcher.Submit(first).ok());
  // Wait until the worker has taken it (blocked in the runner).
  while (batcher.queued() > 0) absl::SleepFor(absl::Microseconds(100));
  auto second = Item(&group, &sessions[1]);
  auto third = Item(&group, &sessions[2]);
  auto fourth = Item(&group, &sessions[3]);
  ASSERT_TRUE(batcher.Submit(second).ok());
  ASSERT_TRUE(batcher.Submit(third).ok());
  absl::Status full = batcher.Submit(fourth);
  EXPECT_EQ(full.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(fourth, nullptr) << "a refused item stays with the caller";
  EXPECT_EQ(RetryAfter(full), absl::ZeroDuration()) << "no batch measured yet: no estimate";
  release.Notify();
  batcher.Stop();
  EXPECT_EQ(ran.load(), 3);
  EXPECT_EQ(batcher.Submit(fourth).code(), absl::StatusCode::kUnavailable);
}

// Overload, part 1: an item whose deadline passes while an earlier batch
// runs never reaches the runner; it goes to the expiry callback, and items
// without a deadline (or with a later one) still run.
TEST(BatcherTest, ItemWhoseDeadlinePassesInTheQueueExpiresWithoutRunning) {
  absl::Notification release;
  BatcherOptions options;
  options.max_batch_size = 1;
  std::vector<const void*> ran;
  std::vector<const void*> expired;
  absl::Mutex mu;
  StepBatcher batcher(
      options,
      [&](auto& b) {
        release.WaitForNotification();
        absl::MutexLock lock(&mu);
        for (auto& item : b) ran.push_back(item->session);
      },
      [&](std::unique_ptr<BatchItem> item, int64_t now_ns) {
        EXPECT_GT(now_ns, item->deadline_ns);
        absl::MutexLock lock(&mu);
        expired.push_back(item->session);
      });
  int group = 0;
  int sessions[4];
  auto blocker = Item(&group, &sessions[0]);
  ASSERT_TRUE(batcher.Submit(blocker).ok());
  while (batcher.queued() > 0) absl::SleepFor(absl::Microseconds(100));
  const int64_t now = absl::GetCurrentTimeNanos();
  auto short_budget = Item(&group, &sessions[1]);
  short_budget->deadline_ns = now + 20'000'000;  // 20 ms
  auto long_budget = Item(&group, &sessions[2]);
  long_budget->deadline_ns = now + 60'000'000'000;  // 60 s
  auto no_budget = Item(&group, &sessions[3]);
  ASSERT_TRUE(batcher.Submit(short_budget).ok());
  ASSERT_TRUE(batcher.Submit(long_budget).ok());
  ASSERT_TRUE(batcher.Submit(no_budget).ok());
  absl::SleepFor(absl::Milliseconds(60));  // the short budget runs out
  release.Notify();
  batcher.Stop();
  absl::MutexLock lock(&mu);
  EXPECT_EQ(expired, std::vector<const void*>({&sessions[1]}));
  EXPECT_EQ(ran, std::vector<const void*>({&sessions[0], &sessions[2], &sessions[3]}));
}

// A batcher (one item per batch) whose first batch takes about 20 ms, so its
// cost per batch is measured, and whose later batches block until the
// helper is destroyed; on construction one item runs (blocked) and none
// waits. NewItem() makes items of one group, each of its own session.
class MeasuredBlockedBatcher {
 public:
  explicit MeasuredBlockedBatcher(BatcherOptions options)
      : batcher_(
            options,
            [this](auto&) {
              if (batches_.fetch_add(1) == 0) {
                absl::SleepFor(absl::Milliseconds(20));
              } else {
                release_.WaitForNotification();
              }
            },
            [](std::unique_ptr<BatchItem>, int64_t) {}) {
    auto measure = NewItem();
    const absl::Status measured = batcher_.Submit(measure);
    EXPECT_TRUE(measured.ok()) << measured;
    if (!measured.ok()) return;
    while (batcher_.batch_ns() == 0) absl::SleepFor(absl::Microseconds(200));
    auto blocker = NewItem();
    const absl::Status blocked = batcher_.Submit(blocker);
    EXPECT_TRUE(blocked.ok()) << blocked;
    if (!blocked.ok()) return;
    while (batcher_.queued() > 0) absl::SleepFor(absl::Microseconds(100));
  }
  ~MeasuredBlockedBatcher() {
    release_.Notify();
    batcher_.Stop();
  }
  StepBatcher& batcher() { return batcher_; }
  std::unique_ptr<BatchItem> NewItem() { return Item(&group_, &sessions_[next_++ % 16]); }

 private:
  absl::Notification release_;
  std::atomic<int> batches_{0};
  int group_ = 0;
  int sessions_[16] = {};
  int next_ = 0;
  StepBatcher batcher_;  // last: its worker uses the members above
};

// Overload, part 2: with the model's cost per item measured, an item whose
// budget is shorter than the work queued ahead is refused at once
// (RESOURCE_EXHAUSTED, reason "overload"), one with a long budget is taken.
TEST(BatcherTest, ItemThatCannotStartInTimeIsRefusedOnArrival) {
  BatcherOptions options;
  options.max_batch_size = 1;
  MeasuredBlockedBatcher blocked(options);
  StepBatcher& batcher = blocked.batcher();
  EXPECT_GE(batcher.batch_ns(), 15'000'000);
  for (int i = 0; i < 4; ++i) {  // 4 queued: about 80 ms of work ahead
    auto item = blocked.NewItem();
    ASSERT_TRUE(batcher.Submit(item).ok());
  }
  const int64_t now = absl::GetCurrentTimeNanos();
  auto hurried = blocked.NewItem();
  hurried->deadline_ns = now + 30'000'000;  // 30 ms < 80 ms ahead
  const char* reason = nullptr;
  absl::Status refused = batcher.Submit(hurried, &reason);
  EXPECT_EQ(refused.code(), absl::StatusCode::kResourceExhausted) << refused;
  EXPECT_NE(hurried, nullptr) << "a refused item stays with the caller";
  ASSERT_NE(reason, nullptr);
  EXPECT_STREQ(reason, "overload");
  EXPECT_NE(refused.message().find("4 steps are queued ahead"), std::string::npos) << refused;
  // The retry estimate: the work ahead (the rest of the running batch plus
  // four batches) less the budget, so the same step sent then would fit.
  const absl::Duration batch = absl::Nanoseconds(batcher.batch_ns());
  const absl::Duration retry = RetryAfter(refused);
  EXPECT_GE(retry, 4 * batch - absl::Milliseconds(30)) << refused;
  EXPECT_LE(retry, 5 * batch - absl::Milliseconds(30) + absl::Milliseconds(1)) << refused;
  auto patient = blocked.NewItem();
  patient->deadline_ns = now + 60'000'000'000;
  EXPECT_TRUE(batcher.Submit(patient).ok());
}

// A full queue, once a batch was measured, says when places free: when the
// worker takes the next batch, about one batch time ahead.
TEST(BatcherTest, AFullQueueRefusalCarriesARetryEstimate) {
  BatcherOptions options;
  options.max_batch_size = 1;
  options.max_queued = 1;
  MeasuredBlockedBatcher blocked(options);
  StepBatcher& batcher = blocked.batcher();
  auto waiting = blocked.NewItem();
  ASSERT_TRUE(batcher.Submit(waiting).ok());
  auto extra = blocked.NewItem();
  const char* reason = nullptr;
  absl::Status full = batcher.Submit(extra, &reason);
  ASSERT_EQ(full.code(), absl::StatusCode::kResourceExhausted) << full;
  ASSERT_NE(reason, nullptr);
  EXPECT_STREQ(reason, "queue_full");
  const absl::Duration batch = absl::Nanoseconds(batcher.batch_ns());
  EXPECT_GE(RetryAfter(full), batch) << full;
  EXPECT_LE(RetryAfter(full), batch + absl::Milliseconds(1)) << full;
}

// ---------------------------- session manager -----------------------------

class FakeSession : public ManagedSession {
 public:
  void End(const absl::Status& why) override {
    absl::MutexLock lock(&mu_);
    ended_ = why;
    ++end_calls_;
  }
  void Ref() override { refs_.fetch_add(1); }
  void Unref() override { refs_.fetch_sub(1); }
  int64_t last_active_ns() const override { return last_.load(); }
  bool busy() const override {
    absl::MutexLock lock(&mu_);
    return busy_ || ended_.has_value();
  }
  std::optional<absl::Status> ended() {
    absl::MutexLock lock(&mu_);
    return ended_;
  }
  void set_busy(bool b) {
    absl::MutexLock lock(&mu_);
    busy_ = b;
  }
  std::atomic<int64_t> last_{absl::GetCurrentTimeNanos()};
  std::atomic<int> refs_{0};

 private:
  mutable absl::Mutex mu_;
  std::optional<absl::Status> ended_;
  int end_calls_ = 0;
  bool busy_ = false;
};

TEST(SessionManagerTest, LimitIsResourceExhaustedAndDrainingIsUnavailable) {
  SessionManagerOptions options;
  options.max_sessions = 2;
  options.idle_timeout = absl::ZeroDuration();
  SessionManager manager(options);
  FakeSession a, b, c;
  ASSERT_TRUE(manager.Add(&a).ok());
  ASSERT_TRUE(manager.Add(&b).ok());
  EXPECT_EQ(manager.Add(&c).code(), absl::StatusCode::kResourceExhausted);
  manager.Remove(&a);
  EXPECT_TRUE(manager.Add(&c).ok());
  manager.StartDraining();
  manager.Remove(&c);
  EXPECT_EQ(manager.Add(&a).code(), absl::StatusCode::kUnavailable);
  EXPECT_FALSE(manager.WaitUntilEmpty(absl::Milliseconds(10)));
  manager.EndAll(absl::UnavailableError("bye"));
  EXPECT_EQ(b.ended()->code(), absl::StatusCode::kUnavailable);
  manager.Remove(&b);
  EXPECT_TRUE(manager.WaitUntilEmpty(absl::Milliseconds(10)));
}

TEST(SessionManagerTest, ExpiresIdleSessionsButNotBusyOnes) {
  SessionManagerOptions options;
  options.idle_timeout = absl::Milliseconds(50);
  SessionManager manager(options);
  FakeSession idle, busy, active;
  busy.set_busy(true);
  ASSERT_TRUE(manager.Add(&idle).ok());
  ASSERT_TRUE(manager.Add(&busy).ok());
  ASSERT_TRUE(manager.Add(&active).ok());
  const absl::Time deadline = absl::Now() + absl::Seconds(3);
  while (absl::Now() < deadline && !idle.ended().has_value()) {
    active.last_.store(absl::GetCurrentTimeNanos());
    absl::SleepFor(absl::Milliseconds(5));
  }
  ASSERT_TRUE(idle.ended().has_value());
  EXPECT_EQ(idle.ended()->code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(idle.ended()->message().find("idle"), std::string::npos);
  EXPECT_FALSE(busy.ended().has_value());
  EXPECT_FALSE(active.ended().has_value());
  EXPECT_EQ(manager.expired_total(), 1);
  EXPECT_EQ(idle.refs_.load(), 0) << "references taken for End are released";
}

// -------------------------------- metrics ---------------------------------

// Parses the text format into sample -> value and checks every line is
// either a comment (# HELP / # TYPE) or `name{labels} value`.
std::map<std::string, double> ParseExposition(const std::string& text) {
  std::map<std::string, double> out;
  const std::regex sample(
      R"(^([a-zA-Z_:][a-zA-Z0-9_:]*)(\{([a-zA-Z_][a-zA-Z0-9_]*="([^"\\]|\\.)*",?)*\})? ([-+0-9.eE]+|\+Inf|NaN)$)");
  const std::regex comment(R"(^# (HELP|TYPE) [a-zA-Z_:][a-zA-Z0-9_:]*( .*)?$)");
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    if (line[0] == '#') {
      EXPECT_TRUE(std::regex_match(line, comment)) << line;
      continue;
    }
    std::smatch m;
    EXPECT_TRUE(std::regex_match(line, m, sample)) << line;
    const size_t space = line.rfind(' ');
    out[line.substr(0, space)] = std::stod(line.substr(space + 1));
  }
  return out;
}

TEST(MetricsTest, RendersTheTextFormat) {
  MetricsRegistry registry;
  auto* requests = registry.AddCounter("reds_requests_total", "Requests.", {"method"});
  requests->Get({"Score"})->Increment();
  requests->Get({"Score"})->Increment(2);
  requests->Get({"ScoreEpisode"})->Increment();
  auto* weird = registry.AddCounter("reds_weird_total", "Quotes.", {"v"});
  weird->Get({"a\"b\\c\nd"})->Increment();
  auto* sessions = registry.AddGauge("reds_active_sessions", "Open streams.");
  sessions->Get({})->Set(5);
  auto* latency = registry.AddHistogram("reds_latency_seconds", "Latency.", {}, {0.001, 0.01, 0.1});
  Histogram* h = latency->Get({});
  h->Observe(0.0005);
  h->Observe(0.005);
  h->Observe(0.05);
  h->Observe(5.0);
  int collected = 0;
  registry.AddCollector([&] { sessions->Get({})->Set(++collected + 10); });
  const std::string text = registry.Render();
  auto samples = ParseExposition(text);
  EXPECT_EQ(samples["reds_requests_total{method=\"Score\"}"], 3);
  EXPECT_EQ(samples["reds_requests_total{method=\"ScoreEpisode\"}"], 1);
  EXPECT_EQ(samples["reds_active_sessions"], 11);
  EXPECT_EQ(samples["reds_latency_seconds_bucket{le=\"0.001\"}"], 1);
  EXPECT_EQ(samples["reds_latency_seconds_bucket{le=\"0.01\"}"], 2);
  EXPECT_EQ(samples["reds_latency_seconds_bucket{le=\"0.1\"}"], 3);
  EXPECT_EQ(samples["reds_latency_seconds_bucket{le=\"+Inf\"}"], 4);
  EXPECT_EQ(samples["reds_latency_seconds_count"], 4);
  EXPECT_NEAR(samples["reds_latency_seconds_sum"], 5.0555, 1e-9);
  EXPECT_NE(text.find("# TYPE reds_latency_seconds histogram"), std::string::npos);
  EXPECT_NE(text.find("# TYPE reds_requests_total counter"), std::string::npos);
  EXPECT_NE(text.find("reds_weird_total{v=\"a\\\"b\\\\c\\nd\"} 1"), std::string::npos) << text;
}

TEST(MetricsTest, ConcurrentUpdatesAreNotLost) {
  MetricsRegistry registry;
  Counter* c = registry.AddCounter("c_total", "c")->Get({});
  Histogram* h = registry.AddHistogram("h", "h", {}, {1.0})->Get({});
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&] {
      for (int i = 0; i < 10000; ++i) {
        c->Increment();
        h->Observe(0.5);
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(c->value(), 40000);
  EXPECT_EQ(h->count(), 40000u);
  EXPECT_EQ(h->CumulativeCounts()[0], 40000u);
}

// ----------------------------- status helpers -----------------------------

TEST(StatusUtilTest, ScrubsAbsolutePathsAndKeepsTheCode) {
  EXPECT_EQ(ScrubPaths("cannot open /srv/models/m/3/weights.pt: no such file"),
            "cannot open weights.pt: no such file");
  EXPECT_EQ(ScrubPaths("bad file '/a/b/manifest.json'"), "bad file 'manifest.json'");
  EXPECT_EQ(ScrubPaths("ratio 1/2 stays"), "ratio 1/2 stays");
  grpc::Status s = ToGrpcStatus(absl::DataLossError("checksum of /x/y/z.pt"));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::DATA_LOSS);
  EXPECT_EQ(s.error_message(), "checksum of z.pt");
  EXPECT_EQ(ToGrpcStatus(absl::ResourceExhaustedError("x")).error_code(),
            grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(ToGrpcStatus(absl::FailedPreconditionError("x")).error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_TRUE(ToGrpcStatus(absl::OkStatus()).ok());
  EXPECT_EQ(FromGrpcCode(grpc::StatusCode::UNAVAILABLE), absl::StatusCode::kUnavailable);
}

// Issue 12: a model named like a path was answered with another name.
TEST(StatusUtilTest, QuotedClientValuesAreKeptAndServerPathsStillScrubbed) {
  absl::Status bad = ValidateName("model", "/etc/passwd");
  EXPECT_EQ(bad.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ToGrpcStatus(bad).error_message(),
            "model name '/etc/passwd' is not valid: use only letters, digits, '_', '-' and '.'");
  // A prefix keeps the quoted range; the server's path around it goes.
  absl::Status prefixed =
      PrefixStatus("reading /srv/models/m/1/manifest.json: ",
                   QuotingError(absl::StatusCode::kNotFound, "the model knows no task '",
                                "/a/b c", "'"));
  EXPECT_EQ(prefixed.code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(ClientMessage(prefixed), "reading manifest.json: the model knows no task '/a/b c'");
  // A status rebuilt without its payload is scrubbed whole (never a leak).
  EXPECT_EQ(ClientMessage(absl::NotFoundError(prefixed.message())),
            "reading manifest.json: the model knows no task 'b c'");
  // Quoted values cannot close their quotes; a forged payload is ignored.
  EXPECT_EQ(QuoteForMessage("x' /srv/y"), "x\\x27 /srv/y");
  absl::Status forged = absl::InternalError("cannot open /srv/secret/file");
  forged.SetPayload(kQuotedValuesPayload, absl::Cord("0-999,5-2,x-y"));
  EXPECT_EQ(ClientMessage(forged), "cannot open file");
}

// Issue 12: from about 8,000 characters a status no longer fitted a default
// client's 8 KiB metadata limit (RESOURCE_EXHAUSTED, connection torn down).
TEST(StatusUtilTest, ClientMessagesAreShortWhateverTheRequestHeld) {
  const std::string huge(100000, 'm');
  absl::Status not_valid = ValidateName("model", huge);
  EXPECT_EQ(not_valid.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_LT(not_valid.message().size(), 300u) << not_valid.message();
  EXPECT_NE(not_valid.message().find("(100000 characters)"), std::string::npos);
  // Whatever a message holds, a client gets at most kMaxClientMessageBytes.
  grpc::Status cut = ToGrpcStatus(absl::NotFoundError(huge));
  EXPECT_EQ(cut.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_LE(cut.error_message().size(), kMaxClientMessageBytes);
  EXPECT_NE(cut.error_message().find("message cut, 100000 bytes"), std::string::npos);
  EXPECT_EQ(ClientMessage(absl::NotFoundError("short")), "short");
}

// Issue 42: manifests of Train-made versions named the server's data root,
// job folders and repository (training.checkpoint_dir, init_model).
TEST(ServerPathsTest, PathsUnderARootBecomeRelativeAndOthersTheirLastComponent) {
  const ServerPaths paths({"/srv/reds/models/", "/srv/reds/data"});
  EXPECT_EQ(paths.Relative("in /srv/reds/models/push/1: bad"), "in push/1: bad");
  EXPECT_EQ(paths.Relative("'/srv/reds/data/.jobs/checkpoints/job-000001'"),
            "'.jobs/checkpoints/job-000001'");
  EXPECT_EQ(paths.Relative("root /srv/reds/data."), "root ..");
  EXPECT_EQ(paths.Relative("/srv/reds/data"), ".");
  // Not under a root: another folder with the same start, or a path
  // that only ends like one.
  EXPECT_EQ(paths.Relative("/srv/reds/models2/x /x/srv/reds/data/y"),
            "/srv/reds/models2/x /x/srv/reds/data/y");
  EXPECT_EQ(ServerPaths().Relative("/srv/reds/data/x"), "/srv/reds/data/x");
}

TEST(ServerPathsTest, AClientSeesAManifestWithoutTheServersFolders) {
  const ServerPaths paths({"/srv/reds/models", "/srv/reds/data", "relative/models"});
  const nlohmann::json manifest = {
      {"architecture", {{"encoder_path", "/opt/towers/clip.pt"}, {"text_vocab_path", "text_vocab.bpe"}}},
      {"training",
       {{"checkpoint_dir", "/srv/reds/data/.jobs/checkpoints/job-000001"},
        {"frozen_feature_cache_dir", "/srv/reds/cache"},
        {"init_model", "/srv/reds/models/push/1"},
        {"note", "copied from /srv/reds/data/demos and /home/alice/run"},
        {"steps", 12}}},
      {"tasks", {{{"name", "push"}, {"instructions", {"push the block to 1/2 of the way"}}}}}};
  const nlohmann::json seen = nlohmann::json::parse(paths.ClientJson(manifest.dump()));
  EXPECT_FALSE(seen["training"].contains("checkpoint_dir"));
  EXPECT_FALSE(seen["training"].contains("frozen_feature_cache_dir"));
  EXPECT_EQ(seen["training"]["init_model"], "push/1");
  EXPECT_EQ(seen["training"]["note"], "copied from demos and run");
  EXPECT_EQ(seen["training"]["steps"], 12);
  EXPECT_EQ(seen["architecture"]["encoder_path"], "clip.pt");
  EXPECT_EQ(seen["architecture"]["text_vocab_path"], "text_vocab.bpe");
  EXPECT_EQ(seen["tasks"][0]["instructions"][0], "push the block to 1/2 of the way");
  // A path key's relative path under a root as given, or elsewhere.
  EXPECT_EQ(nlohmann::json::parse(paths.ClientJson(R"({"init_model": "./relative/models/m/2"})")),
            nlohmann::json({{"init_model", "m/2"}}));
  EXPECT_EQ(nlohmann::json::parse(paths.ClientJson(R"({"init_model": "runs/m0/"})")),
            nlohmann::json({{"init_model", "m0"}}));
  // Text that is not JSON gets the status messages' rule.
  EXPECT_EQ(paths.ClientJson("not json: /srv/reds/models/m/1 /etc/x"), "not json: m/1 x");
}

TEST(LimitsTest, CountsAreResourceExhaustedAndBadValuesInvalid) {
  RequestLimits limits;
  EXPECT_EQ(limits.max_instructions, 16);
  EXPECT_EQ(limits.max_instruction_bytes, 512);
  std::vector<std::string> instructions(16, std::string(512, 'i'));
  EXPECT_TRUE(CheckInstructions(instructions, limits).ok());
  instructions.push_back("one more");
  absl::Status many = CheckInstructions(instructions, limits);
  EXPECT_EQ(many.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(many.message().find("--max_instructions"), std::string::npos) << many;
  instructions.assign(3, "ok");
  instructions[2] = std::string(1 << 20, 'x');  // the 1 MB instruction of issue 12
  absl::Status long_one = CheckInstructions(instructions, limits);
  EXPECT_EQ(long_one.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(long_one.message().find("subtask instruction 2"), std::string::npos);
  EXPECT_LT(long_one.message().size(), 400u);
  EXPECT_TRUE(CheckTaskName(std::string(kMaxTaskNameBytes, 't')).ok());
  absl::Status task = CheckTaskName(std::string(10000, 't'));
  EXPECT_EQ(task.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_LT(task.message().size(), 300u);
  EXPECT_EQ(CheckRoutingKey(std::string(kMaxRoutingKeyBytes + 1, 'k')).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(CheckCount("episodes", 65, 64, "--max_episodes").code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_TRUE(CheckCount("episodes", 64, 64, "--max_episodes").ok());
}

}  // namespace
}  // namespace reds
