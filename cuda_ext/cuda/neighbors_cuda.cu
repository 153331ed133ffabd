// CUDA half of neighbors: two stable device sorts (by target frame, then by patch id) order
// the edges as the op defines; one kernel then links consecutive edges of the same patch.
// No host sync: the sorts and the link kernel stay on the current stream of kk's device.
#include <c10/cuda/CUDAException.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#include <torch/extension.h>

#include "../include/checks.h"
#include "../include/neighbors.h"

namespace {

__global__ void link_kernel(const int64_t* __restrict__ order, const int64_t* __restrict__ kk, int64_t E,
                            int64_t* __restrict__ prev, int64_t* __restrict__ next) {
  for (int64_t i = blockIdx.x * (int64_t)blockDim.x + threadIdx.x; i + 1 < E; i += (int64_t)blockDim.x * gridDim.x) {
    const int64_t a = order[i], b = order[i + 1];
    if (kk[a] == kk[b]) {
      next[a] = b;
      prev[b] = a;
    }
  }
}

}  // namespace

std::tuple<at::Tensor, at::Tensor> neighbors_cuda(const at::Tensor& kk_in, const at::Tensor& jj_in) {
  AUTOLOOP_CHECK_CUDA(kk_in);
  autoloop::neighbors_check_inputs(kk_in, jj_in);
  const c10::cuda::CUDAGuard guard(kk_in.device());
  const auto kk = kk_in.contiguous(), jj = jj_in.contiguous();
  const int64_t E = kk.size(0);
  auto ix = at::full({E}, -1, kk.options()), jx = at::full({E}, -1, kk.options());
  if (E < 2) return {ix, jx};
  auto order = std::get<1>(jj.sort(/*stable=*/true, /*dim=*/0, /*descending=*/false));
  order = order.index_select(0, std::get<1>(kk.index_select(0, order).sort(true, 0, false))).contiguous();
  const int threads = 256;
  const int blocks = static_cast<int>(std::min<int64_t>((E + threads - 1) / threads, 65535));
  link_kernel<<<blocks, threads, 0, c10::cuda::getCurrentCUDAStream()>>>(
      order.data_ptr<int64_t>(), kk.data_ptr<int64_t>(), E, ix.data_ptr<int64_t>(), jx.data_ptr<int64_t>());
  C10_CUDA_KERNEL_LAUNCH_CHECK();
  return {ix, jx};
}

TORCH_LIBRARY_IMPL(autoloop, CUDA, m) { m.impl("neighbors", &neighbors_cuda); }
