// The one rule for names that become folder or file names: models, model
// labels, datasets, jobs, episodes and cameras. A safe name is 1 to
// kMaxNameLength characters of [A-Za-z0-9_.-] and does not start with '.', so
// it can never climb out of its folder ("..", "/"), hide (".x"), or carry NUL
// or control characters. Messages quote a name shortened by QuoteForMessage.
//
// Thread safety: pure functions.
#ifndef REDS_MODEL_NAMES_H_
#define REDS_MODEL_NAMES_H_

#include <cstddef>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace reds {

inline constexpr size_t kMaxNameLength = 128;

bool IsSafeName(absl::string_view name);

// OK, or INVALID_ARGUMENT "<kind> name '<quoted>' is not valid: ..." (kind
// e.g. "model", "dataset").
absl::Status ValidateName(absl::string_view kind, absl::string_view name);

// `value` for an error message: at most `max_chars` bytes (then "..." and the
// full length), non-printable bytes as \xNN.
std::string QuoteForMessage(absl::string_view value, size_t max_chars = 64);

}  // namespace reds

#endif  // REDS_MODEL_NAMES_H_
