"""The shared ONNX exporter (``models.onnx_export``): a tiny torch module exported,
checked, loaded by the server's ``OnnxModel`` and compared with torch; the files
and the disagreements it must refuse. Real torch, onnx and onnxruntime."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from torch import nn

from models.onnx_export import (
    OPSET,
    PARITY_TOLERANCE,
    ExportError,
    ParityError,
    check_onnx_file,
    check_parity,
    export_and_load,
    export_onnx,
    max_abs_difference,
    onnx_latency,
    time_calls,
    write_card,
)
from service.runtime.onnx_model import CARD_FILE, MODEL_FILE, ModelLoadError, OnnxModel


class TwoInputs(nn.Module):
    """softmax(a W + b V): two inputs, so the argument order is tested too."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.a = nn.Linear(4, 3)
        self.b = nn.Linear(2, 3, bias=False)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.a(a) + self.b(b), dim=-1)


CARD = {
    "name": "tiny",
    "version": "v0",
    "task": "test",
    "inputs": {"a": [-1, 4], "b": [-1, 2]},
    "outputs": {"probabilities": [-1, 3]},
    "classes": ["x", "y", "z"],
}
EXAMPLE = (torch.zeros(2, 4), torch.zeros(2, 2))


def inputs(rows: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"a": rng.normal(size=(rows, 4)).astype(np.float32), "b": rng.normal(size=(rows, 2)).astype(np.float32)}


def test_export_check_load_and_parity(tmp_path: Path) -> None:
    module = TwoInputs()
    model = export_and_load(module, EXAMPLE, tmp_path / "m", CARD)
    assert {p.name for p in (tmp_path / "m").iterdir()} == {MODEL_FILE, CARD_FILE}  # one graph file, no weights beside
    assert json.loads((tmp_path / "m" / CARD_FILE).read_text()) == CARD
    graph = onnx.load(str(tmp_path / "m" / MODEL_FILE))
    assert graph.opset_import[0].version == OPSET
    assert [i.name for i in graph.graph.input] == ["a", "b"]
    # The batch axis is dynamic: every row agrees at each batch size, including ones never traced.
    x = inputs(13)
    assert check_parity(module, model, x, batch_sizes=(1, 5, 13)) <= PARITY_TOLERANCE
    with torch.no_grad():
        expected = module(torch.from_numpy(x["a"]), torch.from_numpy(x["b"])).numpy()
    np.testing.assert_allclose(model.run(x), expected, atol=1e-6)
    np.testing.assert_allclose(model.run(x).sum(axis=1), 1.0, atol=1e-6)


def test_parity_error_when_torch_and_the_file_disagree(tmp_path: Path) -> None:
    module = TwoInputs()
    model = export_and_load(module, EXAMPLE, tmp_path / "m", CARD)
    with torch.no_grad():
        module.a.bias[0] += 1.0  # the file keeps the old weights (one logit: softmax ignores a common shift)
    assert max_abs_difference(module, model, inputs(6), batch=6) > 1e-3
    with pytest.raises(ParityError, match="batch 2"):
        check_parity(module, model, inputs(6), batch_sizes=(2,))
    assert check_parity(module, model, inputs(6), batch_sizes=(2,), tolerance=10.0) < 10.0


def test_external_weights_are_refused(tmp_path: Path) -> None:
    path = export_onnx(TwoInputs(), EXAMPLE, tmp_path / "one" / MODEL_FILE, input_names=["a", "b"])
    split = tmp_path / "split" / MODEL_FILE
    split.parent.mkdir()
    onnx.save_model(
        onnx.load(str(path)), str(split), save_as_external_data=True, location="model.onnx.data", size_threshold=0
    )
    assert (split.parent / "model.onnx.data").is_file()
    with pytest.raises(ExportError, match="external data"):
        check_onnx_file(split)
    check_onnx_file(path)  # the self-contained original passes


def test_checker_failures_are_export_errors(tmp_path: Path) -> None:
    path = export_onnx(TwoInputs(), EXAMPLE, tmp_path / MODEL_FILE, input_names=["a", "b"])
    model = onnx.load(str(path))
    model.graph.node[0].input[0] = "nowhere"  # a node reading a tensor nothing produces
    onnx.save(model, str(path))
    with pytest.raises(ExportError, match="checker"):
        check_onnx_file(path)


def test_a_card_that_does_not_match_the_graph_stops_the_load(tmp_path: Path) -> None:
    wrong = {**CARD, "inputs": {"a": [-1, 5], "b": [-1, 2]}}
    with pytest.raises(ModelLoadError, match="input 'a'"):
        export_and_load(TwoInputs(), EXAMPLE, tmp_path / "m", wrong)


def test_latency_counts_and_units(tmp_path: Path) -> None:
    calls: list[int] = []
    timing = time_calls(lambda: calls.append(1), runs=7, warmup=3)
    assert timing.runs == 7 and len(calls) == 10
    assert 0.0 <= timing.median_ms <= timing.p90_ms and timing.cpu_median_ms >= 0.0
    quick = time_calls(lambda: None, runs=1000, seconds=0.0, min_runs=4)  # the time budget stops it at min_runs
    assert quick.runs == 4
    write_card(tmp_path, CARD)
    export_onnx(TwoInputs(), EXAMPLE, tmp_path / MODEL_FILE, input_names=["a", "b"])
    timings = onnx_latency(OnnxModel(tmp_path), inputs, (1, 16), runs=5)
    assert sorted(timings) == [1, 16] and all(t.runs == 5 and t.median_ms > 0 for t in timings.values())
