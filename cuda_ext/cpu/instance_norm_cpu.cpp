// CPU half of instance_norm (see include/instance_norm.h for the semantics).
//
// PyTorch's CPU instance norm transposes a channels-last map to contiguous and back (two
// copies), and its channels-last group norm sums in float32 in one pass (errors of 1e-5 on
// encoder-sized maps). Here every pass streams the (H*W, C) rows once with the C-loop
// innermost (vectorised): pass 1 the per-channel sums, pass 2 the centred squares, pass 3
// the output. Each job sums a block of 4096 rows in float over runs of 64 and
// carries float64 totals, reduced in a fixed order, so results do not depend on timing or
// on the thread count.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "../include/checks.h"
#include "../include/instance_norm.h"
#include "../include/parallel.h"

namespace {

// Rows per partial sum: short float runs keep the float error far below float64's share.
constexpr int64_t kRun = 64;
// Rows per parallel job of the two reductions.
constexpr int64_t kBlockRows = 4096;

// Per-channel sum over rows [r0, r1) of x (or of (x - mu)^2 when centred), into out[C].
template <typename T>
void channel_sums(const T* data, int64_t r0, int64_t r1, int64_t C, const T* mu, bool centred, double* out) {
  std::vector<T> run(C);
  std::fill(out, out + C, 0.0);
  for (int64_t r = r0; r < r1; r += kRun) {
    std::fill(run.begin(), run.end(), T(0));
    T* acc = run.data();
    const int64_t stop = std::min(r1, r + kRun);
    for (int64_t q = r; q < stop; ++q) {
      const T* row = data + q * C;
      if (centred) {
#pragma omp simd
        for (int64_t c = 0; c < C; ++c) acc[c] += (row[c] - mu[c]) * (row[c] - mu[c]);
      } else {
#pragma omp simd
        for (int64_t c = 0; c < C; ++c) acc[c] += row[c];
      }
    }
    for (int64_t c = 0; c < C; ++c) out[c] += static_cast<double>(acc[c]);
  }
}


// Normalises N images of S rows by C channels (channels-last), src -> dst.
template <typename T>
void instance_norm_kernel(const T* src, T* dst, int64_t N, int64_t S, int64_t C, double eps) {
  // blocks of a fixed number of rows (not of threads), so the sums do not depend on the
  // thread count either
  const int64_t block_rows = kBlockRows, blocks = (S + kBlockRows - 1) / kBlockRows;
  std::vector<double> partial(N * blocks * C);
  std::vector<T> mean(N * C, T(0)), scale(N * C);
  auto reduce = [&](bool centred) {
    autoloop::parallel_for(0, N * blocks, 1, [&](int64_t begin, int64_t end) {
      for (int64_t job = begin; job < end; ++job) {
        const int64_t n = job / blocks, b = job % blocks;
        const int64_t r0 = std::min(S, b * block_rows), r1 = std::min(S, r0 + block_rows);
        channel_sums(src + n * S * C, r0, r1, C, mean.data() + n * C, centred, partial.data() + job * C);
      }
    });
  };
  auto totals = [&](int64_t n, int64_t c) {
    double total = 0;
    for (int64_t b = 0; b < blocks; ++b) total += partial[(n * blocks + b) * C + c];
    return total / static_cast<double>(S);
  };
  reduce(false);
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c) mean[n * C + c] = static_cast<T>(totals(n, c));
  reduce(true);
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c) scale[n * C + c] = static_cast<T>(1.0 / std::sqrt(totals(n, c) + eps));
  autoloop::parallel_for(0, N * S, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t q = begin; q < end; ++q) {
      const int64_t n = q / S;
      const T* row = src + q * C;
      const T* mu = mean.data() + n * C;
      const T* k = scale.data() + n * C;
      T* o = dst + q * C;
#pragma omp simd
      for (int64_t c = 0; c < C; ++c) o[c] = (row[c] - mu[c]) * k[c];
    }
  });
}

}  // namespace

at::Tensor instance_norm_cpu(const at::Tensor& x_in, double eps) {
  AUTOLOOP_CHECK_CPU(x_in);
  AUTOLOOP_CHECK_DIM(x_in, 4);
  TORCH_CHECK(x_in.scalar_type() == at::kFloat || x_in.scalar_type() == at::kDouble,
              "x must be float32 or float64, got ", x_in.scalar_type());
  TORCH_CHECK(eps >= 0, "eps must be >= 0, got ", eps);
  const auto x = x_in.contiguous(at::MemoryFormat::ChannelsLast);
  auto out = at::empty_like(x, at::MemoryFormat::ChannelsLast);
  if (x.numel() == 0) return out;
  const int64_t N = x.size(0), C = x.size(1), S = x.size(2) * x.size(3);
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "instance_norm_cpu", [&] {
    instance_norm_kernel<scalar_t>(x.data_ptr<scalar_t>(), out.data_ptr<scalar_t>(), N, S, C, eps);
  });
  return out;
}

TORCH_LIBRARY_IMPL(autoloop, CPU, m) { m.impl("instance_norm", &instance_norm_cpu); }
