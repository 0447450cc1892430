// Shared helpers for the regnet CPU kernels: a small work-stealing parallel_for
// (std::thread, thread count chosen by the caller) and a uniform grid over a
// point cloud stored as structure-of-arrays.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <exception>
#include <limits>
#include <mutex>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

// Hot loops are compiled for AVX-512, AVX2 and baseline x86-64 and picked at
// load time (GCC/Clang function multi-versioning). -DREGNET_SIMD=baseline or
// =avx2 in CMake turns this off (see CMakeLists.txt and the README's numbers).
#if defined(REGNET_RUNTIME_DISPATCH) && (defined(__x86_64__) || defined(_M_X64))
#define REGNET_SIMD_CLONES __attribute__((target_clones("avx512f", "avx2", "default")))
#else
#define REGNET_SIMD_CLONES
#endif

namespace regnet {

// Thrown for bad arguments; pybind11 turns it into a Python ValueError.
struct ArgError : std::invalid_argument {
  using std::invalid_argument::invalid_argument;
};

// Runs fn(begin, end) over [0, n) in chunks of `grain` items, on up to
// `num_threads` threads (the calling thread included). Chunks are handed out
// dynamically so uneven work (dense and sparse regions) balances itself.
template <class F>
void parallel_for(int64_t n, int num_threads, int64_t grain, F&& fn) {
  if (n <= 0) return;
  grain = std::max<int64_t>(1, grain);
  const int64_t chunks = (n + grain - 1) / grain;
  const int t = static_cast<int>(std::min<int64_t>(std::max(1, num_threads), chunks));
  if (t <= 1) {
    fn(int64_t(0), n);
    return;
  }
  std::atomic<int64_t> next{0};
  std::exception_ptr error = nullptr;
  std::mutex error_mutex;
  auto worker = [&]() {
    try {
      for (;;) {
        const int64_t c = next.fetch_add(1, std::memory_order_relaxed);
        if (c >= chunks) break;
        const int64_t b = c * grain;
        fn(b, std::min(n, b + grain));
      }
    } catch (...) {
      std::lock_guard<std::mutex> lock(error_mutex);
      if (!error) error = std::current_exception();
      next.store(chunks);
    }
  };
  std::vector<std::thread> threads;
  threads.reserve(t - 1);
  for (int i = 1; i < t; ++i) threads.emplace_back(worker);
  worker();
  for (auto& th : threads) th.join();
  if (error) std::rethrow_exception(error);
}

// Squared Euclidean distance, evaluated as ((dx*dx + dy*dy) + dz*dz) without
// fused multiply-add (the library is compiled with -ffp-contract=off), which is
// exactly what the pure-torch references compute.
inline float dist2(float ax, float ay, float az, float bx, float by, float bz) {
  const float dx = ax - bx, dy = ay - by, dz = az - bz;
  return dx * dx + dy * dy + dz * dz;
}

// Structure-of-arrays copy of one (N, 3) row-major cloud; checks finiteness.
struct SoA {
  std::vector<float> x, y, z;
  void load(const float* xyz, int64_t n, const char* name, int64_t batch) {
    x.resize(n);
    y.resize(n);
    z.resize(n);
    bool finite = true;
    for (int64_t i = 0; i < n; ++i) {
      const float a = xyz[3 * i], b = xyz[3 * i + 1], c = xyz[3 * i + 2];
      x[i] = a;
      y[i] = b;
      z[i] = c;
      finite &= std::isfinite(a) && std::isfinite(b) && std::isfinite(c);
    }
    if (!finite) {
      for (int64_t i = 0; i < n; ++i) {
        if (!(std::isfinite(x[i]) && std::isfinite(y[i]) && std::isfinite(z[i]))) {
          throw ArgError(std::string(name) + " contains NaN or inf (batch " + std::to_string(batch) +
                         ", point " + std::to_string(i) + ")");
        }
      }
    }
  }
};

// Uniform grid over a cloud. Points are bucketed by a stable counting sort, so
// inside each cell they keep increasing original index order.
struct Grid {
  float ox = 0, oy = 0, oz = 0;  // grid origin (minimum corner)
  float h = 1, inv_h = 1;        // cell edge length
  int nx = 1, ny = 1, nz = 1;
  std::vector<int32_t> cell_start;  // size ncells + 1
  std::vector<int32_t> order;       // original index of each bucketed point
  std::vector<float> sx, sy, sz;    // coordinates in bucketed order

  int64_t ncells() const { return int64_t(nx) * ny * nz; }
  int cell_x(float v) const { return clampi(int(std::floor((v - ox) * inv_h)), nx); }
  int cell_y(float v) const { return clampi(int(std::floor((v - oy) * inv_h)), ny); }
  int cell_z(float v) const { return clampi(int(std::floor((v - oz) * inv_h)), nz); }
  int64_t cell_id(int cx, int cy, int cz) const { return (int64_t(cz) * ny + cy) * nx + cx; }

  static int clampi(int c, int n) { return c < 0 ? 0 : (c >= n ? n - 1 : c); }

  // cell: requested edge length; it is enlarged if the grid would exceed max_cells.
  void build(const SoA& p, int64_t n, float cell, int64_t max_cells = int64_t(1) << 22) {
    float mnx = std::numeric_limits<float>::infinity(), mny = mnx, mnz = mnx;
    float mxx = -mnx, mxy = -mnx, mxz = -mnx;
    for (int64_t i = 0; i < n; ++i) {
      mnx = std::min(mnx, p.x[i]); mxx = std::max(mxx, p.x[i]);
      mny = std::min(mny, p.y[i]); mxy = std::max(mxy, p.y[i]);
      mnz = std::min(mnz, p.z[i]); mxz = std::max(mxz, p.z[i]);
    }
    if (n == 0) mnx = mny = mnz = mxx = mxy = mxz = 0;
    ox = mnx; oy = mny; oz = mnz;
    const double ex = double(mxx) - mnx, ey = double(mxy) - mny, ez = double(mxz) - mnz;
    double hh = std::max<double>(cell, 1e-9);
    for (;;) {
      const double cx = std::floor(ex / hh) + 1, cy = std::floor(ey / hh) + 1, cz = std::floor(ez / hh) + 1;
      if (cx * cy * cz <= double(max_cells)) {
        nx = int(cx); ny = int(cy); nz = int(cz);
        break;
      }
      hh *= 1.25;
    }
    h = float(hh);
    inv_h = float(1.0 / hh);
    const int64_t nc = ncells();
    cell_start.assign(nc + 1, 0);
    std::vector<int32_t> cid(n);
    for (int64_t i = 0; i < n; ++i) {
      cid[i] = int32_t(cell_id(cell_x(p.x[i]), cell_y(p.y[i]), cell_z(p.z[i])));
      ++cell_start[cid[i] + 1];
    }
    for (int64_t c = 0; c < nc; ++c) cell_start[c + 1] += cell_start[c];
    std::vector<int32_t> fill(cell_start.begin(), cell_start.end() - 1);
    order.resize(n);
    sx.resize(n); sy.resize(n); sz.resize(n);
    for (int64_t i = 0; i < n; ++i) {
      const int32_t s = fill[cid[i]]++;
      order[s] = int32_t(i);
      sx[s] = p.x[i]; sy[s] = p.y[i]; sz[s] = p.z[i];
    }
  }
};

}  // namespace regnet
