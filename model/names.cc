#include "model/names.h"

#include <algorithm>
#include <optional>

#include "absl/strings/cord.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"

namespace reds {
namespace {

void SetRanges(const std::vector<std::pair<size_t, size_t>>& ranges, absl::Status* status) {
  if (ranges.empty() || status->ok()) return;
  std::string text;
  for (const auto& [begin, end] : ranges) {
    absl::StrAppend(&text, text.empty() ? "" : ",", begin, "-", end);
  }
  status->SetPayload(kQuotedValuesPayload, absl::Cord(text));
}

}  // namespace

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
  return QuotingError(absl::StatusCode::kInvalidArgument, absl::StrCat(kind, " name '"), name,
                      absl::StrCat("' is not valid: ", why));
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

absl::Status QuotingError(absl::StatusCode code, absl::string_view before,
                          absl::string_view value, absl::string_view after) {
  const std::string quoted = QuoteForMessage(value);
  absl::Status status(code, absl::StrCat(before, quoted, after));
  SetRanges({{before.size(), before.size() + quoted.size()}}, &status);
  return status;
}

std::vector<std::pair<size_t, size_t>> QuotedRanges(const absl::Status& status) {
  std::vector<std::pair<size_t, size_t>> out;
  const auto payload = status.GetPayload(kQuotedValuesPayload);
  if (!payload.has_value()) return out;
  const size_t size = status.message().size();
  for (absl::string_view part : absl::StrSplit(std::string(*payload), ',', absl::SkipEmpty())) {
    std::pair<absl::string_view, absl::string_view> ends = absl::StrSplit(part, '-');
    size_t begin = 0, end = 0;
    if (!absl::SimpleAtoi(ends.first, &begin) || !absl::SimpleAtoi(ends.second, &end)) continue;
    if (begin > end || end > size || (!out.empty() && begin < out.back().second)) continue;
    out.emplace_back(begin, end);
  }
  return out;
}

absl::Status PrefixStatus(absl::string_view prefix, const absl::Status& status) {
  if (status.ok()) return status;
  absl::Status out(status.code(), absl::StrCat(prefix, status.message()));
  std::vector<std::pair<size_t, size_t>> ranges = QuotedRanges(status);
  for (auto& [begin, end] : ranges) {
    begin += prefix.size();
    end += prefix.size();
  }
  SetRanges(ranges, &out);
  return out;
}

}  // namespace reds
