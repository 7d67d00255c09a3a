"""GraphGrasp as a serving graph: ONNX + model.json in a given directory.

``GraphGraspInference`` maps ``points`` (B, N, 3) (and ``normals`` (B, N, 3) with
``use_normals``) to the serving outputs, in this order (``OUTPUT_NAMES``):

    object_probability   (B, N)     sigmoid of the object logit, per input point
    grasp_score          (B, N)     S in [0, 1] at the object-graph nodes, 0 elsewhere
    hop_level            (B, N)     S_h in [0, max_hop_level] at the object-graph nodes, 0 elsewhere
    grasp_index          (B, K)     int64, the K grasp-graph points (Eq. 4), highest S first
    grasp_points         (B, K, 3)  m, those points
    view_probabilities   (B, K, V)  over ``approach_views`` (the card's ``views``)
    angle_probabilities  (B, K, A)  over the in-plane angle bins of [0, π)
    depth_probabilities  (B, K, Dp) over the card's ``depths`` (m)
    width                (B, K)     m, within the gripper's opening

``export_graphgrasp`` writes it through ``models.onnx_export.export_and_load`` (one
file, opset 17, dynamic batch axis, the ONNX checker, loaded back by the server's
``OnnxModel``); N is fixed by the config and the card. ``check_output_parity``
compares every output, torch against onnxruntime, with ``check_parity``: that
function and ``OnnxModel.run`` compare and return one output (the first), so each
output is checked through ``SelectOutput`` (torch) and ``OutputOf`` (the server's
loader with that output put first). No shipped directory is written here: there is
no trained model yet, and the caller names the directory.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from models.graphgrasp.network import PAPER_PARAMETERS, GraphGrasp, approach_views, parameter_count
from models.onnx_export import PARITY_TOLERANCE, ParityError, check_parity, export_and_load
from service.runtime.onnx_model import ModelLoadError, OnnxModel

OUTPUT_NAMES = (
    "object_probability",
    "grasp_score",
    "hop_level",
    "grasp_index",
    "grasp_points",
    "view_probabilities",
    "angle_probabilities",
    "depth_probabilities",
    "width",
)


class GraphGraspInference(nn.Module):
    """The exported graph: probabilities and values, the pose outputs at the top-K points."""

    def __init__(self, net: GraphGrasp) -> None:
        super().__init__()
        self.net = net

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        out = self.net(points, normals)
        object_probability = torch.sigmoid(out.object_logits)
        per_point = torch.zeros_like(object_probability)
        grasp_score = per_point.scatter(1, out.object_index, out.node_grasp_score)
        hop_level = per_point.scatter(1, out.object_index, out.node_hop_level)
        grasp_points = torch.gather(points, 1, out.grasp_index[:, :, None].expand(-1, -1, 3))
        return (
            object_probability,
            grasp_score,
            hop_level,
            out.grasp_index,
            grasp_points,
            torch.softmax(out.pose.view_logits, dim=-1),
            torch.softmax(out.pose.angle_logits, dim=-1),
            torch.softmax(out.pose.depth_logits, dim=-1),
            out.pose.width,
        )


class SelectOutput(nn.Module):
    """One output of a multi-output module, for ``check_parity`` (which compares one)."""

    def __init__(self, module: nn.Module, index: int) -> None:
        super().__init__()
        self.module = module
        self.index = index

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        output: torch.Tensor = self.module(*inputs)[self.index]
        return output


class OutputOf(OnnxModel):
    """The server's loader, whose ``run`` (the first output) returns ``output`` instead."""

    def __init__(self, directory: Path | str, output: str, *, threads: int = 1) -> None:
        super().__init__(directory, threads=threads)
        if output not in self.output_names:
            raise ModelLoadError(f"{self.directory}: the card has no output {output!r}, only {self.output_names}")
        self.output_names = [output, *(name for name in self.output_names if name != output)]


def input_names(net: GraphGrasp) -> tuple[str, ...]:
    return ("points", "normals") if net.config.use_normals else ("points",)


def build_card(net: GraphGrasp, version: str) -> dict[str, Any]:
    """model.json: what the server needs to feed the graph and read its outputs."""
    cfg = net.config
    n, k, v, a, d = cfg.num_points, cfg.grasp_nodes, cfg.num_views, cfg.num_angles, len(cfg.depths)
    shapes = {
        "object_probability": [-1, n],
        "grasp_score": [-1, n],
        "hop_level": [-1, n],
        "grasp_index": [-1, k],
        "grasp_points": [-1, k, 3],
        "view_probabilities": [-1, k, v],
        "angle_probabilities": [-1, k, a],
        "depth_probabilities": [-1, k, d],
        "width": [-1, k],
    }
    return {
        "name": "graphgrasp",
        "version": version,
        "task": "grasp_proposal",
        "inputs": {name: [-1, n, 3] for name in input_names(net)},
        "outputs": {name: shapes[name] for name in OUTPUT_NAMES},
        "preprocessing": {
            "num_points": n,
            "frame": "the cloud's frame, metres",
            "views": np.round(approach_views(v), 6).tolist(),  # row i = view class i; approach = -row
            "angle_bins": a,  # bin j covers [j π / A, (j + 1) π / A) about the approach axis
            "depths": list(cfg.depths),
            "gripper": cfg.gripper,
            "min_width": cfg.min_width,
            "max_width": cfg.max_width,
            "max_hop_level": cfg.max_hop_level,
        },
        "network": cfg.to_dict(),
        "parameters": parameter_count(net),
        "paper_parameters": PAPER_PARAMETERS,
    }


def example_inputs(net: GraphGrasp, batch: int = 2, seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Trace inputs: ``batch`` clouds of uniform points in a 30 cm cube (and random unit normals)."""
    generator = torch.Generator().manual_seed(seed)
    points = torch.rand(batch, net.config.num_points, 3, generator=generator) * 0.3
    if not net.config.use_normals:
        return (points,)
    normals = torch.nn.functional.normalize(torch.randn(points.shape, generator=generator), dim=-1)
    return points, normals


def export_graphgrasp(net: GraphGrasp, directory: Path, *, version: str = "dev") -> OnnxModel:
    """``directory/model.onnx`` + ``model.json`` of ``net`` (eval mode), loaded back by the server's ``OnnxModel``.

    The trace batch is 2, so the batch axis is not specialised to 1 (``export_onnx``)."""
    net.eval()
    return export_and_load(
        GraphGraspInference(net).eval(),
        example_inputs(net),
        Path(directory),
        build_card(net, version),
        output_names=OUTPUT_NAMES,
    )


def check_output_parity(
    net: GraphGrasp,
    directory: Path,
    inputs: Mapping[str, np.ndarray],
    *,
    batch_sizes: Sequence[int],
    tolerance: float = PARITY_TOLERANCE,
) -> dict[str, float]:
    """``check_parity`` of every output (max abs difference; an index that differs
    differs by >= 1, so it fails the tolerance); ``ParityError`` naming the first
    output over ``tolerance``."""
    wrapper = GraphGraspInference(net).eval()
    worst: dict[str, float] = {}
    for i, name in enumerate(OUTPUT_NAMES):
        try:
            worst[name] = check_parity(
                SelectOutput(wrapper, i),
                OutputOf(directory, name),
                inputs,
                batch_sizes=batch_sizes,
                tolerance=tolerance,
            )
        except ParityError as exc:
            raise ParityError(f"output {name!r}: {exc}") from None
    return worst
