#include "server/status_util.h"

#include <cctype>

#include "absl/strings/str_cat.h"
#include "model/names.h"

namespace reds {

std::string ScrubPaths(const std::string& message,
                       const std::vector<std::pair<size_t, size_t>>& keep) {
  std::string out;
  out.reserve(message.size());
  size_t next_keep = 0;
  size_t i = 0;
  while (i < message.size()) {
    while (next_keep < keep.size() && keep[next_keep].second <= i) ++next_keep;
    if (next_keep < keep.size() && keep[next_keep].first <= i) {
      // A client's own value: as it was sent (quoted).
      const size_t end = std::min(keep[next_keep].second, message.size());
      out.append(message, i, end - i);
      i = end;
      continue;
    }
    // Text up to the next kept range is scrubbed; a path ends there at the latest.
    const size_t limit = next_keep < keep.size() ? keep[next_keep].first : message.size();
    const char c = message[i];
    const bool at_token_start =
        i == 0 || std::isspace(static_cast<unsigned char>(message[i - 1])) ||
        message[i - 1] == '\'' || message[i - 1] == '"' || message[i - 1] == '(' ||
        message[i - 1] == '=' || message[i - 1] == ':' || message[i - 1] == '[';
    if (c == '/' && at_token_start) {
      // A path runs until whitespace or a closing quote / bracket.
      size_t end = i;
      while (end < limit && !std::isspace(static_cast<unsigned char>(message[end])) &&
             message[end] != '\'' && message[end] != '"' && message[end] != ')' &&
             message[end] != ']' && message[end] != ',') {
        ++end;
      }
      std::string path = message.substr(i, end - i);
      // Keep a trailing ':' (e.g. "/x/y: error") outside the path.
      std::string suffix;
      while (!path.empty() && (path.back() == ':' || path.back() == '.' || path.back() == ';')) {
        suffix.insert(suffix.begin(), path.back());
        path.pop_back();
      }
      while (!path.empty() && path.back() == '/') path.pop_back();
      const size_t slash = path.rfind('/');
      std::string base = slash == std::string::npos ? path : path.substr(slash + 1);
      out += base.empty() ? "<path>" : base;
      out += suffix;
      i = end;
      continue;
    }
    out.push_back(c);
    ++i;
  }
  return out;
}

std::string ClientMessage(const absl::Status& status) {
  std::string message = ScrubPaths(std::string(status.message()), QuotedRanges(status));
  if (message.size() > kMaxClientMessageBytes) {
    const std::string tail = absl::StrCat("... (message cut, ", message.size(), " bytes)");
    message.resize(kMaxClientMessageBytes - tail.size());
    message += tail;
  }
  return message;
}

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(static_cast<int>(status.code())),
                      ClientMessage(status));
}

absl::StatusCode FromGrpcCode(grpc::StatusCode code) {
  return static_cast<absl::StatusCode>(static_cast<int>(code));
}

}  // namespace reds
