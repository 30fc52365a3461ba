"""What a run returns to its caller, and the records it lists."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..telemetry import RunRecorder

if TYPE_CHECKING:
    from plant_sim.simulator import PlantSimulator


class RunOutcome:
    """What a run returns to its caller (the CLI writes plots from it): its ``metrics``, its
    ``recorder`` and its ``out_dir``. The recorder may be given as a function that reads it
    (a bus run's, from the telemetry file): read on first use, by the plots only."""

    def __init__(self, metrics: dict, recorder: RunRecorder | Callable[[], RunRecorder],
                 out_dir: Path | None) -> None:
        self.metrics = metrics
        self.out_dir = out_dir
        self._recorder = recorder

    @property
    def recorder(self) -> RunRecorder:
        """The run's recorder (read now if it was given as a function)."""
        if callable(self._recorder):
            self._recorder = self._recorder()
        return self._recorder


def fault_record(joint: str, plant: PlantSimulator) -> dict:
    """A latched drive fault as ``metrics.json`` lists it."""
    return {"joint": joint, "kind": "watchdog", "t_s": plant.t, "cycle": plant.cycle}
