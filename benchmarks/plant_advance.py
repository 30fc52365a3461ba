"""Per-period cost of the plant simulator: ``PlantSimulator.advance()`` (issue 14, goal 3).

For configs/two_link.toml with each drive kind and configs/biped6.toml it builds the plant
(``apac.build.build_plant``) and times ``calls`` calls of ``advance()`` (after a warm-up), in
two ways: advance alone (the drives' watchdogs latch after ``watchdog_s``: zero commands
from then on), and ``apply_command`` of every joint (a held command) + ``advance``, as the
in-process loop drives it. Best of ``--repeats``, in microseconds a call. It also times one
``pin.aba`` call on the plant's model (the floor: four of them per RK4 step) and the plant's
construction (the first in the process includes loading or compiling the compiled kernels).

    python benchmarks/plant_advance.py [--repeats 5] [--calls 20000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from apac.build import build_model, build_plant, resolve_modes  # noqa: E402
from apac.config import load_config  # noqa: E402

RUNS = [("two_link.toml", "torque"), ("two_link.toml", "current"),
        ("two_link.toml", "voltage"), ("biped6.toml", None)]


def best_us(fn, calls: int, repeats: int) -> float:
    """The best of ``repeats`` timings of ``calls`` calls of ``fn``, in CPU us a call."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        for _c in range(calls):
            fn()
        best = min(best, time.process_time() - t0)
    return best / calls * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cfg0 = load_config(ROOT / "configs" / RUNS[0][0], drive_kind=RUNS[0][1])
    build_plant(cfg0, build_model(cfg0))
    print(f"first plant built in {time.perf_counter() - t0:.3f} s (model + plant, "
          "kernels loaded or compiled)")
    print(f"{'config':28} {'advance us':>10} {'+commands us':>12} {'aba us':>7}")
    for config, drive in RUNS:
        cfg = load_config(ROOT / "configs" / config, drive_kind=drive)
        model = build_model(cfg)
        plant = build_plant(cfg, model)
        for _ in range(2000):
            plant.advance()
        alone = best_us(plant.advance, args.calls, args.repeats)
        plant = build_plant(cfg, model)
        modes = resolve_modes(cfg, [d.capabilities for d in plant.drives])
        n = model.n

        def with_commands(plant=plant, modes=modes, n=n):
            for k in range(n):
                plant.apply_command(k, modes[k], 0.1)
            plant.advance()

        for _ in range(2000):
            with_commands()
        commanded = best_us(with_commands, args.calls, args.repeats)
        pm, data = model.pin_model, model.create_data()
        q, v, tau = np.full(n, 0.1), np.full(n, 0.2), np.full(n, 0.3)
        aba = best_us(lambda pm=pm, data=data, q=q, v=v, tau=tau: pin.aba(pm, data, q, v, tau),
                      args.calls, args.repeats)
        name = f"{config} --drive {drive}" if drive else config
        print(f"{name:28} {alone:10.2f} {commanded:12.2f} {aba:7.2f}", flush=True)


if __name__ == "__main__":
    main()
