"""Where Baxter's arms can put the gripper over the cell's table: the measurement behind
the reach limit the simulated Baxter sends graspd (``BAXTER_REACH``).

For grasp positions on a grid over the part of the table scenes use, grasp heights
above the table top, and approach directions tilted ``--tilts`` degrees from straight
down towards eight azimuths (two jaw rolls each), a pose counts as reachable when
either arm's IK (``client.sim.kinematics``, the arm's own seeds) reaches both the
pre-grasp and the grasp within the tolerance the cell plans with
(``ArmHand.REACH_TOL``), with the jaws as given or turned half a turn (the cell tries
both). Collisions and the approach line are left to the cell: this maps the arm's
kinematic reach only.

    python -m client.sim.reach_map --out bench-out/reach-map

writes ``reach_map.json`` (every pose and its outcome) and ``reach_map.md`` (reachable
fraction by tilt and azimuth, and by tilt and position). Azimuth 0 is +x, away from the
robot: an approach tilted that way comes from the robot's side.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from client.sim import assets
from client.sim.kinematics import ARMS, ArmKinematics
from client.sim.simulation import HOME, T_FLIP, ArmHand, CellConfig, T_grasp_pregrasp, T_gripperbase_grasp
from service.core.transform import Transform

AZIMUTHS_DEG = tuple(range(0, 360, 45))


def approach_frame(tilt_deg: float, azimuth_deg: float, roll_deg: float) -> np.ndarray:
    """(3, 3) grasp rotation (columns approach, closing, z): the approach ``tilt_deg`` from
    straight down towards ``azimuth_deg`` (from +x about z), the closing axis turned
    ``roll_deg`` about it from the horizontal."""
    tilt, azimuth, roll = np.radians([tilt_deg, azimuth_deg, roll_deg])
    approach = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])
    horizontal = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])  # perpendicular to the approach
    other = np.cross(approach, horizontal)
    closing = np.cos(roll) * horizontal + np.sin(roll) * other
    return np.column_stack([approach, closing, np.cross(approach, closing)])


def seeds(arm: str) -> list[np.ndarray]:
    """The cell's IK seeds less the arm's current joints (the arm is parked at home here)."""
    mirror = 1.0 if arm == "left" else -1.0
    return [
        np.asarray(q, float)
        for q in (
            HOME[arm],
            (0.0, -0.5, 0.0, 1.2, 0.0, 0.9, 0.0),
            (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, 2.5),
            (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, -2.5),
        )
    ]


def reachable(kinematics: ArmKinematics, T_world_grasp: Transform) -> bool:
    to_base = T_gripperbase_grasp.inverse()
    for T_candidate in (T_world_grasp, T_world_grasp * T_FLIP):
        for arm in ARMS:
            pregrasp = kinematics.solve(arm, (T_candidate * T_grasp_pregrasp) * to_base, seeds(arm))
            if not pregrasp.converged(ArmHand.REACH_TOL):
                continue
            grasp = kinematics.solve(arm, T_candidate * to_base, [pregrasp.q])
            if grasp.converged(ArmHand.REACH_TOL):
                return True
    return False


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m client.sim.reach_map", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("bench-out/reach-map"))
    parser.add_argument("--tilts", type=float, nargs="+", default=[0, 15, 30, 45, 60, 75, 90], help="degrees")
    parser.add_argument("--heights", type=float, nargs="+", default=[0.02, 0.08], help="grasp z above the table, m")
    parser.add_argument("--grid", type=int, default=5, help="positions per side of the scene square")
    parser.add_argument("--half-size", type=float, default=0.15, help="m: the square's half side about the centre")
    args = parser.parse_args(argv)

    config = CellConfig()
    kinematics = ArmKinematics(assets.baxter_urdf(config.cache_dir))
    offsets = np.linspace(-args.half_size, args.half_size, args.grid)
    positions = [
        np.array([config.table_center_xy[0] + dx, config.table_center_xy[1] + dy, config.table_top_z + h])
        for dx in offsets
        for dy in offsets
        for h in args.heights
    ]
    directions = [(0.0, 0.0)] if 0 in args.tilts else []
    directions += [(t, a) for t in args.tilts if t > 0 for a in AZIMUTHS_DEG]
    rows = []
    start = time.perf_counter()
    with tqdm(total=len(positions) * len(directions) * 2, desc="reach map", unit="pose") as bar:
        for tilt, azimuth in directions:
            for position in positions:
                for roll in (0.0, 90.0):
                    T = Transform.from_matrix(
                        np.block([[approach_frame(tilt, azimuth, roll), position[:, None]], [0, 0, 0, 1]])
                    )
                    rows.append(
                        {
                            "tilt_deg": tilt,
                            "azimuth_deg": azimuth,
                            "roll_deg": roll,
                            "position": position.round(4).tolist(),
                            "reachable": reachable(kinematics, T),
                        }
                    )
                    bar.update()
    kinematics.close()
    seconds = time.perf_counter() - start

    def fraction(selected: list[dict]) -> str:
        ok = sum(r["reachable"] for r in selected)
        return f"{100 * ok / len(selected):.0f}% ({ok}/{len(selected)})" if selected else "-"

    lines = [
        "# Baxter's kinematic reach over the table",
        "",
        f"`python -m client.sim.reach_map`: {len(rows)} poses in {seconds:.0f} s; grasp positions on a "
        f"{args.grid} x {args.grid} grid, +-{args.half_size} m about the table centre {list(config.table_center_xy)}, "
        f"heights {args.heights} m above the top; two jaw rolls each; reachable = either arm reaches pre-grasp "
        "and grasp within 1 mm / 0.5 deg, jaws as given or turned half a turn. Azimuth 0 = +x (away from the robot).",
        "",
        "| tilt from down (deg) | " + " | ".join(f"az {a}" for a in AZIMUTHS_DEG) + " | all |",
        "|---:|" + "---:|" * (len(AZIMUTHS_DEG) + 1),
    ]
    for tilt in args.tilts:
        mine = [r for r in rows if r["tilt_deg"] == tilt]
        cells = [fraction([r for r in mine if r["azimuth_deg"] == a]) for a in AZIMUTHS_DEG] if tilt > 0 else ["-"] * 8
        lines.append(f"| {tilt:g} | " + " | ".join(cells) + f" | {fraction(mine)} |")
    lines += ["", "By position (x, y offsets from the centre, all heights, tilt <= 45 deg):", ""]
    lines += ["| dx \\ dy | " + " | ".join(f"{d:+.3f}" for d in offsets) + " |", "|---:|" + "---:|" * len(offsets)]
    for dx in offsets:
        cells = []
        for dy in offsets:
            x, y = config.table_center_xy[0] + dx, config.table_center_xy[1] + dy
            mine = [
                r
                for r in rows
                if abs(r["position"][0] - x) < 1e-3 and abs(r["position"][1] - y) < 1e-3 and r["tilt_deg"] <= 45
            ]
            cells.append(fraction(mine))
        lines.append(f"| {dx:+.3f} | " + " | ".join(cells) + " |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "reach_map.json").write_text(json.dumps({"seconds": seconds, "poses": rows}, indent=1))
    (args.out / "reach_map.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
