"""How much a compiled kernel would save in the law's weight update (issue 14, goal 3).

Times, warm, the part of one joint's APAC step that works on the 4 x b weight matrix (the
four products ``W phi`` and the leaky rank-one update ``W <- leak W + rates phi^T``) as the
law does it with numpy, and as a numba kernel (sequential sums, so not bit-equal to
OpenBLAS's dgemv). numba is not a dependency of the project: install it in a scratch venv
to run this probe (``pip install numba``); without it only the numpy figure is printed.

    python benchmarks/law_kernel_probe.py [--beta 15]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _time_us(f, n: int = 100_000) -> float:
    for _ in range(1000):
        f()
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n * 1e6


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--beta", type=int, default=15, help="basis functions per weight row")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    W = rng.random((4, args.beta))
    phi = rng.random(args.beta)
    rates = rng.random((4, 1))
    delta = np.zeros_like(W)

    def numpy_step():
        d = W.dot(phi).tolist()
        np.multiply(rates, phi, out=delta)
        W.__imul__(0.999)
        W.__iadd__(delta)
        return d

    print(f"numpy (as joint_agent/law.py)  {_time_us(numpy_step):6.2f} us")
    try:
        import numba
    except ImportError:
        print("numba not installed (pip install numba in a scratch venv to compare)")
        return

    @numba.njit(cache=False)
    def kernel(W, phi, r0, r1, r2, r3, leak):
        d0 = d1 = d2 = d3 = 0.0
        for j in range(W.shape[1]):
            p = phi[j]
            d0 += W[0, j] * p
            d1 += W[1, j] * p
            d2 += W[2, j] * p
            d3 += W[3, j] * p
            W[0, j] = W[0, j] * leak + r0 * p
            W[1, j] = W[1, j] * leak + r1 * p
            W[2, j] = W[2, j] * leak + r2 * p
            W[3, j] = W[3, j] * leak + r3 * p
        return d0, d1, d2, d3

    t = time.perf_counter()
    kernel(W, phi, 1.0, 2.0, 3.0, 4.0, 0.999)
    jit_s = time.perf_counter() - t
    us = _time_us(lambda: kernel(W, phi, 1.0, 2.0, 3.0, 4.0, 0.999))
    print(f"numba {numba.__version__} kernel          {us:6.2f} us   "
          f"(first call, JIT: {jit_s:.2f} s)")


if __name__ == "__main__":
    main()
