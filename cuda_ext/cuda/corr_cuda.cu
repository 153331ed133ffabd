// CUDA half of corr (see include/corr.h for the semantics).
//
// Both feature maps are read channels-last, so a warp reading one tap's C-vector is coalesced.
// Forward: one block per (b, e, pixel); each warp computes whole tap dot products (lanes over
// channels, then a shuffle reduction) into shared memory, then the block blends to D x D.
// Backward: one block per (b, kept edge, pixel); the tap gradients (the blend's adjoint, in
// gather form) go to shared memory, then the two feature gradients are scattered with
// atomicAdd (patches and frame windows are shared between edges).
//
// Precision: the maps are read in their dtype T (float64, float32, float16, bfloat16); the
// coordinates, every dot product, the blend and the gradient accumulators are in the op-math
// type A (float32 for the half types), so half maps cost half the memory traffic and lose
// only the final rounding. The gradients are accumulated in A buffers and rounded once.
// No host sync: index ranges are checked only with AUTOLOOP_DEBUG_CHECKS=1 (include/checks.h).
#include <ATen/OpMathType.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/extension.h>

#include "../include/checks.h"
#include "../include/corr.h"

namespace {

using autoloop::CorrSizes;

constexpr int kThreads = 256;

struct DeviceSizes {
  int64_t B, K, C, P, N, H, W, E, radius, T, D;
};

DeviceSizes device_sizes(const CorrSizes& s) {
  return {s.B, s.K, s.C, s.P, s.N, s.H, s.W, s.E, s.radius, s.T, s.D};
}

// Integer window origin and bilinear weights, exactly as the CPU half and corr_reference.
template <typename A>
__device__ inline void window_of(A x, A y, const DeviceSizes& s, int64_t& row0, int64_t& col0, A& fx, A& fy) {
  const A lo = A(-(s.radius + 2));
  const A fl_x = floor(x), fl_y = floor(y);
  const A cx = isnan(fl_x) ? lo : fmin(fmax(fl_x, lo), A(s.W + s.radius + 1));
  const A cy = isnan(fl_y) ? lo : fmin(fmax(fl_y, lo), A(s.H + s.radius + 1));
  row0 = static_cast<int64_t>(cy) - s.radius;
  col0 = static_cast<int64_t>(cx) - s.radius;
  fx = x - fl_x;
  fy = y - fl_y;
}

template <typename T>
__device__ inline T warp_sum(T v) {
  for (int offset = 16; offset > 0; offset >>= 1) v += __shfl_down_sync(0xffffffffu, v, offset);
  return v;
}

// grid: B * E * P * P blocks.  f1: (B, K, P, P, C), f2: (B, N, H, W, C) contiguous.
template <typename T, typename A>
__global__ void corr_forward_kernel(const T* __restrict__ f1, const T* __restrict__ f2, const A* __restrict__ xy,
                                    const int64_t* __restrict__ ii, const int64_t* __restrict__ jj,
                                    T* __restrict__ out, DeviceSizes s) {
  extern __shared__ unsigned char smem_raw[];
  A* dots = reinterpret_cast<A*>(smem_raw);  // T * T
  const int64_t PP = s.P * s.P;
  const int64_t row = blockIdx.x;  // (b, e, p)
  const int64_t p = row % PP, be = row / PP, e = be % s.E, b = be / s.E;
  int64_t row0, col0;
  A fx, fy;
  window_of(xy[be * 2 * PP + p], xy[be * 2 * PP + PP + p], s, row0, col0, fx, fy);
  const T* patch = f1 + ((b * s.K + ii[e]) * PP + p) * s.C;
  const T* frame = f2 + (b * s.N + jj[e]) * s.H * s.W * s.C;
  const int warp = threadIdx.x / 32, lane = threadIdx.x % 32, warps = blockDim.x / 32;
  for (int64_t t = warp; t < s.T * s.T; t += warps) {
    const int64_t r = row0 + t / s.T, q = col0 + t % s.T;
    const bool inside = r >= 0 && r < s.H && q >= 0 && q < s.W;  // uniform over the warp
    A acc = 0;
    if (inside) {
      const T* tap = frame + (r * s.W + q) * s.C;
      for (int64_t c = lane; c < s.C; c += 32) acc += static_cast<A>(tap[c]) * static_cast<A>(patch[c]);
    }
    acc = warp_sum(acc);
    if (lane == 0) dots[t] = acc;
  }
  __syncthreads();
  const A w00 = (1 - fy) * (1 - fx), w01 = (1 - fy) * fx, w10 = fy * (1 - fx), w11 = fy * fx;
  for (int64_t o = threadIdx.x; o < s.D * s.D; o += blockDim.x) {
    const int64_t j = o / s.D, i = o % s.D;  // x-offset, y-offset
    const A* d = dots + i * s.T + j;
    out[(be * s.D * s.D + o) * PP + p] = static_cast<T>(w00 * d[0] + w01 * d[1] + w10 * d[s.T] + w11 * d[s.T + 1]);
  }
}

// grid: B * E' * P * P blocks over the kept edges; g1, g2 are op-math accumulators.
template <typename T, typename A>
__global__ void corr_backward_kernel(const T* __restrict__ grad, const T* __restrict__ f1, const T* __restrict__ f2,
                                     const A* __restrict__ xy, const int64_t* __restrict__ ii,
                                     const int64_t* __restrict__ jj, const int64_t* __restrict__ kept,
                                     int64_t kept_count, A* __restrict__ g1, A* __restrict__ g2, DeviceSizes s) {
  extern __shared__ unsigned char smem_raw[];
  A* taps = reinterpret_cast<A*>(smem_raw);  // T * T tap gradients, 0 outside the map
  const int64_t PP = s.P * s.P;
  const int64_t p = blockIdx.x % PP, bk = blockIdx.x / PP, b = bk / kept_count;
  const int64_t e = kept[bk % kept_count], be = b * s.E + e;
  int64_t row0, col0;
  A fx, fy;
  window_of(xy[be * 2 * PP + p], xy[be * 2 * PP + PP + p], s, row0, col0, fx, fy);
  const A w00 = (1 - fy) * (1 - fx), w01 = (1 - fy) * fx, w10 = fy * (1 - fx), w11 = fy * fx;
  const T* g = grad + be * s.D * s.D * PP + p;  // g[(j * D + i) * PP] = d out / d blend[i][j]
  for (int64_t t = threadIdx.x; t < s.T * s.T; t += blockDim.x) {
    const int64_t a = t / s.T, c = t % s.T;
    const int64_t r = row0 + a, q = col0 + c;
    A v = 0;
    if (r >= 0 && r < s.H && q >= 0 && q < s.W) {
      if (a < s.D && c < s.D) v += w00 * static_cast<A>(g[(c * s.D + a) * PP]);
      if (a < s.D && c >= 1) v += w01 * static_cast<A>(g[((c - 1) * s.D + a) * PP]);
      if (a >= 1 && c < s.D) v += w10 * static_cast<A>(g[(c * s.D + a - 1) * PP]);
      if (a >= 1 && c >= 1) v += w11 * static_cast<A>(g[((c - 1) * s.D + a - 1) * PP]);
    }
    taps[t] = v;
  }
  __syncthreads();
  const int64_t frame_off = (b * s.N + jj[e]) * s.H * s.W * s.C;
  const int64_t patch_off = ((b * s.K + ii[e]) * PP + p) * s.C;
  // fmap1: each thread owns channels
  for (int64_t c = threadIdx.x; c < s.C; c += blockDim.x) {
    A acc = 0;
    for (int64_t t = 0; t < s.T * s.T; ++t) {
      const int64_t r = row0 + t / s.T, q = col0 + t % s.T;
      if (r < 0 || r >= s.H || q < 0 || q >= s.W) continue;
      acc += taps[t] * static_cast<A>(f2[frame_off + (r * s.W + q) * s.C + c]);
    }
    atomicAdd(g1 + patch_off + c, acc);
  }
  // fmap2: threads over (tap, channel)
  for (int64_t idx = threadIdx.x; idx < s.T * s.T * s.C; idx += blockDim.x) {
    const int64_t t = idx / s.C, c = idx % s.C;
    const int64_t r = row0 + t / s.T, q = col0 + t % s.T;
    if (r < 0 || r >= s.H || q < 0 || q >= s.W || taps[t] == A(0)) continue;
    atomicAdd(g2 + frame_off + (r * s.W + q) * s.C + c, taps[t] * static_cast<A>(f1[patch_off + c]));
  }
}

void check_cuda_inputs(const at::Tensor& fmap1, const CorrSizes& s, const at::Tensor& ii, const at::Tensor& jj) {
  AUTOLOOP_CHECK_CUDA(fmap1);
  if (s.E > 0 && autoloop::debug_checks()) {  // out-of-range indices would read out of bounds (one sync)
    const auto ii_range = at::aminmax(ii), jj_range = at::aminmax(jj);
    const int64_t ii_lo = std::get<0>(ii_range).item<int64_t>(), ii_hi = std::get<1>(ii_range).item<int64_t>();
    const int64_t jj_lo = std::get<0>(jj_range).item<int64_t>(), jj_hi = std::get<1>(jj_range).item<int64_t>();
    TORCH_CHECK(ii_lo >= 0 && ii_hi < s.K, "ii must index the ", s.K, " patches of fmap1, got range [", ii_lo, ", ",
                ii_hi, "]");
    TORCH_CHECK(jj_lo >= 0 && jj_hi < s.N, "jj must index the ", s.N, " frames of fmap2, got range [", jj_lo, ", ",
                jj_hi, "]");
  }
}

at::Tensor channels_last(const at::Tensor& x) { return x.permute({0, 1, 3, 4, 2}).contiguous(); }

}  // namespace

at::Tensor corr_forward_cuda(const at::Tensor& fmap1_in, const at::Tensor& fmap2_in, const at::Tensor& coords_in,
                             const at::Tensor& ii_in, const at::Tensor& jj_in, int64_t radius,
                             const std::optional<at::Tensor>& kept_edges) {
  const CorrSizes s = autoloop::corr_check_inputs(fmap1_in, fmap2_in, coords_in, ii_in, jj_in, radius, kept_edges);
  check_cuda_inputs(fmap1_in, s, ii_in, jj_in);
  const c10::cuda::CUDAGuard guard(fmap1_in.device());
  auto out = at::empty({s.B, s.E, s.D, s.D, s.P, s.P}, fmap1_in.options());
  if (out.numel() == 0) return out;
  const auto f1 = channels_last(fmap1_in), f2 = channels_last(fmap2_in);
  const auto coords = coords_in.contiguous(), ii = ii_in.contiguous(), jj = jj_in.contiguous();
  const int64_t blocks = s.B * s.E * s.P * s.P;
  AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, f1.scalar_type(), "corr_forward_cuda", [&] {
    using A = at::opmath_type<scalar_t>;
    const size_t smem = sizeof(A) * s.T * s.T;
    corr_forward_kernel<scalar_t, A><<<blocks, kThreads, smem, c10::cuda::getCurrentCUDAStream()>>>(
        f1.data_ptr<scalar_t>(), f2.data_ptr<scalar_t>(), coords.data_ptr<A>(), ii.data_ptr<int64_t>(),
        jj.data_ptr<int64_t>(), out.data_ptr<scalar_t>(), device_sizes(s));
  });
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return out;
}

std::tuple<at::Tensor, at::Tensor> corr_backward_cuda(const at::Tensor& grad_in, const at::Tensor& fmap1_in,
                                                      const at::Tensor& fmap2_in, const at::Tensor& coords_in,
                                                      const at::Tensor& ii_in, const at::Tensor& jj_in,
                                                      int64_t radius, const std::optional<at::Tensor>& kept_edges) {
  const CorrSizes s = autoloop::corr_check_inputs(fmap1_in, fmap2_in, coords_in, ii_in, jj_in, radius, kept_edges);
  check_cuda_inputs(fmap1_in, s, ii_in, jj_in);
  autoloop::corr_check_grad(grad_in, fmap1_in, s);
  const c10::cuda::CUDAGuard guard(fmap1_in.device());
  const auto f1 = channels_last(fmap1_in), f2 = channels_last(fmap2_in);
  const auto acc = f1.options().dtype(at::toOpMathType(f1.scalar_type()));
  auto g1 = at::zeros(f1.sizes(), acc), g2 = at::zeros(f2.sizes(), acc);  // channels-last accumulators
  at::Tensor kept = kept_edges.has_value() ? kept_edges->contiguous() : at::arange(s.E, ii_in.options());
  if (kept.numel() > 0 && autoloop::debug_checks()) {
    const auto range = at::aminmax(kept);
    const int64_t lo = std::get<0>(range).item<int64_t>(), hi = std::get<1>(range).item<int64_t>();
    TORCH_CHECK(lo >= 0 && hi < s.E, "kept_edges must index the ", s.E, " edges, got range [", lo, ", ", hi, "]");
  }
  const int64_t blocks = s.B * kept.numel() * s.P * s.P;
  if (blocks > 0) {
    const auto grad = grad_in.contiguous(), coords = coords_in.contiguous();
    const auto ii = ii_in.contiguous(), jj = jj_in.contiguous();
    AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, f1.scalar_type(), "corr_backward_cuda", [&] {
      using A = at::opmath_type<scalar_t>;
      const size_t smem = sizeof(A) * s.T * s.T;
      corr_backward_kernel<scalar_t, A><<<blocks, kThreads, smem, c10::cuda::getCurrentCUDAStream()>>>(
          grad.data_ptr<scalar_t>(), f1.data_ptr<scalar_t>(), f2.data_ptr<scalar_t>(), coords.data_ptr<A>(),
          ii.data_ptr<int64_t>(), jj.data_ptr<int64_t>(), kept.data_ptr<int64_t>(), kept.numel(),
          g1.data_ptr<A>(), g2.data_ptr<A>(), device_sizes(s));
    });
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }
  if (g1.scalar_type() != f1.scalar_type()) g1 = g1.to(f1.scalar_type()), g2 = g2.to(f2.scalar_type());
  return {g1.permute({0, 1, 4, 2, 3}), g2.permute({0, 1, 4, 2, 3})};
}

TORCH_LIBRARY_IMPL(autoloop, CUDA, m) {
  m.impl("corr_forward", &corr_forward_cuda);
  m.impl("corr_backward", &corr_backward_cuda);
}
