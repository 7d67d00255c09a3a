"""The compiled kernels' min and max (``service.pipeline.kernel_math``): the builtins' values, and
running extremes over a loop, the way the jaw check and the success features use them."""

from __future__ import annotations

import numba
import numpy as np

from service.pipeline.kernel_math import FAR, fused_multiply_add, maximum, minimum


@numba.njit
def _extremes(values: np.ndarray, inside: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = np.inf, -np.inf  # infinities start a running extreme
    lo_far, hi_far = FAR, -FAR
    for i in range(values.shape[0]):
        lo, hi = minimum(lo, values[i]), maximum(hi, values[i])
        away = (1.0 - np.float64(inside[i])) * FAR
        lo_far, hi_far = minimum(lo_far, values[i] + away), maximum(hi_far, values[i] - away)
    return lo, hi, lo_far, hi_far


@numba.njit
def _pair(a: float, b: float) -> tuple[float, float]:
    return minimum(a, b), maximum(a, b)


def test_running_extremes_are_numpys() -> None:
    rng = np.random.default_rng(0)
    for n in (1, 7, 8, 9, 1000, 1003):  # the vector loop and its remainder
        values = rng.normal(size=n)
        inside = rng.random(n) < 0.3
        inside[0] = True
        lo, hi, lo_in, hi_in = _extremes(values, inside)
        assert (lo, hi) == (values.min(), values.max())
        assert (lo_in, hi_in) == (values[inside].min(), values[inside].max())  # a point inside adds exactly 0.0


def test_no_point_inside_leaves_the_far_sentinels() -> None:
    _, _, lo, hi = _extremes(np.array([0.1, -0.2]), np.zeros(2, dtype=bool))
    assert lo >= FAR / 2 and hi <= -FAR / 2


def test_two_numbers_and_infinities_and_nan() -> None:
    assert _pair(2.0, -3.5) == (-3.5, 2.0)
    assert _pair(np.inf, 1.0) == (1.0, np.inf)
    assert _pair(-np.inf, 1.0) == (-np.inf, 1.0)
    assert _pair(np.nan, 1.0) == (1.0, 1.0)  # a NaN gives the other number


@numba.njit
def _fma(a: float, b: float, c: float) -> float:
    return fused_multiply_add(a, b, c)


def test_fused_multiply_add_rounds_once() -> None:
    # (1 + 2^-30)^2 - 1 = 2^-29 + 2^-60: a product rounded first loses the 2^-60
    x = 1.0 + 2.0**-30
    assert _fma(x, x, -1.0) == 2.0**-29 + 2.0**-60
    assert x * x - 1.0 == 2.0**-29
