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
    """The URDF's tree of frames: each joint's parent link -> child link transform
    (Pinocchio forward kinematics: the joint's placement and its motion).

    Parameters
    ----------
    urdf : path-like
        The robot's URDF; its actuated joints are in the order of the run's joints.

    Attributes
    ----------
    root : str
        The root link.
    edges : list of (str, str, str)
        Every URDF joint's ``(name, parent link, child link)``, in the file's order.
    fixed : list of (str, str, str)
        The fixed joints among them (their transform never changes: ``/tf_static``).
    """

    def __init__(self, urdf: str | Path, locked: dict[str, float] | None = None) -> None:
        import xml.etree.ElementTree as ET

        import pinocchio as pin

        from plant_sim.model import build_pin_model

        self._pin = pin
        # checked; continuous joints as revolute, locked joints rigid, mimics following
        self.model, _ = build_pin_model(Path(urdf), locked)
        self.data = self.model.createData()
        bodies = [k for k, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY]
        self.root = self.model.frames[bodies[0]].name
        self.edges: list[tuple[str, str, str]] = []
        self.fixed: list[tuple[str, str, str]] = []
        for j in ET.fromstring(Path(urdf).read_text()).findall("joint"):
            parent, child = j.find("parent"), j.find("child")
            if parent is None or child is None:
                continue
            edge = (j.get("name", ""), parent.get("link", ""), child.get("link", ""))
            self.edges.append(edge)
            if j.get("type") == "fixed":
                self.fixed.append(edge)
        body = {self.model.frames[k].name: k for k in bodies}
        self.moving = [(p, c, body[p], body[c]) for _n, p, c in self.edges
                       if (_n, p, c) not in self.fixed]
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        self._static = [self._edge(p, c, body[p], body[c]) for _n, p, c in self.fixed]

    def _edge(self, parent: str, child: str, kp: int, kc: int) -> tuple:
        m = self.data.oMf[kp].actInv(self.data.oMf[kc])  # parent -> child
        t = m.translation
        x, y, z, w = self._pin.Quaternion(m.rotation).coeffs()
        return (parent, child, {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                {"x": float(x), "y": float(y), "z": float(z), "w": float(w)})

    @staticmethod
    def _messages(edges: list[tuple], stamp: dict) -> list[dict]:
        return [{"timestamp": stamp, "parent_frame_id": p, "child_frame_id": c,
                 "translation": t, "rotation": r} for p, c, t, r in edges]

    def moving_transforms(self, q: Any, ns: int) -> list[dict]:
        """The ``foxglove.FrameTransform`` of every moving joint at joint positions ``q``
        (``/tf``)."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self._messages([self._edge(*e) for e in self.moving], _stamp(ns))

    def static_transforms(self, ns: int) -> list[dict]:
        """The ``foxglove.FrameTransform`` of every fixed joint (``/tf_static``)."""
        return self._messages(self._static, _stamp(ns))

    def transforms(self, q: Any, ns: int) -> list[dict]:
        """Every joint's transform, the fixed ones too (a live stream without latched
        topics)."""
        return self.moving_transforms(q, ns) + self.static_transforms(ns)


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
    log_time : {"wall", "sim"}
        ``[telemetry] log_time`` (:data:`.schemas.LOG_TIMES`).
    """

    metadata: dict[str, str]
    command_units: list[str]
    torque_constants: list[float]
    urdf_name: str
    urdf_text: str
    kinematics: Kinematics
    log_time: str = "wall"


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
        urdf_name=urdf.name, urdf_text=urdf.read_text(),
        kinematics=Kinematics(urdf, getattr(cfg, "locked_joints", None)),
        log_time=getattr(cfg.telemetry, "log_time", "wall"))
