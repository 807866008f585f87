// Packed small-batch Linear kernels for AVX-512F (fast_kernels.h). This
// translation unit is compiled with -mavx512f and holds nothing that runs
// before the CPU check.
#include "model/internal/fast_kernels.h"

#include <immintrin.h>

namespace reds::fast {
namespace {

constexpr int kRowBlock = 8;  // 16 of the 32 zmm registers accumulate

// Panel rows fetched ahead of their use (2 KiB of fp32 weights): the weights
// come from memory, not the caches, and the hardware prefetcher alone leaves
// bandwidth unused (measured ~1.3x).
constexpr int kPrefetchRows = 16;

// The 32 weights of panel row k, as two fp32 vectors.
inline void LoadWeights(const float* row, __m512* w0, __m512* w1) {
  _mm_prefetch(reinterpret_cast<const char*>(row + kPrefetchRows * kPanel), _MM_HINT_T0);
  _mm_prefetch(reinterpret_cast<const char*>(row + kPrefetchRows * kPanel + 16), _MM_HINT_T0);
  *w0 = _mm512_loadu_ps(row);
  *w1 = _mm512_loadu_ps(row + 16);
}
inline void LoadWeights(const uint16_t* row, __m512* w0, __m512* w1) {
  _mm_prefetch(reinterpret_cast<const char*>(row + kPrefetchRows * kPanel), _MM_HINT_T0);
  const __m512i lo = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(row)));
  const __m512i hi =
      _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + 16)));
  *w0 = _mm512_castsi512_ps(_mm512_slli_epi32(lo, 16));
  *w1 = _mm512_castsi512_ps(_mm512_slli_epi32(hi, 16));
}

// Rows [0, R) of x against one panel: 2R accumulators, one pass over the panel.
template <int R, typename W>
void PanelRows(const float* x, int64_t x_stride, const W* panel, const float* bias, int in,
               int columns, bool relu, float* y, int64_t y_stride) {
  __m512 acc0[R], acc1[R];
  const __m512 b0 = _mm512_loadu_ps(bias), b1 = _mm512_loadu_ps(bias + 16);
  for (int r = 0; r < R; ++r) {
    acc0[r] = b0;
    acc1[r] = b1;
  }
  for (int k = 0; k < in; ++k) {
    __m512 w0, w1;
    LoadWeights(panel + static_cast<int64_t>(k) * kPanel, &w0, &w1);
    for (int r = 0; r < R; ++r) {
      const __m512 xv = _mm512_set1_ps(x[r * x_stride + k]);
      acc0[r] = _mm512_fmadd_ps(xv, w0, acc0[r]);
      acc1[r] = _mm512_fmadd_ps(xv, w1, acc1[r]);
    }
  }
  const __m512 zero = _mm512_setzero_ps();
  const __mmask16 m0 = columns >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << columns) - 1);
  const __mmask16 m1 = columns >= 32   ? __mmask16(0xFFFF)
                       : columns > 16 ? __mmask16((1u << (columns - 16)) - 1)
                                      : __mmask16(0);
  for (int r = 0; r < R; ++r) {
    if (relu) {
      acc0[r] = _mm512_max_ps(acc0[r], zero);
      acc1[r] = _mm512_max_ps(acc1[r], zero);
    }
    _mm512_mask_storeu_ps(y + r * y_stride, m0, acc0[r]);
    _mm512_mask_storeu_ps(y + r * y_stride + 16, m1, acc1[r]);
  }
}

template <typename W>
void PackedLinear(const float* x, int64_t x_stride, int rows, const W* panels, const float* bias,
                  int in, int out, int panel_begin, int panel_end, bool relu, float* y,
                  int64_t y_stride) {
  for (int p = panel_begin; p < panel_end; ++p) {
    const W* panel = panels + static_cast<int64_t>(p) * in * kPanel;
    const int columns = out - p * kPanel < kPanel ? out - p * kPanel : kPanel;
    for (int r0 = 0; r0 < rows; r0 += kRowBlock) {
      const float* xr = x + r0 * x_stride;
      float* yr = y + r0 * y_stride + p * kPanel;
      const float* br = bias + p * kPanel;
      switch (rows - r0 < kRowBlock ? rows - r0 : kRowBlock) {
        case 1: PanelRows<1>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 2: PanelRows<2>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 3: PanelRows<3>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 4: PanelRows<4>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 5: PanelRows<5>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 6: PanelRows<6>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        case 7: PanelRows<7>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
        default: PanelRows<8>(xr, x_stride, panel, br, in, columns, relu, yr, y_stride); break;
      }
    }
  }
}

}  // namespace

const KernelSet kAvx512Kernels = {&PackedLinear<float>, &PackedLinear<uint16_t>, kRowBlock};

}  // namespace reds::fast
