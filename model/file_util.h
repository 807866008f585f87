// File helpers shared by datasets and model artefacts: SHA-256 digests and
// atomic writes (write aside, fsync, rename). Thread-safe.
#ifndef REDS_MODEL_FILE_UTIL_H_
#define REDS_MODEL_FILE_UTIL_H_

#include <chrono>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace reds {

// Lower-case hex SHA-256 of a byte string / of a file's contents
// (NOT_FOUND if the file does not exist).
std::string Sha256Hex(const std::string& bytes);
absl::StatusOr<std::string> Sha256File(const std::string& path);

absl::StatusOr<std::string> ReadFile(const std::string& path);
// Writes `contents` to `path` (created or truncated; not atomic, not
// fsynced: for files inside a staging folder that is committed as a whole).
// Errors name the path and map errno like WriteFileAtomic's.
absl::Status WriteFile(const std::string& path, absl::string_view contents);
// Writes `path.tmp-<random>`, fsyncs it and renames it over `path`. A full
// disk (ENOSPC, EDQUOT, EFBIG) is RESOURCE_EXHAUSTED; ENOENT NOT_FOUND;
// EACCES/EPERM PERMISSION_DENIED; other errors INTERNAL.
absl::Status WriteFileAtomic(const std::string& path, const std::string& contents);

// Creates a fresh empty folder next to `final_dir` (same parent, so rename is
// atomic) and returns its path. First removes that folder's staging folders
// older than kStaleStagingAge (left by a save that was killed; a save takes
// seconds, so none of them can still be in use). A `<final>.old-*` folder,
// left by a kill between the two renames of CommitStagingDir, holds the
// previous complete version and is never removed here.
inline constexpr std::chrono::hours kStaleStagingAge{24};
absl::StatusOr<std::string> MakeStagingDir(const std::string& final_dir);
// The staging-folder clean-up of MakeStagingDir alone. Best effort.
void RemoveStaleStagingDirs(const std::string& final_dir);
// Moves a fully written staging folder to `final_dir`. If `final_dir` exists
// it is renamed aside first and removed after the swap, so at every moment
// one complete version is in place.
absl::Status CommitStagingDir(const std::string& staging_dir, const std::string& final_dir);

}  // namespace reds

#endif  // REDS_MODEL_FILE_UTIL_H_
