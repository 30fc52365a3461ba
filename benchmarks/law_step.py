"""One joint's APAC step, warm: the compiled law against the numpy arithmetic it replaced.

Prints, per drive mode, the time of ``APACJointController.command`` (the basis row and one call
of the compiled kernel, ``joint_agent/kernel.py``), of the kernel's entry point alone, and of
the numpy form of the weight work the kernel took over (the four products ``W phi`` and the
leaky rank-one update, as a plain numpy law computes it).

    python benchmarks/law_step.py [--beta 15]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from joint_agent.law import APACGains, APACJointController  # noqa: E402

TC = 0.00025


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
    gains = APACGains(beta=args.beta, sigma=0.1)
    print(f"{'mode':8} {'command us':>10} {'kernel us':>10}  (warm, beta = {args.beta})")
    for mode in ("torque", "current", "voltage"):
        c = APACJointController(gains, mode, TC, torque_constant_initial=0.5)
        ts = iter(range(10**9))
        phi = c.basis(0.0)

        def command(c=c, ts=ts):
            return c.command(next(ts) % 16000 * TC, 0.1, 0.01, 0.1, 0.0, 0.0, 0.2)

        def kernel(c=c, phi=phi):
            return c._step(c._W, phi, c._params, c._state, 0.1, 0.01, 0.1, 0.0, 0.0, 0.2, True)

        print(f"{mode:8} {_time_us(command):10.2f} {_time_us(kernel):10.2f}")
    rng = np.random.default_rng(0)
    W, phi, rates = rng.random((4, args.beta)), rng.random(args.beta), rng.random((4, 1))
    delta = np.zeros_like(W)

    def numpy_step():
        d = W.dot(phi).tolist()
        np.multiply(rates, phi, out=delta)
        W.__imul__(0.999)
        W.__iadd__(delta)
        return d

    print(f"numpy weight work alone (a plain numpy law): {_time_us(numpy_step):.2f} us")


if __name__ == "__main__":
    main()
