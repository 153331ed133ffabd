// soft_agg: softmax-weighted pooling of edge features over groups of edges, per channel
// (the core of DPVO's SoftAgg: y_g = sum over the edges e of group g of
// softmax_g(scores)_e * values_e, the softmax taken over the group's edges channel by channel).
//
// Args:
//   values, scores: (B, E, D) float32 or float64, unit stride along D (rows may be strided, e.g.
//     the two halves of one fused (B, E, 2D) product).
//   group: (E,) int64 group of each edge, in [0, num_groups).
//   num_groups: G.
// Returns (forward): (B, G, D) pooled features; 0 for a group without edges.
// Backward: with w the softmax weights and y the pooled output,
//   grad_values_e = w_e * grad_g,   grad_scores_e = w_e * grad_g * (values_e - y_g).
#pragma once
#include <torch/extension.h>

#include <tuple>

at::Tensor soft_agg_forward_cpu(const at::Tensor& values, const at::Tensor& scores, const at::Tensor& group,
                                int64_t num_groups);
std::tuple<at::Tensor, at::Tensor> soft_agg_backward_cpu(const at::Tensor& grad, const at::Tensor& values,
                                                         const at::Tensor& scores, const at::Tensor& group,
                                                         const at::Tensor& pooled);
