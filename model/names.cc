#include "model/names.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace reds {

bool IsSafeName(absl::string_view name) {
  if (name.empty() || name.size() > kMaxNameLength || name[0] == '.') return false;
  for (char c : name) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '-' || c == '.';
    if (!ok) return false;
  }
  return true;
}

absl::Status ValidateName(absl::string_view kind, absl::string_view name) {
  if (IsSafeName(name)) return absl::OkStatus();
  std::string why;
  if (name.empty()) {
    why = "it is empty";
  } else if (name.size() > kMaxNameLength) {
    why = absl::StrCat("it is longer than ", kMaxNameLength, " characters");
  } else if (name[0] == '.') {
    why = "it starts with '.'";
  } else {
    why = "use only letters, digits, '_', '-' and '.'";
  }
  return absl::InvalidArgumentError(
      absl::StrCat(kind, " name '", QuoteForMessage(name), "' is not valid: ", why));
}

std::string QuoteForMessage(absl::string_view value, size_t max_chars) {
  std::string out;
  const size_t n = std::min(value.size(), max_chars);
  for (size_t i = 0; i < n; ++i) {
    const unsigned char c = static_cast<unsigned char>(value[i]);
    if (c < 0x20 || c >= 0x7f || c == '\'' || c == '\\') {
      absl::StrAppendFormat(&out, "\\x%02x", c);
    } else {
      out.push_back(static_cast<char>(c));
    }
  }
  if (value.size() > max_chars) absl::StrAppend(&out, "... (", value.size(), " characters)");
  return out;
}

}  // namespace reds
