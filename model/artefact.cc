#include "model/artefact.h"

#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"
#include "model/confidence.h"
#include "model/file_util.h"
#include "model/status_macros.h"

namespace reds {
namespace fs = std::filesystem;

absl::Status WriteManifestWithFiles(const ModelManifest& manifest,
                                    const std::vector<std::string>& files,
                                    const std::string& dir) {
  nlohmann::json json = ManifestToJson(manifest);
  nlohmann::json entries = nlohmann::json::object();
  for (const std::string& name : files) {
    const std::string path = (fs::path(dir) / name).string();
    std::error_code ec;
    const auto size = fs::file_size(path, ec);
    if (ec) return absl::InternalError(absl::StrCat("cannot stat model file ", name));
    ASSIGN_OR_RETURN(std::string digest, Sha256File(path));
    entries[name] = {{"bytes", size}, {"sha256", digest}};
  }
  json["files"] = entries;
  return WriteFileAtomic((fs::path(dir) / "manifest.json").string(), json.dump(2) + "\n");
}

absl::StatusOr<ModelManifest> ReadModelManifest(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return absl::NotFoundError("model folder does not exist");
  const std::string manifest_path = (fs::path(dir) / "manifest.json").string();
  if (!fs::exists(manifest_path, ec)) return absl::NotFoundError("model folder has no manifest.json");
  ASSIGN_OR_RETURN(std::string text, ReadFile(manifest_path));
  nlohmann::json json = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) return absl::DataLossError("model manifest.json is truncated or not JSON");
  ASSIGN_OR_RETURN(ModelManifest manifest, ManifestFromJson(json));
  if (!json.contains("files") || !json["files"].is_object() || json["files"].empty()) {
    return absl::InvalidArgumentError("manifest: no files listed");
  }
  for (const auto& [name, entry] : json["files"].items()) {
    const std::string path = (fs::path(dir) / name).string();
    if (!fs::exists(path, ec)) return absl::DataLossError(absl::StrCat("model file ", name, " is missing"));
    try {
      const auto size = fs::file_size(path, ec);
      if (ec || size != entry.at("bytes").get<uint64_t>()) {
        return absl::DataLossError(absl::StrCat("model file ", name, " has the wrong size (truncated?)"));
      }
      ASSIGN_OR_RETURN(std::string digest, Sha256File(path));
      if (digest != entry.at("sha256").get<std::string>()) {
        return absl::DataLossError(absl::StrCat("model file ", name, " fails its checksum"));
      }
    } catch (const nlohmann::json::exception& e) {
      return absl::InvalidArgumentError(absl::StrCat("manifest: files: ", e.what()));
    }
  }
  if (json.contains("confidence")) {
    const nlohmann::json& entry = json["confidence"];
    if (!entry.contains("file") || !entry["file"].is_string() ||
        !json["files"].contains(entry["file"].get<std::string>())) {
      return absl::InvalidArgumentError("manifest: confidence: 'file' must name a listed file");
    }
    ASSIGN_OR_RETURN(std::string bytes,
                     ReadFile((fs::path(dir) / entry["file"].get<std::string>()).string()));
    absl::StatusOr<ConfidenceModel> confidence = ConfidenceModel::Parse(entry, bytes);
    if (!confidence.ok()) return confidence.status();
    manifest.confidence = std::make_shared<const ConfidenceModel>(*std::move(confidence));
  }
  return manifest;
}

}  // namespace reds
