"""Sec. 4.1 spatial features on synthetic stacks with known answers, the shipped
relation network (real onnxruntime session) through predict_relations, and a tiny
training run through the exporter (``python -m models.relation_mlp.train --export``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper
from scipy.spatial.transform import Rotation

from models.onnx_export import PARITY_TOLERANCE
from models.relation_mlp import train as relation_train
from service.pipeline.relations import (
    FEATURE_NAMES,
    FEATURE_SIZE,
    RELATION_CLASSES,
    candidate_pairs,
    object_features,
    overlap_degree,
    pair_features,
    predict_relations,
    top_surface_normal,
)
from service.runtime.onnx_model import OnnxModel

MODEL_DIR = Path(__file__).resolve().parent.parent / "models" / "relation_mlp" / "v1"
SPACING = 0.004  # m


def box_surface(size, center, rotation=None, faces=("+z", "-x", "+y", "-y", "+x")) -> tuple[np.ndarray, np.ndarray]:
    """Grid points (spacing 4 mm) and outward normals on the named faces of a box
    (size (x, y, z), m), rotated about its centre, then moved to ``center``."""
    size = np.asarray(size, float)
    half = size / 2
    points, normals = [], []
    for face in faces:
        axis = "xyz".index(face[1])
        sign = 1.0 if face[0] == "+" else -1.0
        u, v = [k for k in range(3) if k != axis]
        gu = np.arange(-half[u] + SPACING / 2, half[u], SPACING)
        gv = np.arange(-half[v] + SPACING / 2, half[v], SPACING)
        U, V = np.meshgrid(gu, gv, indexing="ij")
        p = np.zeros((U.size, 3))
        p[:, u], p[:, v], p[:, axis] = U.ravel(), V.ravel(), sign * half[axis]
        n = np.zeros_like(p)
        n[:, axis] = sign
        points.append(p)
        normals.append(n)
    P, N = np.vstack(points), np.vstack(normals)
    R = np.eye(3) if rotation is None else rotation.as_matrix()
    return P @ R.T + np.asarray(center, float), N @ R.T


def test_box_on_box_features():
    base = object_features(0, *box_surface((0.10, 0.10, 0.05), (0.0, 0.0, 0.025)))
    top = object_features(1, *box_surface((0.04, 0.04, 0.03), (0.0, 0.0, 0.065)))
    np.testing.assert_allclose(base.normal, [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(top.normal, [0, 0, 1], atol=1e-6)
    assert base.upper_points > 0 and top.upper_points > 0  # from the top faces, not the fallback
    assert base.area == pytest.approx(0.10 * 0.10, rel=0.1)
    gamma_base, gamma_top = overlap_degree(base, top)
    assert gamma_top == pytest.approx(1.0, abs=1e-6)  # the small box lies wholly over the base
    assert gamma_base == pytest.approx(top.area / base.area, rel=1e-6)
    assert gamma_base == pytest.approx(0.16, rel=0.15)
    assert 0.0 < base.mean_height < 0.05 < top.mean_height < 0.08
    u = pair_features(base, top)
    assert u.shape == (FEATURE_SIZE,) and u.dtype == np.float32
    np.testing.assert_allclose(u[6:], [base.mean_height, top.mean_height, gamma_base, gamma_top], rtol=1e-6)


def test_mean_height_is_eq_12():
    plate_points, plate_normals = box_surface((0.05, 0.05, 0.02), (0.3, 0.0, 0.04), faces=("+z",))
    f = object_features(3, plate_points, plate_normals)
    assert f.mean_height == pytest.approx(0.05, abs=1e-9)  # every point of the top face is at z = 0.05


def test_two_separate_boxes_do_not_overlap_and_are_gated():
    a = object_features(0, *box_surface((0.04, 0.04, 0.05), (0.0, 0.0, 0.025)))
    b = object_features(1, *box_surface((0.04, 0.04, 0.05), (0.10, 0.0, 0.025)))
    assert overlap_degree(a, b) == (0.0, 0.0)
    inside, outside = candidate_pairs([a, b])
    assert inside == [] and outside == [(0, 1)]
    # None for the model: a gated pair is NR without asking it (a call would raise).
    assert predict_relations([a, b], model=None)[0].kind == "NR"  # type: ignore[arg-type]


def test_tilted_box_normal_follows_its_top_face():
    tilt = np.radians(25.0)
    R = Rotation.from_euler("y", -tilt)
    points, normals = box_surface((0.03, 0.035, 0.10), (0.0, 0.0, 0.06), R, faces=("+z", "+x", "-y"))
    n, upper = top_surface_normal(points, normals)
    assert upper > 0
    assert np.degrees(np.arccos(n[2])) == pytest.approx(25.0, abs=0.5)
    np.testing.assert_allclose(n, R.apply([0.0, 0.0, 1.0]), atol=1e-6)


def test_pyramid_falls_back_on_all_points_pca():
    # A square pyramid's faces are all steeper than 60 deg: no up-facing points.
    base, height = 0.04, 0.05
    rng = np.random.default_rng(0)
    s, t = rng.uniform(0, 1, (2, 4000))
    keep = s + t <= 1
    s, t = s[keep], t[keep]
    h = base / 2
    corners = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    apex = np.array([0.0, 0.0, height])
    points, normals = [], []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        p = a + s[:, None] * (b - a) + t[:, None] * (apex - a)
        n = np.cross(b - a, apex - a)
        points.append(p)
        normals.append(np.tile(n / np.linalg.norm(n), (len(p), 1)))
    n, upper = top_surface_normal(np.vstack(points), np.vstack(normals))
    assert upper == 0
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-3)


# ------------------------------------------------------------------ the shipped network


@pytest.fixture(scope="module")
def relation_model() -> OnnxModel:
    if not (MODEL_DIR / "model.onnx").exists():
        pytest.fail(f"{MODEL_DIR} is not shipped")
    return OnnxModel(MODEL_DIR)


def numpy_mlp(model_path: Path, u: np.ndarray) -> np.ndarray:
    """The exported graph recomputed from its own initializers in numpy (for parity)."""
    graph = onnx.load(str(model_path)).graph
    weights = {init.name: numpy_helper.to_array(init) for init in graph.initializer}
    mean = next(v for k, v in weights.items() if k.endswith("mean"))
    std = next(v for k, v in weights.items() if k.endswith("std"))
    layers = [(weights[f"net.layers.{i}.weight"], weights[f"net.layers.{i}.bias"]) for i in (0, 2, 4)]
    x = (u - mean) / std
    for k, (W, b) in enumerate(layers):
        x = x @ W.T + b
        if k < 2:
            x = np.maximum(x, 0.0)
    e = np.exp(x - x.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def test_relation_model_card_and_parity(relation_model):
    assert relation_model.card["task"] == "relation"
    assert relation_model.classes == RELATION_CLASSES
    assert relation_model.card["inputs"] == {"features": [-1, FEATURE_SIZE]}
    u = np.random.default_rng(1).normal(0, 1, (33, FEATURE_SIZE)).astype(np.float32)
    u[:, 6:8] = np.abs(u[:, 6:8]) * 0.05
    u[:, 8:] = np.clip(np.abs(u[:, 8:]), 0, 1)
    p = relation_model.run({"features": u})
    assert p.shape == (33, 5)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(p, numpy_mlp(MODEL_DIR / "model.onnx", u), atol=1e-4)


def test_box_on_box_is_a_support_either_way_round(relation_model):
    base = object_features(10, *box_surface((0.045, 0.07, 0.07), (0.0, 0.0, 0.035)))
    top = object_features(11, *box_surface((0.035, 0.04, 0.035), (0.0, 0.0, 0.0875)))
    far = object_features(12, *box_surface((0.04, 0.04, 0.05), (0.2, 0.0, 0.025)))
    forward = predict_relations([base, top, far], relation_model)
    backward = predict_relations([top, base, far], relation_model)
    pair = {(e.a, e.b): e for e in forward}
    assert pair[(10, 11)].kind == "UD", pair[(10, 11)]
    assert sum(pair[(10, 11)].probabilities) == pytest.approx(1.0, abs=1e-5)
    assert pair[(10, 12)].gated and pair[(11, 12)].gated
    mirrored = {(e.a, e.b): e for e in backward}[(11, 10)]
    assert mirrored.kind == "DU" and mirrored.probability == pytest.approx(pair[(10, 11)].probability, abs=1e-6)


def test_training_and_export_cli_write_a_model_the_server_loads(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    pairs = 240
    features = rng.normal(0, 1, (pairs, FEATURE_SIZE)).astype(np.float32)
    labels = rng.integers(0, len(RELATION_CLASSES), pairs)
    data = tmp_path / "dataset.npz"
    np.savez(
        data,
        features=features,
        labels=labels,
        scene=np.repeat(np.arange(pairs // 8), 8),
        source=np.where(np.arange(pairs) % 2 == 0, "service", "oracle"),
    )
    out = tmp_path / "v9"
    argv = ["--data", str(data), "--run", str(tmp_path / "run"), "--export", str(out), "--epochs", "2", "--quiet"]
    assert relation_train.main(argv) == 0
    card = json.loads((out / "model.json").read_text())
    assert (card["name"], card["version"], card["task"]) == ("relation_mlp", "v9", "relation")
    assert card["inputs"] == {"features": [-1, FEATURE_SIZE]}
    assert card["outputs"] == {"probabilities": [-1, len(RELATION_CLASSES)]}
    assert card["feature_names"] == list(FEATURE_NAMES) and card["metrics"]["onnx_parity_max_abs"] <= PARITY_TOLERANCE
    assert card["metrics"]["latency"]["batch"] == relation_train.LATENCY_PAIRS
    assert "## Serving" in (out / "MODEL_CARD.md").read_text()
    model = OnnxModel(out)
    u = features[:9]
    np.testing.assert_allclose(model.run({"features": u}), numpy_mlp(out / "model.onnx", u), atol=1e-4)
