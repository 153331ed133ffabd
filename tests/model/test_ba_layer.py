"""TrainingBA's build choice under no_grad (issue 11 §3): kernel (float64 inside) or reference."""

from __future__ import annotations

import pytest
import torch

from autoloop.model.ba_layer import TrainingBA
from autoloop.model.network import AutoLoopNet
from autoloop.ops._backend import load_extension

from tests.model.test_network import feature_state

needs_ext = pytest.mark.skipif(load_extension() is None, reason="autoloop._C is not built")


def _three_steps(net, grad: bool):
    torch.manual_seed(0)
    state = feature_state(net, frames=10, initial=8, seed=3)
    with torch.set_grad_enabled(grad):
        outs = [net.step(state, i) for i in range(3)]
    return torch.stack([o.poses.data for o in outs]).detach(), state.patches.detach()


def test_reference_under_no_grad_computes_as_training():
    torch.manual_seed(1)
    net = AutoLoopNet(ba_step=TrainingBA(no_grad_kernel=False))
    with_grad = _three_steps(net, grad=True)
    without = _three_steps(net, grad=False)
    assert torch.equal(with_grad[0], without[0]) and torch.equal(with_grad[1], without[1])


@needs_ext
def test_kernel_under_no_grad_is_close_to_training():
    torch.manual_seed(1)
    net = AutoLoopNet()  # default: kernel without gradients
    assert net.ba_step.no_grad_kernel
    training = _three_steps(net, grad=True)
    validation = _three_steps(net, grad=False)
    assert not torch.equal(training[0], validation[0])  # float64 inside: not the same numbers
    torch.testing.assert_close(validation[0], training[0], rtol=0, atol=1e-4)
    torch.testing.assert_close(validation[1], training[1], rtol=1e-4, atol=1e-4)
