"""What every benchmark shares: the standard scene, timing summaries, the server's models, reports."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from service.runtime.model_slots import LoadedModels, load_models
from service.scenes import synthetic
from service.serving.settings import settings_from


def standard_cloud(seed: int = 0) -> tuple[synthetic.SyntheticScene, synthetic.RenderedCloud]:
    """The standard scene (six objects on a table) and its 640x480 D415 view."""
    scene = synthetic.standard_scene(seed=seed)
    return scene, synthetic.render_point_cloud(scene)


def summary(values_ms: list[float]) -> dict[str, float]:
    """Median, p90 and count of a list of timings (ms)."""
    values = np.asarray(values_ms)
    return {"median_ms": float(np.median(values)), "p90_ms": float(np.percentile(values, 90)), "n": int(len(values))}


def load_server_models() -> LoadedModels:
    """The models a default ``graspd serve`` loads (settings from GRASPD_* env vars)."""
    settings = settings_from(None)
    return load_models(settings.model_selection, Path(settings.models_dir), threads=settings.model_threads)


def write_report(out: Path, name: str, report: dict[str, Any], markdown: str) -> None:
    """``out/name.json`` (machine-readable) and ``out/name.md`` (printed too)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(report, indent=2))
    (out / f"{name}.md").write_text(markdown)
    print(markdown)
