"""``vo_time``: the clock the VO's motion model sees (upstream: the frame index for EuRoC, KITTI,
ICL-NUIM and TartanAir, the images' seconds for TUM), with the trajectory written in the
frames' own timestamps either way."""

from __future__ import annotations

import numpy as np
import pytest

import autoloop.inference.vo as vo_module
from autoloop.data.benchmarks import load_eval_config
from autoloop.data.synthetic import SyntheticConfig, generate


@pytest.fixture(scope="module")
def tum_scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("tum_time")
    generate(root, SyntheticConfig(frames=14, width=160, height=120, seed=11, layout="tum", world="room",
                                   path="loop", speed=0.2))
    return root


def test_defaults_follow_upstream():
    assert load_eval_config("tum").vo_time == "timestamp"
    for name in ("kitti", "euroc", "icl-nuim", "tartanair"):
        assert load_eval_config(name).vo_time == "index", name
    with pytest.raises(Exception, match="vo_time"):
        load_eval_config("kitti", None, ["vo_time=seconds"])


@pytest.mark.parametrize("vo_time", ["index", "timestamp"])
def test_vo_time_reaches_the_motion_model(tum_scene, tmp_path, monkeypatch, vo_time):
    from autoloop.data.trajectory_io import read_tum
    from autoloop.eval import EvalConfig, main

    seen = []
    real = vo_module.predict_pose

    def spy(previous, before_previous, timestamps, *args, **kwargs):  # the real motion model, observed
        seen.append([float(t) for t in timestamps])
        return real(previous, before_previous, timestamps, *args, **kwargs)

    monkeypatch.setattr(vo_module, "predict_pose", spy)
    (name,) = [p.name for p in tum_scene.iterdir() if p.is_dir()]
    run = main(EvalConfig(dataset="tum", root=tum_scene, out=tmp_path / "out", sequences=[name], trials=1,
                          oracle=True, vo_config="configs/vo/synthetic.yaml", dataset_overrides=[f"vo_time={vo_time}"],
                          plots=False, progress=False))
    assert run.sequences[0].status == "ok", run.sequences[0].reason
    assert seen, "the motion model was never called"
    stamps = seen[-1]
    written = read_tum(tmp_path / "out" / run.sequences[0].trials[0].trajectory).timestamps
    if vo_time == "index":
        assert stamps == [float(k) for k in range(len(stamps))]
    else:
        assert stamps == pytest.approx(list(written[: len(stamps)]), abs=1e-9) and stamps[1] - stamps[0] != 1.0
    assert np.all(np.diff(written) > 0) and written[0] > 100.0  # the frames' own (TUM) seconds
