"""Float32 geometry on the selected device (``pytest --device cuda``) against float64 CPU.

Checks that results stay on the inputs' device (nothing is hard-coded to the CPU) and that the
float32 paths agree with float64 to float32 accuracy.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from autoloop.geometry import SE3, Sim3
from autoloop.geometry.align import umeyama
from autoloop.geometry.patch_transform import transform_patches


def test_lie_ops_float32_on_device(device):
    g = torch.Generator().manual_seed(0)
    xi = torch.randn(64, 7, generator=g, dtype=torch.float64)
    phi = xi[:, 3:6]
    xi[:, 3:6] = phi / phi.norm(dim=-1, keepdim=True) * torch.linspace(0, 3.1, 64, dtype=torch.float64)[:, None]
    xi[:8, 3:6] *= 1e-4  # small-angle branches
    pts = torch.randn(64, 3, generator=g, dtype=torch.float64)
    for group, dim in ((SE3, 6), (Sim3, 7)):
        ref = group.exp(xi[:, :dim])
        x = group.exp(xi[:, :dim].float().to(device))
        assert x.device.type == torch.device(device).type and x.dtype == torch.float32
        torch.testing.assert_close(x.data.cpu().double(), ref.data, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(x.log().cpu().double(), xi[:, :dim], atol=2e-4, rtol=1e-4)
        torch.testing.assert_close((x * x.inv()).data.cpu().double(), group.identity(64, dtype=torch.float64).data,
                                   atol=1e-5, rtol=0)
        torch.testing.assert_close(x.act(pts.float().to(device)).cpu().double(), ref.act(pts), atol=1e-4, rtol=1e-5)
        assert group.identity(3, device=device).device.type == torch.device(device).type


def test_patch_transform_and_umeyama_on_device(device):
    g = torch.Generator().manual_seed(1)
    poses = SE3.exp(0.1 * torch.randn(1, 3, 6, generator=g, dtype=torch.float64))
    patches = torch.cat([torch.rand(1, 6, 2, 3, 3, generator=g, dtype=torch.float64) * 60 + 10,
                         0.5 + torch.rand(1, 6, 1, 3, 3, generator=g, dtype=torch.float64)], dim=2)
    intr = torch.tensor([80.0, 80.0, 40.0, 30.0], dtype=torch.float64).expand(1, 3, 4)
    kk = torch.arange(6).repeat_interleave(3)
    jj = torch.arange(3).repeat(6)
    ii = kk // 2
    ref = transform_patches(poses, patches, intr, ii, jj, kk, jacobians=True)
    out = transform_patches(poses.float().to(device), patches.float().to(device), intr.float().to(device),
                            ii.to(device), jj.to(device), kk.to(device), jacobians=True)
    for a, b in zip(out, ref):
        assert a.device.type == torch.device(device).type
        if a.dtype == torch.bool:
            assert torch.equal(a.cpu(), b)
        else:
            torch.testing.assert_close(a.cpu().double(), b, atol=1e-2, rtol=1e-4)
    src = torch.randn(50, 3, generator=g, dtype=torch.float64)
    truth = Sim3.exp(torch.randn(7, generator=g, dtype=torch.float64))
    est = umeyama(src.float().to(device), truth.act(src).float().to(device))
    assert est.data.device.type == torch.device(device).type
    got, want = est.data.cpu().double(), truth.data
    # Sim3 data [t, q, s]: translation and scale compare directly; q and -q are the same rotation,
    # so the quaternion is compared after aligning its sign, and the rotation matrices as well
    torch.testing.assert_close(got[:3], want[:3], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got[7], want[7], atol=1e-5, rtol=1e-5)
    sign = torch.sign(torch.dot(got[3:7], want[3:7]))
    torch.testing.assert_close(sign * got[3:7], want[3:7], atol=1e-5, rtol=0)
    rot = Rotation.from_quat(got[3:7].numpy()).as_matrix()
    np.testing.assert_allclose(rot, Rotation.from_quat(want[3:7].numpy()).as_matrix(), atol=1e-5)
    torch.testing.assert_close(est.act(src.float().to(device)).cpu().double(), truth.act(src), atol=1e-3, rtol=1e-4)
