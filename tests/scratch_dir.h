// Temporary folders for tests that are removed when the test binary exits
// normally (set REDS_KEEP_TEST_DIRS=1 to keep them for a look). Each call
// gives a fresh, empty folder under ::testing::TempDir() named after `name`,
// the process and a counter. A test binary that crashes leaves its folders.
// Header-only; not thread-safe (tests call it from the main thread).
#ifndef REDS_TESTS_SCRATCH_DIR_H_
#define REDS_TESTS_SCRATCH_DIR_H_

#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <random>
#include <string>
#include <system_error>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"

namespace reds {
namespace testing_dirs {

// Removes the folders it holds when destroyed (at exit, as a static).
class ScratchDirs {
 public:
  ~ScratchDirs() {
    const char* keep = std::getenv("REDS_KEEP_TEST_DIRS");
    if (keep != nullptr && std::string(keep) == "1") return;
    for (const std::string& dir : dirs_) {
      std::error_code ec;
      std::filesystem::remove_all(dir, ec);
    }
  }
  void Add(std::string dir) { dirs_.push_back(std::move(dir)); }

 private:
  std::vector<std::string> dirs_;
};

inline std::string ScratchDir(const std::string& name) {
  static ScratchDirs dirs;
  static int counter = 0;
  static const uint64_t salt = std::random_device{}();
  const std::filesystem::path dir =
      std::filesystem::path(::testing::TempDir()) /
      absl::StrCat("reds_test_", name, "_", ::getpid(), "_", salt % 100000, "_", counter++);
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  dirs.Add(dir.string());
  return dir.string();
}

}  // namespace testing_dirs
}  // namespace reds

#endif  // REDS_TESTS_SCRATCH_DIR_H_
