"""The CPU features numba compiles the pipeline's kernels for: the host's, at full vector width.

LLVM tunes Intel's AVX-512 server cores (Skylake-SP to Sapphire Rapids) with the feature
``prefer-256-bit``, so its loop vectoriser fills 4 doubles a vector although the registers
hold 8: a choice made for the clock drop of the first AVX-512 parts. The kernels here are
long loops of the same arithmetic over every point (the jaw check above all), and they run
faster at the full width: on a 2-core Ice Lake VM the sample stage took 35.9 ms a standard
plan against 45.4 with the preference, and the whole plan 91.4 against 101.5 (``COMMON_ARGS=
"--repeats 15 --sizes 20000,320000 --scorers analytic,success --quiet"
scripts/compare_latency.sh BASE 2``, medians of two turns), the plans the same to the bit
(every digest of ``python -m tests.plan_fingerprint`` the same with ``NUMBA_CPU_FEATURES`` set to
the host's own features, on that VM). So the host's own features are used with that preference taken off. A core without
AVX-512 has no wider vector to use, and gets exactly its own features.

numba reads the features once, when its CPU target is set up (at the first ``@njit`` a
process decorates), so this runs when ``service.pipeline`` is first imported, before any
kernel module below it is. ``NUMBA_CPU_FEATURES`` or ``NUMBA_CPU_NAME``, if set, win.
"""

from __future__ import annotations

import os
from typing import Any

import llvmlite.binding as llvm
import numba

FULL_WIDTH = "-prefer-256-bit"

# numba sets its config attributes from the environment at run time, so they are not typed.
_numba_config: Any = numba.config


def kernel_features(host_features: str) -> str:
    """LLVM's feature string for the kernels, given the host's (``+avx2,-avx512f,...``)."""
    if "+avx512f" not in host_features.split(","):
        return host_features
    return f"{host_features},{FULL_WIDTH}"


def use_full_vector_width() -> str | None:
    """Set numba's CPU features to ``kernel_features`` of the host's, unless the environment
    names a CPU or features; returns what numba will use (None: its own default)."""
    if os.environ.get("NUMBA_CPU_FEATURES") is None and os.environ.get("NUMBA_CPU_NAME") is None:
        _numba_config.CPU_FEATURES = kernel_features(llvm.get_host_cpu_features().flatten())
    return _numba_config.CPU_FEATURES


use_full_vector_width()
