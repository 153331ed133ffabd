// CUDA half of patchify: one thread per output element in the forward pass; the backward
// pass scatters with atomicAdd (windows of different patches may overlap). Half types: taps
// read in the map's dtype, centres, weights and sums in op-math (float32), the gradient
// accumulated in op-math and rounded once.
#include <ATen/OpMathType.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/extension.h>

#include "../include/checks.h"

namespace {

template <typename scalar_t, typename A = at::opmath_type<scalar_t>>
__device__ inline A tap(const scalar_t* plane, int64_t row, int64_t col, int64_t H, int64_t W) {
  return (row >= 0 && row < H && col >= 0 && col < W) ? static_cast<A>(plane[row * W + col]) : A(0);
}

template <typename scalar_t, typename A>
__global__ void patchify_forward_kernel(const scalar_t* __restrict__ fmap, const A* __restrict__ coords,
                                        scalar_t* __restrict__ out, int64_t B, int64_t M, int64_t C, int64_t H,
                                        int64_t W, int64_t radius) {
  const int64_t D = 2 * radius + 1;
  const int64_t total = B * M * C * D * D;
  for (int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; idx < total;
       idx += (int64_t)blockDim.x * gridDim.x) {
    const int64_t j = idx % D, i = (idx / D) % D, c = (idx / (D * D)) % C, bm = idx / (D * D * C);
    const int64_t b = bm / M;
    const A x = coords[bm * 2 + 0], y = coords[bm * 2 + 1];
    const A x0 = floor(x), y0 = floor(y);
    const A fx = x - x0, fy = y - y0;
    const int64_t r = static_cast<int64_t>(y0) - radius + i, q = static_cast<int64_t>(x0) - radius + j;
    const scalar_t* plane = fmap + (b * C + c) * H * W;
    out[idx] = static_cast<scalar_t>((1 - fy) * (1 - fx) * tap(plane, r, q, H, W) +
                                     (1 - fy) * fx * tap(plane, r, q + 1, H, W) +
                                     fy * (1 - fx) * tap(plane, r + 1, q, H, W) +
                                     fy * fx * tap(plane, r + 1, q + 1, H, W));
  }
}

template <typename scalar_t, typename A>
__global__ void patchify_backward_kernel(const scalar_t* __restrict__ grad, const A* __restrict__ coords,
                                         A* __restrict__ grad_fmap, int64_t B, int64_t M, int64_t C,
                                         int64_t H, int64_t W, int64_t radius) {
  const int64_t D = 2 * radius + 1;
  const int64_t total = B * M * C * D * D;
  for (int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; idx < total;
       idx += (int64_t)blockDim.x * gridDim.x) {
    const int64_t j = idx % D, i = (idx / D) % D, c = (idx / (D * D)) % C, bm = idx / (D * D * C);
    const int64_t b = bm / M;
    const A x = coords[bm * 2 + 0], y = coords[bm * 2 + 1];
    const A x0 = floor(x), y0 = floor(y);
    const A fx = x - x0, fy = y - y0;
    const int64_t r = static_cast<int64_t>(y0) - radius + i, q = static_cast<int64_t>(x0) - radius + j;
    A* plane = grad_fmap + (b * C + c) * H * W;
    const A v = static_cast<A>(grad[idx]);
    const A w[4] = {(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx};
    const int64_t rr[4] = {r, r, r + 1, r + 1}, qq[4] = {q, q + 1, q, q + 1};
    for (int k = 0; k < 4; ++k) {
      if (rr[k] >= 0 && rr[k] < H && qq[k] >= 0 && qq[k] < W) atomicAdd(plane + rr[k] * W + qq[k], w[k] * v);
    }
  }
}

inline int blocks_for(int64_t total, int threads) {
  return static_cast<int>(std::min<int64_t>((total + threads - 1) / threads, 65535));
}

}  // namespace

at::Tensor patchify_forward_cuda(const at::Tensor& fmap_in, const at::Tensor& coords_in, int64_t radius) {
  AUTOLOOP_CHECK_CUDA(fmap_in);
  AUTOLOOP_CHECK_CUDA(coords_in);
  AUTOLOOP_CHECK_DIM(fmap_in, 4);
  AUTOLOOP_CHECK_DIM(coords_in, 3);
  AUTOLOOP_CHECK_FLOAT(fmap_in);
  autoloop::check_opmath_dtype(coords_in, fmap_in);
  TORCH_CHECK(radius >= 0, "radius must be >= 0, got ", radius);
  const c10::cuda::CUDAGuard guard(fmap_in.device());
  const auto fmap = fmap_in.contiguous();
  const auto coords = coords_in.contiguous();
  const int64_t B = fmap.size(0), C = fmap.size(1), H = fmap.size(2), W = fmap.size(3);
  const int64_t M = coords.size(1), D = 2 * radius + 1;
  auto out = at::empty({B, M, C, D, D}, fmap.options());
  const int64_t total = out.numel();
  if (total == 0) return out;
  const int threads = 256;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, fmap.scalar_type(), "patchify_forward_cuda", [&] {
    using A = at::opmath_type<scalar_t>;
    patchify_forward_kernel<scalar_t, A><<<blocks_for(total, threads), threads, 0, c10::cuda::getCurrentCUDAStream()>>>(
        fmap.data_ptr<scalar_t>(), coords.data_ptr<A>(), out.data_ptr<scalar_t>(), B, M, C, H, W, radius);
  });
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out;
}

at::Tensor patchify_backward_cuda(const at::Tensor& grad_in, const at::Tensor& coords_in, int64_t radius,
                                  int64_t height, int64_t width) {
  AUTOLOOP_CHECK_CUDA(grad_in);
  AUTOLOOP_CHECK_DIM(grad_in, 5);
  AUTOLOOP_CHECK_FLOAT(grad_in);
  const c10::cuda::CUDAGuard guard(grad_in.device());
  const auto grad = grad_in.contiguous();
  const auto opmath = at::toOpMathType(grad.scalar_type());
  const auto coords = coords_in.contiguous().to(opmath);
  const int64_t B = grad.size(0), M = grad.size(1), C = grad.size(2);
  auto grad_fmap = at::zeros({B, C, height, width}, grad.options().dtype(opmath));  // op-math accumulator
  const int64_t total = grad.numel();
  if (total > 0) {
    const int threads = 256;
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, grad.scalar_type(), "patchify_backward_cuda", [&] {
      using A = at::opmath_type<scalar_t>;
      patchify_backward_kernel<scalar_t, A>
          <<<blocks_for(total, threads), threads, 0, c10::cuda::getCurrentCUDAStream()>>>(
              grad.data_ptr<scalar_t>(), coords.data_ptr<A>(), grad_fmap.data_ptr<A>(), B, M, C, height, width,
              radius);
    });
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }
  return grad_fmap.scalar_type() == grad.scalar_type() ? grad_fmap : grad_fmap.to(grad.scalar_type());
}

TORCH_LIBRARY_IMPL(autoloop, CUDA, m) {
  m.impl("patchify_forward", &patchify_forward_cuda);
  m.impl("patchify_backward", &patchify_backward_cuda);
}
