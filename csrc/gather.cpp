// Feature gathers of PointNet++: grouping (B,C,N) by (B,M,K) indices and
// three-point interpolation, with their scatter-add backward passes. Work is
// split over (batch, channel) rows, so each thread writes disjoint memory.
#include "common.h"
#include "kernels.h"

namespace regnet {
namespace {

// Narrows validated int64 indices to int32 once per call (halves the index
// traffic that every channel row re-reads).
std::vector<int32_t> narrow_indices(const int64_t* idx, int64_t count, int64_t limit, const char* name) {
  std::vector<int32_t> out(count);
  for (int64_t i = 0; i < count; ++i) {
    const int64_t v = idx[i];
    if (v < 0 || v >= limit)
      throw ArgError(std::string(name) + " holds index " + std::to_string(v) + " at flat position " +
                     std::to_string(i) + ", outside [0, " + std::to_string(limit) + ")");
    out[i] = int32_t(v);
  }
  return out;
}

REGNET_SIMD_CLONES
void gather_row(const float* __restrict src, const int32_t* __restrict idx, int64_t len, float* __restrict dst) {
  for (int64_t i = 0; i < len; ++i) dst[i] = src[idx[i]];
}

REGNET_SIMD_CLONES
void interpolate_rows(const float* __restrict f, int64_t m, int64_t rows, const int32_t* __restrict ii,
                      const float* __restrict w, int64_t n, float* __restrict o) {
  if (rows == 4) {
    const float *f0 = f, *f1 = f + m, *f2 = f + 2 * m, *f3 = f + 3 * m;
    float *o0 = o, *o1 = o + n, *o2 = o + 2 * n, *o3 = o + 3 * n;
    for (int64_t i = 0; i < n; ++i) {
      const int32_t a = ii[3 * i], b = ii[3 * i + 1], c = ii[3 * i + 2];
      const float wa = w[3 * i], wb = w[3 * i + 1], wc = w[3 * i + 2];
      o0[i] = wa * f0[a] + wb * f0[b] + wc * f0[c];
      o1[i] = wa * f1[a] + wb * f1[b] + wc * f1[c];
      o2[i] = wa * f2[a] + wb * f2[b] + wc * f2[c];
      o3[i] = wa * f3[a] + wb * f3[b] + wc * f3[c];
    }
    return;
  }
  for (int64_t r = 0; r < rows; ++r) {
    const float* fr = f + r * m;
    float* orow = o + r * n;
    for (int64_t i = 0; i < n; ++i)
      orow[i] = w[3 * i] * fr[ii[3 * i]] + w[3 * i + 1] * fr[ii[3 * i + 1]] + w[3 * i + 2] * fr[ii[3 * i + 2]];
  }
}

}  // namespace

void group_points(const float* features, const int64_t* idx, int64_t B, int64_t C, int64_t N, int64_t MK,
                  float* out, int num_threads) {
  const std::vector<int32_t> id = narrow_indices(idx, B * MK, N, "idx");
  parallel_for(B * C, num_threads, 4, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / C;
      gather_row(features + r * N, id.data() + b * MK, MK, out + r * MK);
    }
  });
}

void group_points_backward(const float* grad_out, const int64_t* idx, int64_t B, int64_t C, int64_t N, int64_t MK,
                           float* grad_features, int num_threads) {
  const std::vector<int32_t> id = narrow_indices(idx, B * MK, N, "idx");
  parallel_for(B * C, num_threads, 4, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / C;
      float* g = grad_features + r * N;
      std::fill(g, g + N, 0.0f);
      const float* go = grad_out + r * MK;
      const int32_t* ii = id.data() + b * MK;
      for (int64_t s = 0; s < MK; ++s) g[ii[s]] += go[s];
    }
  });
}

void three_interpolate(const float* features, const int64_t* idx, const float* weight, int64_t B, int64_t C,
                       int64_t m, int64_t n, float* out, int num_threads) {
  const std::vector<int32_t> id = narrow_indices(idx, B * n * 3, m, "idx");
  for (int64_t i = 0; i < B * n * 3; ++i)
    if (!std::isfinite(weight[i])) throw ArgError("weight contains NaN or inf at flat position " + std::to_string(i));
  // Blocks of kRows channels share one pass over the (idx, weight) arrays.
  constexpr int64_t kRows = 4;
  const int64_t blocks_per_batch = (C + kRows - 1) / kRows;
  parallel_for(B * blocks_per_batch, num_threads, 2, [&](int64_t k0, int64_t k1) {
    for (int64_t k = k0; k < k1; ++k) {
      const int64_t b = k / blocks_per_batch, c0 = (k % blocks_per_batch) * kRows;
      const int64_t rows = std::min(kRows, C - c0);
      interpolate_rows(features + (b * C + c0) * m, m, rows, id.data() + b * n * 3, weight + b * n * 3, n,
                       out + (b * C + c0) * n);
    }
  });
}

void three_interpolate_backward(const float* grad_out, const int64_t* idx, const float* weight, int64_t B, int64_t C,
                                int64_t m, int64_t n, float* grad_features, int num_threads) {
  const std::vector<int32_t> id = narrow_indices(idx, B * n * 3, m, "idx");
  parallel_for(B * C, num_threads, 4, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t b = r / C;
      float* g = grad_features + r * m;
      std::fill(g, g + m, 0.0f);
      const float* go = grad_out + r * n;
      const int32_t* ii = id.data() + b * n * 3;
      const float* w = weight + b * n * 3;
      for (int64_t i = 0; i < n; ++i) {
        g[ii[3 * i]] += w[3 * i] * go[i];
        g[ii[3 * i + 1]] += w[3 * i + 1] * go[i];
        g[ii[3 * i + 2]] += w[3 * i + 2] * go[i];
      }
    }
  });
}

}  // namespace regnet
