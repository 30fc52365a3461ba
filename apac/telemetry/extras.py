"""What a run's MCAP holds beside ``/apac/joints``: the ``apac.run`` metadata (config,
versions, commit, seed), the torque constants of ``/joint_states``, the URDF and the link
poses of ``/tf`` (Pinocchio forward kinematics)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .schemas import _stamp


class Kinematics:
    """Every URDF link's pose in the root link's frame (Pinocchio forward kinematics).

    Parameters
    ----------
    urdf : path-like
        The robot's URDF; its actuated joints are in the order of the run's joints.
    """

    def __init__(self, urdf: str | Path) -> None:
        import pinocchio as pin

        from plant_sim.model import build_pin_model

        self._pin = pin
        self.model, _ = build_pin_model(Path(urdf))  # checked; continuous joints as revolute
        self.data = self.model.createData()
        bodies = [k for k, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY]
        self.root = self.model.frames[bodies[0]].name
        self.links = [(k, self.model.frames[k].name) for k in bodies[1:]]

    def transforms(self, q: Any, ns: int) -> list[dict]:
        """The ``foxglove.FrameTransform`` of every link at joint positions ``q``."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        stamp = _stamp(ns)
        out = []
        for k, name in self.links:
            m = self.data.oMf[k]
            t = m.translation
            x, y, z, w = pin.Quaternion(m.rotation).coeffs()
            out.append({"timestamp": stamp, "parent_frame_id": self.root,
                        "child_frame_id": name,
                        "translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                        "rotation": {"x": float(x), "y": float(y), "z": float(z),
                                     "w": float(w)}})
        return out


@dataclass
class McapExtras:
    """What a run's MCAP holds beside ``/apac/joints`` (see the module doc).

    Attributes
    ----------
    metadata : dict of str to str
        The ``apac.run`` metadata record.
    command_units : list of str
        Each joint's command unit (the schema's ``command`` unit).
    torque_constants : list of float
        Each joint's h = N K_t [N m/A]: ``/joint_states`` effort = h i.
    urdf_name, urdf_text : str
        The URDF, published on ``/robot_description`` and attached.
    kinematics : Kinematics
    """

    metadata: dict[str, str]
    command_units: list[str]
    torque_constants: list[float]
    urdf_name: str
    urdf_text: str
    kinematics: Kinematics


def _git_commit(where: Path) -> str:
    import subprocess

    try:
        out = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0:
        return "unknown"
    dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain",
                            "--untracked-files=no"], capture_output=True, text=True, timeout=5)
    return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


def versions() -> dict[str, str]:
    """The versions of apac-bus, Python and the libraries a run depends on."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for dist in ("apac-bus", "numpy", "pin", "eclipse-zenoh", "python-can", "msgpack", "mcap",
                 "orjson"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (str, int, float, bool)) or x is None:
        return x
    return str(x)


def mcap_extras(cfg: Any, modes: list[str], controller: str, transport: str,
                clock: str) -> McapExtras:
    """The :class:`McapExtras` of a run of ``cfg`` (an ``apac.config.RunConfig``) whose
    agents command ``modes``."""
    from contract.vocabulary import COMMAND_UNITS

    urdf = Path(cfg.urdf)
    meta = {
        "robot": cfg.robot, "joints": json.dumps(cfg.joint_names),
        "controller": controller, "transport": transport, "clock": clock,
        "modes": json.dumps(list(modes)),
        "config_file": str(cfg.path), "config_toml": Path(cfg.path).read_text(),
        "config_loaded": json.dumps(_jsonable(cfg), sort_keys=True),
        "versions": json.dumps(versions(), sort_keys=True),
        "git_commit": _git_commit(Path(__file__).resolve().parent),
        "seed": str(cfg.transport.faults.seed),
    }
    return McapExtras(
        metadata=meta,
        command_units=[COMMAND_UNITS[m] for m in modes],
        torque_constants=[float(j.actuator.joint_torque_constant) for j in cfg.joints],
        urdf_name=urdf.name, urdf_text=urdf.read_text(), kinematics=Kinematics(urdf))
