// CUDA half of ba (see include/ba.h). Everything is computed in float64, like the CPU half.
//
// Per iteration: one thread per edge linearises it (include/ba.h, shared with the CPU half)
// and adds its terms to C, w, E, B and v with atomicAdd; the Schur complement, the damped
// Cholesky solve (linalg_cholesky_ex, dX = 0 where it fails, without a host sync) and the
// depth back-substitution are small dense ATen ops; two kernels then retract the free poses
// and update the inverse depths. Nothing waits on the host: every patch of the buffer is a
// depth unknown (unused ones have C = w = 0 and are masked out of the depth update), so no
// nonzero() count is needed, and the index range checks run only under
// AUTOLOOP_DEBUG_CHECKS=1 (include/checks.h).
#include <ATen/ATen.h>
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/extension.h>

#include "../include/ba.h"
#include "../include/checks.h"

namespace {

using autoloop::BaSizes;

struct Box {
  double v[4];
  bool given;
};

struct Window {
  int64_t t0, n;
};

__global__ void linearize_kernel(const double* __restrict__ G, const double* __restrict__ patch,
                                 const double* __restrict__ intr, const double* __restrict__ targets,
                                 const double* __restrict__ weights, const int64_t* __restrict__ ii,
                                 const int64_t* __restrict__ jj, const int64_t* __restrict__ kk,
                                 const int64_t* __restrict__ dense_of, int64_t E, int64_t PP, int64_t centre_pixel,
                                 Box box, double max_residual, Window win, bool structure_only,
                                 double* __restrict__ Cdiag, double* __restrict__ wvec, double* __restrict__ Emat,
                                 double* __restrict__ B, double* __restrict__ v) {
  const int64_t e = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (e >= E) return;
  const int64_t i = ii[e], j = jj[e], k = kk[e];
  const double centre[3] = {patch[(k * 3 + 0) * PP + centre_pixel], patch[(k * 3 + 1) * PP + centre_pixel],
                            patch[(k * 3 + 2) * PP + centre_pixel]};
  const double* kj = intr + j * 4;
  const double box_default[4] = {-64.0, -64.0, 2 * kj[2] + 64.0, 2 * kj[3] + 64.0};
  double r[2], Ji[12], Jj[12], Jz[2];
  if (!autoloop::linearize_edge(G + i * 7, G + j * 7, intr + i * 4, kj, centre, targets + e * 2,
                                box.given ? box.v : box_default, max_residual, r, Ji, Jj, Jz))
    return;
  const double w0 = weights[e * 2], w1 = weights[e * 2 + 1];
  const double wz0 = w0 * Jz[0], wz1 = w1 * Jz[1];
  const int64_t d = dense_of[k];
  atomicAdd(Cdiag + d, wz0 * Jz[0] + wz1 * Jz[1]);
  atomicAdd(wvec + d, wz0 * r[0] + wz1 * r[1]);
  if (structure_only) return;
  const int64_t n = win.n, dim = 6 * n;
  const int64_t idx[2] = {i - win.t0, j - win.t0};
  const double* J[2] = {Ji, Jj};
  for (int a = 0; a < 2; ++a) {
    if (idx[a] < 0 || idx[a] >= n) continue;
    for (int row = 0; row < 6; ++row) {
      const double wa0 = w0 * J[a][row], wa1 = w1 * J[a][6 + row];
      atomicAdd(v + idx[a] * 6 + row, wa0 * r[0] + wa1 * r[1]);
      atomicAdd(Emat + d * dim + idx[a] * 6 + row, wz0 * J[a][row] + wz1 * J[a][6 + row]);
      for (int b = 0; b < 2; ++b) {
        if (idx[b] < 0 || idx[b] >= n) continue;
        double* dst = B + (idx[a] * 6 + row) * dim + idx[b] * 6;
        for (int c = 0; c < 6; ++c) atomicAdd(dst + c, wa0 * J[b][c] + wa1 * J[b][6 + c]);
      }
    }
  }
}

__global__ void retract_kernel(double* __restrict__ G, const double* __restrict__ dX, Window win) {
  const int64_t a = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (a >= win.n) return;
  double step[7], moved[7];
  autoloop::se3::exp(dX + a * 6, step);
  autoloop::se3::compose(step, G + (win.t0 + a) * 7, moved);
  for (int c = 0; c < 7; ++c) G[(win.t0 + a) * 7 + c] = moved[c];
}

__global__ void depth_kernel(double* __restrict__ patch, const bool* __restrict__ used,
                             const double* __restrict__ dZ, int64_t m, int64_t PP, bool clamp_depth) {
  const int64_t idx = blockIdx.x * (int64_t)blockDim.x + threadIdx.x;
  if (idx >= m * PP) return;
  const int64_t k = idx / PP, p = idx % PP;
  if (!used[k]) return;  // patches no edge refers to stay bit-identical
  double* d = patch + (k * 3 + 2) * PP + p;
  *d = autoloop::bound_depth(*d + dZ[k], clamp_depth);
}

inline int blocks_for(int64_t n, int threads) { return static_cast<int>((n + threads - 1) / threads); }

}  // namespace

std::tuple<at::Tensor, at::Tensor> ba_cuda(const at::Tensor& poses_in, const at::Tensor& patches_in,
                                           const at::Tensor& intrinsics_in, const at::Tensor& targets_in,
                                           const at::Tensor& weights_in, const at::Tensor& ii_in,
                                           const at::Tensor& jj_in, const at::Tensor& kk_in, int64_t t0_in,
                                           int64_t t1_in, int64_t iterations, double lmbda, double ep,
                                           std::optional<at::ArrayRef<double>> bounds, double max_residual,
                                           c10::string_view depth_update, bool structure_only_in) {
  AUTOLOOP_CHECK_CUDA(poses_in);
  const c10::cuda::CUDAGuard device_guard(poses_in.device());
  const BaSizes s = autoloop::ba_check_inputs(poses_in, patches_in, intrinsics_in, targets_in, weights_in, ii_in,
                                              jj_in, kk_in, t0_in, t1_in, iterations, bounds, depth_update);
  if (s.E == 0 || iterations == 0) return {poses_in.clone(), patches_in.clone()};
  const auto ii = ii_in.contiguous(), jj = jj_in.contiguous(), kk = kk_in.contiguous();
  if (autoloop::debug_checks()) {  // out-of-range indices would read out of bounds (a host sync)
    const auto ij = at::cat({ii, jj});
    const int64_t lo = ij.min().item<int64_t>(), hi = ij.max().item<int64_t>();
    TORCH_CHECK(lo >= 0 && hi < s.N, "ii and jj must index the ", s.N, " poses, got range [", lo, ", ", hi, "]");
    const int64_t klo = kk.min().item<int64_t>(), khi = kk.max().item<int64_t>();
    TORCH_CHECK(klo >= 0 && khi < s.M, "kk must index the ", s.M, " patches, got range [", klo, ", ", khi, "]");
  }
  const int64_t t0 = s.t0, n = std::max<int64_t>(s.t1 - s.t0, 0);
  const bool structure_only = structure_only_in || n == 0;
  const int64_t PP = s.P * s.P, centre_pixel = (s.P / 2) * s.P + s.P / 2, dim = 6 * n;
  const auto f64 = poses_in.options().dtype(at::kDouble);

  // private float64 state (copy=true: a float64 input must not be updated in place)
  auto G = poses_in.to(at::kDouble, /*non_blocking=*/false, /*copy=*/true).contiguous();
  auto patch = patches_in.to(at::kDouble, /*non_blocking=*/false, /*copy=*/true).contiguous();
  const auto intr = intrinsics_in.to(at::kDouble).contiguous();
  const auto targets = targets_in.to(at::kDouble).contiguous();
  const auto weights = weights_in.to(at::kDouble).contiguous();
  // every patch is a depth unknown (dense index = patch id); `used` marks those an edge sees
  auto used = at::zeros({s.M}, kk.options().dtype(at::kBool));
  used.index_fill_(0, kk, true);
  const auto dense_of = at::arange(s.M, kk.options()).contiguous();
  const int64_t m = s.M;
  Box box{{0, 0, 0, 0}, bounds.has_value()};
  if (box.given)
    for (int c = 0; c < 4; ++c) box.v[c] = (*bounds)[c];
  const Window win{t0, n};
  auto stream = c10::cuda::getCurrentCUDAStream();
  const int threads = 128;

  for (int64_t it = 0; it < iterations; ++it) {
    auto Cdiag = at::zeros({m}, f64), wvec = at::zeros({m}, f64);
    auto Emat = at::zeros({structure_only ? 1 : m, std::max<int64_t>(dim, 1)}, f64);
    auto B = at::zeros({std::max<int64_t>(dim, 1), std::max<int64_t>(dim, 1)}, f64);
    auto v = at::zeros({std::max<int64_t>(dim, 1)}, f64);
    linearize_kernel<<<blocks_for(s.E, threads), threads, 0, stream>>>(
        G.data_ptr<double>(), patch.data_ptr<double>(), intr.data_ptr<double>(), targets.data_ptr<double>(),
        weights.data_ptr<double>(), ii.data_ptr<int64_t>(), jj.data_ptr<int64_t>(), kk.data_ptr<int64_t>(),
        dense_of.data_ptr<int64_t>(), s.E, PP, centre_pixel, box, max_residual, win, structure_only,
        Cdiag.data_ptr<double>(), wvec.data_ptr<double>(), Emat.data_ptr<double>(), B.data_ptr<double>(),
        v.data_ptr<double>());
    C10_CUDA_KERNEL_LAUNCH_CHECK();
    const auto Q = 1.0 / (Cdiag + lmbda);
    at::Tensor dZ;
    if (structure_only) {
      dZ = Q * wvec;
    } else {
      const auto EQ = Emat * Q.unsqueeze(1);  // (m, 6n)
      auto S = B - at::mm(EQ.t(), Emat);
      const auto y = v - at::mv(EQ.t(), wvec);
      S = S + at::diag_embed(ep + 1e-4 * S.diagonal());
      const auto factor = at::linalg_cholesky_ex(S);
      const auto& L = std::get<0>(factor);
      const auto ok = std::get<1>(factor).eq(0);
      // a failed factorisation keeps the poses (dX = 0) without a host round trip
      const auto dX = at::where(ok, at::cholesky_solve(y.unsqueeze(1), L).squeeze(1), at::zeros_like(y)).contiguous();
      dZ = Q * (wvec - at::mv(Emat, dX));
      retract_kernel<<<blocks_for(n, 32), 32, 0, stream>>>(G.data_ptr<double>(), dX.data_ptr<double>(), win);
      C10_CUDA_KERNEL_LAUNCH_CHECK();
    }
    dZ = dZ.contiguous();
    depth_kernel<<<blocks_for(m * PP, 256), 256, 0, stream>>>(patch.data_ptr<double>(), used.data_ptr<bool>(),
                                                              dZ.data_ptr<double>(), m, PP, s.clamp_depth);
    C10_CUDA_KERNEL_LAUNCH_CHECK();
  }
  // float64 -> input dtype round trips exactly for the values that never moved
  return {G.to(poses_in.scalar_type()), patch.to(patches_in.scalar_type())};
}

TORCH_LIBRARY_IMPL(autoloop, CUDA, m) { m.impl("ba", &ba_cuda); }
