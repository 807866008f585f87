#include "server/tls_files.h"

#include <fcntl.h>
#include <openssl/bio.h>
#include <openssl/err.h>
#include <openssl/evp.h>
#include <openssl/pem.h>
#include <openssl/x509.h>
#include <sys/stat.h>

#include <algorithm>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "glog/logging.h"
#include "model/file_util.h"
#include "model/status_macros.h"

namespace reds {
namespace {

namespace fs = std::filesystem;

struct BioFree {
  void operator()(BIO* b) const { BIO_free(b); }
};
struct X509Free {
  void operator()(X509* x) const { X509_free(x); }
};
struct KeyFree {
  void operator()(EVP_PKEY* k) const { EVP_PKEY_free(k); }
};
using BioPtr = std::unique_ptr<BIO, BioFree>;
using X509Ptr = std::unique_ptr<X509, X509Free>;
using KeyPtr = std::unique_ptr<EVP_PKEY, KeyFree>;

BioPtr MemoryBio(const std::string& text) {
  return BioPtr(BIO_new_mem_buf(text.data(), static_cast<int>(text.size())));
}

// The certificates of a PEM text, in order; an error for a text with a
// block that does not parse or without any certificate.
absl::StatusOr<std::vector<X509Ptr>> ParseCertificates(const std::string& text, const std::string& file) {
  std::vector<X509Ptr> certs;
  BioPtr bio = MemoryBio(text);
  while (true) {
    ERR_clear_error();
    X509Ptr cert(PEM_read_bio_X509(bio.get(), nullptr, nullptr, nullptr));
    if (cert == nullptr) break;
    certs.push_back(std::move(cert));
  }
  // The loop ends at the end of the text (no start line) or at a block that
  // does not parse.
  const unsigned long error = ERR_peek_last_error();
  ERR_clear_error();
  if (error != 0 && !(ERR_GET_LIB(error) == ERR_LIB_PEM && ERR_GET_REASON(error) == PEM_R_NO_START_LINE)) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": a certificate does not parse"));
  }
  if (certs.empty()) return absl::InvalidArgumentError(absl::StrCat(file, ": no PEM certificate"));
  return certs;
}

absl::StatusOr<KeyPtr> ParsePrivateKey(const std::string& text, const std::string& file) {
  BioPtr bio = MemoryBio(text);
  ERR_clear_error();
  KeyPtr key(PEM_read_bio_PrivateKey(bio.get(), nullptr, nullptr, nullptr));
  ERR_clear_error();
  if (key == nullptr) return absl::InvalidArgumentError(absl::StrCat(file, ": no PEM private key"));
  return key;
}

int64_t NowSeconds() { return absl::ToUnixSeconds(absl::Now()); }

// Writes `contents` to `path` through a temporary file renamed into place,
// with modification time `seconds`.
absl::Status WriteWithTime(const std::string& path, const std::string& contents, int64_t seconds) {
  const std::string tmp = path + ".tmp";
  RETURN_IF_ERROR(WriteFile(tmp, contents));
  ::chmod(tmp.c_str(), 0600);
  const struct timespec times[2] = {{static_cast<time_t>(seconds), 0}, {static_cast<time_t>(seconds), 0}};
  if (::utimensat(AT_FDCWD, tmp.c_str(), times, 0) != 0) {
    return absl::InternalError(absl::StrCat("cannot set the time of ", tmp));
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot rename ", tmp, ": ", ec.message()));
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<TlsMaterial> ReadTlsMaterial(const TlsFiles& files) {
  TlsMaterial m;
  ASSIGN_OR_RETURN(m.cert_chain, ReadFile(files.cert_chain_file));
  ASSIGN_OR_RETURN(m.private_key, ReadFile(files.private_key_file));
  if (!files.client_ca_file.empty()) {
    ASSIGN_OR_RETURN(m.client_ca, ReadFile(files.client_ca_file));
  }
  ASSIGN_OR_RETURN(std::vector<X509Ptr> chain, ParseCertificates(m.cert_chain, files.cert_chain_file));
  ASSIGN_OR_RETURN(KeyPtr key, ParsePrivateKey(m.private_key, files.private_key_file));
  ERR_clear_error();
  const bool matches = X509_check_private_key(chain.front().get(), key.get()) == 1;
  ERR_clear_error();
  if (!matches) {
    return absl::InvalidArgumentError(absl::StrCat(files.private_key_file, " is not the key of the certificate in ",
                                                   files.cert_chain_file));
  }
  if (!files.client_ca_file.empty()) {
    RETURN_IF_ERROR(ParseCertificates(m.client_ca, files.client_ca_file).status());
  }
  return m;
}

absl::StatusOr<std::unique_ptr<TlsFileWatcher>> TlsFileWatcher::Start(const TlsFiles& files,
                                                                       absl::Duration interval,
                                                                       const std::string& scratch_parent) {
  if (interval <= absl::ZeroDuration()) return absl::InvalidArgumentError("the TLS reload interval must be > 0");
  ASSIGN_OR_RETURN(TlsMaterial material, ReadTlsMaterial(files));
  std::string parent = scratch_parent;
  if (parent.empty()) {
    const char* tmp = std::getenv("TMPDIR");
    parent = tmp != nullptr && *tmp != '\0' ? tmp : "/tmp";
  }
  std::string pattern = parent + "/reds-tls-XXXXXX";  // mkdtemp: mode 0700
  if (::mkdtemp(pattern.data()) == nullptr) {
    return absl::InternalError(absl::StrCat("cannot make a private folder in ", parent));
  }
  std::unique_ptr<TlsFileWatcher> watcher(new TlsFileWatcher(files, pattern, interval));
  {
    absl::MutexLock lock(&watcher->mu_);
    RETURN_IF_ERROR(watcher->Publish(material));
    watcher->reloads_ = 0;
  }
  watcher->poller_ = std::thread([w = watcher.get()] { w->Poll(); });
  return watcher;
}

TlsFileWatcher::~TlsFileWatcher() {
  stop_.Notify();
  if (poller_.joinable()) poller_.join();
  std::error_code ec;
  fs::remove_all(dir_, ec);
}

std::string TlsFileWatcher::client_ca_file() const {
  return files_.client_ca_file.empty() ? "" : dir_ + "/client_ca.pem";
}

int64_t TlsFileWatcher::reloads() const {
  absl::MutexLock lock(&mu_);
  return reloads_;
}

absl::Status TlsFileWatcher::Publish(const TlsMaterial& material) {
  // A time in whole seconds after the previous copy's: a reader comparing
  // the files' times around its read sees any replacement it overlapped.
  const int64_t seconds = std::max(NowSeconds(), published_seconds_ + 1);
  RETURN_IF_ERROR(WriteWithTime(private_key_file(), material.private_key, seconds));
  RETURN_IF_ERROR(WriteWithTime(cert_chain_file(), material.cert_chain, seconds));
  if (!files_.client_ca_file.empty()) RETURN_IF_ERROR(WriteWithTime(client_ca_file(), material.client_ca, seconds));
  published_seconds_ = seconds;
  current_ = material;
  ++reloads_;
  return absl::OkStatus();
}

absl::Status TlsFileWatcher::CheckNow() {
  absl::StatusOr<TlsMaterial> material = ReadTlsMaterial(files_);
  absl::MutexLock lock(&mu_);
  if (!material.ok()) {
    const std::string error(material.status().message());
    if (error != last_error_) {
      LOG(WARNING) << "TLS files changed but do not check, keeping the previous certificate: " << error;
      last_error_ = error;
    }
    return material.status();
  }
  last_error_.clear();
  if (material->cert_chain == current_.cert_chain && material->private_key == current_.private_key &&
      material->client_ca == current_.client_ca) {
    return absl::OkStatus();
  }
  RETURN_IF_ERROR(Publish(*material));
  LOG(INFO) << "TLS files re-read: new connections get the new certificate"
            << (files_.client_ca_file.empty() ? "" : " and client CA");
  return absl::OkStatus();
}

void TlsFileWatcher::Poll() {
  while (!stop_.WaitForNotificationWithTimeout(interval_)) CheckNow().IgnoreError();
}

}  // namespace reds
