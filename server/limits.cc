#include "server/limits.h"

#include "absl/strings/str_cat.h"

namespace reds {

absl::Status CheckTaskName(absl::string_view task) {
  if (task.size() <= kMaxTaskNameBytes) return absl::OkStatus();
  return QuotingError(absl::StatusCode::kInvalidArgument, "task name '", task,
                      absl::StrCat("' is longer than ", kMaxTaskNameBytes, " characters"));
}

absl::Status CheckRoutingKey(absl::string_view key) {
  if (key.size() <= kMaxRoutingKeyBytes) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat("routing_key has ", key.size(),
                                                 " bytes, more than the limit of ",
                                                 kMaxRoutingKeyBytes));
}

absl::Status CheckCount(absl::string_view what, int64_t count, int64_t max,
                        absl::string_view flag) {
  if (count <= max) return absl::OkStatus();
  return absl::ResourceExhaustedError(absl::StrCat(count, " ", what, " in one request: the limit is ",
                                                   max, " (", flag, ")"));
}

absl::Status CheckInstructionLength(size_t index, const std::string& instruction,
                                    const RequestLimits& limits) {
  if (instruction.size() <= static_cast<size_t>(limits.max_instruction_bytes)) {
    return absl::OkStatus();
  }
  return QuotingError(absl::StatusCode::kInvalidArgument,
                      absl::StrCat("subtask instruction ", index, " '"), instruction,
                      absl::StrCat("' is longer than ", limits.max_instruction_bytes,
                                   " bytes (--max_instruction_bytes)"));
}

}  // namespace reds
