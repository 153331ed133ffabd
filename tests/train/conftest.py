"""Generated scenes and their loop database, shared by the trainer tests (built once per session).

See ``_helpers.py`` for the test configuration (``TEST_SETS``).
"""

from __future__ import annotations

import pytest

from tests.train._helpers import TEST_SETS, TINY_CONFIG, _build_database


@pytest.fixture(scope="session")
def train_data(tmp_path_factory):
    """``{"root": Path, "db": Path}``: two generated scenes with loop pairs and their database."""
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.loops import LoopDatabase

    root = tmp_path_factory.mktemp("train_scenes")
    for k, (world, path) in enumerate([("room", "loop"), ("street", "back_and_forth")]):
        generate(root / f"s{k}", SyntheticConfig(frames=100, width=160, height=120, seed=20 + k, world=world,
                                                 path=path, laps=2))
    db = root.parent / f"{root.name}_loops.db"
    _build_database(root, db)
    with LoopDatabase.open(db) as opened:
        assert len(opened) > 0, "the generated scenes gave no loop pair: the trainer tests need some"
    return {"root": root, "db": db}


@pytest.fixture(scope="session")
def tiny_cfg(train_data, tmp_path_factory):
    """``configs/finetune_tiny.yaml`` with ``TEST_SETS`` on the generated data (out in a tmp folder)."""
    import dataclasses

    from autoloop.train import load_train_config

    cfg = load_train_config(TINY_CONFIG, TEST_SETS)
    return dataclasses.replace(cfg, data_roots=[train_data["root"]], loops_db=train_data["db"],
                               out=tmp_path_factory.mktemp("tiny_run"))


@pytest.fixture
def one_thread():
    """One intra-op thread for in-process training steps. Test subprocesses (and the ranks)
    run with one too: the forward's float rounding depends on it (two threads changed a
    gradient norm by 2e-4), and on a busy 2-core machine two threads are several times slower."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
