// Tenants of a shared server: every tenant has a space of its own - its
// models (versions, labels, audit logs), datasets and jobs - in folders of
// its own, so that names are per tenant (two tenants may both have a model
// "push") and ownership is where the files are, the same for every replica
// on the repository:
//
//   default tenant   <repository>/<model>/...   <data_root>/<dataset>, .jobs/
//   tenant T         <repository>/.tenants/T/<model>/...
//                    <data_root>/.tenants/T/<dataset>, .tenants/T/.jobs/
//
// The default tenant's folders are the repository and data root themselves,
// so a repository made before tenants belongs to it, and a server without
// tenants in its token file works as it always has. A call reaches only the
// space of its caller's tenant (server/rpc/call.h), so another tenant's
// objects do not exist for it (NOT_FOUND, empty lists). Spaces are made when
// first asked for (a tenant added to the token file later) and, at start,
// for every tenant on disk or in the token file, so that jobs a restart
// interrupted resume. Knows nothing of gRPC.
//
// Quotas (TenantQuotas) hold for every tenant alike, besides the server's
// own limits: open Score sessions (SessionManager groups), queued jobs (each
// space's JobManager) and stored dataset bytes (each space's DatasetStore).
// Jobs of all tenants share the server's --max_jobs places (JobSlots).
//
// Thread safety: thread-safe; a space, once made, lives as long as the
// TenantSpaces.
#ifndef REDS_SERVER_TENANTS_H_
#define REDS_SERVER_TENANTS_H_

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/dataset_store.h"
#include "server/job_manager.h"
#include "server/lifecycle.h"
#include "server/version_registry.h"

namespace reds {

// Per tenant; 0 = none beyond the server's own limits.
struct TenantQuotas {
  int max_sessions = 0;           // open Score streams (--tenant_max_sessions)
  int max_queued_jobs = 0;        // waiting jobs (--tenant_max_queued_jobs)
  int64_t max_dataset_bytes = 0;  // stored datasets (--tenant_max_dataset_bytes)
};

struct TenantSpace {
  std::string name;
  std::unique_ptr<VersionRegistry> registry;
  // Null on a server without a data root (the lifecycle is off).
  std::unique_ptr<DatasetStore> datasets;
  std::unique_ptr<JobManager> jobs;
  std::unique_ptr<Lifecycle> lifecycle;
  // Score session ids (and the canary routing of sessions without a key)
  // count per tenant: an id says nothing of other tenants' traffic.
  std::atomic<uint64_t> next_session_id{1};
};

struct TenantSpacesOptions {
  RegistryOptions registry;         // root: the repository
  std::string data_root;            // empty: no lifecycle
  JobManagerOptions jobs;           // dir is set per tenant
  LifecycleOptions lifecycle;       // repository, checkpoint_dir set per tenant
  TenantQuotas quotas;
  int max_jobs = 1;                 // jobs running at once, all tenants together
};

class TenantSpaces {
 public:
  // Opens the default tenant's space and those of `tenants` and of every
  // tenant folder on disk. Errors as VersionRegistry::Create / Start,
  // DatasetStore::Open, JobManager::Create.
  static absl::StatusOr<std::unique_ptr<TenantSpaces>> Open(
      TenantSpacesOptions options, std::unique_ptr<ServableLoader> loader,
      const std::vector<std::string>& tenants);
  ~TenantSpaces();  // Stop()

  // The tenant's space, made (folders, registry, lifecycle) if it is new.
  // INVALID_ARGUMENT for a name that is not safe (model/names.h);
  // UNAVAILABLE for a new tenant after Stop.
  absl::StatusOr<TenantSpace*> Get(const std::string& tenant);
  TenantSpace& default_space() { return *default_; }
  std::vector<TenantSpace*> All() const;  // by name
  const TenantQuotas& quotas() const { return options_.quotas; }

  void StopJobs();  // every space's JobManager::Stop
  // No new space from now on; StopJobs, then every registry's Stop.
  // Idempotent.
  void Stop();

 private:
  class SharedLoader;
  TenantSpaces(TenantSpacesOptions options, std::unique_ptr<ServableLoader> loader);
  absl::StatusOr<std::unique_ptr<TenantSpace>> Make(const std::string& tenant) const;

  const TenantSpacesOptions options_;
  const std::unique_ptr<ServableLoader> loader_;
  const std::shared_ptr<JobSlots> slots_;
  absl::Mutex open_mu_ ABSL_ACQUIRED_BEFORE(mu_);  // held while a space is made
  mutable absl::Mutex mu_;
  std::map<std::string, std::unique_ptr<TenantSpace>> spaces_ ABSL_GUARDED_BY(mu_);
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  TenantSpace* default_ = nullptr;  // set once in Open
};

}  // namespace reds

#endif  // REDS_SERVER_TENANTS_H_
