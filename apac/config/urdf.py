"""The joints a run configuration reads from its URDF."""

from __future__ import annotations

from pathlib import Path

from plant_sim.model import ModelError, build_pin_model

from .schema import ConfigError


def urdf_joints(urdf: Path) -> dict[str, str]:
    """Actuated joints of a URDF, in Pinocchio order, with their type (revolute, continuous,
    prismatic); the URDF's physics checked (``plant_sim.model.check_urdf``)."""
    try:
        model, kinds = build_pin_model(urdf)
    except ModelError as exc:
        raise ConfigError(str(exc)) from None
    if model.nq != model.nv:
        raise ConfigError(f"robot.urdf = {str(urdf)!r}: only revolute, continuous and "
                          f"prismatic joints")
    return {str(n): kinds.get(str(n), "revolute") for n in model.names[1:]}

