// Internal: the packed matrix kernels behind FastForward (fast_forward.h), one
// set per instruction set: AVX-512F (fast_kernels.cc) and AVX2 with FMA
// (fast_kernels_avx2.cc), each file compiled with its own target flags
// (model/CMakeLists.txt). Call a set only when FastForwardIsa() says the CPU
// has it. No LibTorch here.
//
// Weights of a Linear (out, in) are stored in panels of kPanel output columns:
// panel p holds W[p*32 + j][k] at [p][k][j] (zero beyond `out`), so a kernel
// streams one panel front to back once per block of input rows (up to
// row_block of its set); the following blocks find the panel in the caches.
#ifndef REDS_MODEL_INTERNAL_FAST_KERNELS_H_
#define REDS_MODEL_INTERNAL_FAST_KERNELS_H_

#include <cstdint>

namespace reds::fast {

inline constexpr int kPanel = 32;

// One kernel set:
//
// f32: y[r][p*32 + j] = bias[p*32 + j] + sum_k x[r][k] * W[p*32 + j][k], for
// rows r < rows and panels p in [panel_begin, panel_end); ReLU applied when
// `relu`; columns at or beyond `out` are not written. x: (rows, in) with row
// stride x_stride; y: (rows, out) with row stride y_stride; bias: (panels * 32).
//
// bf16: the same with bf16 weights (the upper 16 bits of an fp32), widened to
// fp32 on load; accumulation in fp32.
template <typename W>
using PackedLinearFn = void (*)(const float* x, int64_t x_stride, int rows, const W* panels,
                                const float* bias, int in, int out, int panel_begin,
                                int panel_end, bool relu, float* y, int64_t y_stride);
struct KernelSet {
  PackedLinearFn<float> f32;
  PackedLinearFn<uint16_t> bf16;
  int row_block;  // rows that share one pass over a panel
};

extern const KernelSet kAvx512Kernels;  // fast_kernels.cc: 8 rows, zmm registers
extern const KernelSet kAvx2Kernels;    // fast_kernels_avx2.cc: 6 rows, ymm registers

}  // namespace reds::fast

#endif  // REDS_MODEL_INTERNAL_FAST_KERNELS_H_
