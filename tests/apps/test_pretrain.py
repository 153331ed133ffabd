"""scripts/pretrain.py: the recipe's stages chained, each from the one before, and a run stopped at
its time limit continues to the same weights as one that never stopped (tiny sizes, real
trainer, real rendered scenes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from autoloop.apps.pretrain import RECIPE, PretrainConfig, cli, main

TINY = ["steps=2", "model.iterations=2", "model.patches_per_image=4", "model.structure_only_steps=1",
        "logging.tensorboard=false", "validation.max_frames=12",
        # random weights barely move: no motion probe, so that the 12 frames are tracked and scored
        "validation.vo_overrides=[patches_per_frame=16, motion_probe_thresh=0.0]"]
SCENES = {"num_sequences": 2, "frames": 40}


def _config(tmp_path, data_root, name, **changes) -> PretrainConfig:
    return PretrainConfig(data_root=data_root, out=tmp_path / name, overrides=TINY, scene_changes=SCENES,
                          validation_root=data_root.parent / "validation_scenes", progress=False, **changes)


def _run_dir(result):
    return Path(result["model"]).parents[1]


def _digests(result) -> dict:
    return {s["stage"]: s["parameters_sha256"] for s in result["stages"]}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("pretrain")
    data_root = tmp_path / "scenes"
    return tmp_path, data_root, main(_config(tmp_path, data_root, "straight"))


def test_stages_chain_from_random_weights(uninterrupted):
    tmp_path, data_root, result = uninterrupted
    assert result["finished"] and result["stopped_in"] is None
    assert [s["stage"] for s in result["stages"]] == [stage.name for stage in RECIPE]
    assert result["model"] == str(tmp_path / "straight" / "continuation" / "model.pth")
    assert len(set(_digests(result).values())) == 3  # every stage changed the weights
    assert len(list(data_root.glob("*/pose_left.txt"))) == 2
    configs = {stage.name: yaml.safe_load((tmp_path / "straight" / stage.name / "config.yaml").read_text())
               for stage in RECIPE}
    assert configs["stage1"]["weights"] == "scratch" and configs["stage1"]["model"]["structure_only_steps"] == 1
    assert configs["stage2"]["weights"] == str(tmp_path / "straight" / "stage1" / "model.pth")
    assert configs["continuation"]["weights"] == str(tmp_path / "straight" / "stage2" / "model.pth")
    # the recipe's own settings, under the overrides: stage 2's clip, the continuation's lr
    assert configs["stage1"]["sampling"]["num_frames"] == 10 and configs["stage2"]["sampling"]["num_frames"] == 15
    assert configs["stage2"]["optimizer"]["lr"] == 1.0e-4 and configs["continuation"]["optimizer"]["lr"] == 5.0e-5
    # each stage validated after its last step, on the two validation scenes (seed 6000, not training's)
    assert sorted(p.parent.name for p in (tmp_path / "validation_scenes").glob("*/pose_left.txt")) == [
        "room_loop_000", "street_figure8_001"]
    for stage in RECIPE:
        records = [json.loads(line) for line in
                   (tmp_path / "straight" / stage.name / "validation.jsonl").read_text().splitlines()]
        assert [(r["step"], r["sequences"], r["failed"]) for r in records] == [(2, 2, 0)], stage.name
        assert records[0]["ate_relative_mean"] > 0  # scored, through eval.py's evo ATE
        assert configs[stage.name]["validation"]["every"] == stage.validate_every
    stage1 = [json.loads(line) for line in (tmp_path / "straight" / "stage1" / "metrics.jsonl").read_text().splitlines()]
    assert [r["structure_only"] for r in stage1] == [1, 0]


def test_time_limit_stops_and_the_same_command_continues_exactly(uninterrupted, tmp_path):
    _, data_root, straight = uninterrupted
    stopped = main(_config(tmp_path, data_root, "stopped", time_limit_minutes=1e-6))  # stops after one step
    assert not stopped["finished"] and stopped["stopped_in"] == "stage1"
    assert [(s["stage"], s["steps"]) for s in stopped["stages"]] == [("stage1", 1)]
    continued = main(_config(tmp_path, data_root, "stopped"))
    assert continued["finished"]
    assert _digests(continued) == _digests(straight)  # bit-identical weights after every stage
    again = main(_config(tmp_path, data_root, "stopped"))  # all done: every stage returns at once
    assert _digests(again) == _digests(straight)
    for stage in ("stage1", "continuation"):  # one record per step, as in the run that never stopped
        records = [[json.loads(line)[k] for k in ("step", "loss")]
                   for line in (tmp_path / "stopped" / stage / "metrics.jsonl").read_text().splitlines()]
        reference = [[json.loads(line)[k] for k in ("step", "loss")]
                     for line in (_run_dir(straight) / stage / "metrics.jsonl").read_text().splitlines()]
        assert records == reference and len(records) == 2, stage
    for stage in RECIPE:  # re-entering a finished stage keeps the validation of its last step
        validations = [json.loads(line)["step"] for line in
                       (tmp_path / "stopped" / stage.name / "validation.jsonl").read_text().splitlines()]
        assert validations == [2], stage.name


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    assert cli(["--out", str(tmp_path / "o"), "--scene", "colour=red"]) == 2
    assert "--scene 'colour=red': expected KEY=VALUE with KEY one of" in capsys.readouterr().err
    with pytest.raises(ValueError, match="until: unknown stage 'stage3'"):
        PretrainConfig(until="stage3")
