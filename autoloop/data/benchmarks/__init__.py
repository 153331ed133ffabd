"""Benchmark readers, one module per benchmark, all behind one interface (:mod:`.base`).

    >>> from autoloop.data.benchmarks import get_dataset, load_eval_config, DATASETS
    >>> ds = get_dataset("euroc", "/data/euroc")              # config from configs/eval/euroc.yaml
    >>> seq = ds.sequence(ds.sequence_names()[0])
    >>> for timestamp, image in seq.iter_images():             # seconds, preprocessed uint8 BGR
    ...     pass
    >>> stamps, camera_to_world = seq.ground_truth()           # (M,) seconds, SE3 (M,)

Names: ``kitti``, ``euroc``, ``tum``, ``icl-nuim``, ``tartanair``.
"""

from __future__ import annotations

from pathlib import Path

from autoloop.data.benchmarks.base import CONFIG_DIR, BenchmarkDataset, BenchmarkSequence, EvalDatasetConfig
from autoloop.data.benchmarks.euroc import EurocConfig, EurocDataset
from autoloop.data.benchmarks.icl_nuim import IclNuimConfig, IclNuimDataset
from autoloop.data.benchmarks.kitti import KittiConfig, KittiDataset
from autoloop.data.benchmarks.tartanair_eval import TartanAirEvalConfig, TartanAirEvalDataset
from autoloop.data.benchmarks.tum import TumConfig, TumDataset

__all__ = [
    "DATASETS", "get_dataset", "load_eval_config", "default_config_path", "CONFIG_DIR",
    "BenchmarkDataset", "BenchmarkSequence", "EvalDatasetConfig",
    "KittiConfig", "EurocConfig", "TumConfig", "IclNuimConfig", "TartanAirEvalConfig",
]

#: benchmark name -> dataset class (each has ``config_class``).
DATASETS: dict[str, type[BenchmarkDataset]] = {
    "kitti": KittiDataset,
    "euroc": EurocDataset,
    "tum": TumDataset,
    "icl-nuim": IclNuimDataset,
    "tartanair": TartanAirEvalDataset,
}


def _dataset_class(name: str) -> type[BenchmarkDataset]:
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; expected one of {', '.join(DATASETS)}")
    return DATASETS[name]


def default_config_path(name: str) -> Path:
    """``configs/eval/<name>.yaml``."""
    _dataset_class(name)
    return CONFIG_DIR / f"{name}.yaml"


def load_eval_config(name: str, path: str | Path | None = None, overrides=()) -> EvalDatasetConfig:
    """The dataset's config from ``path`` (default ``configs/eval/<name>.yaml``) plus ``KEY=VALUE`` overrides.

    Unknown keys and wrong types are rejected (``autoloop.config.load_config``).
    """
    from autoloop.config import load_config

    cls = _dataset_class(name).config_class
    if path is None:
        path = default_config_path(name)
        if not path.is_file():  # an installed copy without configs/: the dataclass defaults
            path = None
    return load_config(cls, path, overrides)


def get_dataset(name: str, root: str | Path, config: EvalDatasetConfig | str | Path | None = None) -> BenchmarkDataset:
    """Open benchmark ``name`` at ``root``.

    Args:
        name: one of :data:`DATASETS`.
        root: the folder the benchmark was unpacked into (see each module for its layout).
        config: the dataset's config object, a YAML path, or None for ``configs/eval/<name>.yaml``.
    """
    cls = _dataset_class(name)
    if config is None or isinstance(config, (str, Path)):
        config = load_eval_config(name, config)
    return cls(root, config)
