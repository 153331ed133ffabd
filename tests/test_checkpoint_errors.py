"""``autoload_model`` / ``autoloop.load_model`` on files that are not checkpoints: the loader's own
error names the file and what it expected, and a pickled payload is never executed."""

from __future__ import annotations

import collections
import pickle
import zipfile

import numpy as np
import pytest
import torch

import autoloop
from autoloop.model.checkpoint import CheckpointError

EXPECTED = "expected a torch.save file holding a state dict"


class _Payload:
    """Pickles to 'call open(marker, "w")': running it would create the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _write(kind, path):
    if kind == "text":
        path.write_text("hello, I am not a checkpoint\n")
    elif kind == "numpy":
        np.save(path.with_suffix(".npy"), np.zeros(3))
        path.with_suffix(".npy").rename(path)
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "zip":
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("notes.txt", "a zip archive, not torch.save's")
    elif kind == "truncated":
        torch.save({"w": torch.zeros(1000)}, path)
        path.write_bytes(path.read_bytes()[:300])
    return path


@pytest.mark.parametrize("kind", ["text", "numpy", "empty", "zip", "truncated"])
def test_not_a_checkpoint_names_the_file_and_what_was_expected(tmp_path, kind):
    path = _write(kind, tmp_path / f"{kind}.pth")
    with pytest.raises(CheckpointError) as info:
        autoloop.load_model(path)
    message = str(info.value)
    assert str(path) in message and EXPECTED in message, message
    assert "KeyError" not in message.split(":")[0]


def test_whole_module_pickle_is_refused_with_the_loader_s_message(tmp_path):
    path = tmp_path / "module.pth"
    torch.save({"model": torch.nn.Linear(2, 2)}, path)
    with pytest.raises(CheckpointError, match="holds pickled Python objects") as info:
        autoloop.load_model(path)
    message = str(info.value)
    assert str(path) in message and "torch.nn.modules.linear.Linear" in message
    assert "save module.state_dict() instead" in message and EXPECTED in message
    assert "In PyTorch 2.6" not in message  # not torch's generic weights-only text


@pytest.mark.parametrize("protocol", [2, pickle.HIGHEST_PROTOCOL])
def test_pickled_code_is_never_run(tmp_path, protocol):
    marker = tmp_path / "payload_ran"
    path = tmp_path / "evil.pth"
    path.write_bytes(pickle.dumps({"state": _Payload(marker), "n": collections.Counter()}, protocol=protocol))
    with pytest.raises(CheckpointError, match=r"holds pickled Python objects") as info:
        autoloop.load_model(path)
    assert str(path) in str(info.value)
    assert not marker.exists()


def test_dict_of_non_tensors_is_named(tmp_path):
    path = tmp_path / "numbers.pth"
    torch.save({"patchify.fnet.conv1.weight": 3}, path)
    with pytest.raises(CheckpointError) as info:
        autoloop.load_model(path)
    assert str(path) in str(info.value)
