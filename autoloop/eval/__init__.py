"""Evaluation on the five benchmarks: VO runs, evo ATE, the paper's tables, plots.

    from autoloop.eval import EvalConfig, main
    run = main(EvalConfig(dataset="euroc", root=Path("data/euroc"), weights=Path("dpvo.pth")))

See :mod:`autoloop.eval.runner` for the run folder, seeding and failure handling, and
:mod:`autoloop.eval.metrics` for the metric (evo ``-as``).
"""

from __future__ import annotations

from autoloop.eval.config import EvalConfig
from autoloop.eval.metrics import AteResult, EvaluationFailure, ate, ate_from_files
from autoloop.eval.metrics import trajectory_extent
from autoloop.eval.validation import Validator

__all__ = ["EvalConfig", "main", "AteResult", "EvaluationFailure", "Validator", "ate", "ate_from_files", "trajectory_extent"]


def main(config: EvalConfig):
    """Run an evaluation (see :func:`autoloop.eval.runner.main`)."""
    from autoloop.eval.runner import main as _main

    return _main(config)
