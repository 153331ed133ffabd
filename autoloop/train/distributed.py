"""Data-parallel training on ``torch.distributed`` (``torchrun --nproc_per_node N``).

One process per device. ``setup()`` reads torchrun's environment (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR``/``MASTER_PORT``) and joins the group with gloo on CPU and
NCCL on CUDA; without those variables it is a single process and every collective below is
the identity. The reductions the trainer needs are tiny (a few scalars per step): they go
through :func:`all_reduce_sum` and :func:`broadcast_floats`, gradients through
``DistributedDataParallel``.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass
from typing import Sequence

import torch
import torch.distributed as dist

__all__ = ["World", "setup", "teardown", "all_reduce_sum", "broadcast_floats", "resolve_device"]


@dataclass(frozen=True)
class World:
    """This process's place in the group.

    Attributes:
        rank, world_size, local_rank: as torchrun sets them (0, 1, 0 for a single process).
        device: the process's device.
        distributed: a process group is initialised.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    distributed: bool = False

    @property
    def is_main(self) -> bool:
        """Rank 0: the only process that writes files and logs."""
        return self.rank == 0


def resolve_device(spec: str, local_rank: int = 0) -> torch.device:
    """``"auto"`` -> ``cuda:LOCAL_RANK`` when CUDA is available, else CPU; other specs as given."""
    if spec == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    device = torch.device(spec)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(f"model.device={spec!r}: no CUDA device is visible to torch {torch.__version__}")
        if device.index is None:
            device = torch.device(f"cuda:{local_rank}")
    return device


def setup(device_spec: str = "auto", timeout_s: float = 1800.0) -> World:
    """Join the torchrun process group when launched by torchrun (else a single process)."""
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        return World(device=resolve_device(device_spec))
    rank, world_size = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", rank))
    device = resolve_device(device_spec, local_rank)
    if world_size == 1:
        return World(rank, 1, local_rank, device, False)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(seconds=timeout_s))
    return World(rank, world_size, local_rank, device, True)


def teardown(world: World, barrier: bool = True) -> None:
    """Leave the process group (after a final barrier, so no rank exits while others still reduce)."""
    if world.distributed and dist.is_initialized():
        if barrier:
            dist.barrier()
        dist.destroy_process_group()


def all_reduce_sum(world: World, values: Sequence[float]) -> list[float]:
    """Element-wise sum of ``values`` over the ranks (float64, identical on every rank)."""
    tensor = torch.tensor([float(v) for v in values], dtype=torch.float64)
    if world.distributed:
        tensor = tensor.to(world.device)
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return [float(v) for v in tensor.cpu()]


def broadcast_floats(world: World, values: Sequence[float], src: int = 0) -> list[float]:
    """Rank ``src``'s ``values`` on every rank (float64: a Python float survives exactly)."""
    tensor = torch.tensor([float(v) for v in values], dtype=torch.float64)
    if world.distributed:
        tensor = tensor.to(world.device)
        dist.broadcast(tensor, src=src)
    return [float(v) for v in tensor.cpu()]
