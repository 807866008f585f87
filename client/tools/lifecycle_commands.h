// The lifecycle commands of reds-client (upload, datasets, delete-dataset,
// train, jobs, watch, cancel, relabel, label, unlabel) on
// client/lifecycle_client.h. Their flags live in lifecycle_commands.cc.
#ifndef REDS_CLIENT_TOOLS_LIFECYCLE_COMMANDS_H_
#define REDS_CLIENT_TOOLS_LIFECYCLE_COMMANDS_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "client/channel.h"

namespace reds {

// What the lifecycle commands share with the rest of reds-client.
struct CliContext {
  std::string server;
  std::string model;
  int64_t version = 0;
  std::string label;
  ClientOptions options;
  bool png = false;
};

// The usage text of the lifecycle commands (part of reds-client --help).
extern const char kLifecycleUsage[];

// True if `command` is a lifecycle command.
bool IsLifecycleCommand(const std::string& command);

// Runs it; returns the exit code (0 ok, 1 RPC error, 2 usage error).
int RunLifecycleCommand(const std::string& command, const CliContext& context);

}  // namespace reds

#endif  // REDS_CLIENT_TOOLS_LIFECYCLE_COMMANDS_H_
