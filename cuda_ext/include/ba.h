// ba: Gauss-Newton bundle adjustment over the patch graph. The contract is the docstring of
// autoloop/ops/ba.py (ba_reference, the pure-PyTorch twin the tests hold this kernel to).
//
// ba(poses, patches, intrinsics, targets, weights, ii, jj, kk, t0, t1, iterations, lmbda, ep,
//    bounds, max_residual, depth_update, structure_only) -> (poses, patches)
//   poses:      (N, 7) world-to-camera SE3 [t, q_xyzw], floating (float32 / float64).
//   patches:    (M, 3, P, P) channels (x, y, inverse depth); only the centre pixel enters BA.
//   intrinsics: (N, 4) (fx, fy, cx, cy) per frame (the source frame back-projects, the
//               target frame projects).
//   targets:    (E, 2) target centre (x, y) in frame jj;  weights: (E, 2) confidences.
//   ii, jj, kk: (E,) int64 source frame, target frame, patch.
//   t0, t1:     free poses are t0 <= index < t1 (clipped to [0, N]); the others are fixed.
//   iterations, lmbda (depth damping), ep (pose damping), bounds (xmin, ymin, xmax, ymax) or
//   None for (-64, -64, 2 cx + 64, 2 cy + 64) of frame jj, max_residual, depth_update
//   ("clamp": [1e-3, 10]; "reset": > 20 -> 1, then >= 1e-4), structure_only.
//   Returns new (N, 7) poses and (M, 3, P, P) patches; poses outside [t0, t1) and patches no
//   edge refers to are copied unchanged. All arithmetic is done in float64.
// Per iteration: residual r = target - proj(centre); an edge is valid when the homogeneous Z
// of its centre in frame jj is > 0.2, ||r||_2 < max_residual and the projection lies strictly
// inside bounds (invalid edges contribute nothing); with W = diag(weights) the normal
// equations B (poses), E (poses x depths), C (depths), v, w are assembled, Q = 1/(C + lmbda),
// S = B - E Q E^T, y = v - E Q w, S_ii += ep + 1e-4 S_ii, S dX = y by Cholesky (dX = 0 if it
// fails), dZ = Q (w - E^T dX); free poses <- Exp(dX) G, inverse depths += dZ, then bounded.
#pragma once
#include <torch/extension.h>

#include <optional>
#include <string_view>
#include <tuple>

#include "se3.h"

std::tuple<at::Tensor, at::Tensor> ba_cpu(const at::Tensor& poses, const at::Tensor& patches,
                                          const at::Tensor& intrinsics, const at::Tensor& targets,
                                          const at::Tensor& weights, const at::Tensor& ii, const at::Tensor& jj,
                                          const at::Tensor& kk, int64_t t0, int64_t t1, int64_t iterations,
                                          double lmbda, double ep, std::optional<at::ArrayRef<double>> bounds,
                                          double max_residual, c10::string_view depth_update, bool structure_only);

namespace autoloop {

struct BaSizes {
  int64_t N, M, P, E, t0, t1;
  bool clamp_depth;  // depth_update == "clamp" (else "reset")
};

inline BaSizes ba_check_inputs(const at::Tensor& poses, const at::Tensor& patches, const at::Tensor& intrinsics,
                               const at::Tensor& targets, const at::Tensor& weights, const at::Tensor& ii,
                               const at::Tensor& jj, const at::Tensor& kk, int64_t t0, int64_t t1,
                               int64_t iterations, std::optional<at::ArrayRef<double>> bounds,
                               c10::string_view depth_update) {
  TORCH_CHECK(poses.dim() == 2 && poses.size(1) == 7, "poses must have shape (N, 7), got ", poses.sizes());
  TORCH_CHECK(at::isFloatingType(poses.scalar_type()), "poses must be floating point, got ", poses.scalar_type());
  const int64_t N = poses.size(0);
  TORCH_CHECK(patches.dim() == 4 && patches.size(1) == 3 && patches.size(2) == patches.size(3) && patches.size(2) > 0,
              "patches must have shape (M, 3, P, P), got ", patches.sizes());
  TORCH_CHECK(intrinsics.dim() == 2 && intrinsics.size(0) == N && intrinsics.size(1) == 4,
              "intrinsics must have shape (N, 4) = (", N, ", 4), got ", intrinsics.sizes());
  TORCH_CHECK(ii.dim() == 1 && jj.dim() == 1 && kk.dim() == 1 && ii.size(0) == jj.size(0) && ii.size(0) == kk.size(0),
              "ii, jj and kk must be (E,) vectors of equal length, got ", ii.sizes(), ", ", jj.sizes(), ", ",
              kk.sizes());
  const int64_t E = ii.size(0);
  TORCH_CHECK(targets.dim() == 2 && targets.size(0) == E && targets.size(1) == 2,
              "targets must have shape (E, 2) = (", E, ", 2), got ", targets.sizes());
  TORCH_CHECK(weights.dim() == 2 && weights.size(0) == E && weights.size(1) == 2,
              "weights must have shape (E, 2) = (", E, ", 2), got ", weights.sizes());
  for (const at::Tensor* t : {&patches, &intrinsics, &targets, &weights})
    TORCH_CHECK(t->scalar_type() == poses.scalar_type() && t->device() == poses.device(),
                "patches, intrinsics, targets and weights must have the dtype and device of poses (",
                poses.scalar_type(), ", ", poses.device(), "), got ", t->scalar_type(), ", ", t->device());
  for (const at::Tensor* t : {&ii, &jj, &kk})
    TORCH_CHECK(t->scalar_type() == at::kLong && t->device() == poses.device(),
                "ii, jj and kk must be int64 tensors on the device of poses, got ", t->scalar_type(), " on ",
                t->device());
  TORCH_CHECK(t0 >= 0 && t1 <= N, "the free-pose window [t0, t1) = [", t0, ", ", t1, ") must lie inside [0, ", N,
              "]");
  TORCH_CHECK(iterations >= 0, "iterations must be >= 0, got ", iterations);
  TORCH_CHECK(!bounds.has_value() || bounds->size() == 4, "bounds must be (xmin, ymin, xmax, ymax), got ",
              bounds.has_value() ? bounds->size() : 0, " values");
  TORCH_CHECK(depth_update == "clamp" || depth_update == "reset", "depth_update must be 'clamp' or 'reset', got '",
              std::string(depth_update), "'");
  return {N, patches.size(0), patches.size(2), E, t0, t1, depth_update == "clamp"};
}

// Residual and target-pose Jacobians of one edge's patch centre, given the relative pose
// gij = Gj Gi^-1 (see autoloop/geometry/patch_transform.py): ki, kj the intrinsics of the
// source and target frame, centre (x, y, inverse depth), box (xmin, ymin, xmax, ymax).
// Returns whether the edge is valid; only then are r (2), Jj (2 x 6 row-major, left
// perturbation of Gj) and Jz (2) written. The source-pose Jacobian is Ji = -Jj Adj(gij).
template <typename T>
AUTOLOOP_HD bool linearize_centre(const T* gij, const T* ki, const T* kj, const T* centre, const T* target,
                                  const T* box, T max_residual, T* r, T* Jj, T* Jz) {
  const T p0[3] = {(centre[0] - ki[2]) / ki[0], (centre[1] - ki[3]) / ki[1], T(1)};
  const T d = centre[2];
  T p1[3];
  se3::quat_rotate(gij + 3, p0, p1);
  const T X = p1[0] + d * gij[0], Y = p1[1] + d * gij[1], Z = p1[2] + d * gij[2], W = d;
  const T zc = Z < T(0.1) ? T(0.1) : Z;  // projection clamps Z (NaN stays NaN: the edge is invalid)
  const T u = kj[0] * X / zc + kj[2], v = kj[1] * Y / zc + kj[3];
  const T r0 = target[0] - u, r1 = target[1] - v;
  // the residual gate is on the Euclidean norm, as in both of upstream's BAs
  if (!(Z > T(0.2) && sqrt(r0 * r0 + r1 * r1) < max_residual && u > box[0] && v > box[1] && u < box[2] &&
        v < box[3]))
    return false;
  r[0] = r0, r[1] = r1;
  const T q = T(1) / Z, fx = kj[0], fy = kj[1];
  Jj[0] = fx * W * q, Jj[1] = 0, Jj[2] = -fx * X * W * q * q;
  Jj[3] = -fx * X * Y * q * q, Jj[4] = fx * (1 + X * X * q * q), Jj[5] = -fx * Y * q;
  Jj[6] = 0, Jj[7] = fy * W * q, Jj[8] = -fy * Y * W * q * q;
  Jj[9] = -fy * (1 + Y * Y * q * q), Jj[10] = fy * X * Y * q * q, Jj[11] = fy * X * q;
  Jz[0] = fx * (gij[0] * q - X * gij[2] * q * q);
  Jz[1] = fy * (gij[1] * q - Y * gij[2] * q * q);
  return true;
}

// out (6) = -Adj^T a (6): maps a target-pose term to the source pose (since Ji = -Jj Adj).
template <typename T>
AUTOLOOP_HD void to_source_pose(const T* adj, const T* a, T* out) {
  for (int c = 0; c < 6; ++c) {
    T s = 0;
    for (int k = 0; k < 6; ++k) s += adj[k * 6 + c] * a[k];
    out[c] = -s;
  }
}

// linearize_centre plus the source-pose Jacobian Ji (2 x 6), from the two poses.
template <typename T>
AUTOLOOP_HD bool linearize_edge(const T* gi, const T* gj, const T* ki, const T* kj, const T* centre, const T* target,
                                const T* box, T max_residual, T* r, T* Ji, T* Jj, T* Jz) {
  T gi_inv[7], gij[7];
  se3::inverse(gi, gi_inv);
  se3::compose(gj, gi_inv, gij);
  if (!linearize_centre(gij, ki, kj, centre, target, box, max_residual, r, Jj, Jz)) return false;
  T adj[36];
  se3::adjoint(gij, adj);
  to_source_pose(adj, Jj, Ji);
  to_source_pose(adj, Jj + 6, Ji + 6);
  return true;
}

// The bounded inverse depth after an update (depth_update "clamp" or "reset").
template <typename T>
AUTOLOOP_HD T bound_depth(T d, bool clamp_depth) {
  if (clamp_depth) {
    d = d < T(1e-3) ? T(1e-3) : d;
    return d > T(10) ? T(10) : d;
  }
  d = d > T(20) ? T(1) : d;
  return d < T(1e-4) ? T(1e-4) : d;
}

}  // namespace autoloop
