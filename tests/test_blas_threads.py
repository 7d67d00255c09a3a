"""OpenBLAS on one thread in a planning process: the server's and ``limit_blas_threads``."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys

from loopback import READY_TIMEOUT_S

from client.local_server import LocalServer

SCRIPT = """
import json
import service.pipeline.run  # numpy's and scipy's OpenBLAS, as a server loads them
from service.runtime.blas_threads import blas_threads, limit_blas_threads
before = blas_threads()
limit_blas_threads(1)
print(json.dumps([before, blas_threads()]))
"""


def test_limit_blas_threads_sets_every_loaded_blas() -> None:
    # In a fresh process with no thread variables set, so OpenBLAS starts one thread per core.
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    result = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    before, after = json.loads(result.stdout)
    assert len(before) >= 2, before  # numpy's and scipy's
    assert set(after) == set(before) and set(after.values()) == {1}, after


def test_the_server_plans_with_one_blas_thread(tmp_path) -> None:
    # Its own server: the shared one logs warnings only. No thread variables, as `make serve` runs it.
    env = {"OMP_NUM_THREADS": "", "OPENBLAS_NUM_THREADS": ""}
    with LocalServer(tmp_path / "serve.log", env=env, ready_timeout_s=READY_TIMEOUT_S) as server:
        log = server.log()
    lines = [json.loads(line) for line in log.splitlines() if '"BLAS threads"' in line]
    assert lines, log
    threads = ast.literal_eval(lines[-1]["blas_threads"])  # the JSON log writes a dict as its repr
    assert len(threads) >= 2 and set(threads.values()) == {1}, threads
    # and the jaw check's split over two threads, the default (service/pipeline/jaw_check.py)
    jaw = [json.loads(line) for line in log.splitlines() if '"jaw-check threads"' in line]
    assert jaw and int(jaw[-1]["jaw_check_threads"]) == 2, log
