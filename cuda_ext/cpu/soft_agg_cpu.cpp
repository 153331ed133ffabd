// CPU half of soft_agg (see include/soft_agg.h for the semantics).
//
// The edges are bucketed by group once per call (a stable counting sort), then each (batch,
// group) job walks its members channel block by channel block (one SIMD register wide): the
// group maximum, then the exponentials, their sum and the weighted sum of the values, all
// while the group's rows sit in L1/L2. PyTorch needs a scatter-max, a gather, a subtraction,
// an exponential, a scatter-add, a gather, a division, a product and a second scatter-add
// over the whole (E, D) block for the same result. Each output is written by one job, so
// the work splits race-free and the result does not depend on the thread count.
#include <ATen/Parallel.h>

#include <algorithm>
#include <limits>
#include <numeric>
#include <vector>

#include "../include/checks.h"
#include "../include/parallel.h"
#include "../include/simd.h"
#include "../include/soft_agg.h"

namespace {

using autoloop::simd::Vec;

// One (batch, group) job: its batch index and the group's member edges.
struct Job {
  int64_t batch;
  const int64_t* members;
  int64_t count;
};

// Edges of each group in edge order: members[start[g] .. start[g + 1]).
struct Buckets {
  std::vector<int64_t> start, members;
  // job = batch * G + group
  Job job(int64_t job, int64_t G) const {
    const int64_t g = job % G;
    return {job / G, members.data() + start[g], start[g + 1] - start[g]};
  }
};

Buckets bucket(const int64_t* group, int64_t E, int64_t G) {
  Buckets b;
  b.start.assign(G + 1, 0);
  for (int64_t e = 0; e < E; ++e) {
    TORCH_CHECK(group[e] >= 0 && group[e] < G, "group must be in [0, ", G, "), got ", group[e], " at edge ", e);
    b.start[group[e] + 1]++;
  }
  std::partial_sum(b.start.begin(), b.start.end(), b.start.begin());
  b.members.resize(E);
  std::vector<int64_t> fill(b.start.begin(), b.start.end() - 1);
  for (int64_t e = 0; e < E; ++e) b.members[fill[group[e]]++] = e;
  return b;
}

// Strided (B, E, D) rows with unit stride along D.
template <typename T>
struct Rows {
  T* data;
  int64_t batch, row;
  T* at(int64_t b, int64_t e) const { return data + b * batch + e * row; }
};

template <typename T>
Rows<T> rows_of(const at::Tensor& x) {
  return {x.data_ptr<T>(), x.stride(0), x.stride(1)};
}

// One register-wide block of channels [d, d + width) of one group: the maximum score and
// the sum of exponentials (both per lane).
template <typename T>
struct Block {
  typename Vec<T>::reg max, total;
};

template <typename T>
inline Block<T> softmax_block(const Rows<const T>& s, int64_t b, const int64_t* m, int64_t count, int64_t d) {
  using V = Vec<T>;
  typename V::reg mx = V::load(s.at(b, m[0]) + d);
  for (int64_t i = 1; i < count; ++i) mx = V::max(mx, V::load(s.at(b, m[i]) + d));
  typename V::reg total = V::zero();
  for (int64_t i = 0; i < count; ++i) total = total + V::exp(V::load(s.at(b, m[i]) + d) - mx);
  return {mx, total};
}

template <typename T>
void forward_kernel(Rows<const T> v, Rows<const T> s, T* out, int64_t B, int64_t G, int64_t D, const Buckets& k) {
  using V = Vec<T>;
  autoloop::parallel_for(0, B * G, 8, [&](int64_t begin, int64_t end) {
    for (int64_t job = begin; job < end; ++job) {
      const auto [b, m, count] = k.job(job, G);
      T* y = out + job * D;
      if (count == 0) {
        std::fill(y, y + D, T(0));
        continue;
      }
      int64_t d = 0;
      for (; d + V::width <= D; d += V::width) {
        typename V::reg mx = V::load(s.at(b, m[0]) + d);
        for (int64_t i = 1; i < count; ++i) mx = V::max(mx, V::load(s.at(b, m[i]) + d));
        typename V::reg total = V::zero(), acc = V::zero();
        for (int64_t i = 0; i < count; ++i) {
          const typename V::reg w = V::exp(V::load(s.at(b, m[i]) + d) - mx);
          total = total + w;
          acc = V::fma(w, V::load(v.at(b, m[i]) + d), acc);
        }
        V::store(y + d, acc / total);
      }
      for (; d < D; ++d) {  // channels past the last full register
        T mx = s.at(b, m[0])[d];
        for (int64_t i = 1; i < count; ++i) mx = std::max(mx, s.at(b, m[i])[d]);
        T total = 0, acc = 0;
        for (int64_t i = 0; i < count; ++i) {
          const T w = std::exp(s.at(b, m[i])[d] - mx);
          total += w;
          acc += w * v.at(b, m[i])[d];
        }
        y[d] = acc / total;
      }
    }
  });
}

template <typename T>
void backward_kernel(const T* grad, Rows<const T> v, Rows<const T> s, const T* pooled, T* gv, T* gs, int64_t B,
                     int64_t E, int64_t G, int64_t D, const Buckets& k) {
  using V = Vec<T>;
  autoloop::parallel_for(0, B * G, 8, [&](int64_t begin, int64_t end) {
    for (int64_t job = begin; job < end; ++job) {
      const auto [b, m, count] = k.job(job, G);
      if (count == 0) continue;
      const T* gy = grad + job * D;
      const T* y = pooled + job * D;
      int64_t d = 0;
      for (; d + V::width <= D; d += V::width) {
        const Block<T> blk = softmax_block<T>(s, b, m, count, d);
        const typename V::reg gyd = V::load(gy + d) / blk.total, yd = V::load(y + d);
        for (int64_t i = 0; i < count; ++i) {
          const int64_t e = m[i];
          const typename V::reg wg = V::exp(V::load(s.at(b, e) + d) - blk.max) * gyd;  // w_e * grad_g
          V::store(gv + (b * E + e) * D + d, wg);
          V::store(gs + (b * E + e) * D + d, wg * (V::load(v.at(b, e) + d) - yd));
        }
      }
      for (; d < D; ++d) {
        T mx = s.at(b, m[0])[d];
        for (int64_t i = 1; i < count; ++i) mx = std::max(mx, s.at(b, m[i])[d]);
        T total = 0;
        for (int64_t i = 0; i < count; ++i) total += std::exp(s.at(b, m[i])[d] - mx);
        for (int64_t i = 0; i < count; ++i) {
          const int64_t e = m[i];
          const T wg = std::exp(s.at(b, e)[d] - mx) / total * gy[d];
          gv[(b * E + e) * D + d] = wg;
          gs[(b * E + e) * D + d] = wg * (v.at(b, e)[d] - y[d]);
        }
      }
    }
  });
}

// Unit stride along D (a strided row view is fine), else a contiguous copy.
at::Tensor unit_inner_stride(const at::Tensor& x) { return x.stride(2) == 1 ? x : x.contiguous(); }

void check_inputs(const at::Tensor& values, const at::Tensor& scores, const at::Tensor& group, int64_t G) {
  AUTOLOOP_CHECK_CPU(values);
  AUTOLOOP_CHECK_DIM(values, 3);
  TORCH_CHECK(values.sizes() == scores.sizes(), "values and scores must have one shape (B, E, D), got ",
              values.sizes(), " and ", scores.sizes());
  AUTOLOOP_CHECK_SAME_DTYPE(values, scores);
  TORCH_CHECK(values.scalar_type() == at::kFloat || values.scalar_type() == at::kDouble,
              "values must be float32 or float64, got ", values.scalar_type());
  AUTOLOOP_CHECK_LONG(group);
  TORCH_CHECK(group.dim() == 1 && group.size(0) == values.size(1), "group must be (E,) with E = ", values.size(1),
              ", got shape ", group.sizes());
  TORCH_CHECK(G >= 0, "num_groups must be >= 0, got ", G);
}

}  // namespace

at::Tensor soft_agg_forward_cpu(const at::Tensor& values_in, const at::Tensor& scores_in, const at::Tensor& group_in,
                                int64_t num_groups) {
  check_inputs(values_in, scores_in, group_in, num_groups);
  const auto values = unit_inner_stride(values_in), scores = unit_inner_stride(scores_in);
  const auto group = group_in.contiguous();
  const int64_t B = values.size(0), E = values.size(1), D = values.size(2), G = num_groups;
  auto out = at::empty({B, G, D}, values.options());
  const Buckets k = bucket(group.data_ptr<int64_t>(), E, G);
  if (out.numel() == 0) return out;
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "soft_agg_forward_cpu", [&] {
    using T = scalar_t;
    const Rows<T> v = rows_of<T>(values), s = rows_of<T>(scores);
    forward_kernel<T>({v.data, v.batch, v.row}, {s.data, s.batch, s.row}, out.data_ptr<T>(), B, G, D, k);
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor> soft_agg_backward_cpu(const at::Tensor& grad_in, const at::Tensor& values_in,
                                                         const at::Tensor& scores_in, const at::Tensor& group_in,
                                                         const at::Tensor& pooled_in) {
  check_inputs(values_in, scores_in, group_in, pooled_in.size(1));
  const auto values = unit_inner_stride(values_in), scores = unit_inner_stride(scores_in);
  const auto group = group_in.contiguous(), grad = grad_in.contiguous(), pooled = pooled_in.contiguous();
  const int64_t B = values.size(0), E = values.size(1), D = values.size(2), G = pooled.size(1);
  TORCH_CHECK(grad.sizes() == pooled.sizes() && pooled.size(0) == B && pooled.size(2) == D,
              "grad and pooled must be (B, G, D) = (", B, ", G, ", D, "), got ", grad.sizes(), " and ",
              pooled.sizes());
  // edges of no group cannot exist (every group id is checked), so every row is written
  auto grad_values = at::empty({B, E, D}, values.options()), grad_scores = at::empty({B, E, D}, values.options());
  const Buckets k = bucket(group.data_ptr<int64_t>(), E, G);
  if (grad_values.numel() == 0) return {grad_values, grad_scores};
  AT_DISPATCH_FLOATING_TYPES(values.scalar_type(), "soft_agg_backward_cpu", [&] {
    using T = scalar_t;
    const Rows<T> v = rows_of<T>(values), s = rows_of<T>(scores);
    backward_kernel<T>(grad.data_ptr<T>(), {v.data, v.batch, v.row}, {s.data, s.batch, s.row},
                       pooled.data_ptr<T>(), grad_values.data_ptr<T>(), grad_scores.data_ptr<T>(), B, E, G, D, k);
  });
  return {grad_values, grad_scores};
}

TORCH_LIBRARY_IMPL(autoloop, CPU, m) {
  m.impl("soft_agg_forward", &soft_agg_forward_cpu);
  m.impl("soft_agg_backward", &soft_agg_backward_cpu);
}
