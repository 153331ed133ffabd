// CPU half of patchify: parallel over patches in the forward pass and over channels in the
// backward pass (each thread owns whole channels, so the scatter needs no atomics).
// Half types: taps read in the map's dtype, weights, centres and sums in float32 (op-math),
// the gradient accumulated in float32 and rounded once.
#include <ATen/OpMathType.h>
#include <ATen/Parallel.h>
#include <cmath>

#include "../include/checks.h"
#include "../include/patchify.h"

namespace {

// One tap of a map with row stride sh and column stride sw, 0 outside the map.
template <typename scalar_t, typename A = at::opmath_type<scalar_t>>
inline A tap(const scalar_t* plane, int64_t row, int64_t col, int64_t H, int64_t W, int64_t sh, int64_t sw) {
  return (row >= 0 && row < H && col >= 0 && col < W) ? static_cast<A>(plane[row * sh + col * sw]) : A(0);
}

void check_inputs(const at::Tensor& fmap, const at::Tensor& coords, int64_t radius) {
  AUTOLOOP_CHECK_CPU(fmap);
  AUTOLOOP_CHECK_CPU(coords);
  AUTOLOOP_CHECK_DIM(fmap, 4);
  AUTOLOOP_CHECK_DIM(coords, 3);
  AUTOLOOP_CHECK_FLOAT(fmap);
  autoloop::check_opmath_dtype(coords, fmap);
  TORCH_CHECK(coords.size(0) == fmap.size(0) && coords.size(2) == 2,
              "coords must have shape (B, M, 2) with B = fmap.size(0) = ", fmap.size(0), ", got ", coords.sizes());
  TORCH_CHECK(radius >= 0, "radius must be >= 0, got ", radius);
}

}  // namespace

at::Tensor patchify_forward_cpu(const at::Tensor& fmap_in, const at::Tensor& coords_in, int64_t radius) {
  check_inputs(fmap_in, coords_in, radius);
  // read in place with its strides: a channels-last map (the inference encoders' output)
  // would otherwise be transposed whole for a few windows
  const auto& fmap = fmap_in;
  const auto coords = coords_in.contiguous();
  const int64_t B = fmap.size(0), C = fmap.size(1), H = fmap.size(2), W = fmap.size(3);
  const int64_t sb = fmap.stride(0), sc = fmap.stride(1), sh = fmap.stride(2), sw = fmap.stride(3);
  const int64_t M = coords.size(1), D = 2 * radius + 1;
  auto out = at::empty({B, M, C, D, D}, fmap.options());

  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, fmap.scalar_type(), "patchify_forward_cpu", [&] {
    using A = at::opmath_type<scalar_t>;
    const scalar_t* fmap_p = fmap.data_ptr<scalar_t>();
    const A* coords_p = coords.data_ptr<A>();
    scalar_t* out_p = out.data_ptr<scalar_t>();
    at::parallel_for(0, B * M, 1, [&](int64_t begin, int64_t end) {
      for (int64_t bm = begin; bm < end; ++bm) {
        const int64_t b = bm / M;
        const A x = coords_p[bm * 2 + 0], y = coords_p[bm * 2 + 1];
        const A x0 = std::floor(x), y0 = std::floor(y);
        const A fx = x - x0, fy = y - y0;
        const int64_t col0 = static_cast<int64_t>(x0) - radius, row0 = static_cast<int64_t>(y0) - radius;
        for (int64_t c = 0; c < C; ++c) {
          const scalar_t* plane = fmap_p + b * sb + c * sc;
          scalar_t* dst = out_p + (bm * C + c) * D * D;
          for (int64_t i = 0; i < D; ++i) {
            for (int64_t j = 0; j < D; ++j) {
              const int64_t r = row0 + i, q = col0 + j;
              dst[i * D + j] = static_cast<scalar_t>((1 - fy) * (1 - fx) * tap(plane, r, q, H, W, sh, sw) +
                                                     (1 - fy) * fx * tap(plane, r, q + 1, H, W, sh, sw) +
                                                     fy * (1 - fx) * tap(plane, r + 1, q, H, W, sh, sw) +
                                                     fy * fx * tap(plane, r + 1, q + 1, H, W, sh, sw));
            }
          }
        }
      }
    });
  });
  return out;
}

at::Tensor patchify_backward_cpu(const at::Tensor& grad_in, const at::Tensor& coords_in, int64_t radius,
                                 int64_t height, int64_t width) {
  AUTOLOOP_CHECK_CPU(grad_in);
  AUTOLOOP_CHECK_DIM(grad_in, 5);
  const int64_t D = 2 * radius + 1;
  TORCH_CHECK(grad_in.size(3) == D && grad_in.size(4) == D, "grad must have shape (B, M, C, ", D, ", ", D,
              "), got ", grad_in.sizes());
  AUTOLOOP_CHECK_FLOAT(grad_in);
  const auto grad = grad_in.contiguous();
  const auto opmath = at::toOpMathType(grad.scalar_type());
  const auto coords = coords_in.contiguous().to(opmath);
  const int64_t B = grad.size(0), M = grad.size(1), C = grad.size(2), H = height, W = width;
  auto grad_fmap = at::zeros({B, C, H, W}, grad.options().dtype(opmath));  // accumulated in op-math

  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, grad.scalar_type(), "patchify_backward_cpu", [&] {
    using A = at::opmath_type<scalar_t>;
    const scalar_t* grad_p = grad.data_ptr<scalar_t>();
    const A* coords_p = coords.data_ptr<A>();
    A* gf_p = grad_fmap.data_ptr<A>();
    at::parallel_for(0, B * C, 1, [&](int64_t begin, int64_t end) {
      for (int64_t bc = begin; bc < end; ++bc) {
        const int64_t b = bc / C, c = bc % C;
        A* plane = gf_p + bc * H * W;
        auto add = [&](int64_t r, int64_t q, A v) {
          if (r >= 0 && r < H && q >= 0 && q < W) plane[r * W + q] += v;
        };
        for (int64_t m = 0; m < M; ++m) {
          const int64_t bm = b * M + m;
          const A x = coords_p[bm * 2 + 0], y = coords_p[bm * 2 + 1];
          const A x0 = std::floor(x), y0 = std::floor(y);
          const A fx = x - x0, fy = y - y0;
          const int64_t col0 = static_cast<int64_t>(x0) - radius, row0 = static_cast<int64_t>(y0) - radius;
          const scalar_t* g = grad_p + (bm * C + c) * D * D;
          for (int64_t i = 0; i < D; ++i) {
            for (int64_t j = 0; j < D; ++j) {
              const A v = static_cast<A>(g[i * D + j]);
              const int64_t r = row0 + i, q = col0 + j;
              add(r, q, (1 - fy) * (1 - fx) * v);
              add(r, q + 1, (1 - fy) * fx * v);
              add(r + 1, q, fy * (1 - fx) * v);
              add(r + 1, q + 1, fy * fx * v);
            }
          }
        }
      }
    });
  });
  return grad_fmap.scalar_type() == grad.scalar_type() ? grad_fmap : grad_fmap.to(grad.scalar_type());
}

TORCH_LIBRARY_IMPL(autoloop, CPU, m) {
  m.impl("patchify_forward", &patchify_forward_cpu);
  m.impl("patchify_backward", &patchify_backward_cpu);
}
