"""The intermediate weights in weights/intermediate/ are the files their README describes and load strictly."""

from __future__ import annotations

import hashlib
import re

import pytest
import torch

from autoloop.config import REPO_ROOT
from autoloop.model.checkpoint import load_model

FOLDER = REPO_ROOT / "weights" / "intermediate"


def recorded_sha256() -> dict[str, str]:
    """``{file name: sha256}`` from the README's ``` `NAME.pth` ``` headings and ``sha256:`` lines."""
    text = (FOLDER / "README.md").read_text()
    names = re.findall(r"^`([\w.]+\.pth)` —", text, flags=re.M)
    digests = re.findall(r"sha256: `([0-9a-f]{64})`", text)
    assert len(names) == len(digests) > 0, "every weights file in the README needs one sha256 line"
    return dict(zip(names, digests))


def test_readme_lists_every_weights_file():
    assert sorted(recorded_sha256()) == sorted(p.name for p in FOLDER.glob("*.pth"))


@pytest.mark.parametrize("name", sorted(p.name for p in FOLDER.glob("*.pth")))
def test_weights_match_their_readme_and_load_strictly(name):
    path = FOLDER / name
    assert hashlib.sha256(path.read_bytes()).hexdigest() == recorded_sha256()[name]
    model = load_model(path, strict=True)
    parameters = list(model.parameters())
    assert sum(p.numel() for p in parameters) == 3_384_324
    assert all(torch.isfinite(p).all() for p in parameters)
