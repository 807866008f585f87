// The server's datasets: named, immutable dataset folders (the format of
// docs/DATASET_FORMAT.md) under one root, written only through uploads that
// become visible atomically, and pinned by the jobs that read them. Knows
// nothing of gRPC; the DatasetService adapter and the jobs use it.
//
//   <root>/<name>/              a committed dataset (never modified again)
//   <root>/.upload-<name>-XXXX/ an upload in progress (removed on abort and
//                               at start-up: a crash leaves nothing visible)
//   <root>/.jobs/               job records (job_manager.h), not a dataset
//
// Thread safety: thread-safe. An Upload is used by one thread at a time and
// must not outlive the store.
#ifndef REDS_SERVER_DATASET_STORE_H_
#define REDS_SERVER_DATASET_STORE_H_

#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "model/dataset.h"

namespace reds {

struct DatasetSummaryInfo {
  std::string name;
  int episodes = 0;
  int64_t steps = 0;
  std::vector<std::string> tasks;        // sorted, distinct
  std::vector<std::string> cameras;      // of the first episode
  int64_t bytes = 0;                     // files on disk
  std::map<std::string, int> sources;    // "expert" -> episodes, ...
  int frame_size = 0;                    // height of the first episode
  std::vector<std::string> used_by;      // holders of pins (job ids)
};

class DatasetStore {
 public:
  // Creates `root` if needed and removes leftover upload folders.
  // `max_bytes` > 0: a quota on what the store holds (CheckQuota).
  static absl::StatusOr<std::unique_ptr<DatasetStore>> Open(const std::string& root,
                                                            int64_t max_bytes = 0);
  ~DatasetStore();

  const std::string& root() const { return root_; }

  class Upload {
   public:
    ~Upload();  // removes the staging folder unless committed
    const std::string& name() const { return name_; }
    // Where the episodes go (a DatasetWriter folder).
    const std::string& staging_dir() const { return staging_; }
    DatasetWriter& writer() { return *writer_; }
    // Makes the dataset visible under its name, whole. INVALID_ARGUMENT if
    // it holds no episode. The upload is finished either way.
    absl::Status Commit();

   private:
    friend class DatasetStore;
    Upload(DatasetStore* store, std::string name, std::string staging,
           std::unique_ptr<DatasetWriter> writer);
    DatasetStore* const store_;
    const std::string name_;
    const std::string staging_;
    std::unique_ptr<DatasetWriter> writer_;
    bool done_ = false;
  };

  // Reserves `name` for a new dataset. INVALID_ARGUMENT for a bad name
  // (model/names.h); ALREADY_EXISTS if it exists or is being written.
  absl::StatusOr<std::unique_ptr<Upload>> BeginUpload(const std::string& name);

  // While the returned pins live, none of `names` can be deleted. NOT_FOUND
  // for a name that is not a committed dataset. `holder` (a job id) is listed
  // in DatasetSummaryInfo::used_by.
  class Pins {
   public:
    ~Pins();
    const std::vector<std::string>& names() const { return names_; }

   private:
    friend class DatasetStore;
    Pins(DatasetStore* store, std::vector<std::string> names, std::string holder)
        : store_(store), names_(std::move(names)), holder_(std::move(holder)) {}
    DatasetStore* const store_;
    const std::vector<std::string> names_;
    const std::string holder_;
  };
  absl::StatusOr<std::shared_ptr<Pins>> Pin(const std::vector<std::string>& names,
                                            const std::string& holder);

  // A fresh hidden folder under the root for transient data (e.g. the inline
  // episodes of a Relabel job); the caller removes it, start-up removes
  // leftovers.
  absl::StatusOr<std::string> MakeScratchDir();

  // The folder of a committed dataset (no check).
  std::string PathOf(const std::string& name) const;

  // Bytes of the datasets, the uploads in progress and the scratch folders
  // (not the hidden folders of others under the root: jobs, tenants).
  int64_t StoredBytes() const;
  // RESOURCE_EXHAUSTED, naming the quota, when StoredBytes() is over the
  // quota: uploads check it before every message that adds data, so one
  // message may take the store past it and the next is refused.
  absl::Status CheckQuota() const;

  std::vector<DatasetSummaryInfo> List() const;
  absl::StatusOr<DatasetSummaryInfo> Get(const std::string& name) const;  // NOT_FOUND
  // NOT_FOUND if absent; FAILED_PRECONDITION while pinned (naming the jobs).
  // The folder disappears at once (renamed aside, then removed).
  absl::Status Delete(const std::string& name);

 private:
  DatasetStore(std::string root, int64_t max_bytes) : root_(std::move(root)), max_bytes_(max_bytes) {}
  bool ExistsLocked(const std::string& name) const ABSL_SHARED_LOCKS_REQUIRED(mu_);
  absl::StatusOr<DatasetSummaryInfo> SummaryLocked(const std::string& name) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Finish(const std::string& name);
  void Unpin(const std::vector<std::string>& names, const std::string& holder);

  const std::string root_;
  const int64_t max_bytes_;
  mutable absl::Mutex mu_;
  std::set<std::string> uploading_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::multiset<std::string>> pins_ ABSL_GUARDED_BY(mu_);
  // Summaries of committed (immutable) datasets, computed once.
  mutable std::map<std::string, DatasetSummaryInfo> summaries_ ABSL_GUARDED_BY(mu_);
};

}  // namespace reds

#endif  // REDS_SERVER_DATASET_STORE_H_
