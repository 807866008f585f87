// Model artefacts on disk: a folder holding manifest.json (the manifest of
// manifest.h plus the size and SHA-256 of every other file) and weights.pt.
// Written atomically (staged beside the target, then renamed); verified on
// load. The format is specified in docs/MODEL_FORMAT.md. Thread-safe (no
// shared state).
#ifndef REDS_MODEL_ARTEFACT_H_
#define REDS_MODEL_ARTEFACT_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/manifest.h"

namespace reds {

// Reads and validates manifest.json and checks every file's checksum.
// NOT_FOUND, DATA_LOSS (checksum / truncated / unparsable), FAILED_PRECONDITION
// (format version) or INVALID_ARGUMENT (bad field).
absl::StatusOr<ModelManifest> ReadModelManifest(const std::string& dir);

// Writes a freshly initialised (untrained) model with the given manifest
// (architecture and tasks; thresholds may be empty) to `dir`. Deterministic
// for a seed. For tests, benchmarks and as the start of training.
absl::Status WriteInitialModel(const ModelManifest& manifest, uint64_t seed,
                               const std::string& dir);

// Writes manifest.json into a fully populated (staging) folder, recording the
// size and SHA-256 of each of `files` (names relative to `dir`).
absl::Status WriteManifestWithFiles(const ModelManifest& manifest,
                                    const std::vector<std::string>& files,
                                    const std::string& dir);

}  // namespace reds

#endif  // REDS_MODEL_ARTEFACT_H_
