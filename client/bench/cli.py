"""``graspd bench {latency,sim,load,segmentation,completion}``: each subcommand parses the rest of the line."""

from __future__ import annotations

import importlib
from collections.abc import Callable

# subcommand -> module whose ``main(argv)`` runs it. Imported when chosen: the
# simulated benchmarks need the sim extra (pybullet), which a serving install lacks.
COMMANDS: dict[str, str] = {
    "latency": "client.bench.latency",
    "sim": "client.sim.benchmark",
    "load": "client.bench.load",
    "segmentation": "client.sim.segmentation_bench",
    "completion": "client.sim.completion_bench",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print("usage: graspd bench {" + ",".join(COMMANDS) + "} [options]   (graspd bench latency --help)")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    run: Callable[[list[str]], int | None] = importlib.import_module(COMMANDS[argv[0]]).main
    return int(run(argv[1:]) or 0)
