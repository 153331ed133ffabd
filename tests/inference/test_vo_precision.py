"""Reduced precision: a bf16 run of fixed weights on a fixed sequence stays close to the fp32 run.

Stated tolerance (measured 1.0–2.1 % and 1.9e-3 on this sequence): the flow corrections of
the probe and initial update rounds within 4 % (relative L2), the poses after the 12
initial rounds within 1e-2. Random weights, with the flow head scaled so that the rounds
move the poses, make later frames chaotic, so the comparison stops after initialisation.
"""

from __future__ import annotations

import pytest
import torch

from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.data.tartanair import TartanAirSequence
from autoloop.inference import NetworkUpdate, VisualOdometry, VOConfig
from autoloop.model.dpvo_net import DPVONet


class Recording(NetworkUpdate):
    def __init__(self, module):
        super().__init__(module)
        self.deltas = []

    def __call__(self, inputs):
        net, delta, weight = super().__call__(inputs)
        self.deltas.append(delta.float().clone())
        return net, delta, weight


@pytest.mark.parametrize("precision", ["bf16"])
def test_reduced_precision_run_stays_close_to_fp32(tmp_path, precision):
    folder = generate(tmp_path, SyntheticConfig(frames=8, width=160, height=120, seed=11, world="room", path="loop"))[0]
    seq = TartanAirSequence(folder)
    torch.manual_seed(0)
    net = DPVONet().eval()
    with torch.no_grad():
        net.update.d[1].weight.mul_(6.0)
        net.update.d[1].bias.mul_(6.0)
    runs = {}
    for p in ("fp32", precision):
        update = Recording(net.update)
        vo = VisualOdometry(net, VOConfig(patches_per_frame=16, precision=p, motion_probe_thresh=0.0),
                            seq.intrinsics, seed=3, update=update)
        for i in range(8):
            vo.track(float(i), seq.load_image(i))
        low = torch.float32 if p == "fp32" else torch.bfloat16
        # context features in the compute dtype; matching features in float32 on CPU, the
        # precision its correlation kernel reads
        assert vo.is_initialized and vo.features.imap_.dtype == low and vo.features.fmap1_.dtype == torch.float32
        runs[p] = (update.deltas, vo.graph.poses_[:8].clone())
    (ref, ref_poses), (low, low_poses) = runs["fp32"], runs[precision]
    assert len(ref) == len(low) == 7 + 12  # 7 probes, 12 initial rounds
    for a, b in zip(ref, low):
        assert float((a - b).norm() / a.norm()) < 0.04
    assert float((ref_poses - low_poses).abs().max()) < 1e-2
    assert float((ref_poses - low_poses).abs().max()) > 0  # the low-precision path really ran


def test_auto_precision_follows_the_hardware(monkeypatch):
    import autoloop.inference.config as config
    import autoloop.model.precision as precision

    for native, expected in ((True, torch.bfloat16), (False, torch.float32)):
        monkeypatch.setattr(precision, "cpu_has_native_bf16", lambda native=native: native)
        assert config.resolve_precision("auto", "cpu") == expected
    assert config.resolve_precision("auto", "cuda") == torch.float16
    assert config.resolve_precision("fp32", "cpu") == torch.float32
    with pytest.raises(ValueError, match="precision must be one of"):
        config.resolve_precision("fp8", "cpu")
