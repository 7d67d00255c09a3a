"""Min and max for the compiled kernels' running extremes, in a form LLVM vectorises.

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

For use inside ``numba.njit`` functions only.
"""

from __future__ import annotations

from typing import Any

from llvmlite import ir
from numba import types
from numba.core.extending import intrinsic


def _two_double_intrinsic(name: str) -> Any:
    @intrinsic
    def call(typingctx: Any, a: Any, b: Any) -> Any:
        if a != types.float64 or b != types.float64:
            return None  # no match: numba reports the argument types
        signature = types.float64(types.float64, types.float64)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            double = ir.DoubleType()
            fn = builder.module.declare_intrinsic(name, [double], ir.FunctionType(double, [double, double]))
            return builder.call(fn, args)

        return signature, codegen

    return call


# A finite stand-in for infinity in running extremes that a 0/1 factor pushes a point
# out of (``x + (1 - inside) * FAR``): fastmath code may assume no infinities, and
# 0 * inf would be NaN.
FAR = 1e9

minimum = _two_double_intrinsic("llvm.minnum")
maximum = _two_double_intrinsic("llvm.maxnum")
