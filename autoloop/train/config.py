"""``TrainConfig``: every setting of a fine-tuning run (``configs/finetune.yaml``).

    cfg = load_train_config("configs/finetune.yaml", ["optimizer.lr=1e-4", "steps=100"])

Defaults are the AutoLoop paper's and DPVO's (``dpvo_facts`` §e): 3,360 steps, AdamW
8e-5 / 1e-6, OneCycle (pct_start 0.01, linear annealing, no momentum cycling), gradient-norm
clip 10, clips of 15 frames, 80 patches per frame, 18 update/BA iterations, loss weights 10
(pose) and 0.1 (flow), ``w_loop`` from the curriculum section (DDPG, w0 = 0.1).

The curriculum section is read from ``curriculum_file`` (``configs/curriculum.yaml`` by
default, a relative path is looked up beside the config file, then in the working folder)
and the ``curriculum:`` keys of the training config and ``--set curriculum.KEY=V`` override
single values of it. The resolved config saved into a run folder has the section expanded
and ``curriculum_file: null``, so it is self-contained.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping, Optional


from autoloop.config import REPO_ROOT, ConfigError, from_dict, merge_mappings, parse_overrides, read_yaml_mapping
from autoloop.curriculum import CurriculumConfig

from autoloop.sampling.config import SamplingConfig

__all__ = [
    "CheckpointConfig",
    "DiagnosticsConfig",
    "LogConfig",
    "LossConfig",
    "ModelConfig",
    "OptimizerConfig",
    "SCRATCH",
    "SamplingConfig",
    "TrainConfig",
    "ValidationConfig",
    "load_train_config",
]


@dataclass(frozen=True)
class ModelConfig:
    """The training forward (``AutoLoopNet.iterate``)."""

    #: update/BA iterations per clip (DPVO: 18)
    iterations: int = 18
    #: patches per frame (DPVO: 80)
    patches_per_image: int = 80
    #: structure-only warm-up steps (poses held at the truth, no pose or loop loss, agent
    #: idle) when training starts from random weights; DPVO: 1000. Ignored with weights.
    structure_only_steps: int = 1000
    #: "cpu", "cuda", "cuda:N" or "auto" (CUDA when available; under torchrun cuda:LOCAL_RANK)
    device: str = "auto"

    def __post_init__(self) -> None:
        for name in ("iterations", "patches_per_image"):
            if getattr(self, name) < 1:
                raise ValueError(f"model.{name} must be >= 1, got {getattr(self, name)}")
        if self.structure_only_steps < 0:
            raise ValueError(f"model.structure_only_steps must be >= 0, got {self.structure_only_steps}")


@dataclass(frozen=True)
class OptimizerConfig:
    """AdamW and its learning-rate schedule."""

    #: peak learning rate (DPVO and the paper: 8e-5)
    lr: float = 8e-5
    #: AdamW weight decay (1e-6)
    weight_decay: float = 1e-6
    #: global gradient-norm clip (10); null: no clipping (the norm is still logged)
    grad_clip: Optional[float] = 10.0
    #: "onecycle" (DPVO's torch OneCycleLR) or "constant"
    schedule: Literal["onecycle", "constant"] = "onecycle"
    #: OneCycle: share of the steps spent rising to lr (0.01)
    pct_start: float = 0.01
    #: OneCycle: "linear" (DPVO) or "cos"
    anneal_strategy: Literal["linear", "cos"] = "linear"
    #: OneCycle: starting lr = lr / div_factor (torch default 25)
    div_factor: float = 25.0
    #: OneCycle: final lr = starting lr / final_div_factor (torch default 1e4)
    final_div_factor: float = 1e4

    def __post_init__(self) -> None:
        for name in ("lr", "div_factor", "final_div_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"optimizer.{name} must be > 0, got {getattr(self, name)}")
        if self.weight_decay < 0:
            raise ValueError(f"optimizer.weight_decay must be >= 0, got {self.weight_decay}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"optimizer.grad_clip must be > 0 or null, got {self.grad_clip}")
        if not 0.0 < self.pct_start < 1.0:
            raise ValueError(f"optimizer.pct_start must be in (0, 1), got {self.pct_start}")


@dataclass(frozen=True)
class LossConfig:
    """Weights of ``flow_weight·L_flow + pose_weight·L_pose + w_loop·L_loop``."""

    #: DPVO's 0.1
    flow_weight: float = 0.1
    #: DPVO's 10
    pose_weight: float = 10.0
    #: Huber threshold of the loop loss (autoloop.losses.loop); the paper gives none
    loop_delta: float = 1.0
    #: where the loop loss is taken: "final" (the last iteration, where every loop frame
    #: exists; the paper's reading) or "all" (summed over iterations >= 2 like DPVO's pose
    #: loss, each over the pairs present in that iteration)
    loop_iterations: Literal["final", "all"] = "final"

    def __post_init__(self) -> None:
        for name in ("flow_weight", "pose_weight"):
            if not math.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise ValueError(f"loss.{name} must be a finite number >= 0, got {getattr(self, name)}")
        if not self.loop_delta > 0:
            raise ValueError(f"loss.loop_delta must be > 0, got {self.loop_delta}")


@dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints in ``RUN_DIR/checkpoints/`` and the bare ``RUN_DIR/model.pth``."""

    #: write a checkpoint every this many steps (and always after the last step)
    every: int = 500
    #: keep the newest this many checkpoints (older ones are deleted)
    keep: int = 3

    def __post_init__(self) -> None:
        if self.every < 1 or self.keep < 1:
            raise ValueError(f"checkpoint.every and checkpoint.keep must be >= 1, got {self.every}, {self.keep}")


@dataclass(frozen=True)
class LogConfig:
    """What is written besides the checkpoints (rank 0 only)."""

    #: TensorBoard event files in RUN_DIR/tensorboard/
    tensorboard: bool = True
    #: tqdm progress bar on stderr
    progress: bool = True


@dataclass(frozen=True)
class ValidationConfig:
    """VO on held-out sequences inside the run, scored by the evaluation ``eval.py`` runs."""

    #: validate every this many steps and after the last one; 0: never
    every: int = 0
    #: benchmark reader of the held-out sequences (``autoloop.data.benchmarks``)
    dataset: str = "tartanair"
    #: their root; null: the run's first data root (there, with the tartanair reader and no
    #: ``sequences``, DPVO's 32 held-out test trajectories, which training excludes)
    root: Optional[Path] = None
    #: sequences to validate on (reader names); empty: the dataset config's list
    sequences: list[str] = field(default_factory=list)
    #: VO runs per sequence; a sequence's ATE is their median (trial k seeded 1234 + k)
    trials: int = 1
    #: VO config (a path, or a name under configs/vo/)
    vo_config: Path = Path("configs/vo/default.yaml")
    #: KEY=VALUE overrides of the VO config
    vo_overrides: list[str] = field(default_factory=list)
    #: only the first N frames (after the stride) of each sequence; null: all
    max_frames: Optional[int] = None

    def __post_init__(self) -> None:
        if self.every < 0:
            raise ValueError(f"validation.every must be >= 0 (0: off), got {self.every}")
        if self.trials < 1:
            raise ValueError(f"validation.trials must be >= 1, got {self.trials}")
        if self.max_frames is not None and self.max_frames < 8:
            raise ValueError(f"validation.max_frames must be >= 8 or null, got {self.max_frames}")


@dataclass(frozen=True)
class DiagnosticsConfig:
    """What each weighted loss term alone does to the update (one extra backward per term)."""

    #: every this many steps (from step 0); 0: never
    every: int = 0

    def __post_init__(self) -> None:
        if self.every < 0:
            raise ValueError(f"diagnostics.every must be >= 0 (0: off), got {self.every}")


@dataclass(frozen=True)
class TrainConfig:
    """A fine-tuning run."""

    #: master seed: model initialisation, the clip stream, the forward's randomness, the agent
    seed: int = 0
    #: optimiser steps of the run (paper: 3,360)
    steps: int = 3360
    #: shrink clips wider than this before the forward (area-averaged images, nearest inverse
    #: depth, intrinsics scaled; aspect kept); null: train at the data's resolution (DPVO)
    max_image_width: Optional[int] = None
    #: then resize clips by this factor as the VO's ``image_scale`` resizes its frames (bilinear,
    #: whole grey levels, intrinsics with pixel centres kept, nearest inverse depth); 2 trains
    #: the generated 160x120 scenes at the 320x240 that configs/vo/synthetic.yaml runs them at
    image_scale: float = 1.0
    #: clips per optimiser step on each process (gradient accumulation); the effective batch
    #: is accumulation x number of processes, and the gradient is the mean over those clips
    accumulation: int = 1
    #: dataset roots (TartanAir-layout sequences beneath); --data-root on the command line
    data_roots: list[Path] = field(default_factory=list)
    #: loop database (scripts/precompute_loops.py); --loops on the command line
    loops_db: Optional[Path] = None
    #: starting weights, required: upstream dpvo.pth or an AutoLoop checkpoint (strict keys),
    #: or ``scratch`` for seeded random weights with the structure-only warm-up (pretraining;
    #: --from-scratch); null is refused, so no run trains from random weights by accident
    weights: Optional[Path] = None
    #: run folder (config.yaml, metrics.jsonl, checkpoints/, model.pth, tensorboard/)
    out: Path = Path("runs/finetune")
    #: resume even if the config or the data differ from the checkpoint's (--force)
    force_resume: bool = False
    #: YAML file the curriculum section starts from (null: the section alone)
    curriculum_file: Optional[Path] = Path("curriculum.yaml")
    #: curriculum keys overriding curriculum_file (autoloop.curriculum.CurriculumConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    #: the clip sampler (autoloop.sampling.SamplingConfig)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logging: LogConfig = field(default_factory=LogConfig)
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)

    @property
    def from_scratch(self) -> bool:
        """``weights: scratch``: random initial weights and the structure-only warm-up."""
        return self.weights is not None and str(self.weights) == SCRATCH

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if self.max_image_width is not None and self.max_image_width < 16:
            raise ValueError(f"max_image_width must be >= 16 or null, got {self.max_image_width}")
        if not self.image_scale > 0.0:
            raise ValueError(f"image_scale must be > 0, got {self.image_scale}")
        if self.accumulation < 1:
            raise ValueError(f"accumulation must be >= 1, got {self.accumulation}")


#: the ``weights`` value that asks for random initial weights
SCRATCH = "scratch"

#: keys whose change does not change the numbers of a run (allowed when resuming)
RESUME_FREE_KEYS = ("out", "force_resume", "logging", "checkpoint", "curriculum_file", "data_roots", "loops_db",
                    "validation", "diagnostics")


_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")


def _numbers(value: Any) -> Any:
    """``"1e-4"`` -> 1e-4: YAML 1.1 (PyYAML) reads exponent notation without a dot as a string."""
    if isinstance(value, Mapping):
        return {k: _numbers(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numbers(v) for v in value]
    if isinstance(value, str) and _FLOAT.match(value):
        return float(value)
    return value


#: the repository's configs/ folder (last place a relative curriculum_file is looked up)
_CONFIGS = REPO_ROOT / "configs"


def _find_curriculum_file(name: Any, config_path: Optional[Path], source: str) -> Path:
    """``name`` as given if absolute; else beside the config file, in the working folder, in configs/."""
    path = Path(name)
    if path.is_absolute():
        candidates = [path]
    else:
        beside = [config_path.parent / path] if config_path is not None else []
        candidates = beside + [Path.cwd() / path, _CONFIGS / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{source}: key 'curriculum_file': {name} not found (looked at "
                      f"{', '.join(str(c) for c in candidates)})")


def load_train_config(path: str | Path | None = None, overrides: Iterable[str] = ()) -> TrainConfig:
    """Load a ``TrainConfig`` from YAML (defaults when ``path`` is None) plus ``KEY=VALUE`` overrides.

    Raises:
        ConfigError: unknown key, wrong type or invalid value (the message names the key and file).
    """
    config_path = Path(path) if path is not None else None
    data = read_yaml_mapping(config_path) if config_path is not None else {}
    source = str(config_path) if config_path is not None else "<defaults>"
    overrides = list(overrides)
    if overrides:
        data = merge_mappings(data, _numbers(parse_overrides(overrides)))
        source += " + overrides"
    curriculum_file = data.get("curriculum_file", TrainConfig.curriculum_file)
    section = data.get("curriculum", {}) or {}
    if not isinstance(section, Mapping):
        raise ConfigError(f"{source}: key 'curriculum': expected a mapping, got {section!r}")
    if curriculum_file is not None:
        found = _find_curriculum_file(curriculum_file, config_path, source)
        section = merge_mappings(read_yaml_mapping(found), section)
        data["curriculum_file"] = str(found)
    data["curriculum"] = section
    return from_dict(TrainConfig, data, source=source)
