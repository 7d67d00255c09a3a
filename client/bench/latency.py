"""``graspd bench latency``: where a plan's time goes, and what each transport adds.

1. Per-stage latency of ``plan()`` in process on the standard scene: the
   synthetic 640x480 D415 view of six objects on a table (``service.scenes.synthetic``).
2. Round trip of the same scene resampled to several point counts over
   in-process, REST with a JSON body (base64 float32), REST with a binary body
   (.npy), and gRPC, against a real ``graspd serve`` on loopback (started here
   unless ``--http``/``--grpc`` point at one; a guarded one takes ``--api-key``
   or ``$GRASPD_API_KEY``, ``--tls-ca``, ``--tls-cert``, ``--tls-key``).

Every cloud is sent in the robot base frame with the camera pose, as the Baxter
client does. Writes ``latency.json`` and ``latency.md`` to ``--out`` and prints
the markdown. Timings on shared machines are noisy: medians and p90 over
``--repeats`` runs, and compare within one run.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import os
import platform
import pstats
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from client import credentials as creds
from client.bench.common import load_server_models, standard_cloud, summary, write_report
from client.graspd_client import GrpcClient, PlanError, RestClient, npy_bytes, pose_from_transform
from client.local_server import LocalServer
from service.core.errors import InvalidArgument
from service.core.params import PlanOptions, ScoreParams
from service.core.transform import Transform
from service.pipeline.jaw_check import jaw_check_threads as jaw_check_threads_now
from service.pipeline.jaw_check import set_jaw_check_threads
from service.pipeline.object_workers import ObjectWorkers
from service.pipeline.run import StageTimer, check_scorer, plan
from service.runtime.blas_threads import blas_threads, limit_blas_threads
from service.runtime.model_slots import LoadedModels
from service.scenes import synthetic
from service.serving.settings import settings_from
from service.serving.wire import plan_options_from_wire

PROG = "graspd bench latency"

DEFAULT_SIZES = (20_000, 80_000, 320_000, 1_200_000)
PROFILE_ROWS = 25  # functions in the profile table, by own time
TRANSPORTS = ("in-process", "REST JSON", "REST binary", "gRPC")

# tqdm, or anything else that wraps an iterable with a description (and passes its items on)
Progress = Callable[..., Iterable[Any]]


def resample(
    scene: synthetic.SyntheticScene, rendered: synthetic.RenderedCloud, size: int, rng: np.random.Generator
) -> np.ndarray:
    """The standard view with ``size`` points: a random subset, or a finer render when
    the 640x480 view has fewer points than asked (the same camera, more pixels)."""
    points = rendered.points_world
    if size > len(points):
        scale = float(np.sqrt(size / len(points))) * 1.02
        base = synthetic.D415_640X480
        finer = synthetic.Intrinsics(
            width=int(round(base.width * scale)),
            height=int(round(base.height * scale)),
            fx=base.fx * scale,
            fy=base.fy * scale,
            cx=base.cx * scale,
            cy=base.cy * scale,
        )
        points = synthetic.render_point_cloud(scene, rendered.T_world_camera, finer).points_world
    return points[np.sort(rng.choice(len(points), size=size, replace=False))]


def has_models_for(scorer: str, models: LoadedModels) -> bool:
    """Whether the server's models can run ``scorer`` (the pipeline's own check)."""
    try:
        check_scorer(ScoreParams(scorer=scorer), models)
    except InvalidArgument:
        return False
    return True


def stage_latency(
    points: np.ndarray,
    T_world_camera: np.ndarray,
    repeats: int,
    progress: Progress,
    *,
    models: LoadedModels | None = None,
    scorers: tuple[str, ...] = ("analytic",),
    plan_processes: tuple[int, ...] = (0,),
    jaw_check_threads: tuple[int, ...] = (1,),
    blas_limit: int = 1,
    plan_options: PlanOptions | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """column -> stage -> median/p90 of ``plan()`` in process with ``models`` (the
    server's models), a column per scorer and per ``plan_processes`` (``plan(workers=...)``
    with that many helper processes, as ``graspd serve --plan-processes``; "analytic" or
    "analytic, 1 helper"), the columns interleaved run by run so machine noise hits all alike.
    Each stage twice: its wall time, and as "<stage> (CPU)" the planning thread's CPU
    time in it (``StageTimer.cpu_ms``), which other load on the machine does not inflate
    (nor counts what other threads do); and "total (process CPU)", the CPU time of every
    thread of this process during the plan (a library's threads that spin show there).
    ``plan_options`` (a request's options, with the view's camera pose): each column again
    with them ("analytic, options"), interleaved too, so what an option costs is measured
    against the defaults in one run. ``jaw_check_threads``: with more than one value, a
    column for each ("analytic, 2 jaw-check threads"), set before each of its plans
    (``set_jaw_check_threads``, as ``graspd serve --jaw-check-threads``), and the count in
    force before put back afterwards."""
    variants = {"": PlanOptions(camera_pose=Transform.from_matrix(T_world_camera))}
    if plan_options is not None:
        variants[", options"] = plan_options
    helpers = {n: ObjectWorkers(n, blas_threads=blas_limit) if n > 0 else None for n in plan_processes}

    def jaw_label(threads: int) -> str:
        return f", {threads} jaw-check thread{'s' if threads > 1 else ''}" if len(jaw_check_threads) > 1 else ""

    columns = {
        (scorer if n == 0 else f"{scorer}, {n} helper{'s' if n > 1 else ''}") + jaw_label(jaw) + suffix: (
            dataclasses.replace(base, score=dataclasses.replace(base.score, scorer=scorer)),
            helpers[n],
            jaw,
        )
        for scorer in scorers
        for n in plan_processes
        for jaw in jaw_check_threads
        for suffix, base in variants.items()
    }
    for helper in helpers.values():
        if helper is not None:
            helper.start()  # ready before the first plan
    jaw_before = jaw_check_threads_now()
    try:
        for options, workers, jaw in columns.values():
            set_jaw_check_threads(jaw)
            plan(points, options, models=models, workers=workers)  # warm-up: first-call allocations, lazy inits
        per_stage: dict[str, dict[str, list[float]]] = {column: {} for column in columns}
        for _ in progress(range(repeats), desc="plan() per stage"):
            for column, (options, workers, jaw) in columns.items():
                set_jaw_check_threads(jaw)
                timer = StageTimer()
                process_start = time.process_time()
                result = plan(points, options, models=models, timer=timer, workers=workers)
                # every thread of this process (a library's own threads too; not the helpers)
                per_stage[column].setdefault("total (process CPU)", []).append(
                    (time.process_time() - process_start) * 1e3
                )
                for stage, ms in result.timings_ms.items():
                    per_stage[column].setdefault(stage, []).append(ms)
                for stage, ms in timer.cpu_ms.items():
                    per_stage[column].setdefault(f"{stage} (CPU)", []).append(ms)
    finally:
        set_jaw_check_threads(jaw_before)
        for helper in helpers.values():
            if helper is not None:
                helper.close()
    return {
        column: {stage: summary(values) for stage, values in stages.items()} for column, stages in per_stage.items()
    }


def round_trips(
    clouds: dict[int, np.ndarray],
    T_world_camera: np.ndarray,
    http_url: str,
    grpc_target: str,
    repeats: int,
    progress: Progress,
    credentials: creds.Credentials | None = None,
) -> dict[str, dict[str, dict[str, float]]]:
    """size -> transport -> median/p90 of one plan's round trip; ``credentials`` for a guarded server."""
    credentials = credentials or creds.Credentials()
    pose = pose_from_transform(T_world_camera)
    options = PlanOptions(camera_pose=Transform.from_matrix(T_world_camera))
    models = load_server_models()
    rest_client = RestClient(credentials.rest_url(http_url), timeout=120.0, **credentials.client_kwargs())
    grpc_client = GrpcClient(grpc_target, timeout=120.0, **credentials.client_kwargs())

    def rest_json(points: np.ndarray) -> None:  # base64 float32 in a JSON body
        rest_client.plan(points, camera_pose=pose)

    def rest_binary(points: np.ndarray) -> None:
        rest_client.plan_file(npy_bytes(points), "application/octet-stream", camera_pose=pose)

    def grpc_call(points: np.ndarray) -> None:
        grpc_client.plan(points, camera_pose=pose)

    calls: dict[str, Callable[[np.ndarray], Any]] = {
        "in-process": lambda points: plan(points, options, models=models),
        "REST JSON": rest_json,
        "REST binary": rest_binary,
        "gRPC": grpc_call,
    }
    results: dict[str, dict[str, dict[str, float]]] = {}
    try:
        for size, points in clouds.items():
            results[str(size)] = {}
            for name, call in calls.items():
                call(points)  # warm-up (connection set-up, first allocation)
                times = []
                for _ in progress(range(repeats), desc=f"{size} points, {name}", leave=False):
                    start = time.perf_counter()
                    call(points)
                    times.append((time.perf_counter() - start) * 1e3)
                results[str(size)][name] = summary(times)
    finally:
        rest_client.close()
        grpc_client.close()
    return results


def profile_plans(
    points: np.ndarray, T_world_camera: np.ndarray, repeats: int, scorer: str, models: LoadedModels | None
) -> list[dict[str, Any]]:
    """cProfile over ``repeats`` plans of ``points`` (after a warm-up): the functions with
    the most own time, as rows of ms per plan (own and cumulative) and calls per plan."""
    base = PlanOptions(camera_pose=Transform.from_matrix(T_world_camera))
    options = dataclasses.replace(base, score=dataclasses.replace(base.score, scorer=scorer))
    plan(points, options, models=models)
    profiler = cProfile.Profile()
    profiler.enable()
    for _ in range(repeats):
        plan(points, options, models=models)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    rows = []
    for (filename, line, name), (_, calls, own, cumulative, _) in stats.items():
        where = filename.split("site-packages/")[-1].split(os.getcwd() + os.sep)[-1]
        rows.append(
            {
                "function": f"{where}:{line}({name})" if line else name,
                "own_ms": own * 1e3 / repeats,
                "cumulative_ms": cumulative * 1e3 / repeats,
                "calls": calls / repeats,
            }
        )
    return sorted(rows, key=lambda row: -row["own_ms"])[:PROFILE_ROWS]


def to_markdown(report: dict[str, Any]) -> str:
    scorers = list(report["stages_by_scorer"])
    lines = [
        f"## plan() per stage, standard scene ({report['standard_points']} points, {report['repeats']} runs), "
        "median / p90 ms",
        "",
    ]
    lines += [f"Models: {report.get('models') or 'none'}", "", f"BLAS threads: {report.get('blas_threads')}", ""]
    lines += [f"Jaw-check threads: {report.get('jaw_check_threads')}", ""]
    if report.get("plan_options"):
        lines += [f'Columns "..., options" plan with `{json.dumps(report["plan_options"])}`.', ""]
    lines += ["| stage | " + " | ".join(f"scorer={s}" for s in scorers) + " |", "|---|" + "---:|" * len(scorers)]
    stage_names = list(dict.fromkeys(stage for table in report["stages_by_scorer"].values() for stage in table))
    for stage in stage_names:
        cells = []
        for scorer in scorers:
            s = report["stages_by_scorer"][scorer].get(stage)
            cells.append("" if s is None else f"{s['median_ms']:.1f} / {s['p90_ms']:.1f}")
        lines.append(f"| {stage} | " + " | ".join(cells) + " |")
    lines += ["", f"## Round trip by transport and cloud size ({report['repeats']} runs each), median / p90 ms", ""]
    lines += ["| points | " + " | ".join(TRANSPORTS) + " |", "|---:|" + "---:|" * len(TRANSPORTS)]
    for size, row in report["round_trips"].items():
        cells = [f"{row[t]['median_ms']:.1f} / {row[t]['p90_ms']:.1f}" for t in TRANSPORTS]
        lines.append(f"| {int(size):,} | " + " | ".join(cells) + " |")
    if report.get("profile"):
        lines += ["", f"## Profile, scorer={report['profile_scorer']}: own time per plan (cProfile)", ""]
        lines += ["| function | own ms | cumulative ms | calls |", "|---|---:|---:|---:|"]
        for row in report["profile"]:
            lines.append(
                f"| `{row['function']}` | {row['own_ms']:.2f} | {row['cumulative_ms']:.2f} | {row['calls']:.0f} |"
            )
    lines += ["", f"Machine: {report['machine']}"]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--out", type=Path, default=Path("bench-out/latency"), help="folder for latency.json and latency.md"
    )
    parser.add_argument("--repeats", type=int, default=20, help="timed runs per measurement (after one warm-up)")
    parser.add_argument(
        "--sizes",
        type=lambda s: [int(v) for v in s.split(",")],
        default=list(DEFAULT_SIZES),
        help="point counts, comma separated",
    )
    parser.add_argument("--seed", type=int, default=0, help="standard scene seed")
    parser.add_argument("--http", default=None, help="base URL of a running server (default: start one on loopback)")
    parser.add_argument("--grpc", default=None, help="host:port of a running server's gRPC (with --http)")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument(
        "--scorers",
        type=lambda s: tuple(v for v in s.split(",") if v),
        default=("analytic", "combined", "success"),
        help="scorers timed in process, comma separated (analytic, learned, combined, success) "
        "[analytic,combined,success]",
    )
    parser.add_argument(
        "--plan-processes",
        type=lambda s: tuple(int(v) for v in s.split(",") if v),
        default=(0,),
        help="helper processes per plan timed in process, comma separated, e.g. 0,1 (plan(workers=...)) [0]",
    )
    parser.add_argument(
        "--jaw-check-threads",
        type=lambda s: tuple(int(v) for v in s.split(",") if v),
        default=None,
        help="jaw-check threads timed in process, comma separated, e.g. 1,2 (a column each, interleaved) "
        "[GRASPD_JAW_CHECK_THREADS, as graspd serve]",
    )
    parser.add_argument(
        "--plan-options",
        type=json.loads,
        default=None,
        metavar="JSON",
        help='request options (the wire\'s options, e.g. \'{"sampling": {"seeds_per_object": 32}}\'): '
        "every in-process column is timed again with them, interleaved with the defaults",
    )
    parser.add_argument(
        "--profile",
        type=int,
        default=0,
        metavar="N",
        help="also profile N plans of the standard scene with the first scorer (cProfile; 0: no) [0]",
    )
    creds.add_arguments(parser)
    args = parser.parse_args(argv)
    if (args.http is None) != (args.grpc is None):
        parser.error("--http and --grpc go together")
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    try:
        # A server started here has no keys or TLS: the credential flags are for a given one.
        credentials = creds.from_arguments(args) if args.http else creds.Credentials()
    except creds.CredentialsError as exc:
        return creds.fail(PROG, str(exc), 2)

    def progress(iterable: Iterable[Any], **kwargs: Any) -> Iterable[Any]:
        return tqdm(iterable, disable=args.quiet, **kwargs)

    scene, rendered = standard_cloud(args.seed)
    rng = np.random.default_rng(args.seed)
    clouds = {size: resample(scene, rendered, size, rng) for size in args.sizes}
    models = load_server_models()
    serve_settings = settings_from(None)
    blas_limit = serve_settings.blas_threads
    limit_blas_threads(blas_limit)  # as graspd serve plans (GRASPD_BLAS_THREADS)
    set_jaw_check_threads(serve_settings.jaw_check_threads)  # as graspd serve plans (GRASPD_JAW_CHECK_THREADS)
    jaw_threads = args.jaw_check_threads or (serve_settings.jaw_check_threads,)
    if min(jaw_threads) < 1:
        parser.error("--jaw-check-threads must be 1 or more")
    scorers = tuple(s for s in args.scorers if has_models_for(s, models))
    if not args.plan_processes or min(args.plan_processes) < 0:
        parser.error("--plan-processes must be 0 or more")
    with_options = None
    if args.plan_options is not None:
        try:
            pose = Transform.from_matrix(rendered.T_world_camera)
            with_options = plan_options_from_wire(args.plan_options, camera_pose=pose)
        except InvalidArgument as exc:  # names the option and what it takes
            parser.error(f"--plan-options: {exc}")
    by_scorer = stage_latency(
        rendered.points_world,
        rendered.T_world_camera,
        args.repeats,
        progress,
        models=models,
        scorers=scorers,
        plan_processes=args.plan_processes,
        jaw_check_threads=jaw_threads,
        blas_limit=blas_limit,
        plan_options=with_options,
    )
    report: dict[str, Any] = {
        "standard_points": int(len(rendered.points_world)),
        "repeats": args.repeats,
        "machine": f"{platform.node()} {platform.machine()} {platform.processor() or ''} cpus={os.cpu_count()}".strip(),
        "models": models.versions(),
        "blas_threads": blas_threads(),
        "jaw_check_threads": list(jaw_threads),
        "stages": next(iter(by_scorer.values())),  # the first column: the first scorer asked for, first threads
        "stages_by_scorer": by_scorer,
        "plan_options": args.plan_options,
    }
    if args.profile > 0:
        report["profile_scorer"] = scorers[0]
        report["profile"] = profile_plans(
            rendered.points_world, rendered.T_world_camera, args.profile, scorers[0], models
        )
    try:
        if args.http:
            report["round_trips"] = round_trips(
                clouds, rendered.T_world_camera, args.http, args.grpc, args.repeats, progress, credentials
            )
        else:
            with (
                tempfile.TemporaryDirectory() as tmp,
                LocalServer(Path(tmp) / "serve.log", extra_args=["--log-level", "warning"]) as server,
            ):
                report["round_trips"] = round_trips(
                    clouds, rendered.T_world_camera, server.http_url, server.grpc_target, args.repeats, progress
                )
    except PlanError as exc:
        return creds.fail(PROG, creds.describe_failure(exc, credentials), 1)
    write_report(args.out, "latency", report, to_markdown(report))
    return 0
