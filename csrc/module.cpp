// pybind11 bindings. The module does not link libtorch: it reads and writes
// C-contiguous numpy buffers (zero-copy views of CPU tensors), validates their
// shapes, and releases the GIL while a kernel runs. Outputs are allocated by
// the caller (regnet/ops.py) and filled in place.
#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>

#include <initializer_list>
#include <sstream>

#include "common.h"
#include "kernels.h"

namespace py = pybind11;
using regnet::ArgError;

#ifndef REGNET_SOURCE_HASH
#define REGNET_SOURCE_HASH "unknown"
#endif

namespace {

constexpr int kApiVersion = 1;

template <class T>
using Arr = py::array_t<T, py::array::c_style>;

std::string shape_str(const py::array& a) {
  std::ostringstream s;
  s << "(";
  for (py::ssize_t i = 0; i < a.ndim(); ++i) s << (i ? ", " : "") << a.shape(i);
  s << (a.ndim() == 1 ? ",)" : ")");
  return s.str();
}

// Checks a.shape == dims, where -1 in dims accepts any size.
void expect(const py::array& a, const char* name, std::initializer_list<int64_t> dims) {
  bool ok = a.ndim() == py::ssize_t(dims.size());
  if (ok) {
    int i = 0;
    for (int64_t d : dims) {
      if (d >= 0 && a.shape(i) != d) ok = false;
      ++i;
    }
  }
  if (!ok) {
    std::ostringstream s;
    s << name << " must have shape (";
    int i = 0;
    for (int64_t d : dims) s << (i++ ? ", " : "") << (d >= 0 ? std::to_string(d) : std::string("*"));
    s << "), got " << shape_str(a);
    throw ArgError(s.str());
  }
}

template <class T>
T* wptr(Arr<T>& a, const char* name) {
  if (!a.writeable()) throw ArgError(std::string(name) + " must be writeable");
  return a.mutable_data();
}

int threads(int t) { return t < 1 ? 1 : t; }

void fps(Arr<float> xyz, Arr<int64_t> out, int nt) {
  expect(xyz, "xyz", {-1, -1, 3});
  const int64_t B = xyz.shape(0), N = xyz.shape(1);
  expect(out, "out", {B, -1});
  const int64_t npoint = out.shape(1);
  if (npoint < 1 || npoint > N) throw ArgError("npoint must be in [1, N]");
  const float* p = xyz.data();
  int64_t* o = wptr(out, "out");
  py::gil_scoped_release release;
  regnet::furthest_point_sample(p, B, N, npoint, o, threads(nt));
}

void ball_query(Arr<float> xyz, Arr<float> new_xyz, float radius, Arr<int64_t> idx, Arr<int64_t> count, int nt) {
  expect(xyz, "xyz", {-1, -1, 3});
  const int64_t B = xyz.shape(0), N = xyz.shape(1);
  expect(new_xyz, "new_xyz", {B, -1, 3});
  const int64_t M = new_xyz.shape(1);
  expect(idx, "idx", {B, M, -1});
  expect(count, "count", {B, M});
  const int64_t nsample = idx.shape(2);
  if (!(radius > 0) || !std::isfinite(radius)) throw ArgError("radius must be a positive finite number");
  if (nsample < 1) throw ArgError("nsample must be >= 1");
  if (N < 1) throw ArgError("xyz must hold at least one point");
  const float *a = xyz.data(), *c = new_xyz.data();
  int64_t *oi = wptr(idx, "idx"), *oc = wptr(count, "count");
  py::gil_scoped_release release;
  regnet::ball_query(a, c, B, N, M, radius, nsample, oi, oc, threads(nt));
}

void three_nn(Arr<float> unknown, Arr<float> known, Arr<float> dist2, Arr<int64_t> idx, int nt) {
  expect(unknown, "unknown", {-1, -1, 3});
  const int64_t B = unknown.shape(0), n = unknown.shape(1);
  expect(known, "known", {B, -1, 3});
  const int64_t m = known.shape(1);
  if (m < 3) throw ArgError("known must hold at least 3 points per batch, got " + std::to_string(m));
  expect(dist2, "dist2", {B, n, 3});
  expect(idx, "idx", {B, n, 3});
  const float *u = unknown.data(), *k = known.data();
  float* od = wptr(dist2, "dist2");
  int64_t* oi = wptr(idx, "idx");
  py::gil_scoped_release release;
  regnet::three_nn(u, k, B, n, m, od, oi, threads(nt));
}

void three_interpolate(Arr<float> features, Arr<int64_t> idx, Arr<float> weight, Arr<float> out, int nt) {
  expect(features, "features", {-1, -1, -1});
  const int64_t B = features.shape(0), C = features.shape(1), m = features.shape(2);
  expect(idx, "idx", {B, -1, 3});
  const int64_t n = idx.shape(1);
  expect(weight, "weight", {B, n, 3});
  expect(out, "out", {B, C, n});
  const float *f = features.data(), *w = weight.data();
  const int64_t* i = idx.data();
  float* o = wptr(out, "out");
  py::gil_scoped_release release;
  regnet::three_interpolate(f, i, w, B, C, m, n, o, threads(nt));
}

void three_interpolate_backward(Arr<float> grad_out, Arr<int64_t> idx, Arr<float> weight, Arr<float> grad_features,
                                int nt) {
  expect(grad_out, "grad_out", {-1, -1, -1});
  const int64_t B = grad_out.shape(0), C = grad_out.shape(1), n = grad_out.shape(2);
  expect(idx, "idx", {B, n, 3});
  expect(weight, "weight", {B, n, 3});
  expect(grad_features, "grad_features", {B, C, -1});
  const int64_t m = grad_features.shape(2);
  const float *g = grad_out.data(), *w = weight.data();
  const int64_t* i = idx.data();
  float* o = wptr(grad_features, "grad_features");
  py::gil_scoped_release release;
  regnet::three_interpolate_backward(g, i, w, B, C, m, n, o, threads(nt));
}

void group_points(Arr<float> features, Arr<int64_t> idx, Arr<float> out, int nt) {
  expect(features, "features", {-1, -1, -1});
  const int64_t B = features.shape(0), C = features.shape(1), N = features.shape(2);
  expect(idx, "idx", {B, -1, -1});
  const int64_t M = idx.shape(1), K = idx.shape(2);
  expect(out, "out", {B, C, M, K});
  const float* f = features.data();
  const int64_t* i = idx.data();
  float* o = wptr(out, "out");
  py::gil_scoped_release release;
  regnet::group_points(f, i, B, C, N, M * K, o, threads(nt));
}

void group_points_backward(Arr<float> grad_out, Arr<int64_t> idx, Arr<float> grad_features, int nt) {
  expect(grad_out, "grad_out", {-1, -1, -1, -1});
  const int64_t B = grad_out.shape(0), C = grad_out.shape(1), M = grad_out.shape(2), K = grad_out.shape(3);
  expect(idx, "idx", {B, M, K});
  expect(grad_features, "grad_features", {B, C, -1});
  const int64_t N = grad_features.shape(2);
  const float* g = grad_out.data();
  const int64_t* i = idx.data();
  float* o = wptr(grad_features, "grad_features");
  py::gil_scoped_release release;
  regnet::group_points_backward(g, i, B, C, N, M * K, o, threads(nt));
}

void crop_closing_area(Arr<float> xyz, Arr<float> center, Arr<float> rotation, Arr<float> box_min, Arr<float> box_max,
                       Arr<float> local_xyz, Arr<int64_t> idx, Arr<int64_t> count, int nt) {
  expect(xyz, "xyz", {-1, -1, 3});
  const int64_t B = xyz.shape(0), N = xyz.shape(1);
  expect(center, "center", {B, -1, 3});
  const int64_t K = center.shape(1);
  expect(rotation, "rotation", {B, K, 3, 3});
  expect(box_min, "box_min", {3});
  expect(box_max, "box_max", {3});
  expect(idx, "idx", {B, K, -1});
  const int64_t P = idx.shape(2);
  if (P < 1) throw ArgError("max_points must be >= 1");
  expect(local_xyz, "local_xyz", {B, K, P, 3});
  expect(count, "count", {B, K});
  const float *p = xyz.data(), *c = center.data(), *r = rotation.data(), *lo = box_min.data(), *hi = box_max.data();
  for (int d = 0; d < 3; ++d)
    if (!(std::isfinite(lo[d]) && std::isfinite(hi[d]) && lo[d] < hi[d]))
      throw ArgError("box_min must be finite and strictly below box_max in every axis");
  float* ol = wptr(local_xyz, "local_xyz");
  int64_t *oi = wptr(idx, "idx"), *oc = wptr(count, "count");
  py::gil_scoped_release release;
  regnet::crop_closing_area(p, c, r, lo, hi, B, N, K, P, ol, oi, oc, threads(nt));
}

void gripper_point_counts(Arr<float> xyz, Arr<float> center, Arr<float> rotation, Arr<float> boxes,
                          Arr<int64_t> counts, int nt) {
  expect(xyz, "xyz", {-1, -1, 3});
  const int64_t B = xyz.shape(0), N = xyz.shape(1);
  expect(center, "center", {B, -1, 3});
  const int64_t K = center.shape(1);
  expect(rotation, "rotation", {B, K, 3, 3});
  expect(boxes, "boxes", {-1, 2, 3});
  const int64_t P = boxes.shape(0);
  expect(counts, "counts", {B, K, P});
  const float *p = xyz.data(), *c = center.data(), *r = rotation.data(), *bx = boxes.data();
  for (int64_t q = 0; q < P; ++q)
    for (int d = 0; d < 3; ++d)
      if (!(std::isfinite(bx[6 * q + d]) && std::isfinite(bx[6 * q + 3 + d]) && bx[6 * q + d] < bx[6 * q + 3 + d]))
        throw ArgError("boxes[" + std::to_string(q) + "] must be finite with min strictly below max in every axis");
  int64_t* o = wptr(counts, "counts");
  py::gil_scoped_release release;
  regnet::gripper_point_counts(p, c, r, bx, B, N, K, P, o, threads(nt));
}

}  // namespace

PYBIND11_MODULE(_C, m) {
  m.doc() = "regnet CPU point-cloud kernels (C++17/Eigen-free hot loops, pybind11, no libtorch)";
  py::register_exception<ArgError>(m, "KernelArgumentError", PyExc_ValueError);
  m.attr("api_version") = kApiVersion;
  m.attr("source_hash") = REGNET_SOURCE_HASH;
  const auto nc = [](const char* n) { return py::arg(n).noconvert(); };
  m.def("furthest_point_sample", &fps, nc("xyz"), nc("out"), py::arg("num_threads"));
  m.def("ball_query", &ball_query, nc("xyz"), nc("new_xyz"), py::arg("radius"), nc("idx"), nc("count"),
        py::arg("num_threads"));
  m.def("three_nn", &three_nn, nc("unknown"), nc("known"), nc("dist2"), nc("idx"), py::arg("num_threads"));
  m.def("three_interpolate", &three_interpolate, nc("features"), nc("idx"), nc("weight"), nc("out"),
        py::arg("num_threads"));
  m.def("three_interpolate_backward", &three_interpolate_backward, nc("grad_out"), nc("idx"), nc("weight"),
        nc("grad_features"), py::arg("num_threads"));
  m.def("group_points", &group_points, nc("features"), nc("idx"), nc("out"), py::arg("num_threads"));
  m.def("group_points_backward", &group_points_backward, nc("grad_out"), nc("idx"), nc("grad_features"),
        py::arg("num_threads"));
  m.def("crop_closing_area", &crop_closing_area, nc("xyz"), nc("center"), nc("rotation"), nc("box_min"),
        nc("box_max"), nc("local_xyz"), nc("idx"), nc("count"), py::arg("num_threads"));
  m.def("gripper_point_counts", &gripper_point_counts, nc("xyz"), nc("center"), nc("rotation"), nc("boxes"),
        nc("counts"), py::arg("num_threads"));
}
