"""One CPU training step of AutoLoopNet, saved to a file (helper of ``test_train_step.py``).

Imported by the test (the run with the extension) and run as a script in a subprocess with
``AUTOLOOP_DISABLE_EXT=1`` (the switch is read once per process, so the run without the
extension needs its own interpreter)::

    python tests/model/train_step_helper.py SEQUENCE_DIR OUT_PREFIX float64,float32
"""

from __future__ import annotations

import sys

import torch

from autoloop.data.tartanair import TartanAirSequence
from autoloop.model.network import AutoLoopNet
from autoloop.ops._backend import backend_info

ITERATIONS = 6


def training_step(sequence, out_path, dtype: torch.dtype) -> None:
    """Forward (6 update/BA iterations) + a flow-style loss + backward; save loss, coords, poses, grads."""
    seq = TartanAirSequence(sequence)
    images = torch.stack([torch.from_numpy(seq.load_image(i)).permute(2, 0, 1) for i in range(len(seq))])[None]
    disps = (1.0 / torch.stack([torch.from_numpy(seq.load_depth(i)) for i in range(len(seq))]))[None]
    poses = seq.camera_to_world.inv().data[None]
    intrinsics = seq.intrinsics_tensor().expand(1, len(seq), 4).clone()
    images, disps, poses, intrinsics = (t.to(dtype) for t in (images, disps, poses, intrinsics))
    torch.manual_seed(0)
    net = AutoLoopNet().to(dtype)
    generator = torch.Generator().manual_seed(11)
    outputs = net(images, poses, disps, intrinsics, iterations=ITERATIONS, patches_per_image=8, initial_frames=4,
                  removal_probability=0.5, generator=generator)
    loss = 0.0
    for out in outputs:
        err = (out.coords - out.coords_gt).norm(dim=-1).flatten(2).min(dim=-1).values
        loss = loss + 0.1 * err[out.valid > 0.5].mean()
    loss.backward()
    torch.save({
        "extension_loaded": backend_info()["extension_loaded"],
        "loss": loss.detach(),
        "coords": [o.coords.detach() for o in outputs],
        "poses": [o.poses.data.detach() for o in outputs],
        "edges": [torch.stack([o.edges_ii, o.edges_jj]) for o in outputs],
        "grads": {k: p.grad for k, p in net.named_parameters()},
    }, out_path)


def main(argv=None) -> int:
    sequence, prefix, dtypes = (sys.argv[1:] if argv is None else argv)
    for name in dtypes.split(","):
        training_step(sequence, f"{prefix}_{name}.pt", getattr(torch, name))
    return 0


if __name__ == "__main__":
    sys.exit(main())
