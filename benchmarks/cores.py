"""What two threads can get from this machine's cores, whatever runout does: 2 threads over 1 on a loop
bound by the core's throughput and on one bound by latency.

    python benchmarks/cores.py [--threads 2]

Two real cores run either loop twice as fast on two threads. Two hardware threads of one core (SMT
siblings, which a virtual machine may present as two cores) share the core's execution units: the
latency-bound loop (one dependent chain of square roots per task, the units mostly idle) still runs
about twice as fast, the throughput-bound one (eight independent multiply-adds per task over data in
L1, the units kept busy) much less. A DEM step of 10^4 grains works in cache and is throughput-bound;
at 10^5 it waits on memory more. So on shared cores the reference's thread speed-up is capped at 10^4
by the machine, not by how it splits its work: this is what ``benchmarks/throughput.py`` prints beside
its own ratios.
"""
from __future__ import annotations

import argparse
import time

import numba
import numpy as np
from numba import njit, prange

TASKS = 64


@njit(parallel=True, fastmath=True, cache=False)
def throughput_bound(a, reps):
    out = np.zeros(TASKS)
    for c in prange(TASKS):
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
        for _ in range(reps):
            for i in range(0, a.shape[0], 8):
                s0 += a[i] * 1.0000001
                s1 += a[i + 1] * 1.0000001
                s2 += a[i + 2] * 1.0000001
                s3 += a[i + 3] * 1.0000001
                s4 += a[i + 4] * 1.0000001
                s5 += a[i + 5] * 1.0000001
                s6 += a[i + 6] * 1.0000001
                s7 += a[i + 7] * 1.0000001
        out[c] = s0 + s1 + s2 + s3 + s4 + s5 + s6 + s7
    return out


@njit(parallel=True, cache=False)
def latency_bound(a, reps):
    out = np.zeros(TASKS)
    for c in prange(TASKS):
        x = a[c]
        for _ in range(reps):
            x = np.sqrt(x + 1.0)
        out[c] = x
    return out


def speedups(threads: int = 2, repeats: int = 3) -> tuple[float, float]:
    """(throughput-bound, latency-bound): the best wall time on 1 thread over the best on ``threads``,
    repeats interleaved (about 1 s in all)."""
    from toolkit.dem import jit

    jit.use_threads(threads)    # the pool starts as runout starts it: OpenMP, runout's wait policy
    a = np.random.default_rng(0).random(2048)
    throughput_bound(a, 1)
    latency_bound(a, 1)
    was = numba.get_num_threads()
    best: dict = {}
    try:
        for _ in range(repeats):
            for n in (1, threads):
                numba.set_num_threads(n)
                t0 = time.perf_counter()
                throughput_bound(a, 400)
                t1 = time.perf_counter()
                latency_bound(a, 40000)
                t2 = time.perf_counter()
                for kind, t in (("throughput", t1 - t0), ("latency", t2 - t1)):
                    best[(kind, n)] = min(best.get((kind, n), np.inf), t)
    finally:
        numba.set_num_threads(was)
    return (best[("throughput", 1)] / best[("throughput", threads)],
            best[("latency", 1)] / best[("latency", threads)])


def line(threads: int = 2) -> str:
    """One line saying what ``threads`` threads get from the cores, for a benchmark's header."""
    from toolkit.dem import jit

    # the one place runout reads how many threads numba may start
    if jit.max_threads() < threads:
        return f"cores: fewer than {threads} threads can start here"
    tp, lat = speedups(threads)
    return (f"cores: {threads} threads over 1 on a throughput-bound loop {tp:.2f}x, on a latency-bound loop {lat:.2f}x "
            f"(real cores: both ~{threads}x; one core's SMT siblings: the first well below; benchmarks/cores.py)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    print(line(args.threads))


if __name__ == "__main__":
    main()
