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
``OnnxModel``); N is fixed by the config and the card. No shipped directory is
written here: there is no trained model yet, and the caller names the directory.

``check_output_parity`` runs torch and the server loader's onnxruntime session on the
same rows at each batch size (every output from one run of each) and applies a
``ParityRule`` (``compare_outputs``), returning a ``ParityReport`` or raising
``ParityError`` naming the output and the rule. Why a rule and not one max-abs
bound: a kNN network is discontinuous where distances tie. On a camera's raster a
neighbour at a tied distance is picked by float rounding, differently in torch and
onnxruntime, and one swapped neighbour moves a point's object probability ~1e-4
(as does moving the input 1e-7 m). The same goes for the top-K outputs: where grasp
scores nearly tie, the K points come back in another order (or, at the K-th score,
another point), so those outputs are compared by point index, not by row.

``TIE_AWARE`` (the default), per cloud and output:

- per point (object_probability, grasp_score, hop_level): at most ``swap_fraction``
  (0.5 %) of the points over ``tolerance`` (1e-4), and every point within
  ``swap_bound`` (1e-3). Measured: a trained network on real held-out scenes, 1 of
  2,048 points over 1e-4, at 1.1e-4; on random clouds none. A swap moved a
  probability at most 5.4e-4 even on an exact grid; different weights move it ~1e-1.
  A point that is an object-graph node on one side only (grasp_score and hop_level 0
  on the other) is exempt from ``swap_bound`` if it is a near-tie of the object-node
  cut: its object probability within ``tie_margin`` of the M-th highest on both sides.
- top K (grasp_index, then grasp_points and the pose outputs per row): the two index
  sets share at least ``min_overlap`` (95 %) of K; rows are matched by index, and for
  the shared indices grasp_points must be the same coordinates exactly and the other
  outputs within ``tolerance``; an index on one side only must be a near-tie of the
  other side's K-th grasp score (its score there within ``tie_margin``, 1e-3 = the
  swap bound: a score that may move that much may cross the cut) or a point outside
  the other side's object graph by a near-tie of that cut.

``EXACT``: every output within ``tolerance``, no swapped point, the same K indices in
the same order: what the conversion alone must give where nothing ties (random clouds).

Where the rule does not hold: a synthetic cloud of *exact* ties (a regular grid)
ties at almost every point's k-th neighbour, and there the two libraries' TopK break
the ties by their own policy, not by rounding; measured on a 16 x 16 grid with the
tests' network, 23-56 % of the points' object probabilities differ by more than 1e-4
(at most 5.4e-4), and a trained network at N = 2,048 gave 29 %. No swap fraction
worth checking covers that; the tests record it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from models.graphgrasp.network import PAPER_PARAMETERS, GraphGrasp, approach_views, parameter_count
from models.onnx_export import PARITY_TOLERANCE, ParityError, export_and_load, time_calls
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
PER_POINT_OUTPUTS = OUTPUT_NAMES[:3]  # (B, N): one value per input point
TOP_K_OUTPUTS = OUTPUT_NAMES[3:]  # (B, K, ...): one row per grasp-graph point, row i at grasp_index[:, i]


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


@dataclass(frozen=True)
class ParityRule:
    """How far torch and onnxruntime may differ (the module docstring says why each bound)."""

    tolerance: float = PARITY_TOLERANCE  # every value that no tie explains
    swap_fraction: float = 0.005  # of a cloud's points, per per-point output, may exceed ``tolerance``
    swap_bound: float = 1e-3  # that no point exceeds (a swapped neighbour moved one at most 5.4e-4)
    min_overlap: float = 0.95  # of K, the grasp indices both sides choose
    tie_margin: float = 1e-3  # how near the cut (K-th grasp score, M-th object probability) a near-tie is
    same_order: bool = False  # the K indices row for row (no reordering, no other point)


TIE_AWARE = ParityRule()
EXACT = ParityRule(swap_fraction=0.0, swap_bound=PARITY_TOLERANCE, min_overlap=1.0, tie_margin=0.0, same_order=True)
# Exact values, but a top K that may differ where scores tie within the tolerance: a trained
# network scores most points of a uniform random cloud ~0 (no object in it), so its K-th grasp
# score has dozens of rivals within 1e-7 and the two runtimes' last bits pick among them
# (measured on the first trained export: 12 of 64 indices, every one within 3e-8 of the cut).
EXACT_BUT_TIES = ParityRule(
    swap_fraction=0.0, swap_bound=PARITY_TOLERANCE, min_overlap=0.5, tie_margin=PARITY_TOLERANCE, same_order=False
)


@dataclass(frozen=True)
class OutputParity:
    """One output, the worst cloud and batch size.

    ``max_difference``: per point, the largest |torch - onnxruntime| (points in the object
    graph on one side only left out, ``near_ties`` counts them); top K, the largest over
    the shared indices' rows matched by index; for grasp_index, how far below the other
    side's K-th score an index chosen on one side only scored there (0 if none).
    ``fraction_over_tolerance``: per point, of a cloud's points; top K, of the shared
    rows; for grasp_index, of the rows whose index is not the other side's at that row.
    ``overlap``: top K only, the fraction of K both sides chose (the smallest)."""

    name: str
    max_difference: float
    fraction_over_tolerance: float
    overlap: float | None
    near_ties: int  # points in one object graph only, or rows in one top K only, all explained


@dataclass(frozen=True)
class ParityReport:
    rule: ParityRule
    outputs: tuple[OutputParity, ...]
    failures: tuple[str, ...]  # "output 'NAME': RULE: what", empty when the rule holds

    def __getitem__(self, name: str) -> OutputParity:
        for output in self.outputs:
            if output.name == name:
                return output
        raise KeyError(name)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, for the card."""
        return {
            "rule": asdict(self.rule),
            "outputs": {o.name: {k: v for k, v in asdict(o).items() if k != "name"} for o in self.outputs},
            "failures": list(self.failures),
        }


def _cut(values: np.ndarray, count: int) -> np.ndarray:
    """(B,) the ``count``-th largest value of each row of (B, N)."""
    return np.sort(values, axis=1)[:, -count]


def compare_outputs(
    ours: Mapping[str, np.ndarray],
    theirs: Mapping[str, np.ndarray],
    *,
    object_nodes: int,
    rule: ParityRule = TIE_AWARE,
) -> ParityReport:
    """Apply ``rule`` to two sets of the ``OUTPUT_NAMES`` arrays (torch's, onnxruntime's) of
    the same clouds; ``object_nodes`` is the config's M (the object-node cut). Never raises
    on a difference: the failures are in the report."""
    sides = ({k: np.asarray(ours[k]) for k in OUTPUT_NAMES}, {k: np.asarray(theirs[k]) for k in OUTPUT_NAMES})
    failures: list[str] = []
    # a point is an object-graph node where the network put its S and S_h (0 elsewhere)
    member = [(s["grasp_score"] != 0) | (s["hop_level"] != 0) for s in sides]
    probability = [s["object_probability"].astype(np.float64) for s in sides]
    cuts = [_cut(p, object_nodes) for p in probability]
    near_cut = np.ones(member[0].shape, dtype=bool)
    for p, c in zip(probability, cuts):
        near_cut &= np.abs(p - c[:, None]) <= rule.tie_margin
    flipped = member[0] != member[1]
    results: list[OutputParity] = []

    for name in PER_POINT_OUTPUTS:
        difference = np.abs(sides[0][name].astype(np.float64) - sides[1][name].astype(np.float64))
        flips = flipped if name != "object_probability" else np.zeros_like(flipped)
        fraction = float((difference > rule.tolerance).mean(axis=1).max())
        worst = float(np.where(flips, 0.0, difference).max())
        results.append(OutputParity(name, worst, fraction, None, int(flips.sum())))
        if fraction > rule.swap_fraction:
            failures.append(
                f"output {name!r}: swap fraction: {fraction:.2%} of a cloud's points differ by more than "
                f"{rule.tolerance:g} (allowed {rule.swap_fraction:.2%})"
            )
        if worst > rule.swap_bound:
            failures.append(
                f"output {name!r}: swap bound: a point differs by {worst:.3g} (allowed {rule.swap_bound:g})"
            )
        unexplained = np.argwhere(flips & ~near_cut)
        if len(unexplained):
            b, i = unexplained[0]
            failures.append(
                f"output {name!r}: object-node tie: point {i} of cloud {b} is an object-graph node on one side "
                f"only, its object probability ({probability[0][b, i]:.6f}, {probability[1][b, i]:.6f}) is not "
                f"within {rule.tie_margin:g} of the {object_nodes}-th ({cuts[0][b]:.6f}, {cuts[1][b]:.6f})"
            )

    index = [s["grasp_index"] for s in sides]
    k = index[0].shape[1]
    score = [s["grasp_score"].astype(np.float64) for s in sides]
    overlap, moved, tie_gap, one_sided = 1.0, 0.0, 0.0, 0
    row_worst = dict.fromkeys(TOP_K_OUTPUTS[1:], 0.0)
    row_over = dict.fromkeys(TOP_K_OUTPUTS[1:], 0.0)
    for b in range(len(index[0])):
        shared, rows_ours, rows_theirs = np.intersect1d(index[0][b], index[1][b], return_indices=True)
        overlap = min(overlap, len(shared) / k)
        moved = max(moved, float((index[0][b] != index[1][b]).mean()))
        for side in (0, 1):
            other = 1 - side
            kth = score[other][b, index[other][b]].min()
            for i in np.setdiff1d(index[side][b], index[other][b]):
                one_sided += 1
                gap = float(kth - score[other][b, i])
                tie_gap = max(tie_gap, gap)
                outside_by_a_tie = not member[other][b, i] and near_cut[b, i]
                if gap > rule.tie_margin and not outside_by_a_tie:
                    failures.append(
                        f"output 'grasp_index': K-th tie: point {i} of cloud {b} is in one side's top {k} only, "
                        f"its grasp score on the other side is {gap:.3g} below that side's K-th "
                        f"(allowed {rule.tie_margin:g})"
                    )
        for name in TOP_K_OUTPUTS[1:]:
            a, c = sides[0][name][b, rows_ours], sides[1][name][b, rows_theirs]
            # the same input point gathered on both sides: the same float32 coordinates
            if name == "grasp_points" and not np.array_equal(a, c):
                failures.append(f"output {name!r}: same points: cloud {b}'s shared indices have other coordinates")
            if len(shared):
                difference = np.abs(a.astype(np.float64) - c.astype(np.float64)).reshape(len(shared), -1)
                row_worst[name] = max(row_worst[name], float(difference.max()))
                row_over[name] = max(row_over[name], float((difference > rule.tolerance).any(axis=1).mean()))
    if overlap < rule.min_overlap:
        failures.append(
            f"output 'grasp_index': overlap: a cloud's two top {k} share {overlap:.1%} of their indices "
            f"(need {rule.min_overlap:.1%})"
        )
    if rule.same_order and moved > 0:
        failures.append(f"output 'grasp_index': same order: {moved:.1%} of a cloud's rows hold another index")
    results.append(OutputParity("grasp_index", tie_gap, moved, overlap, one_sided))
    for name in TOP_K_OUTPUTS[1:]:
        results.append(OutputParity(name, row_worst[name], row_over[name], overlap, one_sided))
        if row_worst[name] > rule.tolerance:
            failures.append(
                f"output {name!r}: tolerance: a shared index's row differs by {row_worst[name]:.3g} "
                f"(allowed {rule.tolerance:g})"
            )
    order = {name: i for i, name in enumerate(OUTPUT_NAMES)}
    results.sort(key=lambda o: order[o.name])
    return ParityReport(rule, tuple(results), tuple(failures))


def _worst(reports: Sequence[ParityReport]) -> ParityReport:
    """One report of several (batch sizes): per output the largest differences, the smallest overlap."""
    outputs = []
    for name in OUTPUT_NAMES:
        each = [r[name] for r in reports]
        overlaps = [o.overlap for o in each if o.overlap is not None]
        outputs.append(
            replace(
                each[0],
                max_difference=max(o.max_difference for o in each),
                fraction_over_tolerance=max(o.fraction_over_tolerance for o in each),
                overlap=min(overlaps) if overlaps else None,
                near_ties=max(o.near_ties for o in each),
            )
        )
    return ParityReport(reports[0].rule, tuple(outputs), tuple(f for r in reports for f in r.failures))


def run_outputs(
    net: GraphGrasp, model: OnnxModel, inputs: Mapping[str, np.ndarray], batch: int
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Every output, torch (eval, no grad) and ``model``'s onnxruntime session, over all rows of
    ``inputs``, ``batch`` rows per call on both sides: one run each gives all nine outputs."""
    names = input_names(net)
    wrapper = GraphGraspInference(net).eval()
    ours: list[tuple[np.ndarray, ...]] = []
    theirs: list[list[np.ndarray]] = []
    with torch.no_grad():
        for start in range(0, len(inputs[names[0]]), batch):
            feed = {k: np.ascontiguousarray(inputs[k][start : start + batch], dtype=np.float32) for k in names}
            ours.append(tuple(t.numpy() for t in wrapper(*[torch.from_numpy(feed[k]) for k in names])))
            theirs.append(model.session.run(list(OUTPUT_NAMES), feed))
    return (
        {name: np.concatenate([o[i] for o in ours]) for i, name in enumerate(OUTPUT_NAMES)},
        {name: np.concatenate([o[i] for o in theirs]) for i, name in enumerate(OUTPUT_NAMES)},
    )


def measure_output_parity(
    net: GraphGrasp,
    directory: Path,
    inputs: Mapping[str, np.ndarray],
    *,
    batch_sizes: Sequence[int],
    rule: ParityRule = TIE_AWARE,
) -> ParityReport:
    """``compare_outputs`` at each batch size (the same rows split differently: the dynamic
    batch axis must not change the numbers either), the worst of them; raises nothing."""
    model = OnnxModel(directory, threads=1)
    if list(model.output_names) != list(OUTPUT_NAMES):
        raise ModelLoadError(f"{directory}: the card's outputs are {model.output_names}, not {list(OUTPUT_NAMES)}")
    net.eval()
    reports = [
        compare_outputs(*run_outputs(net, model, inputs, b), object_nodes=net.config.object_nodes, rule=rule)
        for b in batch_sizes
    ]
    return _worst(reports)


def check_output_parity(
    net: GraphGrasp,
    directory: Path,
    inputs: Mapping[str, np.ndarray],
    *,
    batch_sizes: Sequence[int],
    rule: ParityRule = TIE_AWARE,
) -> ParityReport:
    """``measure_output_parity``, then ``ParityError`` naming the output and the rule of the
    first failure (and how many there were)."""
    report = measure_output_parity(net, directory, inputs, batch_sizes=batch_sizes, rule=rule)
    if report.failures:
        more = f" (and {len(report.failures) - 1} more)" if len(report.failures) > 1 else ""
        raise ParityError(f"{directory}: {report.failures[0]}{more}")
    return report


def latency_by_points(
    net: GraphGrasp,
    sizes: Sequence[int],
    directory: Path,
    *,
    runs: int = 5,
    threads: int = 1,
) -> dict[str, dict[str, Any]]:
    """onnxruntime's time for one cloud at each N of ``sizes`` (a graph fixes N, so each is
    exported again into ``directory/n<N>`` with the same weights: nothing in the network
    depends on N but the node counts, kept in the shipped config's proportion, the grasp nodes
    at most the paper's 1,024), uniform points in a 30 cm cube; median and p90 ms (``time_calls``)."""
    cfg = net.config
    out: dict[str, dict[str, Any]] = {}
    for n in sizes:
        objects = max(cfg.neighbors + 1, round(cfg.object_nodes * n / cfg.num_points))
        sized = replace(
            cfg,
            num_points=n,
            object_nodes=objects,
            grasp_nodes=min(objects, max(1, round(cfg.grasp_nodes * n / cfg.num_points)), 1024),
        )
        copy = GraphGrasp(sized)
        copy.load_state_dict(net.state_dict())
        export_graphgrasp(copy, directory / f"n{n}")
        model = OnnxModel(directory / f"n{n}", threads=threads)
        points = np.random.default_rng(0).uniform(0.0, 0.3, (1, n, 3)).astype(np.float32)
        timing = time_calls(partial(model.run, {"points": points}), runs=runs, warmup=1)
        out[str(n)] = {
            "num_points": n,
            "object_nodes": sized.object_nodes,
            "grasp_nodes": sized.grasp_nodes,
            "threads": threads,
            **asdict(timing),
        }
    return out
