// MuJoCo plumbing for the task suite: error handlers that never exit the
// process, and model loading from MJCF strings (through a VFS) or files.
// Thread-safe: errors are recorded per thread.
#ifndef REDS_SIM_INTERNAL_MUJOCO_UTIL_H_
#define REDS_SIM_INTERNAL_MUJOCO_UTIL_H_

#include <memory>
#include <string>

#include <mujoco/mujoco.h>

#include "absl/status/statusor.h"

namespace reds {

// Installs mju_user_error / mju_user_warning (once per process). Errors and
// warnings are recorded in a thread-local slot instead of exiting.
void InstallMujocoHandlers();
// The error or warning MuJoCo reported on this thread since the last call
// (empty if none), and clears it.
std::string TakeMujocoMessage();

using ModelPtr = std::shared_ptr<const mjModel>;
// Compiles MJCF text. INVALID_ARGUMENT with MuJoCo's message on failure.
absl::StatusOr<ModelPtr> LoadModelFromXmlString(const std::string& xml);
// NOT_FOUND if `path` does not exist; INVALID_ARGUMENT with MuJoCo's message
// if it does not compile.
absl::StatusOr<ModelPtr> LoadModelFromFile(const std::string& path);

}  // namespace reds

#endif  // REDS_SIM_INTERNAL_MUJOCO_UTIL_H_
