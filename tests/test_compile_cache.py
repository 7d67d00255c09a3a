"""The compiled kernels' cache as the server image uses it: compiled once into a seed
directory, copied into an empty (tmpfs-like) NUMBA_CACHE_DIR at start, and loaded from
there by the first plan instead of compiled again. Real numba, real subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from service.serving.compile_cache import SEED_VARIABLE, seed_compile_cache

REPO = Path(__file__).resolve().parents[1]

# A fresh process: copy the seed, plan the standard scene, and report what numba did.
PLAN_AND_COUNT = """
import json
from pathlib import Path
from service.pipeline import completion, filtering, jaw_check, objects, shape_classes, support_plane, voxel_grid
from service.serving.compile_cache import compile_kernels, seed_compile_cache
copied = seed_compile_cache()
compile_kernels(Path("models"))
kernels = [jaw_check._check_frames, filtering._nearest_within, completion._highest_within,
           completion._any_closer, shape_classes._farthest_from, shape_classes._squared_distances,
           support_plane._support_counts, voxel_grid._voxel_sums,
           voxel_grid._unordered_map_order, objects._monotone_chain]
print(json.dumps({"copied": copied, "hits": sum(sum(k.stats.cache_hits.values()) for k in kernels),
                  "misses": sum(sum(k.stats.cache_misses.values()) for k in kernels)}))
"""


def run_python(code: str, env: dict[str, str]) -> dict[str, int]:
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=300, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_seed_copies_what_the_cache_lacks(tmp_path) -> None:
    seed, target = tmp_path / "seed", tmp_path / "target"
    (seed / "a" / "b").mkdir(parents=True)
    (seed / "a" / "b" / "kernel.nbi").write_bytes(b"index")
    (seed / "kernel.nbc").write_bytes(b"code")
    environ = {SEED_VARIABLE: str(seed), "NUMBA_CACHE_DIR": str(target)}
    assert seed_compile_cache(environ) == 2
    assert (target / "a" / "b" / "kernel.nbi").read_bytes() == b"index"
    assert seed_compile_cache(environ) == 0  # already there: nothing overwritten
    assert seed_compile_cache({"NUMBA_CACHE_DIR": str(target)}) == 0  # no seed
    assert seed_compile_cache({SEED_VARIABLE: str(tmp_path / "missing"), "NUMBA_CACHE_DIR": str(target)}) == 0


def test_a_seeded_cache_is_loaded_not_compiled(tmp_path) -> None:
    seed, empty = tmp_path / "seed", tmp_path / "tmpfs"
    env = {k: v for k, v in os.environ.items() if k not in (SEED_VARIABLE, "NUMBA_CACHE_DIR")}
    built = subprocess.run(
        [sys.executable, "-m", "service.serving.compile_cache", "--models-dir", "models"],
        cwd=REPO,
        env={**env, "NUMBA_CACHE_DIR": str(seed)},
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert "compiled kernels:" in built.stdout
    seeded = run_python(PLAN_AND_COUNT, {**env, "NUMBA_CACHE_DIR": str(empty), SEED_VARIABLE: str(seed)})
    assert seeded["copied"] > 0 and seeded["hits"] >= 10 and seeded["misses"] == 0
    # without the seed the same process compiles them
    cold = run_python(PLAN_AND_COUNT, {**env, "NUMBA_CACHE_DIR": str(tmp_path / "cold")})
    assert cold["copied"] == 0 and cold["hits"] == 0 and cold["misses"] >= 10
