"""The one ONNX exporter behind every model under ``models/``.

The server's contract is ``service.runtime.onnx_model.OnnxModel``: a directory
with ``model.onnx`` (one self-contained file, axis 0 of every input and output a
dynamic batch axis, probabilities out) and ``model.json`` (the machine-readable
card naming the inputs and outputs with their shapes, -1 = dynamic). Each
model's export module supplies only what is its own: the torch module that maps
its inputs to probabilities, example inputs, the card's fields and its metrics.
This module does the rest, the same way for all of them:

- ``export_onnx``: ``torch.onnx.export(..., dynamo=False)`` at opset ``OPSET``
  into one file, then ``check_onnx_file``: weights in an external data file
  (``model.onnx.data``) are refused, since the server loads one file, and
  ``onnx.checker.check_model(full_check=True)`` (strict shape inference) must pass.
- ``write_card``: ``model.json``.
- ``export_and_load``: both of the above, then the directory loaded by
  ``OnnxModel``, the server's own loader, which checks the card against the graph.
- ``check_parity``: torch against onnxruntime (through that ``OnnxModel``) on the
  same rows at each given batch size; ``ParityError`` above the tolerance
  (``PARITY_TOLERANCE`` unless stated).
- ``time_calls`` / ``onnx_latency``: median (and p90) wall time and median CPU
  time of this process over N runs; ``onnx_latency`` at stated batch sizes.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from onnx.external_data_helper import uses_external_data
from torch import nn

from service.runtime.onnx_model import CARD_FILE, MODEL_FILE, OnnxModel

OPSET = 17
PARITY_TOLERANCE = 1e-4  # max abs difference of the probabilities, torch vs onnxruntime
BATCH_AXIS = "batch"


class ExportError(RuntimeError):
    """The exported file breaks the server's contract; the message names the file."""


class ParityError(RuntimeError):
    """torch and onnxruntime disagree by more than the tolerance."""


def _tensors(graph: onnx.GraphProto) -> Iterator[onnx.TensorProto]:
    """Every tensor the graph stores: initializers and node attributes, subgraphs included."""
    yield from graph.initializer
    for node in graph.node:
        for attribute in node.attribute:
            if attribute.HasField("t"):
                yield attribute.t
            yield from attribute.tensors
            if attribute.HasField("g"):
                yield from _tensors(attribute.g)
            for subgraph in attribute.graphs:
                yield from _tensors(subgraph)


def check_onnx_file(path: Path) -> onnx.ModelProto:
    """Refuse external weights, then run the full ONNX checker; returns the loaded model."""
    model = onnx.load(str(path), load_external_data=False)
    external = [t.name for t in _tensors(model.graph) if uses_external_data(t)]
    if external:
        raise ExportError(
            f"{path}: {len(external)} tensors (e.g. {external[0]!r}) are stored in an external data file; "
            "the server loads one self-contained file"
        )
    try:
        onnx.checker.check_model(model, full_check=True)
    except (onnx.checker.ValidationError, onnx.shape_inference.InferenceError) as exc:
        raise ExportError(f"{path}: the ONNX checker rejects it: {exc}") from exc
    return model


def export_onnx(
    module: nn.Module,
    example_inputs: tuple[torch.Tensor, ...],
    path: Path,
    *,
    input_names: Sequence[str],
    output_names: Sequence[str] = ("probabilities",),
    opset: int = OPSET,
) -> Path:
    """Write ``module`` (in eval mode) to ``path`` as one ONNX file, axis 0 of every
    input and output dynamic, and check it (``check_onnx_file``).

    ``example_inputs`` are traced, positionally in ``input_names`` order; give them a
    batch of at least 2 so the tracer cannot specialise the batch axis to 1.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module.eval()
    dynamic_axes = {name: {0: BATCH_AXIS} for name in (*input_names, *output_names)}
    with warnings.catch_warnings():
        # dynamo=False is the contract's choice (one file, the TorchScript exporter);
        # torch announces that exporter's deprecation on every call.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            example_inputs,
            str(path),
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_axes=dynamic_axes,
            opset_version=opset,
            dynamo=False,
        )
    check_onnx_file(path)
    return path


def write_card(directory: Path, card: Mapping[str, Any]) -> Path:
    """``directory/model.json``: the card the server reads (indented JSON, a final newline)."""
    path = Path(directory) / CARD_FILE
    path.write_text(json.dumps(card, indent=2) + "\n")
    return path


def export_and_load(
    module: nn.Module,
    example_inputs: tuple[torch.Tensor, ...],
    directory: Path,
    card: Mapping[str, Any],
    *,
    output_names: Sequence[str] = ("probabilities",),
) -> OnnxModel:
    """``export_onnx`` into ``directory/model.onnx`` (inputs named as the card's
    ``inputs``, in its order), ``write_card``, and the pair loaded by the server's
    ``OnnxModel`` (one intra-op thread), which refuses a card that does not match the graph."""
    directory = Path(directory)
    export_onnx(
        module, example_inputs, directory / MODEL_FILE, input_names=list(card["inputs"]), output_names=output_names
    )
    write_card(directory, card)
    return OnnxModel(directory, threads=1)


def _graph_input_names(model: OnnxModel) -> list[str]:
    """The graph's inputs in their order: the positional order of the exported module."""
    return [i.name for i in model.session.get_inputs()]


def max_abs_difference(module: nn.Module, model: OnnxModel, inputs: Mapping[str, np.ndarray], batch: int) -> float:
    """Max abs difference of the outputs, ``module`` (eval, no grad) vs ``model.run``,
    over every row of ``inputs``, ``batch`` rows per call."""
    names = _graph_input_names(model)
    rows = len(inputs[names[0]])
    module.eval()
    worst = 0.0
    with torch.no_grad():
        for start in range(0, rows, batch):
            feed = {k: np.ascontiguousarray(inputs[k][start : start + batch], dtype=np.float32) for k in names}
            ours = module(*[torch.from_numpy(feed[k]) for k in names]).numpy()
            theirs = model.run(feed)
            worst = max(worst, float(np.abs(ours - theirs).max()))
    return worst


def check_parity(
    module: nn.Module,
    model: OnnxModel,
    inputs: Mapping[str, np.ndarray],
    *,
    batch_sizes: Sequence[int],
    tolerance: float = PARITY_TOLERANCE,
) -> float:
    """``max_abs_difference`` at each batch size (the same rows, split differently: the
    dynamic batch axis must not change the numbers); the worst, or ``ParityError``
    when one exceeds ``tolerance``."""
    differences = {b: max_abs_difference(module, model, inputs, b) for b in batch_sizes}
    worst = max(differences.values(), default=0.0)
    if worst > tolerance:
        found = ", ".join(f"batch {b}: {d:.2e}" for b, d in differences.items())
        raise ParityError(f"{model.directory}: torch and onnxruntime differ by more than {tolerance:g} ({found})")
    return worst


@dataclass(frozen=True)
class Timing:
    """Wall (and CPU) milliseconds of one call; CPU is this process's, which other
    processes on the machine do not inflate (a one-thread onnxruntime session runs
    in the calling thread, so its work is in it)."""

    runs: int
    median_ms: float
    p90_ms: float
    cpu_median_ms: float


def time_calls(
    call: Callable[[], object],
    *,
    runs: int,
    warmup: int = 2,
    seconds: float | None = None,
    min_runs: int = 5,
) -> Timing:
    """Time ``call`` ``runs`` times after ``warmup`` untimed calls; with ``seconds``,
    stop once that much wall time has passed and at least ``min_runs`` were timed."""
    for _ in range(warmup):
        call()
    wall: list[float] = []
    cpu: list[float] = []
    deadline = None if seconds is None else time.perf_counter() + seconds
    while len(wall) < runs and (deadline is None or len(wall) < min_runs or time.perf_counter() < deadline):
        started, started_cpu = time.perf_counter(), time.process_time()
        call()
        wall.append((time.perf_counter() - started) * 1e3)
        cpu.append((time.process_time() - started_cpu) * 1e3)
    return Timing(
        runs=len(wall),
        median_ms=float(np.median(wall)),
        p90_ms=float(np.percentile(wall, 90)),
        cpu_median_ms=float(np.median(cpu)),
    )


def onnx_latency(
    model: OnnxModel,
    inputs_of_batch: Callable[[int], Mapping[str, np.ndarray]],
    batch_sizes: Sequence[int],
    *,
    runs: int,
    warmup: int = 2,
    seconds: float | None = None,
) -> dict[int, Timing]:
    """``time_calls`` of ``model.run`` at each batch size, on ``inputs_of_batch(batch)``."""
    return {
        batch: time_calls(partial(model.run, inputs_of_batch(batch)), runs=runs, warmup=warmup, seconds=seconds)
        for batch in batch_sizes
    }
