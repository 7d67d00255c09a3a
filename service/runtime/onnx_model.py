"""One exported network, run with onnxruntime: ``models/<name>/<version>/``.

A model directory holds ``model.onnx`` (one file, dynamic batch axis) and
``model.json``, the machine-readable card the server trusts: name, version, task,
input and output shapes (-1 = dynamic axis), class names and the preprocessing
parameters the service-side numpy code needs. ``OnnxModel`` loads both once at
start-up and checks that the card and the graph agree, so a wrong or corrupt
file stops the server with a message naming the path instead of failing a
request later (KServe's ``load()`` sets readiness the same way). No torch here.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime

MODEL_FILE = "model.onnx"
CARD_FILE = "model.json"


class ModelLoadError(RuntimeError):
    """A model could not be loaded; the message names the file and what is wrong."""


def _dims_match(card: list[int], graph: list[Any]) -> bool:
    """-1 in the card = a dynamic axis (the graph then has a name or None there)."""
    if len(card) != len(graph):
        return False
    for want, have in zip(card, graph):
        if want == -1:
            continue
        if isinstance(have, int) and have != want:
            return False
    return True


class OnnxModel:
    """A loaded ONNX network and its card. ``run`` is thread-safe (onnxruntime sessions are)."""

    def __init__(self, directory: Path | str, *, threads: int = 1) -> None:
        self.directory = Path(directory)
        onnx_path, card_path = self.directory / MODEL_FILE, self.directory / CARD_FILE
        for path in (onnx_path, card_path):
            if not path.is_file():
                raise ModelLoadError(f"{path}: no such file (a model directory needs {MODEL_FILE} and {CARD_FILE})")
        try:
            self.card: dict[str, Any] = json.loads(card_path.read_text())
        except (OSError, ValueError) as exc:
            raise ModelLoadError(f"{card_path}: not a readable JSON card ({exc})") from None
        for key in ("name", "version", "inputs", "outputs"):
            if key not in self.card:
                raise ModelLoadError(f"{card_path}: the card has no {key!r}")

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = max(1, int(threads))
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            self.session = onnxruntime.InferenceSession(
                str(onnx_path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf types
            raise ModelLoadError(f"{onnx_path}: onnxruntime cannot load it ({type(exc).__name__}: {exc})") from None

        graph_inputs = {i.name: i.shape for i in self.session.get_inputs()}
        graph_outputs = {o.name: o.shape for o in self.session.get_outputs()}
        self.input_shapes: dict[str, list[int]] = {}
        for name, shape in dict(self.card["inputs"]).items():
            if name not in graph_inputs:
                raise ModelLoadError(
                    f"{onnx_path}: the card names input {name!r}, the graph has {sorted(graph_inputs)}"
                )
            if not _dims_match(list(shape), list(graph_inputs[name])):
                raise ModelLoadError(
                    f"{onnx_path}: input {name!r} is {graph_inputs[name]} in the graph, {shape} in the card"
                )
            self.input_shapes[name] = [int(d) for d in shape]
        missing = set(graph_inputs) - set(self.input_shapes)
        if missing:
            raise ModelLoadError(f"{card_path}: the graph needs inputs {sorted(missing)} the card does not list")
        self.output_names = list(dict(self.card["outputs"]))
        for name in self.output_names:
            if name not in graph_outputs:
                raise ModelLoadError(
                    f"{onnx_path}: the card names output {name!r}, the graph has {sorted(graph_outputs)}"
                )
        self._lock = threading.Lock()

    @property
    def name(self) -> str:
        return str(self.card["name"])

    @property
    def version(self) -> str:
        return str(self.card["version"])

    @property
    def classes(self) -> tuple[str, ...]:
        return tuple(str(c) for c in self.card.get("classes", ()))

    @property
    def preprocessing(self) -> dict[str, Any]:
        return dict(self.card.get("preprocessing", {}))

    def __repr__(self) -> str:
        return f"OnnxModel({self.name}/{self.version} from {self.directory})"

    def run(self, inputs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Run the graph; returns its first output. Inputs are cast to float32 and
        checked against the card (names, rank, fixed dimensions)."""
        return self.session.run(self.output_names[:1], self._feed(inputs))[0]

    def run_outputs(self, inputs: Mapping[str, np.ndarray], names: Sequence[str]) -> dict[str, np.ndarray]:
        """Run the graph for the named outputs (each one the card lists), as ``run`` checks the inputs."""
        unknown = [name for name in names if name not in self.output_names]
        if unknown:
            raise ValueError(f"{self.name}: no output {unknown}, the card lists {self.output_names}")
        return dict(zip(names, self.session.run(list(names), self._feed(inputs)), strict=True))

    def _feed(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        feed: dict[str, np.ndarray] = {}
        for name, shape in self.input_shapes.items():
            if name not in inputs:
                raise ValueError(f"{self.name}: missing input {name!r}")
            array = np.ascontiguousarray(inputs[name], dtype=np.float32)
            if array.ndim != len(shape) or any(want not in (-1, have) for want, have in zip(shape, array.shape)):
                raise ValueError(f"{self.name}: input {name!r} must be {shape} (-1 = any), got {list(array.shape)}")
            feed[name] = array
        return feed
