// The bounds on what one request may ask for, in one place (docs/SERVER.md,
// "Limits"). Names of models, labels, datasets, jobs, episodes and cameras
// follow model/names.h (1 to kMaxNameLength characters of [A-Za-z0-9_.-]);
// the rest is here: task names, subtask instructions, routing keys, and
// episodes and steps per unary call. Counts over a limit are
// RESOURCE_EXHAUSTED, values that break a rule INVALID_ARGUMENT; messages
// quote request values shortened (QuoteForMessage) and a client never gets
// more than kMaxClientMessageBytes (server/status_util.h).
//
// Thread safety: pure functions; RequestLimits is a plain options struct.
#ifndef REDS_SERVER_LIMITS_H_
#define REDS_SERVER_LIMITS_H_

#include <cstddef>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "model/names.h"

namespace reds {

// The limits that are flags of reds-server (server/main.cc).
struct RequestLimits {
  int max_instructions = 16;          // TaskSpec.instructions per request (--max_instructions)
  int max_instruction_bytes = 512;    // bytes of one instruction (--max_instruction_bytes)
  int max_episodes = 64;              // ScoreEpisode episodes per call (--max_episodes)
  int64_t max_unary_steps = 16384;    // ScoreEpisode steps per call, all episodes; also the
                                      // candidate steps of a CandidatesRequest (--max_unary_steps)
  int max_candidates = 256;           // CandidatesRequest candidates per request (--max_candidates)
};

// Fixed limits.
inline constexpr size_t kMaxTaskNameBytes = kMaxNameLength;  // TaskSpec.task, EpisodeHeader.task
inline constexpr size_t kMaxRoutingKeyBytes = 128;            // SessionStart.routing_key
inline constexpr int kMaxEpisodeBatch = 1024;                 // ScoreEpisodeRequest.batch_size

// INVALID_ARGUMENT for a task name over kMaxTaskNameBytes (quoted, shortened).
absl::Status CheckTaskName(absl::string_view task);

// INVALID_ARGUMENT for a routing key over kMaxRoutingKeyBytes.
absl::Status CheckRoutingKey(absl::string_view key);

// RESOURCE_EXHAUSTED "<count> <what> in one request: the limit is <max>
// (<flag>)" when count > max.
absl::Status CheckCount(absl::string_view what, int64_t count, int64_t max, absl::string_view flag);

// Instructions: RESOURCE_EXHAUSTED for more than max_instructions,
// INVALID_ARGUMENT for one longer than max_instruction_bytes (named by index,
// its start quoted). `Container` holds std::string (a vector or a protobuf
// repeated field); the count is checked before any instruction is read.
absl::Status CheckInstructionLength(size_t index, const std::string& instruction,
                                    const RequestLimits& limits);
template <typename Container>
absl::Status CheckInstructions(const Container& instructions, const RequestLimits& limits) {
  absl::Status count = CheckCount("subtask instructions", static_cast<int64_t>(instructions.size()),
                                  limits.max_instructions, "--max_instructions");
  if (!count.ok()) return count;
  size_t index = 0;
  for (const std::string& instruction : instructions) {
    absl::Status length = CheckInstructionLength(index++, instruction, limits);
    if (!length.ok()) return length;
  }
  return absl::OkStatus();
}

}  // namespace reds

#endif  // REDS_SERVER_LIMITS_H_
