"""ICL-NUIM: the exact association and upstream's (``association: dpvo``), and DPVO's ``_loop`` folders."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from autoloop.data.benchmarks import get_dataset, load_eval_config
from autoloop.data.benchmarks.icl_nuim import dpvo_association
from autoloop.data.synthetic import SyntheticConfig, generate


@pytest.fixture(scope="module")
def icl_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("icl")
    generate(root, SyntheticConfig(frames=40, width=160, height=120, seed=5, layout="icl-nuim", world="room",
                                   path="loop", speed=0.1))
    return root


def test_dpvo_association_dates_estimate_2j_as_frame_2j_plus_1():
    stamps = np.arange(0, 40, 2) / 30.0  # 20 strided estimates, frames 0, 2, ..., 38
    shifted = dpvo_association(stamps, 2, 30.0)
    assert len(shifted) == 10  # only the first half gets a date
    np.testing.assert_allclose(shifted * 30.0, np.arange(1, 21, 2))  # estimate j (frame 2j) -> frame 2j + 1


#: the synthetic VO config at the frames' own 160x120 (no 2x resize), the VO these margins were
#: set on; at 2x the oracle's error falls to the size of the dating floor on this slow scene
#: (3.9e-4 m exact, 3.7e-4 under dpvo's dating), so the two associations no longer separate
NATIVE_160 = ["image_scale=1", "keyframe_thresh=3.75", "motion_probe_thresh=0.5", "ba_max_residual=32"]


def test_both_associations_on_a_generated_layout(icl_root, tmp_path):
    """Oracle VO at stride 2: exact gives the oracle's ATE; dpvo meets each estimate with the next
    frame's ground truth (a larger ATE) and scores at most half of the frames."""
    from autoloop.eval import EvalConfig, main

    (name,) = [p.name for p in icl_root.iterdir() if p.is_dir()]
    runs = {}
    for association in ("exact", "dpvo"):
        runs[association] = main(EvalConfig(
            dataset="icl-nuim", root=icl_root, out=tmp_path / association, sequences=[name], trials=1, oracle=True,
            vo_config="configs/vo/synthetic.yaml", vo_overrides=NATIVE_160, dataset_overrides=[f"association={association}"],
            plots=False, progress=False))
    exact, dpvo = (runs[a].sequences[0].trials[0] for a in ("exact", "dpvo"))
    assert exact.status == dpvo.status == "ok", (exact.reason, dpvo.reason)
    assert exact.ate < 0.01
    assert dpvo.ate == pytest.approx(dpvo.ate_stats["ate_dpvo_association"]) and dpvo.ate > exact.ate
    # a perfect VO (the ground truth itself) under upstream's dating: the ATE floor it leaves
    from autoloop.data.trajectory_io import read_tum
    from autoloop.eval.metrics import ate
    from autoloop.inference.trajectory import Trajectory

    gt = read_tum(tmp_path / "exact" / runs["exact"].sequences[0].groundtruth)
    strided = gt.camera_to_world[::2]
    dated = dpvo_association(gt.timestamps[::2], 2, 30.0)
    floor = ate(Trajectory.from_rows(dated, strided[: len(dated)]).to_evo(),
                Trajectory.from_rows(gt.timestamps, gt.camera_to_world).to_evo()).rmse
    assert floor > 0 and abs(dpvo.ate - floor) <= 2 * exact.ate + 1e-6
    assert exact.ate_stats["ate_exact_association"] == pytest.approx(exact.ate)
    assert exact.ate_stats["ate_dpvo_association"] == pytest.approx(dpvo.ate, rel=1e-9)  # both printed either way
    assert dpvo.ate_stats["dpvo_association_matched"] <= exact.ate_stats["num_matched"] / 2 + 1
    assert "Both ICL-NUIM associations" in (tmp_path / "exact" / "results.md").read_text()


def test_dpvo_loop_folders_are_found(icl_root, tmp_path):
    """DPVO's ``living_room_trajK_loop`` folders hold the images directly (no rgb/)."""
    (source,) = [p for p in icl_root.iterdir() if p.is_dir()]
    loop = tmp_path / "living_room_traj1_loop"
    loop.mkdir()
    for image in sorted((source / "rgb").glob("*.png")):
        shutil.copy(image, loop / image.name)
    shutil.copy(next(source.glob("*.gt.freiburg")), loop / "livingRoom1.gt.freiburg")
    ds = get_dataset("icl-nuim", tmp_path, load_eval_config("icl-nuim"))
    assert "living_room_traj1_frei_png" in ds.sequence_names() or "living_room_traj1_loop" in ds.sequence_names()
    seq = ds.sequence("living_room_traj1_frei_png")
    assert len(seq.frames(1)) == len(list((source / "rgb").glob("*.png")))


def test_the_convention_guard_fails_a_wrong_flip(icl_root, tmp_path):
    """A generated ICL layout read with the wrong y-flip: the oracle's trajectory fits the other
    convention clearly better, so the sequence fails, naming the setting; the right one passes
    and records what the other scored."""
    from autoloop.eval import EvalConfig, main

    (name,) = [p.name for p in icl_root.iterdir() if p.is_dir()]
    runs = {}
    for flip in ("true", "false"):
        runs[flip] = main(EvalConfig(dataset="icl-nuim", root=icl_root, out=tmp_path / flip, sequences=[name],
                                     trials=1, oracle=True, vo_config="configs/vo/synthetic.yaml",
                                     dataset_overrides=[f"ground_truth_flip_y={flip}"], plots=False, progress=False))
    right, wrong = runs["true"].sequences[0], runs["false"].sequences[0]
    assert right.status == "ok"
    assert right.trials[0].ate_stats["convention_alternatives"]["False"] > 2 * right.trials[0].ate
    assert wrong.status == "failed" and "ground_truth_flip_y=True" in wrong.reason
