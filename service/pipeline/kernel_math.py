"""Min, max and fused multiply-add for the compiled kernels, in forms LLVM vectorises,
and the pieces several kernels share: a grasp frame's axes, a BLAS-ordered dot product.

numba turns ``min(a, b)`` and ``max(a, b)`` on floats into a compare and a select, and
LLVM's loop vectoriser leaves a loop that carries such a select from one point to the
next scalar (it takes the pattern as a min/max reduction only with fast-math flags on
the select, which numba's ``fastmath`` does not put there). ``minimum`` and ``maximum``
here are LLVM's ``minnum`` and ``maxnum`` intrinsics, which it does reduce in vector
registers: a loop of running extremes over an object's points is several times as fast,
and a loop that also does the frame arithmetic takes a vector of points a step.

For numbers they are the builtins: the smaller (larger) of the two, exactly; a NaN
argument gives the other one. Infinities are fine (no fast-math flag is set on the
call), so ``np.inf`` still starts a running minimum. Of two zeros of opposite sign
either may come back, which no caller here tells apart (the extremes are subtracted
or compared).

``fused_multiply_add(a, b, c)`` is a * b + c rounded once (LLVM's ``fma``), the step
with which OpenBLAS's kernels on x86 with FMA accumulate a dot product: ``blas_dot3``
chains it the same way, so a compiled loop gets a matrix product's bits without a call
into BLAS.

For use inside ``numba.njit`` functions only.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic


def _lowered(name: str, *args: Any) -> Any:
    """The typing answer for LLVM's intrinsic ``name`` on ``args``: (signature, codegen)
    for doubles (a double comes back), None for any other types (numba then reports them)."""
    if any(a != types.float64 for a in args):
        return None

    def codegen(context: Any, builder: Any, sig: Any, values: Any) -> Any:
        double = ir.DoubleType()
        fn = builder.module.declare_intrinsic(name, [double], ir.FunctionType(double, [double] * len(args)))
        return builder.call(fn, values)

    return types.float64(*args), codegen


@intrinsic
def _minnum(typingctx: Any, a: Any, b: Any) -> Any:
    return _lowered("llvm.minnum", a, b)


@intrinsic
def _maxnum(typingctx: Any, a: Any, b: Any) -> Any:
    return _lowered("llvm.maxnum", a, b)


@intrinsic
def _fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    return _lowered("llvm.fma", a, b, c)


# Typed Any: what a kernel calls takes the doubles alone, not the typing context that
# the functions above are written with.
minimum: Any = _minnum
maximum: Any = _maxnum
fused_multiply_add: Any = _fma


# A finite stand-in for infinity in running extremes that a 0/1 factor pushes a point
# out of (``x + (1 - inside) * FAR``): fastmath code may assume no infinities, and
# 0 * inf would be NaN.
FAR = 1e9


@numba.njit(cache=True, nogil=True, inline="always")
def blas_dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    """a . b of two 3-vectors as OpenBLAS's x86 FMA kernels accumulate a product of
    3-column matrices: k = 0, 1, 2 in turn, each step rounded once. On a machine whose BLAS
    sums otherwise the last bit may differ from its product."""
    return fused_multiply_add(a2, b2, fused_multiply_add(a1, b1, a0 * b0))


@numba.njit(cache=True, nogil=True, inline="always")
def frame_axes(
    origins: np.ndarray, rotations: np.ndarray, c: int
) -> tuple[float, float, float, float, float, float, float, float, float, float, float, float]:
    """Frame ``c`` of (C, 3) ``origins`` and (C, 3, 3) ``rotations`` (columns: the x, y and z
    axes) as twelve floats: the origin's x, y, z, then each axis's three components."""
    return (
        origins[c, 0],
        origins[c, 1],
        origins[c, 2],
        rotations[c, 0, 0],
        rotations[c, 1, 0],
        rotations[c, 2, 0],
        rotations[c, 0, 1],
        rotations[c, 1, 1],
        rotations[c, 2, 1],
        rotations[c, 0, 2],
        rotations[c, 1, 2],
        rotations[c, 2, 2],
    )
