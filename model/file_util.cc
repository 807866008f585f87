// SHA-256 digests (OpenSSL EVP) and atomic file / folder replacement.
#include "model/file_util.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>

#include <glog/logging.h>
#include <openssl/evp.h>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "model/status_macros.h"

namespace reds {
namespace {

namespace fs = std::filesystem;

struct EvpCtxDeleter {
  void operator()(EVP_MD_CTX* ctx) const { EVP_MD_CTX_free(ctx); }
};
using EvpCtx = std::unique_ptr<EVP_MD_CTX, EvpCtxDeleter>;

std::string ToHex(const unsigned char* data, unsigned int len) {
  static constexpr char kDigits[] = "0123456789abcdef";
  std::string out;
  out.reserve(2 * len);
  for (unsigned int i = 0; i < len; ++i) {
    out.push_back(kDigits[data[i] >> 4]);
    out.push_back(kDigits[data[i] & 0xf]);
  }
  return out;
}

// A random lower-case hex suffix for temporary names.
std::string RandomSuffix() {
  thread_local std::mt19937_64 rng(std::random_device{}() ^
                                   (static_cast<uint64_t>(::getpid()) << 32));
  return absl::StrFormat("%016x", rng());
}

absl::Status ErrnoStatus(const std::string& what, const std::string& path, int err) {
  std::string msg = absl::StrCat(what, " ", path, ": ", std::strerror(err));
  if (err == ENOENT) return absl::NotFoundError(msg);
  if (err == EACCES || err == EPERM) return absl::PermissionDeniedError(msg);
  // A full disk, a quota, or a file-size limit: the caller may free space and retry.
  if (err == ENOSPC || err == EDQUOT || err == EFBIG) return absl::ResourceExhaustedError(msg);
  return absl::InternalError(msg);
}

// fsyncs a folder so a rename inside it is durable. Best effort.
void SyncDir(const std::string& dir) {
  int fd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

std::string ParentOf(const std::string& path) {
  fs::path parent = fs::path(path).parent_path();
  return parent.empty() ? std::string(".") : parent.string();
}

}  // namespace

std::string Sha256Hex(const std::string& bytes) {
  EvpCtx ctx(EVP_MD_CTX_new());
  CHECK(ctx != nullptr);
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  CHECK_EQ(EVP_DigestInit_ex(ctx.get(), EVP_sha256(), nullptr), 1);
  CHECK_EQ(EVP_DigestUpdate(ctx.get(), bytes.data(), bytes.size()), 1);
  CHECK_EQ(EVP_DigestFinal_ex(ctx.get(), digest, &len), 1);
  return ToHex(digest, len);
}

absl::StatusOr<std::string> Sha256File(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    std::error_code ec;
    if (!fs::exists(path, ec)) return absl::NotFoundError(absl::StrCat("no such file: ", path));
    return absl::PermissionDeniedError(absl::StrCat("cannot open ", path));
  }
  EvpCtx ctx(EVP_MD_CTX_new());
  CHECK(ctx != nullptr);
  CHECK_EQ(EVP_DigestInit_ex(ctx.get(), EVP_sha256(), nullptr), 1);
  std::vector<char> buffer(1 << 16);
  while (in) {
    in.read(buffer.data(), static_cast<std::streamsize>(buffer.size()));
    std::streamsize n = in.gcount();
    if (n > 0) CHECK_EQ(EVP_DigestUpdate(ctx.get(), buffer.data(), static_cast<size_t>(n)), 1);
  }
  if (in.bad()) return absl::DataLossError(absl::StrCat("read error in ", path));
  unsigned char digest[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  CHECK_EQ(EVP_DigestFinal_ex(ctx.get(), digest, &len), 1);
  return ToHex(digest, len);
}

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return absl::NotFoundError(absl::StrCat("no such file: ", path));
  if (fs::is_directory(path, ec)) {
    return absl::FailedPreconditionError(absl::StrCat("is a directory: ", path));
  }
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::PermissionDeniedError(absl::StrCat("cannot open ", path));
  std::ostringstream out;
  out << in.rdbuf();
  if (in.bad()) return absl::DataLossError(absl::StrCat("read error in ", path));
  return out.str();
}

namespace {

// Writes all of `contents` to `fd`; 0 or the errno of the failed write.
int WriteAll(int fd, absl::string_view contents) {
  size_t written = 0;
  while (written < contents.size()) {
    ssize_t n = ::write(fd, contents.data() + written, contents.size() - written);
    if (n < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    written += static_cast<size_t>(n);
  }
  return 0;
}

}  // namespace

absl::Status WriteFile(const std::string& path, absl::string_view contents) {
  int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return ErrnoStatus("cannot create", path, errno);
  if (int err = WriteAll(fd, contents); err != 0) {
    ::close(fd);
    return ErrnoStatus("cannot write", path, err);
  }
  if (::close(fd) != 0) return ErrnoStatus("cannot close", path, errno);
  return absl::OkStatus();
}

absl::Status WriteFileAtomic(const std::string& path, const std::string& contents) {
  const std::string tmp = absl::StrCat(path, ".tmp-", RandomSuffix());
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) return ErrnoStatus("cannot create", tmp, errno);
  if (int err = WriteAll(fd, contents); err != 0) {
    ::close(fd);
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot write", tmp, err);
  }
  if (::fsync(fd) != 0) {
    int err = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot fsync", tmp, err);
  }
  if (::close(fd) != 0) {
    int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot close", tmp, err);
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot rename onto", path, err);
  }
  SyncDir(ParentOf(path));
  return absl::OkStatus();
}

void RemoveStaleStagingDirs(const std::string& final_dir) {
  const fs::path final_path(final_dir);
  const std::string prefix = final_path.filename().string() + ".staging-";
  const auto now = fs::file_time_type::clock::now();
  const fs::path parent = final_path.parent_path().empty() ? fs::path(".") : final_path.parent_path();
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(parent, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.compare(0, prefix.size(), prefix) != 0) continue;
    std::error_code entry_ec;
    const auto written = fs::last_write_time(entry.path(), entry_ec);
    if (entry_ec || now - written < kStaleStagingAge) continue;
    LOG(INFO) << "removing a staging folder left by an interrupted save: " << entry.path().string();
    fs::remove_all(entry.path(), entry_ec);
  }
}

absl::StatusOr<std::string> MakeStagingDir(const std::string& final_dir) {
  fs::path final_path(final_dir);
  // "a/b/" has an empty filename; strip the trailing separator.
  if (final_path.filename().empty()) final_path = final_path.parent_path();
  if (final_path.empty()) return absl::InvalidArgumentError("empty folder name");
  const std::string parent = ParentOf(final_path.string());
  std::error_code ec;
  fs::create_directories(parent, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", parent, ": ", ec.message()));
  RemoveStaleStagingDirs(final_path.string());
  for (int attempt = 0; attempt < 16; ++attempt) {
    std::string staging = absl::StrCat(final_path.string(), ".staging-", RandomSuffix());
    if (fs::create_directory(staging, ec)) return staging;
    if (ec) {
      return absl::InternalError(absl::StrCat("cannot create ", staging, ": ", ec.message()));
    }
    // Name collision (create_directory returned false without error): retry.
  }
  return absl::InternalError(absl::StrCat("cannot find a free staging name for ", final_dir));
}

absl::Status CommitStagingDir(const std::string& staging_dir, const std::string& final_dir) {
  std::error_code ec;
  if (!fs::is_directory(staging_dir, ec)) {
    return absl::NotFoundError(absl::StrCat("no staging folder ", staging_dir));
  }
  fs::path final_path(final_dir);
  if (final_path.filename().empty()) final_path = final_path.parent_path();
  const std::string target = final_path.string();
  std::string aside;
  if (fs::exists(target, ec)) {
    aside = absl::StrCat(target, ".old-", RandomSuffix());
    if (::rename(target.c_str(), aside.c_str()) != 0) {
      return ErrnoStatus("cannot move aside", target, errno);
    }
  }
  if (::rename(staging_dir.c_str(), target.c_str()) != 0) {
    int err = errno;
    if (!aside.empty() && ::rename(aside.c_str(), target.c_str()) != 0) {
      LOG(ERROR) << "could not restore " << target << " from " << aside;
    }
    return ErrnoStatus("cannot rename staging folder onto", target, err);
  }
  SyncDir(ParentOf(target));
  if (!aside.empty()) {
    fs::remove_all(aside, ec);
    if (ec) LOG(WARNING) << "could not remove old folder " << aside << ": " << ec.message();
  }
  return absl::OkStatus();
}

}  // namespace reds
