"""``graspd plan CLOUD_FILE``: ask a running graspd for grasps and print them ranked.

The cloud file is .npy / .npz / .ply / .pcd / .xyz / .txt / .csv (``client.planning``).
The server is ``--server`` (``host:port`` for gRPC, ``http://host:port`` for REST;
default ``$GRASPD_SERVER`` or ``127.0.0.1:50051``), or ``--local`` starts one on
loopback for this call. Prints a table (rich) of the ranked grasps, in the
cloud's frame, metres; ``--json PATH`` also saves the whole PlanResponse.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from client.graspd_client import PlanError
from client.planning import PlanningClient


def grasp_table(response: dict[str, Any], top: int | None = None):

    frame = response.get("frame", "base")
    table = Table(
        title=f"{len(response.get('grasps', []))} grasps, {len(response.get('objects', []))} objects (frame {frame!r}, m)"
    )
    for column, justify in (("#", "right"), ("object", "right"), ("score", "right"), ("class", "right"), ("mu_min", "right"),
                            ("width mm", "right"), ("position x y z", "left"), ("approach", "left"), ("closing", "left")):  # fmt: skip
        table.add_column(column, justify=justify)

    def vec(v: dict[str, float] | None, digits: int = 3) -> str:
        v = v or {}
        return " ".join(f"{v.get(k, 0.0):+.{digits}f}" for k in "xyz")

    for rank, grasp in enumerate(response.get("grasps", [])[: top or None]):
        table.add_row(
            str(rank), str(grasp.get("object_id", "")), f"{grasp.get('score', 0.0):.3f}", str(grasp.get("quality_class", 0)),
            f"{grasp.get('mu_min', 0.0):.1f}", f"{1e3 * grasp.get('width', 0.0):.1f}",
            vec(grasp.get("position")), vec(grasp.get("approach"), 2), vec(grasp.get("closing"), 2),
        )  # fmt: skip
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="graspd plan", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("cloud", type=Path, help="point cloud file (.npy .npz .ply .pcd .xyz .txt .csv), metres")
    parser.add_argument(
        "--server",
        default=os.environ.get("GRASPD_SERVER", "127.0.0.1:50051"),
        help="host:port (gRPC) or http://host:port (REST)",
    )
    parser.add_argument("--local", action="store_true", help="start a graspd on loopback for this call instead")
    parser.add_argument(
        "--options", default=None, help="PlanOptions as JSON, e.g. '{\"max_grasps\": 10}' (or @file.json)"
    )
    parser.add_argument("--frame", default=None, help="name of the cloud's frame (default: base)")
    parser.add_argument(
        "--camera-pose", default=None, help='T_frame_camera as JSON: {"position": [x,y,z], "orientation": [x,y,z,w]}'
    )
    parser.add_argument("--top", type=int, default=20, help="rows to print (0: all)")
    parser.add_argument("--json", type=Path, default=None, help="also save the PlanResponse here as JSON")
    parser.add_argument("--timeout", type=float, default=30.0, help="per call, seconds")
    parser.add_argument(
        "--retries", type=int, default=3, help="retries on UNAVAILABLE / DEADLINE_EXCEEDED / connection errors"
    )
    args = parser.parse_args(argv)

    console = Console()

    def parse_json(text: str | None) -> Any:
        if text is None:
            return None
        return json.loads(Path(text[1:]).read_text() if text.startswith("@") else text)

    try:
        options, camera_pose = parse_json(args.options), parse_json(args.camera_pose)
    except (ValueError, OSError) as exc:
        console.print(f"[red]--options / --camera-pose: {exc}[/red]")
        return 2
    if not args.cloud.exists():
        console.print(f"[red]{args.cloud}: no such file[/red]")
        return 2

    def run(target: str) -> dict[str, Any]:
        with PlanningClient(target, timeout=args.timeout, retries=args.retries) as client:
            return client.plan(args.cloud, options, frame=args.frame, camera_pose=camera_pose)

    try:
        if args.local:
            from client.local_server import LocalServer

            with (
                tempfile.TemporaryDirectory() as tmp,
                LocalServer(Path(tmp) / "serve.log", extra_args=["--log-level", "warning"]) as server,
            ):
                response = run(server.grpc_target)
        else:
            response = run(args.server)
    except PlanError as exc:
        console.print(f"[red]{exc}[/red]")
        return 1
    except ValueError as exc:
        console.print(f"[red]{exc}[/red]")
        return 2
    console.print(grasp_table(response, args.top))
    total = response.get("timings_ms", {}).get("total")
    if total is not None:
        console.print(f"service time {total:.1f} ms")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(response, indent=2))
        console.print(f"saved {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
