// instance_norm: per-image, per-channel normalisation of a channels-last feature map
// (nn.InstanceNorm2d without affine parameters or running statistics), forward only.
//
// Args:
//   x: (N, C, H, W) float32 or float64 with channels-last storage (N, H, W, C).
//   eps: added to the biased variance.
// Returns:
//   (N, C, H, W) channels-last: (x - mean) / sqrt(var + eps), mean and biased variance over
//   H x W per (image, channel), both taken in float64 (two passes, so no cancellation).
#pragma once
#include <torch/extension.h>

at::Tensor instance_norm_cpu(const at::Tensor& x, double eps);
