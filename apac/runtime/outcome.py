"""What a run returns to its caller, and the records it lists."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..telemetry import RunRecorder

if TYPE_CHECKING:
    from plant_sim.simulator import PlantSimulator


@dataclass
class RunOutcome:
    """What a run returns to its caller (the CLI writes plots from it)."""

    metrics: dict
    recorder: RunRecorder
    out_dir: Path | None


def fault_record(joint: str, plant: PlantSimulator) -> dict:
    """A latched drive fault as ``metrics.json`` lists it."""
    return {"joint": joint, "kind": "watchdog", "t_s": plant.t, "cycle": plant.cycle}
