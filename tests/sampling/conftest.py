"""Tiny generated scenes shared by the sampling tests (generated once per session)."""

import pytest
from sampling_helpers import FRAMES, H, W

from autoloop.data.synthetic import SyntheticConfig, generate


@pytest.fixture(scope="session")
def scenes(tmp_path_factory):
    """Two 60-frame 64x48 looping sequences (two laps: frame k revisits near k + 30)."""
    root = tmp_path_factory.mktemp("sampling_scenes")
    generate(root / "room", SyntheticConfig(frames=FRAMES, width=W, height=H, seed=5, world="room", path="loop",
                                            laps=2))
    generate(root / "street", SyntheticConfig(frames=FRAMES, width=W, height=H, seed=6, world="street", path="loop",
                                              laps=2))
    return root
