"""``graspd plan CLOUD_FILE``: ask a running graspd for grasps and print them ranked.

The cloud file is .npy / .npz / .ply / .pcd / .xyz / .txt / .csv (``client.planning``).
The server is ``--server`` (``host:port`` for gRPC, ``http(s)://host:port`` for REST;
default ``$GRASPD_SERVER`` or ``127.0.0.1:50051``), or ``--local`` starts one on
loopback for this call. A server with API keys or TLS on takes ``--api-key``
(or ``$GRASPD_API_KEY``), ``--tls-ca``, ``--tls-cert`` and ``--tls-key``
(``client.credentials``). Prints a table (rich) of the ranked grasps, in the
cloud's frame, metres; ``--json PATH`` also saves the whole PlanResponse;
``--show PATH`` draws the cloud and the best ``--show-grasps`` grasps as gripper
outlines, coloured by score, from the camera's view and from above, into a PNG
(``client.show``; matplotlib, which comes with the sim extra).

Exit status: 0 planned; 1 the server refused or could not be reached (one line on
stderr says why, and which credential to look at); 2 a bad argument or file.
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

from client import credentials as creds
from client import show
from client.formats import plan_gripper
from client.graspd_client import PlanError
from client.local_server import LocalServer
from client.planning import PlanningClient, load_cloud

PROG = "graspd plan"

# The table's columns: the numbers right-aligned, the vectors left.
NUMBER_COLUMNS = ("#", "object", "score", "p_success", "class", "mu_min", "width mm")
VECTOR_COLUMNS = ("position x y z", "approach", "closing")


def _vec(v: dict[str, float] | None, digits: int = 3) -> str:
    v = v or {}
    return " ".join(f"{v.get(k, 0.0):+.{digits}f}" for k in "xyz")


def grasp_table(response: dict[str, Any], top: int | None = None) -> Table:
    frame = response.get("frame", "base")
    grasps, objects = response.get("grasps", []), response.get("objects", [])
    table = Table(title=f"{len(grasps)} grasps, {len(objects)} objects (frame {frame!r}, m)")
    for column in NUMBER_COLUMNS:
        table.add_column(column, justify="right")
    for column in VECTOR_COLUMNS:
        table.add_column(column, justify="left")
    for rank, grasp in enumerate(grasps[: top or None]):
        table.add_row(
            str(rank),
            str(grasp.get("object_id", "")),
            f"{grasp.get('score', 0.0):.3f}",
            f"{grasp.get('p_success', 0.0):.2f}",
            str(grasp.get("quality_class", 0)),
            f"{grasp.get('mu_min', 0.0):.1f}",
            f"{1e3 * grasp.get('width', 0.0):.1f}",
            _vec(grasp.get("position")),
            _vec(grasp.get("approach"), 2),
            _vec(grasp.get("closing"), 2),
        )
    return table


def declined_lines(response: dict[str, Any]) -> list[str]:
    """One line per object the plan gives no grasp, with the service's reason."""
    return [
        f"object {obj.get('id', 0)}: {obj['declined']}" for obj in response.get("objects", []) if obj.get("declined")
    ]


def _parse_json(text: str | None) -> Any:
    if text is None:
        return None
    return json.loads(Path(text[1:]).read_text() if text.startswith("@") else text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("cloud", type=Path, help="point cloud file (.npy .npz .ply .pcd .xyz .txt .csv), metres")
    parser.add_argument(
        "--server",
        default=os.environ.get("GRASPD_SERVER", "127.0.0.1:50051"),
        help="host:port (gRPC; grpcs://host:port for TLS with the system's CAs) or http(s)://host:port (REST)",
    )
    parser.add_argument(
        "--local",
        action="store_true",
        help="start a graspd on loopback for this call instead (no API keys or TLS: the credentials are not used)",
    )
    parser.add_argument(
        "--options", default=None, help="PlanOptions as JSON, e.g. '{\"max_grasps\": 10}' (or @file.json)"
    )
    parser.add_argument("--frame", default=None, help="name of the cloud's frame (default: base)")
    parser.add_argument(
        "--camera-pose", default=None, help='T_frame_camera as JSON: {"position": [x,y,z], "orientation": [x,y,z,w]}'
    )
    parser.add_argument("--top", type=int, default=20, help="rows to print (0: all)")
    parser.add_argument("--json", type=Path, default=None, help="also save the PlanResponse here as JSON")
    parser.add_argument(
        "--show",
        type=Path,
        default=None,
        metavar="PNG",
        help="also draw the cloud and the best grasps (camera view and from above) into this PNG",
    )
    parser.add_argument(
        "--show-grasps", type=int, default=show.DEFAULT_SHOW_GRASPS, help="grasps --show draws, the best first"
    )
    parser.add_argument("--timeout", type=float, default=30.0, help="per call, seconds")
    parser.add_argument(
        "--retries", type=int, default=3, help="retries on UNAVAILABLE / DEADLINE_EXCEEDED / connection errors"
    )
    creds.add_arguments(parser)
    args = parser.parse_args(argv)

    try:
        options, camera_pose = _parse_json(args.options), _parse_json(args.camera_pose)
    except (ValueError, OSError) as exc:
        return creds.fail(PROG, f"--options / --camera-pose: {exc}", 2)
    if not args.cloud.exists():
        return creds.fail(PROG, f"{args.cloud}: no such file", 2)
    if args.show is not None and show.MATPLOTLIB_MISSING is not None:
        return creds.fail(PROG, show.MATPLOTLIB_MISSING, 2)
    if args.show_grasps < 1:
        return creds.fail(PROG, f"--show-grasps: must be >= 1, got {args.show_grasps}", 2)
    try:
        credentials = creds.Credentials() if args.local else creds.from_arguments(args)
    except creds.CredentialsError as exc:
        return creds.fail(PROG, str(exc), 2)

    def run(target: str) -> dict[str, Any]:
        with PlanningClient(
            target, timeout=args.timeout, retries=args.retries, **credentials.client_kwargs()
        ) as client:
            return client.plan(args.cloud, options, frame=args.frame, camera_pose=camera_pose)

    try:
        if args.local:
            with (
                tempfile.TemporaryDirectory() as tmp,
                LocalServer(Path(tmp) / "serve.log", extra_args=["--log-level", "warning"]) as server,
            ):
                response = run(server.grpc_target)
        else:
            response = run(args.server)
    except PlanError as exc:
        return creds.fail(PROG, creds.describe_failure(exc, credentials), 1)
    except (ValueError, OSError) as exc:  # the cloud file: not a cloud, unreadable
        return creds.fail(PROG, " ".join(str(exc).split()), 2)
    console = Console()
    console.print(grasp_table(response, args.top))
    for line in declined_lines(response):
        console.print(line)
    total = response.get("timings_ms", {}).get("total")
    if total is not None:
        console.print(f"service time {total:.1f} ms")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(response, indent=2))
        console.print(f"saved {args.json}")
    if args.show is not None:
        try:
            gripper = plan_gripper(response, options)
        except ValueError as exc:
            return creds.fail(PROG, f"--options: {exc}", 2)
        points, _rgb = load_cloud(args.cloud)
        show.render_plan(args.show, points, response, gripper, camera_pose=camera_pose, top=args.show_grasps)
        console.print(f"saved {args.show}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
