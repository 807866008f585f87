// The server's TLS files, checked and rotated without a restart, without
// gRPC: TlsFileWatcher reads the certificate chain, the private key and the
// client CA the operator gave, checks them (every PEM block parses, the key
// belongs to the chain's first certificate, the CA holds at least one
// certificate) and keeps a checked copy in a private folder (0700) that the
// transport reads. It then polls the operator's files; when they change and
// the new set checks, the copy is replaced, so that new connections get the
// new certificate while open ones keep theirs; a set that does not check
// (a broken file, a key written before its certificate) is logged once and
// the copy stays as it was.
//
// The copy's key and chain are separate files, each renamed into place, with
// modification times (in whole seconds) that differ from the previous copy's,
// so that a reader that compares the two files' times before and after
// reading them (gRPC's file watcher does) never takes a key and a chain of
// two different sets.
//
// Thread safety: thread-safe; the poll runs on a thread of its own.
#ifndef REDS_SERVER_TLS_FILES_H_
#define REDS_SERVER_TLS_FILES_H_

#include <cstdint>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"

namespace reds {

struct TlsFiles {
  std::string cert_chain_file;  // PEM: the server's certificate, then its chain
  std::string private_key_file;  // PEM: the certificate's private key
  std::string client_ca_file;    // PEM, optional: clients must present a certificate it signed
};

struct TlsMaterial {
  std::string cert_chain, private_key, client_ca;  // PEM text ("" client_ca: none)
};

// Reads and checks the files. NOT_FOUND / PERMISSION_DENIED from reading;
// INVALID_ARGUMENT (naming the file) for a file that does not parse, a key
// that is not the certificate's, or a CA file without a certificate.
absl::StatusOr<TlsMaterial> ReadTlsMaterial(const TlsFiles& files);

class TlsFileWatcher {
 public:
  // Reads and checks `files` (ReadTlsMaterial's errors), writes the private
  // copy under `scratch_parent` (a new folder in it; "" = $TMPDIR or /tmp)
  // and polls `files` every `interval` (> 0).
  static absl::StatusOr<std::unique_ptr<TlsFileWatcher>> Start(const TlsFiles& files, absl::Duration interval,
                                                               const std::string& scratch_parent = "");
  ~TlsFileWatcher();  // stops polling and removes the private copy

  TlsFileWatcher(const TlsFileWatcher&) = delete;
  TlsFileWatcher& operator=(const TlsFileWatcher&) = delete;

  // The private copy, for the transport to read (stable paths).
  std::string cert_chain_file() const { return dir_ + "/chain.pem"; }
  std::string private_key_file() const { return dir_ + "/key.pem"; }
  std::string client_ca_file() const;  // "" when no client CA was given

  // Checks the files now (what the poll does). OK when the copy now holds
  // their contents (changed or not); the check's error otherwise, the copy
  // left as it was.
  absl::Status CheckNow();
  // How many times the copy has been replaced since Start (0 at Start).
  int64_t reloads() const;

 private:
  TlsFileWatcher(TlsFiles files, std::string dir, absl::Duration interval)
      : files_(std::move(files)), dir_(std::move(dir)), interval_(interval) {}
  absl::Status Publish(const TlsMaterial& material) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Poll();

  const TlsFiles files_;
  const std::string dir_;
  const absl::Duration interval_;
  mutable absl::Mutex mu_;
  TlsMaterial current_ ABSL_GUARDED_BY(mu_);
  std::string last_error_ ABSL_GUARDED_BY(mu_);  // logged once per distinct error
  int64_t published_seconds_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t reloads_ ABSL_GUARDED_BY(mu_) = 0;
  absl::Notification stop_;
  std::thread poller_;
};

}  // namespace reds

#endif  // REDS_SERVER_TLS_FILES_H_
