// Internal: the packed matrix kernels behind FastForward (fast_forward.h).
// Compiled with AVX-512F enabled (model/CMakeLists.txt); call them only when
// FastForwardSupported() says the CPU has it. No LibTorch here.
//
// Weights of a Linear (out, in) are stored in panels of kPanel output columns:
// panel p holds W[p*32 + j][k] at [p][k][j] (zero beyond `out`), so a kernel
// streams one panel front to back once per block of up to 8 input rows.
#ifndef REDS_MODEL_INTERNAL_FAST_KERNELS_H_
#define REDS_MODEL_INTERNAL_FAST_KERNELS_H_

#include <cstdint>

namespace reds::fast {

inline constexpr int kPanel = 32;

// y[r][p*32 + j] = bias[p*32 + j] + sum_k x[r][k] * W[p*32 + j][k], for rows
// r < rows and panels p in [panel_begin, panel_end); ReLU applied when `relu`;
// columns at or beyond `out` are not written. x: (rows, in) with row stride
// x_stride; y: (rows, out) with row stride y_stride; bias: (panels * 32).
void PackedLinearF32(const float* x, int64_t x_stride, int rows, const float* panels,
                     const float* bias, int in, int out, int panel_begin, int panel_end, bool relu,
                     float* y, int64_t y_stride);
// The same with bf16 weights (the upper 16 bits of an fp32), widened to fp32
// on load; accumulation in fp32.
void PackedLinearBF16(const float* x, int64_t x_stride, int rows, const uint16_t* panels,
                      const float* bias, int in, int out, int panel_begin, int panel_end,
                      bool relu, float* y, int64_t y_stride);

}  // namespace reds::fast

#endif  // REDS_MODEL_INTERNAL_FAST_KERNELS_H_
