#include "server/status_util.h"

#include <cctype>

namespace reds {

std::string ScrubPaths(const std::string& message) {
  std::string out;
  out.reserve(message.size());
  size_t i = 0;
  while (i < message.size()) {
    const char c = message[i];
    const bool at_token_start =
        i == 0 || std::isspace(static_cast<unsigned char>(message[i - 1])) ||
        message[i - 1] == '\'' || message[i - 1] == '"' || message[i - 1] == '(' ||
        message[i - 1] == '=' || message[i - 1] == ':' || message[i - 1] == '[';
    if (c == '/' && at_token_start) {
      // A path runs until whitespace or a closing quote / bracket.
      size_t end = i;
      while (end < message.size() && !std::isspace(static_cast<unsigned char>(message[end])) &&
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

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  return grpc::Status(static_cast<grpc::StatusCode>(static_cast<int>(status.code())),
                      ScrubPaths(std::string(status.message())));
}

absl::StatusCode FromGrpcCode(grpc::StatusCode code) {
  return static_cast<absl::StatusCode>(static_cast<int>(code));
}

}  // namespace reds
