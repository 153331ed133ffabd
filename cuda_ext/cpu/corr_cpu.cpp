// CPU half of corr (see include/corr.h for the semantics).
//
// Layout: both feature maps are read channels-last, fmap1 as (B, K, P, P, C) and fmap2 as
// (B, N, H, W, C), so every tap is a contiguous C-vector and the T taps of one window row are
// T*C contiguous values. The inner kernels (include/corr_cpu_kernels.h) work row by row on up
// to three patch pixels at once, with the C-loop in SIMD registers (include/simd.h).
//
// The edges are visited grouped by target frame and, inside a frame, in bands of map rows
// (spatial_order), so a frame streams through the cache about once. Work split, race-free
// without atomics:
//   forward   over the edges in that order (each output element is written by one edge);
//   backward  over bins of whole frames, dealt by edge count (longest first): a bin owns its
//             frames' fmap2 gradient and keeps a private fmap1 gradient, summed at the end.
//
// Half types (float16, bfloat16) are widened to float32 in the channels-last copy the kernels
// read anyway (one pass over the maps, fused with the transpose; the forward widens only the
// patches and frames the edges use), run through the float32 kernels and rounded once at the
// end, so every sum accumulates in float32. This CPU has no
// half-precision FMA worth using for a C-vector dot product, so nothing is lost by widening.
#include <ATen/Parallel.h>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <type_traits>
#include <vector>

#include "../include/checks.h"
#include "../include/parallel.h"
#include "../include/corr.h"
#include "../include/corr_cpu_kernels.h"

namespace {

using autoloop::CorrSizes;
using namespace autoloop::corr_cpu;  // NOLINT: the kernels of this file's own header

// Blocked transpose to channels-last: (B, M, C, X, Y) -> contiguous (B, M, X, Y, C); a view
// when the storage already is channels-last.
at::Tensor channels_last(const at::Tensor& x) {
  const auto view = x.permute({0, 1, 3, 4, 2});
  if (view.is_contiguous()) return view;
  if (!x.is_contiguous()) return view.contiguous();
  auto out = at::empty(view.sizes(), x.options());
  const int64_t BM = x.size(0) * x.size(1), C = x.size(2), S = x.size(3) * x.size(4);
  constexpr int64_t tile = 32;
  const int64_t s_tiles = (S + tile - 1) / tile;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "corr_channels_last", [&] {
    const scalar_t* src = x.data_ptr<scalar_t>();
    scalar_t* dst = out.data_ptr<scalar_t>();
    autoloop::parallel_for(0, BM * s_tiles, 16, [&](int64_t begin, int64_t end) {
      for (int64_t job = begin; job < end; ++job) {
        const int64_t bm = job / s_tiles, s0 = (job % s_tiles) * tile, s1 = std::min(S, s0 + tile);
        const scalar_t* in = src + bm * C * S;
        scalar_t* o = dst + bm * C * S;
        for (int64_t c0 = 0; c0 < C; c0 += tile) {
          const int64_t c1 = std::min(C, c0 + tile);
          for (int64_t q = s0; q < s1; ++q)
            for (int64_t c = c0; c < c1; ++c) o[q * C + c] = in[c * S + q];
        }
      }
    });
  });
  return out;
}

// The (b, e) rows of the given edges in the order the kernels visit them: grouped by frame
// (b, jj[e]) and, inside a frame, by band of 4 map rows, then by column, of the centre
// pixel's window. Consecutive edges then read overlapping map regions, so a frame streams
// through the cache about once instead of once per edge. start[f]..start[f+1] are frame f's.
template <typename T>
struct SpatialOrder {
  std::vector<int64_t> rows, start;
};

template <typename T>
SpatialOrder<T> spatial_order(const T* xy, const int64_t* jj, const int64_t* edges, int64_t count,
                              const CorrSizes& s) {
  const int64_t PP = s.P * s.P, centre = PP / 2, pad = s.radius + 2;
  const int64_t bands = (s.H + 2 * pad) / 4 + 2, cols = s.W + 2 * pad + 2;
  std::vector<std::pair<int64_t, int64_t>> keyed(s.B * count);
  for (int64_t b = 0; b < s.B; ++b) {
    for (int64_t i = 0; i < count; ++i) {
      const int64_t e = edges[i], be = b * s.E + e;
      const Window<T> w = window_of(xy[be * 2 * PP + centre], xy[be * 2 * PP + PP + centre], s);
      const int64_t frame = b * s.N + jj[e];
      const int64_t band = (w.row0 + s.radius + pad) / 4, col = w.col0 + s.radius + pad;
      keyed[b * count + i] = {(frame * bands + band) * cols + col, be};
    }
  }
  std::stable_sort(keyed.begin(), keyed.end(),
                   [](const auto& x, const auto& y) { return x.first < y.first; });
  SpatialOrder<T> out;
  out.rows.resize(keyed.size());
  out.start.assign(s.B * s.N + 1, 0);
  for (size_t i = 0; i < keyed.size(); ++i) {
    out.rows[i] = keyed[i].second;
    const int64_t be = keyed[i].second;
    out.start[(be / s.E) * s.N + jj[be % s.E] + 1]++;
  }
  std::partial_sum(out.start.begin(), out.start.end(), out.start.begin());
  return out;
}

bool is_half(const at::Tensor& x) {
  return x.scalar_type() == at::kHalf || x.scalar_type() == at::kBFloat16;
}

// (B, M, C, X, Y) half tensor -> float32 with channels-last storage, viewed in the same shape.
at::Tensor widen_channels_last(const at::Tensor& x) {
  const auto view = x.permute({0, 1, 3, 4, 2});
  return at::empty(view.sizes(), x.options().dtype(at::kFloat)).copy_(view).permute({0, 1, 4, 2, 3});
}

// Rows `rows` of dim 1 of a (B, M, C, X, Y) half tensor -> float32 (B, m, C, X, Y) with
// channels-last storage. The rows are picked from the channels-last view, so a buffer already
// stored channels-last is read in streaming order (no transposing copy).
at::Tensor widen_rows_channels_last(const at::Tensor& x, const at::Tensor& rows) {
  return x.permute({0, 1, 3, 4, 2}).index_select(1, rows).to(at::kFloat).permute({0, 1, 4, 2, 3});
}

void check_index_range(const int64_t* index, int64_t n, int64_t bound, const char* name, const char* what) {
  for (int64_t i = 0; i < n; ++i)
    TORCH_CHECK(index[i] >= 0 && index[i] < bound, name, " must index the ", bound, " ", what, ", got ", index[i],
                " at position ", i);
}

}  // namespace

at::Tensor corr_forward_cpu(const at::Tensor& fmap1_in, const at::Tensor& fmap2_in, const at::Tensor& coords_in,
                            const at::Tensor& ii_in, const at::Tensor& jj_in, int64_t radius,
                            const std::optional<at::Tensor>& kept_edges) {
  AUTOLOOP_CHECK_CPU(fmap1_in);
  const CorrSizes s = autoloop::corr_check_inputs(fmap1_in, fmap2_in, coords_in, ii_in, jj_in, radius, kept_edges);
  TORCH_CHECK(s.P <= kMaxPatch, "fmap1 patch side P must be <= ", kMaxPatch, " on CPU, got ", s.P);
  if (is_half(fmap1_in)) {
    // widen only the patches and frames the edges read: a VO ring buffer holds many more
    check_index_range(ii_in.contiguous().data_ptr<int64_t>(), s.E, s.K, "ii", "patches of fmap1");
    check_index_range(jj_in.contiguous().data_ptr<int64_t>(), s.E, s.N, "jj", "frames of fmap2");
    const auto patches = at::_unique(ii_in, /*sorted=*/true, /*return_inverse=*/true);
    const auto frames = at::_unique(jj_in, /*sorted=*/true, /*return_inverse=*/true);
    return corr_forward_cpu(widen_rows_channels_last(fmap1_in, std::get<0>(patches)),
                            widen_rows_channels_last(fmap2_in, std::get<0>(frames)), coords_in,
                            std::get<1>(patches), std::get<1>(frames), radius, kept_edges)
        .to(fmap1_in.scalar_type());
  }
  const auto f1 = channels_last(fmap1_in), f2 = channels_last(fmap2_in);
  const auto coords = coords_in.contiguous();
  const auto ii = ii_in.contiguous(), jj = jj_in.contiguous();
  check_index_range(ii.data_ptr<int64_t>(), s.E, s.K, "ii", "patches of fmap1");
  check_index_range(jj.data_ptr<int64_t>(), s.E, s.N, "jj", "frames of fmap2");
  auto out = at::empty({s.B, s.E, s.D, s.D, s.P, s.P}, fmap1_in.options());
  if (out.numel() == 0) return out;
  const auto all_edges = at::arange(s.E, ii.options());

  AT_DISPATCH_FLOATING_TYPES(f1.scalar_type(), "corr_forward_cpu", [&] {
    using T = scalar_t;
    const T* f1_p = f1.data_ptr<T>();
    const T* f2_p = f2.data_ptr<T>();
    const T* xy_p = coords.data_ptr<T>();
    const int64_t* ii_p = ii.data_ptr<int64_t>();
    const int64_t* jj_p = jj.data_ptr<int64_t>();
    T* out_p = out.data_ptr<T>();
    const int64_t PP = s.P * s.P, Tn = s.T, D = s.D, C = s.C, H = s.H, W = s.W;
    const SpatialOrder<T> order = spatial_order<T>(xy_p, jj_p, all_edges.data_ptr<int64_t>(), s.E, s);
    autoloop::parallel_for(0, s.B * s.E, 4, [&](int64_t begin, int64_t end) {
      std::vector<T> dots(PP * Tn * Tn);
      std::vector<Window<T>> win(PP);
      T dense[kGroup * kMaxUnion];
      for (int64_t i = begin; i < end; ++i) {
        const int64_t be = order.rows[i], b = be / s.E, e = be % s.E;
        const T* frame = f2_p + (b * s.N + jj_p[e]) * H * W * C;
        const T* patch = f1_p + (b * s.K + ii_p[e]) * PP * C;
        const T* xy = xy_p + be * 2 * PP;
        T* dst = out_p + be * D * D * PP;
        for (int64_t p = 0; p < PP; ++p) win[p] = window_of(xy[p], xy[PP + p], s);
        std::fill(dots.begin(), dots.end(), T(0));  // taps outside the map stay 0
        auto row_dots = [&](const RowSpan& span) {
          const T* taps = frame + (span.row * W + span.col0) * C;
          const T* f[kGroup];
          for (int k = 0; k < span.na; ++k) f[k] = patch + span.act[k] * C;
          with_pixels(span.na, [&](auto np) {
            for_tap_blocks(span.ncols, [&](auto nt, int64_t t) {
              dots_block<T, decltype(np)::value, decltype(nt)::value>(taps + t * C, f, C, dense + t, kMaxUnion);
            });
          });
          for (int k = 0; k < span.na; ++k) {  // keep the columns inside each pixel's own window
            const Window<T>& w = win[span.act[k]];
            const int64_t lo = std::max(span.col0, w.col0), hi = std::min(span.col0 + span.ncols, w.col0 + Tn);
            T* drow = dots.data() + (span.act[k] * Tn + span.row - w.row0) * Tn - w.col0;
            for (int64_t col = lo; col < hi; ++col) drow[col] = dense[k * kMaxUnion + col - span.col0];
          }
        };
        visit_rows(win.data(), s, row_dots,
                   [&](int64_t row, int64_t lo, int64_t hi) { prefetch_row(frame + row * W * C, lo, hi, C); });
        // blend to the D x D offsets; the P*P pixels are the fastest output axis
        T wts[kMaxPatch * kMaxPatch][4];
        for (int64_t p = 0; p < PP; ++p) {
          const Window<T>& w = win[p];
          wts[p][0] = (1 - w.fy) * (1 - w.fx), wts[p][1] = (1 - w.fy) * w.fx;
          wts[p][2] = w.fy * (1 - w.fx), wts[p][3] = w.fy * w.fx;
        }
        for (int64_t j = 0; j < D; ++j) {       // x-offset
          for (int64_t i2 = 0; i2 < D; ++i2) {  // y-offset
            T* o = dst + (j * D + i2) * PP;
            for (int64_t p = 0; p < PP; ++p) {
              const T* d = dots.data() + (p * Tn + i2) * Tn + j;
              o[p] = wts[p][0] * d[0] + wts[p][1] * d[1] + wts[p][2] * d[Tn] + wts[p][3] * d[Tn + 1];
            }
          }
        }
      }
    });
  });
  return out;
}

std::tuple<at::Tensor, at::Tensor> corr_backward_cpu(const at::Tensor& grad_in, const at::Tensor& fmap1_in,
                                                     const at::Tensor& fmap2_in, const at::Tensor& coords_in,
                                                     const at::Tensor& ii_in, const at::Tensor& jj_in, int64_t radius,
                                                     const std::optional<at::Tensor>& kept_edges_in) {
  AUTOLOOP_CHECK_CPU(fmap1_in);
  const CorrSizes s = autoloop::corr_check_inputs(fmap1_in, fmap2_in, coords_in, ii_in, jj_in, radius, kept_edges_in);
  TORCH_CHECK(s.P <= kMaxPatch, "fmap1 patch side P must be <= ", kMaxPatch, " on CPU, got ", s.P);
  autoloop::corr_check_grad(grad_in, fmap1_in, s);
  if (is_half(fmap1_in)) {
    const auto grads = corr_backward_cpu(grad_in.to(at::kFloat), widen_channels_last(fmap1_in),
                                         widen_channels_last(fmap2_in), coords_in, ii_in, jj_in, radius, kept_edges_in);
    // .to keeps the channels-last strides
    return {std::get<0>(grads).to(fmap1_in.scalar_type()), std::get<1>(grads).to(fmap1_in.scalar_type())};
  }
  const auto f1 = channels_last(fmap1_in), f2 = channels_last(fmap2_in);
  const auto grad = grad_in.contiguous(), coords = coords_in.contiguous();
  const auto ii = ii_in.contiguous(), jj = jj_in.contiguous();
  check_index_range(ii.data_ptr<int64_t>(), s.E, s.K, "ii", "patches of fmap1");
  check_index_range(jj.data_ptr<int64_t>(), s.E, s.N, "jj", "frames of fmap2");
  at::Tensor kept;
  if (kept_edges_in.has_value()) {
    kept = kept_edges_in->contiguous();
    check_index_range(kept.data_ptr<int64_t>(), kept.size(0), s.E, "kept_edges", "edges");
  } else {
    kept = at::arange(s.E, ii.options());
  }
  auto g2 = at::zeros_like(f2);  // channels-last gradient of fmap2
  const int64_t BF = s.B * s.N;
  const int64_t bins = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), BF));
  // fmap1's gradient: one private accumulator per bin (bins run concurrently and share patches)
  auto g1_bins = at::zeros({bins, s.B, s.K, s.P, s.P, s.C}, f1.options());

  AT_DISPATCH_FLOATING_TYPES(f1.scalar_type(), "corr_backward_cpu", [&] {
    using T = scalar_t;
    const T* f1_p = f1.data_ptr<T>();
    const T* f2_p = f2.data_ptr<T>();
    const T* xy_p = coords.data_ptr<T>();
    const T* grad_p = grad.data_ptr<T>();
    T* g1_p = g1_bins.data_ptr<T>();
    T* g2_p = g2.data_ptr<T>();
    const int64_t* ii_p = ii.data_ptr<int64_t>();
    const int64_t* jj_p = jj.data_ptr<int64_t>();
    const int64_t PP = s.P * s.P, Tn = s.T, D = s.D, C = s.C, H = s.H, W = s.W;
    const int64_t g1_size = s.B * s.K * PP * C;
    const SpatialOrder<T> order = spatial_order<T>(xy_p, jj_p, kept.data_ptr<int64_t>(), kept.size(0), s);

    // frames dealt to the bins by edge count, longest first, onto the least loaded bin; each
    // frame's gradient is then written by one thread only
    std::vector<std::vector<int64_t>> frame_bins(bins);
    {
      std::vector<int64_t> frames(BF);
      std::iota(frames.begin(), frames.end(), 0);
      auto count = [&](int64_t f) { return order.start[f + 1] - order.start[f]; };
      std::stable_sort(frames.begin(), frames.end(), [&](int64_t x, int64_t y) { return count(x) > count(y); });
      std::vector<int64_t> load(bins, 0);
      for (int64_t f : frames) {
        const int64_t t = std::min_element(load.begin(), load.end()) - load.begin();
        frame_bins[t].push_back(f);
        load[t] += count(f);
      }
    }

    autoloop::parallel_for(0, bins, 1, [&](int64_t begin, int64_t end) {
      std::vector<T> taps(PP * Tn * Tn);
      std::vector<Window<T>> win(PP);
      T g[kGroup * kMaxUnion];
      for (int64_t bin = begin; bin < end; ++bin) {
        T* g1_bin = g1_p + bin * g1_size;
        for (int64_t bf : frame_bins[bin]) {
          const T* frame = f2_p + bf * H * W * C;
          T* gframe = g2_p + bf * H * W * C;
          for (int64_t q = order.start[bf]; q < order.start[bf + 1]; ++q) {
            const int64_t be = order.rows[q], b = be / s.E, e = be % s.E;
            const T* patch = f1_p + (b * s.K + ii_p[e]) * PP * C;
            T* acc = g1_bin + (b * s.K + ii_p[e]) * PP * C;
            // the tap gradients of every pixel (T x T each, [row][col]): the blend's adjoint
            const T* xy = xy_p + be * 2 * PP;
            for (int64_t p = 0; p < PP; ++p) {
              win[p] = window_of(xy[p], xy[PP + p], s);
              unblend(grad_p + be * D * D * PP + p, D * PP, PP, win[p], D, taps.data() + p * Tn * Tn);
            }
            auto row_grads = [&](const RowSpan& span) {
              // the span's tap gradients along its columns, 0 outside each pixel's own window
              for (int k = 0; k < span.na; ++k) {
                const Window<T>& w = win[span.act[k]];
                const T* trow = taps.data() + (span.act[k] * Tn + span.row - w.row0) * Tn - w.col0;
                T* gk = g + k * kMaxUnion - span.col0;
                for (int64_t col = span.col0; col < span.col0 + span.ncols; ++col)
                  gk[col] = (col >= w.col0 && col < w.col0 + Tn) ? trow[col] : T(0);
              }
              const int64_t offset = (span.row * W + span.col0) * C;
              T* a[kGroup];
              const T* f[kGroup];
              for (int k = 0; k < span.na; ++k) a[k] = acc + span.act[k] * C, f[k] = patch + span.act[k] * C;
              with_pixels(span.na, [&](auto np) {
                for_tap_blocks(span.ncols, [&](auto nt, int64_t t) {
                  constexpr int NP = decltype(np)::value, NT = decltype(nt)::value;
                  gather_block<T, NP, NT>(frame + offset + t * C, g + t, kMaxUnion, C, a);
                  scatter_block<T, NP, NT>(gframe + offset + t * C, g + t, kMaxUnion, f, C);
                });
              });
            };
            visit_rows(win.data(), s, row_grads, [&](int64_t row, int64_t lo, int64_t hi) {
              prefetch_row(frame + row * W * C, lo, hi, C);
              prefetch_row(gframe + row * W * C, lo, hi, C);
            });
          }
        }
      }
    });
  });
  auto g1 = bins == 1 ? g1_bins[0] : g1_bins.sum(0);
  // back to the (B, K, C, P, P) / (B, N, C, H, W) shapes, keeping the channels-last storage
  return {g1.permute({0, 1, 4, 2, 3}), g2.permute({0, 1, 4, 2, 3})};
}

TORCH_LIBRARY_IMPL(autoloop, CPU, m) {
  m.impl("corr_forward", &corr_forward_cpu);
  m.impl("corr_backward", &corr_backward_cpu);
}
