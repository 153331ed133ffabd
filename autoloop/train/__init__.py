"""Fine-tuning: ``main(TrainConfig)`` behind ``scripts/finetune.py``.

    from autoloop.train import load_train_config, main
    cfg = load_train_config("configs/finetune_tiny.yaml", ["steps=10"])
    summary = main(dataclasses.replace(cfg, data_roots=[Path("data")], loops_db=Path("loops.db"), out=Path("runs/x")))

Modules: ``config`` (TrainConfig), ``trainer`` (one step, its state), ``run`` (the run,
resume), ``checkpoints``, ``metrics`` (metrics.jsonl, TensorBoard, bar), ``distributed``
(torchrun), ``plot`` (``scripts/plot_training.py``).
"""

from autoloop.train.config import TrainConfig, load_train_config
from autoloop.train.run import main

__all__ = ["TrainConfig", "load_train_config", "main"]
