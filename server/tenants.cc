#include "server/tenants.h"

#include <algorithm>
#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/names.h"
#include "model/status_macros.h"
#include "server/auth.h"

namespace reds {
namespace {
namespace fs = std::filesystem;

// The tenants with a folder under `root`/.tenants.
void AddTenantsOnDisk(const std::string& root, std::vector<std::string>* tenants) {
  if (root.empty()) return;
  std::error_code ec;
  for (fs::directory_iterator it(fs::path(root) / kTenantsFolder, ec), end; !ec && it != end;
       it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (it->is_directory(ec) && IsSafeName(name)) tenants->push_back(name);
  }
}

}  // namespace

// Every registry loads through the one loader the server was given.
class TenantSpaces::SharedLoader : public ServableLoader {
 public:
  explicit SharedLoader(ServableLoader* target) : target_(target) {}
  absl::StatusOr<std::shared_ptr<const Servable>> Load(const std::string& model, int64_t version,
                                                       const std::string& dir) override {
    return target_->Load(model, version, dir);
  }

 private:
  ServableLoader* const target_;
};

TenantSpaces::TenantSpaces(TenantSpacesOptions options, std::unique_ptr<ServableLoader> loader)
    : options_(std::move(options)),
      loader_(std::move(loader)),
      slots_(std::make_shared<JobSlots>(options_.max_jobs)) {}

TenantSpaces::~TenantSpaces() { Stop(); }

absl::StatusOr<std::unique_ptr<TenantSpaces>> TenantSpaces::Open(
    TenantSpacesOptions options, std::unique_ptr<ServableLoader> loader,
    const std::vector<std::string>& tenants) {
  if (options.max_jobs < 1) return absl::InvalidArgumentError("max_jobs must be >= 1");
  if (options.quotas.max_sessions < 0 || options.quotas.max_queued_jobs < 0 ||
      options.quotas.max_dataset_bytes < 0) {
    return absl::InvalidArgumentError("tenant quotas must be >= 0 (0: none)");
  }
  std::unique_ptr<TenantSpaces> spaces(new TenantSpaces(std::move(options), std::move(loader)));
  std::vector<std::string> all = tenants;
  AddTenantsOnDisk(spaces->options_.registry.root, &all);
  AddTenantsOnDisk(spaces->options_.data_root, &all);
  ASSIGN_OR_RETURN(TenantSpace * fallback, spaces->Get(kDefaultTenant));
  spaces->default_ = fallback;
  std::sort(all.begin(), all.end());
  all.erase(std::unique(all.begin(), all.end()), all.end());
  for (const std::string& tenant : all) RETURN_IF_ERROR(spaces->Get(tenant).status());
  return spaces;
}

absl::StatusOr<TenantSpace*> TenantSpaces::Get(const std::string& tenant) {
  RETURN_IF_ERROR(ValidateName("tenant", tenant));
  {
    absl::MutexLock lock(&mu_);
    auto it = spaces_.find(tenant);
    if (it != spaces_.end()) return it->second.get();
  }
  // A new tenant: its space is made outside mu_ (loading its models takes
  // a while, and every call looks its space up), one opening at a time so
  // that no folder is cleaned up or resumed twice.
  absl::MutexLock opening(&open_mu_);
  {
    absl::MutexLock lock(&mu_);
    if (stopped_) return absl::UnavailableError("server is shutting down");
    auto it = spaces_.find(tenant);
    if (it != spaces_.end()) return it->second.get();
  }
  ASSIGN_OR_RETURN(std::unique_ptr<TenantSpace> space, Make(tenant));
  TenantSpace* raw = space.get();
  absl::MutexLock lock(&mu_);
  spaces_[tenant] = std::move(space);
  if (tenant != kDefaultTenant) LOG(INFO) << "tenant " << tenant << ": space opened";
  return raw;
}

absl::StatusOr<std::unique_ptr<TenantSpace>> TenantSpaces::Make(const std::string& tenant) const {
  auto space = std::make_unique<TenantSpace>();
  space->name = tenant;
  RegistryOptions registry = options_.registry;
  registry.root = TenantFolder(registry.root, tenant);
  if (tenant != kDefaultTenant) {
    // A scoring replica on a read-only repository cannot make the folder:
    // the tenant then has no model there until a publishing server makes it.
    std::error_code ec;
    fs::create_directories(registry.root, ec);
    if (ec) {
      LOG(WARNING) << "tenant " << tenant << ": cannot create its repository folder ("
                   << ec.message() << "); it has no model here until the folder appears";
      registry.root_may_be_missing = true;
    }
  }
  ASSIGN_OR_RETURN(space->registry,
                   VersionRegistry::Create(registry, std::make_unique<SharedLoader>(loader_.get())));
  RETURN_IF_ERROR(space->registry->Start());
  if (options_.data_root.empty()) return space;

  const std::string data_root = TenantFolder(options_.data_root, tenant);
  ASSIGN_OR_RETURN(space->datasets, DatasetStore::Open(data_root, options_.quotas.max_dataset_bytes));
  JobManagerOptions jobs = options_.jobs;
  jobs.dir = data_root + "/.jobs";
  jobs.slots = slots_;
  // Each manager has max_jobs executor threads, and the shared slots keep
  // all of them together at max_jobs running.
  jobs.max_jobs = options_.max_jobs;
  if (options_.quotas.max_queued_jobs > 0 && options_.quotas.max_queued_jobs < jobs.max_queued) {
    jobs.max_queued = options_.quotas.max_queued_jobs;
    jobs.max_queued_flag = "tenant quota --tenant_max_queued_jobs";
  }
  ASSIGN_OR_RETURN(space->jobs, JobManager::Create(jobs));
  LifecycleOptions lifecycle = options_.lifecycle;
  lifecycle.repository = registry.root;
  lifecycle.checkpoint_dir = jobs.dir + "/checkpoints";
  lifecycle.feature_cache_dir = TenantFolder(lifecycle.feature_cache_dir, tenant);
  space->lifecycle = std::make_unique<Lifecycle>(lifecycle, space->registry.get(),
                                                 space->datasets.get(), space->jobs.get());
  space->lifecycle->CleanUpStaging();
  space->lifecycle->ResumeInterruptedJobs();
  return space;
}

std::vector<TenantSpace*> TenantSpaces::All() const {
  absl::MutexLock lock(&mu_);
  std::vector<TenantSpace*> all;
  for (const auto& [name, space] : spaces_) all.push_back(space.get());
  return all;
}

void TenantSpaces::StopJobs() {
  for (TenantSpace* space : All()) {
    if (space->jobs != nullptr) space->jobs->Stop();
  }
}

void TenantSpaces::Stop() {
  {
    absl::MutexLock opening(&open_mu_);  // no space is being made
    absl::MutexLock lock(&mu_);
    stopped_ = true;
  }
  StopJobs();
  for (TenantSpace* space : All()) space->registry->Stop();
}

}  // namespace reds
