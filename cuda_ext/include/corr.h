// corr: patch-to-frame correlation (DPVO's altcorr.corr), forward and backward.
//
// corr_forward(fmap1, fmap2, coords, ii, jj, radius, kept_edges)
//   fmap1:  (B, K, C, P, P) patch features (any strides; read channels-last).
//   fmap2:  (B, N, C, H, W) frame features of one pyramid level (read channels-last: pass a
//           tensor whose storage is (B, N, H, W, C) to skip the transposing copy).
//   coords: (B, E, 2, P, P) reprojected patch pixels (x, y) in fmap2 pixels, in the op-math
//           dtype of fmap1 (float64 for float64, float32 for float32, float16 and bfloat16:
//           half-precision coordinates would lose the sub-pixel part at map sizes of 100+).
//   Half types (float16, bfloat16): the taps' dot products and the blend accumulate in float32
//   and the result is rounded once to the maps' dtype; so are the backward's gradients.
//   ii:     (E,) int64 patch index into fmap1;  jj: (E,) int64 frame index into fmap2.
//   radius: r >= 0; T = 2r + 2 integer taps per axis, D = 2r + 1 outputs per axis.
//   kept_edges: optional (E',) int64 edge indices whose feature gradients the backward
//           propagates (the training "dropout"); ignored by the forward.
//   Returns (B, E, D, D, P, P): out[b, e, ox, oy, u, v] is the bilinear blend, with the
//   fractional parts of (x, y), of the T x T dot products
//   <fmap1[b, ii[e], :, u, v], fmap2[b, jj[e], :, floor(y) - r + a, floor(x) - r + c]>
//   (0 for taps outside the map), evaluated at offset (ox - r, oy - r).
//
// corr_backward(grad, fmap1, fmap2, coords, ii, jj, radius, kept_edges)
//   grad: (B, E, D, D, P, P). Returns (grad_fmap1, grad_fmap2) with the shapes of fmap1 and
//   fmap2 (channels-last storage); only the edges in kept_edges (all when absent) contribute.
//   The coordinates get no gradient.
#pragma once
#include <torch/extension.h>

#include "checks.h"

#include <optional>
#include <tuple>

at::Tensor corr_forward_cpu(const at::Tensor& fmap1, const at::Tensor& fmap2, const at::Tensor& coords,
                            const at::Tensor& ii, const at::Tensor& jj, int64_t radius,
                            const std::optional<at::Tensor>& kept_edges);
std::tuple<at::Tensor, at::Tensor> corr_backward_cpu(const at::Tensor& grad, const at::Tensor& fmap1,
                                                     const at::Tensor& fmap2, const at::Tensor& coords,
                                                     const at::Tensor& ii, const at::Tensor& jj, int64_t radius,
                                                     const std::optional<at::Tensor>& kept_edges);

namespace autoloop {

// Sizes of one correlation problem, read (and checked) from the op's arguments.
struct CorrSizes {
  int64_t B, K, C, P, N, H, W, E, radius, T, D;
};

// TORCH_CHECKs shared by the CPU and CUDA halves: ranks, shapes, dtypes, index ranges are the
// caller's (Python face's) job except where cheap; every message names the argument.
inline CorrSizes corr_check_inputs(const at::Tensor& fmap1, const at::Tensor& fmap2, const at::Tensor& coords,
                                   const at::Tensor& ii, const at::Tensor& jj, int64_t radius,
                                   const std::optional<at::Tensor>& kept_edges) {
  TORCH_CHECK(fmap1.dim() == 5 && fmap1.size(3) == fmap1.size(4),
              "fmap1 must have shape (B, K, C, P, P), got ", fmap1.sizes());
  TORCH_CHECK(fmap2.dim() == 5, "fmap2 must have shape (B, N, C, H, W), got ", fmap2.sizes());
  TORCH_CHECK(at::isFloatingType(fmap1.scalar_type()), "fmap1 must be floating point, got ", fmap1.scalar_type());
  TORCH_CHECK(fmap2.scalar_type() == fmap1.scalar_type(), "fmap1 and fmap2 must share a dtype, got ",
              fmap1.scalar_type(), " and ", fmap2.scalar_type());
  autoloop::check_opmath_dtype(coords, fmap1);
  TORCH_CHECK(fmap2.size(0) == fmap1.size(0) && fmap2.size(2) == fmap1.size(2),
              "fmap2 (B, N, C, H, W) must share B and C with fmap1 ", fmap1.sizes(), ", got ", fmap2.sizes());
  TORCH_CHECK(ii.dim() == 1 && jj.dim() == 1 && ii.size(0) == jj.size(0),
              "ii and jj must be (E,) vectors of equal length, got ", ii.sizes(), " and ", jj.sizes());
  TORCH_CHECK(ii.scalar_type() == at::kLong && jj.scalar_type() == at::kLong, "ii and jj must be int64, got ",
              ii.scalar_type(), " and ", jj.scalar_type());
  CorrSizes s;
  s.B = fmap1.size(0), s.K = fmap1.size(1), s.C = fmap1.size(2), s.P = fmap1.size(3);
  s.N = fmap2.size(1), s.H = fmap2.size(3), s.W = fmap2.size(4), s.E = ii.size(0);
  TORCH_CHECK(coords.dim() == 5 && coords.size(0) == s.B && coords.size(1) == s.E && coords.size(2) == 2 &&
                  coords.size(3) == s.P && coords.size(4) == s.P,
              "coords must have shape (B, E, 2, P, P) = (", s.B, ", ", s.E, ", 2, ", s.P, ", ", s.P, "), got ",
              coords.sizes());
  TORCH_CHECK(radius >= 0 && radius <= 15, "radius must be in [0, 15], got ", radius);
  if (kept_edges.has_value()) {
    TORCH_CHECK(kept_edges->dim() == 1 && kept_edges->scalar_type() == at::kLong,
                "kept_edges must be an (E',) int64 vector of edge indices, got ", kept_edges->sizes(), " ",
                kept_edges->scalar_type());
    TORCH_CHECK(kept_edges->device() == ii.device(), "kept_edges must be on the device of ii");
  }
  TORCH_CHECK(fmap2.device() == fmap1.device() && coords.device() == fmap1.device() &&
                  ii.device() == fmap1.device() && jj.device() == fmap1.device(),
              "fmap1, fmap2, coords, ii and jj must be on one device");
  s.radius = radius, s.T = 2 * radius + 2, s.D = 2 * radius + 1;
  return s;
}

// The backward's extra checks, shared by the CPU and CUDA halves: grad is (B, E, D, D, P, P)
// in the maps' dtype.
inline void corr_check_grad(const at::Tensor& grad, const at::Tensor& fmap1, const CorrSizes& s) {
  TORCH_CHECK(grad.dim() == 6 && grad.size(0) == s.B && grad.size(1) == s.E && grad.size(2) == s.D &&
                  grad.size(3) == s.D && grad.size(4) == s.P && grad.size(5) == s.P,
              "grad must have shape (B, E, D, D, P, P) = (", s.B, ", ", s.E, ", ", s.D, ", ", s.D, ", ", s.P, ", ",
              s.P, "), got ", grad.sizes());
  TORCH_CHECK(grad.scalar_type() == fmap1.scalar_type(), "grad and fmap1 must have the same dtype, got ",
              grad.scalar_type(), " and ", fmap1.scalar_type());
  TORCH_CHECK(grad.device() == fmap1.device(), "grad must be on the device of fmap1");
}

}  // namespace autoloop
