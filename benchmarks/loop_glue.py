"""The in-process loop's own code a cycle (issue 14): ``run_inproc``'s loop body with no-op
agents and a no-op plant (stubs: what is left is the loop's glue and the stub calls), the
current one (``_cycle_function``) and the one of db7d140 (listcomps, an index loop, ``record``
with keywords) kept here as the reference; and ``RunRecorder.record`` alone (memory only, q_d
given, with the moves into the arrays). CPU us a cycle, best of ``--repeats``.

    python benchmarks/loop_glue.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apac.runtime.inproc import _cycle_function  # noqa: E402
from apac.telemetry import RunRecorder  # noqa: E402

CYCLES = 16000


class _Drive:
    def __init__(self) -> None:
        self.fault, self.command_value, self.command_cycle = 0, 0.5, 0

    def accept(self, mode, value, t, cycle):
        return True


class _Agent:
    reference_position = 0.25

    def step(self, c, q, qdot, current, fault, command_cycle):
        return 0.5


class _Plant:
    measures_state = True

    def __init__(self, n: int) -> None:
        self.q, self.qdot, self.current = np.zeros(n), np.zeros(n), np.zeros(n)
        self.drives = [_Drive() for _ in range(n)]

    t, cycle = 0.0, 0

    def apply_command(self, k, mode, value):
        return self.drives[k].accept(mode, value, self.t, self.cycle)

    def advance(self):
        return []

    def measure(self):
        return self.q.tolist(), self.qdot.tolist(), self.current.tolist()


def loop_before(plant, agents, recorder, modes) -> None:
    """The loop body of db7d140 (no live server, no schedule)."""
    n = len(agents)
    steps = [a.step for a in agents]
    apply = plant.apply_command
    drives = plant.drives
    measure = plant.measure
    exact = plant.measures_state
    live, scheduled, every = None, {}, 500
    for c in range(CYCLES):
        q = plant.q.tolist()
        qdot = plant.qdot.tolist()
        cur = plant.current.tolist()
        if not math.isfinite(sum(q) + sum(qdot) + sum(cur)):
            break
        mq, mqdot, mcur = (q, qdot, cur) if exact else measure()
        fault_bits = [d.fault for d in drives]
        if live is not None or scheduled:
            pass
        for k in range(n):
            apply(k, modes[k], steps[k](c, mq[k], mqdot[k], mcur[k], fault_bits[k],
                                        drives[k].command_cycle))
        recorder.record(q, qdot, cur, [d.command_value for d in drives], fault_bits,
                        desired=[a.reference_position for a in agents])
        for _k in plant.advance():
            pass
        if c % every == 0:
            pass


def loop_now(plant, agents, recorder, modes) -> None:
    """The loop body of ``run_inproc`` now (no live server, no schedule)."""
    drives = plant.drives
    measure = plant.measure
    exact = plant.measures_state
    advance = plant.advance
    isfinite = math.isfinite
    cycle = _cycle_function(len(agents), plant, recorder.record, modes,
                            [a.step for a in agents], drives, agents)
    live, scheduled, every = None, {}, 500
    for c in range(CYCLES):
        q = plant.q.tolist()
        qdot = plant.qdot.tolist()
        cur = plant.current.tolist()
        if not isfinite(sum(q) + sum(qdot) + sum(cur)):
            break
        mq, mqdot, mcur = (q, qdot, cur) if exact else measure()
        if live is not None or scheduled:
            pass
        cycle(c, q, qdot, cur, mq, mqdot, mcur)
        for _k in advance():
            pass
        if c % every == 0:
            pass


def best_us(fn, n: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        rec = RunRecorder([f"j{k}" for k in range(n)], [], 0.00025, CYCLES)
        args = (_Plant(n), [_Agent() for _ in range(n)], rec, ["torque"] * n)
        t0 = time.process_time()
        fn(*args)
        rec.q  # noqa: B018 - the last rows moved into the arrays
        best = min(best, time.process_time() - t0)
    return best / CYCLES * 1e6


def record_us(n: int, repeats: int) -> float:
    best = float("inf")
    rows = [[0.01 * k + c * 1e-6 for k in range(n)] for c in range(64)]
    fault = [0] * n
    for _ in range(repeats):
        rec = RunRecorder([f"j{k}" for k in range(n)], [], 0.00025, CYCLES)
        t0 = time.process_time()
        for c in range(CYCLES):
            r = rows[c & 63]
            rec.record(r, r, r, r, fault, True, r)
        rec.q  # noqa: B018
        best = min(best, time.process_time() - t0)
    return best / CYCLES * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    print(f"{'joints':>6} {'loop db7d140':>12} {'loop now':>9} {'record':>7}  [CPU us a cycle]")
    for n in (2, 6):
        print(f"{n:6d} {best_us(loop_before, n, args.repeats):12.2f} "
              f"{best_us(loop_now, n, args.repeats):9.2f} {record_us(n, args.repeats):7.2f}",
              flush=True)
    print("(no-op agents and plant; loop db7d140 runs with today's recorder; record: memory "
          "only, q_d given)")


if __name__ == "__main__":
    main()
