// Fuzz target: the access token file (server/auth.h). The input's first
// byte picks a scope to ask for and the length of a bearer header taken from
// the input's end; the rest is written as the token file. A file must either
// be refused at load (INVALID_ARGUMENT) or authorize every request with one
// of OK, UNAUTHENTICATED or PERMISSION_DENIED; an allowed caller's tenant
// is a safe name whose folder (TenantFolder) stays inside the root. No
// crash, leak or undefined behaviour. (Re-reading a changed file is tested
// in security_test, tenants in tenants_test.)
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "glog/logging.h"
#include "model/names.h"
#include "server/auth.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string path = [] {
    FLAGS_minloglevel = 3;  // every broken file is logged
    return (std::filesystem::temp_directory_path() / ("reds_fuzz_tokens_" + std::to_string(::getpid()))).string();
  }();
  if (size < 1) return 0;
  const reds::Scope needed = (data[0] & 1) ? reds::Scope::kAdmin : reds::Scope::kScore;
  const size_t header_length = std::min<size_t>(size - 1, data[0] >> 1);
  const std::string file(reinterpret_cast<const char*>(data) + 1, size - 1 - header_length);
  const std::string header(reinterpret_cast<const char*>(data) + size - header_length, header_length);
  std::ofstream(path, std::ios::binary | std::ios::trunc) << file;
  auto authorizer = reds::TokenAuthorizer::FromFile(path);
  if (!authorizer.ok()) {
    CHECK(authorizer.status().code() == absl::StatusCode::kInvalidArgument) << authorizer.status();
    return 0;
  }
  auto allowed = [](const absl::StatusOr<reds::Caller>& caller) {
    const absl::StatusCode code = caller.status().code();
    return code == absl::StatusCode::kOk || code == absl::StatusCode::kUnauthenticated ||
           code == absl::StatusCode::kPermissionDenied;
  };
  const absl::StatusOr<reds::Caller> first = (*authorizer)->Authorize(header, needed);
  CHECK(allowed(first)) << first.status();
  if (first.ok()) {
    CHECK(reds::IsSafeName(first->tenant)) << first->tenant;
    const std::string root = "/srv/reds/models";
    const std::string folder =
        std::filesystem::path(reds::TenantFolder(root, first->tenant)).lexically_normal().string();
    CHECK(folder == root || folder.rfind(root + "/.tenants/", 0) == 0) << folder;
  }
  CHECK(allowed((*authorizer)->Authorize("Bearer " + header, needed)));
  return 0;
}
