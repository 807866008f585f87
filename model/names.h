// The one rule for names that become folder or file names: models, model
// labels, datasets, jobs, episodes and cameras. A safe name is 1 to
// kMaxNameLength characters of [A-Za-z0-9_.-] and does not start with '.', so
// it can never climb out of its folder ("..", "/"), hide (".x"), or carry NUL
// or control characters.
//
// And the one way to echo a client's string in an error message: quoted by
// QuoteForMessage (at most kMaxQuotedChars, non-printable bytes escaped), and,
// where the string may look like a path, through QuotingError, which records
// where the quoted value sits in the message so that the server's path
// scrubber (server/status_util.h) leaves the client's own string alone.
//
// Thread safety: pure functions.
#ifndef REDS_MODEL_NAMES_H_
#define REDS_MODEL_NAMES_H_

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace reds {

inline constexpr size_t kMaxNameLength = 128;
// Longest part of a client's string that an error message repeats.
inline constexpr size_t kMaxQuotedChars = 128;

bool IsSafeName(absl::string_view name);

// OK, or INVALID_ARGUMENT "<kind> name '<quoted>' is not valid: ..." (kind
// e.g. "model", "dataset"); the quoted name is marked as by QuotingError.
absl::Status ValidateName(absl::string_view kind, absl::string_view name);

// `value` for an error message: at most `max_chars` bytes (then "..." and the
// full length), non-printable bytes, '\'' and '\\' as \xNN (so a quoted value
// never closes its quotes).
std::string QuoteForMessage(absl::string_view value, size_t max_chars = kMaxQuotedChars);

// Status `code` with the message before + QuoteForMessage(value) + after, the
// quoted part recorded in the payload kQuotedValuesPayload.
absl::Status QuotingError(absl::StatusCode code, absl::string_view before,
                          absl::string_view value, absl::string_view after);

// The byte ranges [begin, end) of status.message() that quote a client's
// value (QuotingError), in order; empty if none.
std::vector<std::pair<size_t, size_t>> QuotedRanges(const absl::Status& status);

// `status` with `prefix` in front of its message, its quoted ranges kept.
absl::Status PrefixStatus(absl::string_view prefix, const absl::Status& status);

inline constexpr char kQuotedValuesPayload[] = "reds/quoted-request-values";

}  // namespace reds

#endif  // REDS_MODEL_NAMES_H_
