"""What the in-process run, the plant process and the supervisor share: the outcome of a run,
the progress bar, the output folder, fault records and the signal flag."""

from __future__ import annotations

import math
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..telemetry import RunRecorder

if TYPE_CHECKING:
    from plant_sim.simulator import PlantSimulator


@dataclass
class RunOutcome:
    """What a run returns to its caller (the CLI writes plots from it)."""

    metrics: dict
    recorder: RunRecorder
    out_dir: Path | None


class Progress:
    """A tqdm bar on stderr that appears only if the run lasts more than two seconds."""

    def __init__(self, total: int, desc: str, enabled: bool = True, every: int = 500) -> None:
        self.every = every
        self._bar: Any = None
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


def fault_record(joint: str, plant: PlantSimulator) -> dict:
    """A latched drive fault as ``metrics.json`` lists it."""
    return {"joint": joint, "kind": "watchdog", "t_s": plant.t, "cycle": plant.cycle}


def diverged_text(cycle: int, control_period_s: float, joints: list[str], q: list[float],
                  qdot: list[float], current: list[float]) -> str:
    """One line: which joints' states are not finite at ``cycle``."""
    bad = [j for k, j in enumerate(joints)
           if not all(math.isfinite(x[k]) for x in (q, qdot, current))]
    return (f"{', '.join(bad)}: the plant diverged (non-finite state) at cycle {cycle} "
            f"(t = {cycle * control_period_s:.4f} s)")


def prepare_out_dir(out_dir: str | os.PathLike[str] | None) -> Path | None:
    """Create the output folder (None: write nothing)."""
    if out_dir is None:
        return None
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p


class StopFlag:
    """Set by SIGINT / SIGTERM (the signal number is kept); polled by the loops."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self) -> bool:
        return self.signum is not None

    def install(self) -> StopFlag:
        """Catch SIGINT and SIGTERM from now on."""
        def handler(signum: int, _frame: Any) -> None:
            self.signum = signum

        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, handler)
        return self
