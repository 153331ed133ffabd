"""TrainingSet: sequences and pairs it keeps, the clips it draws, and every bad-data error."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from sampling_helpers import FRAMES, sequence_folder, write_db

from autoloop.data.tartanair import TartanAirSequence
from autoloop.loops.store.database import LoopDatabase
from autoloop.sampling import AugmentConfig, DataError, SamplingConfig, TrainingSet

ROOM, STREET = "room/room_loop_000", "street/street_loop_000"
#: revisits of the two-lap paths (frame k and k + 30) plus one pair whose stored overlap is low
PAIRS = {ROOM: [(3, 33), (12, 42), (20, 50)], STREET: [(5, 35), (15, 45)]}
LOW = {(ROOM, 20, 50): 0.1}
CFG = SamplingConfig(num_frames=8, loop_clip_share=0.5)


@pytest.fixture(scope="module")
def db(scenes, tmp_path_factory):
    return write_db(tmp_path_factory.mktemp("db") / "loops.db", scenes, PAIRS, LOW)


@pytest.fixture(scope="module")
def training_set(scenes, db):
    return TrainingSet.build([scenes], db, CFG)


def copy_scene(scenes, tmp_path, name="room"):
    dst = tmp_path / "data" / name / "seq"
    shutil.copytree(sequence_folder(scenes, name), dst)
    return tmp_path / "data", f"{name}/seq"


def test_summary_counts_every_filter(training_set):
    s = training_set.summary
    assert s["sequences_found"] == 2 and s["sequences_used"] == 2 and s["sequences_excluded"] == 0
    assert s["pairs_in_database"] == 5 and s["pairs_below_min_gt_overlap"] == 1 and s["pairs_kept"] == 4
    assert len(training_set) == 4
    kept = {(seq.name, p.i, p.j) for seq in training_set.sequences for p in seq.pairs}
    assert (ROOM, 20, 50) not in kept and (ROOM, 3, 33) in kept
    assert "pairs kept 4" in training_set.describe()


def test_overlap_filter_can_be_switched_off(scenes, db):
    ts = TrainingSet.build([scenes], db, SamplingConfig(num_frames=8, min_gt_overlap=None))
    assert ts.summary["pairs_kept"] == 5 and ts.summary["pairs_below_min_gt_overlap"] == 0


def test_clips_loop_and_plain(training_set):
    g = torch.Generator().manual_seed(0)
    clips = [training_set.sample(g) for _ in range(12)]
    loops = [c for c in clips if c.is_loop_clip]
    plains = [c for c in clips if not c.is_loop_clip]
    assert loops and plains
    for c in clips:
        batch = c.batch()
        assert batch["images"].shape == (1, 8, 3, 48, 64) and batch["disps"].shape == (1, 8, 48, 64)
        assert batch["poses"].data.shape == (1, 8, 7) and batch["intrinsics"].shape == (1, 8, 4)
        assert torch.isfinite(batch["disps"]).all() and 0 <= batch["images"].min() and batch["images"].max() <= 255
    for c in plains:
        assert c.loop_pairs.shape == (0, 2) and c.loop_targets().pairs.shape == (0, 2)  # no loop loss
    kept = {(seq.name, p.i, p.j) for seq in training_set.sequences for p in seq.pairs}
    for c in loops:
        assert c.loop_pairs.shape[0] >= 1
        for a, b in c.loop_pairs.tolist():
            assert (c.sequence, c.frame_ids[a], c.frame_ids[b]) in kept
        a, b = c.loop_pairs[0].tolist()
        assert 1 <= a <= 2 and 5 <= b <= 6  # frames before and after each loop frame (4 + 4 frames)


def test_sampling_is_a_function_of_the_generator(training_set):
    g = torch.Generator().manual_seed(7)
    training_set.sample(g)
    state = g.get_state()
    first = [training_set.sample(g) for _ in range(3)]
    g.set_state(state)
    second = [training_set.sample(g) for _ in range(3)]
    for x, y in zip(first, second):
        assert x.frame_ids == y.frame_ids and x.is_loop_clip == y.is_loop_clip
        assert torch.equal(x.images, y.images) and torch.equal(x.intrinsics, y.intrinsics)
        assert torch.equal(x.world_to_camera.data, y.world_to_camera.data)
    other = [training_set.sample(torch.Generator().manual_seed(8)) for _ in range(3)]
    assert any(o.frame_ids != f.frame_ids for o, f in zip(other, first))


def test_fingerprint_tracks_database_and_data(scenes, db, training_set, tmp_path):
    assert TrainingSet.build([scenes], db, CFG).fingerprint() == training_set.fingerprint()
    other = write_db(tmp_path / "other.db", scenes, {ROOM: [(3, 33)], STREET: [(5, 35), (15, 45)]}, LOW)
    assert TrainingSet.build([scenes], other, CFG).fingerprint() != training_set.fingerprint()


def test_dpvo_test_trajectories_are_excluded_by_path_suffix(scenes, tmp_path):
    root = tmp_path / "tartan"
    held_out = root / "office" / "office" / "Hard" / "P007"
    similar = root / "office2" / "office2" / "Hard" / "P0070"
    shutil.copytree(sequence_folder(scenes, "room"), held_out)
    shutil.copytree(sequence_folder(scenes, "street"), similar)
    db = write_db(tmp_path / "t.db", root, {"office/office/Hard/P007": [(3, 33)],
                                            "office2/office2/Hard/P0070": [(5, 35)]})
    ts = TrainingSet.build([root], db, CFG)
    assert [s.name for s in ts.sequences] == ["office2/office2/Hard/P0070"]
    assert ts.summary["sequences_excluded"] == 1 and ts.summary["sequences_with_pairs_excluded"] == 1
    ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8, exclude_dpvo_test=False))
    assert len(ts.sequences) == 2
    with pytest.raises(DataError, match="no usable loop pair"):
        TrainingSet.build([root], db, SamplingConfig(num_frames=8, exclude=("office2/Hard/P0070",)))


def test_several_roots(scenes, tmp_path):
    folders = {"room_loop_000": scenes / ROOM, "street_loop_000": scenes / STREET}
    db = write_db(tmp_path / "r.db", scenes, {"room_loop_000": [(3, 33)], "street_loop_000": [(5, 35)]},
                  folders=folders)
    ts = TrainingSet.build([scenes / "room", scenes / "street"], db, CFG)
    assert sorted(s.name for s in ts.sequences) == ["room_loop_000", "street_loop_000"]
    assert [s.sequence.path for s in sorted(ts.sequences, key=lambda s: s.name)] == list(folders.values())


def test_intrinsics_file_overrides_defaults(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    (root / name / "intrinsics.txt").write_text("40.0 41.0 30.5 22.5\n")
    db = write_db(tmp_path / "k.db", root, {name: [(3, 33)]})
    ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8, augment=AugmentConfig(enabled=False)))
    clip = ts.sample(torch.Generator().manual_seed(0))
    np.testing.assert_allclose(clip.intrinsics.numpy(), np.tile([40.0, 41.0, 30.5, 22.5], (8, 1)))


# ---------------------------------------------------------------------------------- bad data


def test_intrinsics_changed_after_the_database_was_built(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    db = write_db(tmp_path / "k2.db", root, {name: [(3, 33)]})
    (root / name / "intrinsics.txt").write_text("40.0 41.0 30.5 22.5\n")
    with pytest.raises(DataError, match=r"intrinsics \[40.0, 41.0, 30.5, 22.5\].*database verified.*rebuild"):
        TrainingSet.build([root], db, CFG)


def test_database_sequence_missing_from_the_data(scenes, tmp_path):
    db = write_db(tmp_path / "m.db", scenes, PAIRS)
    with LoopDatabase.open(db) as handle:  # a sequence the data does not hold
        rec = handle.sequences()[0]
        pairs = handle.pairs_of(rec.name)
        handle.write_sequence(type(rec)(**{**rec.__dict__, "name": "ghost/seq"}),
                              [type(p)(**{**p.__dict__, "sequence": "ghost/seq"}) for p in pairs])
    with pytest.raises(DataError, match="'ghost/seq'.*is not under"):
        TrainingSet.build([scenes], db, CFG)
    ts = TrainingSet.build([scenes], db, SamplingConfig(num_frames=8, allow_missing_sequences=True))
    assert ts.summary["sequences_missing"] == 1 and ts.summary["sequences_used"] == 2


def test_frame_count_differs(scenes, tmp_path):
    db = write_db(tmp_path / "f.db", scenes, PAIRS, frames={ROOM: FRAMES + 10})
    with pytest.raises(DataError, match=f"{FRAMES} frames, but the database has {FRAMES + 10}"):
        TrainingSet.build([scenes], db, CFG)


def test_image_size_differs(scenes, tmp_path):
    db = write_db(tmp_path / "s.db", scenes, PAIRS)
    with LoopDatabase.open(db) as handle:  # as if built from the same frames at half the size
        rec = next(r for r in handle.sequences() if r.name == ROOM)
        w, h = rec.image_size
        handle.write_sequence(type(rec)(**{**rec.__dict__, "image_size": [w // 2, h // 2]}), handle.pairs_of(ROOM))
    with pytest.raises(DataError, match=f"images are {w}x{h}, the database was built from {w // 2}x{h // 2}"):
        TrainingSet.build([scenes], db, CFG)
    ts = TrainingSet.build([scenes], db, SamplingConfig(num_frames=8, allow_missing_sequences=True))
    assert ts.summary["sequences_image_size_differs"] == 1 and ts.summary["sequences_frame_count_differs"] == 0


def test_sequence_without_depth(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    shutil.rmtree(root / name / "depth_left")
    db = write_db(tmp_path / "d.db", root, {name: [(3, 33)]})
    with pytest.raises(DataError, match="no depth_left"):
        TrainingSet.build([root], db, CFG)


def test_no_usable_pair(scenes, tmp_path):
    db = write_db(tmp_path / "n.db", scenes, {ROOM: [(3, 33)]}, {(ROOM, 3, 33): 0.2})
    with pytest.raises(DataError, match="no usable loop pair.*pairs below min gt overlap 1"):
        TrainingSet.build([scenes], db, CFG)


def test_non_finite_pose(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    db = write_db(tmp_path / "p.db", root, {name: [(3, 33)]})
    pose_file = root / name / "pose_left.txt"
    lines = pose_file.read_text().splitlines()
    lines[7] = "nan " + " ".join(lines[7].split()[1:])
    pose_file.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"pose_left.txt:8: non-finite"):
        TrainingSet.build([root], db, CFG)


def test_unreadable_image_is_found_before_training(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    db = write_db(tmp_path / "u.db", root, {name: [(3, 33)]})
    image = TartanAirSequence(root / name).image_paths[10]
    image.write_bytes(image.read_bytes()[:-40])  # truncated
    with pytest.raises(DataError, match=f"{image.name}: frame 10 is not a complete PNG"):
        TrainingSet.build([root], db, CFG)


def test_frames_marked_bad_are_never_sampled(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    bad = list(range(0, FRAMES, 3))
    db = write_db(tmp_path / "b.db", root, {name: [(4, 34), (3, 33)]}, bad_frames={name: bad})
    image = TartanAirSequence(root / name).image_paths[6]
    image.write_bytes(b"")  # a bad frame's file may be unreadable: it is skipped, not checked
    ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8, loop_clip_share=0.5))
    assert ts.summary["pairs_on_bad_frames"] == 1 and ts.summary["pairs_kept"] == 1
    g = torch.Generator().manual_seed(0)
    for _ in range(6):
        assert not set(ts.sample(g).frame_ids) & set(bad)


def test_image_broken_after_build_fails_at_load(scenes, tmp_path):
    root, name = copy_scene(scenes, tmp_path)
    db = write_db(tmp_path / "l.db", root, {name: [(3, 33)]})
    ts = TrainingSet.build([root], db, SamplingConfig(num_frames=8, loop_clip_share=1.0))
    for path in TartanAirSequence(root / name).image_paths:
        path.write_bytes(b"\x89PNG\r\n\x1a\n garbage IEND\xaeB`\x82")
    with pytest.raises(DataError, match="bad frame in a training clip.*cannot read image"):
        ts.sample(torch.Generator().manual_seed(0))


def test_missing_database_file(scenes, tmp_path):
    with pytest.raises(DataError, match="loop database not found"):
        TrainingSet.build([scenes], tmp_path / "none.db", CFG)
    with pytest.raises(DataError, match="dataset root is not a folder"):
        TrainingSet.build([Path(tmp_path / "nowhere")], tmp_path / "none.db", CFG)


def test_without_a_database_every_sequence_gives_plain_clips(scenes, tmp_path):
    # DPVO's own training (pretraining): no loop database, every sequence, plain clips only
    plain = SamplingConfig(num_frames=8, loop_clip_share=0.0)
    root, name = copy_scene(scenes, tmp_path, "street")
    only_room = write_db(tmp_path / "room.db", scenes, {ROOM: [(3, 33)]})
    assert [s.name for s in TrainingSet.build([scenes], only_room, plain).sequences] == [ROOM]
    ts = TrainingSet.build([scenes], None, plain)
    assert sorted(s.name for s in ts.sequences) == sorted([ROOM, STREET]) and len(ts) == 0
    assert ts.summary["sequences_used"] == 2 and ts.summary["frames_used"] == 2 * FRAMES
    g = torch.Generator().manual_seed(0)
    clips = [ts.sample(g) for _ in range(6)]
    assert {c.sequence for c in clips} == {ROOM, STREET}
    assert not any(c.is_loop_clip for c in clips) and all(c.loop_pairs.shape == (0, 2) for c in clips)
    assert ts.fingerprint() != TrainingSet.build([scenes], only_room, plain).fingerprint()
    assert ts.fingerprint() == TrainingSet.build([scenes], None, plain).fingerprint()
    with pytest.raises(DataError, match="loop clips need a loop database"):
        TrainingSet.build([scenes], None, CFG)
    shutil.rmtree(root / name / "depth_left")
    with pytest.raises(DataError, match="no depth_left"):
        TrainingSet.build([root], None, plain)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no sequences"):
        TrainingSet.build([tmp_path / "empty"], None, plain)
