"""The weights in weights/ (the built-in model) and weights/intermediate/ are the files their
READMEs describe, and load strictly into the DPVO network."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest
import torch

from autoloop.config import REPO_ROOT
from autoloop.model.checkpoint import BUILTIN_WEIGHTS, load_model

FOLDERS = (REPO_ROOT / "weights", REPO_ROOT / "weights" / "intermediate")
FILES = [path for folder in FOLDERS for path in sorted(folder.glob("*.pth"))]


def recorded_sha256(folder: Path) -> dict[str, str]:
    """``{file name: sha256}`` from a README's ``` `NAME.pth` ``` headings and ``sha256:`` lines."""
    text = (folder / "README.md").read_text()
    names = re.findall(r"^`([\w.]+\.pth)` —", text, flags=re.M)
    digests = re.findall(r"sha256: `([0-9a-f]{64})`", text)
    assert len(names) == len(digests) > 0, f"every weights file in {folder}/README.md needs one sha256 line"
    return dict(zip(names, digests))


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda f: f.relative_to(REPO_ROOT).as_posix())
def test_readme_lists_every_weights_file(folder):
    assert sorted(recorded_sha256(folder)) == sorted(p.name for p in folder.glob("*.pth"))


def test_the_builtin_model_is_shipped():
    assert BUILTIN_WEIGHTS in FILES and BUILTIN_WEIGHTS.stat().st_size <= 15 * 2**20


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_weights_match_their_readme_and_load_strictly(path):
    assert hashlib.sha256(path.read_bytes()).hexdigest() == recorded_sha256(path.parent)[path.name]
    model = load_model(path, strict=True)
    parameters = list(model.parameters())
    assert sum(p.numel() for p in parameters) == 3_384_324
    assert all(torch.isfinite(p).all() for p in parameters)
