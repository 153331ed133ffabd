// The one binding file of autoloop._C: every op schema, and the Python module stub.
// CPU implementations register themselves in cpu/*_cpu.cpp, CUDA ones in cuda/*_cuda.cu.
#include <torch/extension.h>

TORCH_LIBRARY(autoloop, m) {
  m.def("patchify_forward(Tensor fmap, Tensor coords, int radius) -> Tensor");
  m.def("patchify_backward(Tensor grad, Tensor coords, int radius, int height, int width) -> Tensor");
  // include/corr.h
  m.def("corr_forward(Tensor fmap1, Tensor fmap2, Tensor coords, Tensor ii, Tensor jj, int radius, "
        "Tensor? kept_edges=None) -> Tensor");
  m.def("corr_backward(Tensor grad, Tensor fmap1, Tensor fmap2, Tensor coords, Tensor ii, Tensor jj, "
        "int radius, Tensor? kept_edges=None) -> (Tensor, Tensor)");
  // include/instance_norm.h
  m.def("instance_norm(Tensor x, float eps) -> Tensor");
  // include/soft_agg.h
  m.def("soft_agg_forward(Tensor values, Tensor scores, Tensor group, int num_groups) -> Tensor");
  m.def("soft_agg_backward(Tensor grad, Tensor values, Tensor scores, Tensor group, Tensor pooled) "
        "-> (Tensor, Tensor)");
  // include/neighbors.h
  m.def("neighbors(Tensor kk, Tensor jj) -> (Tensor, Tensor)");
  // include/ba.h
  m.def("ba(Tensor poses, Tensor patches, Tensor intrinsics, Tensor targets, Tensor weights, Tensor ii, "
        "Tensor jj, Tensor kk, int t0, int t1, int iterations, float lmbda, float ep, float[]? bounds, "
        "float max_residual, str depth_update, bool structure_only) -> (Tensor, Tensor)");
}

static bool cuda_compiled() {
#ifdef WITH_CUDA
  return true;
#else
  return false;
#endif
}

static bool openmp_compiled() {
#ifdef _OPENMP
  return true;
#else
  return false;
#endif
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.doc() = "AutoLoop C++/CUDA kernels (ops are registered under torch.ops.autoloop)";
  m.def("cuda_compiled", &cuda_compiled, "True when the CUDA half of the extension was compiled");
  m.def("openmp_compiled", &openmp_compiled,
        "True when the CPU half was compiled with OpenMP (at::parallel_for; else the autoloop kernels split work over std::threads and the lead-owned patchify runs on one thread)");
}
