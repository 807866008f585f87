// Process-wide settings that the programs using the model library apply once
// at start-up (main() only: they change the whole process). Thread-safe to
// call before other threads exist.
#ifndef REDS_MODEL_RUNTIME_H_
#define REDS_MODEL_RUNTIME_H_

namespace reds {

// Keeps glibc malloc from handing LibTorch's large activation buffers back to
// the kernel after every training or scoring step: without it each step
// re-faults (and the kernel zeroes) tens of MB of fresh pages, which made
// two-camera training ~3x slower per frame than one camera
// (docs/notebook/benchmarks-2026-12-16-cameras.md). Sets the mmap threshold to
// its largest value (32 MiB), turns off mmap for larger requests too (a
// training step's biggest buffers, the encoder's activations for hundreds of
// frames, exceed 32 MiB; glibc still maps memory when a thread's arena cannot
// grow), and sets a 1 GiB trim
// threshold and 256 MiB top pad. Environment variables MALLOC_MMAP_THRESHOLD_,
// MALLOC_MMAP_MAX_, MALLOC_TRIM_THRESHOLD_ or MALLOC_TOP_PAD_, when set, win.
// Returns false if glibc refused a setting.
bool TuneAllocatorForTensors();

}  // namespace reds

#endif  // REDS_MODEL_RUNTIME_H_
