"""The ``graspd`` console script: ``graspd serve`` (REST + gRPC), ``graspd plan CLOUD_FILE``, ``graspd bench ...``.

Settings come from flags over ``GRASPD_*`` env vars (see ``service.settings``);
nothing is configured at import time.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from service import __version__


def serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.dataplane import Planner
    from service.grpc_server import create_grpc_server, stop_grpc_server
    from service.metrics import Metrics
    from service.rest import create_app
    from service.settings import settings_from

    settings = settings_from(args)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger("graspd")
    metrics = Metrics()
    planner = Planner(settings.limits, metrics)
    grpc_server, grpc_port = create_grpc_server(settings, planner, metrics)
    app = create_app(settings, planner, metrics)
    grpc_server.start()
    log.info("gRPC listening on %s:%d", settings.host, grpc_port)
    planner.start_warm_up()
    config = uvicorn.Config(app, host=settings.host, port=settings.http_port, log_level=settings.log_level, access_log=False)
    server = uvicorn.Server(config)
    try:
        server.run()  # shuts down on SIGINT / SIGTERM, then re-raises the signal
    except KeyboardInterrupt:
        pass
    finally:
        log.info("stopping gRPC")
        stop_grpc_server(grpc_server)
    return 0


def bench(argv: list[str]) -> int:
    from client.bench import main as bench_main  # lazy: the server does not need the client side

    result = bench_main(argv)
    return int(result or 0)


def plan(argv: list[str]) -> int:
    from client.plan_cli import main as plan_main  # lazy: the server does not need the client side

    return int(plan_main(argv) or 0)


# Subcommands whose own parsers take the rest of the command line.
PASS_THROUGH = {"bench": bench, "plan": plan}


def build_parser() -> argparse.ArgumentParser:
    from service.settings import add_arguments

    parser = argparse.ArgumentParser(prog="graspd", description="Stateless grasp-inference service (REST + gRPC).")
    parser.add_argument("--version", action="version", version=f"graspd {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    serve_parser = commands.add_parser("serve", help="serve REST and gRPC until SIGINT / SIGTERM")
    add_arguments(serve_parser)
    commands.add_parser("plan", help="plan grasps for a cloud file against a running server (graspd plan --help)", add_help=False)
    commands.add_parser("bench", help="benchmarks: latency, sim (graspd bench latency --help)", add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PASS_THROUGH:
        return PASS_THROUGH[argv[0]](argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "serve":
        # SIGTERM stops like Ctrl-C (KeyboardInterrupt), also before uvicorn installs its handlers.
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        return serve(args)
    return 2


if __name__ == "__main__":
    sys.exit(main())
