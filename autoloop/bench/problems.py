"""Small seeded random problems shared by the kernel tests (and handy for experiments).

``random_corr_problem`` is the one correlation problem generator of the suite
(``tests/ops/test_corr.py`` and ``tests/model/test_model_corr.py`` both draw from it); the
benchmark-sized generators live in :mod:`autoloop.bench.kernels`.
"""

from __future__ import annotations

import torch

__all__ = ["random_corr_problem"]


def random_corr_problem(B: int = 1, K: int = 6, N: int = 3, C: int = 10, P: int = 3, H: int = 9, W: int = 12,
                        E: int = 17, spread: float = 4.0, dtype=torch.float64, device="cpu", seed: int = 0,
                        patch_grid: bool = True, jitter: float = 0.4):
    """Random features, edges and coordinates for ``corr``: ``(fmap1, fmap2, coords, ii, jj)``.

    Edge centres are uniform over the map widened by ``spread`` pixels on every side, so
    windows lie inside, across and beyond the borders. With ``patch_grid`` the P×P pixels sit
    one pixel apart around the centre (as a reprojected patch does) plus Gaussian ``jitter``;
    without it they scatter around the centre with standard deviation ``jitter``.

    Shapes: fmap1 (B, K, C, P, P), fmap2 (B, N, C, H, W), coords (B, E, 2, P, P) (x, y),
    ii (E,) into K, jj (E,) into N. Drawn on the CPU in float64-independent order, then cast.
    """
    g = torch.Generator().manual_seed(seed)
    fmap1 = torch.randn(B, K, C, P, P, generator=g, dtype=dtype)
    fmap2 = torch.randn(B, N, C, H, W, generator=g, dtype=dtype)
    ii = torch.randint(0, K, (E,), generator=g)
    jj = torch.randint(0, N, (E,), generator=g)
    centre = torch.rand(B, E, 2, 1, 1, generator=g, dtype=dtype)
    centre = centre * torch.tensor([W + 2 * spread, H + 2 * spread], dtype=dtype).view(1, 1, 2, 1, 1) - spread
    if patch_grid:
        axis = torch.arange(P, dtype=dtype)
        grid = torch.stack(torch.meshgrid(axis, axis, indexing="xy"))
        centre = centre + grid - (P - 1) / 2
    coords = centre + jitter * torch.randn(B, E, 2, P, P, generator=g, dtype=dtype)
    return tuple(t.to(device) for t in (fmap1, fmap2, coords, ii, jj))
