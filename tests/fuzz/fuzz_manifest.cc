// Fuzz target: model artefact manifests (model/artefact.h). The input is
// written as manifest.json of a version folder beside a small weights.pt,
// and read back with ReadModelManifest (JSON parsing, schema and range
// checks, the file list with sizes and SHA-256, and the confidence entry,
// whose data file a manifest may point at weights.pt: 16 bytes, 4 floats).
// Any input must give a manifest or a status.
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "model/artefact.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  static const std::string dir = [] {
    const std::string d = std::filesystem::temp_directory_path() /
                          ("reds_fuzz_manifest_" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    std::ofstream(d + "/weights.pt") << "sixteen bytes...";  // also 4 float32 values
    return d;
  }();
  {
    std::ofstream out(dir + "/manifest.json", std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  }
  (void)reds::ReadModelManifest(dir);
  return 0;
}
