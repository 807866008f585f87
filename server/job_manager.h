// Long-running work of the server (training, relabelling) as jobs: a queue,
// a fixed number of executor threads of its own (never RPC threads),
// progress that watchers subscribe to, cancellation, and records persisted
// as one JSON file per job, written atomically on every state change and at
// most every few seconds while running. After a restart (or a crash) the
// records are read back; a job that was queued or running is FAILED ("server
// restarted before the job finished") and marked interrupted, as is a job
// that a shutdown stopped: what it would have published was written
// atomically, so no partial result is ever visible. ResumeInterrupted then
// runs such jobs again with work rebuilt from their records (a training job
// continues from its checkpoint, server/lifecycle.h). Knows nothing of gRPC
// or of the model; the work is a callback.
//
// Thread safety: thread-safe. Subscriber callbacks run with the manager's
// lock held and must not call back into it (they may start an asynchronous
// write).
#ifndef REDS_SERVER_JOB_MANAGER_H_
#define REDS_SERVER_JOB_MANAGER_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "nlohmann/json.hpp"

namespace reds {

enum class JobState { kQueued, kRunning, kSucceeded, kFailed, kCancelled };
const char* JobStateName(JobState state);  // "queued", ...
bool IsFinal(JobState state);

struct JobProgress {
  int step = 0;
  int total_steps = 0;
  double loss = 0, epic = 0, progressive = 0, contrastive = 0, failure_ranking = 0;
  double steps_per_second = 0;
  double eta_seconds = 0;
  bool validated = false;     // the last validation (below) exists
  int validated_step = 0;
  double val_epic = 0, val_precision = 0;
  int episodes_done = 0, episodes_total = 0;  // relabel jobs
};

// What a finished job produced.
struct JobOutcome {
  int64_t published_version = 0;  // train: the new version
  std::string output_dataset;     // relabel: the dataset written, if any
  nlohmann::json result;          // metrics, per-episode labels, ...
};

// What is submitted.
struct JobSpec {
  std::string kind;                    // "train" | "relabel"
  std::string model;
  std::vector<std::string> datasets;
  int64_t model_version = 0;           // relabel: the labelling version; train: base
  std::string output_dataset;
  nlohmann::json request;              // the request as submitted (for the record)
};

struct JobRecord {
  std::string id;                      // "job-000001", ...
  JobSpec spec;
  JobState state = JobState::kQueued;
  std::string error;
  int64_t created_ms = 0, started_ms = 0, finished_ms = 0;  // Unix milliseconds
  JobProgress progress;
  JobOutcome outcome;
  // The server stopped or died while the job was queued or running (it is
  // FAILED until ResumeInterrupted runs it again or gives up on it).
  bool interrupted = false;
  int restarts = 0;                    // times ResumeInterrupted ran it again
  int64_t revision = 0;                // bumped by every change
};
nlohmann::json JobRecordToJson(const JobRecord& record);
absl::StatusOr<JobRecord> JobRecordFromJson(const nlohmann::json& json);

// Handed to the work: progress reporting and the cancellation flag.
class JobContext {
 public:
  virtual ~JobContext() = default;
  virtual const std::string& job_id() const = 0;
  virtual bool cancelled() const = 0;
  // The server is shutting down: the job is being stopped to be resumed
  // after the restart (keep what lets it continue, e.g. a checkpoint).
  virtual bool shutting_down() const = 0;
  virtual void Report(const JobProgress& progress) = 0;
};

// The work of a job; runs on an executor thread. CANCELLED (when
// context.cancelled()) ends the job CANCELLED, any other error FAILED.
using JobWork = std::function<absl::StatusOr<JobOutcome>(JobContext& context)>;

// Places for running jobs, shared by several managers (one per tenant,
// server/tenants.h) so that all of them together run at most `capacity`,
// given in turn: a manager that asks while others wait joins the back of
// the line, so one manager's long queue cannot keep the places from the
// others.
class JobSlots {
 public:
  explicit JobSlots(int capacity) : free_(capacity) {}
  // A place for `waiter` now (true), or false with `waiter` in line.
  bool TryAcquire(const void* waiter);
  void Release();
  // `waiter` no longer waits (its queue is empty, or it stops).
  void Withdraw(const void* waiter);

 private:
  absl::Mutex mu_;
  int free_ ABSL_GUARDED_BY(mu_);
  std::deque<const void*> line_ ABSL_GUARDED_BY(mu_);
};

struct JobManagerOptions {
  std::string dir;                     // job records (created if needed)
  int max_jobs = 1;                    // jobs running at once
  int max_queued = 16;                 // waiting jobs before RESOURCE_EXHAUSTED
  // The flag that sets max_queued, for the refusal's message.
  std::string max_queued_flag = "--max_queued_jobs";
  // Shared with other managers: a job runs only when it gets a slot (it
  // stays QUEUED, and can be cancelled, until then). Null: max_jobs alone.
  std::shared_ptr<JobSlots> slots;
  absl::Duration persist_interval = absl::Seconds(5);  // progress writes while running
  // How many nice steps the executor threads run below the process (Linux:
  // per-thread niceness, capped at 19), so that scoring and the RPC threads
  // win the cores when a job would oversubscribe them. Threads the work
  // starts (LibTorch's OpenMP workers) inherit it. 0..19.
  int nice = 0;
};

class JobManager {
 public:
  // Reads the records in options.dir (jobs that did not finish become
  // FAILED) and starts the executor threads.
  static absl::StatusOr<std::unique_ptr<JobManager>> Create(JobManagerOptions options);
  ~JobManager();  // Stop()

  // Makes a job's work once the id it will have is known (to name the job
  // in what the work holds, e.g. dataset pins, or its checkpoint folder), or
  // refuses the request.
  using Prepare = std::function<absl::StatusOr<JobWork>(const std::string& id)>;
  // Queues a job with the work `prepare` makes for the next id and returns
  // its record (QUEUED). RESOURCE_EXHAUSTED when max_queued jobs wait;
  // UNAVAILABLE after Stop; `prepare`'s error as it is. Only a queued job
  // takes an id: after a refusal the next job gets the same one.
  // Submissions run one at a time (`prepare` runs under a lock of its own,
  // not the one that reads, cancels and watchers take). The work is
  // destroyed as soon as the job ends, releasing what it captured.
  absl::StatusOr<JobRecord> SubmitPrepared(JobSpec spec, const Prepare& prepare);
  // The same with work that needs no id.
  absl::StatusOr<JobRecord> Submit(JobSpec spec, JobWork work);

  absl::StatusOr<JobRecord> Get(const std::string& id) const;  // NOT_FOUND
  std::vector<JobRecord> List() const;                          // newest first
  // A queued job ends CANCELLED at once; a running job is asked to stop and
  // ends when its work returns. FAILED_PRECONDITION for a finished job.
  absl::StatusOr<JobRecord> Cancel(const std::string& id);

  // Calls `callback` with the record now and after every change until the
  // job ends (the last call has a final state) or Unsubscribe. Returns a
  // token for Unsubscribe; NOT_FOUND for an unknown job.
  using Subscriber = std::function<void(const JobRecord&)>;
  absl::StatusOr<int64_t> Subscribe(const std::string& id, Subscriber callback);
  // After it returns the callback is not running and never runs again.
  void Unsubscribe(int64_t token);

  // Ends the executor: queued jobs FAILED ("server shut down"), running ones
  // asked to cancel and waited for (they end FAILED "server shut down");
  // both marked interrupted. Idempotent.
  void Stop();

  // Offers each interrupted job (JobRecord::interrupted) to `rebuild`, once
  // and without the lock: a work it returns runs the job again (QUEUED, its
  // error cleared, restarts + 1, ahead of jobs submitted later); an error
  // leaves it FAILED with the reason added, no longer interrupted. A job run
  // again max_restarts times already is not offered (one that kills the
  // server would come back forever). Call once after Create, before
  // accepting requests. Returns the ids queued again.
  using Rebuild = std::function<absl::StatusOr<JobWork>(const JobRecord&)>;
  std::vector<std::string> ResumeInterrupted(const Rebuild& rebuild, int max_restarts);

 private:
  struct Job {
    JobRecord record;
    JobWork work;
    std::atomic<bool> cancel{false};
    absl::Time last_persist;
  };
  class Context;

  explicit JobManager(JobManagerOptions options) : options_(std::move(options)) {}
  absl::Status Load();
  void Loop();
  void Run(Job* job);
  void ChangedLocked(Job* job, bool persist) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void PersistLocked(const JobRecord& record) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // OK when a job can be queued now (not stopped, queue not full).
  absl::Status AcceptingLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  static int64_t NowMs();

  const JobManagerOptions options_;
  // Held by a submission for its whole run, before mu_.
  absl::Mutex submit_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  mutable absl::Mutex mu_;
  std::map<std::string, std::unique_ptr<Job>> jobs_ ABSL_GUARDED_BY(mu_);
  std::deque<Job*> queue_ ABSL_GUARDED_BY(mu_);
  int64_t next_number_ ABSL_GUARDED_BY(mu_) = 1;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  struct Subscription {
    std::string job;
    Subscriber callback;
  };
  std::map<int64_t, Subscription> subscribers_ ABSL_GUARDED_BY(mu_);
  int64_t next_token_ ABSL_GUARDED_BY(mu_) = 1;
  std::vector<std::thread> threads_;
};

}  // namespace reds

#endif  // REDS_SERVER_JOB_MANAGER_H_
