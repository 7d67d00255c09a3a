"""Fingerprints of plans on fixed scenes: what "behaviour unchanged" is checked against.

Each case plans one synthetic scene with fixed options and models, then hashes what
the plan says (grasp array, objects, plane, pick order, counts, versions; never
timings) and what each transport would send for it (the gRPC ``PlanResponse``
bytes and the REST JSON, both with timings removed). A refactor that changes no
behaviour leaves every digest as it was: ``tests/data/plan_fingerprints.json``
holds the digests the tree had when it was written, and
``tests/test_plan_identity.py`` compares against them.

Bit for bit holds only on machines that round floats alike. OpenBLAS and numpy pick
their kernels by CPU (AVX2 or AVX-512 GEMMs and transcendentals), the last bits of a
float32 GEMM in the sampler move an argmax, and a different candidate wins: the same
tree gave other digests (and top scores up to 8.7e-4 apart) on an AVX-512 machine than
on the one that recorded them. So the file records ``float_signature()``, a digest of
such kernels' outputs, beside the digests. On a machine with the same signature the
test compares every digest; on another it compares what does not depend on the last
bit (cases, grasp and object counts, top scores within ``TOP_SCORE_TOLERANCE``) and
that planning is deterministic there.

Digests of other machines can sit beside the recording one's (``other_machines``,
signature -> cases), so that the bit-for-bit check holds on each kind of machine the
project runs on: ``python -m tests.plan_fingerprint --add-machine`` records this
machine's, only when the tree agrees with the recording machine's fingerprints in
everything that does not hang on the last bit (add it at a tree whose plans are the
recorded ones).

Regenerate (only when a change of behaviour is intended, and say so in the commit):
``python -m tests.plan_fingerprint --write``, which records this machine's digests as
the only ones (the other machines' no longer hold). To see how far an intended change moved
the grasps, save them before and after (``--save-grasps before.npz``, in a checkout of
each tree) and ``--compare before.npz after.npz``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from pathlib import Path
from typing import Any, cast

import numpy as np
import open3d as o3d

from service.core.grasp import GraspBatch
from service.core.params import PlanOptions, ScoreParams
from service.core.results import Plan
from service.core.transform import Transform
from service.pipeline.object_workers import ObjectWorkers
from service.pipeline.run import plan
from service.pipeline.scoring import rotation_distance
from service.runtime.model_slots import default_selection, load_models
from service.scenes import synthetic
from service.serving.rest.schema import plan_to_rest
from service.serving.wire import plan_to_response

GOLDEN = Path(__file__).parent / "data" / "plan_fingerprints.json"
# Top scores of the same tree on machines that round differently: seen up to 8.7e-4 apart.
TOP_SCORE_TOLERANCE = 0.01


def float_signature() -> str:
    """A digest of what CPU-dispatched float kernels return on this machine: float32 and
    float64 GEMMs of the sampler's shapes (OpenBLAS), numpy's SIMD reductions and
    transcendentals, and open3d's normals. Two machines with the same signature give
    the same plans, bit for bit, as far as these kernels go."""
    rng = np.random.default_rng(2026)
    seeds = rng.standard_normal((48, 3)).astype(np.float32)
    points = rng.standard_normal((3, 1500)).astype(np.float32)
    frames = rng.standard_normal((384, 3))
    values = rng.uniform(-1.0, 1.0, 4099)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rng.uniform(0.0, 0.1, (2000, 3))))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=16))
    parts = [
        seeds @ points,
        frames @ points.astype(np.float64),
        np.arccos(values),
        np.arccos(values.astype(np.float32)),
        np.exp(values.astype(np.float32)),
        np.sqrt(np.abs(values.astype(np.float32))),
        np.asarray([values.sum(), values.astype(np.float32).sum(), np.linalg.norm(frames, axis=1).sum()]),
        np.abs(np.asarray(cloud.normals)),
    ]
    return _digest(*(np.ascontiguousarray(part).tobytes() for part in parts))[:16]


def _scenes() -> dict[str, synthetic.SyntheticScene]:
    return {
        "standard_0": synthetic.standard_scene(0),
        "standard_1": synthetic.standard_scene(1),
        "box_on_box": synthetic.box_on_box(),
        "cylinder_leaning_on_box": synthetic.cylinder_leaning_on_box(),
        "two_boxes_touching": synthetic.two_boxes_touching(),
    }


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()


def _plan_bytes(result: Plan) -> bytes:
    """Everything the plan says, timings excluded, as exact bytes."""
    parts: list[bytes] = [result.frame.encode(), np.ascontiguousarray(result.grasps.array, dtype=np.float64).tobytes()]
    parts.append(np.asarray(result.support_plane, dtype=np.float64).tobytes())
    parts.append(np.asarray(result.pick_order, dtype=np.int64).tobytes())
    parts.append(json.dumps(result.counts, sort_keys=True).encode())
    parts.append(json.dumps(result.versions, sort_keys=True).encode())
    for obj in result.objects:
        for field in dataclasses.fields(obj):
            value = getattr(obj, field.name)
            if dataclasses.is_dataclass(value) and not isinstance(value, type):
                value = dataclasses.asdict(value)
            if isinstance(value, dict):
                value = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in value.items()}
                parts.append(json.dumps(value, sort_keys=True, default=repr).encode())
            elif isinstance(value, np.ndarray):
                parts.append(np.asarray(value, dtype=np.float64).tobytes())
            else:
                parts.append(repr(value).encode())
    return b"".join(_digest(p).encode() for p in parts)


def plan_digest(result: Plan) -> str:
    """One digest of everything a plan says (timings excluded): the fingerprints' "plan"."""
    return _digest(_plan_bytes(result))


def _wire_digests(result: Plan) -> tuple[str, str]:
    response = plan_to_response(result)
    response.ClearField("timings_ms")
    rest = plan_to_rest(result)
    rest.pop("timings_ms")
    return _digest(response.SerializeToString(deterministic=True)), _digest(json.dumps(rest, sort_keys=True).encode())


def fingerprints(
    grasp_arrays: dict[str, np.ndarray] | None = None, workers: ObjectWorkers | None = None
) -> dict[str, dict[str, Any]]:
    """case name -> {plan, grpc, rest digests, grasps, top score}; each case's grasp array
    (``GraspBatch.array``) also goes into ``grasp_arrays`` when one is given. ``workers``:
    plan with these helper processes."""
    models = load_models(default_selection())
    out: dict[str, dict[str, Any]] = {}
    for name, scene in _scenes().items():
        rendered = synthetic.render_point_cloud(scene)
        camera = Transform.from_matrix(rendered.T_world_camera)
        cases = {
            "analytic": (PlanOptions(camera_pose=camera, score=ScoreParams(scorer="analytic")), models),
            "default": (PlanOptions(camera_pose=camera), models),  # the server's default scorer: success
            "combined": (PlanOptions(camera_pose=camera, score=ScoreParams(scorer="combined")), models),
            "no_models": (PlanOptions(camera_pose=camera, seed=7), None),
        }
        if not name.startswith("standard"):
            cases.pop("combined")  # the learned scorer is the slow case: once per standard scene is enough
        for case, (options, case_models) in cases.items():
            result = plan(rendered.points_world, options, models=case_models, workers=workers)
            if grasp_arrays is not None:
                grasp_arrays[f"{name}/{case}"] = result.grasps.array
            grpc_digest, rest_digest = _wire_digests(result)
            out[f"{name}/{case}"] = {
                "plan": plan_digest(result),
                "grpc": grpc_digest,
                "rest": rest_digest,
                "grasps": len(result.grasps),
                "objects": len(result.objects),
                "top_score": float(result.grasps.scores[0]) if len(result.grasps) else None,
            }
    return out


def loose_differences(expected: dict[str, dict[str, Any]], actual: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """case -> what differs between two machines' fingerprints beyond the last bit: the
    grasp and object counts, and top scores beyond ``TOP_SCORE_TOLERANCE`` (empty: none)."""
    differences: dict[str, Any] = {}
    for case in sorted(set(expected) | set(actual)):
        if case not in expected or case not in actual:
            differences[case] = "only in one of them"
            continue
        was, now = expected[case], actual[case]
        diff = {key: (was[key], now[key]) for key in ("grasps", "objects") if was[key] != now[key]}
        top_was, top_now = was["top_score"], now["top_score"]
        if (top_was is None) != (top_now is None) or (
            top_was is not None and abs(top_was - top_now) > TOP_SCORE_TOLERANCE
        ):
            diff["top_score"] = (top_was, top_now)
        if diff:
            differences[case] = diff
    return differences


def recorded_for(golden: dict[str, Any], signature: str) -> dict[str, dict[str, Any]] | None:
    """The cases recorded for a machine with ``signature`` (None: no such machine)."""
    if golden["float_signature"] == signature:
        return cast(dict[str, dict[str, Any]], golden["cases"])
    other = golden.get("other_machines", {}).get(signature)
    return None if other is None else cast(dict[str, dict[str, Any]], other)


def compare_grasps(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> str:
    """A markdown table of how far each case's grasps moved between two trees (when a change
    of behaviour is meant, e.g. other float rounding): each grasp after against the nearest
    grasp before on the same object, by position (mm) and rotation (degrees, the jaws'
    symmetry counted), and the top grasp's score."""
    rows = [
        "| case | grasps before / after | within 1 mm, 1 deg | median, max offset (mm) | top score before / after |",
        "|---|---|---|---|---|",
    ]
    for case in sorted(set(before) & set(after)):
        a, b = GraspBatch(before[case]), GraspBatch(after[case])
        offsets, matched = [], 0
        for i in range(len(b)):
            same = np.flatnonzero(a.object_ids == b.object_ids[i])
            if len(same) == 0:
                continue
            distance = np.linalg.norm(a.positions[same] - b.positions[i], axis=1)
            j = same[int(np.argmin(distance))]
            angle = float(np.degrees(rotation_distance(a.rotation_matrices[j], b.rotation_matrices[i][None])[0]))
            offsets.append(1e3 * float(distance.min()))
            matched += int(offsets[-1] <= 1.0 and angle <= 1.0)
        med, top = (np.median(offsets), np.max(offsets)) if offsets else (float("nan"), float("nan"))
        score_a = f"{a.scores[0]:.4f}" if len(a) else "-"
        score_b = f"{b.scores[0]:.4f}" if len(b) else "-"
        rows.append(f"| {case} | {len(a)} / {len(b)} | {matched} | {med:.2f}, {top:.2f} | {score_a} / {score_b} |")
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help=f"write {GOLDEN}, this machine's alone (else print)")
    parser.add_argument(
        "--add-machine",
        action="store_true",
        help=f"add this machine's digests to {GOLDEN} beside the recorded ones "
        "(refused where the plans differ beyond the last bit)",
    )
    parser.add_argument("--save-grasps", type=Path, help="also save each case's grasp array to this .npz")
    parser.add_argument(
        "--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"), help="compare two --save-grasps files and exit"
    )
    args = parser.parse_args(argv)
    if args.compare:
        before, after = (dict(np.load(path)) for path in args.compare)
        sys.stdout.write(compare_grasps(before, after))
        return 0
    arrays: dict[str, np.ndarray] = {}
    prints: dict[str, Any] = {"float_signature": float_signature(), "cases": fingerprints(arrays)}
    if args.save_grasps:
        np.savez(args.save_grasps, **cast(dict[str, Any], arrays))
    if args.add_machine:
        golden = json.loads(GOLDEN.read_text())
        differences = loose_differences(golden["cases"], prints["cases"])
        if differences:
            sys.stderr.write(f"not added: this tree's plans differ from the recorded ones: {json.dumps(differences)}\n")
            return 1
        if prints["float_signature"] != golden["float_signature"]:
            golden.setdefault("other_machines", {})[prints["float_signature"]] = prints["cases"]
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
        return 0
    text = json.dumps(prints, indent=1, sort_keys=True) + "\n"
    if args.write:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
