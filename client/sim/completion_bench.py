"""``graspd bench completion``: the inferred hidden sides against the object's true surface.

    nice -n 10 .venv/bin/python -m client.sim.completion_bench --objects-per-family 12 \
        --out bench-out/completion

One camera sees one side of an object; the service infers the rest
(``service.pipeline.completion``: vertical walls along the top-view footprint), and the
sampler, the force-closure test and the success features all read those inferred
points and normals as if measured. This bench measures how far they are from the
object's real surface, by family: one view (``reset_scene(scene)`` with the object,
``observe``) per object, the service's own segmentation and completion in-process on
it (``ground_truth.segment_observation``, ``run.complete_scene``), and the object's
full mesh where PyBullet has it (``BaxterCell.link_pose``), in the table frame.

Reported per family, over the inferred points of every view pooled:

- their distance to the true surface (median, and the share within ``NEAR`` of it),
  and on which side: the share more than ``NEAR`` outside the solid (the walls stand off
  the surface: an outer bound) and inside it (they cut into it: a jaw placed there
  would hit the object);
- the angle between each inferred point's normal and the true surface's normal at the
  closest point, or the smallest to any face within ``NEAR`` of it (at an edge the
  closest face may be the other one) (median, and the share over ``NORMAL_OFF_DEG``):
  what the force-closure test reads a contact's friction cone from;
- how much of the hidden surface they cover: of ``SURFACE_SAMPLES`` points on the
  mesh (its face on the support left out: nothing grasps it), those farther than
  ``NEAR`` from every observed point are hidden; the share of those within ``NEAR`` of
  an inferred point.

Writes ``OUT/completion.json`` and ``OUT/completion.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree
from tqdm import tqdm

from client.bench.common import write_report
from client.sim import assets, families
from client.sim.assets import ObjectSpec
from client.sim.ground_truth import match_scene, segment_observation
from client.sim.simulation import BaxterCell, CellConfig
from service.core.arrays import in_box, row_dots
from service.core.params import PlanOptions
from service.pipeline.completion import complete_scene

# m: an inferred point this close to the true surface is on it; the same radius calls a
# mesh point seen (an observed point that close) or covered (an inferred one)
NEAR = 0.003
# degrees: an inferred normal further than this off the surface's moves a contact's
# friction cone by more than the test's friction grid step can absorb at mu ~ 0.5
NORMAL_OFF_DEG = 15.0
SURFACE_SAMPLES = 3000
# mesh samples a point's normal is compared with, within NEAR of it
NORMAL_NEIGHBOURS = 16
SceneKind = Literal["single", "on_base"]
SCENES: tuple[SceneKind, ...] = ("single", "on_base")
# why a view has no result
SKIPS = ("not placed", "off its support", "not in view", "no table found", "in no segment")


@dataclass
class ViewResult:
    """One view's inferred points against the truth (NaN where there are none)."""

    family: str
    name: str
    kind: str  # ObjectSpec.kind: mesh, urdf, or a procedural box, cylinder, pyramid
    observed: int
    inferred: int
    distances: np.ndarray  # (inferred,) m, unsigned
    signed: np.ndarray  # (inferred,) m, + outside the solid (NaN: mesh not closed)
    normal_error_deg: np.ndarray  # (inferred,)
    hidden: int  # mesh samples no observed point is near
    covered: int  # of those, near an inferred point


def _tensor(array: np.ndarray, dtype: o3d.core.Dtype = o3d.core.float32) -> o3d.core.Tensor:
    """A copy of ``array`` as an open3d CPU tensor."""
    return o3d.core.Tensor(np.ascontiguousarray(array), dtype, o3d.core.Device("CPU:0"))


def against_mesh(
    observed: np.ndarray,
    inferred: np.ndarray,
    inferred_normals: np.ndarray,
    mesh: trimesh.Trimesh,
    support_z: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """(distances, signed distances, normal errors in degrees, hidden, covered) of the
    ``inferred`` points (and their normals) against ``mesh``, all in one frame (z up);
    mesh samples below ``support_z`` + ``NEAR`` (its face on the support) are left out."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        _tensor(np.asarray(mesh.vertices, np.float32)), _tensor(np.asarray(mesh.faces, np.uint32), o3d.core.uint32)
    )
    samples, sample_faces = trimesh.sample.sample_surface_even(mesh, SURFACE_SAMPLES, seed=int(rng.integers(2**31 - 1)))
    samples = np.asarray(samples)
    if len(inferred):
        query = _tensor(inferred.astype(np.float32))
        closest = scene.compute_closest_points(query)
        on_surface = closest["points"].numpy().astype(np.float64)
        distances = np.linalg.norm(inferred - on_surface, axis=1)
        cos = row_dots(inferred_normals, mesh.face_normals[closest["primitive_ids"].numpy().astype(np.int64)])
        # At an edge the closest face may be the other one of the two that meet there: the
        # best of the faces within NEAR counts (their samples'), the closest face otherwise.
        near, index = cKDTree(samples).query(inferred, k=NORMAL_NEIGHBOURS, distance_upper_bound=NEAR)
        found = np.isfinite(near)
        sample_normals = mesh.face_normals[np.asarray(sample_faces)[np.minimum(index, len(samples) - 1)]]
        cos_near = np.where(found, np.einsum("nk,njk->nj", inferred_normals, sample_normals), -1.0).max(axis=1)
        normal_error = np.degrees(np.arccos(np.clip(np.maximum(cos, cos_near), -1.0, 1.0)))
        signed = (
            scene.compute_signed_distance(query).numpy().astype(np.float64)
            if mesh.is_watertight
            else np.full(len(inferred), np.nan)
        )
    else:
        distances = signed = normal_error = np.zeros(0)
    samples = samples[samples[:, 2] > support_z + NEAR]
    seen = np.zeros(len(samples), dtype=bool)
    if len(observed):
        seen = cKDTree(observed).query(samples, distance_upper_bound=NEAR)[0] <= NEAR
    hidden = samples[~seen]
    covered = 0
    if len(hidden) and len(inferred):
        covered = int((cKDTree(inferred).query(hidden, distance_upper_bound=NEAR)[0] <= NEAR).sum())
    return distances, signed, normal_error, int(len(hidden)), covered


def view_result(
    cell: BaxterCell, spec: ObjectSpec, scene_kind: SceneKind, seed: int, index: int, use_color: bool = False
) -> ViewResult | str:
    """The object's view: its scene from ``default_rng([seed, index])`` (``index``: its
    place in its family), the camera from ``[.., 1]``, against its mesh; or why there is
    none (``SKIPS``). ``use_color``: segmented with the view's colours."""
    placed = cell.reset_scene(scene_kind, np.random.default_rng([seed, index]), [spec], index=0)
    body = next((o.body for o in placed if o.spec.name == spec.name), None)
    if body is None:
        return "not placed"
    others = [o.body for o in placed if o.body != body]
    if scene_kind == "on_base" and not (others and cell.resting_on(body, others[0])):
        return "off its support"
    observation = cell.observe(np.random.default_rng([seed, index, 1]))
    if not (observation.body_ids[in_box(observation.points, *cell.config.workspace)] == body).any():
        return "not in view"
    try:
        scene = segment_observation(observation, cell.config, seed=seed, use_color=use_color)
    except ValueError:  # no table found, too few points
        return "no table found"
    # the segments mostly of the object's points (on a base, not the base's), matched as the
    # segmentation bench matches them: by each point's nearest observed point's body
    match = match_scene(observation, scene, [body])
    mine = [scene.objects[m.segment] for m in match.segments if m.majority_body == body and m.purity > 0.5]
    if not mine:
        return "in no segment"
    mesh = assets.object_trimesh(spec)
    mesh.apply_transform((scene.T_table_cloud * cell.link_pose(body)).as_matrix())
    support_z = float(mesh.vertices[:, 2].min())
    observed = np.concatenate([o.points for o in mine])
    completed = complete_scene(mine, scene.scene_table, scene.camera_table, PlanOptions().filter.voxel_size)
    inferred = np.concatenate([c.points[len(o.points) :] for c, o in zip(completed, mine, strict=True)])
    inferred_normals = np.concatenate([c.normals[len(o.points) :] for c, o in zip(completed, mine, strict=True)])
    distances, signed, normal_error, hidden, covered = against_mesh(
        observed, inferred, inferred_normals, mesh, support_z, np.random.default_rng([seed, index, 2])
    )
    return ViewResult(
        families.family_of(spec.name),
        spec.name,
        spec.kind,
        len(observed),
        len(inferred),
        distances,
        signed,
        normal_error,
        hidden,
        covered,
    )


def _share(mask: np.ndarray) -> float:
    return float(mask.mean()) if mask.size else float("nan")


def summarize(views: list[ViewResult], by: str = "family") -> dict[str, dict[str, Any]]:
    """Per family (``by="kind"``: per ``ObjectSpec.kind``) and ``all``: the module
    docstring's figures over the pooled points."""
    groups: dict[str, list[ViewResult]] = defaultdict(list)
    for v in views:
        groups[getattr(v, by)].append(v)
    groups["all"] = list(views)
    out: dict[str, dict[str, Any]] = {}
    for family, rows in groups.items():
        d = np.concatenate([r.distances for r in rows]) if rows else np.zeros(0)
        s = np.concatenate([r.signed for r in rows]) if rows else np.zeros(0)
        e = np.concatenate([r.normal_error_deg for r in rows]) if rows else np.zeros(0)
        closed = s[np.isfinite(s)]
        hidden = sum(r.hidden for r in rows)
        out[family] = {
            "views": len(rows),
            "observed_points": sum(r.observed for r in rows),
            "inferred_points": int(d.size),
            "distance_median_mm": float(np.median(d) * 1e3) if d.size else float("nan"),
            "on_surface": _share(d <= NEAR),
            "outside": _share(closed > NEAR),
            "inside": _share(closed < -NEAR),
            "normal_error_median_deg": float(np.median(e)) if e.size else float("nan"),
            "normal_off": _share(e > NORMAL_OFF_DEG),
            "hidden_samples": hidden,
            "hidden_covered": sum(r.covered for r in rows) / hidden if hidden else float("nan"),
        }
    return out


def markdown(report: dict[str, Any]) -> str:
    pct = lambda v: "-" if v != v else f"{100 * v:.1f}%"  # noqa: E731 (NaN-safe percent)
    num = lambda v: "-" if v != v else f"{v:.1f}"  # noqa: E731
    s = report["settings"]
    skipped = "; ".join(
        f"{why} {sum(by_family.values())} ({', '.join(f'{f} {n}' for f, n in by_family.items())})"
        for why, by_family in report["views_skipped"].items()
        if by_family
    )
    lines = [
        "# Hidden-side completion against the true surface",
        "",
        f"{s['scene']} scenes, up to {s['objects_per_family']} objects a family, one view each, seed {s['seed']}, "
        f"segmented {'with colour' if s['rgb'] else 'by geometry alone'}, "
        f"{s['machine']}. Inferred points pooled over the views: within {1000 * NEAR:.0f} mm of the surface, "
        f"more than {1000 * NEAR:.0f} mm outside or inside the solid (closed meshes only), their normals' angle to "
        f"the surface's (median; share over {NORMAL_OFF_DEG:.0f} deg), and the share of the hidden surface "
        f"(mesh samples no observed point is within {1000 * NEAR:.0f} mm of) they come within "
        f"{1000 * NEAR:.0f} mm of. Views without a result: {skipped or 'none'}.",
        "",
    ]
    columns = (
        "views | observed / inferred points | distance median mm | on surface | outside | inside "
        "| normal error median deg | normals off | hidden covered |"
    )
    for table, title in (("families", "family"), ("kinds", "kind")):
        if table == "kinds":
            lines += [
                "",
                "The same by the objects' kind (`ObjectSpec.kind`: meshes, URDFs, the procedural shapes):",
                "",
            ]
        lines += [f"| {title} | {columns}", "|---|" + "---:|" * 9]
        for group, r in report[table].items():
            lines.append(
                f"| {group} | {r['views']} | {r['observed_points']} / {r['inferred_points']} | "
                f"{num(r['distance_median_mm'])} | {pct(r['on_surface'])} | {pct(r['outside'])} | {pct(r['inside'])} | "
                f"{num(r['normal_error_median_deg'])} | {pct(r['normal_off'])} | {pct(r['hidden_covered'])} |"
            )
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> dict[str, Any]:
    names = families.parse_families(args.families)
    # (object, its place in its family): a family's views do not move with the families before it
    specs = [
        (spec, i)
        for family in names
        for i, spec in enumerate(families.family_objects((family,))[: args.objects_per_family])
    ]
    views: list[ViewResult] = []
    skipped: dict[str, dict[str, int]] = {why: {} for why in SKIPS}  # why -> family -> views
    with BaxterCell(CellConfig(depth_noise_std=args.depth_noise), ()) as cell:
        for spec, index in tqdm(specs, desc="completion", unit="object", disable=args.quiet):
            result = view_result(cell, spec, args.scene, args.seed, index, args.rgb)
            if isinstance(result, str):
                family = families.family_of(spec.name)
                skipped[result][family] = skipped[result].get(family, 0) + 1
            else:
                views.append(result)
    report = {
        "settings": {
            "scene": args.scene,
            "families": list(names),
            "objects_per_family": args.objects_per_family,
            "seed": args.seed,
            "depth_noise": args.depth_noise,
            "rgb": args.rgb,
            "machine": f"{platform.machine()} cpus={os.cpu_count()}",
        },
        "views_skipped": skipped,
        "families": summarize(views),
        "kinds": summarize(views, by="kind"),
        "views": [
            {
                "family": v.family,
                "object": v.name,
                "kind": v.kind,
                "observed": v.observed,
                "inferred": v.inferred,
                "distance_median_mm": float(np.median(v.distances) * 1e3) if v.inferred else None,
                "normal_error_median_deg": float(np.median(v.normal_error_deg)) if v.inferred else None,
                "hidden": v.hidden,
                "covered": v.covered,
            }
            for v in views
        ],
    }
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="graspd bench completion", description=__doc__.split("\n\n")[0])
    parser.add_argument("--families", default=",".join(families.FAMILIES), help="comma-separated, or train / held_out")
    parser.add_argument("--objects-per-family", type=int, default=12)
    parser.add_argument("--scene", choices=SCENES, default="single")
    parser.add_argument(
        "--rgb",
        action="store_true",
        help="segment with the view's colours (the on-base trials and the stacked bench's --rgb do: "
        "by geometry alone a top and its base are often one segment)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--depth-noise", type=float, default=CellConfig().depth_noise_std, help="m, the camera's")
    parser.add_argument("--out", type=Path, default=Path("bench-out/completion"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    report = run(args)
    write_report(args.out, "completion", report, markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
