"""The images and the compose topology for real: ``scripts/containers.sh`` with podman.

One run of the whole round trip (base image from debootstrap, the server, sim and stand-in
images, the server read-only as uid 10001 with a plan over each transport, the compose topology
with a sim benchmark through the balancer and Prometheus scraping both replicas, ``podman kube
play`` of the Deployment, a replica SIGKILLed and one stopped under load), then checks on what it
wrote. Needs podman (``scripts/bootstrap.sh containers``); marked ``containers``, which the default
``pytest`` run leaves out: ``make containers`` runs it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "containers.sh"
# 679 MB before the pipeline's kernels were compiled with numba, whose llvmlite (LLVM, 173 MB)
# and numba (35 MB) take it to ~870: the price of ~30 ms of a 100 ms plan (README, Dependencies).
MAX_SERVER_IMAGE_MB = 900

pytestmark = [pytest.mark.containers, pytest.mark.timeout(3600)]


def _mb(size: str) -> float:
    """podman's human size ("679 MB", "1.2 GB") in MB."""
    number, unit = size.split()
    return float(number) * {"kB": 1e-3, "MB": 1.0, "GB": 1e3}[unit]


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("podman") is None:
        pytest.fail("podman is not installed: scripts/bootstrap.sh containers")
    out = Path(os.environ.get("GRASPD_CONTAINERS_OUT") or tmp_path_factory.mktemp("containers"))
    env = {**os.environ, "GRASPD_CONTAINERS_OUT": str(out), "PYTHON": sys.executable}
    steps = ["base", "build", "run", "compose", "kube", "faults", "down"]
    result = subprocess.run([str(SCRIPT), *steps], cwd=REPO, env=env, capture_output=True, text=True, timeout=3300)
    (out / "stderr.txt").write_text(result.stderr)
    assert result.returncode == 0, result.stderr[-6000:]
    return out


def _log(out: Path) -> str:
    return (out / "containers.log").read_text()


def test_server_image_is_small_and_holds_no_visualiser(round_trip: Path) -> None:
    images = (round_trip / "images.txt").read_text()
    sizes = dict(line.split(" ", 1) for line in images.splitlines() if line.startswith("localhost/"))
    assert _mb(sizes["localhost/graspd:server"]) <= MAX_SERVER_IMAGE_MB, images
    space = images.split("what takes the space", 1)[1]  # "MB<tab>name" lines, site-packages' largest among them
    assert re.search(r"^\d+\s+open3d$", space, re.M), images
    for left_out in ("dash", "plotly", "jedi", "flask", "ipywidgets", "torch", "pip"):
        assert not re.search(rf"^\d+\s+{left_out}$", space, re.M), f"{left_out} in the server image"


def test_server_runs_read_only_as_10001_and_plans_on_both_transports(round_trip: Path) -> None:
    log = _log(round_trip)
    assert "run: uid 10001, read-only root (true)" in log
    assert re.search(r"run: plan through http://127\.0\.0\.1:\d+: [1-9]\d* grasps", log)
    assert re.search(r"run: plan through 127\.0\.0\.1:\d+: [1-9]\d* grasps", log)
    assert "run: podman stop: exit code 0" in log


def test_compose_topology_serves_the_sim_and_prometheus_scrapes_both(round_trip: Path) -> None:
    log = _log(round_trip)
    assert re.search(r"compose \(balancer\): plan through http://127\.0\.0\.1:\d+: [1-9]\d* grasps", log)
    assert re.search(r"compose \(balancer\): plan through 127\.0\.0\.1:\d+: [1-9]\d* grasps", log)
    summary = (round_trip / "sim-summary.md").read_text()
    table = summary.split("| planner | rounds |", 1)[1].split("\n\n", 1)[0]  # the per-planner table
    rows = [line.split("|") for line in table.splitlines()[2:]]
    assert {row[1].strip() for row in rows} == {"default", "random"}, summary
    assert all(int(row[4]) > 0 for row in rows), summary  # attempts per planner, all through the balancer
    targets = json.loads((round_trip / "prometheus-targets.json").read_text())["data"]["activeTargets"]
    graspd = [t for t in targets if t["labels"]["job"] == "graspd"]
    assert len(graspd) == 2 and all(t["health"] == "up" for t in graspd), graspd
    plans = json.loads((round_trip / "prometheus-plans.json").read_text())["data"]["result"]
    assert len(plans) == 2 and all(float(p["value"][1]) > 0 for p in plans), plans  # both replicas served


def test_kube_play_runs_the_deployment_spec(round_trip: Path) -> None:
    log = _log(round_trip)
    assert re.search(r"kube: container \S+ in pod \S+: user 10001:10001, read-only root True, network host", log)
    assert "GRASPD_DRAIN_DELAY_S=5" in log and "GRASPD_SHUTDOWN_GRACE_S=35" in log  # the manifest's env
    assert re.search(r"kube: plan through 127\.0\.0\.1:\d+: [1-9]\d* grasps", log)


def test_no_request_is_lost_when_a_replica_dies(round_trip: Path) -> None:
    report = json.loads((round_trip / "faults.json").read_text())
    assert report["sustained"]["1"]["ok"] > 0 and report["sustained"]["2"]["ok"] > 0
    for run in ("sigkill", "stop"):
        fault = report["faults"][run]["fault"]
        assert fault["requests"] > 10 and fault["client_visible_failures"] == 0, fault
        assert fault["requests_after_kill"] > 0, fault  # load went on after the replica died


def test_nothing_is_left_running(round_trip: Path) -> None:
    env = {**os.environ, "CONTAINERS_CONF": str(REPO / "docker" / "podman" / "containers.conf")}
    storage = round_trip / "work" / "storage.conf"  # the script's own image store (GRASPD_PODMAN_STORAGE)
    if storage.exists():
        env["CONTAINERS_STORAGE_CONF"] = str(storage)
    result = subprocess.run(
        ["podman", "--runtime", "runc", "ps", "-a", "--format", "{{.Names}}"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    left = [name for name in result.stdout.split() if name.startswith(("graspd-single", "graspd-ct", "graspd-kube"))]
    assert not left, left
