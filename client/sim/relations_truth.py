"""Ground-truth relations between simulated objects, from PyBullet contacts and poses.

For an ordered pair of object bodies (A, B) the relation is one of
``service.pipeline.relations.RELATION_CLASSES`` (UD = A supports B, DU = B supports A,
LS = A leans against B, SL = B leans against A, NR = none), decided on the
settled scene:

1. Contact: ``getContactPoints(A, B)``, keeping the points with penetration
   (contact distance) of at most ``CONTACT_DISTANCE`` (1 mm). No contact, or a
   total normal force below ``MIN_FORCE`` (1 mN: touching without bearing any
   load, e.g. two boxes grazing side by side) -> NR.
2. Direction: the contact normal ``contactNormalOnB`` (it points from B
   towards A), averaged with the normal forces as weights (by count when every
   force is 0). Within ``VERTICAL_DEG`` (30 deg) of vertical the contact is a
   support: normal pointing down (A is under B) -> UD, up -> DU.
3. Otherwise the contact is sideways or oblique: the more tilted body leans on
   the other (LS when A is the more tilted, else SL), provided it is tilted by
   at least ``LEAN_TILT_DEG`` (8 deg) out of any resting pose; two upright
   objects pressing side to side -> NR (neither would fall without the other).

Tilt out of a resting pose (``body_tilt``): a box, the smallest angle between
any of its axes and the vertical (0 on any face); a cylinder, the angle of its
axis to the vertical or to the horizontal, whichever is smaller (0 standing or
lying); a pyramid, the angle of its axis to the vertical; other bodies: 0 (no
known resting pose; the relation datasets use procedural shapes only).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from client.sim.assets import ObjectSpec
from service.pipeline.relations import RELATION_CLASSES, SWAPPED

CONTACT_DISTANCE = 0.001  # m, contact points deeper than -this or closer than this count
MIN_FORCE = 1e-3  # N
VERTICAL_DEG = 30.0
LEAN_TILT_DEG = 8.0


def body_tilt(p, body: int, spec: ObjectSpec | None) -> float:
    """Tilt out of the nearest resting pose, radians (see the module docstring)."""
    _, quat = p.getBasePositionAndOrientation(body)
    axes = Rotation.from_quat(quat).as_matrix()  # columns: body x, y, z in the world
    to_vertical = np.arccos(np.clip(np.abs(axes[2]), 0.0, 1.0))  # per axis, 0..pi/2
    kind = spec.kind if spec is not None else "other"
    if kind == "box":
        return float(to_vertical.min())
    if kind == "cylinder":
        return float(min(to_vertical[2], np.pi / 2 - to_vertical[2]))
    if kind == "pyramid":
        return float(to_vertical[2])
    return 0.0


def pair_relation(p, a: int, b: int, spec_a: ObjectSpec | None, spec_b: ObjectSpec | None) -> str:
    """The relation of the ordered pair (a, b), one of ``RELATION_CLASSES``."""
    contacts = [c for c in p.getContactPoints(a, b) if c[8] <= CONTACT_DISTANCE]
    if not contacts:
        return "NR"
    forces = np.array([c[9] for c in contacts], dtype=np.float64)
    if forces.sum() < MIN_FORCE:
        return "NR"
    normals = np.array([c[7] for c in contacts], dtype=np.float64)  # on B, pointing B -> A
    weights = forces if forces.sum() > 0 else np.ones(len(forces))
    n = (normals * weights[:, None]).sum(axis=0)
    n /= max(np.linalg.norm(n), 1e-12)
    if abs(n[2]) >= np.cos(np.radians(VERTICAL_DEG)):
        return "UD" if n[2] < 0 else "DU"
    tilt_a, tilt_b = body_tilt(p, a, spec_a), body_tilt(p, b, spec_b)
    if max(tilt_a, tilt_b) < np.radians(LEAN_TILT_DEG):
        return "NR"
    return "LS" if tilt_a > tilt_b else "SL"


def scene_relations(p, bodies: Sequence[int], specs: Sequence[ObjectSpec | None]) -> dict[tuple[int, int], str]:
    """Relation of every ordered pair (a, b), a != b, of ``bodies`` (a settled scene;
    call ``performCollisionDetection`` first if the contacts may be stale)."""
    spec_of = dict(zip(bodies, specs))
    out: dict[tuple[int, int], str] = {}
    for i, a in enumerate(bodies):
        for b in bodies[i + 1 :]:
            kind = pair_relation(p, a, b, spec_of[a], spec_of[b])
            out[(a, b)] = kind
            out[(b, a)] = RELATION_CLASSES[SWAPPED[RELATION_CLASSES.index(kind)]]
    return out
