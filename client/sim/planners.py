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
anyway, so the grids lose little it would keep). The client it is given carries
the server's credentials (``PlanningClient(target, api_key=..., tls_ca=...)``); a
plan refused for them (``UNAUTHENTICATED``, ``PERMISSION_DENIED``) is raised, not
recorded as the round's error, since every later plan would be refused alike.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from client.graspd_client import PlanError, pose_from_transform
from client.sim.simulation import Observation
from service.core.transform import Transform
from service.serving.formats import vec3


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
        return cls(
            T,
            float(grasp.get("width", 0.0)),
            float(grasp.get("score", 0.0)),
            int(grasp.get("quality_class", 0)),
            int(grasp.get("object_id", -1)),
            rank,
        )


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
    # the plan's other grasps in the order to try them when ``grasp`` cannot be executed (``fallback_order``)
    fallbacks: list[PlannedGrasp] = field(default_factory=list)
    holding: frozenset[int] = frozenset()  # the plan's objects that hold another up (``holding_up``)


Planner = Callable[[Observation, np.random.Generator], PlannerResult]

# Refusals of the caller, not of the plan: the same for every request of the benchmark.
CREDENTIAL_CODES = frozenset({"UNAUTHENTICATED", "PERMISSION_DENIED"})


class PlanClient(Protocol):
    """What a planner needs of a client: ``client.planning.PlanningClient.plan``'s call."""

    def plan(
        self,
        cloud: Any,
        options: dict[str, Any] | None = None,
        *,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
    ) -> dict[str, Any]: ...


def first_point_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the first) per ``voxel``-sized cell; order kept.

    Not ``service.pipeline.filtering.voxel_downsample`` (the centroid of each cell):
    this only thins what the robot sends, so every point sent is one the camera saw."""
    return points[first_index_per_voxel(points, voxel)]


def first_index_per_voxel(points: np.ndarray, voxel: float) -> np.ndarray:
    """The indices ``first_point_per_voxel`` keeps, ascending."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


Choice = Literal["best", "random", "ordered", "ordered_safe", "random_object"]
ORDERED: tuple[Choice, ...] = ("ordered", "ordered_safe")  # the choices that follow the pick order


HOLDS_UP = ("supports", "leaned_on_by")  # SceneObject.relations kinds of an object others rest on


def holding_up(objects: Sequence[Mapping[str, Any]]) -> frozenset[int]:
    """The plan's objects that support another or are leaned on (their ``relations``): taking
    one of them first would drop what rests on it."""
    return frozenset(int(o["id"]) for o in objects if any(r.get("kind") in HOLDS_UP for r in o.get("relations", [])))


def choose_grasp(
    grasps: list[PlannedGrasp],
    pick_order: list[int],
    choose: Choice,
    rng: np.random.Generator,
    holding: frozenset[int] = frozenset(),
) -> PlannedGrasp | None:
    """The grasp to execute from a plan's ranked grasps (best first):

    - ``best``: the top-ranked grasp (the highest score overall);
    - ``random``: a uniformly random one (the round's RNG);
    - ``ordered``: the best grasp of the first object in the plan's ``pick_order``
      (stacked-objects paper, Sec. 4.3) that has a grasp and holds nothing up
      (``holding``, from ``holding_up``): where what rests on an object has no grasp,
      the order would reach that object next, and taking it drops what it holds; only
      when every object with a grasp holds something up, the first of them. With no
      pick order (a server without the relation model) the top-ranked grasp;
    - ``ordered_safe``: ``ordered``, but never an object that holds another up: when
      only such objects have grasps, none (the robot stops rather than drop what they hold);
    - ``random_object``: a uniformly random object among those with a grasp, its best grasp.
    """
    if not grasps:
        return None
    if choose == "best":
        return grasps[0]
    if choose == "random":
        return grasps[int(rng.integers(len(grasps)))]
    best_of: dict[int, PlannedGrasp] = {}
    for g in grasps:  # ranked: the first seen is the object's best
        best_of.setdefault(g.object_id, g)
    if choose in ORDERED:
        free = next((best_of[i] for i in pick_order if i in best_of and i not in holding), None)
        if free is not None or (choose == "ordered_safe" and pick_order):
            return free
        return next((best_of[i] for i in pick_order if i in best_of), grasps[0])
    if choose == "random_object":
        objects = sorted(best_of)
        return best_of[objects[int(rng.integers(len(objects)))]]
    raise ValueError(f"unknown choice {choose!r}")


def fallback_order(
    grasps: list[PlannedGrasp],
    chosen: PlannedGrasp,
    pick_order: list[int],
    choose: Choice,
    rng: np.random.Generator,
    holding: frozenset[int] = frozenset(),
) -> list[PlannedGrasp]:
    """The plan's grasps other than ``chosen``, in the order a robot that cannot execute
    ``chosen`` (out of its arm's reach) tries them:

    - ``best``: by rank;
    - ``ordered``: the chosen object's other grasps, then the next objects' in the plan's
      ``pick_order`` (only objects in it: the others are not safe to take now), those
      that hold nothing up (``holding``) first, each by rank; with no pick order, by rank;
    - ``random``: a random order, from a child of the round's RNG (``spawn``: the round's
      own draws are the same as without fallbacks);
    - ``random_object``: the chosen object's other grasps, then the rest, by rank.
    """
    rest = [g for g in grasps if g is not chosen]
    if choose == "random":
        child = rng.spawn(1)[0]
        return [rest[i] for i in child.permutation(len(rest))]
    if choose in ORDERED and pick_order:
        place = {object_id: i for i, object_id in enumerate(pick_order)}
        safe = [g for g in rest if g.object_id in place]
        if choose == "ordered_safe":  # its choice holds nothing up, so neither may its fallbacks
            safe = [g for g in safe if g.object_id not in holding]
        return sorted(
            safe,
            key=lambda g: (g.object_id != chosen.object_id, g.object_id in holding, place[g.object_id], g.rank),
        )
    if choose in (*ORDERED, "random_object"):
        return sorted(rest, key=lambda g: (g.object_id != chosen.object_id, g.rank))
    return rest


# A segment whose centroid is this close to the one a failed attempt was planned on is
# taken for the same object (the robot has no object identity across views but this).
SAME_OBJECT_RADIUS = 0.03  # m


def plan_object(objects: Sequence[Mapping[str, Any]], object_id: int) -> Mapping[str, Any] | None:
    """The response's ``SceneObject`` with id ``object_id`` (None: not in the plan)."""
    return next((o for o in objects if int(o["id"]) == object_id), None)


def segment_centroid(result: PlannerResult, object_id: int) -> np.ndarray | None:
    """The observed centroid of the plan's object ``object_id`` (None: not in the plan)."""
    found = plan_object(result.extra.get("objects", []), object_id)
    return np.array(vec3(found["centroid"])) if found is not None else None


def next_object_after_failure(result: PlannerResult, failed_centroid: np.ndarray | None) -> PlannedGrasp | None:
    """``ordered``: when the plan's choice is the object the last attempt failed on (its segment
    within ``SAME_OBJECT_RADIUS``), the first fallback on another object that holds nothing
    up (``fallback_order``: the next objects in the pick order); None when the choice stands
    (a different object, or no other object safe to take)."""
    if failed_centroid is None or result.grasp is None:
        return None
    chosen = segment_centroid(result, result.grasp.object_id)
    if chosen is None or np.linalg.norm(chosen - failed_centroid) > SAME_OBJECT_RADIUS:
        return None
    return next(
        (g for g in result.fallbacks if g.object_id != result.grasp.object_id and g.object_id not in result.holding),
        None,
    )


class ServicePlanner:
    """graspd's plan, and one of its grasps chosen by ``choose_grasp``."""

    def __init__(
        self,
        client: PlanClient,
        *,
        choose: Choice = "best",
        options: dict[str, Any] | None = None,
        workspace: tuple[np.ndarray, np.ndarray] | None = None,
        max_points: int = 100_000,
        send_rgb: bool = False,
    ) -> None:
        self.client = client
        self.choose = choose
        self.options = dict(options or {})
        self.workspace = workspace
        self.max_points = int(max_points)
        # the view's colours with the points (the segmentation's colour cue); off, the
        # service sees geometry only
        self.send_rgb = send_rgb
        # the server's models, as its last plan named them (the bench's record of what ran)
        self.model_versions: dict[str, str] = {}

    def prepare(self, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The indices of the points to send: inside the workspace, thinned to ``max_points``."""
        keep = np.arange(len(points))
        if self.workspace is not None:
            lower, upper = self.workspace
            keep = keep[np.all((points >= lower) & (points <= upper), axis=1)]
        for voxel in (0.003, 0.004, 0.005):  # the service keeps one point per 5 mm voxel anyway
            if len(keep) > self.max_points:
                keep = keep[first_index_per_voxel(points[keep], voxel)]
        if len(keep) > self.max_points:
            keep = keep[np.sort(rng.choice(len(keep), self.max_points, replace=False))]
        return keep

    def __call__(self, observation: Observation, rng: np.random.Generator) -> PlannerResult:
        keep = self.prepare(observation.points, rng)
        points = observation.points[keep]
        cloud: Any = points
        if self.send_rgb and observation.rgb is not None:
            cloud = (points, observation.rgb[keep])
        options = dict(self.options, seed=int(rng.integers(0, 2**31 - 1)))
        start = time.perf_counter()
        try:
            response = self.client.plan(
                cloud, options, frame="base", camera_pose=pose_from_transform(observation.T_world_camera)
            )
        except PlanError as exc:
            if exc.code in CREDENTIAL_CODES:
                raise
            return PlannerResult(
                None, plan_ms=(time.perf_counter() - start) * 1e3, points_sent=len(points), error=str(exc)
            )
        plan_ms = (time.perf_counter() - start) * 1e3
        self.model_versions = {str(k): str(v) for k, v in response.get("versions", {}).items()}
        grasps = [PlannedGrasp.from_wire(g, rank) for rank, g in enumerate(response.get("grasps", []))]
        pick_order = [int(i) for i in response.get("pick_order", [])]
        holding = holding_up(response.get("objects", []))
        chosen = choose_grasp(grasps, pick_order, self.choose, rng, holding)
        pick = pick_order.index(chosen.object_id) if chosen is not None and chosen.object_id in pick_order else -1
        return PlannerResult(
            chosen,
            fallbacks=fallback_order(grasps, chosen, pick_order, self.choose, rng, holding)
            if chosen is not None
            else [],
            holding=holding,
            candidates=len(grasps),
            objects=len(response.get("objects", [])),
            plan_ms=plan_ms,
            service_ms=float(response.get("timings_ms", {}).get("total", 0.0)),
            points_sent=len(points),
            extra={
                "objects": response.get("objects", []),  # the segments (boxes, relations), for client.sim.falls
                "pick_order": pick_order,
                "pick": pick,
                # the candidates the service checked and scored (its counts), not those it returned
                "candidates_scored": int(response.get("counts", {}).get("candidates", 0)),
                # why objects got no grasps ("WIDER_THAN_OPENING", ...), for rounds that end with none
                "decline_codes": [
                    str(o["decline_code"])
                    for o in response.get("objects", [])
                    if o.get("decline_code", "NOT_DECLINED") != "NOT_DECLINED"
                ]
                + (["ONLY_SUPPORTS_LEFT"] if chosen is None and grasps else []),
            },
        )


# The "proposed" planner's share of seeds placed by the grasp-proposal network.
PROPOSAL_WEIGHT = 0.7

# name -> (description, factory(client, workspace, max_points))
PLANNERS: dict[str, tuple[str, Callable[..., Planner]]] = {
    "default": (
        "graspd's ranking under the server's default scorer (success where its model is loaded), best grasp",
        lambda client, **kw: ServicePlanner(client, choose="best", **kw),
    ),
    # The same best-grasp choice under each scorer (a request option).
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
    "success": (
        "graspd's best grasp by the success scorer (the executed-success model's p_success)",
        lambda client, **kw: ServicePlanner(client, choose="best", options={"scorer": "success"}, **kw),
    ),
    "proposed": (
        "the success scorer's best grasp, with GraphGrasp placing the sampler's seeds "
        f"(sampling.proposal_weight {PROPOSAL_WEIGHT}; needs a server with the proposal model)",
        lambda client, **kw: ServicePlanner(
            client,
            choose="best",
            options={"scorer": "success", "sampling": {"proposal_weight": PROPOSAL_WEIGHT}},
            **kw,
        ),
    ),
    "graph": (
        "the success scorer's best grasp among GraphGrasp's own poses (sampling.candidates graph: no antipodal "
        "search; needs a server with the proposal model)",
        lambda client, **kw: ServicePlanner(
            client, choose="best", options={"scorer": "success", "sampling": {"candidates": "graph"}}, **kw
        ),
    ),
    "random": (
        "a random valid candidate of graspd's analytic ranking (max_grasps 50), the round's RNG",
        # pinned to the analytic pool, so it does not change with the server's models
        lambda client, **kw: ServicePlanner(
            client, choose="random", options={"max_grasps": 50, "grasps_per_object": 50, "scorer": "analytic"}, **kw
        ),
    ),
    # Stacked scenes: the same plan, three ways of picking the object.
    "ordered": (
        "the plan's pick order (security score + support constraints): "
        "best grasp of the first object in it that has one",
        lambda client, **kw: ServicePlanner(client, choose="ordered", options={"max_grasps": 200}, **kw),
    ),
    "ordered_safe": (
        "ordered, but never an object that holds another up: none when only such objects have grasps",
        lambda client, **kw: ServicePlanner(client, choose="ordered_safe", options={"max_grasps": 200}, **kw),
    ),
    "score_first": (
        "the highest-scoring grasp overall, whatever the object (the order ignored)",
        lambda client, **kw: ServicePlanner(client, choose="best", options={"max_grasps": 200}, **kw),
    ),
    "random_order": (
        "a random object (the round's RNG) among those with a grasp, its best grasp",
        lambda client, **kw: ServicePlanner(client, choose="random_object", options={"max_grasps": 200}, **kw),
    ),
}
