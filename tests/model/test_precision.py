"""Reduced precision for encoders and update operator, chosen by the hardware."""

from __future__ import annotations

import pytest
import torch

from autoloop.model import precision
from autoloop.model.network import AutoLoopNet


def test_flags_parse(tmp_path):
    with_amx = tmp_path / "amx"
    with_amx.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f amx_bf16 amx_tile\n")
    without = tmp_path / "plain"
    without.write_text("processor\t: 0\nflags\t\t: fpu avx2 fma avx512f avx512_vnni\n")
    assert precision.cpu_bf16_flags(str(with_amx))
    assert not precision.cpu_bf16_flags(str(without))
    assert not precision.cpu_bf16_flags(str(tmp_path / "missing"))


def test_autocast_dtype_choices(monkeypatch):
    assert precision.autocast_dtype("fp32", "cpu") is None
    assert precision.autocast_dtype("bf16", "cpu") is torch.bfloat16
    assert precision.autocast_dtype("fp16", "cuda") is torch.float16
    assert precision.autocast_dtype("auto", "cuda") is torch.float16
    # auto on a CPU follows the hardware check, never bf16 without native support
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: False)
    assert precision.autocast_dtype("auto", "cpu") is None
    monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda: True)
    assert precision.autocast_dtype("auto", "cpu") is torch.bfloat16
    with pytest.raises(ValueError, match="precision must be one of"):
        precision.autocast_dtype("int8", "cpu")
    with pytest.raises(ValueError, match="precision must be one of"):
        AutoLoopNet(precision="half")


def test_bf16_forward_stays_near_fp32():
    """A bf16-autocast training forward of fixed weights on a fixed clip stays within a stated
    tolerance of the fp32 one: reprojected coordinates within 0.5 px (1/4 res) RMS after 3
    iterations, the model in float32 outside encoders and update operator."""
    torch.manual_seed(0)
    net32 = AutoLoopNet()
    net16 = AutoLoopNet(precision="bf16")
    net16.load_state_dict(net32.state_dict())
    g = torch.Generator().manual_seed(1)
    N, H, W = 9, 32, 48
    images = torch.rand(1, N, 3, H, W, generator=g) * 255
    xi = torch.zeros(1, N, 6)
    xi[..., 2] = -0.05 * torch.arange(N)
    from autoloop.geometry import SE3

    poses = SE3.exp(xi).data
    disps = 0.5 + 0.1 * torch.rand(1, N, H, W, generator=g)
    intrinsics = torch.tensor([40.0, 40.0, W / 2, H / 2]).expand(1, N, 4).clone()
    outs = []
    for net in (net32, net16):
        with torch.no_grad():
            outs.append(net(images, poses, disps, intrinsics, iterations=3, patches_per_image=4,
                            generator=torch.Generator().manual_seed(2)))
    for a, b in zip(*outs):
        assert b.coords.dtype == torch.float32 and b.poses.data.dtype == torch.float32
        rms = float((a.coords - b.coords).square().mean().sqrt())
        assert rms < 0.5, rms  # measured here: 0.002-0.004 px
    assert not torch.equal(outs[0][-1].coords, outs[1][-1].coords)  # bf16 did run
