// Input checks shared by every op of the extension: each names the argument and what was expected.
#pragma once
#include <torch/extension.h>

#define AUTOLOOP_CHECK_DIM(x, n) \
  TORCH_CHECK((x).dim() == (n), #x " must have " #n " dimensions, got shape ", (x).sizes())
#define AUTOLOOP_CHECK_CONTIGUOUS(x) TORCH_CHECK((x).is_contiguous(), #x " must be contiguous")
#define AUTOLOOP_CHECK_CPU(x) TORCH_CHECK((x).device().is_cpu(), #x " must be a CPU tensor")
#define AUTOLOOP_CHECK_CUDA(x) TORCH_CHECK((x).device().is_cuda(), #x " must be a CUDA tensor")
#define AUTOLOOP_CHECK_FLOAT(x) \
  TORCH_CHECK(at::isFloatingType((x).scalar_type()), #x " must be a floating-point tensor, got ", (x).scalar_type())
#define AUTOLOOP_CHECK_SAME_DTYPE(x, y) \
  TORCH_CHECK((x).scalar_type() == (y).scalar_type(), #x " and " #y " must have the same dtype, got ", \
              (x).scalar_type(), " and ", (y).scalar_type())
#define AUTOLOOP_CHECK_LONG(x) \
  TORCH_CHECK((x).scalar_type() == at::kLong, #x " must be an int64 tensor, got ", (x).scalar_type())

#include <cstdlib>
#include <cstring>

#include <ATen/OpMathType.h>

namespace autoloop {

// Coordinates and other continuous inputs travel in the op-math dtype of the features they
// index (float32 for float16 / bfloat16 maps, else the maps' own dtype).
inline void check_opmath_dtype(const at::Tensor& coords, const at::Tensor& fmap) {
  TORCH_CHECK(coords.scalar_type() == at::toOpMathType(fmap.scalar_type()), "coords must have dtype ",
              at::toOpMathType(fmap.scalar_type()), " (the op-math dtype of the map's ", fmap.scalar_type(),
              "), got ", coords.scalar_type());
}

// Checks that would cost a device-to-host sync (index ranges of CUDA tensors) run only when
// AUTOLOOP_DEBUG_CHECKS=1 is set in the environment (read once); the CPU halves always check,
// since there it costs no sync. Out-of-range indices on CUDA without it are undefined (as in
// any gather), so run once with the switch when in doubt.
inline bool debug_checks() {
  static const bool on = [] {
    const char* v = std::getenv("AUTOLOOP_DEBUG_CHECKS");
    return v != nullptr && (std::strcmp(v, "1") == 0 || std::strcmp(v, "true") == 0 || std::strcmp(v, "yes") == 0);
  }();
  return on;
}

}  // namespace autoloop
