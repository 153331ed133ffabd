"""Helpers shared by the tests and notebooks: on-manifold pose comparison.

Comparing quaternions entry by entry breaks on ``q`` versus ``-q`` (the same rotation), so poses
are compared through the size of their relative transform, ``||log(a^-1 b)||``.

    >>> import torch
    >>> from autoloop.geometry import SE3
    >>> x = SE3.exp(torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]))
    >>> assert_pose_close(x, SE3(-x.data * torch.tensor([-1, -1, -1, 1, 1, 1, 1.0])))
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from autoloop.geometry import SE3, SO3, LieGroup, Sim3

__all__ = ["as_group", "pose_error", "assert_pose_close", "load_module"]

_BY_SIZE = {4: SO3, 7: SE3, 8: Sim3}


def as_group(pose: LieGroup | torch.Tensor) -> LieGroup:
    """Wrap a raw tensor by its last dimension (4: SO3, 7: SE3, 8: Sim3); groups pass through."""
    if isinstance(pose, LieGroup):
        return pose
    if isinstance(pose, torch.Tensor) and pose.dim() >= 1 and pose.shape[-1] in _BY_SIZE:
        return _BY_SIZE[pose.shape[-1]](pose)
    shape = tuple(pose.shape) if isinstance(pose, torch.Tensor) else type(pose).__name__
    raise TypeError(f"expected an SO3/SE3/Sim3 or a tensor (..., 4|7|8), got {shape}")


def pose_error(a: LieGroup | torch.Tensor, b: LieGroup | torch.Tensor) -> torch.Tensor:
    """``(...)`` Euclidean norm of ``log(a^-1 b)`` (float64), broadcasting the batch dims."""
    a, b = as_group(a), as_group(b)
    if type(a) is not type(b):
        raise TypeError(f"cannot compare a {a.group_name} with a {b.group_name}")
    a, b = a.double().normalized(), b.double().normalized()
    return (a.inv() * b).log().norm(dim=-1)


def assert_pose_close(actual: LieGroup | torch.Tensor, expected: LieGroup | torch.Tensor,
                      atol: float = 1e-6, rtol: float = 0.0, msg: str = "") -> None:
    """Assert ``||log(actual^-1 expected)|| <= atol + rtol * ||log(expected)||`` element-wise.

    Args:
        actual, expected: group elements (or raw ``(..., 4|7|8)`` tensors) with broadcastable
            batch shapes; compared in float64 after normalising the quaternions.
        atol: absolute tolerance on the tangent-space distance.
        rtol: tolerance relative to the size of ``expected`` (its ``log`` norm).
        msg: prefix for the failure message.

    Raises:
        AssertionError: naming the worst element, its distance and the tolerance.
    """
    a, b = as_group(actual), as_group(expected)
    try:
        torch.broadcast_shapes(a.shape, b.shape)
    except RuntimeError:
        raise AssertionError(f"{msg}batch shapes {tuple(a.shape)} and {tuple(b.shape)} do not broadcast") from None
    err = pose_error(a, b)
    tol = atol + rtol * b.double().log().norm(dim=-1)
    excess = (err - tol).reshape(-1) if err.dim() else (err - tol).reshape(1)
    bad = ~(excess <= 0)  # NaN counts as a failure
    if bool(bad.any()):
        flat = int(torch.nan_to_num(excess, nan=float("inf")).argmax())
        idx = tuple(int(i) for i in torch.unravel_index(torch.tensor(flat), err.shape)) if err.dim() else ()
        raise AssertionError(
            f"{msg}{int(bad.sum())} of {excess.numel()} poses differ: worst at index {idx}, "
            f"||log(a^-1 b)|| = {float(err.reshape(-1)[flat]):.3e} > tolerance "
            f"{float(tol.expand_as(err).reshape(-1)[flat]):.3e}"
        )


def load_module(path: str | Path, name: str | None = None):
    """Import a Python file that is not in a package (a script in ``scripts/``, a test helper)
    as a module, so tests call its ``main(argv)`` in-process instead of starting an interpreter."""
    path = Path(path)
    spec = importlib.util.spec_from_file_location(name or path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
