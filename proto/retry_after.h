// The retry estimate of a step refused for load (StreamError.retry_after_ms)
// carried as a payload of an absl::Status: how the server's batcher hands it
// to the stream handler, and how the client library hands it to its caller
// (reds::client::RetryAfter). One encoding for both sides of the wire field.
// Header-only, Abseil only; thread-safe (pure functions).
#ifndef REDS_PROTO_RETRY_AFTER_H_
#define REDS_PROTO_RETRY_AFTER_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/cord.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"

namespace reds {

// The payload's type URL; its value is whole milliseconds as decimal text.
inline constexpr char kRetryAfterPayload[] = "reds.v1.StreamError/retry_after_ms";

// `status` with a retry estimate of `wait`, rounded up to whole milliseconds
// (at least 1); unchanged for OK or a wait <= 0.
inline absl::Status WithRetryAfter(absl::Status status, absl::Duration wait) {
  if (status.ok() || wait <= absl::ZeroDuration()) return status;
  const int64_t ms = absl::ToInt64Milliseconds(absl::Ceil(wait, absl::Milliseconds(1)));
  status.SetPayload(kRetryAfterPayload, absl::Cord(absl::StrCat(ms)));
  return status;
}

// The retry estimate `status` carries; zero when it has none.
inline absl::Duration RetryAfter(const absl::Status& status) {
  const auto payload = status.GetPayload(kRetryAfterPayload);
  int64_t ms = 0;
  if (!payload.has_value() || !absl::SimpleAtoi(std::string(*payload), &ms) || ms <= 0) {
    return absl::ZeroDuration();
  }
  return absl::Milliseconds(ms);
}

}  // namespace reds

#endif  // REDS_PROTO_RETRY_AFTER_H_
