"""Benchmarks behind ``python scripts/bench.py NAME``: each module has ``run(args) -> dict``.

| name         | module                        | what it measures                                   |
|--------------|-------------------------------|----------------------------------------------------|
| kernels      | autoloop.bench.kernels        | corr / patchify / BA: extension vs reference twin  |
| train-step   | autoloop.bench.train_step     | one training forward+backward: time, memory, FLOPs, stage breakdown |
| vo           | autoloop.bench.vo             | streaming VO frames/s, stage breakdown, FLOPs/frame |
| loops        | autoloop.loops.bench          | loop database vs SIFT-extraction-only time         |
| loops-scale  | autoloop.loops.bench_scale    | loop database frames/s at 1 and P torchrun processes, merge time |
| synthetic    | autoloop.data.synthetic.bench | renderer frames per second                         |
| parity       | autoloop.bench.parity         | every kernel on CUDA against the CPU kernel (values, gradients) |
| vo-precision | autoloop.bench.vo_precision   | VO in fp32 and fp16 on a device: FPS of each, trajectory difference |
"""

BENCHMARKS = {
    "kernels": "autoloop.bench.kernels",
    "train-step": "autoloop.bench.train_step",
    "vo": "autoloop.bench.vo",
    "loops": "autoloop.loops.bench",
    "loops-scale": "autoloop.loops.bench_scale",
    "synthetic": "autoloop.data.synthetic.bench",
    "parity": "autoloop.bench.parity",
    "vo-precision": "autoloop.bench.vo_precision",
}
