"""The curriculum ablation end to end at a tiny size: two arms, one seed, two steps, from a
checkpoint, on the trainer tests' generated scenes and a held-out scene; it resumes."""

from __future__ import annotations

import json

import pytest
import torch


@pytest.fixture(scope="module")
def heldout(tmp_path_factory):
    from autoloop.data.synthetic import SyntheticConfig, generate

    root = tmp_path_factory.mktemp("ablation_heldout")
    generate(root / "room_revisit_h", SyntheticConfig(frames=40, width=160, height=120, seed=901, world="room",
                                                      speed=0.25, path="loop", laps=2))
    return root


def test_two_arms_one_seed(train_data, heldout, tmp_path):
    from autoloop.apps.ablate import AblationConfig, main
    from autoloop.model.network import AutoLoopNet

    torch.manual_seed(0)
    start = tmp_path / "start.pth"
    torch.save(AutoLoopNet().state_dict(), start)
    cfg = AblationConfig(weights=start, data_root=train_data["root"], loops_db=train_data["db"], heldout_root=heldout,
                         out=tmp_path / "ablation", arms=["none", "constant-1"], seeds=[0], steps=2,
                         train_overrides=["sampling.num_frames=8", "model.patches_per_image=6", "model.iterations=4",
                                          "diagnostics.every=1"],
                         vo_overrides=["motion_probe_thresh=0.0", "patches_per_frame=8"], revisit_min_gap=16)
    result = main(cfg)
    rows = {r["arm"]: r for r in result["rows"]}
    assert set(rows) == {"none", "constant-1"}
    for row in rows.values():
        assert row["ate"] > 0 and row["sequences"] == 1 and row["sequences_with_revisits"] == 1
        assert row["loop_rotation_deg"] >= 0 and row["loop_translation_rel"] >= 0
    # the arms differ only in w_loop: w = 0 against w = 1 on the same clips
    w = {arm: [json.loads(line)["w_loop"] for line in (cfg.out / arm / "seed_0" / "train" / "metrics.jsonl")
               .read_text().splitlines()] for arm in rows}
    assert w["none"] == [0.0, 0.0] and w["constant-1"] == [1.0, 1.0]
    # the rows carry what each run trained with: its w_loop and the loop term's share of the gradient
    assert rows["none"]["w_loop_mean"] == 0.0 and rows["none"]["loop_grad_share_median"] == 0.0
    assert rows["constant-1"]["w_loop_mean"] == 1.0 and 0.0 < rows["constant-1"]["loop_grad_share_median"] < 1.0
    assert result["summary"]["constant-1"]["w_loop_mean"]["median"] == 1.0
    # the starting weights, scored as the arms are but not fine-tuned, head the table
    reference = result["reference"]
    assert reference["arm"] == "start" and reference["ate"] > 0 and reference["sequences_with_revisits"] == 1
    assert all(row["ate"] != reference["ate"] for row in rows.values())  # two steps changed the weights
    text = (cfg.out / "results.md").read_text()
    assert "| start (not fine-tuned) |" in text and text.index("| start") < text.index("| none |")
    assert "loop gradient share |" in text and "| 1 [1, 1] |" in text  # constant-1's w_loop
    assert "Paper's claimed ordering" in text and "Wall time" in text and "summed over the 2 runs" in text
    # constant-1 paired with none on seed 0: one difference, its sign, the sign test's p
    paired = result["paired_with_none"]["constant-1"]["ate"]
    assert paired["seeds"] == [0] and paired["differences"] == [rows["constant-1"]["ate"] - rows["none"]["ate"]]
    assert "with `sampling.num_frames=8` `model.patches_per_image=6`" in text  # the overrides in the header
    assert "## Paired with `none`" in text and "With 1 seed the smallest possible p is 0.5." in text
    assert (cfg.out / "ablation.png").stat().st_size > 5000
    again = main(cfg)  # resumes: every run is read back
    assert again["rows"] == result["rows"] and again["reference"] == reference


def test_placebo_arm_is_opt_in_and_a_negligible_constant():
    """``placebo`` (the noise floor: a loop weight of 1e-4) is not one of the default arms, and its
    overrides build a constant controller at 1e-4 through the ablation's own training config."""
    from autoloop.apps.ablate import ARMS, PAPER_ARMS, build_parser
    from autoloop.curriculum.config import build_controller
    from autoloop.train import load_train_config

    args = build_parser().parse_args(["--weights", "w.pth", "--data-root", "d", "--loops", "l.db", "--heldout", "h"])
    assert args.arms == PAPER_ARMS == ["ddpg", "none", "constant-w0", "constant-1", "linear", "cosine"]
    overrides = [f"curriculum.{key}={value}" for key, value in ARMS["placebo"].items()]
    cfg = load_train_config("configs/ablation_synthetic.yaml", overrides).curriculum
    controller = build_controller(cfg, total_steps=150)
    weights = [controller.weight]
    for step in range(3):
        controller.step(loop_loss=0.5, progress=(step + 1) / 150)
        weights.append(controller.weight)
    assert weights == [1e-4] * 4
