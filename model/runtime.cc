// Process-wide runtime settings (see runtime.h).
#include "model/runtime.h"

#include <malloc.h>
#include <unistd.h>

#include <cstdlib>

namespace reds {

bool TuneAllocatorForTensors() {
  bool ok = true;
  if (std::getenv("MALLOC_MMAP_THRESHOLD_") == nullptr) {
    ok &= mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1;
  }
  if (std::getenv("MALLOC_MMAP_MAX_") == nullptr) {
    ok &= mallopt(M_MMAP_MAX, 0) == 1;
  }
  if (std::getenv("MALLOC_TRIM_THRESHOLD_") == nullptr) {
    ok &= mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1;
  }
  if (std::getenv("MALLOC_TOP_PAD_") == nullptr) {
    ok &= mallopt(M_TOP_PAD, 256 << 20) == 1;
  }
  return ok;
}

void SleepIdleOpenMpWorkers(char** argv) {
  if (std::getenv("OMP_WAIT_POLICY") != nullptr) return;
  if (::setenv("OMP_WAIT_POLICY", "PASSIVE", 1) != 0) return;
  ::execv("/proc/self/exe", argv);
  // Re-execution failed: go on with the runtime as it was loaded (the
  // variable stays set for the processes this one starts).
}

}  // namespace reds
