"""The ``graspd`` console script: ``graspd serve`` (the server), ``graspd plan CLOUD_FILE``
(a client) and ``graspd bench ...`` (benchmarks).

Each subcommand owns its parser and takes the rest of the command line, so
``graspd serve --help`` lists the server's settings and ``graspd plan --help``
the client's options. The client side sits above the service: the server itself
(``service.serving.cli``) never imports anything from ``client``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from client import plan_cli
from client.bench import cli as bench_cli
from service import __version__
from service.serving import cli as serve_cli

COMMANDS: dict[str, tuple[Callable[[list[str]], int], str]] = {
    "serve": (serve_cli.main, "serve REST and gRPC until SIGINT / SIGTERM (graspd serve --help)"),
    "plan": (plan_cli.main, "plan grasps for a cloud file against a running server (graspd plan --help)"),
    "bench": (bench_cli.main, "benchmarks: latency, sim, load, segmentation, completion (graspd bench latency --help)"),
}


def usage() -> str:
    lines = [
        "usage: graspd {" + ",".join(COMMANDS) + "} ...",
        "",
        "Stateless grasp-inference service (REST + gRPC).",
        "",
    ]
    lines += [f"  {name:<6} {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "  --version  print the version"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "--version":
        print(f"graspd {__version__}")
        return 0
    if not argv or argv[0] not in COMMANDS:
        print(usage(), file=sys.stdout if argv and argv[0] in ("-h", "--help") else sys.stderr)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    run, _ = COMMANDS[argv[0]]
    return int(run(argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
