"""The intermediate weights in weights/intermediate/ are the file their README describes and load strictly."""

from __future__ import annotations

import hashlib
import re

import torch

from autoloop.config import REPO_ROOT
from autoloop.model.checkpoint import load_model

FOLDER = REPO_ROOT / "weights" / "intermediate"


def test_continuation_weights_match_their_readme_and_load_strictly():
    path = FOLDER / "pretrain_continuation.pth"
    recorded = re.search(r"sha256: `([0-9a-f]{64})`", (FOLDER / "README.md").read_text()).group(1)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == recorded
    model = load_model(path, strict=True)
    parameters = list(model.parameters())
    assert sum(p.numel() for p in parameters) == 3_384_324
    assert all(torch.isfinite(p).all() for p in parameters)
