"""Build and install AutoLoop with its C++/CUDA extension ``autoloop._C``.

The extension is built from ``cuda_ext/``: the C++ CPU half (``cuda_ext/cpu/*.cpp``) always,
the CUDA half (``cuda_ext/cuda/*.cu``) as well when torch is a CUDA build and nvcc is found.
Environment switches:

* ``AUTOLOOP_NO_EXT=1``      skip the extension; everything runs on the pure-PyTorch references.
* ``AUTOLOOP_CPU_ONLY=1``    build only the CPU half, even where CUDA is available.
* ``AUTOLOOP_FORCE_CUDA=1``  build the CUDA half even when torch sees no GPU (e.g. in a container
                             build step); it still needs a CUDA build of torch and nvcc.
* ``AUTOLOOP_PORTABLE=1``    do not tune the CPU code for this machine (no ``-march=native``).

Install without build isolation so the build uses the torch you already have
(``pip install --no-build-isolation -e .``); ``make setup`` does this for you.
"""

import glob
import os
import sys

from setuptools import find_packages, setup

ROOT = os.path.dirname(os.path.abspath(__file__))


def _version() -> str:
    """``__version__`` from autoloop/version.py, read without importing the package."""
    namespace: dict = {}
    with open(os.path.join(ROOT, "autoloop", "version.py"), encoding="utf-8") as f:
        exec(f.read(), namespace)
    return namespace["__version__"]


def _flag(name: str) -> bool:
    return os.environ.get(name, "0").lower() in ("1", "true", "yes", "on")


def get_extensions():
    if _flag("AUTOLOOP_NO_EXT"):
        print("*** AUTOLOOP_NO_EXT is set: building WITHOUT autoloop._C; "
              "all ops use the (slower) pure-PyTorch references.", file=sys.stderr)
        return []
    import torch
    from torch.utils.cpp_extension import CUDA_HOME, CppExtension, CUDAExtension

    sources = ["cuda_ext/ext.cpp"] + sorted(glob.glob("cuda_ext/cpu/*.cpp"))
    cxx_flags = ["-O3", "-std=c++17"]
    if sys.platform.startswith("linux"):
        # at::parallel_for is an inline OpenMP loop: without -fopenmp it runs on one thread
        cxx_flags.append("-fopenmp")
        if not _flag("AUTOLOOP_PORTABLE"):
            cxx_flags.append("-march=native")
    with_cuda = (
        not _flag("AUTOLOOP_CPU_ONLY")
        and torch.version.cuda is not None
        and CUDA_HOME is not None
        and (torch.cuda.is_available() or _flag("AUTOLOOP_FORCE_CUDA"))
    )
    link_flags = ["-fopenmp"] if sys.platform.startswith("linux") else []
    include_dirs = [os.path.join(ROOT, "cuda_ext", "include")]
    if with_cuda:
        print(f"*** building autoloop._C with CUDA (nvcc from {CUDA_HOME})", file=sys.stderr)
        return [
            CUDAExtension(
                "autoloop._C",
                sources + sorted(glob.glob("cuda_ext/cuda/*.cu")),
                include_dirs=include_dirs,
                define_macros=[("WITH_CUDA", None)],
                extra_compile_args={"cxx": cxx_flags, "nvcc": ["-O3", "--use_fast_math", "-std=c++17"]},
                extra_link_args=link_flags,
            )
        ]
    print("*** building autoloop._C (CPU half only)", file=sys.stderr)
    return [CppExtension("autoloop._C", sources, include_dirs=include_dirs, extra_compile_args={"cxx": cxx_flags},
                         extra_link_args=link_flags)]


def get_cmdclass():
    try:
        from torch.utils.cpp_extension import BuildExtension
    except ImportError:
        return {}
    return {"build_ext": BuildExtension.with_options(use_ninja=True)}


setup(
    name="autoloop",
    version=_version(),
    description="Loop-closure-aware fine-tuning of DPVO with an RL-controlled loop-loss weight",
    license="MIT",
    # 3.10: the configs use `X | None` annotations, which typing.get_type_hints evaluates at load time
    python_requires=">=3.10",
    packages=find_packages(include=["autoloop", "autoloop.*"]),
    # the paper's published numbers, shown beside every evaluation table
    package_data={"autoloop.eval": ["published_results.csv"]},
    # torch is deliberately not pinned here: a loose requirement could pull a multi-GB CUDA
    # build. Install the torch you want first (see README); requirements.txt lists the rest.
    install_requires=[
        "numpy",
        "opencv-python-headless",
        "kornia",
        "scipy",
        "evo",
        "tensorboard",
        "pyyaml",
        "tqdm",
        "matplotlib",
    ],
    ext_modules=get_extensions(),
    cmdclass=get_cmdclass(),
    zip_safe=False,
)
