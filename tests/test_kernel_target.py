"""The CPU features the pipeline's compiled kernels are built for (``service.pipeline.kernel_target``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import llvmlite.binding as llvm

from service.pipeline.kernel_target import FULL_WIDTH, kernel_features

# The features a fresh process compiles (or loads from the cache) the jaw check with.
SCRIPT = """
import json
from service.pipeline import jaw_check
kernel = jaw_check._check_frames
features = kernel.targetctx.codegen().magic_tuple()[2]
print(json.dumps({"features": features}))
"""


def compiled_features(env: dict[str, str]) -> str:
    environ = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_FEATURES", "NUMBA_CPU_NAME")}
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], env={**environ, **env}, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    return str(json.loads(result.stdout)["features"])


def test_only_an_avx512_host_loses_the_256_bit_preference() -> None:
    assert kernel_features("+avx2,+avx512f,+fma") == f"+avx2,+avx512f,+fma,{FULL_WIDTH}"
    assert kernel_features("+avx2,-avx512f,+fma") == "+avx2,-avx512f,+fma"  # e.g. Zen 3: nothing wider to use
    assert kernel_features("+neon,+fp-armv8") == "+neon,+fp-armv8"


def test_the_kernels_compile_for_this_host_at_full_width() -> None:
    host = llvm.get_host_cpu_features().flatten()
    assert compiled_features({}) == kernel_features(host)


def test_numbas_own_variables_win() -> None:
    host = llvm.get_host_cpu_features().flatten()
    assert compiled_features({"NUMBA_CPU_FEATURES": host}) == host
