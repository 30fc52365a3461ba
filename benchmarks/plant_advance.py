"""Per-period cost of the plant simulator: ``PlantSimulator.advance()``.

For configs/two_link.toml with each drive kind and configs/biped6.toml it builds the plant
(``apac.build.build_plant``) and times ``calls`` calls of ``advance()`` (after a warm-up), in
two ways: advance alone (the drives' watchdogs latch after ``watchdog_s``: zero commands
from then on), and ``apply_command`` of every joint (a held command) + ``advance``, as the
in-process loop drives it. Best of ``--repeats``, in microseconds a call. It also times one
``pin.aba`` call on the plant's model (the floor: four of them per RK4 step) and the plant's
construction (the first in the process includes loading or compiling the compiled kernels).
``--in-run`` adds ``advance`` timed inside ``apac run --transport inproc`` (wall time of each
call, averaged over the run; best of ``--repeats`` runs): the plant among the agents and the
telemetry, with colder caches than in a loop of its own.

    python benchmarks/plant_advance.py [--repeats 5] [--calls 20000] [--in-run]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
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


def in_run_us(config: str, drive: str | None, repeats: int) -> float:
    """``advance``'s mean wall us a call inside ``apac run`` (best of ``repeats`` runs)."""
    from apac.cli import main as apac_main
    from plant_sim.simulator import PlantSimulator

    advance = PlantSimulator.advance
    total = [0.0, 0]

    def timed(self):
        t0 = time.perf_counter()
        latched = advance(self)
        total[0] += time.perf_counter() - t0
        total[1] += 1
        return latched

    best = float("inf")
    PlantSimulator.advance = timed  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for r in range(repeats):
                total[:] = [0.0, 0]
                argv = ["run", str(ROOT / "configs" / config), "--transport", "inproc",
                        "--out", f"{tmp}/{r}", "--no-progress", "--no-plots"]
                argv += ["--drive", drive] if drive else []
                with contextlib.redirect_stdout(io.StringIO()):
                    if apac_main(argv) != 0:
                        raise SystemExit(f"apac {' '.join(argv)} failed")
                best = min(best, total[0] / total[1] * 1e6)
    finally:
        PlantSimulator.advance = advance  # type: ignore[method-assign]
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--in-run", action="store_true", help="also advance inside apac run")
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
    if args.in_run:
        print(f"\n{'advance inside apac run':28} {'wall us':>10}")
        for config, drive in RUNS:
            name = f"{config} --drive {drive}" if drive else config
            print(f"{name:28} {in_run_us(config, drive, args.repeats):10.2f}", flush=True)


if __name__ == "__main__":
    main()
