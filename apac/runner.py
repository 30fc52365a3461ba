"""The in-process run: the plant and every joint-agent core wired by direct calls.

This is the reference every distributed run is compared against, and the fast path.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .build import build_agent_core, build_model, build_plant, resolve_modes, sampled_data_warnings
from .config import RunConfig
from .metrics import build_metrics, write_metrics
from .telemetry import RunRecorder


@dataclass
class RunOutcome:
    """What a run returns to its caller (the CLI writes plots from it)."""

    metrics: dict
    recorder: RunRecorder
    out_dir: Path | None


class Progress:
    """A tqdm bar on stderr that appears only if the run lasts more than two seconds."""

    def __init__(self, total: int, desc: str, enabled: bool = True, every: int = 500):
        self.every = every
        self._bar = None
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, desc=desc, unit="cyc", delay=2.0,
                                 file=sys.stderr, mininterval=0.5, leave=False)
            except ImportError:  # pragma: no cover
                self._bar = None

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def fault_record(joint: str, plant) -> dict:
    """A latched drive fault as ``metrics.json`` lists it."""
    return {"joint": joint, "kind": "watchdog", "t_s": plant.t, "cycle": plant.cycle}


def prepare_out_dir(out_dir) -> Path | None:
    """Create the output folder (None: write nothing)."""
    if out_dir is None:
        return None
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p


def run_inproc(cfg: RunConfig, controller: str = "apac", out_dir=None, progress: bool = True,
               warn=print) -> RunOutcome:
    """Run the whole system in this process.

    Parameters
    ----------
    cfg : RunConfig
    controller : {"apac", "pd"}
    out_dir : path-like or None
        Where ``metrics.json`` and ``telemetry.mcap`` go (plots are made by the CLI).
    progress : bool
        Show a progress bar on long runs.
    warn : callable
        Receives warning lines (sampled-data check).

    Returns
    -------
    RunOutcome
    """
    out = prepare_out_dir(out_dir)
    model = build_model(cfg)
    plant = build_plant(cfg, model)
    caps = [d.capabilities.to_dict() for d in plant.drives]
    modes = resolve_modes(cfg, caps)
    for line in sampled_data_warnings(cfg, model, modes):
        warn(line)
    agents = [build_agent_core(cfg, j, controller, caps[k]) for k, j in enumerate(cfg.joints)]
    cycles = cfg.cycles
    recorder = RunRecorder(cfg.joint_names, [a.reference for a in agents], cfg.control_period_s,
                           cycles, None if out is None else out / "telemetry.mcap",
                           cfg.telemetry_flush_cycles)
    bar = Progress(cycles, f"{cfg.robot} {controller} inproc", progress)
    faults = []
    n = len(agents)
    steps = [a.step for a in agents]
    apply = plant.apply_command
    drives = plant.drives
    t0 = time.perf_counter()
    try:
        for c in range(cycles):
            q = plant.q.tolist()
            qdot = plant.qdot.tolist()
            cur = plant.current.tolist()
            fault_bits = [d.fault for d in drives]
            for k in range(n):
                apply(k, modes[k], steps[k](c, q[k], qdot[k], cur[k], fault_bits[k],
                                            drives[k].command_cycle))
            recorder.record(q, qdot, cur, [d.command_value for d in drives], fault_bits)
            for k in plant.advance():
                faults.append(fault_record(cfg.joints[k].name, plant))
            if c % bar.every == 0:
                bar.update(bar.every if c else 1)
    finally:
        wall = time.perf_counter() - t0
        bar.close()
        recorder.close()
    metrics = build_metrics(cfg, recorder, controller=controller, modes=modes,
                            transport="inproc", clock="lockstep", wall_s=wall, faults=faults)
    if out is not None:
        write_metrics(out / "metrics.json", metrics)
    return RunOutcome(metrics, recorder, out)
