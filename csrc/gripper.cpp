// Gripper-frame queries: the closing-area crop with its canonical transform
// (Refine Network input) and per-box point counts (collision checks).
// A point p is inside a grasp-frame box when every coordinate of
// p_local = R^T (p - c) lies strictly between the box's min and max.
#include <Eigen/Core>

#include "common.h"
#include "kernels.h"

namespace regnet {
namespace {

struct Frame {
  Eigen::Vector3f c;
  Eigen::Matrix3f R;  // columns are the grasp axes (approach, closing, normal) in world coordinates
  // p_local = R^T (p - c), written out so the rounding order matches the reference.
  void local(float px, float py, float pz, float* out) const {
    const float dx = px - c[0], dy = py - c[1], dz = pz - c[2];
    out[0] = R(0, 0) * dx + R(1, 0) * dy + R(2, 0) * dz;
    out[1] = R(0, 1) * dx + R(1, 1) * dy + R(2, 1) * dz;
    out[2] = R(0, 2) * dx + R(1, 2) * dy + R(2, 2) * dz;
  }
};

Frame load_frame(const float* center, const float* rotation, int64_t flat) {
  Frame f;
  f.c = Eigen::Map<const Eigen::Vector3f>(center + 3 * flat);
  f.R = Eigen::Map<const Eigen::Matrix<float, 3, 3, Eigen::RowMajor>>(rotation + 9 * flat);
  if (!f.c.allFinite() || !f.R.allFinite())
    throw ArgError("center/rotation contain NaN or inf at grasp " + std::to_string(flat) + " (flat index)");
  // Orthonormality is what makes the world-space search box below exact.
  const Eigen::Matrix3d Rd = f.R.cast<double>();
  if ((Rd.transpose() * Rd - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-3)
    throw ArgError("rotation[" + std::to_string(flat) + "] (flat grasp index) is not orthonormal");
  return f;
}

// Cells of `grid` overlapping the world AABB of the local box [lo, hi] under f.
template <class Visit>
void for_candidates(const Grid& grid, const Frame& f, const float* lo, const float* hi, Visit&& visit) {
  // World AABB of the rotated box: centre c + R mid, half extents |R| half.
  const Eigen::Vector3d l = Eigen::Map<const Eigen::Vector3f>(lo).cast<double>();
  const Eigen::Vector3d u = Eigen::Map<const Eigen::Vector3f>(hi).cast<double>();
  const Eigen::Matrix3d Rd = f.R.cast<double>();
  const Eigen::Vector3d cw = f.c.cast<double>() + Rd * (0.5 * (l + u));
  const Eigen::Vector3d hw = (Rd.cwiseAbs() * (0.5 * (u - l))).array() * 1.001 + 1e-6;
  if (cw[0] + hw[0] < grid.ox || cw[1] + hw[1] < grid.oy || cw[2] + hw[2] < grid.oz) return;
  if (cw[0] - hw[0] > grid.ox + grid.nx * double(grid.h) || cw[1] - hw[1] > grid.oy + grid.ny * double(grid.h) ||
      cw[2] - hw[2] > grid.oz + grid.nz * double(grid.h))
    return;
  const int x0 = grid.cell_x(float(cw[0] - hw[0])), x1 = grid.cell_x(float(cw[0] + hw[0]));
  const int y0 = grid.cell_y(float(cw[1] - hw[1])), y1 = grid.cell_y(float(cw[1] + hw[1]));
  const int z0 = grid.cell_z(float(cw[2] - hw[2])), z1 = grid.cell_z(float(cw[2] + hw[2]));
  for (int cz = z0; cz <= z1; ++cz)
    for (int cy = y0; cy <= y1; ++cy) {
      const int64_t row = grid.cell_id(0, cy, cz);
      for (int32_t s = grid.cell_start[row + x0]; s < grid.cell_start[row + x1 + 1]; ++s) visit(s);
    }
}

inline bool inside(const float* p, const float* lo, const float* hi) {
  return p[0] > lo[0] && p[0] < hi[0] && p[1] > lo[1] && p[1] < hi[1] && p[2] > lo[2] && p[2] < hi[2];
}

float box_cell(const float* lo, const float* hi) {
  double e = 0;
  for (int d = 0; d < 3; ++d) e = std::max(e, double(hi[d]) - lo[d]);
  return float(std::max(e * 0.5, 1e-4));
}

}  // namespace

void crop_closing_area(const float* xyz, const float* center, const float* rotation, const float* box_min,
                       const float* box_max, int64_t B, int64_t N, int64_t K, int64_t max_points, float* local_xyz,
                       int64_t* idx, int64_t* count, int num_threads) {
  for (int64_t b = 0; b < B; ++b) {
    SoA pts;
    pts.load(xyz + b * N * 3, N, "xyz", b);
    std::vector<Frame> frames(K);
    for (int64_t k = 0; k < K; ++k) frames[k] = load_frame(center, rotation, b * K + k);
    Grid grid;
    grid.build(pts, N, box_cell(box_min, box_max));
    parallel_for(K, num_threads, 8, [&](int64_t k0, int64_t k1) {
      std::vector<int32_t> hits;
      for (int64_t k = k0; k < k1; ++k) {
        const Frame& f = frames[k];
        hits.clear();
        for_candidates(grid, f, box_min, box_max, [&](int32_t s) {
          float p[3];
          f.local(grid.sx[s], grid.sy[s], grid.sz[s], p);
          if (inside(p, box_min, box_max)) hits.push_back(grid.order[s]);
        });
        const int64_t g = b * K + k;
        count[g] = int64_t(hits.size());
        const int64_t keep = std::min<int64_t>(max_points, int64_t(hits.size()));
        if (int64_t(hits.size()) > keep) std::nth_element(hits.begin(), hits.begin() + keep, hits.end());
        std::sort(hits.begin(), hits.begin() + keep);
        int64_t* oi = idx + g * max_points;
        float* ol = local_xyz + g * max_points * 3;
        if (keep == 0) {
          std::fill(oi, oi + max_points, int64_t(0));
          std::fill(ol, ol + max_points * 3, 0.0f);
          continue;
        }
        for (int64_t s = 0; s < max_points; ++s) {
          const int32_t j = hits[s < keep ? s : 0];
          oi[s] = j;
          f.local(pts.x[j], pts.y[j], pts.z[j], ol + 3 * s);
        }
      }
    });
  }
}

void gripper_point_counts(const float* xyz, const float* center, const float* rotation, const float* boxes,
                          int64_t B, int64_t N, int64_t K, int64_t P, int64_t* counts, int num_threads) {
  float lo[3], hi[3];
  for (int d = 0; d < 3; ++d) {
    lo[d] = std::numeric_limits<float>::infinity();
    hi[d] = -lo[d];
    for (int64_t p = 0; p < P; ++p) {
      lo[d] = std::min(lo[d], boxes[6 * p + d]);
      hi[d] = std::max(hi[d], boxes[6 * p + 3 + d]);
    }
  }
  float cell = 1.0f;
  if (P > 0) {
    double e = 0;
    for (int64_t p = 0; p < P; ++p)
      for (int d = 0; d < 3; ++d) e = std::max(e, double(boxes[6 * p + 3 + d]) - boxes[6 * p + d]);
    cell = float(std::max(e * 0.5, 1e-4));
  }
  for (int64_t b = 0; b < B; ++b) {
    SoA pts;
    pts.load(xyz + b * N * 3, N, "xyz", b);
    std::vector<Frame> frames(K);
    for (int64_t k = 0; k < K; ++k) frames[k] = load_frame(center, rotation, b * K + k);
    if (P == 0) continue;
    Grid grid;
    grid.build(pts, N, cell);
    parallel_for(K, num_threads, 8, [&](int64_t k0, int64_t k1) {
      for (int64_t k = k0; k < k1; ++k) {
        const Frame& f = frames[k];
        int64_t* c = counts + (b * K + k) * P;
        std::fill(c, c + P, int64_t(0));
        for_candidates(grid, f, lo, hi, [&](int32_t s) {
          float p[3];
          f.local(grid.sx[s], grid.sy[s], grid.sz[s], p);
          for (int64_t q = 0; q < P; ++q)
            if (inside(p, boxes + 6 * q, boxes + 6 * q + 3)) ++c[q];
        });
      }
    });
  }
}

}  // namespace regnet
