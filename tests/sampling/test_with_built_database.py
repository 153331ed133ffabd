"""End to end: a loop database built by the real pipeline feeds the training set unchanged."""

from pathlib import Path

import pytest
import torch

from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.loops import LoopDatabase
from autoloop.loops.build import main as build_main
from autoloop.loops.config import LoopConfig
from autoloop.sampling import SamplingConfig, TrainingSet

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("built") / "data"
    for k, (world, path) in enumerate([("room", "loop"), ("street", "back_and_forth")]):
        generate(root / f"s{k}", SyntheticConfig(frames=100, width=160, height=120, seed=20 + k, world=world,
                                                 path=path, laps=2))
    cfg = load_config(LoopConfig, REPO / "configs" / "loops.yaml",
                      ["retrieval.min_frame_gap=20", "descriptor.codebook_frames=16"])
    db = build_main(cfg, root, root.parent / "loops.db", workers=1, report=False, progress=False)
    return root, db


def test_training_set_from_a_built_database(built):
    root, db = built
    with LoopDatabase.open(db) as handle:
        stored = {(p.sequence, p.i, p.j) for p in handle.pairs() if p.gt_overlap is not None and p.gt_overlap >= 0.5}
    assert stored, "the tiny scenes should give verified loop pairs"
    ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8, loop_clip_share=1.0))
    assert ts.summary["pairs_kept"] == len(stored) and ts.summary["sequences_missing"] == 0
    assert {(s.name, p.i, p.j) for s in ts.sequences for p in s.pairs} == stored
    clip = ts.sample(torch.Generator().manual_seed(0))
    assert clip.is_loop_clip and clip.loop_pairs.shape[0] >= 1
    a, b = clip.loop_pairs[0].tolist()
    assert (clip.sequence, clip.frame_ids[a], clip.frame_ids[b]) in stored
    assert clip.batch()["images"].shape == (1, 8, 3, 120, 160)
