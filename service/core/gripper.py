"""Parallel-jaw gripper geometry, in the grasp frame.

Grasp frame (the whole service's convention, stated in proto/graspd/v1/graspd.proto):
x = approach (from the palm towards the object),
y = closing direction (finger 1 on -y, finger 2 on +y), z = x × y, origin at the
centre between the fingertips. Each finger is a box whose inner face sits at
y = ±width/2 and which reaches from the fingertips (x = 0) back to the palm
(x = -finger_length); the palm is a box behind that. All lengths in metres.

The Baxter electric gripper preset is read off the ``baxter_description`` URDF
that the PyPI package ``example-robot-data`` ships (extended-narrow fingers with
paddle tips, the left hand). ``baxter_geometry_from_urdf`` derives it and a test
checks the constants below against it, so the serving image does not need the
414 MB robot-data package at run time.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.core.errors import InvalidArgument


@dataclass(frozen=True)
class GripperGeometry:
    name: str
    min_width: float  # inner-face separation when fully closed
    max_width: float  # inner-face separation when fully open
    finger_length: float  # fingertip to palm face, along approach
    finger_thickness: float  # along the closing axis
    finger_breadth: float  # along z (the pad width)
    pad_length: float  # contact pad length along approach, from the fingertips back
    palm_depth: float  # along approach, behind the fingers
    palm_span: float  # along the closing axis
    palm_breadth: float  # along z

    def validate(self, field: str = "gripper") -> None:
        values = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "name"}
        for key, value in values.items():
            if not np.isfinite(value) or value <= 0 or value > 1.0:
                raise InvalidArgument(f"{field}.{key}", f"must be in (0, 1.0] m, got {value}")
        if self.pad_length > self.finger_length:
            raise InvalidArgument(
                f"{field}.pad_length", f"must be <= finger_length ({self.finger_length}), got {self.pad_length}"
            )
        if self.min_width >= self.max_width:
            raise InvalidArgument(f"{field}.min_width", f"must be < max_width ({self.max_width}), got {self.min_width}")

    def collision_boxes(self, width: float) -> np.ndarray:
        """Axis-aligned boxes in the grasp frame at opening ``width``: (3, 2, 3) = [box][min|max][xyz].

        Order: finger on -y, finger on +y, palm.
        """
        half_w, t, b = width / 2.0, self.finger_thickness, self.finger_breadth / 2.0
        finger_x = (-self.finger_length, 0.0)
        palm_x = (-self.finger_length - self.palm_depth, -self.finger_length)
        return np.array(
            [
                [[finger_x[0], -half_w - t, -b], [finger_x[1], -half_w, b]],
                [[finger_x[0], half_w, -b], [finger_x[1], half_w + t, b]],
                [
                    [palm_x[0], -self.palm_span / 2, -self.palm_breadth / 2],
                    [palm_x[1], self.palm_span / 2, self.palm_breadth / 2],
                ],
            ]
        )


# Values printed by `baxter_geometry_from_urdf()` on example-robot-data 6.0.0
# (tests/test_gripper.py keeps them in step with the URDF).
BAXTER_ELECTRIC = GripperGeometry(
    name="baxter_electric",
    min_width=0.016,
    max_width=0.057666,
    finger_length=0.10885,
    finger_thickness=0.0145,
    finger_breadth=0.042,
    pad_length=0.037,
    palm_depth=0.058,
    palm_span=0.1,
    palm_breadth=0.058,
)

PRESETS: dict[str, GripperGeometry] = {BAXTER_ELECTRIC.name: BAXTER_ELECTRIC}
DEFAULT_GRIPPER = BAXTER_ELECTRIC.name


def gripper_preset(name: str) -> GripperGeometry:
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidArgument("gripper.preset", f"unknown gripper {name!r}; known: {sorted(PRESETS)}") from None


def _floats(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _attribute(element: ET.Element, path: str, name: str) -> str:
    """``element``'s child at ``path``, attribute ``name``; a URDF without it is not Baxter's."""
    child = element.find(path)
    value = None if child is None else child.get(name)
    if value is None:
        raise ValueError(f"URDF element {element.get('name')!r} has no {path}/@{name}")
    return value


def baxter_geometry_from_urdf(urdf_path: Path, side: str = "l") -> GripperGeometry:
    """Derive the electric gripper's geometry from Baxter's URDF collision boxes.

    In the URDF the gripper base frame has z = approach and y = closing. The left
    finger joint sits at y = -0.0015 (+q, q in [0, upper]); its paddle-tip box
    gives the inner (contact) face, its shaft box the outer face; the palm is the
    base link's collision cylinder (radius r, length L along y), boxed as 2r x L.
    """
    root = ET.parse(urdf_path).getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    base = "left_gripper_base_link" if side == "l" else "right_gripper_base_link"

    finger_joint = joints[f"{side}_gripper_l_finger_joint"]
    joint_xyz = _floats(_attribute(finger_joint, "origin", "xyz"))
    upper = float(_attribute(finger_joint, "limit", "upper"))
    tip_joint_xyz = _floats(_attribute(joints[f"{side}_gripper_l_finger_tip_joint"], "origin", "xyz"))

    def box(link_name: str, index: int = 0) -> tuple[np.ndarray, np.ndarray]:
        collision = links[link_name].findall("collision")[index]
        return _floats(_attribute(collision, "origin", "xyz")), _floats(_attribute(collision, "geometry/box", "size"))

    shaft_xyz, shaft_size = box(f"{side}_gripper_l_finger", 0)
    pad_xyz, pad_size = box(f"{side}_gripper_l_finger_tip", 0)
    # Inner face of the pad, in the gripper base frame, when closed (q = 0).
    pad_center_y = joint_xyz[1] + tip_joint_xyz[1] + pad_xyz[1]
    inner_closed = pad_center_y - pad_size[1] / 2
    outer = joint_xyz[1] + shaft_xyz[1] + shaft_size[1] / 2
    shaft_tip_z = joint_xyz[2] + shaft_xyz[2] + shaft_size[2] / 2
    pad_tip_z = joint_xyz[2] + tip_joint_xyz[2] + pad_xyz[2] + pad_size[2] / 2
    fingertip_z = max(shaft_tip_z, pad_tip_z)

    radius = float(_attribute(links[base], "collision/geometry/cylinder", "radius"))
    length = float(_attribute(links[base], "collision/geometry/cylinder", "length"))
    palm_face_z = radius  # the cylinder lies along y, centred on the base origin
    return GripperGeometry(
        name="baxter_electric",
        min_width=float(round(2 * inner_closed, 6)),
        max_width=float(round(2 * (inner_closed + upper), 6)),
        finger_length=float(round(fingertip_z - palm_face_z, 6)),
        finger_thickness=float(round(outer - inner_closed, 6)),
        finger_breadth=float(round(float(pad_size[0]), 6)),
        pad_length=float(round(float(pad_size[2]), 6)),
        palm_depth=float(round(2 * radius, 6)),
        palm_span=float(round(length, 6)),
        palm_breadth=float(round(2 * radius, 6)),
    )
