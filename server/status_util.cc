#include "server/status_util.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <system_error>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "glog/logging.h"
#include "model/names.h"
#include "nlohmann/json.hpp"

namespace reds {
namespace {

namespace fs = std::filesystem;

// Keys of the run's working folders, never shown (server/status_util.h).
constexpr const char* kWorkingFolderKeys[] = {"checkpoint_dir", "frozen_feature_cache_dir"};

// A character that continues a file name, or a path.
bool NameChar(char c) {
  return std::isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '-' || c == '.';
}
bool PathChar(char c) { return NameChar(c) || c == '/'; }

// Whether the name that ends before text[at] ends there: "models" in
// "models", "models: x" or "models." at the end of a sentence, not in
// "models2" or "models.staging".
bool NameEndsAt(const std::string& text, size_t at) {
  if (at >= text.size()) return true;
  const char c = text[at];
  if (c == '.') return at + 1 >= text.size() || !PathChar(text[at + 1]);
  return !NameChar(c);
}

// A path without its trailing separators ("/" stays "/").
std::string WithoutTrailingSlash(std::string path) {
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  return path;
}

void SortLongestFirst(std::vector<std::string>* paths) {
  std::sort(paths->begin(), paths->end(), [](const std::string& a, const std::string& b) {
    return a.size() != b.size() ? a.size() > b.size() : a < b;
  });
  paths->erase(std::unique(paths->begin(), paths->end()), paths->end());
}

bool IsPathKey(const std::string& key) {
  return key == "init_model" || absl::EndsWith(key, "_path");
}

}  // namespace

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

absl::Status GuardedCall(const std::function<absl::Status()>& work) {
  try {
    return work();
  } catch (const std::exception& e) {
    LOG(ERROR) << "unexpected exception at the service boundary: " << e.what();
    return absl::InternalError(absl::StrCat("internal error: ", e.what()));
  } catch (...) {
    LOG(ERROR) << "unexpected exception at the service boundary";
    return absl::InternalError("internal error");
  }
}

ServerPaths::ServerPaths(const std::vector<std::string>& roots) {
  for (const std::string& root : roots) {
    if (root.empty()) continue;
    const std::string given = WithoutTrailingSlash(fs::path(root).lexically_normal().string());
    if (given != "." && given != "/") given_.push_back(given);
    std::error_code ec;
    const fs::path absolute = fs::absolute(root, ec);
    if (ec) continue;
    std::vector<std::string> forms = {WithoutTrailingSlash(absolute.lexically_normal().string())};
    const fs::path canonical = fs::weakly_canonical(absolute, ec);
    if (!ec) forms.push_back(WithoutTrailingSlash(canonical.lexically_normal().string()));
    for (const std::string& form : forms) {
      if (form != "/") absolute_.push_back(form);
    }
  }
  SortLongestFirst(&absolute_);
  SortLongestFirst(&given_);
}

std::string ServerPaths::Relative(const std::string& text) const {
  if (absolute_.empty()) return text;
  std::string out;
  out.reserve(text.size());
  size_t i = 0;
  while (i < text.size()) {
    bool matched = false;
    if (text[i] == '/' && (i == 0 || !PathChar(text[i - 1]))) {
      for (const std::string& root : absolute_) {
        if (text.compare(i, root.size(), root) != 0) continue;
        const size_t end = i + root.size();
        if (end < text.size() && text[end] == '/') {
          // Under the root: what follows, relative to it.
          i = end + 1;
          if (i >= text.size() || !PathChar(text[i])) out += '.';
          matched = true;
          break;
        }
        if (NameEndsAt(text, end)) {
          out += '.';
          i = end;
          matched = true;
          break;
        }
      }
    }
    if (!matched) out.push_back(text[i++]);
  }
  return out;
}

std::string ServerPaths::ClientPath(const std::string& path) const {
  if (path.empty()) return path;
  const std::string normal = WithoutTrailingSlash(fs::path(path).lexically_normal().string());
  for (const std::vector<std::string>* roots : {&absolute_, &given_}) {
    for (const std::string& root : *roots) {
      if (normal == root) return ".";
      if (normal.size() > root.size() + 1 && normal.compare(0, root.size(), root) == 0 &&
          normal[root.size()] == '/') {
        return normal.substr(root.size() + 1);
      }
    }
  }
  const std::string name = fs::path(normal).filename().string();
  return name.empty() ? std::string("<path>") : name;
}

std::string ServerPaths::ClientJson(const std::string& json) const {
  nlohmann::json document = nlohmann::json::parse(json, nullptr, /*allow_exceptions=*/false);
  if (document.is_discarded()) return ScrubPaths(Relative(json));
  struct Walker {
    const ServerPaths& paths;
    void Walk(nlohmann::json& value, const std::string& key) const {
      if (value.is_object()) {
        for (const char* folder : kWorkingFolderKeys) value.erase(folder);
        for (auto it = value.begin(); it != value.end(); ++it) Walk(it.value(), it.key());
      } else if (value.is_array()) {
        for (nlohmann::json& element : value) Walk(element, key);
      } else if (value.is_string()) {
        const std::string& text = value.get_ref<const std::string&>();
        value = IsPathKey(key) ? paths.ClientPath(text) : ScrubPaths(paths.Relative(text));
      }
    }
  };
  Walker{*this}.Walk(document, "");
  return document.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace reds
