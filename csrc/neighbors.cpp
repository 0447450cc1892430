// Ball query (first-k in index order) and exact three nearest neighbours.
#include "common.h"
#include "kernels.h"

namespace regnet {
namespace {

// Appends, in increasing index order, the indices j (scanning 0..n-1) with
// dist2(p_j, q) < r2, stopping after k hits. Returns the number of hits.
REGNET_SIMD_CLONES
int32_t scan_first_k(const float* __restrict x, const float* __restrict y, const float* __restrict z, int64_t n,
                     float qx, float qy, float qz, float r2, int32_t k, int32_t* __restrict hits) {
  constexpr int kBlock = 64;
  float d[kBlock];
  int32_t cnt = 0;
  for (int64_t b = 0; b < n; b += kBlock) {
    const int len = int(std::min<int64_t>(kBlock, n - b));
    int any = 0;
    for (int i = 0; i < len; ++i) {
      const float dx = x[b + i] - qx, dy = y[b + i] - qy, dz = z[b + i] - qz;
      d[i] = dx * dx + dy * dy + dz * dz;
      any |= d[i] < r2;
    }
    if (!any) continue;
    for (int i = 0; i < len; ++i) {
      if (d[i] < r2) {
        hits[cnt++] = int32_t(b + i);
        if (cnt == k) return cnt;
      }
    }
  }
  return cnt;
}

void write_ball(const int32_t* hits, int32_t cnt, int32_t nsample, int64_t* idx, int64_t* count) {
  *count = cnt;
  if (cnt == 0) {
    for (int32_t s = 0; s < nsample; ++s) idx[s] = 0;
    return;
  }
  for (int32_t s = 0; s < cnt; ++s) idx[s] = hits[s];
  for (int32_t s = cnt; s < nsample; ++s) idx[s] = hits[0];
}

}  // namespace

void ball_query(const float* xyz, const float* new_xyz, int64_t B, int64_t N, int64_t M, float radius,
                int64_t nsample, int64_t* idx, int64_t* count, int num_threads) {
  const float r2 = radius * radius;
  const int32_t k = int32_t(nsample);
  for (int64_t b = 0; b < B; ++b) {
    SoA pts, q;
    pts.load(xyz + b * N * 3, N, "xyz", b);
    q.load(new_xyz + b * M * 3, M, "new_xyz", b);
    Grid grid;
    grid.build(pts, N, radius);
    // A neighbourhood of 3x3x3 cells that already spans the whole cloud: scan.
    const bool whole = grid.nx <= 3 && grid.ny <= 3 && grid.nz <= 3;
    const float pad = radius * 1.0001f + 1e-7f;
    parallel_for(M, num_threads, 64, [&](int64_t m0, int64_t m1) {
      std::vector<int32_t> buf;
      buf.reserve(4096);
      std::vector<int32_t> hits(std::max<int64_t>(k, 1));
      for (int64_t m = m0; m < m1; ++m) {
        const float qx = q.x[m], qy = q.y[m], qz = q.z[m];
        int64_t* oi = idx + (b * M + m) * nsample;
        int64_t* oc = count + b * M + m;
        if (whole) {
          write_ball(hits.data(), scan_first_k(pts.x.data(), pts.y.data(), pts.z.data(), N, qx, qy, qz, r2, k, hits.data()),
                     k, oi, oc);
          continue;
        }
        const int x0 = grid.cell_x(qx - pad), x1 = grid.cell_x(qx + pad);
        const int y0 = grid.cell_y(qy - pad), y1 = grid.cell_y(qy + pad);
        const int z0 = grid.cell_z(qz - pad), z1 = grid.cell_z(qz + pad);
        // Candidate count decides between the grid and an index-order scan with
        // early exit (cheaper when the ball holds a large share of the cloud).
        int64_t cand = 0;
        for (int cz = z0; cz <= z1; ++cz)
          for (int cy = y0; cy <= y1; ++cy) {
            const int64_t c = grid.cell_id(0, cy, cz);
            cand += grid.cell_start[c + x1 + 1] - grid.cell_start[c + x0];
          }
        if (cand > 0 && double(k) * double(N) / (0.3 * double(cand)) < 1.5 * double(cand)) {
          write_ball(hits.data(), scan_first_k(pts.x.data(), pts.y.data(), pts.z.data(), N, qx, qy, qz, r2, k, hits.data()),
                     k, oi, oc);
          continue;
        }
        buf.clear();
        for (int cz = z0; cz <= z1; ++cz)
          for (int cy = y0; cy <= y1; ++cy) {
            const int64_t c = grid.cell_id(0, cy, cz);
            const int32_t s0 = grid.cell_start[c + x0], s1 = grid.cell_start[c + x1 + 1];
            for (int32_t s = s0; s < s1; ++s)
              if (dist2(grid.sx[s], grid.sy[s], grid.sz[s], qx, qy, qz) < r2) buf.push_back(grid.order[s]);
          }
        int32_t cnt = int32_t(buf.size());
        if (cnt > k) {
          std::nth_element(buf.begin(), buf.begin() + k, buf.end());
          cnt = k;
        }
        std::sort(buf.begin(), buf.begin() + cnt);
        write_ball(buf.data(), cnt, k, oi, oc);
      }
    });
  }
}

namespace {

struct Top3 {
  float d[3];
  int32_t i[3];
  Top3() {
    for (int s = 0; s < 3; ++s) { d[s] = std::numeric_limits<float>::infinity(); i[s] = std::numeric_limits<int32_t>::max(); }
  }
  static bool less(float da, int32_t ia, float db, int32_t ib) { return da < db || (da == db && ia < ib); }
  void push(float dd, int32_t ii) {
    if (!less(dd, ii, d[2], i[2])) return;
    if (less(dd, ii, d[1], i[1])) {
      d[2] = d[1]; i[2] = i[1];
      if (less(dd, ii, d[0], i[0])) { d[1] = d[0]; i[1] = i[0]; d[0] = dd; i[0] = ii; }
      else { d[1] = dd; i[1] = ii; }
    } else { d[2] = dd; i[2] = ii; }
  }
};

}  // namespace

void three_nn(const float* unknown, const float* known, int64_t B, int64_t n, int64_t m, float* dist2_out,
              int64_t* idx_out, int num_threads) {
  for (int64_t b = 0; b < B; ++b) {
    SoA kn, un;
    kn.load(known + b * m * 3, m, "known", b);
    un.load(unknown + b * n * 3, n, "unknown", b);
    // Cell edge from the bounding volume: about eight cells per known point, so
    // the first ring of cells usually already holds the three nearest.
    float lo[3] = {kn.x[0], kn.y[0], kn.z[0]}, hi[3] = {lo[0], lo[1], lo[2]};
    for (int64_t j = 0; j < m; ++j) {
      lo[0] = std::min(lo[0], kn.x[j]); hi[0] = std::max(hi[0], kn.x[j]);
      lo[1] = std::min(lo[1], kn.y[j]); hi[1] = std::max(hi[1], kn.y[j]);
      lo[2] = std::min(lo[2], kn.z[j]); hi[2] = std::max(hi[2], kn.z[j]);
    }
    double ext = std::max({double(hi[0]) - lo[0], double(hi[1]) - lo[1], double(hi[2]) - lo[2], 1e-6});
    double vol = 1.0;
    for (int d = 0; d < 3; ++d) vol *= std::max(double(hi[d]) - lo[d], ext * 1e-3);
    const float cell = float(std::max(0.5 * std::cbrt(vol / double(m)), ext * 1e-4));
    Grid grid;
    grid.build(kn, m, cell, std::max<int64_t>(64, 16 * m));
    const int maxring = std::max({grid.nx, grid.ny, grid.nz});
    // Visit the queries in cell order, so consecutive queries reuse the same
    // known points from cache.
    std::vector<int32_t> qorder(n);
    {
      std::vector<int32_t> start(grid.ncells() + 1, 0), qcell(n);
      for (int64_t i = 0; i < n; ++i) {
        qcell[i] = int32_t(grid.cell_id(grid.cell_x(un.x[i]), grid.cell_y(un.y[i]), grid.cell_z(un.z[i])));
        ++start[qcell[i] + 1];
      }
      for (int64_t c = 0; c < grid.ncells(); ++c) start[c + 1] += start[c];
      for (int64_t i = 0; i < n; ++i) qorder[start[qcell[i]]++] = int32_t(i);
    }
    parallel_for(n, num_threads, 256, [&](int64_t i0, int64_t i1) {
      for (int64_t qi = i0; qi < i1; ++qi) {
        const int64_t i = qorder[qi];
        const float qx = un.x[i], qy = un.y[i], qz = un.z[i];
        const int cx = grid.cell_x(qx), cy = grid.cell_y(qy), cz = grid.cell_z(qz);
        Top3 top;
        auto scan = [&](int32_t s0, int32_t s1) {
          for (int32_t s = s0; s < s1; ++s) {
            const float d = dist2(grid.sx[s], grid.sy[s], grid.sz[s], qx, qy, qz);
            if (d <= top.d[2]) top.push(d, grid.order[s]);
          }
        };
        for (int r = 0; r <= maxring; ++r) {
          const int x0 = cx - r, x1 = cx + r, y0 = cy - r, y1 = cy + r, z0 = cz - r, z1 = cz + r;
          const int xa = std::max(x0, 0), xb = std::min(x1, grid.nx - 1);
          for (int zz = std::max(z0, 0); zz <= std::min(z1, grid.nz - 1); ++zz)
            for (int yy = std::max(y0, 0); yy <= std::min(y1, grid.ny - 1); ++yy) {
              const int64_t row = grid.cell_id(0, yy, zz);
              if (zz == z0 || zz == z1 || yy == y0 || yy == y1) {
                // a face row of the shell: its cells are contiguous in memory
                scan(grid.cell_start[row + xa], grid.cell_start[row + xb + 1]);
              } else {
                if (x0 >= 0) scan(grid.cell_start[row + x0], grid.cell_start[row + x0 + 1]);
                if (x1 < grid.nx && x1 != x0) scan(grid.cell_start[row + x1], grid.cell_start[row + x1 + 1]);
              }
            }
          // Distance from q to the nearest face of the searched cube that still
          // has cells beyond it; points not yet seen are at least that far.
          double bound = std::numeric_limits<double>::infinity();
          if (x0 > 0) bound = std::min(bound, double(qx) - (double(grid.ox) + double(x0) * grid.h));
          if (x1 < grid.nx - 1) bound = std::min(bound, double(grid.ox) + double(x1 + 1) * grid.h - qx);
          if (y0 > 0) bound = std::min(bound, double(qy) - (double(grid.oy) + double(y0) * grid.h));
          if (y1 < grid.ny - 1) bound = std::min(bound, double(grid.oy) + double(y1 + 1) * grid.h - qy);
          if (z0 > 0) bound = std::min(bound, double(qz) - (double(grid.oz) + double(z0) * grid.h));
          if (z1 < grid.nz - 1) bound = std::min(bound, double(grid.oz) + double(z1 + 1) * grid.h - qz);
          if (std::isinf(bound)) break;  // the cube covers the whole grid
          bound -= 1e-4 * grid.h;        // margin for rounding in cell assignment
          if (bound > 0 && double(top.d[2]) < bound * bound) break;
        }
        for (int s = 0; s < 3; ++s) {
          dist2_out[(b * n + i) * 3 + s] = top.d[s];
          idx_out[(b * n + i) * 3 + s] = top.i[s];
        }
      }
    });
  }
}

}  // namespace regnet
