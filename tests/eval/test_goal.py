"""The learning goal (autoloop/eval/goal.py, scripts/check_goal.py) from eval.py's results files."""

from __future__ import annotations

import json

import pytest

from autoloop.apps.check_goal import cli
from autoloop.eval.goal import GoalResultsError, GoalRow, SceneMedian, learning_goal, read_medians
from autoloop.eval.results import RunResult, SequenceResult, TrialResult, write_results


def test_each_bound_is_inclusive_and_checked_on_its_own():
    at_bounds = GoalRow("s", ate=0.1, extent=1.0, constant_velocity=0.2, random=0.2)
    assert at_bounds.met
    assert not GoalRow("s", 0.11, 1.0, 1.0, 1.0).meets_extent  # 11 % of the extent
    assert not GoalRow("s", 0.05, 1.0, 0.09, 1.0).meets_constant_velocity  # 0.56x the baseline
    assert not GoalRow("s", 0.05, 1.0, 1.0, 0.09).meets_random
    assert not GoalRow("s", None, 1.0, 1.0, 1.0).met  # a failed trial is no result
    assert GoalRow("s", 0.19, 1.0, 1.0, 1.0, extent_fraction=0.2).meets_extent


def _run(tmp_path, name, ates, extent=2.0, failed=()):
    trials = [TrialResult(trial=i, seed=i, ate=a, ate_stats={"extent": extent}) for i, a in enumerate(ates)]
    for i in failed:
        trials[i].status, trials[i].ate, trials[i].reason = "failed", None, "diverged"
    sequence = SequenceResult(name="room_loop_000", column=None, trials=trials)
    sequence.finalize()
    run = RunResult(dataset="tartanair", weights="w.pth", oracle=False, trials=len(ates), seed=0, stride=1,
                    sequences=[sequence])
    write_results(run, tmp_path / name)
    return tmp_path / name / "results.json"


def test_medians_and_extent_are_read_from_written_results(tmp_path):
    (scene,) = read_medians(_run(tmp_path, "five", [0.5, 0.1, 0.3, 0.2, 0.4])).values()
    assert scene == SceneMedian(ate=pytest.approx(0.3), extent=2.0, trials=5)
    (failed,) = read_medians(_run(tmp_path, "failed", [0.1, 0.2, 0.3], failed=(1,))).values()
    assert failed.ate is None and failed.trials == 3


def test_missing_random_weights_count_as_the_extent_and_a_missing_baseline_is_refused(tmp_path):
    model = {"a": SceneMedian(0.3, 4.0, 5)}
    (row,) = learning_goal(model, {"a": SceneMedian(1.0, 4.0, 1)})
    assert row.random == 4.0 and row.met
    (row,) = learning_goal(model, {"a": SceneMedian(1.0, 4.0, 1)}, random={"a": SceneMedian(0.5, 4.0, 1)})
    assert row.random == 0.5 and not row.met
    with pytest.raises(GoalResultsError, match="'a'"):
        learning_goal(model, {"b": SceneMedian(1.0, 4.0, 1)})


def test_bad_files_are_named(tmp_path):
    with pytest.raises(GoalResultsError, match="no such results file"):
        read_medians(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"sequences": [{"name": "x"}]}))
    with pytest.raises(GoalResultsError, match=r"bad.json: sequences\[0\]"):
        read_medians(bad)


def test_the_oracle_meets_the_goal_and_the_baseline_does_not_beat_itself(tmp_path, capsys):
    """Real eval.py runs on a generated scene: the oracle update (ground-truth flow) lands far below
    every bound; the constant-velocity baseline checked against itself is 1x, so it misses."""
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.eval import EvalConfig, main

    generate(tmp_path / "data" / "room_loop_g", SyntheticConfig(frames=32, width=160, height=120, seed=11,
                                                                      world="room", path="loop"))
    common = dict(dataset="tartanair", root=tmp_path / "data", sequences=["room_loop_g"], trials=1,
                  vo_config="configs/vo/synthetic.yaml", plots=False, progress=False)
    main(EvalConfig(out=tmp_path / "cv", baseline="constant-velocity", **common))
    main(EvalConfig(out=tmp_path / "oracle", oracle=True, **common))
    cv, oracle = tmp_path / "cv" / "results.json", tmp_path / "oracle" / "results.json"
    assert cli([str(oracle), "--constant-velocity", str(cv)]) == 0
    assert "1 of 1 scenes meet the goal" in capsys.readouterr().out
    assert cli([str(cv), "--constant-velocity", str(cv)]) == 1
    assert cli([str(tmp_path / "none.json"), "--constant-velocity", str(cv)]) == 2
