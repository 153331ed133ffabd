"""The command line and bad input: report, export, refused configs, truncated images, no poses."""

import shutil
import subprocess
import sys

import pytest
from pathlib import Path

from autoloop.testing import load_module
from autoloop.config import load_config
from autoloop.loops.build import LoopBuildError, main as build_main
from autoloop.loops.config import LoopConfig
from autoloop.loops.store.database import LoopDatabase, LoopDatabaseError

REPO = Path(__file__).resolve().parents[2]


def _cli(*args):
    """The real command, in a fresh interpreter."""
    return subprocess.run([sys.executable, str(REPO / "scripts" / "precompute_loops.py"), *args],
                          capture_output=True, text=True, cwd=REPO)


@pytest.fixture
def cli(capsys):
    """The same ``main(argv)`` in this process (no interpreter start-up): returns (code, out, err)."""
    module = load_module(REPO / "scripts" / "precompute_loops.py")

    def run(*args):
        code = module.main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


def test_cli_build_report_export_and_refusals(tiny_scenes, tiny_overrides, tmp_path, cli):
    db = tmp_path / "l.db"
    sets = [a for o in tiny_overrides for a in ("--set", o)]
    r = _cli("--root", str(tiny_scenes), "--out", str(db), "--no-progress", "--sequences", "s0*", *sets)
    assert r.returncode == 0, r.stderr
    assert "1 scenes processed" in r.stdout and "autoloop backend" in r.stderr
    assert (tmp_path / "l_pairs_per_scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code, out, _ = cli("--out", str(db), "--report")
    assert code == 0 and "s0/room_loop_000" in out and "time per stage" in out
    assert "a ground-truth loop is a pair" in out
    code, _, _ = cli("--out", str(db), "--export", str(tmp_path / "p.csv"))
    assert code == 0 and (tmp_path / "p.csv").read_text().startswith("sequence,i,j,similarity")
    # the same command again resumes: nothing left to do, nothing duplicated
    with LoopDatabase.open(db) as d:
        before = [p.row() for p in d.pairs()]
    code, _, err = cli("--root", str(tiny_scenes), "--out", str(db), "--no-progress", "--sequences", "s0*",
                       "--resume", *sets)
    assert code == 0 and "1 already done" in err
    with LoopDatabase.open(db) as d:
        assert [p.row() for p in d.pairs()] == before
    # another configuration is refused, naming the key; --force rebuilds
    code, _, err = cli("--root", str(tiny_scenes), "--out", str(db), "--no-progress", "--sequences", "s0*", *sets,
                       "--set", "retrieval.top_k=5")
    assert code == 2 and "retrieval.top_k: 3 in the database, 5 now" in err and "--force" in err
    code, _, err = cli("--root", str(tiny_scenes), "--out", str(db), "--no-progress", "--sequences", "s0*", *sets,
                       "--set", "retrieval.top_k=5", "--force")
    assert code == 0, err
    with LoopDatabase.open(db) as d:
        assert '"top_k": 5' in d.meta["config"]
    # clear errors
    code, _, err = cli("--root", str(tiny_scenes), "--out", str(tmp_path / "n.db"), "--descriptor", "netvlad")
    assert code == 2 and "--weights FILE" in err
    code, _, err = cli("--root", str(tiny_scenes), "--out", str(tmp_path / "x.db"), "--set", "retrieval.topk=5")
    assert code == 2 and "unknown key" in err and "retrieval.topk" in err
    code, _, err = cli("--out", str(tmp_path / "missing.db"), "--report")
    assert code == 2 and "not found" in err
    code, _, err = cli("--root", str(tmp_path / "nowhere"), "--out", str(tmp_path / "y.db"))
    assert code == 2 and "nowhere" in err


def test_bad_image_stops_or_is_skipped_and_poseless_sequence(tiny_scenes, tiny_overrides, tmp_path):
    root = tmp_path / "data"
    src = tiny_scenes / "s0" / "room_loop_000"
    shutil.copytree(src, root / "bad")
    victim = sorted((root / "bad" / "image_left").glob("*.png"))[37]
    victim.write_bytes(victim.read_bytes()[:200])  # truncated PNG
    shutil.copytree(src, root / "noposes", ignore=shutil.ignore_patterns("pose_left.txt"))
    cfg = load_config(LoopConfig, None, tiny_overrides)
    with pytest.raises(LoopBuildError, match=str(victim.name)):
        build_main(cfg, root, tmp_path / "a.db", progress=False, report=False, workers=1)
    build_main(cfg, root, tmp_path / "a.db", progress=False, report=False, skip_bad=True, workers=1)
    with LoopDatabase.open(tmp_path / "a.db") as db:
        recs = {r.name: r for r in db.sequences()}
        assert recs["bad"].status == "done" and recs["bad"].num_bad_frames == 1
        assert db.bad_frames("bad")[0][:3] == ("bad", 37, str(victim))
        assert not any(37 in (p.i, p.j) for p in db.pairs_of("bad"))
        assert all(p.gt_relative_pose is not None and p.gt_overlap is not None for p in db.pairs_of("bad"))
        noposes = db.pairs_of("noposes")
        assert recs["noposes"].status == "done" and not recs["noposes"].has_poses and len(noposes) > 0
        assert all(p.gt_relative_pose is None and p.gt_overlap is None for p in noposes)
    with pytest.raises(LoopDatabaseError, match="different configuration"):
        build_main(load_config(LoopConfig, None, tiny_overrides + ["verification.min_inliers=40"]), root, tmp_path / "a.db",
                   progress=False, report=False)


def test_gt_filter_drops_low_overlap_pairs(tiny_scenes, tiny_overrides, tiny_database, tmp_path):
    """The same build with --gt-filter 0.9 keeps exactly the unfiltered build's pairs of overlap >= 0.9."""
    cfg = load_config(LoopConfig, None, tiny_overrides)  # tiny_database's configuration, built the same way
    filt = build_main(cfg, tiny_scenes, tmp_path / "filt.db", progress=False, report=False, workers=1, gt_filter=0.9)
    with LoopDatabase.open(tiny_database) as a, LoopDatabase.open(filt) as b:
        keep = [p.row() for p in a.pairs() if p.gt_overlap >= 0.9]
        assert [p.row() for p in b.pairs()] == keep
        assert 0 < len(keep) < len(a) and b.summary()["gt_filtered"] == len(a) - len(keep)
        assert '"filter_min_overlap": 0.9' in b.meta["config"]


def test_ring_buffer_bounds_retrieval_and_memory(tiny_scenes, tiny_overrides, tmp_path):
    cfg = load_config(LoopConfig, None, tiny_overrides + ["retrieval.buffer_size=30", "retrieval.block_size=16"])
    out = build_main(cfg, tiny_scenes, tmp_path / "b.db", progress=False, report=False, workers=1,
                     sequences="s0*")
    with LoopDatabase.open(out) as db:
        rec = db.sequences()[0]
        assert all(20 <= p.j - p.i <= 30 for p in db.pairs())  # laps are 50 frames: nothing reachable
        assert rec.num_frames == 100 and rec.stats["buffered_frames_peak"] <= 30 + 16


def test_report_on_a_new_out_builds_first(tiny_scenes, tiny_overrides, tmp_path):
    db = tmp_path / "new.db"
    sets = [a for o in tiny_overrides for a in ("--set", o)]
    r = _cli("--root", str(tiny_scenes), "--out", str(db), "--report", "--no-progress", "--sequences", "s0*", *sets)
    assert r.returncode == 0, r.stderr
    assert db.is_file() and "1 scenes processed" in r.stdout and "time per stage" in r.stdout
    assert r.stdout.count("time per stage") == 1  # built, then reported once
    assert r.stderr.startswith("autoloop backend:")  # the backend line comes first


@pytest.mark.parametrize("frame", [0, 37])  # 0: read by the codebook step; 37: only by the sequence pass
def test_truncated_png_is_one_line_naming_the_frame(tiny_scenes, tiny_overrides, tmp_path, frame):
    root = tmp_path / "data"
    shutil.copytree(tiny_scenes / "s0" / "room_loop_000", root / "seq")
    victim = sorted((root / "seq" / "image_left").glob("*.png"))[frame]
    victim.write_bytes(victim.read_bytes()[:300])
    sets = [a for o in tiny_overrides for a in ("--set", o)]
    r = _cli("--root", str(root), "--out", str(tmp_path / "t.db"), "--no-progress", *sets)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and r.stderr.rstrip().endswith(errors[0])  # one line, and the last one
    assert str(victim) in errors[0] and f"frame {frame} of sequence seq" in errors[0] and "--skip-bad" in errors[0]
    # (--skip-bad itself: test_bad_image_stops_or_is_skipped_and_poseless_sequence)
