"""Resume checks the data, not only the config; a database moves with its data; the paper's settings."""

from __future__ import annotations

import shutil

import pytest

from autoloop.config import load_config
from autoloop.loops.build import main as build_main
from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError

REPO_CONFIGS = __import__("pathlib").Path(__file__).resolve().parents[2] / "configs"


def _rows(path):
    with LoopDatabase.open(path) as db:
        return [p.row() for p in db.pairs()]


@pytest.fixture
def built(tiny_scenes, tiny_overrides, tmp_path):
    """One sequence (s0) copied under tmp/a/data with its database at tmp/a/loops.db."""
    data = tmp_path / "a" / "data"
    shutil.copytree(tiny_scenes / "s0", data / "s0")
    cfg = load_config(LoopConfig, None, tiny_overrides)
    db = build_main(cfg, data, tmp_path / "a" / "loops.db", progress=False, report=False, workers=1)
    return cfg, data, db


def test_database_moves_with_its_data(built, tmp_path, capsys):
    cfg, data, db = built
    before = _rows(db)
    with LoopDatabase.open(db) as d:
        assert d.root == data.resolve()
        assert d._conn.execute("SELECT path FROM sequences").fetchall() == [("s0/room_loop_000",)]  # relative
    shutil.move(str(tmp_path / "a"), str(tmp_path / "b"))
    moved_db, moved_data = tmp_path / "b" / "loops.db", tmp_path / "b" / "data"
    with LoopDatabase.open(moved_db) as d:
        assert d.root == moved_data.resolve()  # found from the database's own location
        assert d.sequences()[0].path == str(moved_data.resolve() / "s0" / "room_loop_000")
    capsys.readouterr()
    build_main(cfg, moved_data, moved_db, progress=False, report=False, workers=1)
    err = capsys.readouterr().err
    assert "1 already done" in err and "the data moved from" in err
    assert _rows(moved_db) == before
    with LoopDatabase.open(moved_db) as d:
        assert d.meta["root"] == str(moved_data.resolve())


def test_resume_refuses_other_data_and_force_rebuilds(built, tmp_path):
    cfg, data, db = built
    seq = data / "s0" / "room_loop_000"
    # one frame fewer (image, depth and pose line): another sequence than the one in the database
    last = sorted((seq / "image_left").glob("*.png"))[-1]
    last.unlink()
    sorted((seq / "depth_left").glob("*.npy"))[-1].unlink()
    poses = (seq / "pose_left.txt").read_text().splitlines()
    (seq / "pose_left.txt").write_text("\n".join(poses[:-1]) + "\n")
    with pytest.raises(LoopDatabaseError, match=r"s0/room_loop_000'?: 100 frames in the database, 99 now.*--force"):
        build_main(cfg, data, db, progress=False, report=False, workers=1)
    # the sequence gone (renamed): named as missing
    seq.rename(seq.with_name("renamed"))
    with pytest.raises(LoopDatabaseError, match=r"'s0/room_loop_000' is in the database but not under"):
        build_main(cfg, data, db, progress=False, report=False, workers=1)
    build_main(cfg, data, db, progress=False, report=False, workers=1, force=True)
    with LoopDatabase.open(db) as d:
        assert [(r.name, r.num_frames, r.status) for r in d.sequences()] == [("s0/renamed", 99, "done")]


def test_paper_settings_threshold_the_plain_cosine(built, tmp_path, tiny_overrides):
    """configs/loops_paper.yaml: raw cosine >= 0.75, no overlap filter. With the VLAD-SIFT backend
    raw cosines of revisits stay below 0.75 on these scenes (why the default calibrates): no pairs.
    A lower raw threshold shows that the stored similarity is then the plain cosine."""
    _, data, db = built
    paper = load_config(LoopConfig, REPO_CONFIGS / "loops_paper.yaml", tiny_overrides)
    assert not paper.retrieval.calibrate_similarity and paper.verification.min_overlap_estimate == 0.0
    assert paper.retrieval.min_similarity == 0.75
    out = build_main(paper, data, tmp_path / "paper.db", progress=False, report=False, workers=1)
    with LoopDatabase.open(out) as d:
        assert len(d) == 0 and d.sequences()[0].num_candidates == 0
    low = load_config(LoopConfig, REPO_CONFIGS / "loops_paper.yaml", tiny_overrides + ["retrieval.min_similarity=0.3"])
    out = build_main(low, data, tmp_path / "low.db", progress=False, report=False, workers=1)
    with LoopDatabase.open(out) as d, LoopDatabase.open(db) as calibrated:
        plain = list(d.pairs())
        assert plain and all(0.3 <= p.similarity < 0.75 for p in plain)  # raw cosines: below the paper's 0.75
        # the default threshold is on the calibrated scale, where a revisit scores above 1
        assert max(p.similarity for p in calibrated.pairs()) > 1.0
        assert all(p.overlap_estimate >= 0.75 for p in calibrated.pairs())
