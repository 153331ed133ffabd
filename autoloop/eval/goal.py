"""The learning goal of a trained model, checked from ``eval.py``'s ``results.json`` files.

A model *has learned* a scene when its median ATE over the trials meets all three bounds:

* ATE ≤ ``extent_fraction`` (10 %) of the trajectory's extent (RMS distance of the true
  positions from their centroid, ``ate_stats["extent"]`` of every trial);
* ATE ≤ ``ratio`` (0.5) × the constant-velocity baseline's ATE on the same frames
  (``eval.py --baseline constant-velocity``);
* ATE ≤ ``ratio`` × the seeded random weights' ATE (``eval.py`` without ``--weights``). Random
  weights predict almost no flow, so their estimate barely moves and their ATE is close to the
  extent; a scene they failed on, or a check run without them, counts their ATE as the extent.

    python scripts/check_goal.py runs/heldout/results.json --constant-velocity runs/heldout_cv/results.json
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

from autoloop.errors import AutoLoopError

__all__ = ["SceneMedian", "GoalRow", "GoalResultsError", "read_medians", "learning_goal", "goal_table"]


class GoalResultsError(AutoLoopError, ValueError):
    """A results file that cannot be checked (missing, malformed, or of other scenes)."""


@dataclasses.dataclass(frozen=True)
class SceneMedian:
    """One sequence of a results file: median ATE over its trials [m] (None: a trial failed)."""

    ate: Optional[float]
    extent: Optional[float]
    trials: int


@dataclasses.dataclass(frozen=True)
class GoalRow:
    """The goal on one scene. ``random`` is the random weights' ATE as counted (see module doc)."""

    name: str
    ate: Optional[float]
    extent: float
    constant_velocity: float
    random: float
    extent_fraction: float = 0.10
    ratio: float = 0.5

    @property
    def meets_extent(self) -> bool:
        return self.ate is not None and self.ate <= self.extent_fraction * self.extent

    @property
    def meets_constant_velocity(self) -> bool:
        return self.ate is not None and self.ate <= self.ratio * self.constant_velocity

    @property
    def meets_random(self) -> bool:
        return self.ate is not None and self.ate <= self.ratio * self.random

    @property
    def met(self) -> bool:
        return self.meets_extent and self.meets_constant_velocity and self.meets_random


def read_medians(path: str | Path) -> dict[str, SceneMedian]:
    """``{sequence: SceneMedian}`` of one ``results.json`` written by ``eval.py``."""
    path = Path(path)
    try:
        run = json.loads(path.read_text())
    except FileNotFoundError:
        raise GoalResultsError(f"{path}: no such results file (eval.py --out DIR writes DIR/results.json)") from None
    except (OSError, json.JSONDecodeError) as error:
        raise GoalResultsError(f"{path}: not a readable results.json: {error}") from None
    if not isinstance(run, dict) or not isinstance(run.get("sequences"), list):
        raise GoalResultsError(f"{path}: expected eval.py's results.json with a 'sequences' list")
    medians = {}
    for index, sequence in enumerate(run["sequences"]):
        try:
            # median_ate is SequenceResult.median_ate as eval.py wrote it (None when a trial failed)
            name, trials, median = sequence["name"], sequence["trials"], sequence["median_ate"]
            extents = [t["ate_stats"]["extent"] for t in trials if t["ate_stats"].get("extent") is not None]
        except (KeyError, TypeError) as error:
            raise GoalResultsError(f"{path}: sequences[{index}]: missing or malformed {error}") from None
        medians[name] = SceneMedian(ate=None if median is None else float(median),
                                    extent=float(extents[0]) if extents else None, trials=len(trials))
    return medians


def learning_goal(model: dict[str, SceneMedian], constant_velocity: dict[str, SceneMedian],
                  random: Optional[dict[str, SceneMedian]] = None, extent_fraction: float = 0.10,
                  ratio: float = 0.5) -> list[GoalRow]:
    """One :class:`GoalRow` per scene of ``model``, in its order.

    Raises GoalResultsError when the constant-velocity run lacks one of the model's scenes or
    its ATE there (the baseline cannot fail on a readable sequence), or no trial knows the extent.
    """
    rows = []
    for name, scene in model.items():
        baseline = constant_velocity.get(name)
        if baseline is None or baseline.ate is None:
            raise GoalResultsError(f"constant-velocity results: no ATE for scene {name!r} "
                                   f"(has {sorted(constant_velocity)}); run the baseline on the same root")
        extent = next((s.extent for s in (scene, baseline) if s.extent is not None), None)
        if extent is None:
            raise GoalResultsError(f"scene {name!r}: no trial records the trajectory's extent")
        rnd = random.get(name) if random is not None else None
        rows.append(GoalRow(name, scene.ate, extent, baseline.ate,
                            rnd.ate if rnd is not None and rnd.ate is not None else extent,
                            extent_fraction, ratio))
    return rows


def goal_table(rows: list[GoalRow]) -> str:
    """A Markdown table: ATE, its three ratios (``**`` where met), and the verdict per scene."""
    def mark(text: str, met: bool) -> str:
        return f"**{text}**" if met else text

    lines = ["| scene | ATE [m] | ÷ extent | ÷ const. vel. | ÷ random | goal |", "|---|---|---|---|---|---|"]
    for r in rows:
        if r.ate is None:
            lines.append(f"| {r.name} | failed | - | - | - | missed |")
            continue
        lines.append(f"| {r.name} | {r.ate:.3f} | {mark(f'{100 * r.ate / r.extent:.1f} %', r.meets_extent)} | "
                     f"{mark(f'{r.ate / r.constant_velocity:.2f}×', r.meets_constant_velocity)} | "
                     f"{mark(f'{r.ate / r.random:.2f}×', r.meets_random)} | {'met' if r.met else 'missed'} |")
    if rows:  # every row carries the same bounds (learning_goal's arguments)
        fraction, ratio = rows[0].extent_fraction, rows[0].ratio
        lines.append(f"\n{sum(r.met for r in rows)} of {len(rows)} scenes meet the goal (ATE ≤ {100 * fraction:g} % "
                     f"of extent, ≤ {ratio:g}× constant velocity, ≤ {ratio:g}× random weights).")
    return "\n".join(lines)
