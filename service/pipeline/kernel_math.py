"""Min, max and fused multiply-add for the compiled kernels, in forms LLVM vectorises.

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
with which OpenBLAS's kernels on x86 with FMA accumulate a dot product: a compiled loop
that chains it the same way gives a matrix product's bits without a call into BLAS.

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


def _fma_intrinsic() -> Any:
    @intrinsic
    def call(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
        if not all(x == types.float64 for x in (a, b, c)):
            return None
        signature = types.float64(types.float64, types.float64, types.float64)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            double = ir.DoubleType()
            fn = builder.module.declare_intrinsic("llvm.fma", [double], ir.FunctionType(double, [double] * 3))
            return builder.call(fn, args)

        return signature, codegen

    return call


fused_multiply_add = _fma_intrinsic()
