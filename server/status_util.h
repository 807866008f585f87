// Status helpers of the server, without gRPC: what a client is told of a
// status (ClientMessage: the server's file paths scrubbed, the size
// bounded; rpc/grpc_status.h ToGrpcStatus, the one place where absl::Status
// becomes grpc::Status, sends exactly that), and GuardedCall, which turns
// anything thrown below the services into a status. A client's
// own string quoted in a message (model/names.h QuotingError) is left as it
// was sent. ServerPaths holds the same rule for the other answers that could
// name a server folder: manifests and job documents. Thread-safe (pure
// functions; a ServerPaths is immutable).
#ifndef REDS_SERVER_STATUS_UTIL_H_
#define REDS_SERVER_STATUS_UTIL_H_

#include <cstddef>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"

namespace reds {

// The longest message a client gets (status or in-stream error), in bytes:
// far below gRPC's default 8 KiB metadata limit even once percent-encoded, so
// every client can read it and keeps its connection.
inline constexpr size_t kMaxClientMessageBytes = 2048;

// Replaces every absolute path in `message` ("/a/b/c.json") by its last
// component ("c.json"), so no server-side path reaches a client. Text inside
// `keep` (byte ranges [begin, end), ascending: quoted client values) is
// copied unchanged.
std::string ScrubPaths(const std::string& message,
                       const std::vector<std::pair<size_t, size_t>>& keep = {});

// What a client is told of `status`: its message with the server's paths
// scrubbed (its quoted client values kept), cut to kMaxClientMessageBytes.
std::string ClientMessage(const absl::Status& status);

// `work()`, with any exception it throws (LibTorch, OpenCV, the filesystem,
// std::bad_alloc) turned into INTERNAL and logged: nothing thrown below the
// services reaches a gRPC, batcher or worker thread.
absl::Status GuardedCall(const std::function<absl::Status()>& work);

// The server's own folders (its repository, data root, encoder and
// feature-cache folders) and what an answer may say of a path in them.
class ServerPaths {
 public:
  ServerPaths() = default;
  // Each root is known as given and by its absolute, normalised form (and
  // its canonical one, symbolic links resolved, where it exists).
  explicit ServerPaths(const std::vector<std::string>& roots);

  // `text` with every absolute path under a root made relative to it
  // ("<repository>/push/1" -> "push/1", a root alone -> ".").
  std::string Relative(const std::string& text) const;

  // A JSON document of the server (a version's manifest, a job's request or
  // result) as a client sees it: the run's working folders
  // (`checkpoint_dir`, `frozen_feature_cache_dir`, at any depth) left out;
  // in every other string, paths under a root made relative to it and any
  // other absolute path cut to its last component (ScrubPaths); a value of
  // a key that holds a path (`init_model`, `*_path`) that is neither is cut
  // to its last component as well. Text that is not JSON:
  // ScrubPaths(Relative(text)).
  std::string ClientJson(const std::string& json) const;

 private:
  // A whole path value as a client sees it (the path keys' rule).
  std::string ClientPath(const std::string& path) const;

  std::vector<std::string> absolute_;  // absolute forms, longest first
  std::vector<std::string> given_;     // as given (may be relative), longest first
};

}  // namespace reds

#endif  // REDS_SERVER_STATUS_UTIL_H_
