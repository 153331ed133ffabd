"""Small generated scenes shared by the loop-database tests (generated once per session)."""

from pathlib import Path

import pytest

from autoloop.data.synthetic import SyntheticConfig, generate

REPO = Path(__file__).resolve().parents[2]

#: config overrides that make the tiny scenes work: short laps need a shorter loop gap
TINY = ["retrieval.min_frame_gap=20", "descriptor.codebook_frames=16"]


@pytest.fixture(scope="session")
def tiny_overrides():
    """Config overrides for ``tiny_scenes`` (as ``KEY=VALUE`` strings)."""
    return list(TINY)


@pytest.fixture(scope="session")
def tiny_scenes(tmp_path_factory):
    """Three 100-frame 160x120 sequences with revisits (laps of 50 frames)."""
    root = tmp_path_factory.mktemp("tiny_scenes")
    for k, (world, path) in enumerate([("room", "loop"), ("street", "back_and_forth"), ("room", "loop")]):
        generate(root / f"s{k}", SyntheticConfig(frames=100, width=160, height=120, seed=20 + k, world=world,
                                                 path=path, laps=2))
    return root


@pytest.fixture(scope="session")
def tiny_database(tiny_scenes, tmp_path_factory):
    """A single-process build (one worker) of ``tiny_scenes``: the reference of the resume and shard tests."""
    from autoloop.config import load_config
    from autoloop.loops.build import main as build_main
    from autoloop.loops.config import LoopConfig

    path = tmp_path_factory.mktemp("tiny_database") / "single.db"
    build_main(load_config(LoopConfig, None, TINY), tiny_scenes, path, progress=False, report=False, workers=1)
    return path
