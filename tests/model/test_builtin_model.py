"""The built-in model does visual odometry: on a generated scene it never saw, through ``eval.py``'s
code path with its shipped VO config, its ATE is under half the constant-velocity baseline's."""

from __future__ import annotations

from autoloop.config import REPO_ROOT
from autoloop.model.checkpoint import BUILTIN_WEIGHTS


def test_builtin_model_beats_constant_velocity_on_a_generated_scene(tmp_path):
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.eval import EvalConfig, main

    root = tmp_path / "heldout"
    # a seed no training, validation or held-out set here uses; back-and-forth: enough motion
    # reversal that extrapolating the first frames' velocity drifts far
    generate(root / "scene", SyntheticConfig(world="room", path="back_and_forth", frames=48, width=160,
                                             height=120, seed=4242))
    sequences = sorted(p.parent.relative_to(root).as_posix() for p in root.glob("*/*/pose_left.txt"))

    def run(name, **kwargs):
        cfg = EvalConfig(dataset="tartanair", root=root, out=tmp_path / name, sequences=sequences, trials=1,
                         seed=1234, vo_config=REPO_ROOT / "configs" / "vo" / "synthetic.yaml", plots=False, **kwargs)
        (result,) = main(cfg).sequences
        return result.median_ate

    model_ate = run("model", weights=BUILTIN_WEIGHTS)
    baseline_ate = run("constant_velocity", baseline="constant-velocity")
    assert model_ate < 0.5 * baseline_ate, (model_ate, baseline_ate)
