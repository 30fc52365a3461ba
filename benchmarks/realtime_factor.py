"""Real-time factor of ``apac run --transport inproc``: the two-link arm in every drive mode
and the biped, with MCAP and plots on, as a user runs it.

For each run (``apac run CONFIG --transport inproc [--drive KIND] --out TMP``, called in this
process through ``apac.cli.main``) it prints ``metrics.json`` ``wall_s`` (the simulation loop
and the MCAP telemetry, up to the file's close; not the model build, the metrics nor the plots
drawn after the clock stops), the real-time factor it gives (simulated seconds / ``wall_s``),
the whole command's wall time (build, loop, MCAP, metrics, plots) and its CPU time, and the
rms errors. Best and median of ``--repeats`` runs. The goals: two-link >= 10x, biped >= 5x.

``--parts`` adds where a cycle's time goes, each part timed alone in CPU time (best of
``--repeats``): the plant's ``advance`` with held commands (zero-work agents: the floor of the
in-process run, whatever the agents and the telemetry cost), one joint's ``JointAgentCore.step``
times the joints, and the telemetry of a cycle on the loop's thread (``RunRecorder.record``
with q_d given, as ``run_inproc`` does, and the close; the recorder is made before the clock
starts, as in ``run_inproc``); and the real-time factor their sum allows. Then the MCAP writer
process's CPU a cycle (``[telemetry] writer = "process"``: on the other core; 0 inline), the
in-process run's ``wall_s`` a cycle, and the glue: that minus the sum (what the parts alone do
not show: the loop's own code, ``apply_command``, and how the parts slow each other down).

``--loop`` adds the old table: the loop alone (telemetry in memory) and with the MCAP, for
APAC and PD in each mode, best of N, from ``run_inproc`` directly.

``--writer process|inline`` makes ``[telemetry] writer = "auto"`` (the default) take that
writer whatever the host's load (``apac.telemetry.writer_for_host``), to compare the two.

``--json PATH`` also writes the tables' rows there as JSON (``benchmarks/report.py``).

    python benchmarks/realtime_factor.py [--repeats 3] [--parts] [--loop] [--writer W]
                                         [--json PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.cli import main as apac_main  # noqa: E402
from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402

RUNS = [("two_link.toml", "torque", 10.0), ("two_link.toml", "current", 10.0),
        ("two_link.toml", "voltage", 10.0), ("biped6.toml", None, 5.0)]
"""(config, --drive, goal real-time factor)."""


def apac_run(config: Path, drive: str | None, out: Path) -> tuple[dict, float, float]:
    """One ``apac run``: its metrics, the command's wall and CPU seconds."""
    argv = ["run", str(config), "--transport", "inproc", "--out", str(out), "--no-progress"]
    if drive:
        argv += ["--drive", drive]
    w0, c0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(io.StringIO()):
        code = apac_main(argv)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if code != 0:
        raise SystemExit(f"apac {' '.join(argv)}: exit {code}")
    return json.loads((out / "metrics.json").read_text()), wall, cpu


def run_table(repeats: int, tmp: Path) -> list[dict]:
    print(f"{'apac run --transport inproc':34} {'cycles':>6} {'wall_s':>7} {'RTF':>7} "
          f"{'median':>7} {'goal':>5} {'command s':>9} {'cpu s':>6}  rms 2nd half [deg]")
    rows = []
    for config, drive, goal in RUNS:
        walls, cmds, cpus = [], [], []
        m: dict = {}
        for r in range(repeats):
            m, wall, cpu = apac_run(ROOT / "configs" / config, drive,
                                    tmp / f"{config}-{drive}-{r}")
            walls.append(m["wall_s"])
            cmds.append(wall)
            cpus.append(cpu)
        d = m["duration_s"] if "duration_s" in m else m["cycles"] * m["control_period_s"]
        best, med = min(walls), statistics.median(walls)
        name = f"{config} --drive {drive}" if drive else config
        rms = " ".join(f"{x:.4g}" for x in m["rms_error_deg"])
        print(f"{name:34} {m['cycles']:6d} {best:7.3f} {d / best:6.2f}x {d / med:6.2f}x "
              f"{goal:4.0f}x {min(cmds):9.2f} {min(cpus):6.2f}  {rms}", flush=True)
        rows.append({"config": config, "drive": drive, "cycles": m["cycles"],
                     "simulated_s": d, "wall_s_best": best, "wall_s_median": med,
                     "rtf_best": d / best, "rtf_median": d / med, "goal_rtf": goal,
                     "command_s_best": min(cmds), "cpu_s_best": min(cpus),
                     "rms_error_deg": m["rms_error_deg"], "repeats": repeats})
    print(f"(RTF = simulated s / wall_s, best of {repeats}; median: the median run's; "
          "wall_s: loop + MCAP up to its close, plots after)")
    return rows


def _best_cpu(fn, repeats: int, setup=None) -> float:
    """Best CPU seconds of ``fn(setup())`` in this process (a writer process's not counted)."""
    best = float("inf")
    for _ in range(repeats):
        arg = setup() if setup is not None else None
        t0 = time.process_time()
        fn() if setup is None else fn(arg)
        best = min(best, time.process_time() - t0)
    return best


def _children_cpu() -> float:
    """CPU seconds of this process's reaped children (the telemetry writers: their exit is
    reaped by a thread once the file is closed, so those are waited for first)."""
    from apac.telemetry import wait_for_writers

    wait_for_writers()
    t = os.times()
    return t.children_user + t.children_system


def parts_of(config: str, drive: str | None, repeats: int, tmp: Path,
             cycles: int = 4000) -> tuple[float, list[float]]:
    """The control period and the CPU us per cycle of the plant, the agents and the
    telemetry, each timed alone."""
    from apac.build import build_agent_core, build_model, build_plant, resolve_modes
    from apac.telemetry import RunRecorder, mcap_extras

    cfg = load_config(ROOT / "configs" / config, drive_kind=drive)
    model = build_model(cfg)
    caps = [d.capabilities for d in build_plant(cfg, model).drives]
    modes = resolve_modes(cfg, caps)
    n = len(cfg.joints)

    def plant_only():  # held commands: zero-work agents
        plant = build_plant(cfg, model)
        for _c in range(cycles):
            for k in range(n):
                plant.apply_command(k, modes[k], 0.0)
            plant.advance()

    agents = [build_agent_core(cfg, j, "apac", caps[k]) for k, j in enumerate(cfg.joints)]

    def agents_only():
        for a in agents:
            for c in range(cycles):
                a.step(c, 0.01, 0.02, 0.1, 0, c - 1)

    extras = mcap_extras(cfg, modes, "apac", "inproc", "lockstep")
    row = [0.01 * k for k in range(n)]

    def recorder():  # made before the loop's clock starts, as run_inproc does
        return RunRecorder(cfg.joint_names, [a.reference for a in agents],
                           cfg.control_period_s, cycles, tmp / "parts.mcap",
                           cfg.telemetry.flush_cycles, extras, writer=cfg.telemetry.writer)

    writers = set()

    def telemetry(rec):  # what the loop's thread does: record (q_d given), then close
        writers.add(rec.writer)
        for _c in range(cycles):
            rec.record(list(row), list(row), list(row), list(row), [0] * n, True, list(row))
        rec.close()

    us = [_best_cpu(f, repeats) / cycles * 1e6 for f in (plant_only, agents_only)]
    w0 = _children_cpu()
    us.append(_best_cpu(telemetry, repeats, recorder) / cycles * 1e6)
    writer_us = (_children_cpu() - w0) / repeats / cycles * 1e6
    run_us = min(run_inproc(cfg, "apac", tmp / "parts-run", progress=False,
                            warn=lambda line: None).metrics["wall_s"]
                 for _ in range(repeats)) / cfg.cycles * 1e6
    return cfg.control_period_s * 1e6, us + [writer_us, run_us], "/".join(sorted(writers))


def parts_table(repeats: int, tmp: Path) -> list[dict]:
    print(f"\n{'per cycle [us], CPU time':34} {'plant':>7} {'agents':>7} {'telemetry':>9} "
          f"{'sum':>7} {'RTF':>7} {'plant-only RTF':>14} {'wr cpu':>7} {'run':>6} "
          f"{'glue':>6}  writer")
    rows = []
    for config, drive, _goal in RUNS:
        period_us, us, writer = parts_of(config, drive, repeats, tmp)
        total = sum(us[:3])
        name = f"{config} --drive {drive}" if drive else config
        print(f"{name:34} {us[0]:7.1f} {us[1]:7.1f} {us[2]:9.1f} {total:7.1f} "
              f"{period_us / total:6.2f}x {period_us / us[0]:13.2f}x {us[3]:7.1f} "
              f"{us[4]:6.1f} {us[4] - total:6.1f}  {writer}", flush=True)
        rows.append({"config": config, "drive": drive, "control_period_us": period_us,
                     "plant_us": us[0], "agents_us": us[1], "telemetry_us": us[2],
                     "sum_us": total, "writer_cpu_us": us[3], "run_us": us[4],
                     "glue_us": us[4] - total, "writer": writer})
    print("(each part alone, best of the repeats; telemetry: on the loop's thread; RTF = "
          "control period / sum: what the loop allows without its glue; plant-only: the floor "
          "with zero-work agents and no telemetry; wr cpu: the MCAP writer process's CPU "
          "([telemetry] writer = process), on the other core; run: run_inproc's wall_s a "
          "cycle (MCAP on), best of the repeats; glue = run - sum)")
    return rows


def loop_table(repeats: int, tmp: Path) -> None:
    def best_wall(cfg, controller, out_dir):
        best = float("inf")
        metrics = None
        for _ in range(repeats):
            t0 = time.perf_counter()
            o = run_inproc(cfg, controller, out_dir, progress=False, warn=lambda line: None)
            best = min(best, time.perf_counter() - t0)
            metrics = o.metrics
        return best, metrics

    print(f"\n{'mode':8} {'ctrl':5} {'cycles':>7} {'loop s':>7} {'loop RTF':>9} "
          f"{'+MCAP s':>8} {'RTF':>6}  (run_inproc, build included)")
    for drive in ("torque", "current", "voltage"):
        cfg = load_config(ROOT / "configs" / "two_link.toml", drive_kind=drive)
        for ctrl in ("apac", "pd"):
            loop, m = best_wall(cfg, ctrl, None)
            full, _ = best_wall(cfg, ctrl, tmp / f"loop-{drive}-{ctrl}")
            d = cfg.duration_s
            print(f"{drive:8} {ctrl:5} {m['cycles']:7d} {loop:7.3f} {d / loop:8.2f}x "
                  f"{full:8.3f} {d / full:5.2f}x", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--parts", action="store_true", help="also where a cycle's time goes")
    ap.add_argument("--loop", action="store_true", help="also the loop-only table")
    ap.add_argument("--writer", choices=("process", "inline"),
                    help='what [telemetry] writer = "auto" takes (default: by the load)')
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    if args.writer:
        import apac.telemetry.recorder

        apac.telemetry.recorder.writer_for_host = lambda: args.writer
    print(f"load average {os.getloadavg()[0]:.2f} on {len(os.sched_getaffinity(0))} CPUs; "
          f"writer: {args.writer or 'auto'}")
    result: dict = {"load_average": os.getloadavg()[0], "writer": args.writer or "auto"}
    with tempfile.TemporaryDirectory() as tmp:
        result["runs"] = run_table(args.repeats, Path(tmp))
        if args.parts:
            result["parts"] = parts_table(args.repeats, Path(tmp))
        if args.loop:
            loop_table(args.repeats, Path(tmp))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
