"""OpenBLAS's thread count in a process that plans.

numpy and scipy each bring an OpenBLAS, which starts one thread per core. A plan's
matrix products are small (a few thousand rows by 3) or one at a time, so those
threads add nothing to it; but OpenBLAS's threads busy-wait between calls, so each
plan kept a second core busy: 234 and 228 ms of CPU across the process's threads for
plans of 124.8 and 115.3 ms, against 92 and 87 ms for plans of 88.0 and 83.4 with one
thread (``graspd bench latency --repeats 15 --sizes 20000 --scorers analytic``, its
"total (process CPU)", no thread variables, two turns on a 2-core AMD VM). On a
replica that plans concurrently, or beside another replica, that core is what the
other plans need. Plans use the cores by running side by side (``max_in_flight``,
replicas), not inside a matrix product.
"""

from __future__ import annotations

from threadpoolctl import threadpool_info, threadpool_limits


def limit_blas_threads(threads: int) -> None:
    """Every BLAS loaded so far (call it after the pipeline's imports: scipy's loads with
    ``scipy.linalg``) runs on at most ``threads`` threads, for the rest of the process."""
    threadpool_limits(limits=threads, user_api="blas")


def blas_threads() -> dict[str, int]:
    """Each loaded BLAS library's file name -> its thread count (what the limit left)."""
    return {
        info["filepath"].rsplit("/", 1)[-1]: int(info["num_threads"])
        for info in threadpool_info()
        if info["user_api"] == "blas"
    }
