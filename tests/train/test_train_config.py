"""TrainConfig: defaults are the paper's and DPVO's, bad keys and values fail with the key named."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import yaml

from autoloop.config import ConfigError, from_dict, to_dict
from autoloop.train.config import TrainConfig, load_train_config
from tests.train._helpers import REPO, TINY_CONFIG, run_env

FINETUNE = REPO / "configs" / "finetune.yaml"


def test_finetune_yaml_holds_the_paper_and_dpvo_settings():
    cfg = load_train_config(FINETUNE)
    assert (cfg.steps, cfg.optimizer.lr, cfg.optimizer.weight_decay, cfg.optimizer.grad_clip) == (3360, 8e-5, 1e-6, 10.0)
    assert (cfg.optimizer.schedule, cfg.optimizer.pct_start, cfg.optimizer.anneal_strategy) == ("onecycle", 0.01, "linear")
    assert (cfg.sampling.num_frames, cfg.model.patches_per_image, cfg.model.iterations) == (15, 80, 18)
    assert (cfg.loss.pose_weight, cfg.loss.flow_weight, cfg.model.structure_only_steps) == (10.0, 0.1, 1000)
    assert (cfg.curriculum.kind, cfg.curriculum.w0) == ("ddpg", 0.1)
    # the curriculum section is configs/curriculum.yaml's
    from autoloop.curriculum import CurriculumConfig

    expected = from_dict(CurriculumConfig, yaml.safe_load((REPO / "configs" / "curriculum.yaml").read_text()))
    assert cfg.curriculum == expected
    # every top-level key of the dataclass is in the YAML (documented there)
    text = FINETUNE.read_text()
    for field in dataclasses.fields(TrainConfig):
        assert f"\n{field.name}:" in "\n" + text, field.name


def test_overrides_and_the_resolved_config_round_trip(tmp_path):
    cfg = load_train_config(TINY_CONFIG, ["optimizer.lr=1e-4", "curriculum.kind=cosine", "model.iterations=5"])
    assert (cfg.optimizer.lr, cfg.curriculum.kind, cfg.model.iterations) == (1e-4, "cosine", 5)
    resolved = dataclasses.replace(cfg, curriculum_file=None)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(to_dict(resolved), sort_keys=False))
    assert load_train_config(path) == resolved  # a run folder's config.yaml is self-contained


@pytest.mark.parametrize("overrides, message", [
    (["optimizr.lr=1"], "unknown key(s) 'optimizr'"),
    (["optimizer.learning_rate=1"], "unknown key(s) 'optimizer.learning_rate'"),
    (["model.iterations=many"], "key 'model.iterations': expected an integer"),
    (["steps=0"], "steps must be >= 1"),
    (["optimizer.schedule=cosine"], "key 'optimizer.schedule': expected one of ['onecycle', 'constant']"),
    (["curriculum.kind=agent"], "key 'curriculum.kind'"),
    (["curriculum_file=nowhere.yaml"], "key 'curriculum_file': nowhere.yaml not found"),
    (["sampling.num_frames=3"], "sampling.num_frames must be >= 6"),
    (["accumulation=0"], "accumulation must be >= 1"),
])
def test_bad_values_name_the_key(overrides, message):
    with pytest.raises(ConfigError) as err:
        load_train_config(TINY_CONFIG, overrides)
    assert message in str(err.value)


def test_unknown_key_in_a_file_names_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(TINY_CONFIG.read_text().replace("  iterations: 10", "  iterationz: 10"))
    with pytest.raises(ConfigError, match=r"bad.yaml.*unknown key\(s\) 'model.iterationz'"):
        load_train_config(path)


def test_cli_reports_config_and_data_errors_without_traceback(tmp_path, train_data):
    def run(*args):
        return subprocess.run([sys.executable, str(REPO / "scripts" / "finetune.py"), "--config", str(TINY_CONFIG),
                               "--out", str(tmp_path / "run"), *args], cwd=REPO, env=run_env(),
                              capture_output=True, text=True, timeout=120)

    result = run("--data-root", str(train_data["root"]), "--loops", str(tmp_path / "missing.db"),
                 "--set", "model.iteration=3")
    assert result.returncode == 2 and "unknown key(s) 'model.iteration'" in result.stderr  # config first
    assert "Traceback" not in result.stderr
    result = run("--data-root", str(train_data["root"]), "--loops", str(tmp_path / "missing.db"))
    assert result.returncode == 2 and "missing.db" in result.stderr and "Traceback" not in result.stderr
    result = run("--data-root", str(tmp_path / "empty"), "--loops", str(train_data["db"]))
    assert result.returncode == 2 and "empty" in result.stderr and "Traceback" not in result.stderr


def test_pretraining_stages_differ_only_in_clip_length_schedule_and_start():
    """Stage 2 is stage 1 with DPVO's 15-frame, 18-iteration clips, another schedule and the
    stage-1 weights as its start (configs/pretrain_synthetic*.yaml)."""
    stage1 = to_dict(load_train_config(REPO / "configs" / "pretrain_synthetic.yaml"))
    stage2 = to_dict(load_train_config(REPO / "configs" / "pretrain_synthetic_stage2.yaml"))

    a, b = _flat(stage1), _flat(stage2)
    differ = {k for k in a if a[k] != b[k]}
    assert differ == {"steps", "weights", "sampling.num_frames", "model.iterations", "model.structure_only_steps",
                      "optimizer.lr", "optimizer.pct_start"}
    assert (b["sampling.num_frames"], b["model.iterations"]) == (15, 18)  # DPVO's clip
    assert a["weights"] == "scratch" and b["weights"] is None and a["sampling.loop_clip_share"] == 0.0


def test_ablation_config_fine_tunes_at_the_pretraining_sizes_with_loop_clips():
    """configs/ablation_synthetic.yaml is stage 1's clip (160x120 data, 12 patches, 10 frames and
    iterations) with every clip a loop clip, the loop-loss curriculum left to scripts/ablate.py,
    a fine-tuning schedule from given weights, and the gradient diagnostics on."""
    stage1 = to_dict(load_train_config(REPO / "configs" / "pretrain_synthetic.yaml"))
    ablation = to_dict(load_train_config(REPO / "configs" / "ablation_synthetic.yaml"))

    a, b = _flat(stage1), _flat(ablation)
    for key in ("max_image_width", "sampling.num_frames", "model.iterations", "model.patches_per_image",
                "loss.flow_weight", "loss.pose_weight", "sampling.augment.enabled"):
        assert a[key] == b[key], key
    assert b["sampling.loop_clip_share"] == 1.0 and b["curriculum.kind"] == "ddpg"  # ablate.py sets each arm's
    assert b["weights"] is None and b["model.structure_only_steps"] == 0 and b["optimizer.lr"] < a["optimizer.lr"]
    assert b["diagnostics.every"] > 0 and b["validation.every"] == 0


def _flat(tree: dict, prefix: str = "") -> dict:
    """A nested config dict as {"a.b.c": value}."""
    out = {}
    for key, value in tree.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {prefix + key: value})
    return out
