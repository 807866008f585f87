// Fuzz target: a model's labels.json and rollout.json in the repository
// (server/version_registry.h). Each input is written as one of them (first
// byte) beside two loadable versions, and the registry polls it and answers
// ListModels and Resolve by label. A bad file must leave the model served
// (its labels ignored, with a log line): no crash, no exception escaping.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "glog/logging.h"
#include "server/version_registry.h"

namespace {

class NullServable : public reds::Servable {};

class NullLoader : public reds::ServableLoader {
 public:
  absl::StatusOr<std::shared_ptr<const reds::Servable>> Load(const std::string&, int64_t,
                                                             const std::string&) override {
    return std::make_shared<NullServable>();
  }
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string root = [] {
    FLAGS_minloglevel = 3;  // the registry logs every bad file it skips
    const std::string r =
        std::filesystem::temp_directory_path() / ("reds_fuzz_labels_" + std::to_string(::getpid()));
    std::filesystem::remove_all(r);
    std::filesystem::create_directories(r + "/m/1");
    std::filesystem::create_directories(r + "/m/2");
    return r;
  }();
  if (size < 1) return 0;
  const bool labels = (data[0] & 1) == 0;
  std::filesystem::remove(root + "/m/labels.json");
  std::filesystem::remove(root + "/m/rollout.json");
  {
    std::ofstream out(root + (labels ? "/m/labels.json" : "/m/rollout.json"),
                      std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data) + 1, static_cast<std::streamsize>(size - 1));
  }
  reds::RegistryOptions options;
  options.root = root;
  options.policy.kind = reds::VersionPolicy::Kind::kAll;
  options.poll_interval = absl::ZeroDuration();
  auto registry = reds::VersionRegistry::Create(options, std::make_unique<NullLoader>());
  if (!registry.ok()) return 0;
  (void)(*registry)->Start();
  (void)(*registry)->ListModels();
  (void)(*registry)->Resolve("m", 0, "stable");
  (void)(*registry)->Resolve("m", 0, "canary");
  (void)(*registry)->Resolve("m", 0, "");
  return 0;
}
