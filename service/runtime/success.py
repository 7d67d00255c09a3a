"""The success calibration: a grasp's ranking score -> the probability that executing it succeeds.

A ranking score says which grasp is better, not how likely a grasp is to hold:
that comes from executed trials. ``models/grasp_success/<version>/calibration.json``
holds, per scorer ("analytic", "learned", "combined": each ranks on its own scale),
a monotone non-decreasing piecewise-linear map from the score to p_success in [0, 1],
fitted on executed-grasp trials (``fitted_on`` says which), and optionally the
``default_min_p_success`` below which the service declines an object
(``service.core.params.DeclineParams``)::

    {"name": "grasp_success", "version": "v1", "task": "grasp_success_calibration",
     "scorers": {"analytic": {"score": [0.2, 0.5, 0.9], "p_success": [0.1, 0.6, 0.9]}, ...},
     "fitted_on": "...", "default_min_p_success": 0.3}

The map is ``np.interp`` over the knots, so it is clamped at the end knots. It is
not a network: no onnxruntime here, and loading checks everything a map needs
(knots strictly increasing, p in [0, 1] and non-decreasing, as many p as knots and
at least two), so a bad file stops the server with ``ModelLoadError`` naming the
file and the problem instead of giving requests wrong probabilities.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.core.params import SCORERS
from service.runtime.onnx_model import ModelLoadError

CALIBRATION_FILE = "calibration.json"
# The scorers a calibration can map: the "success" scorer's score is already an executed-success
# probability, so no map applies to it.
CALIBRATED_SCORERS: tuple[str, ...] = tuple(s for s in SCORERS if s != "success")
CALIBRATION_TASK = "grasp_success_calibration"


@dataclass(frozen=True)
class ScoreMap:
    """Knots of one scorer's map: ``score`` strictly increasing, ``p_success`` non-decreasing in [0, 1]."""

    score: tuple[float, ...]
    p_success: tuple[float, ...]


@dataclass(frozen=True)
class SuccessCalibration:
    name: str
    version: str
    maps: Mapping[str, ScoreMap]  # scorer -> its map; a scorer not listed has no calibration
    fitted_on: str  # what trials it was fitted on, in words (for the card)
    default_min_p_success: float = 0.0  # the decline threshold a request gets when it sets none; 0 = off
    path: Path | None = None

    def covers(self, scorer: str) -> bool:
        return scorer in self.maps


def p_success(calibration: SuccessCalibration, scores: np.ndarray, scorer: str) -> np.ndarray:
    """p_success (float32, in [0, 1]) of grasps ranked by ``scorer`` with ranking ``scores``."""
    if not calibration.covers(scorer):
        name = f"{calibration.name}/{calibration.version}"
        raise ValueError(f"{name} has no map for scorer {scorer!r}; it has {sorted(calibration.maps)}")
    knots = calibration.maps[scorer]
    return np.interp(np.asarray(scores, dtype=np.float64), knots.score, knots.p_success).astype(np.float32)


def _numbers(value: Any, what: str, path: Path) -> tuple[float, ...]:
    if not isinstance(value, list) or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        raise ModelLoadError(f"{path}: {what} must be a list of numbers, got {value!r}")
    numbers = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in numbers):
        raise ModelLoadError(f"{path}: {what} must be finite numbers, got {list(numbers)}")
    return numbers


def _score_map(entry: Any, scorer: str, path: Path) -> ScoreMap:
    where = f"scorers.{scorer}"
    if not isinstance(entry, dict) or "score" not in entry or "p_success" not in entry:
        raise ModelLoadError(f"{path}: {where} must be an object with 'score' and 'p_success' lists")
    score = _numbers(entry["score"], f"{where}.score", path)
    p = _numbers(entry["p_success"], f"{where}.p_success", path)
    if len(score) != len(p):
        raise ModelLoadError(f"{path}: {where} has {len(score)} score knots and {len(p)} p_success values")
    if len(score) < 2:
        raise ModelLoadError(f"{path}: {where} needs at least 2 knots, has {len(score)}")
    if any(b <= a for a, b in zip(score, score[1:])):
        raise ModelLoadError(f"{path}: {where}.score must be strictly increasing, got {list(score)}")
    if any(v < 0.0 or v > 1.0 for v in p):
        raise ModelLoadError(f"{path}: {where}.p_success must be in [0, 1], got {list(p)}")
    if any(b < a for a, b in zip(p, p[1:])):
        raise ModelLoadError(
            f"{path}: {where}.p_success must be non-decreasing (a better score never lowers p_success), got {list(p)}"
        )
    return ScoreMap(score=score, p_success=p)


def load_calibration(path: Path) -> SuccessCalibration:
    """Read and check a calibration file; ``ModelLoadError`` names the file and the problem."""
    path = Path(path)
    if not path.is_file():
        raise ModelLoadError(f"{path}: no such file (a success calibration directory needs {CALIBRATION_FILE})")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelLoadError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict):
        raise ModelLoadError(f"{path}: must hold a JSON object, got {type(data).__name__}")
    for key in ("name", "version", "task", "scorers", "fitted_on"):
        if key not in data:
            raise ModelLoadError(f"{path}: has no {key!r}")
    for key in ("name", "version", "fitted_on"):
        if not isinstance(data[key], str) or not data[key].strip():
            raise ModelLoadError(f"{path}: {key!r} must be a non-empty string, got {data[key]!r}")
    if data["task"] != CALIBRATION_TASK:
        raise ModelLoadError(f"{path}: declares task {data['task']!r}, a success calibration is {CALIBRATION_TASK!r}")
    scorers = data["scorers"]
    if not isinstance(scorers, dict) or not scorers:
        raise ModelLoadError(f"{path}: 'scorers' must map at least one of {list(CALIBRATED_SCORERS)} to its knots")
    unknown = sorted(set(scorers) - set(CALIBRATED_SCORERS))
    if unknown:
        raise ModelLoadError(f"{path}: unknown scorer(s) {unknown} in 'scorers'; known: {list(CALIBRATED_SCORERS)}")
    default = data.get("default_min_p_success", 0.0)
    if isinstance(default, bool) or not isinstance(default, int | float) or not 0.0 <= float(default) <= 1.0:
        raise ModelLoadError(f"{path}: 'default_min_p_success' must be a number in [0, 1], got {default!r}")
    return SuccessCalibration(
        name=data["name"],
        version=data["version"],
        maps={scorer: _score_map(scorers[scorer], scorer, path) for scorer in CALIBRATED_SCORERS if scorer in scorers},
        fitted_on=data["fitted_on"],
        default_min_p_success=float(default),
        path=path,
    )


__all__ = ["CALIBRATION_FILE", "CALIBRATION_TASK", "ScoreMap", "SuccessCalibration", "load_calibration", "p_success"]
