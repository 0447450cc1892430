// Raw-pointer entry points of the regnet CPU kernels. Every array is
// C-contiguous; shapes are validated by the bindings (module.cpp) before these
// run, index ranges and finiteness by the kernels themselves (ArgError).
#pragma once
#include <cstdint>

namespace regnet {

// xyz (B,N,3) -> out (B,npoint)
void furthest_point_sample(const float* xyz, int64_t B, int64_t N, int64_t npoint, int64_t* out, int num_threads);

// xyz (B,N,3), new_xyz (B,M,3) -> idx (B,M,nsample), count (B,M)
void ball_query(const float* xyz, const float* new_xyz, int64_t B, int64_t N, int64_t M, float radius,
                int64_t nsample, int64_t* idx, int64_t* count, int num_threads);

// unknown (B,n,3), known (B,m,3) -> dist2 (B,n,3), idx (B,n,3)
void three_nn(const float* unknown, const float* known, int64_t B, int64_t n, int64_t m, float* dist2,
              int64_t* idx, int num_threads);

// features (B,C,m), idx/weight (B,n,3) -> out (B,C,n)
void three_interpolate(const float* features, const int64_t* idx, const float* weight, int64_t B, int64_t C,
                       int64_t m, int64_t n, float* out, int num_threads);
void three_interpolate_backward(const float* grad_out, const int64_t* idx, const float* weight, int64_t B,
                                int64_t C, int64_t m, int64_t n, float* grad_features, int num_threads);

// features (B,C,N), idx (B,M,K) flattened to MK = M*K -> out (B,C,M,K)
void group_points(const float* features, const int64_t* idx, int64_t B, int64_t C, int64_t N, int64_t MK,
                  float* out, int num_threads);
void group_points_backward(const float* grad_out, const int64_t* idx, int64_t B, int64_t C, int64_t N, int64_t MK,
                           float* grad_features, int num_threads);

// xyz (B,N,3), center (B,K,3), rotation (B,K,3,3), box (3)+(3)
//   -> local_xyz (B,K,max_points,3), idx (B,K,max_points), count (B,K)
void crop_closing_area(const float* xyz, const float* center, const float* rotation, const float* box_min,
                       const float* box_max, int64_t B, int64_t N, int64_t K, int64_t max_points, float* local_xyz,
                       int64_t* idx, int64_t* count, int num_threads);

// xyz (B,N,3), center (B,K,3), rotation (B,K,3,3), boxes (P,2,3) -> counts (B,K,P)
void gripper_point_counts(const float* xyz, const float* center, const float* rotation, const float* boxes,
                          int64_t B, int64_t N, int64_t K, int64_t P, int64_t* counts, int num_threads);

}  // namespace regnet
