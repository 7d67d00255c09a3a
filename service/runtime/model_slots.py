"""The learned models a server holds, loaded once at start-up.

``plan()`` takes a ``LoadedModels`` and passes each stage the model it needs;
``None`` in a slot means "not loaded" and the stage falls back to what it can do
without it (the analytic scorer; shape class "unknown"; no relations). Which
models a server loads is a setting (``service.serving.settings``), by default the
versions shipped in the repository's ``models/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.runtime.onnx_model import ModelLoadError, OnnxModel

# The repository's models/ (an editable install keeps it next to service/).
REPO_MODELS_DIR = Path(__file__).resolve().parents[2] / "models"

# slot -> (task the card must declare, shipped default relative to the models dir)
MODEL_SLOTS: dict[str, tuple[str, str]] = {
    "grasp_quality": ("grasp_quality", "pointnet_grasp/v1"),
    "shape_classifier": ("shape_classification", "socn/v1"),
    "relation": ("relation", "relation_mlp/v1"),
}


@dataclass(frozen=True)
class LoadedModels:
    grasp_quality: OnnxModel | None = None
    shape_classifier: OnnxModel | None = None
    relation: OnnxModel | None = None

    def versions(self) -> dict[str, str]:
        """slot -> "name/version" for every loaded model (goes into ``Plan.versions``)."""
        out = {}
        for slot in MODEL_SLOTS:
            model = getattr(self, slot)
            if model is not None:
                out[slot] = f"{model.name}/{model.version}"
        return out


def smoke_test(models: LoadedModels) -> None:
    """Run every loaded model once on zeros of its card's input shapes (dynamic axes = 1):
    a graph that loads but cannot run fails here, before the server calls itself ready."""
    for slot in MODEL_SLOTS:
        model = getattr(models, slot)
        if model is None:
            continue
        inputs = {
            name: np.zeros([1 if d == -1 else d for d in shape], dtype=np.float32)
            for name, shape in model.input_shapes.items()
        }
        model.run(inputs)


def resolve_model_dir(value: str, models_dir: Path) -> Path | None:
    """A setting value -> directory: "none" = not loaded; relative paths are under ``models_dir``."""
    if value.strip().lower() in ("", "none", "off"):
        return None
    path = Path(value).expanduser()
    return path if path.is_absolute() else models_dir / path


def load_models(selection: dict[str, str], models_dir: Path = REPO_MODELS_DIR, *, threads: int = 1) -> LoadedModels:
    """Load the models named by ``selection`` (slot -> directory or "none").

    Raises ``ModelLoadError`` naming the slot and the path when a model is missing,
    corrupt or is not the task its slot expects.
    """
    unknown = set(selection) - set(MODEL_SLOTS)
    if unknown:
        raise ModelLoadError(f"unknown model slot(s) {sorted(unknown)}; known: {list(MODEL_SLOTS)}")
    loaded: dict[str, OnnxModel] = {}
    for slot, value in selection.items():
        directory = resolve_model_dir(value, Path(models_dir))
        if directory is None:
            continue
        try:
            model = OnnxModel(directory, threads=threads)
        except ModelLoadError as exc:
            raise ModelLoadError(f"{slot} model: {exc}") from None
        task = MODEL_SLOTS[slot][0]
        if model.card.get("task") != task:
            raise ModelLoadError(
                f"{slot} model: {directory / 'model.json'} declares task {model.card.get('task')!r}, "
                f"this slot needs {task!r}"
            )
        loaded[slot] = model
    return LoadedModels(**loaded)


def default_selection() -> dict[str, str]:
    return {slot: default for slot, (_, default) in MODEL_SLOTS.items()}
