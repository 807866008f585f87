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

// Makes OpenMP's idle workers (LibTorch's and OpenBLAS's) sleep instead of
// spinning after each parallel region: on a machine whose cores are shared -
// a server's gRPC threads, a training job, renders, other processes -
// spinning workers take the cores the others need (docs/BENCHMARKS.md,
// "Spinning OpenMP workers"). The runtime reads OMP_WAIT_POLICY when it is
// loaded, before main, so when it is unset this sets it to PASSIVE and
// re-executes the program (/proc/self/exe with the same arguments); it
// returns only when OMP_WAIT_POLICY was set already (any value: the caller's
// choice wins) or the re-execution failed. Call first thing in main.
void SleepIdleOpenMpWorkers(char** argv);

}  // namespace reds

#endif  // REDS_MODEL_RUNTIME_H_
