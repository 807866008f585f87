#include "sim/internal/mujoco_util.h"

#include <cstring>
#include <filesystem>
#include <mutex>
#include <system_error>

#include <glog/logging.h>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace reds {
namespace {

thread_local std::string* tls_message = nullptr;

void Record(const char* kind, const char* msg) {
  if (tls_message == nullptr) tls_message = new std::string();
  if (tls_message->empty()) *tls_message = absl::StrCat(kind, ": ", msg);
}

void OnError(const char* msg) {
  LOG(ERROR) << "MuJoCo error: " << msg;
  Record("MuJoCo error", msg);
}

void OnWarning(const char* msg) {
  LOG(WARNING) << "MuJoCo warning: " << msg;
  Record("MuJoCo warning", msg);
}

void DeleteModel(const mjModel* m) { mj_deleteModel(const_cast<mjModel*>(m)); }

std::string CleanMessage(const char* error) {
  std::string message(error);
  while (!message.empty() && (message.back() == '\n' || message.back() == ' ')) message.pop_back();
  for (char& c : message) {
    if (c == '\n') c = ' ';
  }
  return message;
}

}  // namespace

void InstallMujocoHandlers() {
  static std::once_flag once;
  std::call_once(once, [] {
    mju_user_error = &OnError;
    mju_user_warning = &OnWarning;
  });
}

std::string TakeMujocoMessage() {
  if (tls_message == nullptr || tls_message->empty()) return "";
  std::string message = std::move(*tls_message);
  tls_message->clear();
  return message;
}

absl::StatusOr<ModelPtr> LoadModelFromXmlString(const std::string& xml) {
  InstallMujocoHandlers();
  // mjVFS holds 2000 file names of 1000 bytes: keep it off the stack.
  auto vfs = std::make_unique<mjVFS>();
  mj_defaultVFS(vfs.get());
  const char* kName = "scene.xml";
  if (mj_makeEmptyFileVFS(vfs.get(), kName, static_cast<int>(xml.size())) != 0) {
    return absl::InternalError("MuJoCo VFS: cannot create the scene file");
  }
  int index = mj_findFileVFS(vfs.get(), kName);
  std::memcpy(vfs->filedata[index], xml.data(), xml.size());
  char error[1024] = {0};
  TakeMujocoMessage();
  mjModel* model = mj_loadXML(kName, vfs.get(), error, sizeof(error));
  mj_deleteVFS(vfs.get());
  if (model == nullptr) {
    std::string extra = TakeMujocoMessage();
    return absl::InvalidArgumentError(
        absl::StrCat("MuJoCo cannot compile the scene: ", CleanMessage(error),
                     extra.empty() ? "" : absl::StrCat(" (", extra, ")")));
  }
  return ModelPtr(model, &DeleteModel);
}

absl::StatusOr<ModelPtr> LoadModelFromFile(const std::string& path) {
  InstallMujocoHandlers();
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    return absl::NotFoundError(absl::StrCat("scene file not found: ", path));
  }
  char error[1024] = {0};
  TakeMujocoMessage();
  mjModel* model = mj_loadXML(path.c_str(), nullptr, error, sizeof(error));
  if (model == nullptr) {
    std::string extra = TakeMujocoMessage();
    return absl::InvalidArgumentError(
        absl::StrCat("MuJoCo cannot compile ", path, ": ", CleanMessage(error),
                     extra.empty() ? "" : absl::StrCat(" (", extra, ")")));
  }
  return ModelPtr(model, &DeleteModel);
}

}  // namespace reds
