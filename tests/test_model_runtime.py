"""Model loading and the learned-stage options: ``service.runtime.onnx_model``, ``service.runtime.model_slots``.

Real onnxruntime sessions on tiny graphs built with ``onnx.helper`` (no torch),
and a real ``graspd serve`` that must refuse to start on a missing or corrupt
model file, naming it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from loopback import table_scene
from onnx import TensorProto, helper, numpy_helper

from service.core.errors import InvalidArgument
from service.core.params import OrderParams, PlanOptions, ScoreParams
from service.pipeline.run import plan
from service.proto import graspd_pb2 as pb
from service.runtime.model_slots import LoadedModels, load_models
from service.runtime.onnx_model import ModelLoadError, OnnxModel
from service.serving.rest import schema as rest_schema
from service.serving.wire import plan_options_from_wire, request_to_domain

WEIGHTS = np.arange(12, dtype=np.float32).reshape(4, 3) / 10


def write_tiny_model(directory: Path, *, task: str = "relation", card_inputs: dict | None = None) -> Path:
    """softmax(x @ W): input "features" (-1, 4), output "probabilities" (-1, 3)."""
    directory.mkdir(parents=True, exist_ok=True)
    graph = helper.make_graph(
        [
            helper.make_node("MatMul", ["features", "W"], ["logits"]),
            helper.make_node("Softmax", ["logits"], ["probabilities"], axis=-1),
        ],
        "tiny",
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["batch", 4])],
        [helper.make_tensor_value_info("probabilities", TensorProto.FLOAT, ["batch", 3])],
        initializer=[numpy_helper.from_array(WEIGHTS, "W")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, directory / "model.onnx")
    card = {
        "name": "tiny",
        "version": "v0",
        "task": task,
        "inputs": card_inputs if card_inputs is not None else {"features": [-1, 4]},
        "outputs": {"probabilities": [-1, 3]},
        "classes": ["a", "b", "c"],
    }
    (directory / "model.json").write_text(json.dumps(card))
    return directory


def test_onnx_model_runs_and_checks_its_inputs(tmp_path: Path) -> None:
    model = OnnxModel(write_tiny_model(tmp_path / "m"))
    assert (model.name, model.version, model.classes) == ("tiny", "v0", ("a", "b", "c"))
    x = np.random.default_rng(0).normal(size=(7, 4))
    logits = x @ WEIGHTS
    expected = np.exp(logits - logits.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(model.run({"features": x}), expected, atol=1e-5)
    assert model.run({"features": x[:1]}).shape == (1, 3)  # dynamic batch
    with pytest.raises(ValueError, match="features.*\\[-1, 4\\]"):
        model.run({"features": np.zeros((2, 5))})
    with pytest.raises(ValueError, match="missing input 'features'"):
        model.run({"x": x})


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ModelLoadError, match="model.onnx: no such file"):
        OnnxModel(tmp_path / "absent")
    corrupt = write_tiny_model(tmp_path / "corrupt")
    (corrupt / "model.onnx").write_bytes(b"not an onnx file")
    with pytest.raises(ModelLoadError, match="corrupt/model.onnx: onnxruntime cannot load it"):
        OnnxModel(corrupt)
    wrong_card = write_tiny_model(tmp_path / "wrong", card_inputs={"points": [-1, 4]})
    with pytest.raises(ModelLoadError, match="the card names input 'points'"):
        OnnxModel(wrong_card)
    wrong_shape = write_tiny_model(tmp_path / "shape", card_inputs={"features": [-1, 5]})
    with pytest.raises(ModelLoadError, match="is \\['batch', 4\\] in the graph, \\[-1, 5\\] in the card"):
        OnnxModel(wrong_shape)
    (tmp_path / "badjson").mkdir()
    (tmp_path / "badjson" / "model.onnx").write_bytes((corrupt / "model.json").read_bytes())
    (tmp_path / "badjson" / "model.json").write_text("{")
    with pytest.raises(ModelLoadError, match="not a readable JSON card"):
        OnnxModel(tmp_path / "badjson")


def test_load_models_checks_the_slot_task(tmp_path: Path) -> None:
    write_tiny_model(tmp_path / "rel" / "v0", task="relation")
    models = load_models({"relation": "rel/v0", "grasp_quality": "none", "shape_classifier": "none"}, tmp_path)
    assert models.versions() == {"relation": "tiny/v0"}
    assert models.grasp_quality is None and models.shape_classifier is None
    with pytest.raises(
        ModelLoadError, match="grasp_quality model: .*declares task 'relation', this slot needs 'grasp_quality'"
    ):
        load_models({"grasp_quality": "rel/v0"}, tmp_path)
    with pytest.raises(ModelLoadError, match="unknown model slot"):
        load_models({"colour": "rel/v0"}, tmp_path)


@pytest.mark.parametrize("problem", ["missing", "corrupt"])
def test_server_refuses_to_start_without_its_model(tmp_path: Path, problem: str) -> None:
    """A replica never serves without the models it was told to load: exit 3, the file named."""
    directory = write_tiny_model(tmp_path / "gq", task="grasp_quality")
    if problem == "missing":
        (directory / "model.onnx").unlink()
    else:
        (directory / "model.onnx").write_bytes(b"\x08\x01garbage")
    command = [
        sys.executable,
        "-m",
        "client.cli",
        "serve",
        "--host",
        "127.0.0.1",
        "--http-port",
        "0",
        "--grpc-port",
        "0",
        "--grasp-quality-model",
        str(directory),
        "--shape-model",
        "none",
        "--relation-model",
        "none",
    ]
    done = subprocess.run(
        command, capture_output=True, text=True, timeout=60, cwd=Path(__file__).resolve().parent.parent
    )
    assert done.returncode == 3, done.stderr
    assert f"grasp_quality model: {directory / 'model.onnx'}" in done.stderr
    assert ("no such file" if problem == "missing" else "onnxruntime cannot load it") in done.stderr


def test_learned_scorer_without_the_model_is_the_requests_error() -> None:
    for scorer in ("learned", "combined"):
        with pytest.raises(InvalidArgument) as info:
            plan(table_scene(), PlanOptions(score=ScoreParams(scorer=scorer)), models=LoadedModels())
        assert info.value.field == "score.scorer" and "has not loaded" in info.value.message
    result = plan(table_scene(), PlanOptions(), models=LoadedModels())
    assert result.versions["scorer"] == "analytic"
    for bad in ("best", "auto"):
        with pytest.raises(InvalidArgument, match="options.scorer: must be one of"):
            plan_options_from_wire({"scorer": bad})


def test_ordering_options_from_the_wire() -> None:
    options = plan_options_from_wire(
        {"ordering": {"class_scores": {"other": 0.5}, "size_small": 0.1, "relation_top": 2.5}}
    )
    assert options.order.class_scores == {**OrderParams().class_scores, "other": 0.5}
    assert (options.order.size_small, options.order.relation_top, options.order.relation_bottom) == (0.1, 2.5, 1.0)
    with pytest.raises(InvalidArgument, match="options.ordering.class_scores.sphere: unknown class"):
        plan_options_from_wire({"ordering": {"class_scores": {"sphere": 0.5}}})
    with pytest.raises(InvalidArgument, match="options.ordering.medium_max_extent: must be >= small_max_extent"):
        plan_options_from_wire({"ordering": {"small_max_extent": 0.2}})
    with pytest.raises(InvalidArgument, match="options.ordering.size_lage: unknown option"):
        plan_options_from_wire({"ordering": {"size_lage": 0.2}})


def test_ordering_options_from_grpc_and_rest_agree() -> None:
    points = np.zeros((3, 3), dtype="<f4")
    request = pb.PlanRequest(cloud=pb.PointCloud(points=points.tobytes()))
    request.options.scorer = "analytic"
    request.options.ordering.class_scores["pyramid"] = 0.9
    request.options.ordering.size_large = 0.005
    _, _, from_grpc = request_to_domain(request)
    rest = rest_schema.PlanRequest.model_validate(
        {
            "cloud": {"points": points.tolist()},
            "options": {"scorer": "analytic", "ordering": {"class_scores": {"pyramid": 0.9}, "size_large": 0.005}},
        }
    )
    _, _, from_rest = rest_schema.request_to_domain(rest, max_list_points=10)
    assert from_grpc.order == from_rest.order and from_grpc.order.class_scores["pyramid"] == 0.9
    assert from_grpc.score.scorer == from_rest.score.scorer == "analytic"
