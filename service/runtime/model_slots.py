"""The learned models a server holds, loaded once at start-up.

``plan()`` takes a ``LoadedModels`` and passes each stage the model it needs;
``None`` in a slot means "not loaded" and the stage falls back to what it can do
without it (the analytic scorer; shape class "unknown"; no relations; no
p_success, so nothing is declined for it; no "success" scorer). Which models a server loads is a
setting (``service.serving.settings``), by default the versions shipped in the
repository's ``models/``.

A slot is of one of two kinds: ``onnx`` (a network: ``model.onnx`` + its
``model.json`` card, ``service.runtime.onnx_model``) or ``calibration`` (the
success calibration, a ``calibration.json`` of knots, ``service.runtime.success``).
Either way the setting names a directory and "none" switches the slot off.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np

from service.runtime.onnx_model import ModelLoadError, OnnxModel
from service.runtime.success import CALIBRATION_FILE, CALIBRATION_TASK, SuccessCalibration, load_calibration

# The repository's models/ (an editable install keeps it next to service/).
REPO_MODELS_DIR = Path(__file__).resolve().parents[2] / "models"

SlotKind = Literal["onnx", "calibration"]


class ModelSlot(NamedTuple):
    task: str  # what the card (or calibration file) must declare
    default: str  # the shipped default, relative to the models dir
    kind: SlotKind = "onnx"
    attribute: str = ""  # the ``LoadedModels`` field it fills; "" = the slot's name


MODEL_SLOTS: dict[str, ModelSlot] = {
    "grasp_quality": ModelSlot("grasp_quality", "pointnet_grasp/v1"),
    "shape_classifier": ModelSlot("shape_classification", "socn/v2"),
    "relation": ModelSlot("relation", "relation_mlp/v1"),
    "grasp_success": ModelSlot(CALIBRATION_TASK, "grasp_success/v1", "calibration", "success_calibration"),
    "success_model": ModelSlot("grasp_success", "success_mlp/v5"),
    "stacked_success_model": ModelSlot("grasp_success", "success_mlp/v10"),
    "grasp_proposal": ModelSlot("grasp_proposal", "graphgrasp/v1"),
}


def slot_attribute(slot: str) -> str:
    return MODEL_SLOTS[slot].attribute or slot


@dataclass(frozen=True)
class LoadedModels:
    grasp_quality: OnnxModel | None = None
    shape_classifier: OnnxModel | None = None
    relation: OnnxModel | None = None
    success_calibration: SuccessCalibration | None = None
    success_model: OnnxModel | None = None  # the executed-success network behind the "success" scorer
    # the one that scores objects resting on another object under "success" (None: success_model does)
    stacked_success_model: OnnxModel | None = None
    grasp_proposal: OnnxModel | None = None  # GraphGrasp: where the sampler's seeds go (sample.proposal_weight)

    def versions(self) -> dict[str, str]:
        """slot -> "name/version" for every loaded model (goes into ``Plan.versions``)."""
        out = {}
        for slot in MODEL_SLOTS:
            model = getattr(self, slot_attribute(slot))
            if model is not None:
                out[slot] = f"{model.name}/{model.version}"
        return out


def smoke_test(models: LoadedModels) -> None:
    """Run every loaded network once on zeros of its card's input shapes (dynamic axes = 1):
    a graph that loads but cannot run fails here, before the server calls itself ready.
    (A calibration is checked whole when it loads; the warm-up plan applies it.)"""
    for slot, spec in MODEL_SLOTS.items():
        model = getattr(models, slot_attribute(slot))
        if model is None or spec.kind != "onnx":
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


def _load_onnx(slot: str, directory: Path, threads: int) -> OnnxModel:
    model = OnnxModel(directory, threads=threads)
    task = MODEL_SLOTS[slot].task
    if model.card.get("task") != task:
        raise ModelLoadError(
            f"{directory / 'model.json'} declares task {model.card.get('task')!r}, this slot needs {task!r}"
        )
    return model


def load_models(selection: dict[str, str], models_dir: Path = REPO_MODELS_DIR, *, threads: int = 1) -> LoadedModels:
    """Load the models named by ``selection`` (slot -> directory or "none").

    Raises ``ModelLoadError`` naming the slot and the path when a model is missing,
    corrupt or is not the task its slot expects.
    """
    unknown = set(selection) - set(MODEL_SLOTS)
    if unknown:
        raise ModelLoadError(f"unknown model slot(s) {sorted(unknown)}; known: {list(MODEL_SLOTS)}")
    loaded: dict[str, Any] = {}  # LoadedModels field -> what its slot's kind loads
    for slot, value in selection.items():
        directory = resolve_model_dir(value, Path(models_dir))
        if directory is None:
            continue
        try:
            if MODEL_SLOTS[slot].kind == "calibration":
                loaded[slot_attribute(slot)] = load_calibration(directory / CALIBRATION_FILE)
            else:
                loaded[slot_attribute(slot)] = _load_onnx(slot, directory, threads)
        except ModelLoadError as exc:
            raise ModelLoadError(f"{slot} model: {exc}") from None
    return LoadedModels(**loaded)


def default_selection() -> dict[str, str]:
    return {slot: spec.default for slot, spec in MODEL_SLOTS.items()}
