"""Pinhole camera model with inverse depth (DPVO conventions).

Camera optical frame: x right, y down, z forward. Intrinsics are ``(fx, fy, cx, cy)``; pixel
``(x, y)`` means column x, row y, with pixel centres at integer coordinates (the pixel at array
index ``[r, c]`` is at ``(x, y) = (c, r)``).

A pixel with inverse depth ``d`` back-projects to the homogeneous point
``[(x - cx)/fx, (y - cy)/fy, 1, d]`` (the metric point scaled by ``d``), so a rigid transform can
be applied with ``SE3.act`` on 4-vectors and projection only needs ``X/Z, Y/Z``.
"""

from __future__ import annotations

import torch

__all__ = ["backproject", "project", "project_points", "unproject_depth", "pixel_grid", "resized_intrinsics"]


def _check_last(name: str, tensor: torch.Tensor, size: int) -> None:
    if not isinstance(tensor, torch.Tensor) or tensor.dim() < 1 or tensor.shape[-1] != size:
        shape = tuple(tensor.shape) if isinstance(tensor, torch.Tensor) else type(tensor).__name__
        raise ValueError(f"{name} must have shape (..., {size}), got {shape}")


def backproject(xy: torch.Tensor, inverse_depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Pixels with inverse depth -> homogeneous camera points.

    Args:
        xy: ``(..., 2)`` pixel coordinates (x = column, y = row).
        inverse_depth: ``(...)`` inverse depth d = 1/z (0 is a point at infinity).
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)``, broadcast against ``xy``'s batch dims.

    Returns:
        ``(..., 4)`` points ``[(x - cx)/fx, (y - cy)/fy, 1, d]``.
    """
    _check_last("xy", xy, 2)
    _check_last("intrinsics", intrinsics, 4)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    x = (xy[..., 0] - cx) / fx
    y = (xy[..., 1] - cy) / fy
    x, y, d = torch.broadcast_tensors(x, y, inverse_depth)
    return torch.stack([x, y, torch.ones_like(x), d], dim=-1)


def project(points: torch.Tensor, intrinsics: torch.Tensor, min_depth: float = 0.1) -> torch.Tensor:
    """Homogeneous (or metric) camera points -> pixels, ``x = fx X/Z + cx``, ``y = fy Y/Z + cy``.

    ``Z`` is clamped to ``>= min_depth`` as DPVO's PyTorch path does (points behind the camera
    project to finite but meaningless pixels; test validity with ``Z > 0.2`` on the homogeneous
    coordinate).

    Args:
        points: ``(..., 4)`` homogeneous ``[X, Y, Z, W]`` or ``(..., 3)`` metric points.
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)``, broadcast against the points' batch dims.
        min_depth: lower clamp of Z.

    Returns:
        ``(..., 2)`` pixel coordinates.
    """
    if points.shape[-1] not in (3, 4):
        raise ValueError(f"points must have shape (..., 3) or (..., 4), got {tuple(points.shape)}")
    _check_last("intrinsics", intrinsics, 4)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    z = points[..., 2].clamp_min(min_depth)
    return torch.stack([fx * points[..., 0] / z + cx, fy * points[..., 1] / z + cy], dim=-1)


def project_points(points: torch.Tensor, intrinsics: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Metric camera points -> pixels and depth, without clamping.

    Args:
        points: ``(..., 3)`` points in the camera frame.
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)``.

    Returns:
        ``(pixels (..., 2), depth (...))``; pixels of points with depth <= 0 are NaN-free but
        meaningless (the depth is returned so callers can mask them).
    """
    _check_last("points", points, 3)
    _check_last("intrinsics", intrinsics, 4)
    fx, fy, cx, cy = intrinsics.unbind(-1)
    z = points[..., 2]
    z_safe = torch.where(z.abs() > 1e-12, z, torch.full_like(z, 1e-12))
    return torch.stack([fx * points[..., 0] / z_safe + cx, fy * points[..., 1] / z_safe + cy], dim=-1), z


def pixel_grid(height: int, width: int, device=None, dtype=None) -> torch.Tensor:
    """``(H, W, 2)`` pixel coordinates ``(x, y) = (column, row)`` of every pixel centre."""
    dtype = dtype if dtype is not None else torch.get_default_dtype()
    ys, xs = torch.meshgrid(torch.arange(height, device=device, dtype=dtype),
                            torch.arange(width, device=device, dtype=dtype), indexing="ij")
    return torch.stack([xs, ys], dim=-1)


def unproject_depth(depth: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Depth maps (z-depth in metres) -> metric points in the camera frame.

    Args:
        depth: ``(..., H, W)`` z-depth.
        intrinsics: ``(..., 4)`` ``(fx, fy, cx, cy)`` with the same leading dims as ``depth``
            (or broadcastable to them).

    Returns:
        ``(..., H, W, 3)`` points ``z * [(x - cx)/fx, (y - cy)/fy, 1]``.
    """
    if depth.dim() < 2:
        raise ValueError(f"depth must have shape (..., H, W), got {tuple(depth.shape)}")
    _check_last("intrinsics", intrinsics, 4)
    grid = pixel_grid(depth.shape[-2], depth.shape[-1], device=depth.device, dtype=depth.dtype)
    k = intrinsics[..., None, None, :]
    x = (grid[..., 0] - k[..., 2]) / k[..., 0]
    y = (grid[..., 1] - k[..., 3]) / k[..., 1]
    x, y, z = torch.broadcast_tensors(x, y, depth)
    return torch.stack([x * z, y * z, z], dim=-1)


def resized_intrinsics(intrinsics, scale: float) -> torch.Tensor:
    """``(fx, fy, cx, cy)`` of images resized by ``scale`` with pixel centres kept in place (what
    ``F.interpolate(..., align_corners=False)`` and OpenCV's ``resize`` do): ``f' = s f`` and
    ``c' = s (c + 1/2) - 1/2``. (DPVO's own resizing multiplies all four, which is half a pixel
    off per unit of ``s - 1``.)

    Args:
        intrinsics: ``(..., 4)`` tensor or a sequence of four numbers.
        scale: the resize factor.

    Returns:
        ``(..., 4)`` tensor (float64 for a sequence, else the input's dtype).
    """
    k = intrinsics if isinstance(intrinsics, torch.Tensor) else torch.tensor([float(v) for v in intrinsics],
                                                                               dtype=torch.float64)
    _check_last("intrinsics", k, 4)
    s = float(scale)
    return torch.cat([s * k[..., :2], s * (k[..., 2:] + 0.5) - 0.5], dim=-1)
