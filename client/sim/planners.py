"""Planner callables for the simulated benchmark.

A planner is any ``Callable[[Observation, np.random.Generator], PlannerResult]``:
it gets the cell's observation (world = base frame points, the camera pose) and the
round's seeded RNG and returns the grasp to execute (or none). The benchmark only
calls planners, so the service's ranking, a random valid candidate and, later, a
learned scorer swap without edits (``PLANNERS`` names the built-in ones).

``ServicePlanner`` sends the cloud to graspd (gRPC or REST, ``client.planning``)
with ``frame="base"`` and ``camera_pose = T_base_camera``, cropped client-side to
the table's workspace and thinned to ``max_points`` (voxel grids of 3, 4, then 5 mm
first, a random subset only after that: the service voxel-downsamples at 5 mm
anyway, so the grids lose little it would keep).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from client.sim.simulation import Observation
from service.transform import Transform


@dataclass(frozen=True)
class PlannedGrasp:
    """One grasp of the plan, in the world (= base) frame; ``T_world_grasp`` is graspd's
    grasp frame (x approach, y closing, origin between the fingertips)."""

    T_world_grasp: Transform
    width: float
    score: float
    quality_class: int
    object_id: int
    rank: int

    @classmethod
    def from_wire(cls, grasp: dict[str, Any], rank: int) -> PlannedGrasp:
        position, orientation = grasp["position"], grasp["orientation"]
        T = Transform.from_quat_xyzw(
            np.array([orientation.get(k, 0.0) for k in "xyzw"]), np.array([position.get(k, 0.0) for k in "xyz"])
        )
        return cls(T, float(grasp.get("width", 0.0)), float(grasp.get("score", 0.0)), int(grasp.get("quality_class", 0)), int(grasp.get("object_id", -1)), rank)


@dataclass
class PlannerResult:
    grasp: PlannedGrasp | None
    candidates: int = 0  # grasps the service returned
    objects: int = 0  # objects it segmented
    plan_ms: float = 0.0  # round trip, as the robot sees it
    service_ms: float = 0.0  # the service's own "total"
    points_sent: int = 0
    error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


Planner = Callable[[Observation, np.random.Generator], PlannerResult]


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the first) per ``voxel``-sized cell; order kept."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


class ServicePlanner:
    """graspd's plan; ``choose="best"`` takes its top-ranked grasp, ``"random"`` one of
    its valid candidates uniformly with the round's RNG."""

    def __init__(
        self,
        client,
        *,
        choose: Literal["best", "random"] = "best",
        options: dict[str, Any] | None = None,
        workspace: tuple[np.ndarray, np.ndarray] | None = None,
        max_points: int = 100_000,
    ) -> None:
        self.client = client
        self.choose = choose
        self.options = dict(options or {})
        self.workspace = workspace
        self.max_points = int(max_points)

    def prepare(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.workspace is not None:
            lower, upper = self.workspace
            points = points[np.all((points >= lower) & (points <= upper), axis=1)]
        for voxel in (0.003, 0.004, 0.005):  # the service keeps one point per 5 mm voxel anyway
            if len(points) > self.max_points:
                points = voxel_downsample(points, voxel)
        if len(points) > self.max_points:
            points = points[np.sort(rng.choice(len(points), self.max_points, replace=False))]
        return points

    def __call__(self, observation: Observation, rng: np.random.Generator) -> PlannerResult:
        from client.graspd_client import PlanError, pose_from_transform

        points = self.prepare(observation.points, rng)
        options = dict(self.options, seed=int(rng.integers(0, 2**31 - 1)))
        start = time.perf_counter()
        try:
            response = self.client.plan(points, options, frame="base", camera_pose=pose_from_transform(observation.T_world_camera))
        except PlanError as exc:
            return PlannerResult(None, plan_ms=(time.perf_counter() - start) * 1e3, points_sent=len(points), error=str(exc))
        plan_ms = (time.perf_counter() - start) * 1e3
        grasps = [PlannedGrasp.from_wire(g, rank) for rank, g in enumerate(response.get("grasps", []))]
        chosen = None
        if grasps:
            chosen = grasps[0] if self.choose == "best" else grasps[int(rng.integers(len(grasps)))]
        return PlannerResult(
            chosen, candidates=len(grasps), objects=len(response.get("objects", [])), plan_ms=plan_ms,
            service_ms=float(response.get("timings_ms", {}).get("total", 0.0)), points_sent=len(points),
        )  # fmt: skip


# name -> (description, factory(client, workspace, max_points))
PLANNERS: dict[str, tuple[str, Callable[..., Planner]]] = {
    "default": (
        "graspd's ranking (analytic scorer: force closure + GraphGrasp metrics), best grasp",
        lambda client, **kw: ServicePlanner(client, choose="best", **kw),
    ),
    # Issue 4: the same best-grasp choice under each scorer (a request option).
    "analytic": (
        "graspd's best grasp by the analytic scorer (force closure on the observed normals + GraphGrasp metrics)",
        lambda client, **kw: ServicePlanner(client, choose="best", options={"scorer": "analytic"}, **kw),
    ),
    "learned": (
        "graspd's best grasp by the learned scorer (PointNet grasp-quality network's expected class)",
        lambda client, **kw: ServicePlanner(client, choose="best", options={"scorer": "learned"}, **kw),
    ),
    "combined": (
        "graspd's best grasp by the combined scorer (the network's expected quality in place of S_F)",
        lambda client, **kw: ServicePlanner(client, choose="best", options={"scorer": "combined"}, **kw),
    ),
    "random": (
        "a random valid candidate of graspd's (max_grasps 50), the round's RNG",
        lambda client, **kw: ServicePlanner(client, choose="random", options={"max_grasps": 50, "grasps_per_object": 50}, **kw),
    ),
}
