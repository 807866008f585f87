// Packed small-batch Linear kernels for AVX2 with FMA (fast_kernels.h), for
// CPUs without AVX-512F. This translation unit is compiled with -mavx2 -mfma
// and holds nothing that runs before the CPU check.
//
// With 16 vector registers of 8 floats, a block of rows against a whole
// 32-column panel would need 4 accumulators per row: the kernel instead makes
// two passes over a panel, 16 columns each, with up to 6 rows (12
// accumulators, 2 weight vectors, one broadcast). The first pass of a panel
// fetches it from memory (prefetching ahead, both halves of every panel row);
// the second half and further row blocks find it in the caches, so the
// weights still stream from memory once per call.
#include <immintrin.h>

#include <array>
#include <utility>

#include "model/internal/fast_kernels.h"

namespace reds::fast {
namespace {

constexpr int kRowBlock = 6;  // 12 of the 16 ymm registers accumulate

constexpr int kHalf = kPanel / 2;
constexpr int kPrefetchRows = 16;  // panel rows ahead, as the AVX-512 set

inline __m256 Load8(const float* p) { return _mm256_loadu_ps(p); }
inline __m256 Load8(const uint16_t* p) {
  const __m256i v = _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(p)));
  return _mm256_castsi256_ps(_mm256_slli_epi32(v, 16));
}

// Prefetches the whole panel row kPrefetchRows ahead of `row` (its start).
template <typename W>
inline void Prefetch(const W* row) {
  const char* p = reinterpret_cast<const char*>(row + kPrefetchRows * kPanel);
  _mm_prefetch(p, _MM_HINT_T0);
  if constexpr (sizeof(W) * kPanel > 64) _mm_prefetch(p + 64, _MM_HINT_T0);
}

// Lanes [0, n) of 8 set, for masked stores.
inline __m256i FirstLanes(int n) {
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
}

inline void Store(float* y, int columns, __m256 v0, __m256 v1) {
  if (columns >= kHalf) {
    _mm256_storeu_ps(y, v0);
    _mm256_storeu_ps(y + 8, v1);
  } else if (columns > 8) {
    _mm256_storeu_ps(y, v0);
    _mm256_maskstore_ps(y + 8, FirstLanes(columns - 8), v1);
  } else {
    _mm256_maskstore_ps(y, FirstLanes(columns), v0);
  }
}

// Rows [0, R) of x against the 16 columns of one half panel starting at
// `half` (row stride kPanel); `columns` (1..16) of them are written.
template <int R, bool kFetch, typename W>
void HalfPanelRows(const float* x, int64_t x_stride, const W* half, const float* bias, int in,
                   int columns, bool relu, float* y, int64_t y_stride) {
  __m256 acc0[R], acc1[R];
  const __m256 b0 = _mm256_loadu_ps(bias), b1 = _mm256_loadu_ps(bias + 8);
  for (int r = 0; r < R; ++r) {
    acc0[r] = b0;
    acc1[r] = b1;
  }
  for (int k = 0; k < in; ++k) {
    const W* row = half + static_cast<int64_t>(k) * kPanel;
    if constexpr (kFetch) Prefetch(row);
    const __m256 w0 = Load8(row), w1 = Load8(row + 8);
    for (int r = 0; r < R; ++r) {
      const __m256 xv = _mm256_broadcast_ss(x + r * x_stride + k);
      acc0[r] = _mm256_fmadd_ps(xv, w0, acc0[r]);
      acc1[r] = _mm256_fmadd_ps(xv, w1, acc1[r]);
    }
  }
  const __m256 zero = _mm256_setzero_ps();
  for (int r = 0; r < R; ++r) {
    if (relu) {
      acc0[r] = _mm256_max_ps(acc0[r], zero);
      acc1[r] = _mm256_max_ps(acc1[r], zero);
    }
    Store(y + r * y_stride, columns, acc0[r], acc1[r]);
  }
}

template <typename W>
using RowsKernel = void (*)(const float*, int64_t, const W*, const float*, int, int, bool, float*,
                            int64_t);

// kernels[n - 1] handles n rows.
template <typename W, bool kFetch, int... N>
constexpr std::array<RowsKernel<W>, sizeof...(N)> RowKernels(std::integer_sequence<int, N...>) {
  return {&HalfPanelRows<N + 1, kFetch, W>...};
}

template <typename W>
void PackedLinear(const float* x, int64_t x_stride, int rows, const W* panels, const float* bias,
                  int in, int out, int panel_begin, int panel_end, bool relu, float* y,
                  int64_t y_stride) {
  static constexpr auto kFetching = RowKernels<W, true>(std::make_integer_sequence<int, kRowBlock>());
  static constexpr auto kCached = RowKernels<W, false>(std::make_integer_sequence<int, kRowBlock>());
  // Rows in blocks of equal size (8 rows: 4 + 4 rather than 6 + 2).
  const int blocks = (rows + kRowBlock - 1) / kRowBlock;
  for (int p = panel_begin; p < panel_end; ++p) {
    const W* panel = panels + static_cast<int64_t>(p) * in * kPanel;
    const int columns = out - p * kPanel < kPanel ? out - p * kPanel : kPanel;
    for (int h = 0; h * kHalf < columns; ++h) {
      const int half_columns = columns - h * kHalf < kHalf ? columns - h * kHalf : kHalf;
      for (int b = 0; b < blocks; ++b) {
        const int r0 = rows * b / blocks, n = rows * (b + 1) / blocks - r0;
        const auto& kernels = h == 0 && b == 0 ? kFetching : kCached;
        kernels[n - 1](x + r0 * x_stride, x_stride, panel + h * kHalf, bias + p * kPanel + h * kHalf,
                       in, half_columns, relu, y + r0 * y_stride + p * kPanel + h * kHalf, y_stride);
      }
    }
  }
}

}  // namespace

const KernelSet kAvx2Kernels = {&PackedLinear<float>, &PackedLinear<uint16_t>, kRowBlock};

}  // namespace reds::fast
